"""Tests of the Fig. 2 closed loop and of the helicopter error system (10).

Oracles: the model's ``heli_f``/``heli_rhs`` Functions and numpy formulas of
the body-frame Newton–Euler drift; the critic's own named Functions (u_hat,
Gamma_dot) for the wiring; the PBH rank test for DESIGN item 8.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from symheli.closed_loop import OUTPUT_NAMES, ClosedLoop, helicopter_error_system
from symheli.model import HelicopterModel
from symheli.scenario import CriticSettings, DisturbanceSettings, load_scenario

MODEL = HelicopterModel()
P = MODEL.params


def _f_numpy(X: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Drift f(X, V) of (6) in numpy: [−ω×v + ḡRᵀe3 ; 𝒥⁻¹(−ω×𝒥ω + N2)]."""
    R = Rotation.from_euler("ZYX", X[3:6][::-1]).as_matrix()
    v, w = V[0:3], V[3:6]
    J = P.J
    N2 = np.array([0.0, -P.Q_T, P.Q_M])
    return np.concatenate(
        [-np.cross(w, v) + P.gravity * R.T @ [0, 0, 1.0], np.linalg.solve(J, -np.cross(w, J @ w) + N2)]
    )


@pytest.fixture(scope="module")
def error_system():
    return helicopter_error_system(MODEL, (1.0, 2.0, 3.0, 4.0, 5.0, 6.0), (0.05, 1.0, 1.0, 1.0))


def _random_p(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    X = np.concatenate([rng.normal(scale=5.0, size=3), rng.uniform(-1.2, 1.2, size=3)])
    Vd = rng.normal(scale=2.0, size=6)
    return X, Vd


# ------------------------------------------------------------------ error system (10)
def test_f_e_vanishes_at_zero_error(error_system) -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        X, Vd = _random_p(rng)
        fe = np.array(error_system.drift(np.zeros(6), np.concatenate([X, Vd]))).ravel()
        np.testing.assert_array_equal(fe, 0.0)


def test_f_e_is_f_of_V_minus_f_of_V_d(error_system) -> None:
    """f_e(e) = f(X, V_d + e) − f(X, V_d), against heli_f and a numpy drift."""
    rng = np.random.default_rng(1)
    heli_f = MODEL["heli_f"]
    for _ in range(30):
        X, Vd = _random_p(rng)
        e = rng.normal(size=6)
        fe = np.array(error_system.drift(e, np.concatenate([X, Vd]))).ravel()
        truth = np.array(heli_f(X, Vd + e)).ravel() - np.array(heli_f(X, Vd)).ravel()
        np.testing.assert_allclose(fe, truth, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(fe, _f_numpy(X, Vd + e) - _f_numpy(X, Vd), rtol=1e-12, atol=1e-12)


def test_g_is_the_model_input_matrix(error_system) -> None:
    g = np.array(error_system.input_matrix(np.zeros(6), np.zeros(12)))
    np.testing.assert_array_equal(g, MODEL.g)
    # by hand: v̇_z = −u/m, ω̇ = 𝒥⁻¹ P w
    hand = np.zeros((6, 4))
    hand[2, 0] = -1.0 / P.mass
    hand[3:, 1:] = np.linalg.solve(P.J, P.P)
    np.testing.assert_allclose(g, hand, rtol=1e-15)
    assert error_system.n == 6 and error_system.m == 4 and error_system.np == 12


def test_error_cost_is_quadratic(error_system) -> None:
    rng = np.random.default_rng(2)
    e, u = rng.normal(size=6), rng.normal(size=4)
    r = float(error_system.running_cost(e, u, np.zeros(12)))
    assert r == pytest.approx(e @ np.diag([1.0, 2, 3, 4, 5, 6]) @ e + u @ np.diag([0.05, 1, 1, 1]) @ u, rel=1e-14)


def test_isolated_error_system_is_not_stabilisable_at_hover(error_system) -> None:
    """DESIGN item 8: at hover (X = 0, V_d = 0) A = 0 and rank[B] = 4 < 6, so the PBH
    test fails at λ = 0 (lateral velocity errors cannot be moved by u_e)."""
    A, B, _ = error_system.linearize(p=np.zeros(12))
    np.testing.assert_array_equal(A, 0.0)
    assert np.linalg.matrix_rank(np.hstack([A - 0.0 * np.eye(6), B])) == 4
    # the uncontrollable directions are v_x and v_y
    left_null = np.linalg.svd(B.T)[2][-2:]
    assert np.allclose(np.abs(left_null[:, 2:]), 0.0, atol=1e-14)


# ------------------------------------------------------------------ closed loop wiring
@pytest.fixture(scope="module")
def helix_loop() -> ClosedLoop:
    return ClosedLoop(load_scenario("small"))


def _random_loop_point(cl: ClosedLoop, rng: np.random.Generator):
    x = cl.controller.state_on_reference(1.3) + rng.normal(scale=0.1, size=12)
    xc = cl.controller.initial_extension(1.3) + rng.normal(scale=[1.0, 0.5])
    Gamma = rng.normal(scale=0.05, size=cl.L)
    s = np.concatenate([x, xc, Gamma, [0.7]])
    w = np.concatenate([rng.normal(scale=0.3, size=6), rng.normal(scale=0.01, size=12)])
    return s, 1.3, w


def test_closed_loop_sizes_and_names(helix_loop: ClosedLoop) -> None:
    cl = helix_loop
    assert cl.L == 42  # paper basis: 7 functions × 6 error components
    assert cl.n_state == 12 + 2 + 42 + 1 and cl.n_held == 18
    f = cl.functions
    assert f["closed_loop_rhs"].name_in() == ["s", "t", "w"]
    assert f["closed_loop_outputs"].name_out() == list(OUTPUT_NAMES)
    assert f["tracking_rhs"].name_in() == ["xa", "u_e", "t"]
    assert f["tracking_cost"].name_out() == ["r"]
    assert f["tracking_error"].name_out() == ["e"]
    assert f["probing"].name_out() == ["v"]


def test_closed_loop_rhs_is_plant_plus_measured_controllers(helix_loop: ClosedLoop) -> None:
    """Fig. 2: controllers see x + ξ, the plant gets U = u_d + û_e + probing and τ_d."""
    cl = helix_loop
    rng = np.random.default_rng(3)
    for _ in range(5):
        s, t, w = _random_loop_point(cl, rng)
        x, xc, Gamma = s[0:12], s[12:14], s[14 : 14 + cl.L]
        tau, xi = w[0:6], w[6:18]
        xm = x + xi
        Vd, u_d, xc_dot = (np.array(a).ravel() for a in cl.controller.functions["feedforward"](xm, xc, t))
        e = xm[6:12] - Vd
        p = np.concatenate([xm[0:6], Vd])
        u_hat = np.array(cl.critic.u_hat(e, Gamma, p)).ravel()
        v = np.array(cl.functions["probing"](t)).ravel()
        U = u_d + u_hat + v
        sdot = np.array(cl.functions["closed_loop_rhs"](s, t, w)).ravel()
        np.testing.assert_allclose(sdot[0:12], np.array(MODEL["heli_rhs"](x, U, tau)).ravel(), rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(sdot[12:14], xc_dot, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            sdot[14 : 14 + cl.L], np.array(cl.critic.Gamma_dot(e, Gamma, p)).ravel(), rtol=1e-10, atol=1e-12
        )
        u_e = u_hat + v
        Q = np.diag(cl.scenario.critic.Q)
        B = np.diag(cl.scenario.critic.B_e)
        assert sdot[-1] == pytest.approx(e @ Q @ e + u_e @ B @ u_e, rel=1e-11)
        outs = dict(zip(OUTPUT_NAMES, cl.functions["closed_loop_outputs"](s, t, w), strict=True))
        np.testing.assert_allclose(np.array(outs["e"]).ravel(), e, atol=1e-12)
        np.testing.assert_allclose(np.array(outs["U"]).ravel(), U, atol=1e-11)
        np.testing.assert_allclose(
            np.array(outs["delta1"]).ravel(),
            np.array(cl.controller.functions["kinematic_controller"](xm, t)[0]).ravel(),
            atol=1e-13,
        )


def test_critic_off_means_feedforward_only() -> None:
    sc = load_scenario("small")
    sc = sc.replace(critic=CriticSettings(enabled=False))
    cl = ClosedLoop(sc)
    rng = np.random.default_rng(4)
    s, t, w = _random_loop_point(cl, rng)
    outs = dict(zip(OUTPUT_NAMES, cl.functions["closed_loop_outputs"](s, t, w), strict=True))
    np.testing.assert_array_equal(np.array(outs["u_e"]).ravel(), 0.0)
    np.testing.assert_array_equal(np.array(outs["U"]), np.array(outs["u_d"]))
    sdot = np.array(cl.functions["closed_loop_rhs"](s, t, w)).ravel()
    np.testing.assert_array_equal(sdot[14 : 14 + cl.L], 0.0)  # Γ̂ frozen
    np.testing.assert_array_equal(np.array(cl.functions["probing"](t)).ravel(), 0.0)


def test_tracking_rhs_is_the_noise_free_loop_with_free_u_e(helix_loop: ClosedLoop) -> None:
    """The system of the reference OCP: plant + law, u_e a free input, cost (11) on e."""
    cl = helix_loop
    rng = np.random.default_rng(5)
    s, t, _ = _random_loop_point(cl, rng)
    xa = s[0:14]
    u_e = rng.normal(size=4)
    Vd, u_d, xc_dot = (np.array(a).ravel() for a in cl.controller.functions["feedforward"](xa[0:12], xa[12:14], t))
    xa_dot = np.array(cl.functions["tracking_rhs"](xa, u_e, t)).ravel()
    np.testing.assert_allclose(
        xa_dot[0:12],
        np.array(MODEL["heli_rhs"](xa[0:12], u_d + u_e, np.zeros(6))).ravel(),
        rtol=1e-12,
        atol=1e-12,
    )
    np.testing.assert_allclose(xa_dot[12:14], xc_dot, atol=1e-12)
    e = xa[6:12] - Vd
    np.testing.assert_allclose(np.array(cl.functions["tracking_error"](xa, t)).ravel(), e, atol=1e-13)
    r = float(cl.functions["tracking_cost"](xa, u_e, t))
    assert r == pytest.approx(e @ np.diag(cl.scenario.critic.Q) @ e + u_e @ np.diag(cl.scenario.critic.B_e) @ u_e)


def test_probing_is_bounded_and_decays(helix_loop: ClosedLoop) -> None:
    cs = helix_loop.scenario.critic
    t = np.linspace(0.0, 40.0, 4001)
    v = np.array(helix_loop.functions["probing"].map(len(t))(t[None, :])).T
    bound = np.outer(np.exp(-t / cs.probing_decay), cs.probing_amplitude)
    assert np.all(np.abs(v) <= bound + 1e-15)
    assert np.all(np.abs(v).max(axis=0) >= 0.3 * np.array(cs.probing_amplitude))  # it does excite


def test_held_inputs_are_bounded_and_seeded() -> None:
    ds = DisturbanceSettings(
        force_bound=0.7,
        torque_bound=0.03,
        noise_position=0.01,
        noise_attitude=0.002,
        noise_velocity=0.02,
        noise_rate=0.004,
    )
    cl = ClosedLoop(load_scenario("small").replace(disturbance=ds, seed=11))
    w = cl.held_inputs(20000)
    assert w.shape == (20000, 18)
    assert np.linalg.norm(w[:, 0:3], axis=1).max() <= 0.7 + 1e-12
    assert np.linalg.norm(w[:, 3:6], axis=1).max() <= 0.03 + 1e-12
    assert np.linalg.norm(w[:, 0:3], axis=1).max() > 0.1  # not trivially zero
    b = ds.noise_bounds
    assert np.all(np.abs(w[:, 6:18]) <= b)
    np.testing.assert_allclose(np.abs(w[:, 6:18]).max(axis=0), b, rtol=1e-3)  # uniform fills [−b, b]
    np.testing.assert_array_equal(w, cl.held_inputs(20000))
    assert not np.array_equal(w, cl.held_inputs(20000, seed=12))


def test_initial_state(helix_loop: ClosedLoop) -> None:
    cl = helix_loop
    s0 = cl.initial_state()
    assert s0.shape == (cl.n_state,)
    np.testing.assert_allclose(s0[0:12] - cl.controller.state_on_reference(0.0), cl.scenario.initial_offset)
    acc = P.gravity * np.array([0, 0, 1.0]) - cl.reference.evaluate(np.array([0.0]))["rho_d_ddot"][0]
    assert s0[12] == pytest.approx(P.mass * np.linalg.norm(acc))
    np.testing.assert_array_equal(s0[14:], 0.0)
    assert math.isfinite(s0.sum())


def test_equation_8_holds_on_the_reference_only() -> None:
    """(8) V̇_d = f(V_d) + g u_d, from which (10) follows, holds along the reference;
    off it the backstepping V_d moves differently, so (10) is the critic's model, not exact."""
    from symheli.simulation import simulate

    heli_f = MODEL["heli_f"]
    dt = 0.002
    for offset, on_ref in (((0.0,) * 12, True), (None, False)):
        sc = load_scenario("helix").replace(duration=2.0, dt=dt, disturbance=DisturbanceSettings())
        if offset is not None:
            sc = sc.replace(initial_offset=offset)
        res = simulate(sc, critic=False)
        Vd_dot = (res.V_d[2:] - res.V_d[:-2]) / (2 * dt)  # central differences, O(dt²)
        model = np.array(
            [
                np.array(heli_f(res.x[k, 0:6], res.V_d[k])).ravel() + MODEL.g @ res.u_d[k]
                for k in range(1, len(res.t) - 1)
            ]
        )
        mismatch = np.abs(Vd_dot - model).max()
        if on_ref:
            assert mismatch < 1e-8  # measured 2e-11
        else:
            assert mismatch > 0.1  # measured 4.7


def test_scenario_sigma_smoothing_reaches_the_critic() -> None:
    """``[critic] sigma_smoothing`` selects the logistic Σ; 0 keeps the exact switch (25)."""
    import dataclasses

    import numpy as np

    from symheli.scenario import load_scenario

    sc = load_scenario("small")
    exact = ClosedLoop(sc)
    smooth = ClosedLoop(sc.replace(critic=dataclasses.replace(sc.critic, sigma_smoothing=1e-3)))
    assert exact.critic.gains.sigma_smoothing is None
    assert smooth.critic.gains.sigma_smoothing == 1e-3
    rng = np.random.default_rng(3)
    e, G, p = rng.normal(size=6) * 0.1, rng.normal(size=exact.L) * 0.01, rng.normal(size=12) * 0.1
    s_exact = float(exact.critic.sigma(e, G, p))
    s_smooth = float(smooth.critic.sigma(e, G, p))
    assert s_exact in (0.0, 1.0)
    assert 0.0 < s_smooth < 1.0


def test_closed_loop_for_shares_one_loop_per_scenario_and_simulate_is_unchanged() -> None:
    """simulate() reuses the process-wide ClosedLoop; the flight equals one with a freshly built loop, bit for bit."""
    from symheli.closed_loop import closed_loop_for
    from symheli.simulation import simulate

    sc = load_scenario("small")
    assert closed_loop_for(sc) is closed_loop_for(load_scenario("small"))
    other = sc.replace(seed=sc.seed + 1)
    assert closed_loop_for(other) is not closed_loop_for(sc)
    with pytest.raises(TypeError, match="scenario must be a Scenario"):
        closed_loop_for("small")
    fresh = simulate(sc, closed_loop=ClosedLoop(sc))
    shared1, shared2 = simulate(sc), simulate(sc)  # the second reuses the loop's RK4 simulator
    for name in ("x", "xc", "weights", "cost", *OUTPUT_NAMES):
        assert np.array_equal(getattr(fresh, name), getattr(shared1, name)), name
        assert np.array_equal(getattr(shared1, name), getattr(shared2, name)), name
    assert fresh.success and shared2.success
