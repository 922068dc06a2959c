"""Tests of reference_ocp.collocation / scheme / options against independent truth.

Truths used: exact polynomial calculus (scheme matrices), the scalar algebraic
Riccati equation (the finite-horizon LQ problem with terminal cost P∞x² has
the value P∞x0² and the trajectory x0·e^{(a − bK)t} for every horizon), the
declared order 2s − 1 of Radau IIA (2s of Gauss) at the mesh points, an exact
time-shift identity of discounted problems, and the closed-form value of a
saturated scalar problem (HJB solved by hand, see the test).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

from reference_ocp import (
    CollocationOCP,
    CollocationOptions,
    CollocationScheme,
    graded_mesh,
    lagrange_basis,
)
from symheli.errors import ParameterError, ShapeError

# Scalar LQ problem ẋ = a x + b u, cost ∫ q x² + r u² with terminal P∞ x(T)².
A_, B_, Q_, R_ = 0.5, 1.0, 1.0, 1.0
P_INF = R_ * (A_ + np.sqrt(A_**2 + B_**2 * Q_ / R_)) / B_**2
K_INF = B_ * P_INF / R_
LAM = A_ - B_ * K_INF


def _scalar_lq(**opts) -> CollocationOCP:
    x, u, t = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("t")
    F = ca.Function("F", [x, u, t], [A_ * x + B_ * u], ["x", "u", "t"], ["xdot"])
    L = ca.Function("L", [x, u, t], [Q_ * x**2 + R_ * u**2], ["x", "u", "t"], ["L"])
    Phi = ca.Function("Phi", [x], [P_INF * x**2], ["x"], ["V"])
    return CollocationOCP(F, L, 1, 1, CollocationOptions(**opts), Phi)


def _pendulum(**opts) -> CollocationOCP:
    """Damped pendulum swing-down, nonlinear: several IPOPT iterations from a cold start."""
    x, u, t = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("t")
    F = ca.Function("F", [x, u, t], [ca.vertcat(x[1], -ca.sin(x[0]) - 0.1 * x[1] + u)])
    L = ca.Function("L", [x, u, t], [x[0] ** 2 + x[1] ** 2 + u**2])
    return CollocationOCP(F, L, 2, 1, CollocationOptions(**opts))


# ----------------------------------------------------------------- options
def test_options_defaults_and_ipopt_merge():
    o = CollocationOptions(horizon=3.0, ipopt={"linear_solver": "mumps"})
    assert (o.scheme, o.degree, o.tol, o.print_level) == ("radau", 5, 1e-12, 0)
    assert o.ipopt_options["linear_solver"] == "mumps" and o.ipopt_options["tol"] == 1e-12
    hash(o)  # frozen and hashable


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("scheme", "chebyshev"),
        ("degree", 0),
        ("degree", 10),
        ("degree", 2.0),
        ("degree", True),
        ("intervals", 0),
        ("horizon", -1.0),
        ("horizon", float("inf")),
        ("grading", 0.5),
        ("tol", 0.0),
        ("max_iter", -1),
        ("print_level", 13),
        ("warm_start", 1),
        ("expand", True),
        ("ipopt", {"tol": 1e-3}),
        ("ipopt", {3: 1}),
    ],
)
def test_options_refuse_invalid_values_naming_the_field(field, value):
    with pytest.raises(ParameterError, match=field if field != "ipopt" else "ipopt|tol"):
        CollocationOptions(**{field: value})


def test_options_refuse_unknown_fields():
    with pytest.raises(TypeError, match="nintervals"):
        CollocationOptions(nintervals=3)
    with pytest.raises(TypeError, match="nintervals"):
        CollocationOptions().replace(nintervals=3)


def test_graded_mesh_ratio_and_end():
    tau = graded_mesh(10.0, 20, 50.0)
    h = np.diff(tau)
    assert tau[0] == 0.0 and tau[-1] == 10.0
    assert h[-1] / h[0] == pytest.approx(50.0, rel=1e-12)
    assert np.allclose(h[1:] / h[:-1], 50.0 ** (1 / 19), rtol=1e-12)
    with pytest.raises(ParameterError, match="horizon"):
        CollocationOptions().mesh()


# ------------------------------------------------------------------ scheme
@pytest.mark.parametrize("name", ["radau", "legendre"])
@pytest.mark.parametrize("d", [1, 2, 3, 5, 7])
def test_scheme_matrices_are_exact_on_polynomials(name, d):
    s = CollocationScheme(name, d)
    tau = np.concatenate(([0.0], s.nodes))
    for k in range(d + 1):  # derivative and end value exact to degree d
        assert np.allclose((tau**k) @ s.C, k * s.nodes ** max(k - 1, 0) * (k > 0), atol=1e-12)
        assert (tau**k) @ s.D == pytest.approx(1.0, abs=1e-12)
    exact = 2 * d - 2 if name == "radau" else 2 * d - 1
    for k in range(exact + 1):  # quadrature exact to degree 2d−2 (Radau) / 2d−1 (Gauss)
        assert s.b @ s.nodes**k == pytest.approx(1.0 / (k + 1), abs=1e-13)
    assert s.order == (2 * d - 1 if name == "radau" else 2 * d)
    assert np.allclose(lagrange_basis(s.nodes, s.nodes), np.eye(d), atol=1e-14)


# --------------------------------------------------------------- accuracy
@pytest.mark.parametrize("scheme", ["radau", "legendre"])
def test_lq_value_control_and_trajectory_match_riccati(scheme):
    ocp = _scalar_lq(scheme=scheme, degree=5, intervals=40, horizon=6.0, grading=20.0)
    res = ocp.solve([1.3])
    assert res.success, res.message
    assert res.value == pytest.approx(P_INF * 1.3**2, rel=1e-11)
    assert res.u0[0] == pytest.approx(-K_INF * 1.3, abs=1e-9)
    assert res.value_gradient[0] == pytest.approx(2 * P_INF * 1.3, rel=1e-9)
    # The polynomials, not a linear interpolation: off-node times are accurate too.
    t = np.linspace(0.0, 6.0, 97)
    assert np.allclose(res.state(t)[0], 1.3 * np.exp(LAM * t), atol=1e-9)
    assert np.allclose(res.control(t)[0], -K_INF * 1.3 * np.exp(LAM * t), atol=1e-8)
    with pytest.raises(ValueError, match="window"):
        res.state(7.0)


def test_multivariable_lq_with_random_system():
    rng = np.random.default_rng(7)
    n, m = 4, 2
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    Qm = np.diag(rng.uniform(0.5, 2.0, n))
    Rm = np.diag(rng.uniform(0.5, 2.0, m))
    P = sla.solve_continuous_are(A, B, Qm, Rm)
    x, u, t = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("t")
    F = ca.Function("F", [x, u, t], [A @ x + B @ u])
    L = ca.Function("L", [x, u, t], [x.T @ Qm @ x + u.T @ Rm @ u])
    Phi = ca.Function("Phi", [x], [x.T @ P @ x])
    ocp = CollocationOCP(F, L, n, m, CollocationOptions(intervals=50, horizon=5.0, grading=30.0), Phi)
    x0 = rng.normal(size=n)
    res = ocp.solve(x0)
    assert res.value == pytest.approx(x0 @ P @ x0, rel=1e-10)
    assert np.allclose(res.u0, -np.linalg.solve(Rm, B.T @ P @ x0), atol=1e-8)


@pytest.mark.parametrize(("scheme", "degree"), [("radau", 1), ("radau", 2), ("radau", 3), ("legendre", 2)])
def test_mesh_refinement_shows_declared_order(scheme, degree):
    """Uniform mesh, finite horizon: the state error at the mesh points and the
    value error decay like N^(−order), order 2s − 1 (Radau IIA) or 2s (Gauss)."""
    Ns = np.array([8, 16, 32]) if degree < 3 else np.array([4, 8, 16])
    xerr, verr = [], []
    for N in Ns:
        res = _scalar_lq(scheme=scheme, degree=degree, intervals=int(N), horizon=4.0).solve([1.0])
        assert res.success
        xerr.append(np.max(np.abs(res.x_mesh[0] - np.exp(LAM * res.t_mesh))))
        verr.append(abs(res.value - P_INF))
    order = CollocationScheme(scheme, degree).order
    x_slope = -np.polyfit(np.log(Ns), np.log(xerr), 1)[0]
    assert x_slope == pytest.approx(order, abs=0.25)
    if scheme == "radau":  # (Gauss reproduces this value exactly: a quadratic invariant)
        v_slope = -np.polyfit(np.log(Ns), np.log(verr), 1)[0]
        assert v_slope == pytest.approx(order, abs=0.25)


def test_time_and_parameters_enter_as_nlp_parameters():
    """Discounted problem: V(x0, t0) = e^{−δ t0} V(x0, 0) exactly (time shift), and
    the parameter p (here the drift a) changes the Riccati value without a rebuild."""
    delta = 0.3
    x, u, t, p = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("t"), ca.SX.sym("p")
    F = ca.Function("F", [x, u, t, p], [p * x + u])
    L = ca.Function("L", [x, u, t, p], [ca.exp(-delta * t) * (x**2 + u**2)])
    Pd = p - delta / 2 + ca.sqrt((p - delta / 2) ** 2 + 1)  # discounted Riccati root
    Phi = ca.Function("Phi", [x, t, p], [ca.exp(-delta * t) * Pd * x**2])
    ocp = CollocationOCP(F, L, 1, 1, CollocationOptions(intervals=40, horizon=8.0, grading=10.0), Phi)
    for a in (0.5, -0.2):
        r0 = ocp.solve([1.0], 0.0, p=[a])
        r1 = ocp.solve([1.0], 2.0, p=[a])
        assert r0.success and r1.success
        assert r1.value == pytest.approx(np.exp(-2.0 * delta) * r0.value, rel=1e-10)
        # discounted LQ: P solves 2(a − δ/2)P − P² + 1 = 0
        ad = a - delta / 2
        assert r0.value == pytest.approx(ad + np.sqrt(ad**2 + 1), rel=1e-10)
        assert r1.t_mesh[0] == 2.0 and r1.state(2.0)[0] == 1.0
    assert ocp.solver is not None  # one solver served all four solves
    with pytest.raises(ShapeError, match="p is required"):
        ocp.solve([1.0])


def test_control_bounds_saturated_problem():
    """ẋ = u, |u| ≤ ½, cost ∫ x² + u²: for x > ½ the HJB x² + min_u(u² + V'u) = 0 gives
    u = −½ and V' = 2x² + ½; for x ≤ ½, V = x². So V(2) = ¼ + (2/3)(8 − ⅛) + ½·(3/2) = 6.25."""
    x, u, t = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("t")
    F = ca.Function("F", [x, u, t], [u])
    L = ca.Function("L", [x, u, t], [x**2 + u**2])
    Phi = ca.Function("Phi", [x], [x**2])
    opts = CollocationOptions(intervals=120, horizon=20.0, grading=5.0)
    ocp = CollocationOCP(F, L, 1, 1, opts, Phi, u_bounds=([-0.5], [0.5]))
    res = ocp.solve([2.0])
    assert res.success, res.message
    assert res.value == pytest.approx(6.25, rel=1e-5)
    assert res.u0[0] == pytest.approx(-0.5, abs=1e-7)
    assert np.all(res.u_colloc >= -0.5 - 1e-7)
    warm = ocp.solve([2.0])
    assert warm.warm_started and warm.value == pytest.approx(res.value, rel=1e-9)
    assert warm.iterations < res.iterations


# ----------------------------------------------------------- warm start
def test_warm_start_same_value_fewer_iterations():
    ocp = _pendulum(intervals=60, horizon=10.0, grading=5.0)
    cold = ocp.solve([2.5, 0.0], warm_start=False)
    warm = ocp.solve([2.5, 0.0], warm_start=True)
    assert cold.success and warm.success and warm.warm_started and not cold.warm_started
    assert warm.value == pytest.approx(cold.value, rel=1e-9)
    assert warm.iterations < cold.iterations
    # a result of this problem as an explicit guess is used exactly (primal-dual)
    again = ocp.solve([2.5, 0.0], guess=cold)
    assert again.warm_started and again.iterations <= warm.iterations + 1
    # a result of another problem (other mesh) is sampled through its polynomials
    other = _pendulum(intervals=30, horizon=10.0).solve([2.5, 0.0], guess=cold)
    assert other.success and other.iterations < cold.iterations


def test_callable_guess_and_its_shape_check():
    ocp = _pendulum(intervals=20, horizon=5.0)
    res = ocp.solve([1.0, 0.0], guess=(lambda t: np.vstack([np.exp(-t), -np.exp(-t)]), np.zeros_like))
    assert res.success
    with pytest.raises(ShapeError, match="x_fn"):
        ocp.solve([1.0, 0.0], guess=(lambda t: np.exp(-t), lambda t: np.zeros((1, t.size))))


# --------------------------------------------------- failures and refusals
def test_non_converged_run_is_a_result_not_an_exception():
    ocp = _pendulum(intervals=30, horizon=10.0, max_iter=1)
    res = ocp.solve([2.5, 0.0])
    assert res.success is False
    assert res.status == "Maximum_Iterations_Exceeded"
    assert "Maximum_Iterations_Exceeded" in res.message and res.iterations == 1


def test_bad_input_is_refused_naming_the_argument():
    ocp = _scalar_lq(intervals=4, horizon=1.0)
    with pytest.raises(ShapeError, match=r"x0 has the wrong length; expected 1, got 2"):
        ocp.solve([1.0, 2.0])
    with pytest.raises(ParameterError, match="x0 must be finite"):
        ocp.solve([np.nan])
    with pytest.raises(ParameterError, match="t0"):
        ocp.solve([1.0], float("inf"))
    x, u, t = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("t")
    F = ca.Function("F", [x, u, t], [x])
    L = ca.Function("L", [x, u, t], [ca.sumsqr(x)])
    opts = CollocationOptions(intervals=4, horizon=1.0)
    with pytest.raises(ShapeError, match=r"F input 0 \(x\) has the wrong shape; expected \(3, 1\)"):
        CollocationOCP(F, L, 3, 1, opts)
    with pytest.raises(ShapeError, match="L output 0"):
        CollocationOCP(F, ca.Function("L", [x, u, t], [x]), 2, 1, opts)
    with pytest.raises(ShapeError, match="inputs"):
        CollocationOCP(ca.Function("F", [x, u], [x]), L, 2, 1, opts)
    with pytest.raises(ParameterError, match="horizon"):
        CollocationOCP(F, L, 2, 1, CollocationOptions())
    with pytest.raises(ParameterError, match="mesh"):
        CollocationOCP(F, L, 2, 1, opts, mesh=[0.0, 1.0, 0.5])
    with pytest.raises(ShapeError, match="u_bounds lower bound has the wrong length"):
        CollocationOCP(F, L, 2, 1, opts, u_bounds=([0, 0], [1]))


def test_extended_and_refined_meshes():
    ocp = _scalar_lq(intervals=5, horizon=2.0, grading=3.0)
    ext, ref = ocp.extended(), ocp.refined()
    assert ext.horizon == 4.0 and np.allclose(ext.mesh[:6], ocp.mesh)
    assert ref.intervals == 10 and np.allclose(ref.mesh[::2], ocp.mesh)
    assert ocp.extended() is ext  # cached
    res = ocp.solve([1.0])
    he, me = ocp.estimate_error(res)
    assert he.success and me.success
    assert me.value == pytest.approx(abs(ref.solve([1.0]).value - res.value), abs=1e-13)


def test_benchmark_quick_mode_runs(capsys):
    from benchmarks.bench_ocp_scaling import main, run

    assert main(["--quick"]) == 0
    assert "build" in capsys.readouterr().out
    out = run(intervals=(8, 16), degrees=(2,), expand=("interval",), repeats=1, k=2)
    assert all(r["success"] for r in out["rows"]) and "interval/degree2" in out["fits"]
