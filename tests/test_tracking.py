"""Tests of the kinematic controller and the backstepping feedforward (symheli.tracking).

The law is checked against the model's own Functions (``heli_rhs``,
``heli_dynamics``, ``heli_kinematics``) and independent numpy/scipy formulas,
not against the controller's recorded output:

* the jerk of ρ produced by the plant with ω = ω_d, ζ̇ = ζ̇_des equals the
  desired jerk ρ⃛_d + a2 δ̈1 + a1 δ̇1 + a0 δ1 (computed here in numpy);
* w_d reproduces ω̇ = w̃_d through the model's dynamics;
* started on the reference, the plant driven by u_d stays on it;
* from an offset, with û_e ≡ 0 and no disturbance, the helix and the figure
  eight are tracked to < 1e-3 m and < 1e-3 rad after 15 s, and the error
  decays at the rate of the slowest position pole.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from symheli.errors import ParameterError
from symheli.model import HelicopterModel
from symheli.reference import figure_eight, helix, hover
from symheli.scenario import DisturbanceSettings, ReferenceSpec, load_scenario
from symheli.simulation import simulate
from symheli.tracking import TrackingController, TrackingGains

E3 = np.array([0.0, 0.0, 1.0])
MODEL = HelicopterModel()
M, G = MODEL.params.mass, MODEL.params.gravity


def _R(Theta: np.ndarray) -> np.ndarray:
    return Rotation.from_euler("ZYX", [Theta[2], Theta[1], Theta[0]]).as_matrix()


def _perturbed_state(ctl: TrackingController, t: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    x = ctl.state_on_reference(t) + rng.normal(scale=[0.5] * 3 + [0.1] * 3 + [0.3] * 3 + [0.2] * 3)
    xc = ctl.initial_extension(t) + rng.normal(scale=[2.0, 1.0])
    return x, xc


@pytest.fixture(scope="module")
def helix_ctl() -> TrackingController:
    return TrackingController(MODEL, helix(radius=5.0, period=12.0, climb_rate=0.5))


# ------------------------------------------------------------------ gains
def test_gains_chain_coefficients() -> None:
    assert TrackingGains().chain_coefficients == pytest.approx((4.5, 6.5, 3.0))  # (s+1)(s+1.5)(s+2)
    g = TrackingGains(position_poles=(2.0, 2.0, 2.0))
    assert g.chain_coefficients == pytest.approx((6.0, 12.0, 8.0))
    assert g.to_dict()["position_poles"] == [2.0, 2.0, 2.0]


@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"position_poles": (1.0, -1.0, 2.0)}, "position_poles[1]"),
        ({"position_poles": (1.0, 2.0)}, "position_poles"),
        ({"kinematic": 0.0}, "kinematic"),
        ({"attitude_rate": -3.0}, "attitude_rate"),
        ({"heading": float("nan")}, "heading"),
        ({"yaw_rate": "8"}, "yaw_rate"),
    ],
)
def test_gains_refuse_bad_values(kwargs: dict, named: str) -> None:
    with pytest.raises(ValueError, match=named.replace("[", r"\[").replace("]", r"\]")):
        TrackingGains(**kwargs)


def test_controller_refuses_wrong_types() -> None:
    with pytest.raises(ParameterError, match="model"):
        TrackingController("heli", helix())  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="reference"):
        TrackingController(MODEL, "helix")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="gains"):
        TrackingController(MODEL, helix(), {"kinematic": 1.0})  # type: ignore[arg-type]


def test_functions_are_named(helix_ctl: TrackingController) -> None:
    f = helix_ctl.functions
    assert f["kinematic_controller"].name_in() == ["x", "t"]
    assert f["kinematic_controller"].name_out() == ["delta1", "v_d"]
    assert f["feedforward"].name_in() == ["x", "xc", "t"]
    assert f["feedforward"].name_out() == ["V_d", "u_d", "xc_dot"]
    assert f["tracking_errors"].name_out() == ["delta1", "e_psi"]


# ------------------------------------------------------------------ kinematic loop
def test_kinematic_controller_matches_numpy(helix_ctl: TrackingController) -> None:
    """δ1 = ρ_d − ρ (7) and v_d = Rᵀ(ρ̇_d + k_v δ1)."""
    rng = np.random.default_rng(1)
    kv = helix_ctl.gains.kinematic
    for t in (0.0, 2.7, 9.1):
        x, _ = _perturbed_state(helix_ctl, t, rng)
        ev = helix_ctl.reference.evaluate(np.array([t]))
        d1, vd = (np.array(a).ravel() for a in helix_ctl.functions["kinematic_controller"](x, t))
        np.testing.assert_allclose(d1, ev["rho_d"][0] - x[0:3], atol=1e-14)
        np.testing.assert_allclose(vd, _R(x[3:6]).T @ (ev["rho_d_dot"][0] + kv * d1), atol=1e-13)


def test_tracking_errors_wrap_heading(helix_ctl: TrackingController) -> None:
    x = helix_ctl.state_on_reference(1.0)
    psi_d = float(helix_ctl.reference.evaluate(np.array([1.0]))["psi_d"][0])
    x[5] = psi_d + 2 * math.pi + 0.3  # one turn plus 0.3 rad
    _, e_psi = helix_ctl.functions["tracking_errors"](x, helix_ctl.initial_extension(1.0), 1.0)
    assert float(e_psi) == pytest.approx(-0.3, abs=1e-12)


# ------------------------------------------------------------------ feedforward
def _jerk_of_plant(model: HelicopterModel):
    """ρ⃛(x, ζ, ζ̇, w) from the model's heli_rhs only (CasADi AD, thrust ζ as a state)."""
    x = ca.SX.sym("x", 12)
    zeta, zeta_dot = ca.SX.sym("zeta"), ca.SX.sym("zeta_dot")
    w = ca.SX.sym("w", 3)
    rhs = model["heli_rhs"]
    U = ca.vertcat(zeta, w)
    xdot = rhs(x, U, ca.DM.zeros(6))
    rho_dot = xdot[0:3]
    rho_ddot = ca.jtimes(rho_dot, x, xdot)  # the thrust enters rho_ddot through v̇
    rho_ddot = ca.substitute(rho_ddot, w, ca.DM.zeros(3))  # ρ̈ does not depend on the torques
    rho_dddot = ca.jtimes(rho_ddot, x, xdot) + ca.jacobian(rho_ddot, zeta) * zeta_dot
    return ca.Function("jerk", [x, zeta, zeta_dot, w], [rho_ddot, rho_dddot])


def test_acceleration_does_not_depend_on_torques() -> None:
    x = ca.SX.sym("x", 12)
    U = ca.SX.sym("U", 4)
    xdot = MODEL["heli_rhs"](x, U, ca.DM.zeros(6))
    acc = ca.jtimes(xdot[0:3], x, xdot)
    assert not ca.depends_on(acc, U[1:4])


@pytest.mark.parametrize(
    "ref",
    [helix(radius=5.0, period=12.0, climb_rate=0.5), figure_eight(size=6.0, period=15.0, vertical=0.8)],
    ids=["helix", "figure_eight"],
)
def test_rates_realise_the_desired_jerk(ref) -> None:
    """With ω1,2 = ω_d and ζ̇ = ζ̇_des the plant's ρ⃛ equals ρ⃛_d + a2 δ̈1 + a1 δ̇1 + a0 δ1.

    ζ̇_des is read from the law as a black box: ζ̃ = ż_des,3 + K_z(ζ̇_des − ζ̇)
    with ż_des independent of K_z, so two controllers with different K_z give it.
    """
    gains1, gains2 = TrackingGains(attitude_rate=8.0), TrackingGains(attitude_rate=3.0)
    c1, c2 = TrackingController(MODEL, ref, gains1), TrackingController(MODEL, ref, gains2)
    a2, a1, a0 = gains1.chain_coefficients
    jerk = _jerk_of_plant(MODEL)
    rng = np.random.default_rng(7)
    for t in (0.3, 4.0, 11.2):
        x, xc = _perturbed_state(c1, t, rng)
        Vd = np.array(c1.functions["feedforward"](x, xc, t)[0]).ravel()
        zt1 = float(c1.expressions(ca.DM(x), ca.DM(xc), t)["zeta_tilde"])
        zt2 = float(c2.expressions(ca.DM(x), ca.DM(xc), t)["zeta_tilde"])
        zeta_dot_des = xc[1] + (zt1 - zt2) / (8.0 - 3.0)
        xr = x.copy()
        xr[9:11] = Vd[3:5]  # ω1, ω2 = ω1d, ω2d
        acc, jerk_plant = (np.array(a).ravel() for a in jerk(xr, xc[0], zeta_dot_des, np.zeros(3)))
        # independent numpy: the desired jerk
        ev = ref.evaluate(np.array([t]))
        R = _R(x[3:6])
        d1 = ev["rho_d"][0] - x[0:3]
        d1_dot = ev["rho_d_dot"][0] - R @ x[6:9]
        acc_np = G * E3 - (xc[0] / M) * (R @ E3)
        np.testing.assert_allclose(acc, acc_np, atol=1e-12)
        d1_ddot = ev["rho_d_ddot"][0] - acc_np
        jerk_des = ev["rho_d_dddot"][0] + a2 * d1_ddot + a1 * d1_dot + a0 * d1
        np.testing.assert_allclose(jerk_plant, jerk_des, rtol=1e-11, atol=1e-11)


def test_heading_loop(helix_ctl: TrackingController) -> None:
    """With ω3 = ω3d the plant's ψ̇ (T(Θ)ω) equals ψ̇_d + k_ψ wrap(ψ_d − ψ)."""
    rng = np.random.default_rng(3)
    kpsi = helix_ctl.gains.heading
    for t in (0.0, 5.0, 8.5):
        x, xc = _perturbed_state(helix_ctl, t, rng)
        Vd = np.array(helix_ctl.functions["feedforward"](x, xc, t)[0]).ravel()
        x[11] = Vd[5]
        Theta_dot = np.array(MODEL["heli_kinematics"](x[0:6], x[6:12])).ravel()[3:6]
        ev = helix_ctl.reference.evaluate(np.array([t]))
        err = np.angle(np.exp(1j * (ev["psi_d"][0] - x[5])))
        assert Theta_dot[2] == pytest.approx(ev["psi_d_dot"][0] + kpsi * err, abs=1e-12)


def test_w_d_reproduces_w_tilde_through_the_model(helix_ctl: TrackingController) -> None:
    """w_d = P⁻¹(𝒥 w̃_d + ω×𝒥ω − N2): the model's ω̇ under u_d is w̃_d; the thrust is ζ."""
    rng = np.random.default_rng(5)
    for t in (0.0, 3.3, 7.7):
        x, xc = _perturbed_state(helix_ctl, t, rng)
        ex = helix_ctl.expressions(ca.DM(x), ca.DM(xc), t)
        u_d = np.array(ex["u_d"]).ravel()
        Vdot = np.array(MODEL["heli_dynamics"](x[0:6], x[6:12], u_d, np.zeros(6))).ravel()
        np.testing.assert_allclose(Vdot[3:6], np.array(ex["w_tilde"]).ravel(), rtol=1e-12, atol=1e-12)
        assert u_d[0] == xc[0]
        np.testing.assert_allclose(np.array(ex["xc_dot"]).ravel(), [xc[1], float(ex["zeta_tilde"])])


@pytest.mark.parametrize(
    "ref",
    [
        helix(radius=5.0, period=12.0, climb_rate=0.5),
        figure_eight(size=6.0, period=15.0, vertical=0.8, heading=0.3),
        hover(heading=1.0),
    ],
    ids=["helix", "figure_eight", "hover"],
)
def test_state_on_reference_is_consistent(ref) -> None:
    """Zero errors on the reference: δ1 = 0, ψ = ψ_d, ρ̇ = ρ̇_d, V = V_d; the plant's ρ̈, ρ⃛ = the reference's."""
    ctl = TrackingController(MODEL, ref)
    jerk = _jerk_of_plant(MODEL)
    for t in (0.0, 2.0):
        x, xc = ctl.state_on_reference(t), ctl.initial_extension(t)
        ev = ref.evaluate(np.array([t]))
        Vd = np.array(ctl.functions["feedforward"](x, xc, t)[0]).ravel()
        np.testing.assert_allclose(x[0:3], ev["rho_d"][0], atol=1e-14)
        assert x[5] == pytest.approx(ev["psi_d"][0], abs=1e-14)
        np.testing.assert_allclose(_R(x[3:6]) @ x[6:9], ev["rho_d_dot"][0], atol=1e-13)
        np.testing.assert_allclose(x[6:12], Vd, atol=1e-12)
        acc, jrk = (np.array(a).ravel() for a in jerk(x, xc[0], xc[1], np.zeros(3)))
        np.testing.assert_allclose(acc, ev["rho_d_ddot"][0], atol=1e-12)
        np.testing.assert_allclose(jrk, ev["rho_d_dddot"][0], atol=1e-11)


def _no_critic(name: str, **changes):
    sc = load_scenario(name)
    return sc.replace(disturbance=DisturbanceSettings(), **changes)


@pytest.mark.parametrize("name", ["helix", "figure_eight"])
def test_started_on_the_reference_the_plant_stays_on_it(name: str) -> None:
    """Feedforward exactness: x(0) on the reference, û_e ≡ 0 → errors stay at RK4 round-off (< 1e-9)."""
    res = simulate(_no_critic(name, duration=10.0, dt=0.004, initial_offset=(0.0,) * 12), critic=False)
    assert res.success, res.message
    assert res.position_error.max() < 1e-9
    assert res.heading_error.max() < 1e-9
    np.testing.assert_allclose(res.e, 0.0, atol=1e-9)  # V = V_d along the run


# ------------------------------------------------------------------ tracking from an offset
TRANSIENT = 15.0  # s; the slowest position pole is 1/s, so an O(1 m) offset decays below 1e-3 m


@pytest.mark.parametrize("name", ["helix", "figure_eight"])
def test_reference_is_tracked_from_an_offset(name: str) -> None:
    res = simulate(_no_critic(name, duration=20.0, dt=0.004), critic=False)
    assert res.success, res.message
    assert np.abs(res.scenario.initial_offset).max() >= 0.5
    late = res.t >= TRANSIENT
    assert res.position_error[0] > 0.5
    assert res.position_error[late].max() < 1e-3
    assert res.heading_error[late].max() < 1e-3
    assert np.linalg.norm(res.e[late], axis=1).max() < 1e-3


@pytest.mark.parametrize("poles", [(1.0, 1.5, 2.0), (0.8, 1.6, 2.4)])
def test_position_error_decays_at_the_slowest_pole(poles: tuple[float, float, float]) -> None:
    """log‖δ1‖ has slope −min(λ) once the faster modes and the K_z loop have died out."""
    sc = _no_critic("helix", duration=18.0, dt=0.004, gains=TrackingGains(position_poles=poles))
    res = simulate(sc, critic=False)
    assert res.success
    window = (res.t >= 8.0) & (res.t <= 16.0)
    slope = np.polyfit(res.t[window], np.log(res.position_error[window]), 1)[0]
    assert slope == pytest.approx(-min(poles), rel=0.05)


def test_hover_linearisation_has_the_designed_poles() -> None:
    """At hover the closed loop (plant + law, û_e = 0) is LTI with eigenvalues
    {−λ1, −λ2, −λ3} per axis, −K_z (×3: ω1, ω2, ζ̇), −k_ψ and −k_r."""
    from symheli.closed_loop import ClosedLoop
    from symheli.scenario import CriticSettings, Scenario

    gains = TrackingGains(position_poles=(0.7, 1.3, 2.1), attitude_rate=6.0, heading=2.5, yaw_rate=9.0)
    sc = Scenario(
        name="hov",
        duration=1.0,
        dt=0.01,
        reference=ReferenceSpec("hover", {"heading": 0.4}),
        gains=gains,
        critic=CriticSettings(enabled=False),
    )
    cl = ClosedLoop(sc)
    xa0 = np.concatenate([cl.controller.state_on_reference(0.0), cl.controller.initial_extension(0.0)])
    xa, u, t = ca.SX.sym("xa", 14), ca.SX.sym("u", 4), ca.SX.sym("t")
    f = cl.functions["tracking_rhs"]
    A = np.array(ca.Function("A", [xa, u, t], [ca.jacobian(f(xa, u, t), xa)])(xa0, np.zeros(4), 0.0))
    np.testing.assert_allclose(np.array(f(xa0, np.zeros(4), 0.0)).ravel(), 0.0, atol=1e-12)
    eig = np.sort(np.linalg.eigvals(A).real)
    expected = np.sort([-p for p in gains.position_poles] * 3 + [-6.0] * 3 + [-2.5, -9.0])
    np.testing.assert_allclose(eig, expected, atol=1e-6)
    assert np.abs(np.linalg.eigvals(A).imag).max() < 1e-6
