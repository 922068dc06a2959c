"""The Taylor-coefficient projection (symheli/taylor_projection.py) against independent truth.

Oracles: the Riccati right-hand side in closed form (degree 2, linear-quadratic), a closed-form
nonlinear value function (Vamvoudakis–Lewis: V* = ½x₁² + x₂²), the Taylor coefficients of the whole
composed Hamiltonian by AD of its own (exact-Jacobian Newton inverse, the test's own extraction),
and the point projection of symheli.critic, which must tend to it at the declared order O(δ²) as
its (symmetric) box shrinks.
"""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

from symheli.basis import polynomial_basis, quadratic_basis, quadratic_weights
from symheli.critic import Sola, _projection_term
from symheli.errors import ParameterError, ShapeError
from symheli.system import ControlAffine
from symheli.taylor_projection import monomials, projection_fixed_point, taylor_model, taylor_projection


def _vl_system() -> ControlAffine:
    x = ca.SX.sym("x", 2)
    c = ca.cos(2 * x[0]) + 2
    f = ca.vertcat(-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c**2))
    return ControlAffine(x, f, ca.vertcat(0, c), x[0] ** 2 + x[1] ** 2, [[1.0]], name="vl")


def _lq_system(seed: int = 3) -> tuple[ControlAffine, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3)) - 2 * np.eye(3)
    B = rng.normal(size=(3, 2))
    M = rng.normal(size=(3, 3))
    Q = M @ M.T + np.eye(3)
    R = np.diag([0.5, 2.0])
    x = ca.SX.sym("x", 3)
    sys = ControlAffine(x, ca.DM(A) @ x, ca.DM(B), x.T @ ca.DM(Q) @ x, R, name="lq")
    return sys, A, B, Q, R


def test_degree_two_projection_is_the_riccati_right_hand_side() -> None:
    """Linear-quadratic: Π_T Ĥ(w(P)) = w(Q + AᵀP + PA − P B R⁻¹ Bᵀ P) for any symmetric P (closed form)."""
    sys, A, B, Q, R = _lq_system()
    model = taylor_model(sys, 2)
    G = ca.SX.sym("G", 6)
    F = ca.Function("pi", [G], [taylor_projection(model, G)])
    rng = np.random.default_rng(0)
    for _ in range(3):
        S = rng.normal(size=(3, 3))
        P = S + S.T
        ric = Q + A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T) @ P
        np.testing.assert_allclose(np.array(F(quadratic_weights(P))).ravel(), quadratic_weights(ric), rtol=1e-12,
                                   atol=1e-12 * np.abs(ric).max())


def test_learning_with_the_taylor_projection_reaches_the_care_solution_from_zero() -> None:
    """Sola.learn with projection_coordinates on an LQ problem: from Γ̂ = 0 to the CARE weights (scipy)."""
    sys, A, B, Q, R = _lq_system()
    sola = Sola(sys, quadratic_basis, projection_coordinates=sys.x, projection_gain=2.0)
    assert sola.projection_degree == 2
    res = sola.learn([0.5, -0.3, 0.2], 20.0, probing=None)
    P = sla.solve_continuous_are(A, B, Q, R)
    assert res.success
    np.testing.assert_allclose(res.final_weights, quadratic_weights(P), rtol=1e-8)


def test_cubic_taylor_fixed_point_is_the_closed_form_value_of_a_nonlinear_system() -> None:
    """Vamvoudakis–Lewis: V* = ½x₁² + x₂² solves the HJB equation exactly, so every Taylor coefficient of
    Ĥ vanishes there: the degree-2–3 flow learns (½, 0, 1) and zero cubic weights from Γ̂ = 0."""
    sys = _vl_system()
    sola = Sola(sys, lambda x: polynomial_basis(x, 3, 2), projection_coordinates=sys.x, projection_gain=5.0)
    assert sola.projection_degree == 3 and sola.L == 7
    res = sola.learn([0.3, -0.2], 40.0, probing=None)
    assert res.success
    np.testing.assert_allclose(res.final_weights, [0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], atol=1e-8)
    # the learnt weights are a zero of the critic's own projection term
    assert np.abs(np.array(sola.projection([0.5, 0, 1, 0, 0, 0, 0]))).max() < 1e-12


def test_newton_fixed_point_is_the_care_solution_and_the_closed_form_value() -> None:
    """projection_fixed_point (offline Newton, no flight): the CARE weights (scipy) of an LQ problem, and
    the exact value (½, 0, 1, 0 …) of the Vamvoudakis–Lewis system with the cubic basis.

    Both linearisations are unstable, so Newton (= Kleinman on the quadratic block) starts from the
    weights of another stabilising Riccati solution (of Q = I); from Γ̂ = 0, not a stabilising start, it
    reaches a zero that is no attractor of the flow and says so."""
    sys, A, B, Q, R = _lq_system()
    sola = Sola(sys, quadratic_basis, projection_coordinates=sys.x, projection_gain=2.0)
    P = sla.solve_continuous_are(A, B, Q, R)
    start = quadratic_weights(sla.solve_continuous_are(A, B, np.eye(3), R))
    np.testing.assert_allclose(projection_fixed_point(sola.projection, weights0=start), quadratic_weights(P),
                               rtol=1e-10)
    vl = _vl_system()
    sola3 = Sola(vl, lambda x: polynomial_basis(x, 3, 2), projection_coordinates=vl.x, projection_gain=5.0)
    A_vl = np.array([[-1.0, 1.0], [-0.5, 4.0]])  # the linearisation at 0, g(0) = (0, 3)
    P1 = sla.solve_continuous_are(A_vl, np.array([[0.0], [3.0]]), np.eye(2), np.eye(1))
    start = np.concatenate([quadratic_weights(P1), np.zeros(4)])
    np.testing.assert_allclose(projection_fixed_point(sola3.projection, weights0=start), [0.5, 0, 1, 0, 0, 0, 0],
                               atol=1e-12)
    with pytest.raises(ParameterError, match="not an attractor"):
        projection_fixed_point(sola3.projection)


def test_newton_fixed_point_refuses_bad_input_and_reports_non_convergence() -> None:
    G = ca.SX.sym("G", 2)
    with pytest.raises(ParameterError, match="projection must be a casadi"):
        projection_fixed_point(lambda g: g)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="map"):
        projection_fixed_point(ca.Function("f", [G], [G[0]]))
    # G² + 1 = 0 has no real root: Newton wanders and says so
    with pytest.raises(ParameterError, match="projection_fixed_point"):
        projection_fixed_point(ca.Function("f", [G], [G**2 + 1]), weights0=[0.3, 0.7], max_iter=20)


def _ad_taylor(expr: ca.SX, y: ca.SX, degrees: tuple[int, ...]) -> dict[tuple[int, ...], float]:
    """The test's own extraction: coefficient of y^α = ∂^α h(0)/α! from nested CasADi Jacobians."""
    n = y.numel()
    out: dict[tuple[int, ...], float] = {}
    d = expr
    derivs = {0: expr}
    for k in range(1, max(degrees) + 1):
        d = ca.jacobian(d, y).T if k == 1 else ca.jacobian(ca.vec(d), y)
        derivs[k] = d
    for k in degrees:
        v = np.array(ca.Function("d", [y], [ca.vec(derivs[k])])(np.zeros(n))).ravel().reshape((n,) * k, order="F")
        for idx in itertools.combinations_with_replacement(range(n), k):
            fact = math.prod(math.factorial(idx.count(i)) for i in set(idx))
            out[idx] = float(v[idx]) / fact
    return out


def test_cubic_projection_matches_the_taylor_coefficients_of_the_composed_hamiltonian() -> None:
    """Hover, velocity-error coordinates, random Γ̂: Π_T Ĥ equals the degree-2–3 Taylor coefficients of
    Ĥ(z(y)) = Q + ∇_yŴᵀ ẏ − ¼∇_yŴᵀ C_y ∇_yŴ computed by AD of the whole expression, with z(y) from
    Newton iterations with the exact Jacobian (not the module's expansion)."""
    from symheli.closed_loop import closed_loop_for
    from symheli.scenario import load_scenario

    ec = closed_loop_for(load_scenario("hover_augmented")).error_coordinates
    sz = ec.system
    z = sz.x
    Y = ec.velocity_coordinates(z)
    n = 14
    y = ca.SX.sym("y", n)
    Yf = ca.Function("Y", [z], [Y])
    DYf = ca.Function("DY", [z], [ca.jacobian(Y, z)])
    X = ca.solve(DYf(ca.DM.zeros(n)), y)
    for _ in range(3):
        X = X - ca.solve(DYf(X), Yf(X) - y)
    DY = DYf(X)
    ydot = DY @ ca.Function("f", [z, sz.p], [sz.f])(X, 0)
    gy = DY @ ca.Function("g", [z, sz.p], [sz.g])(X, 0)
    Q = ca.Function("Q", [z, sz.p], [sz.Q])(X, 0)
    basis = monomials(n, 2, 3)
    Gv = np.random.default_rng(5).normal(size=len(basis))
    Wy = ca.gradient(ca.dot(ca.DM(Gv), polynomial_basis(y, 3, 2)), y)
    H = Q + Wy.T @ ydot - 0.25 * Wy.T @ gy @ ca.DM(sz.R_inv) @ gy.T @ Wy
    ref = _ad_taylor(H, y, (2, 3))
    G = ca.SX.sym("G", len(basis))
    got = np.array(ca.Function("pi", [G], [taylor_projection(taylor_model(sz, 3, Y, np.zeros(1)), G)])(Gv)).ravel()
    want = np.array([ref[a] for a in basis])
    assert np.max(np.abs(got - want)) < 1e-11 * np.max(np.abs(want))


def test_point_projection_tends_to_the_taylor_projection_at_order_two() -> None:
    """The least-squares projection of symheli.critic on the symmetric box ±δ·[points] differs from the
    Taylor projection by O(δ²) (the degree-4 part of Ĥ; the odd part cancels on ± pairs): slope 2."""
    import symheli.critic as critic

    x = ca.SX.sym("x", 2)  # nonlinear, constant g (the point projection needs it)
    f = ca.vertcat(-x[0] + x[1] + x[0] ** 2, -x[0] - 2 * x[1] + ca.sin(x[0]) * x[1] - x[1] ** 3)
    sys = ControlAffine(x, f, ca.vertcat(0.3, 1), x[0] ** 2 + x[1] ** 2 + x[0] ** 3 * x[1], [[1.0]], name="n")
    phi = quadratic_basis(sys.x)
    G = ca.SX.sym("G", 3)
    taylor = ca.Function("t", [G], [taylor_projection(taylor_model(sys, 2), G)])
    Z = np.random.default_rng(2).uniform(-1, 1, size=(2, 40))
    Gv = np.array([0.4, 0.1, 0.8])
    errs = []
    deltas = (0.2, 0.1, 0.05)
    old = critic.PROJECTION_DROP_TOLERANCE
    critic.PROJECTION_DROP_TOLERANCE = 0.0
    try:
        for dlt in deltas:
            pts = np.hstack([dlt * Z, -dlt * Z])
            point = ca.Function("p", [G], [_projection_term(sys, phi, G, pts, None)])
            errs.append(np.max(np.abs(np.array(point(Gv)) - np.array(taylor(Gv)))))
    finally:
        critic.PROJECTION_DROP_TOLERANCE = old
    slopes = np.diff(np.log(errs)) / np.diff(np.log(deltas))
    assert errs[-1] < 1e-2 and np.all(np.abs(slopes - 2) < 0.2), (errs, slopes)


def test_taylor_model_refuses_bad_coordinates_and_systems() -> None:
    sys = _vl_system()
    x = sys.x
    with pytest.raises(ParameterError, match="degree must be an integer >= 2; got 1"):
        taylor_model(sys, 1)
    with pytest.raises(ParameterError, match=r"coordinates must vanish at x = 0"):
        taylor_model(sys, 2, x + 1)
    with pytest.raises(ParameterError, match=r"local diffeomorphism"):
        taylor_model(sys, 2, ca.vertcat(x[0], x[0] ** 2))
    with pytest.raises(ShapeError, match="coordinates must be an SX column of 2 entries"):
        taylor_model(sys, 2, x[0])
    shifted = ControlAffine(x, sys.f + 1, ca.vertcat(0, 1), x[0] ** 2 + x[1] ** 2, [[1.0]], name="s")
    with pytest.raises(ParameterError, match=r"the origin must be an equilibrium"):
        taylor_model(shifted, 2)
    linear_cost = ControlAffine(x, sys.f, ca.vertcat(0, 1), x[0] + x[1] ** 2, [[1.0]], name="c")
    with pytest.raises(ParameterError, match=r"vanish to second order"):
        taylor_model(linear_cost, 2)


def test_sola_refuses_a_taylor_projection_on_another_basis() -> None:
    sys = _vl_system()
    with pytest.raises(ParameterError, match=r"all monomials of degree 2 … d .* got a basis of L = 3 other"):
        Sola(sys, lambda x: ca.vertcat(x[0] ** 2, x[1] ** 2, x[0] ** 3), projection_coordinates=sys.x,
             projection_gain=1.0)
    with pytest.raises(ParameterError, match="not both"):
        Sola(sys, quadratic_basis, projection_coordinates=sys.x, projection_points=np.ones((2, 3)),
             projection_gain=1.0)
    with pytest.raises(ParameterError, match="projection_gain must be"):
        Sola(sys, quadratic_basis, projection_coordinates=sys.x)
    # a basis in other coordinates than the ones given is refused too
    with pytest.raises(ParameterError, match="all monomials"):
        Sola(sys, quadratic_basis, projection_coordinates=ca.vertcat(sys.x[0] + sys.x[1] ** 2, sys.x[1]),
             projection_gain=1.0)
