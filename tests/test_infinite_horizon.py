"""Tests of reference_ocp.solve_infinite_horizon against problems with a known value.

Truths:

- Linear-quadratic problems: V*(x0) = x0ᵀ P x0 and u*(x0) = −R⁻¹BᵀP x0 with P the
  stabilising solution of the algebraic Riccati equation (scipy CARE).
- Nevistić & Primbs (1996), "Constrained nonlinear optimal control: a converse
  HJB approach", Caltech CDS TR 96-021, used by Vamvoudakis & Lewis (2010),
  Automatica 46(5) 878–888, Sec. 6.2: ẋ1 = −x1 + x2,
  ẋ2 = −½x1 − ½x2(1 − (cos 2x1 + 2)²) + (cos 2x1 + 2)u, Q = x1² + x2², R = 1,
  V* = ½x1² + x2², u* = −(cos 2x1 + 2) x2.
- A scalar system ẋ = x − x³ + u, Q = x², R = 1. For scalar systems the HJB
  equation ¼g²V'² − fV' − Q = 0 is quadratic in V' (the root that makes
  V positive definite is Sontag's universal formula, which is optimal in 1-D;
  Sontag 1989, Freeman & Kokotović 1996): V' = 2(f + x·sqrt((1 − x²)² + 1)),
  and with s = 1 − x²,
  V*(x) = x² − x⁴/2 − ½[s·sqrt(s² + 1) + asinh s] + ½[√2 + asinh 1],
  u* = −(x − x³ + x·sqrt((1 − x²)² + 1)).

Both closed forms are checked against the HJB equation in the tests below (the
gradient of V* by CasADi AD, the residual on a grid to round-off), so the truth
does not rest on the derivation.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

import symheli
from reference_ocp import (
    CollocationOptions,
    InfiniteHorizonOCP,
    InfiniteHorizonResult,
    solve_infinite_horizon,
)
from symheli.errors import IllPosedProblemError, ParameterError, ShapeError


# ------------------------------------------------------------- problems
def _nevistic_primbs():
    x = ca.SX.sym("x", 2)
    x1, x2 = x[0], x[1]
    c = ca.cos(2 * x1) + 2
    f = ca.vertcat(-x1 + x2, -0.5 * x1 - 0.5 * x2 * (1 - c**2))
    g = ca.vertcat(0, c)
    system = symheli.ControlAffine(x, f, g, x1**2 + x2**2, [[1.0]], name="nevistic_primbs")
    V = 0.5 * x1**2 + x2**2
    u = -c * x2
    return system, x, V, u


def _cubic():
    x = ca.SX.sym("x")
    system = symheli.ControlAffine(x, x - x**3, ca.SX(1), x**2, [[1.0]], name="cubic")
    s = 1 - x**2
    V = x**2 - x**4 / 2 - 0.5 * (s * ca.sqrt(s**2 + 1) + ca.asinh(s)) + 0.5 * (np.sqrt(2) + np.arcsinh(1))
    u = -(x - x**3 + x * ca.sqrt((1 - x**2) ** 2 + 1))
    return system, x, V, u


CLOSED_FORM = {
    "nevistic_primbs": (_nevistic_primbs, [[1.0, -1.0], [0.5, 0.8], [-2.0, 1.5], [3.0, -2.0]]),
    "cubic": (_cubic, [[-1.5], [-0.5], [0.7], [2.0]]),
}


@pytest.fixture(scope="module", params=sorted(CLOSED_FORM))
def closed_form(request):
    make, x0s = CLOSED_FORM[request.param]
    system, x, V, u = make()
    Vf = ca.Function("V", [x], [V])
    uf = ca.Function("u", [x], [u])
    return request.param, system, x, V, u, Vf, uf, InfiniteHorizonOCP(system), x0s


# ------------------------------------------------------------- truth checks
def test_closed_forms_satisfy_the_hjb_equation(closed_form):
    """0 = Q + ∇V·f − ¼∇V g R⁻¹ gᵀ∇Vᵀ and u* = −½R⁻¹gᵀ∇Vᵀ, with ∇V by AD."""
    _, system, x, V, u, *_ = closed_form
    dV = ca.jacobian(V, x)
    g = system.g
    hjb = system.Q + dV @ system.f - 0.25 * dV @ g @ ca.DM(system.R_inv) @ g.T @ dV.T
    ustar = -0.5 * ca.DM(system.R_inv) @ g.T @ dV.T
    check = ca.Function("check", [x], [hjb, ustar - u, V])
    rng = np.random.default_rng(3)
    pts = rng.uniform(-3.0, 3.0, size=(200, system.n))
    for p in pts:
        r, du, v = (float(z) for z in check(p))
        assert abs(r) < 1e-11 * max(1.0, v)
        assert abs(du) < 1e-11 * max(1.0, abs(v))
        assert v > 0.0


# ---------------------------------------------------------------- accuracy
def test_closed_form_value_and_control(closed_form):
    name, _, _, _, _, Vf, uf, problem, x0s = closed_form
    for x0 in x0s:
        res = problem.solve(x0, warm_start=False, estimate_error=False)
        assert res.success, res.message
        V, u = float(Vf(x0)), np.array(uf(x0)).ravel()
        assert res.value == pytest.approx(V, rel=1e-8), (name, x0)
        assert np.allclose(res.u0, u, atol=1e-6), (name, x0, res.u0, u)


def test_error_estimates_bound_the_actual_error(closed_form):
    """On every closed-form case: the estimate bounds the true error within a factor 10 (plus
    round-off at the IPOPT tolerance level), and the tolerance is met."""
    _, _, _, _, _, Vf, uf, problem, x0s = closed_form
    for x0 in x0s:
        res = problem.solve(x0, warm_start=False)
        assert isinstance(res, InfiniteHorizonResult)
        assert res.horizon_error.success and res.mesh_error.success
        assert res.success and res.tolerance_met, res.message
        V, u = float(Vf(x0)), np.array(uf(x0)).ravel()
        assert abs(res.value - V) <= 10 * res.value_error + 1e-12 * V
        assert np.max(np.abs(res.u0 - u)) <= 10 * res.u0_error + 1e-10
        assert res.value_error < 1e-9 * V and res.u0_error < 1e-6
        assert "estimated error" in res.message
        assert res.lqr_value == pytest.approx(float(np.asarray(x0) @ res.P @ np.asarray(x0)))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_linear_quadratic_matches_care(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 5)), int(rng.integers(1, 3))
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    Lq = rng.normal(size=(n, n))
    Qm = Lq @ Lq.T + 0.1 * np.eye(n)
    Lr = rng.normal(size=(m, m))
    Rm = Lr @ Lr.T + 0.5 * np.eye(m)
    x = ca.SX.sym("x", n)
    system = symheli.ControlAffine(x, ca.DM(A) @ x, B, x.T @ Qm @ x, Rm, name=f"lq{seed}")
    P = sla.solve_continuous_are(A, B, Qm, Rm)
    x0 = rng.normal(size=n)
    # odd seeds also exercise the fast-build mode (interval expanded, map kept in MX)
    opts = CollocationOptions(intervals=80, grading=1000.0, expand="nlp" if seed % 2 == 0 else "interval")
    res = solve_infinite_horizon(system, x0, options=opts, estimate_error=False)
    assert res.success, res.message
    assert res.value == pytest.approx(x0 @ P @ x0, rel=1e-8)
    assert np.allclose(res.u0, -np.linalg.solve(Rm, B.T @ P @ x0), atol=1e-7)
    assert np.allclose(res.value_gradient, 2 * P @ x0, atol=1e-7)


def test_long_horizon_without_terminal_cost():
    """With terminal='none' the horizon alone must make the tail negligible."""
    x = ca.SX.sym("x", 2)
    A = np.array([[0.0, 1.0], [-1.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    system = symheli.ControlAffine(x, ca.DM(A) @ x, B, ca.sumsqr(x), [[1.0]])
    P = sla.solve_continuous_are(A, B, np.eye(2), np.eye(1))
    opts = CollocationOptions(intervals=80, grading=1000.0, horizon=40.0)
    res = solve_infinite_horizon(system, [1.0, 0.0], options=opts, terminal="none")
    assert res.success and "terminal" not in res.message
    assert res.value == pytest.approx(P[0, 0], rel=1e-8)
    assert res.horizon_error.value < 1e-8


def test_trajectory_polynomials_satisfy_the_dynamics():
    """x(t), u(t) from the result: ẋ (by the polynomial's own finite difference)
    equals f(x) + g(x)u at off-node times, and the state decays to 0."""
    system, *_ = _nevistic_primbs()
    res = solve_infinite_horizon(system, [1.0, -1.0], estimate_error=False)
    t = np.linspace(0.05, 3.0, 37) + 1e-3
    eps = 1e-5
    xdot = (res.state(t + eps) - res.state(t - eps)) / (2 * eps)
    rhs = np.array(system.dynamics.map(t.size)(res.state(t), res.control(t), np.zeros((0, t.size))))
    assert np.allclose(xdot, rhs, atol=1e-6)
    assert np.linalg.norm(res.state(res.horizon)) < 1e-5


def test_estimate_error_can_be_switched_off():
    system, *_ = _cubic()
    res = solve_infinite_horizon(system, [1.0], estimate_error=False)
    assert res.horizon_error is None and res.mesh_error is None and np.isnan(res.value_error)


def test_warm_start_same_value_fewer_iterations():
    system, *_ = _nevistic_primbs()
    problem = InfiniteHorizonOCP(system, CollocationOptions(intervals=40, grading=200.0))
    cold = problem.solve([3.0, -2.0], warm_start=False, estimate_error=False)
    warm = problem.solve([3.0, -2.0], warm_start=True, estimate_error=False)
    assert warm.warm_started
    assert warm.value == pytest.approx(cold.value, rel=1e-9)
    assert warm.iterations < cold.iterations


# ------------------------------------------------------ failures, refusals
def test_non_converged_run_is_reported():
    system, *_ = _nevistic_primbs()
    res = solve_infinite_horizon(system, [3.0, -2.0], options=CollocationOptions(intervals=20, max_iter=1))
    assert res.success is False and res.status == "Maximum_Iterations_Exceeded"
    assert res.horizon_error is None  # no error estimate of a failed solve


def test_bad_input_refused():
    system, *_ = _nevistic_primbs()
    with pytest.raises(ShapeError, match="x0 has the wrong length; expected 2, got 3"):
        solve_infinite_horizon(system, [1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match="x0 must be finite"):
        solve_infinite_horizon(system, [1.0, np.inf])
    with pytest.raises(ShapeError, match="ControlAffine"):
        solve_infinite_horizon("not a system", [1.0])
    with pytest.raises(ParameterError, match="terminal"):
        InfiniteHorizonOCP(system, terminal="quadratic")


def test_non_equilibrium_and_parametrised_systems_refused():
    x = ca.SX.sym("x")
    shifted = symheli.ControlAffine(x, 1 - x, ca.SX(1), x**2, [[1.0]])
    with pytest.raises(IllPosedProblemError, match="equilibrium"):
        solve_infinite_horizon(shifted, [1.0])
    p = ca.SX.sym("p")
    param = symheli.ControlAffine(x, -p * x, ca.SX(1), x**2, [[1.0]], p=p)
    with pytest.raises(ShapeError, match="np = 1"):
        solve_infinite_horizon(param, [1.0])
