"""Tests of the exact error coordinates z = Ψ(xa, t) and ż = f_z(z, t) + g_z u_e.

Oracles: the closed loop's own ``tracking_rhs`` integrated by RK4 (z(t) = Ψ(xa(t), t)
differentiated by central differences along the trajectory), the reference state on the
reference, scipy's CARE through :meth:`HelicopterOCP.lqr_gain` (a second linearisation, built
in the original coordinates with D(t)), and the augmented critic's control at the Riccati
weights, which must be the LQR law −K z.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from reference_ocp.helicopter import HelicopterOCP
from symheli.basis import quadratic_weights
from symheli.closed_loop import ClosedLoop
from symheli.error_coordinates import ErrorCoordinates
from symheli.errors import ParameterError, ScenarioError
from symheli.scenario import Scenario, load_scenario


def _coordinates(name: str) -> tuple[ClosedLoop, ErrorCoordinates]:
    sc = load_scenario(name)
    cl = ClosedLoop(sc)
    return cl, ErrorCoordinates(cl.model, cl.controller, sc.critic.Q, sc.critic.B_e)


@pytest.fixture(scope="module")
def helix() -> tuple[ClosedLoop, ErrorCoordinates]:
    return _coordinates("helix")


@pytest.mark.parametrize("name", ["helix", "hover", "figure_eight"])
def test_z_vanishes_on_the_reference_and_f_z_there(name: str) -> None:
    cl, ec = _coordinates(name)
    for t in (0.0, 1.7, 6.3):
        xa_ref = np.concatenate([cl.controller.state_on_reference(t), cl.controller.initial_extension(t)])
        z = np.array(ec.functions["error_coordinates"](xa_ref, t)).ravel()
        assert np.max(np.abs(z)) < 1e-9
        assert np.max(np.abs(np.array(ec.functions["f_z"](np.zeros(14), t)))) < 1e-10


def test_inverse_round_trip(helix) -> None:
    _, ec = helix
    rng = np.random.default_rng(3)
    for t in (0.0, 4.2):
        z = rng.normal(size=14) * 0.3
        xa = ec.functions["error_coordinates_inverse"](z, t)
        back = np.array(ec.functions["error_coordinates"](xa, t)).ravel()
        np.testing.assert_allclose(back, z, atol=1e-12)


@pytest.mark.parametrize("name", ["helix", "hover"])
def test_z_along_a_simulated_trajectory_obeys_f_z_plus_g_z_u(name: str) -> None:
    """Integrate the closed loop in xa with u_e = a fixed smooth signal; z(t) = Ψ(xa(t), t) must satisfy
    ż = f_z(z, t) + g_z u_e to the accuracy of the integration and of the central differences."""
    cl, ec = _coordinates(name)
    F = cl.functions["tracking_rhs"]
    dt, n = 1e-3, 1500
    xa = np.concatenate([cl.controller.state_on_reference(0.0), cl.controller.initial_extension(0.0)])
    xa[:6] += np.array([0.4, -0.3, 0.2, 0.05, -0.04, 0.1])

    def u(t: float) -> np.ndarray:
        return np.array([0.5 * np.sin(1.3 * t), 0.02 * np.cos(2.1 * t), -0.01 * np.sin(0.7 * t), 0.01])

    def f(x: np.ndarray, t: float) -> np.ndarray:
        return np.array(F(x, u(t), t)).ravel()

    ts, xs = [0.0], [xa.copy()]
    for k in range(n):
        t = k * dt
        k1 = f(xa, t)
        k2 = f(xa + dt / 2 * k1, t + dt / 2)
        k3 = f(xa + dt / 2 * k2, t + dt / 2)
        k4 = f(xa + dt * k3, t + dt)
        xa = xa + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ts.append(t + dt)
        xs.append(xa.copy())
    Z = np.array([np.array(ec.functions["error_coordinates"](x, t)).ravel() for x, t in zip(xs, ts, strict=True)])
    worst = {1: 0.0, 2: 0.0}
    for i in range(100, n - 100, 200):
        model = np.array(ec.functions["f_z"](Z[i], ts[i])).ravel() + np.array(
            ec.functions["g_z"](Z[i], ts[i])
        ) @ u(ts[i])
        for h in (1, 2):
            zdot_fd = (Z[i + h] - Z[i - h]) / (2 * h * dt)
            worst[h] = max(worst[h], np.max(np.abs(zdot_fd - model)) / (1 + np.max(np.abs(model))))
    assert worst[1] < 1e-4
    # the residual is the O(h²) truncation of the central difference, not a modelling error
    assert 3.0 < worst[2] / worst[1] < 5.0
    assert np.max(np.abs(Z[-1])) > 1e-3  # the test is not trivially on the reference


def test_chain_rule_function_matches_finite_differences_of_psi(helix) -> None:
    cl, ec = helix
    rng = np.random.default_rng(5)
    xa = np.concatenate([cl.controller.state_on_reference(2.0), cl.controller.initial_extension(2.0)])
    xa += rng.normal(size=14) * 0.05
    u, t, h = np.array([0.3, 0.01, -0.02, 0.01]), 2.0, 1e-6
    xdot = np.array(cl.functions["tracking_rhs"](xa, u, t)).ravel()
    psi = ec.functions["error_coordinates"]
    fd = (np.array(psi(xa + h * xdot, t + h)) - np.array(psi(xa - h * xdot, t - h))).ravel() / (2 * h)
    exact = np.array(ec.functions["z_dot_chain_rule"](xa, u, t)).ravel()
    np.testing.assert_allclose(exact, fd, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", ["helix", "hover"])
def test_stationary_references_give_time_invariant_f_z(name: str) -> None:
    _, ec = _coordinates(name)
    rng = np.random.default_rng(0)
    for _ in range(3):
        z = rng.normal(size=14) * 0.2
        assert ec.time_dependence(z, [0.0, 3.1, 11.0, 27.5]) < 1e-10
        f0 = np.array(ec.functions["f_z"](z, 0.0)).ravel()
        f1 = np.array(ec.functions["f_z"](z, 13.7)).ravel()
        np.testing.assert_allclose(f1, f0, atol=1e-10)


def test_figure_eight_f_z_depends_on_time() -> None:
    _, ec = _coordinates("figure_eight")
    z = np.full(14, 0.1)
    assert ec.time_dependence(z, [0.0, 5.0]) > 1e-3


@pytest.mark.parametrize("name", ["helix", "hover"])
def test_riccati_of_f_z_equals_the_ocp_lqr_gain(name: str) -> None:
    cl, ec = _coordinates(name)
    K_ocp, P_ocp = HelicopterOCP(closed_loop=cl).lqr_gain(0.0)
    P, K = ec.riccati(0.0)
    np.testing.assert_allclose(K, K_ocp, atol=1e-9 * np.max(np.abs(K_ocp)))
    np.testing.assert_allclose(P, P_ocp, atol=1e-8 * np.max(np.abs(P_ocp)))


def test_g_z_is_the_body_input_matrix(helix) -> None:
    cl, ec = helix
    g = np.array(ec.functions["g_z"](np.full(14, 0.1), 1.0))
    expected = np.zeros((14, 4))
    expected[6:12] = cl.model.g
    np.testing.assert_allclose(g, expected, atol=1e-14)


def _augmented(name: str, **critic) -> Scenario:
    sc = load_scenario(name)
    return sc.replace(critic=dataclasses.replace(sc.critic, formulation="augmented", basis="quadratic", **critic))


def test_augmented_critic_at_riccati_weights_is_the_lqr_law() -> None:
    sc = _augmented("helix")
    cl = ClosedLoop(sc)
    assert cl.critic.n == 14 and cl.L == 105
    P, K = cl.error_coordinates.riccati(0.0)
    G = quadratic_weights(P)
    rng = np.random.default_rng(1)
    for t in (0.0, 5.0):
        xa = np.concatenate([cl.controller.state_on_reference(t), cl.controller.initial_extension(t)])
        xa += rng.normal(size=14) * 0.05
        z = np.array(cl.error_coordinates.functions["error_coordinates"](xa, t)).ravel()
        d = cl.critic_diagnostics(xa, t, G)
        np.testing.assert_allclose(d["u_hat"], -K @ z, atol=1e-10)
        assert d["W_hat"] == pytest.approx(z @ P @ z, rel=1e-10)
        np.testing.assert_allclose(d["u_hat_zero_error"], 0.0, atol=1e-14)
    # the frozen-SOLA baseline of the reference problem uses the same law
    ocp = HelicopterOCP(closed_loop=cl)
    xa = np.concatenate([cl.controller.state_on_reference(0.0), cl.controller.initial_extension(0.0)])
    xa[:3] += [0.3, -0.2, 0.1]
    sola = ocp.rollout(xa, 0.0, policy="sola", weights=G, horizon=2.0)
    lqr = ocp.rollout(xa, 0.0, policy="linear", gain=K, horizon=2.0)
    np.testing.assert_allclose(sola.u_e, lqr.u_e, atol=1e-9)


def test_augmented_loop_runs_the_critic_on_z() -> None:
    cl = ClosedLoop(_augmented("hover"))
    s = cl.initial_state()
    outs = cl.functions["closed_loop_outputs"](s, 0.0, np.zeros(18))
    names = dict(zip(("e", "V_d", "u_d", "u_e", "U", "H_hat", "W_hat"), outs[:7], strict=False))
    xa = s[:14]
    z = np.array(cl.error_coordinates.functions["error_coordinates"](xa, 0.0)).ravel()
    H = float(cl.critic.H_hat(z, s[14 : 14 + cl.L], 0.0))
    assert float(names["H_hat"]) == pytest.approx(H, rel=1e-12)
    assert float(names["W_hat"]) == 0.0  # Γ̂(0) = 0


def test_scenario_formulation_keys_are_validated() -> None:
    base = load_scenario("hover").to_dict()
    assert base["critic"]["formulation"] == "paper" and base["critic"]["basis"] == "paper"
    for bad, word in (
        ({"formulation": "exact"}, "formulation"),
        ({"extrapolation_points": 4, "extrapolation_gain": 1.0}, "learning"),
        ({"learning": "projection", "extrapolation_points": 300, "extrapolation_gain": 1.0}, "augmented"),
        ({"formulation": "augmented", "learning": "extrapolation", "extrapolation_points": 4}, "extrapolation_gain"),
        ({"formulation": "augmented", "learning": "projection", "extrapolation_gain": 1.0}, "extrapolation_points"),
        ({"formulation": "augmented", "learning": "newton"}, "learning"),
        ({"formulation": "augmented", "extrapolation_points": -1}, "extrapolation_points"),
        ({"formulation": "augmented", "extrapolation_scale": [1.0] * 13}, "extrapolation_scale"),
        ({"formulation": "augmented", "basis": "sextic"}, "basis"),
    ):
        d = {**base, "critic": {k: v for k, v in base["critic"].items() if k != "basis"} | bad}
        with pytest.raises(ScenarioError, match=word):
            Scenario.from_dict(d)
    d = {**base, "critic": {k: v for k, v in base["critic"].items() if k != "basis"} | {"formulation": "augmented"}}
    assert Scenario.from_dict(d).critic.basis == "quadratic"  # the augmented default


def test_projection_refuses_a_reference_that_is_not_stationary() -> None:
    sc = load_scenario("figure_eight")
    crit = dataclasses.replace(
        sc.critic, formulation="augmented", basis="quadratic", learning="projection",
        extrapolation_points=210, extrapolation_gain=1.0,
    )  # fmt: skip
    with pytest.raises(ParameterError, match="stationary"):
        ClosedLoop(sc.replace(critic=crit))
