"""The ``[plant]`` table: a flown plant that differs from the model (issue 22, part 1).

Oracles: a numpy Newton–Euler right-hand side with the true parameters and the wind force rotated by
scipy's rotation (not the package's model code); the closed form of the 1 − cosine gust; the
nominal loop's Functions (the controllers must not see the plant table); and, for the flown
plant, the hover sag of feedforward-only flight with a heavier plant (steady state from the
closed loop's own equilibrium is not used: the sag is checked against a closed form).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from symheli.closed_loop import ClosedLoop
from symheli.errors import ScenarioError
from symheli.scenario import PlantSettings, Scenario, load_scenario

E3 = np.array([0.0, 0.0, 1.0])


def _rhs_numpy(x: np.ndarray, U: np.ndarray, tau: np.ndarray, m: float, J: np.ndarray, g: float,
               QM: float, QT: float, p: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Corrected (1)–(6) in numpy with an inertial force F added at the centre of mass."""
    phi, th, psi = x[3:6]
    R = Rotation.from_euler("ZYX", [psi, th, phi]).as_matrix()
    T = np.array([[1, math.sin(phi) * math.tan(th), math.cos(phi) * math.tan(th)],
                  [0, math.cos(phi), -math.sin(phi)],
                  [0, math.sin(phi) / math.cos(th), math.cos(phi) / math.cos(th)]])
    v, w = x[6:9], x[9:12]
    N2 = np.array([0.0, -QT, QM])
    vdot = -np.cross(w, v) + g * R.T @ E3 + (-U[0] * E3 + tau[0:3] + R.T @ F) / m
    wdot = np.linalg.solve(J, -np.cross(w, J @ w) + N2 + p * U[1:4] + tau[3:6])
    return np.concatenate([R @ v, T @ w, vdot, wdot])


TRUE = dict(mass=9.5, inertia=((0.25, 0.01, 0.0), (0.01, 0.3, 0.0), (0.0, 0.0, 0.2)), gravity=9.79,
            Q_M=0.5, Q_T=0.1, p=(1.1, 0.9, 1.2))


def test_plant_overrides_reach_the_plant_only() -> None:
    sc = load_scenario("small")
    pl = PlantSettings(**TRUE, wind=(1.5, -0.7, 0.3), gust_amplitude=(0.5, 1.0, -2.0), gust_start=1.0, gust_length=0.8)
    cl_true = ClosedLoop(sc.replace(plant=pl))
    cl_nom = ClosedLoop(sc)
    assert cl_true.plant.params == sc.plant_params.__class__(**{**sc.params.to_dict(), **TRUE,
                                                               "inertia": TRUE["inertia"]})
    assert cl_true.model.params == sc.params and cl_nom.plant is cl_nom.model
    rng = np.random.default_rng(7)
    for t in (0.3, 1.2, 1.4, 1.75):
        x = cl_nom.controller.state_on_reference(t) + rng.normal(scale=0.1, size=12)
        xc = cl_nom.controller.initial_extension(t) + rng.normal(scale=[1.0, 0.5])
        G = rng.normal(scale=0.05, size=cl_nom.L)
        s = np.concatenate([x, xc, G, [0.2]])
        w = np.concatenate([rng.normal(scale=0.3, size=6), rng.normal(scale=0.01, size=12)])
        # the controllers, the critic and the cost are the nominal ones
        out_t = cl_true.functions["closed_loop_outputs"](s, t, w)
        out_n = cl_nom.functions["closed_loop_outputs"](s, t, w)
        for a, b in zip(out_t, out_n, strict=True):
            np.testing.assert_array_equal(np.array(a), np.array(b))
        sd_t = np.array(cl_true.functions["closed_loop_rhs"](s, t, w)).ravel()
        sd_n = np.array(cl_nom.functions["closed_loop_rhs"](s, t, w)).ravel()
        np.testing.assert_array_equal(sd_t[12:], sd_n[12:])
        # the plant is the true one, with the wind and the gust
        U = np.array(out_n[4]).ravel()
        F = pl.force(np.array([t]))[0]
        expect = _rhs_numpy(x, U, w[0:6], TRUE["mass"], np.array(TRUE["inertia"]), TRUE["gravity"], TRUE["Q_M"],
                            TRUE["Q_T"], np.array(TRUE["p"]), F)
        np.testing.assert_allclose(sd_t[0:12], expect, rtol=1e-11, atol=1e-11)
        # true_tracking_rhs: the tracking_rhs loop on the true plant
        xa = np.concatenate([x, xc])
        u = rng.normal(size=4)
        ctl = cl_nom.controller.functions["feedforward"](x, xc, t)
        u_d = np.array(ctl[1]).ravel()
        ft = np.array(cl_true.functions["true_tracking_rhs"](xa, u, t)).ravel()
        np.testing.assert_allclose(ft[0:12], _rhs_numpy(x, u_d + u, np.zeros(6), TRUE["mass"],
                                                        np.array(TRUE["inertia"]), TRUE["gravity"], TRUE["Q_M"],
                                                        TRUE["Q_T"], np.array(TRUE["p"]), F), rtol=1e-11, atol=1e-11)
        np.testing.assert_array_equal(ft[12:14], np.array(ctl[2]).ravel())
    assert "true_tracking_rhs" not in cl_nom.functions


def test_one_minus_cosine_gust_shape() -> None:
    pl = PlantSettings(wind=(1.0, 0.0, 0.0), gust_amplitude=(0.0, 2.0, 0.0), gust_start=3.0, gust_length=2.0)
    t = np.array([0.0, 2.999, 3.0, 3.5, 4.0, 4.5, 5.0, 5.001, 9.0])
    F = pl.force(t)
    np.testing.assert_array_equal(F[:, 0], 1.0)
    np.testing.assert_allclose(F[:, 1], [0, 0, 0, 1.0, 2.0, 1.0, 0, 0, 0],
                               atol=1e-15)
    # C¹: the symbolic force agrees with numpy, and its derivative is continuous at the edges
    import casadi as ca

    ts = ca.SX.sym("t")
    f = ca.Function("f", [ts], [pl.force_expr(ts)])
    for tk in np.linspace(2.5, 5.5, 31):
        np.testing.assert_allclose(np.array(f(tk)).ravel(), pl.force(np.array([tk]))[0], atol=1e-15)
    h = 1e-6
    for edge in (3.0, 5.0):
        left = (pl.force(np.array([edge]))[0, 1] - pl.force(np.array([edge - h]))[0, 1]) / h
        right = (pl.force(np.array([edge + h]))[0, 1] - pl.force(np.array([edge]))[0, 1]) / h
        assert abs(left) < 1e-5 and abs(right) < 1e-5


def test_plant_table_round_trips_and_nominal_dict_is_unchanged() -> None:
    sc = load_scenario("hover")
    assert "plant" not in sc.to_dict() and sc.plant is None and sc.plant_params is sc.params
    sc2 = sc.replace(plant=PlantSettings(mass=9.84, wind=(2.0, 0.0, 0.0)))
    d = sc2.to_dict()
    assert d["plant"]["mass"] == 9.84 and "inertia" not in d["plant"]
    assert Scenario.from_dict(d) == sc2
    assert sc2.plant_params.mass == 9.84 and sc2.plant_params.inertia == sc.params.inertia
    assert hash(sc2) != hash(sc)


@pytest.mark.parametrize(("table", "words"), [
    ({"mass": -1.0}, ("plant.mass", "positive")),
    ({"inertia": [[1.0, 0, 0], [0, 1.0, 0]]}, ("plant.inertia", "shape")),
    ({"p": [1.0, 1.0]}, ("plant.p",)),
    ({"wind": [1.0, float("nan"), 0.0]}, ("plant.wind", "finite")),
    ({"gust_start": -1.0}, ("plant.gust_start",)),
    ({"gust_length": 0.0}, ("plant.gust_length",)),
    ({"Q_M": "a"}, ("plant.Q_M",)),
    ({"masss": 9.0}, ("plant", "masss")),
])
def test_bad_plant_tables_are_refused_naming_the_key(table, words) -> None:
    d = load_scenario("small").to_dict()
    d["plant"] = table
    with pytest.raises(ScenarioError) as info:
        Scenario.from_dict(d)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_python_api_refuses_a_plant_that_is_not_a_table() -> None:
    with pytest.raises(ScenarioError, match="plant must be a PlantSettings or None; got dict"):
        load_scenario("small").replace(plant={"mass": 9.0})


def test_heavier_plant_sags_by_the_closed_form_under_feedforward_only() -> None:
    """Hover, feedforward only (critic off), plant mass m(1 + ε): the loop settles with a sag s (down).

    At the level equilibrium the true force balance gives ζ = m(1 + ε)ḡ. The controller's
    ż_des is the derivative of z_des along the *nominal* dynamics, whose v̇_z = ḡ − ζ/m = −ḡε ≠ 0,
    and z_des3 depends on v_z through a1 δ̇1 (∂z_des3/∂v_z = m a1): ż_des3 = −m a1 ḡ ε. With ζ̇ = 0,
    ż3 = ż_des3 + K_z(z_des3 − 0) = 0 gives z_des3 = m a1 ḡ ε / K_z, and z_des3 =
    m a2 (ḡ − ζ/m) + m a0 s = −m a2 ḡ ε + m a0 s, so s = ḡ ε (a2 + a1/K_z)/a0.
    """
    sc = load_scenario("hover")
    sc = sc.replace(critic=sc.critic.__class__(enabled=False), duration=25.0, dt=0.005,
                    initial_offset=(0.0,) * 12, disturbance=sc.disturbance.__class__())
    eps = 0.05
    from symheli.simulation import simulate

    r = simulate(sc.replace(plant=PlantSettings(mass=sc.params.mass * (1 + eps))))
    a2, a1, a0 = sc.gains.chain_coefficients
    sag = sc.params.gravity * eps * (a2 + a1 / sc.gains.attitude_rate) / a0
    d = r.rho_d[-1] - r.x[-1, 0:3]
    assert d[2] == pytest.approx(-sag, rel=1e-6)
    assert abs(d[0]) < 1e-9 and abs(d[1]) < 1e-9
