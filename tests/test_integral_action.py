"""Integral action in the tracking loop (issue 22, part 4; extension E10).

Oracles: the heading-frame position error and the wrapped heading error recomputed in numpy
(ι̇); the extended error system
against f_z, g_z and Q of the error coordinates; the critic at the weights of scipy's CARE solution
of the extended linearisation is the LQI law −K(z, ι); and, flown on a heavier hover plant with
those weights frozen, the LQI law leaves no steady position error where feedforward only sags by the
closed form s = ḡε(a2 + a1/K_z)/a0.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg as sla

from reference_ocp.options import CollocationOptions
from reference_ocp.true_plant import TruePlantOCP
from symheli.basis import quadratic_weights
from symheli.closed_loop import ClosedLoop, integral_error_system
from symheli.errors import ParameterError, ScenarioError
from symheli.scenario import PlantSettings, RobustSettings, Scenario, load_scenario


def _robust(name: str, weight: float = 0.05, **changes) -> Scenario:
    sc = load_scenario(name)
    critic = dataclasses.replace(sc.critic, formulation="augmented", basis="quadratic")
    return sc.replace(critic=critic, robust=RobustSettings(integral_weight=weight), **changes)


@pytest.fixture(scope="module")
def hover_loop() -> ClosedLoop:
    return ClosedLoop(_robust("hover"))


def test_extended_error_system_is_f_z_with_the_integrator(hover_loop) -> None:
    cl = hover_loop
    ec = cl.error_coordinates
    ext = integral_error_system(ec, 0.05)
    assert ext.n == 18 and ext.m == 4 and cl.L == 18 * 19 // 2 and cl.n_state == 14 + cl.L + 1 + 4
    rng = np.random.default_rng(0)
    for _ in range(5):
        z, io, t = rng.normal(scale=0.05, size=14), rng.normal(scale=0.1, size=4), float(rng.uniform(0, 5))
        zi = np.concatenate([z, io])
        f = np.array(ext.drift(zi, np.array([t]))).ravel()
        np.testing.assert_allclose(f[:14], np.array(ec.functions["f_z"](z, t)).ravel(), atol=1e-13)
        np.testing.assert_array_equal(f[14:], z[[0, 1, 2, 5]])
        g = np.array(ext.input_matrix(zi, np.array([t])))
        np.testing.assert_allclose(g[:14], np.array(ec.functions["g_z"](z, t)), atol=1e-14)
        np.testing.assert_array_equal(g[14:], 0.0)
        q = float(ext.state_cost(zi, np.array([t])))
        assert q == pytest.approx(float(ec.functions["error_cost"](z, t)) + 0.05 * io @ io, rel=1e-12)


def test_the_integrator_integrates_the_measured_heading_frame_position_error() -> None:
    cl = ClosedLoop(_robust("helix"))
    L = cl.L
    rng = np.random.default_rng(1)
    for t in (0.4, 3.3):
        s = cl.initial_state()
        s[:12] = cl.controller.state_on_reference(t) + rng.normal(scale=0.1, size=12)
        s[15 + L:] = rng.normal(size=4)
        w = np.concatenate([np.zeros(6), rng.normal(scale=0.01, size=12)])
        sd = np.array(cl.functions["closed_loop_rhs"](s, t, w)).ravel()
        ev = cl.reference.evaluate(np.array([t]))
        psi = ev["psi_d"][0]
        Rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
        expect = Rz.T @ (s[0:3] + w[6:9] - ev["rho_d"][0])
        np.testing.assert_allclose(sd[15 + L:18 + L], expect, atol=1e-12)
        dpsi = s[5] + w[11] - psi
        assert sd[18 + L] == pytest.approx(math.atan2(math.sin(dpsi), math.cos(dpsi)), abs=1e-12)


def _lqi(cl: ClosedLoop) -> tuple[np.ndarray, np.ndarray]:
    A, B, Qzz = cl.critic.system.linearize(p=np.zeros(1))
    R = np.diag(cl.scenario.critic.B_e)
    P = sla.solve_continuous_are(A, B, Qzz / 2 + 1e-12 * np.eye(18), R)
    return P, np.linalg.solve(R, B.T @ P)


def test_critic_at_the_lqi_riccati_weights_is_the_lqi_law(hover_loop) -> None:
    cl = hover_loop
    P, K = _lqi(cl)
    assert np.all(np.linalg.eigvals(cl.critic.system.linearize(p=np.zeros(1))[0] - cl.critic.system.linearize(
        p=np.zeros(1))[1] @ K).real < 0)
    G = quadratic_weights(P)
    rng = np.random.default_rng(2)
    xa = np.concatenate([cl.controller.state_on_reference(1.0), cl.controller.initial_extension(1.0)])
    xa += rng.normal(size=14) * 0.05
    io = rng.normal(size=4) * 0.1
    z = np.array(cl.error_coordinates.functions["error_coordinates"](xa, 1.0)).ravel()
    d = cl.critic_diagnostics(xa, 1.0, G, io)
    np.testing.assert_allclose(d["u_hat"], -K @ np.concatenate([z, io]), atol=1e-10)
    assert d["W_hat"] == pytest.approx(np.concatenate([z, io]) @ P @ np.concatenate([z, io]), rel=1e-10)


def test_lqi_weights_remove_the_steady_offset_of_a_heavier_plant() -> None:
    """Hover, plant mass +5 % and Q_M +0.1 N·m: feedforward only sags by ḡε(a2 + a1/K_z)/a0
    (tests/test_plant.py) and keeps a heading error; the critic frozen at the LQI weights, integrator
    state started at 0, ends on the reference position and heading."""
    eps = 0.05
    sc = _robust("hover", weight=0.05).replace(plant=PlantSettings(mass=8.2 * (1 + eps), Q_M=0.5))
    cl = ClosedLoop(sc)
    P, _ = _lqi(cl)
    ocp = TruePlantOCP(closed_loop=cl, options=CollocationOptions(degree=3, intervals=10, horizon=60.0,
                                                                   expand="interval"))
    xa0 = np.concatenate([cl.controller.state_on_reference(0.0), cl.controller.initial_extension(0.0)])
    ro = ocp.rollout(xa0, 0.0, policy="sola", weights=np.concatenate([quadratic_weights(P), np.zeros(4)]),
                     horizon=60.0)
    ff = ocp.rollout(xa0, 0.0, policy="zero", horizon=60.0)
    a2, a1, a0 = sc.gains.chain_coefficients
    sag = 9.81 * eps * (a2 + a1 / sc.gains.attitude_rate) / a0
    assert ff.xa[-1, 2] - xa0[2] == pytest.approx(sag, rel=1e-4)
    assert float(np.max(np.abs(ro.xa[-2000:, 0:3] - xa0[0:3]))) < 1e-3 * sag
    # the heading integrator is slow at q_ι = 0.05 (rate ≈ 0.045/s): 22 mrad → 1.4 mrad over 60 s, still decaying
    psi_ff, psi_ro = abs(ff.xa[-1, 5] - xa0[5]), np.abs(ro.xa[-2000:, 5] - xa0[5])
    assert psi_ff > 1e-2 and psi_ro[-1] < 0.1 * psi_ff and np.all(np.diff(psi_ro) < 0)
    # the integrator holds the trim correction: u_e → u* of the true plant's trim
    np.testing.assert_allclose(ro.u_e[-1, :3], ocp.trim.u[:3], atol=1e-3 * abs(ocp.trim.u[0]))
    assert abs(ro.u_e[-1, 3] - ocp.trim.u[3]) < 0.1 * abs(ocp.trim.u[3])  # the slow heading integrator


def test_robust_table_is_validated() -> None:
    d = load_scenario("hover").to_dict()
    d["robust"] = {"integral": True}
    with pytest.raises(ScenarioError, match=r"robust\.integral needs critic\.formulation = 'augmented'"):
        Scenario.from_dict(d)
    for bad, word in (({"integral_weight": 0.0}, "robust.integral_weight"), ({"integral": 1}, "robust.integral"),
                      ({"integral_scale": -1.0}, "robust.integral_scale"), ({"gain": 1.0}, "gain")):
        d2 = _robust("hover").to_dict()
        d2["robust"] = bad
        with pytest.raises(ScenarioError, match=word):
            Scenario.from_dict(d2)
    assert "robust" not in load_scenario("hover").to_dict()
    sc = _robust("hover")
    assert Scenario.from_dict(sc.to_dict()) == sc
    from symheli.controller_step import SampledDataLoop

    with pytest.raises(ParameterError, match=r"\[robust\]"):
        SampledDataLoop(sc)
