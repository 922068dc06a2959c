"""Tests of reference_ocp.adaptive: ground truth to a requested tolerance.

Truths: closed-form value functions of slowly decaying systems built by the
converse-HJB method (:func:`reference_ocp.validation.slow_decay_problems`; the
HJB equation is checked here with ∇V from CasADi AD, to round-off on a grid,
together with its first derivative), and the Riccati differential equation of
a scalar LQ problem for the truncation error of a finite window.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import symheli
from reference_ocp import CollocationOptions, InfiniteHorizonOCP, solve_infinite_horizon
from reference_ocp.adaptive import TOLERANCE_NOT_MET, ToleranceOptions, local_defect, solve_to_tolerance
from reference_ocp.validation import slow_decay_problems
from symheli.errors import ParameterError

PROBLEMS = {p.name: p for p in slow_decay_problems()}


@pytest.fixture(scope="module")
def built():
    """One InfiniteHorizonOCP per problem (reused across states, as a user would)."""
    return {name: InfiniteHorizonOCP(p.system) for name, p in PROBLEMS.items()}


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_slow_decay_closed_forms_satisfy_the_hjb_equation(name):
    p = PROBLEMS[name]
    res, ures = p.hjb_residual(), p.control_residual()
    check = ca.Function("check", [p.x], [res, ca.jacobian(res, p.x), ures, p.V])
    rng = np.random.default_rng(5)
    for x in rng.uniform(-40.0, 40.0, size=(300, p.system.n)):
        r, dr, du, v = (np.array(z, dtype=float).ravel() for z in check(x))
        assert abs(r[0]) < 1e-13 * max(1.0, v[0])
        assert np.max(np.abs(dr)) < 1e-12
        assert np.max(np.abs(du)) < 1e-13
        assert v[0] > 0.0
    assert float(np.array(check(np.zeros(p.system.n))[3]).ravel()[0]) == 0.0


#: The two longest runs (~10-30 s on a loaded 2-core machine: 3 horizon doublings / 5 mesh refinements).
SLOW_CASES = {("log_scalar", 12.0), ("log_planar", 15.0)}


def _cases():
    out = []
    for name, p in sorted(PROBLEMS.items()):
        for x0 in p.states:
            marks = [pytest.mark.slow] if (name, x0[0]) in SLOW_CASES else []
            out.append(pytest.param(name, x0, id=f"{name}-{x0}", marks=marks))
    return out


@pytest.mark.parametrize(("name", "x0"), _cases())
def test_fixed_horizon_misses_and_adaptation_reaches_tol(built, name, x0):
    """The default fixed transcription misses 1e-8 here; with tol=1e-8 the result is within 1e-8
    relative of V*, says so, and its estimate bounds the true error within a factor 10."""
    p, problem = PROBLEMS[name], built[name]
    V = float(ca.Function("V", [p.x], [p.V])(x0))
    u = np.array(ca.Function("u", [p.x], [p.u])(x0)).ravel()
    plain = problem.solve(x0, warm_start=False, estimate_error=False)
    assert plain.success  # IPOPT converged: the old "success" that misses the truth
    assert abs(plain.value - V) > 1e-8 * V
    res = problem.solve(x0, warm_start=False, tol=1e-8)
    assert res.success and res.tolerance_met, res.message
    assert res.status != TOLERANCE_NOT_MET
    assert abs(res.value - V) <= 1e-8 * V
    assert abs(res.value - V) <= 10 * res.value_error + 1e-12 * V
    assert np.max(np.abs(res.u0 - u)) <= 1e-6
    assert np.max(np.abs(res.u0 - u)) <= 10 * res.u0_error + 1e-10
    assert res.value_error <= 1e-8 * V and res.u0_error <= 1e-6
    steps = res.refinements
    assert steps[-1]["action"] == "met" and len(steps) >= 1
    assert steps[-1]["horizon"] == res.horizon and steps[-1]["intervals"] == res.intervals
    assert "tolerance met" in res.message


def test_caps_hit_is_reported_never_a_silent_pass(built):
    p, problem = PROBLEMS["log_scalar"], built["log_scalar"]
    for opts in (ToleranceOptions(max_refinements=0), ToleranceOptions(max_horizon_factor=1.5),
                 ToleranceOptions(max_intervals=200)):
        res = problem.solve(p.states[1], warm_start=False, adaptive=opts)
        assert res.success is False and res.status == TOLERANCE_NOT_MET, opts
        assert res.tolerance_met is False
        assert res.value_error > 1e-8 * abs(res.value)  # the achieved estimate is reported
        assert "tolerance not met" in res.message
    # the same problem with the caps lifted meets it (the cap was the reason)
    assert problem.solve(p.states[1], warm_start=False).tolerance_met


def test_mesh_refinement_path_on_a_coarse_mesh():
    """A coarse degree-3 mesh: the loop splits intervals (Dörfler marking of the local defect)
    until the Richardson estimate meets tol, and the value is then within tol of V*."""
    p = PROBLEMS["log_scalar"]
    x0 = [3.0]
    V = float(ca.Function("V", [p.x], [p.V])(x0))
    res = solve_infinite_horizon(p.system, x0, options=CollocationOptions(degree=3, intervals=20, grading=100.0))
    assert res.success and res.tolerance_met, res.message
    assert any(s["action"].startswith("split") for s in res.refinements)
    assert res.intervals > 40 and res.degree == 3
    assert abs(res.value - V) <= 1e-8 * V
    assert abs(res.value - V) <= 10 * res.value_error
    mesh_steps = [s["mesh_value"] for s in res.refinements]
    assert mesh_steps[-1] < mesh_steps[0]


def test_local_defect_marks_where_the_solution_is_under_resolved():
    """The defect indicator is large on the coarse far part of a uniform mesh and small where
    the decayed solution is flat."""
    p = PROBLEMS["sqrt_scalar"]
    problem = InfiniteHorizonOCP(p.system, CollocationOptions(degree=3, intervals=30, grading=1.0, horizon=60.0))
    res = problem.solve([20.0], estimate_error=False, warm_start=False)
    eta = local_defect(problem.ocp, res)
    assert eta.shape == (30,) and np.all(np.isfinite(eta)) and np.all(eta >= 0)
    # the state reaches the origin near t ≈ 26 s; intervals after 45 s hold a decayed, smooth solution
    t_mid = 0.5 * (problem.ocp.mesh[:-1] + problem.ocp.mesh[1:])
    assert eta[t_mid > 45].max() < 1e-3 * eta.max()


def test_tail_estimate_measures_truncation_riccati():
    """Scalar LQ without terminal cost on a short window: the true truncation error is
    (P∞ − p(0; T)) x0² with p the Riccati ODE solution; the tail estimate matches it."""
    a, b, q, r = 0.3, 1.0, 1.0, 1.0
    x = ca.SX.sym("x")
    system = symheli.ControlAffine(x, a * x, ca.SX(b), q * x**2, [[r]], name="lq_short")
    P_inf = r * (a + np.sqrt(a**2 + b**2 * q / r)) / b**2
    T = 3.0
    # ṗ = −(2ap + q − b²p²/r) backward from p(T) = 0
    sol = solve_ivp(lambda t, p: -(2 * a * p + q - b**2 * p**2 / r), [T, 0.0], [0.0], rtol=1e-12, atol=1e-14)
    p0 = float(sol.y[0, -1])
    x0 = 1.5
    true = (P_inf - p0) * x0**2
    opts = CollocationOptions(intervals=40, grading=20.0, horizon=T)
    problem = InfiniteHorizonOCP(system, opts, terminal="none")
    res = problem.solve([x0], adaptive=ToleranceOptions(max_refinements=0))
    assert res.status == TOLERANCE_NOT_MET  # a 3 s window cannot meet 1e-8
    # V∞(x0) ≤ V_T(x0) + V∞(x_T(T)) (principle of optimality, Φ = 0): the tail solve bounds the
    # truncation from above; the window's own trajectory ends higher than the optimal one, so the
    # bound is loose by a small factor, never by 10
    est = res.horizon_error.value
    assert true <= est <= 5.0 * true, (est, true)
    assert res.value == pytest.approx(p0 * x0**2, rel=1e-9)  # the reported (window) value itself
    # and the loop, given room, reaches the infinite-horizon value
    full = problem.solve([x0], tol=1e-9)
    assert full.tolerance_met and full.value == pytest.approx(P_inf * x0**2, rel=1e-9)


def test_doubling_method_is_an_option():
    p = PROBLEMS["log_scalar"]
    x0 = p.states[0]
    V = float(ca.Function("V", [p.x], [p.V])(x0))
    res = solve_infinite_horizon(p.system, x0, adaptive=ToleranceOptions(horizon_method="doubling"))
    assert res.tolerance_met and res.tolerance["horizon_method"] == "doubling"
    assert abs(res.value - V) <= 1e-8 * V


def test_failed_ipopt_solve_keeps_ipopt_status():
    p = PROBLEMS["log_planar"]
    res = solve_infinite_horizon(p.system, p.states[0], options=CollocationOptions(intervals=20, max_iter=1))
    assert res.success is False and res.status == "Maximum_Iterations_Exceeded"
    assert res.tolerance_met is False and res.horizon_error is None


def test_collocation_level_api_with_a_time_varying_problem():
    """solve_to_tolerance on a plain CollocationOCP (explicit time, no terminal cost): the value of
    ∫ e^{−t}(x² + u²) with ẋ = u meets tol against the Riccati truth of the discounted problem."""
    from reference_ocp import CollocationOCP

    x, u, t = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("t")
    F = ca.Function("F", [x, u, t], [u])
    L = ca.Function("L", [x, u, t], [ca.exp(-t) * (x**2 + u**2)])
    ocp = CollocationOCP(F, L, 1, 1, CollocationOptions(intervals=20, horizon=4.0, grading=5.0))
    # V(x, t) = p e^{−t} x²: the HJB −V_t = min_u e^{−t}(x² + u²) + V_x u gives u = −px, p = 1 − p²
    p_true = (np.sqrt(5.0) - 1.0) / 2.0
    res = solve_to_tolerance(ocp, np.array([2.0]), 0.5, options=ToleranceOptions(tol=1e-9))
    assert res.success and res.tolerance_met, res.message
    assert res.value == pytest.approx(p_true * np.exp(-0.5) * 4.0, rel=1e-9)
    assert res.horizon > 4.0  # the window of 4 s was too short for 1e-9 and was doubled


@pytest.mark.parametrize(
    ("field", "value"),
    [("tol", 0.0), ("tol", -1.0), ("u_tol", float("nan")), ("max_horizon_factor", 0.5), ("max_intervals", 0),
     ("max_refinements", -1), ("safety", 0.5), ("marking", 0.0), ("marking", 1.5), ("horizon_method", "map"),
     ("tol", True)],
)
def test_tolerance_options_refuse_invalid_values_naming_the_field(field, value):
    with pytest.raises(ParameterError, match=field):
        ToleranceOptions(**{field: value})


def test_solve_refuses_bad_adaptive_argument():
    p = PROBLEMS["log_scalar"]
    with pytest.raises(ParameterError, match="adaptive must be a ToleranceOptions"):
        solve_infinite_horizon(p.system, [1.0], adaptive={"tol": 1e-8})
    with pytest.raises(ParameterError, match="tol"):
        solve_infinite_horizon(p.system, [1.0], tol=-1e-8)


def test_report_settings_tolerance_keys_validated_and_round_trip():
    import dataclasses

    from symheli.scenario import ReportSettings, Scenario, load_scenario

    rs = ReportSettings()
    assert (rs.tol, rs.u_tol) == (1e-8, 1e-6)
    for key, bad in (("tol", 0.0), ("tol", "1e-8"), ("u_tol", -1.0), ("u_tol", float("inf"))):
        with pytest.raises(ParameterError, match=key):
            ReportSettings(**{key: bad})
    sc = load_scenario("small")
    sc2 = sc.replace(report=dataclasses.replace(sc.report, tol=1e-7, u_tol=1e-5))
    back = Scenario.from_dict(sc2.to_dict())
    assert (back.report.tol, back.report.u_tol) == (1e-7, 1e-5)


@pytest.mark.slow
def test_bench_tolerance_quick_runs():
    """Smoke test of benchmarks/bench_tolerance.py in its quick size (no timing assertions)."""
    from benchmarks.bench_tolerance import bench_tolerance

    r = bench_tolerance(quick=True)
    d = r["default_problem"]
    assert d["tolerance_met"] and d["refinements"] == 0 and d["value_rel_error_true"] < 1e-8
    assert set(d["times_s"]) == {"bare", "previous_estimate", "adaptive"}
    row = r["slow_decay"][0]
    assert row["fixed"]["rel_error"] > 1e-8
    for method in ("tail", "doubling"):
        assert row[method]["tolerance_met"] and row[method]["rel_error"] <= 1e-8
    assert row["time_map"] and np.isfinite(row["time_map"][0]["build_s"])
    from benchmarks.bench_tolerance import markdown_lines

    md = "\n".join(markdown_lines(r))  # the report section, from this real result
    assert f"| {row['problem']} | (" in md and "| bare solve (no estimate) |" in md and "nan" not in md.lower()


@pytest.mark.parametrize("case", range(4))
def test_estimates_bound_the_true_error_on_the_lq_cases(case):
    """The validation's LQ problems (truth: scipy CARE): tol met, true error within 10× the estimate."""
    import scipy.linalg as sla

    from reference_ocp.validation import _lq_system, lq_cases

    name, A, B, Q, R, states = lq_cases()[case]
    P = sla.solve_continuous_are(A, B, Q, R)
    problem = InfiniteHorizonOCP(_lq_system(case, A, B, Q, R))
    for x0 in states:
        x0 = np.asarray(x0, dtype=float)
        res = problem.solve(x0, warm_start=False)
        V, u = float(x0 @ P @ x0), -np.linalg.solve(R, B.T @ P @ x0)
        assert res.success and res.tolerance_met, (name, res.message)
        assert abs(res.value - V) <= 10 * res.value_error + 1e-12 * V, name
        assert np.max(np.abs(res.u0 - u)) <= 10 * res.u0_error + 1e-10, name
