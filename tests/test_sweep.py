"""Tests of reference_ocp.sweep on closed-form problems, in-process and on a real Dask LocalCluster.

Truths: the converse-HJB system of tests/sweep_systems.py (V* = x1² + x2²,
checked against the HJB equation with SymPy below) and a linear-quadratic
system (V* = xᵀPx with P from scipy's CARE). The cluster is a real
``LocalCluster(n_workers=2, processes=True, threads_per_worker=1)``, started
once for the module.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

from reference_ocp import CollocationOptions, Controller, sweep
from reference_ocp.sweep import SweepTable, table_columns
from symheli.basis import quadratic_basis
from symheli.errors import ParameterError, ShapeError

sys.path.insert(0, str(Path(__file__).parent))
import distributed
import sweep_systems as ss

CONTROLLERS = (
    Controller("sola", "sola", np.array([1.0, 0.0, 1.0])),  # Γ = the true V* in the quadratic basis
    Controller("lqr", "lqr"),
    Controller("zero", "zero"),
)


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(
        n_workers=2, processes=True, threads_per_worker=1, dashboard_address=":0", silence_logs=logging.ERROR
    )
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def converse():
    return ss.converse_sine()


@pytest.fixture(scope="module")
def in_process(converse):
    system, _, _ = converse
    X = ss.states(10)
    # warm starts within batches of 3: the harder case for identical rows on a cluster
    res = sweep(system, X, controllers=CONTROLLERS, basis=quadratic_basis(system.x), batch_size=3, warm_start=True)
    return X, res


def test_converse_system_satisfies_the_hjb_equation_symbolically():
    import sympy as sp

    x1, x2 = sp.symbols("x1 x2", real=True)
    g = sp.Matrix([0, 2 + sp.sin(x1)])
    q = 1 + x1**2
    f = sp.Matrix([-x1 + x2, -x1 + sp.Rational(1, 2) * x2 * ((2 + sp.sin(x1)) ** 2 - q)])
    Q = 2 * x1**2 + q * x2**2
    V = x1**2 + x2**2
    dV = sp.Matrix([[sp.diff(V, x1), sp.diff(V, x2)]])
    hjb = (dV * f)[0] + Q - sp.Rational(1, 4) * (dV * g * g.T * dV.T)[0]
    assert sp.simplify(sp.expand(hjb)) == 0
    u = -sp.Rational(1, 2) * (g.T * dV.T)[0]
    assert sp.simplify(u + (2 + sp.sin(x1)) * x2) == 0
    # V̇* along the optimal loop is negative definite, so V* is the value, not another HJB solution
    vdot = sp.expand((dV * (f + g * u))[0])
    assert sp.simplify(vdot + 2 * x1**2 + x2**2 * ((2 + sp.sin(x1)) ** 2 + q)) == 0


def test_swept_value_matches_closed_form(in_process, converse):
    _, V, u = converse
    X, res = in_process
    assert res.success.all()
    Vt = np.array([float(V(x)) for x in X])
    ut = np.array([float(u(x)) for x in X])
    np.testing.assert_allclose(res.value, Vt, rtol=1e-8)
    np.testing.assert_allclose(res.u0[:, 0], ut, rtol=1e-6, atol=1e-7)
    # the reference's own error estimates are there and bound the actual error
    assert np.isfinite(res.value_error).all()
    assert (np.abs(res.value - Vt) <= 10 * res.value_error + 1e-12 * Vt).all()


def test_controller_columns(in_process):
    _, res = in_process
    # SOLA with the exact weights is the optimal feedback: no gap, ratio 1
    assert np.nanmax(res.eps_u["sola"]) < 1e-6
    np.testing.assert_allclose(res.ratios["sola"], 1.0, atol=1e-6)
    # every other feedback costs at least the optimum
    assert (res.ratios["lqr"] >= 1 - 1e-8).all() and (res.ratios["zero"] >= 1 - 1e-8).all()
    assert (res.ratios["zero"] > res.ratios["lqr"]).all()
    st = res.statistics()
    assert st["succeeded"] == 10 and st["controllers"]["sola"]["fraction_ratio_within"] == 1.0
    assert st["controllers"]["zero"]["eps_u"]["sup"] >= st["controllers"]["zero"]["eps_u"]["p99"]


def test_albrekht_kind_flies_the_offline_fixed_point(converse):
    """kind "albrekht": the law (22) at the Newton fixed point of the Taylor projection, computed offline —
    here V* = x1² + x2² exactly (closed form), so the weights are (1, 0, 1) and the cost ratio is 1."""
    from symheli.critic import Sola
    from symheli.taylor_projection import projection_fixed_point

    system, _, _ = converse
    sola = Sola(system, quadratic_basis, projection_coordinates=system.x, projection_gain=1.0)
    # the linearisation is unstable: Newton starts from stabilising weights (V = 2|x|²), not from 0
    w = projection_fixed_point(sola.projection, weights0=[2.0, 0.0, 2.0])
    np.testing.assert_allclose(w, [1.0, 0.0, 1.0], atol=1e-10)
    res = sweep(system, ss.states(3), controllers=[Controller("alb", "albrekht", w)], basis=quadratic_basis(system.x))
    assert res.success.all()
    np.testing.assert_allclose(res.ratios["alb"], 1.0, atol=1e-6)
    with pytest.raises(ValueError, match="needs a parameter"):
        Controller("alb", "albrekht")


def test_linear_quadratic_matches_care():
    system = ss.coupled_lq()
    X = ss.states(4, seed=11)
    res = sweep(system, X, controllers=[Controller("lqr", "lqr")], estimate_error=False)
    P = sla.solve_continuous_are(ss.A_LQ, ss.B_LQ, ss.Q_LQ, ss.R_LQ)
    Vt = np.einsum("ki,ij,kj->k", X, P, X)
    np.testing.assert_allclose(res.value, Vt, rtol=1e-8)
    np.testing.assert_allclose(res.u0[:, 0], -(np.linalg.solve(ss.R_LQ, ss.B_LQ.T @ P) @ X.T)[0], rtol=1e-6)
    np.testing.assert_allclose(res.ratios["lqr"], 1.0, atol=1e-6)  # the LQR is optimal here
    assert np.isnan(res.value_error).all()  # not estimated: NaN in the arrays, empty in the table


def test_cluster_rows_equal_in_process_rows(client, in_process, converse):
    system, _, _ = converse
    X, res = in_process
    res2 = sweep(
        system, X, controllers=CONTROLLERS, basis=quadratic_basis(system.x), batch_size=3, warm_start=True,
        client=client,
    )  # fmt: skip
    assert res2.rows == res.rows  # bit for bit


def test_killed_worker_sweep_completes(client, in_process, converse):
    system, _, _ = converse
    X, res = in_process
    pids = client.run(os.getpid)
    killed = []

    def progress(done, total):
        if done >= 1 and not killed:  # one batch finished: kill a worker process while others run
            pid = next(iter(pids.values()))
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    res2 = sweep(
        system, X, controllers=CONTROLLERS, basis=quadratic_basis(system.x), batch_size=3, warm_start=True,
        client=client, progress=progress,
    )  # fmt: skip
    assert killed
    assert res2.rows == res.rows  # the lost batch was recomputed elsewhere, from the same cold start
    client.wait_for_workers(2, timeout=60)  # the nanny restarted it


_CHILD = """
import sys, numpy as np
sys.path.insert(0, {tests!r})
import sweep_systems as ss
from reference_ocp import CollocationOptions, Controller, sweep
system, _, _ = ss.converse_sine()
sweep(system, ss.states(12, seed=5), controllers=[Controller("lqr", "lqr")], batch_size=2, table={table!r},
      estimate_error=False, options=CollocationOptions(degree=3, intervals=20, grading=100.0))
"""
COARSE = {"degree": 3, "intervals": 20, "grading": 100.0}


def test_killed_client_then_resume_gives_the_uninterrupted_table(tmp_path):
    system, _, _ = ss.converse_sine()
    full = tmp_path / "full.csv"
    opts = CollocationOptions(**COARSE)
    sweep(system, ss.states(12, seed=5), controllers=[Controller("lqr", "lqr")], batch_size=2, table=full,
          estimate_error=False, options=opts)  # fmt: skip
    part = tmp_path / "part.csv"
    code = _CHILD.format(tests=str(Path(__file__).parent), table=str(part))
    proc = subprocess.Popen([sys.executable, "-c", code], env=os.environ.copy())
    t0 = time.time()
    while time.time() - t0 < 120:
        if part.exists() and len(part.read_text().splitlines()) >= 3:  # header + at least one batch
            break
        if proc.poll() is not None:
            break
        time.sleep(0.02)
    proc.kill()
    proc.wait()
    kept = SweepTable(part, table_columns(2, 1, [Controller("lqr", "lqr")])).read()
    assert 2 <= len(kept) < 12, "the client must be killed mid-sweep"
    res = sweep(system, ss.states(12, seed=5), controllers=[Controller("lqr", "lqr")], batch_size=2, table=part,
                resume=True, estimate_error=False, options=opts)  # fmt: skip
    assert part.read_bytes() == full.read_bytes()
    assert [r["index"] for r in res.rows] == list(range(12))


def test_failed_solve_is_a_row_not_a_crash(tmp_path):
    system, _, _ = ss.converse_sine()
    opts = CollocationOptions(degree=3, intervals=20, grading=100.0, max_iter=1)
    res = sweep(system, ss.states(3), options=opts, controllers=[Controller("zero", "zero")], estimate_error=False,
                table=tmp_path / "t.csv")  # fmt: skip
    assert not res.success.any()
    assert all(s == "Maximum_Iterations_Exceeded" for s in res.status)
    assert np.isnan(res.value).all()
    st = res.statistics()
    assert st["failed"] == 3 and st["controllers"]["zero"]["eps_u"]["count"] == 0
    import pandas as pd

    df = pd.read_csv(tmp_path / "t.csv")
    assert len(df) == 3 and df["W_star"].isna().all() and (~df["success"]).all()


def test_bad_input_refused():
    system, _, _ = ss.converse_sine()
    with pytest.raises(ShapeError, match=r"states must have shape \(K, 2\)"):
        sweep(system, np.zeros((3, 3)))
    with pytest.raises(ParameterError, match="finite"):
        sweep(system, [[np.nan, 0.0]])
    with pytest.raises(ParameterError, match="needs basis"):
        sweep(system, [[1.0, 0.0]], controllers=[Controller("s", "sola", [1.0, 0.0, 1.0])])
    with pytest.raises(ShapeError, match="gain must be 1x2"):
        sweep(system, [[1.0, 0.0]], controllers=[Controller("k", "linear", np.ones((2, 2)))])
    with pytest.raises(ParameterError, match="distinct"):
        sweep(system, [[1.0, 0.0]], controllers=[Controller("a", "zero"), Controller("a", "lqr")])
    with pytest.raises(ParameterError, match="batch_size"):
        sweep(system, [[1.0, 0.0]], batch_size=0)
    with pytest.raises(ValueError, match="kind"):
        Controller("a", "pid")
