"""Any system, any controller (issue 23): a user's system file and Python/CasADi controllers through
``symheli sweep --system`` on a real 2-process Dask LocalCluster to a report with figures, checked against
the closed form V*(x) = x1²/2 + x2² of the Vamvoudakis–Lewis system and an independent DOP853 integration."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pandas as pd
import pytest
from scipy.integrate import solve_ivp

import symheli
from reference_ocp import Controller, sweep
from reference_ocp.sweep import ControlAffineProblem
from symheli.cli import main, write_sweep_report
from symheli.cli.system_file import load_system_file
from symheli.compiled import find_compiler
from symheli.errors import ParameterError, ShapeError

ROOT = Path(__file__).resolve().parents[1]
VL = ROOT / "tests" / "systems" / "vamvoudakis_lewis.py"
PNG = b"\x89PNG\r\n\x1a\n"


def v_star(x: np.ndarray) -> float:
    return 0.5 * x[0] ** 2 + x[1] ** 2


def u_star(x: np.ndarray) -> float:
    return -(np.cos(2 * x[0]) + 2) * x[1]


def cost_dop853(policy, x0: np.ndarray, horizon: float = 80.0) -> float:
    """∫₀^∞ x1² + x2² + u² dt of the VL system under ``policy`` (DOP853 to 80 s, where the state is < 1e-15)."""

    def rhs(t, z):
        x1, x2 = z[0], z[1]
        c = np.cos(2 * x1) + 2
        u = policy(z[:2])
        return [-x1 + x2, -0.5 * x1 - 0.5 * x2 * (1 - c**2) + c * u, x1**2 + x2**2 + u**2]

    sol = solve_ivp(rhs, (0.0, horizon), [x0[0], x0[1], 0.0], method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.success and np.abs(sol.y[:2, -1]).max() < 1e-12
    return float(sol.y[2, -1])


def test_cli_sweep_of_a_user_system_file_on_two_dask_workers(tmp_path):
    """The 'done when' of the issue: file + Python-callable controllers → 2 Dask worker processes → report."""
    out = tmp_path / "vl"
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    cmd = [sys.executable, "-m", "symheli", "sweep", "--system", str(VL), "--workers", "2", "--samples", "4",
           "--out", str(out), "--quiet"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=900)
    assert res.returncode == 0, res.stderr
    assert res.stdout.count("\n") == 1 and "4 of 4 samples solved" in res.stdout
    for name in ("report.md", "summary.json", "table.csv", "sweep.json", "ecdf.png", "eps_u_vs_state.png",
                 "states.png"):  # fmt: skip
        assert (out / name).is_file(), name
    for name in ("ecdf.png", "eps_u_vs_state.png", "states.png"):
        assert (out / name).read_bytes()[:8] == PNG
        assert f"]({name})" in (out / "report.md").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["workers"] == 2
    assert summary["counts"] == {"samples": 4, "succeeded": 4, "failed": 0, "failed_status": {}}
    assert [c["kind"] for c in summary["controllers"]] == ["callable", "callable", "lqr"]

    table = pd.read_csv(out / "table.csv")
    assert len(table) == 4
    for _, r in table.iterrows():
        x0 = np.array([r["x_0"], r["x_1"]])
        assert r["W_star"] == pytest.approx(v_star(x0), rel=1e-7, abs=1e-12)  # the closed form
        assert r["u_star_0"] == pytest.approx(u_star(x0), abs=1e-6)
        # the optimal controller (written by hand in the file): J/J* = 1, ε_u = 0 to the reference's accuracy
        assert r["eps_u_optimal"] < 1e-6
        assert r["ratio_optimal"] == pytest.approx(1.0, abs=1e-6)
        # half of u*: ε_u = |u*|/2 in closed form, J from an independent integration (DOP853 to 80 s)
        assert r["eps_u_half"] == pytest.approx(0.5 * abs(u_star(x0)), rel=1e-6, abs=1e-9)
        J_half = cost_dop853(lambda x: 0.5 * u_star(x), x0)
        assert r["J_half"] == pytest.approx(J_half, rel=1e-6)
        assert r["ratio_half"] == pytest.approx(J_half / v_star(x0), rel=1e-6)
    stats = summary["statistics"]["controllers"]["half"]
    ratios = np.array([cost_dop853(lambda x: 0.5 * u_star(x), np.array([r["x_0"], r["x_1"]]))
                       / v_star(np.array([r["x_0"], r["x_1"]])) for _, r in table.iterrows()])  # fmt: skip
    assert stats["ratio"]["sup"] == pytest.approx(ratios.max(), rel=1e-6)
    assert stats["ratio"]["p50"] == pytest.approx(np.percentile(ratios, 50), rel=1e-6)

    # resume: nothing is recomputed, the same table comes back; another file is refused
    res = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=900)
    assert res.returncode == 0, res.stderr
    assert pd.read_csv(out / "table.csv").equals(table)


def _vl_system() -> symheli.ControlAffine:
    x = ca.SX.sym("x", 2)
    c = ca.cos(2 * x[0]) + 2
    f = ca.vertcat(-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c**2))
    return symheli.ControlAffine(x, f, ca.vertcat(0, c), x[0] ** 2 + x[1] ** 2, [[1.0]])


def test_casadi_function_and_callable_controllers_in_process_with_tolerance(tmp_path):
    system = _vl_system()
    x = ca.SX.sym("x", 2)
    F = ca.Function("u_star", [x], [-(ca.cos(2 * x[0]) + 2) * x[1]])
    Ft = ca.Function("u_half_t", [x, ca.SX.sym("t")], [-0.5 * (ca.cos(2 * x[0]) + 2) * x[1]])
    ctl = [Controller("fun", F), Controller("fun_t", Ft), Controller("py", lambda x, t: [u_star(x)])]
    states = np.array([[0.6, -0.4], [-0.2, 0.5]])
    res = sweep(system, states, controllers=ctl, tol=1e-9, u_tol=1e-7, batch_size=1)
    assert res.success.all()
    assert all(r["tolerance_met"] for r in res.rows)
    np.testing.assert_allclose(res.value, [v_star(s) for s in states], rtol=1e-9)
    np.testing.assert_allclose(res.eps_u["fun"], 0.0, atol=1e-7)
    np.testing.assert_allclose(res.ratios["fun"], 1.0, atol=1e-7)
    np.testing.assert_allclose(res.costs["py"], res.costs["fun"], rtol=1e-12)  # same RK4, Python or CasADi loop
    J_half = [cost_dop853(lambda x: 0.5 * u_star(x), s) for s in states]
    np.testing.assert_allclose(res.costs["fun_t"], J_half, rtol=1e-6)

    out = write_sweep_report(res, tmp_path / "report", meta={"system": "vl", "set": "two states"})
    assert (out / "table.csv").is_file() and (out / "ecdf.png").read_bytes()[:8] == PNG
    summary = json.loads((out / "summary.json").read_text())
    assert summary["statistics"]["controllers"]["fun"]["ratio"]["count"] == 2
    assert summary["controllers"][0]["parameter"]["function"] == "u_star"
    assert "two states" in (out / "report.md").read_text()
    with pytest.raises(ParameterError, match="estimate_error"):
        sweep(system, states, controllers=ctl, tol=1e-9, estimate_error=False)
    with pytest.raises(ParameterError, match="tol"):
        sweep(system, states, controllers=ctl, tol=-1.0)


def test_a_compiled_c_controller_runs_in_the_compiled_rollout(tmp_path):
    """A controller in C (CasADi's C code of u*, compiled by gcc, loaded by casadi.external): the rollout
    calls the C function from CasADi's loop; it equals the closed form, also after a pickle round trip."""
    x = ca.SX.sym("x", 2)
    cg = ca.CodeGenerator("ustar.c")
    cg.add(ca.Function("ustar", [x], [-(ca.cos(2 * x[0]) + 2) * x[1]]))
    src = cg.generate(str(tmp_path) + os.sep)
    lib = tmp_path / "libustar.so"
    subprocess.run([find_compiler(), "-shared", "-fPIC", "-O2", "-o", str(lib), src, "-lm"], check=True)
    ext = ca.external("ustar", str(lib))
    ctl = pickle.loads(pickle.dumps(Controller("c", ext)))
    assert ctl.kind == "function"
    res = sweep(_vl_system(), [[0.7, -0.5]], controllers=[ctl], estimate_error=False)
    assert res.success.all()
    assert res.value[0] == pytest.approx(v_star(np.array([0.7, -0.5])), rel=1e-7)
    assert res.eps_u["c"][0] < 1e-6 and res.ratios["c"][0] == pytest.approx(1.0, abs=1e-6)


def test_controllers_pickle_and_refuse_bad_definitions():
    x = ca.SX.sym("x", 2)
    F = ca.Function("F", [x], [-x[1]])
    c = pickle.loads(pickle.dumps(Controller("f", F)))  # a CasADi Function serialises itself
    assert c.kind == "function" and float(c.parameter([1.0, 2.0])) == -2.0
    gain = 0.7
    c = pickle.loads(pickle.dumps(Controller("p", lambda x, t: [-gain * x[1]])))  # a lambda: cloudpickle
    assert c.kind == "callable" and c.parameter(np.array([0.0, 2.0]), 0.0) == [-1.4]
    assert Controller("p", F).digest == Controller("p", F).digest != Controller("q", F).digest
    with pytest.raises(ValueError, match="either as kind or as parameter"):
        Controller("a", F, F)
    with pytest.raises(ValueError, match="kind must be one of"):
        Controller("a", 3.0)
    with pytest.raises(ValueError, match=r"casadi\.Function"):
        Controller("a", "function", lambda x, t: x)
    with pytest.raises(ValueError, match="needs a callable"):
        Controller("a", "callable", 1.0)
    problem = ControlAffineProblem(_vl_system())
    with pytest.raises(ShapeError, match="must map x"):
        problem.controller_cost(Controller("bad", ca.Function("g", [ca.SX.sym("y", 3)], [0])), np.zeros(2))
    with pytest.raises(ShapeError, match="must return 1 values"):
        problem.controller_cost(Controller("bad", lambda x, t: [0.0, 0.0]), np.ones(2))


def test_a_system_file_is_loaded_and_pickled_by_value(tmp_path):
    spec = load_system_file(VL)
    assert spec.system.n == 2 and [c.name for c in spec.controllers] == ["optimal", "half", "lqr"]
    assert spec.bounds.tolist() == [[-1.0, 1.0], [-1.0, 1.0]] and spec.samples == 6
    X = spec.sample()
    assert X.shape == (6, 2) and (np.abs(X) <= 1).all()
    np.testing.assert_array_equal(X, spec.sample())  # seeded
    payload = pickle.dumps(spec.controllers[0])  # as Dask ships it: the callable inside by value (cloudpickle)
    code = (
        "import pickle, sys; c = pickle.loads(sys.stdin.buffer.read()); "
        "print(c.name, float(c.parameter([0.0, 2.0], 0.0)[0]))"
    )
    res = subprocess.run([sys.executable, "-c", code], input=payload, capture_output=True, cwd=tmp_path,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)  # fmt: skip
    assert res.returncode == 0, res.stderr.decode()
    assert res.stdout.decode().split() == ["optimal", "-6.0"]  # -(cos 0 + 2)·2, in a process without the file


@pytest.mark.parametrize(
    ("text", "word"),
    [
        ("x = 1\n", "must define system"),
        ("raise RuntimeError('boom')\n", "boom"),
        ("import casadi as ca, symheli\nx = ca.SX.sym('x')\nsystem = symheli.ControlAffine(x, -x, ca.SX(1), x**2, "
         "[[1.0]])\nbounds = [[1, 0]]\n", "bounds"),
        ("import casadi as ca, symheli\nx = ca.SX.sym('x')\nsystem = symheli.ControlAffine(x, -x, ca.SX(1), x**2, "
         "[[1.0]])\ncontrollers = [3]\n", "controllers"),
    ],
)
def test_bad_system_files_are_one_line_exit_2(tmp_path, capsys, text, word):
    f = tmp_path / "mine.py"
    f.write_text(text)
    assert main(["sweep", "--system", str(f), "--out", str(tmp_path / "o"), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and word in err and "mine.py" in err
    assert not (tmp_path / "o").exists()


def test_ocp_of_a_system_file(tmp_path, capsys):
    f = tmp_path / "sys1.py"
    f.write_text(
        "import casadi as ca, symheli\nx = ca.SX.sym('x')\n"
        "system = symheli.ControlAffine(x, -x, ca.SX(1), x**2, [[1.0]])\nx0 = [2.0]\n"
    )
    assert main(["ocp", "--system", str(f), "--out", str(tmp_path / "o")]) == 0
    data = json.loads((tmp_path / "o" / "ocp.json").read_text())
    assert data["value"] == pytest.approx((np.sqrt(2) - 1) * 4.0, rel=1e-8)  # Riccati: V = (√2 − 1) x²
    assert (tmp_path / "o" / "ocp.png").read_bytes()[:8] == PNG
    assert main(["ocp", "--system", str(f), "--time", "1", "--out", str(tmp_path / "p")]) == 2
    assert "--time" in capsys.readouterr().err
