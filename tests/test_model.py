"""Tests of :mod:`symheli.model` against independent truth.

Oracles: Newton–Euler mechanics written out with numpy, conservation laws of
the rigid body (energy, inertial angular momentum, free fall), rotation
kinematics Ṙ = R skew(ω) integrated with scipy, and central finite
differences for the Jacobian. The seed's literal equations are reproduced
here (never in the package) to show why each deviation D1–D4 is needed.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from symheli.errors import ParameterError, SingularAttitudeError
from symheli.model import NU, NV, NX, HelicopterModel
from symheli.params import HeliParams

E3 = np.array([0.0, 0.0, 1.0])
ODE_TOL = {"method": "DOP853", "rtol": 1e-12, "atol": 1e-12}

# A non-diagonal, well-conditioned inertia (kg·m²) for the rigid-body checks.
J_FULL = ((0.18, 0.012, -0.02), (0.012, 0.34, 0.015), (-0.02, 0.015, 0.28))
J_DIAG = ((0.18, 0.0, 0.0), (0.0, 0.34, 0.0), (0.0, 0.0, 0.28))


# ----------------------------------------------------------------- oracles
def zyx(theta: np.ndarray) -> np.ndarray:
    """Independent ZYX body-to-inertial rotation from scipy, R = Rz(ψ) Ry(θ) Rx(φ).

    Parameters
    ----------
    theta : array_like, shape (3,)
        (φ, θ, ψ) [rad].

    Returns
    -------
    ndarray, shape (3, 3)
    """
    phi, th, psi = theta
    return Rotation.from_euler("ZYX", [psi, th, phi]).as_matrix()


def hat(w: np.ndarray) -> np.ndarray:
    """Cross-product matrix, ``hat(w) @ a == np.cross(w, a)``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def euler_rates(theta: np.ndarray, omega: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """True Euler-angle rates for body rate ``omega`` at attitude ``theta``.

    Rotates R(Θ) by exp(±h skew(ω)) (exact rigid-body kinematics), reads the
    ZYX angles back with scipy and takes a central difference.

    Parameters
    ----------
    theta : ndarray, shape (3,)
        (φ, θ, ψ) [rad], away from |θ| = π/2.
    omega : ndarray, shape (3,)
        Body angular velocity [rad/s].
    h : float
        Time step of the difference [s].

    Returns
    -------
    ndarray, shape (3,)
    """
    R0 = zyx(theta)

    def angles(t: float) -> np.ndarray:
        ypr = Rotation.from_matrix(R0 @ expm(t * hat(omega))).as_euler("ZYX")
        return np.unwrap(np.array([ypr[2], ypr[1], ypr[0]]) - theta) + theta

    return (angles(h) - angles(-h)) / (2 * h)


def newton_euler_Vdot(p: HeliParams, x: np.ndarray, U: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Body-frame Newton–Euler accelerations written out independently.

    m v̇ = −ω×(m v) + m g Rᵀe3 − u e3 + τ_d1 and
    𝒥 ω̇ = −ω×𝒥ω + Q_M e3 − Q_T e2 + P w + τ_d2.

    Parameters
    ----------
    p : HeliParams
        Parameters.
    x : ndarray, shape (12,)
        (ρ, Θ, v, ω).
    U : ndarray, shape (4,)
        (u, w1, w2, w3).
    tau : ndarray, shape (6,)
        Disturbance (force, torque) in the body frame.

    Returns
    -------
    ndarray, shape (6,)
        (v̇, ω̇).
    """
    R = zyx(x[3:6])
    v, w = x[6:9], x[9:12]
    J = p.J
    N2 = np.array([0.0, -p.Q_T, p.Q_M])
    vdot = -np.cross(w, v) + p.gravity * R.T @ E3 - U[0] / p.mass * E3 + tau[:3] / p.mass
    wdot = np.linalg.solve(J, -np.cross(w, J @ w) + N2 + np.asarray(p.p) * U[1:] + tau[3:])
    return np.concatenate([vdot, wdot])


def seed_literal_vdot(p: HeliParams, U: np.ndarray) -> np.ndarray:
    """Translational row of the seed's (4) taken literally.

    m v̇ = G(R) + E3 u with G(R) = m g e3 (constant) and E3 = e3; no ω×(m v).

    Parameters
    ----------
    p : HeliParams
        Parameters.
    U : ndarray, shape (4,)
        (u, w1, w2, w3).

    Returns
    -------
    ndarray, shape (3,)
        v̇ of the literal seed.
    """
    return p.gravity * E3 + U[0] / p.mass * E3


def simulate(model: HelicopterModel, x0: np.ndarray, tf: float, U: np.ndarray | None = None, n: int = 101):
    """Integrate the model's ``heli_rhs`` with held input ``U`` using scipy DOP853.

    Parameters
    ----------
    model : HelicopterModel
        Model whose ``heli_rhs`` Function is integrated.
    x0 : ndarray, shape (12,)
        Initial state.
    tf : float
        Final time [s].
    U : ndarray, shape (4,), optional
        Constant input (default zero); τ_d = 0.
    n : int
        Number of output times in [0, tf].

    Returns
    -------
    scipy.integrate OdeResult
    """
    rhs = model["heli_rhs"]
    U = np.zeros(NU) if U is None else np.asarray(U, dtype=float)
    tau = np.zeros(6)

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        return np.asarray(rhs(x, U, tau)).ravel()

    sol = solve_ivp(f, (0.0, tf), x0, t_eval=np.linspace(0.0, tf, n), **ODE_TOL)
    assert sol.success, sol.message
    return sol


def random_state(rng: np.random.Generator) -> np.ndarray:
    """A generic 12-state with |θ| < 1.2 rad."""
    x = rng.normal(size=12)
    x[3:6] = rng.uniform([-np.pi, -1.2, -np.pi], [np.pi, 1.2, np.pi])
    return x


@pytest.fixture(scope="module")
def model() -> HelicopterModel:
    """Default (X-Cell 60) model."""
    return HelicopterModel()


@pytest.fixture(scope="module")
def model_full() -> HelicopterModel:
    """Model with a non-diagonal inertia and non-unit input gains."""
    return HelicopterModel(HeliParams(inertia=J_FULL, p=(1.5, 0.7, 2.0), Q_M=0.5, Q_T=-0.3))


# ------------------------------------------------------- interface / I/O names
EXPECTED_IO = {
    "heli_A": ([("X", (6, 1))], [("A", (6, 6))]),
    "heli_kinematics": ([("X", (6, 1)), ("V", (6, 1))], [("Xdot", (6, 1))]),
    "heli_f": ([("X", (6, 1)), ("V", (6, 1))], [("f", (6, 1))]),
    "heli_g": ([], [("g", (6, 4))]),
    "heli_dynamics": (
        [("X", (6, 1)), ("V", (6, 1)), ("U", (4, 1)), ("tau_d", (6, 1))],
        [("Vdot", (6, 1))],
    ),
    "heli_rhs": ([("x", (12, 1)), ("U", (4, 1)), ("tau_d", (6, 1))], [("xdot", (12, 1))]),
    "attitude_margin": ([("x", (12, 1))], [("margin", (1, 1))]),
}


def test_function_set_is_as_documented(model):
    assert set(model.functions) == set(EXPECTED_IO)
    assert (NX, NV, NU) == (6, 6, 4)


@pytest.mark.parametrize("name", sorted(EXPECTED_IO))
def test_named_inputs_and_outputs(model, name):
    f = model[name]
    ins, outs = EXPECTED_IO[name]
    assert f.name() == name
    assert [(f.name_in(i), f.size_in(i)) for i in range(f.n_in())] == ins
    assert [(f.name_out(i), f.size_out(i)) for i in range(f.n_out())] == outs


def test_unknown_function_name_lists_available(model):
    with pytest.raises(KeyError, match="heli_rhs"):
        model["heli_nope"]


# ------------------------------------------------ equations vs. Newton–Euler
def test_heli_g_is_M_inverse_times_input_map(model_full):
    p = model_full.params
    g = np.array(model_full["heli_g"]()["g"])
    expected = np.zeros((6, 4))
    expected[2, 0] = -1.0 / p.mass  # thrust along −z_b
    expected[3:, 1:] = np.linalg.inv(p.J) @ np.diag(p.p)
    np.testing.assert_allclose(g, expected, rtol=1e-14, atol=1e-15)


def test_dynamics_match_independent_newton_euler(model_full):
    rng = np.random.default_rng(10)
    dyn = model_full["heli_dynamics"]
    f = model_full["heli_f"]
    g = np.array(model_full["heli_g"]()["g"])
    for _ in range(30):
        x = random_state(rng)
        U, tau = rng.normal(size=4), rng.normal(size=6)
        ref = newton_euler_Vdot(model_full.params, x, U, tau)
        got = np.array(dyn(x[:6], x[6:], U, tau)).ravel()
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
        # f is the input-free, disturbance-free part; g U is the rest.
        f_ref = newton_euler_Vdot(model_full.params, x, np.zeros(4), np.zeros(6))
        np.testing.assert_allclose(np.array(f(x[:6], x[6:])).ravel(), f_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got - f_ref, g @ U + np.linalg.solve(model_full.M, tau), atol=1e-12)


def test_rhs_stacks_kinematics_and_dynamics(model_full):
    rng = np.random.default_rng(11)
    for _ in range(10):
        x = random_state(rng)
        U, tau = rng.normal(size=4), rng.normal(size=6)
        xdot = np.array(model_full["heli_rhs"](x, U, tau)).ravel()
        kin = np.array(model_full["heli_kinematics"](x[:6], x[6:])).ravel()
        dyn = np.array(model_full["heli_dynamics"](x[:6], x[6:], U, tau)).ravel()
        np.testing.assert_array_equal(xdot, np.concatenate([kin, dyn]))


def test_heli_f_jacobian_matches_central_differences(model_full):
    """CasADi's exact Jacobian of heli_f vs. a central finite difference (the oracle)."""
    f = model_full["heli_f"]
    X, V = ca.SX.sym("X", 6), ca.SX.sym("V", 6)
    fx = f(X, V)
    jac = ca.Function("heli_f_jac", [X, V], [ca.jacobian(fx, ca.vertcat(X, V))])
    rng = np.random.default_rng(12)
    h = 1e-6
    for _ in range(10):
        z = random_state(rng)
        J_ad = np.array(jac(z[:6], z[6:]))
        J_fd = np.zeros((6, 12))
        for k in range(12):
            dz = np.zeros(12)
            dz[k] = h
            fp = np.array(f((z + dz)[:6], (z + dz)[6:])).ravel()
            fm = np.array(f((z - dz)[:6], (z - dz)[6:])).ravel()
            J_fd[:, k] = (fp - fm) / (2 * h)
        np.testing.assert_allclose(J_ad, J_fd, rtol=1e-6, atol=1e-7)
        # f does not depend on position ρ (translation invariance).
        np.testing.assert_array_equal(J_ad[:, :3], 0.0)


# ------------------------------------------------------------ A(Θ), (2)–(3)
def test_A_is_block_diagonal_R_T(model):
    rng = np.random.default_rng(13)
    for _ in range(20):
        X = random_state(rng)[:6]
        A = np.array(model["heli_A"](X))
        phi, th = X[3], X[4]
        # T from its inverse, the standard map ω = W Θ̇ (independent of the package).
        W = np.array(
            [
                [1.0, 0.0, -np.sin(th)],
                [0.0, np.cos(phi), np.sin(phi) * np.cos(th)],
                [0.0, -np.sin(phi), np.cos(phi) * np.cos(th)],
            ]
        )
        np.testing.assert_allclose(A[:3, :3], zyx(X[3:]), atol=1e-14)
        np.testing.assert_allclose(A[3:, 3:], np.linalg.inv(W), rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(A[:3, 3:], 0.0)
        np.testing.assert_array_equal(A[3:, :3], 0.0)


def test_kinematics_give_true_euler_rates_and_inertial_velocity(model):
    """Θ̇ of (5) equals the rate of the ZYX angles of R exp(t skew ω); ρ̇ = R v."""
    rng = np.random.default_rng(14)
    for _ in range(10):
        X = random_state(rng)[:6]
        V = rng.normal(size=6)
        Xdot = np.array(model["heli_kinematics"](X, V)).ravel()
        np.testing.assert_allclose(Xdot[:3], zyx(X[3:]) @ V[:3], atol=1e-13)
        np.testing.assert_allclose(Xdot[3:], euler_rates(X[3:], V[3:]), rtol=1e-6, atol=1e-6)


def test_seed_printed_A_gives_wrong_euler_rates(model):
    """Deviation D2: A = diag(R, −R^x) with R^x skew-symmetric cannot be (3).

    Whatever skew-symmetric matrix R^x stands for, ωᵀ(−R^x ω) = 0, whereas at
    level attitude the true Euler rates are Θ̇ = ω. We also evaluate one
    concrete reading, R^x = (R − Rᵀ)/2 (the skew-symmetric part of R).
    """
    rng = np.random.default_rng(15)
    omega = np.array([0.4, -0.3, 0.7])
    # Level attitude: true rates are ω itself; R = I so the skew part of R is 0.
    level = np.zeros(3)
    true_rates = euler_rates(level, omega)
    np.testing.assert_allclose(true_rates, omega, rtol=1e-8, atol=1e-8)
    Xdot = np.array(model["heli_kinematics"](np.zeros(6), np.concatenate([np.zeros(3), omega]))).ravel()
    np.testing.assert_allclose(Xdot[3:], true_rates, rtol=1e-8, atol=1e-8)
    for _ in range(5):
        K = hat(rng.normal(size=3))  # any skew-symmetric R^x
        assert abs(omega @ (-K @ omega)) < 1e-14
        assert omega @ true_rates > 0.5
    # The concrete reading at a generic attitude: a different Θ̇.
    theta = np.array([0.3, -0.4, 0.9])
    R = zyx(theta)
    seed_rates = -0.5 * (R - R.T) @ omega
    true_rates = euler_rates(theta, omega)
    X = np.concatenate([np.zeros(3), theta])
    ours = np.array(model["heli_kinematics"](X, np.concatenate([np.zeros(3), omega]))).ravel()[3:]
    np.testing.assert_allclose(ours, true_rates, rtol=1e-7, atol=1e-7)
    assert np.linalg.norm(seed_rates - true_rates) > 0.1


# ---------------------------------------------------------- equilibria
@pytest.mark.parametrize("psi", [0.0, 0.7, -2.5, math.pi])
def test_hover_is_an_equilibrium(model, psi):
    p = model.params
    U = model.hover_input()
    assert U[0] == p.mass * p.gravity  # positive thrust = weight
    np.testing.assert_allclose(U[1:], [0.0, p.Q_T / p.p[1], -p.Q_M / p.p[2]], rtol=1e-15)
    x = np.zeros(12)
    x[:3] = [3.0, -1.0, -10.0]  # 10 m above the origin (NED)
    x[5] = psi
    xdot = np.array(model["heli_rhs"](x, U, np.zeros(6))).ravel()
    np.testing.assert_allclose(xdot, 0.0, rtol=0, atol=1e-14)


def test_hover_input_with_full_inertia_and_gains(model_full):
    U = model_full.hover_input()
    xdot = np.array(model_full["heli_rhs"](np.zeros(12), U, np.zeros(6))).ravel()
    np.testing.assert_allclose(xdot, 0.0, rtol=0, atol=1e-14)


def test_positive_thrust_accelerates_up_and_seed_sign_would_push_down(model):
    """Deviation D4: U = [e3 u; ...] would push down in NED; we use −e3 u."""
    p = model.params
    x = np.zeros(12)
    u_hover = p.mass * p.gravity
    extra = np.array([u_hover + p.mass * 1.0, 0.0, 0.0, 0.0])  # weight + 1 m/s² worth
    vdot = np.array(model["heli_dynamics"](x[:6], x[6:], extra, np.zeros(6))).ravel()
    np.testing.assert_allclose(vdot[:3], [0.0, 0.0, -1.0], atol=1e-13)  # up = −z (NED)
    # The seed's sign: the "hover" thrust m g doubles the downward acceleration,
    # and only the negative thrust −m g would hold the vehicle.
    np.testing.assert_allclose(seed_literal_vdot(p, np.array([u_hover, 0, 0, 0])), [0, 0, 2 * p.gravity])
    np.testing.assert_allclose(seed_literal_vdot(p, np.array([-u_hover, 0, 0, 0])), 0.0, atol=1e-14)


# ----------------------------------------------------- conservation laws
@pytest.mark.parametrize("inertia", [J_DIAG, J_FULL], ids=["diagonal", "full"])
def test_torque_free_rigid_body_conserves_energy_and_momentum(inertia):
    """With Q_M = Q_T = 0 and no inputs, ½ωᵀ𝒥ω and R𝒥ω are constant."""
    model = HelicopterModel(HeliParams(inertia=inertia, Q_M=0.0, Q_T=0.0))
    J = model.params.J
    theta0 = np.array([0.1, -0.15, 0.4])
    # Angular momentum mostly vertical with a tilt, so the attitude keeps clear of θ = ±π/2
    # while ω wanders over the body (precession about a non-principal axis).
    L0 = zyx(theta0) @ np.array([0.08, -0.05, 0.9])
    omega0 = np.linalg.solve(J, zyx(theta0).T @ L0)
    x0 = np.concatenate([[0.0, 0.0, -5.0], theta0, [1.0, 0.5, -0.2], omega0])
    sol = simulate(model, x0, tf=30.0, n=301)
    omega = sol.y[9:12].T
    energy = 0.5 * np.einsum("ti,ij,tj->t", omega, J, omega)
    L = np.array([zyx(th) @ J @ w for th, w in zip(sol.y[3:6].T, omega, strict=True)])
    assert np.abs(sol.y[4]).max() < 1.0  # stayed away from the singularity
    assert np.abs(sol.y[5, -1] - theta0[2]) > 10.0  # it really spun (ψ advanced > 10 rad)
    np.testing.assert_allclose(energy, energy[0], rtol=1e-9)
    np.testing.assert_allclose(L, np.broadcast_to(L0, L.shape), rtol=0, atol=1e-9 * np.linalg.norm(L0))
    if inertia is J_FULL:
        # Body rates are not constant for a non-principal spin: a non-trivial test.
        assert np.ptp(omega, axis=0).max() > 1e-2


def test_free_fall_from_arbitrary_attitude(model):
    """No thrust: ρ̈ = g e3 in the inertial frame whatever the attitude and spin."""
    torque_free = HelicopterModel(HeliParams(Q_M=0.0, Q_T=0.0))
    p = torque_free.params
    rho0 = np.array([1.0, -2.0, -50.0])
    theta0 = np.array([0.6, -0.5, 2.0])
    v0 = np.array([3.0, -1.0, 0.5])
    omega0 = np.array([0.4, -0.3, 1.2])
    x0 = np.concatenate([rho0, theta0, v0, omega0])
    sol = simulate(torque_free, x0, tf=3.0, n=61)
    t = sol.t
    vel_inertial0 = zyx(theta0) @ v0
    rho_exact = rho0[:, None] + np.outer(vel_inertial0, t) + 0.5 * p.gravity * np.outer(E3, t**2)
    np.testing.assert_allclose(sol.y[:3], rho_exact, rtol=0, atol=1e-8)
    vel = np.array([zyx(th) @ v for th, v in zip(sol.y[3:6].T, sol.y[6:9].T, strict=True)]).T
    np.testing.assert_allclose(vel, vel_inertial0[:, None] + p.gravity * np.outer(E3, t), atol=1e-8)
    assert np.ptp(sol.y[3:6], axis=1).max() > 1.0  # the attitude moved a lot meanwhile
    # Mechanical energy ½ m |ρ̇|² − m g z (z down) is conserved.
    energy = 0.5 * p.mass * np.sum(sol.y[6:9] ** 2, axis=0) - p.mass * p.gravity * sol.y[2]
    np.testing.assert_allclose(energy, energy[0], rtol=1e-10)


def test_gravity_is_inertial_seed_constant_body_gravity_is_not():
    """Deviation D3 (gravity): G = m g e3 in the body frame is wrong once tilted."""
    model = HelicopterModel(HeliParams(Q_M=0.0, Q_T=0.0))
    p = model.params
    theta = np.array([0.5, 0.3, -1.0])
    x = np.concatenate([np.zeros(3), theta, np.zeros(6)])
    vdot = np.array(model["heli_dynamics"](x[:6], x[6:], np.zeros(4), np.zeros(6))).ravel()[:3]
    np.testing.assert_allclose(zyx(theta) @ vdot, p.gravity * E3, atol=1e-14)
    seed_inertial = zyx(theta) @ seed_literal_vdot(p, np.zeros(4))
    assert np.linalg.norm(seed_inertial - p.gravity * E3) > 0.1 * p.gravity


def test_spinning_body_keeps_constant_inertial_velocity():
    """Deviation D3 (ω×mv): a yawing, hovering vehicle with body speed moves in a straight line.

    Level attitude, steady spin about the principal z axis, thrust = weight,
    body velocity (2, 0.5, 0) m/s: no net inertial force, so ρ̇ is constant.
    """
    model = HelicopterModel(HeliParams(Q_M=0.0, Q_T=0.0))
    p = model.params
    U = model.hover_input()
    theta0 = np.array([0.0, 0.0, 0.3])
    v0 = np.array([2.0, 0.5, 0.0])
    r = 1.5  # yaw rate [rad/s]
    x0 = np.concatenate([[0.0, 0.0, -20.0], theta0, v0, [0.0, 0.0, r]])
    sol = simulate(model, x0, tf=8.0, n=81, U=U)
    vel0 = zyx(theta0) @ v0
    np.testing.assert_allclose(sol.y[:3], x0[:3, None] + np.outer(vel0, sol.t), rtol=0, atol=1e-8)
    assert sol.y[5, -1] - theta0[2] == pytest.approx(r * 8.0, rel=1e-9)  # it spun ~2 turns
    # The body-frame velocity counter-rotates (that is the ω×v term at work).
    np.testing.assert_allclose(np.linalg.norm(sol.y[6:9], axis=0), np.linalg.norm(v0), rtol=1e-10)
    # The seed's literal (4) has v̇ = 0 here (weight balanced, no ω×v), so its
    # inertial acceleration d/dt(R v) = R(ω×v + v̇) is centripetal, not zero:
    # the vehicle would circle with radius |v|/r without any horizontal force.
    seed_vdot = seed_literal_vdot(p, np.array([-p.mass * p.gravity, 0, 0, 0]))
    np.testing.assert_allclose(seed_vdot, 0.0, atol=1e-14)
    omega = np.array([0.0, 0.0, r])
    seed_acc = zyx(theta0) @ (np.cross(omega, v0) + seed_vdot)
    assert np.linalg.norm(seed_acc) == pytest.approx(r * np.linalg.norm(v0), rel=1e-12)
    vdot = np.array(model["heli_dynamics"](x0[:6], x0[6:], U, np.zeros(6))).ravel()[:3]
    np.testing.assert_allclose(zyx(theta0) @ (np.cross(omega, v0) + vdot), 0.0, atol=1e-13)


# ------------------------------------------------------------ validation
@pytest.mark.parametrize("margin", [0.0, -0.1, math.pi / 2, 2.0, math.nan, math.inf, True, "0.05"])
def test_bad_singularity_margin_is_refused(margin):
    with pytest.raises(ParameterError, match="singularity_margin"):
        HelicopterModel(singularity_margin=margin)


def test_params_must_be_heliparams():
    with pytest.raises(ParameterError, match="params must be a HeliParams"):
        HelicopterModel(params={"mass": 8.2})  # type: ignore[arg-type]


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_check_attitude_refuses_near_pitch_singularity(sign):
    model = HelicopterModel(singularity_margin=0.1)
    limit = math.pi / 2 - 0.1
    model.check_attitude([0.3, sign * (limit - 1e-6), 2.0])  # accepted
    model.check_attitude([3.0, 0.0, -3.0])  # large roll and yaw are fine
    for th in (limit, limit + 1e-6, math.pi / 2, 2.0):
        with pytest.raises(SingularAttitudeError, match=r"x0: pitch theta=.*Euler singularity"):
            model.check_attitude([0.0, sign * th, 0.0], where="x0")


def test_check_attitude_refuses_non_finite():
    with pytest.raises(SingularAttitudeError, match="attitude"):
        HelicopterModel().check_attitude([math.nan, 0.0, 0.0])


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_attitude_margin_changes_sign_at_the_limit(sign):
    model = HelicopterModel(singularity_margin=0.05)
    f = model["attitude_margin"]
    limit = math.pi / 2 - 0.05
    x = np.zeros(12)
    values = []
    for th in (0.0, limit - 1e-6, limit + 1e-6, math.pi / 2):
        x[4] = sign * th
        values.append(float(f(x)))
    assert values[0] == pytest.approx(limit)
    assert values[1] > 0 > values[2] > values[3]
    assert values[1] == pytest.approx(1e-6, abs=1e-12)
    # Consistent with check_attitude: positive margin ⇔ accepted.
    x[4] = sign * (limit - 1e-3)
    assert float(f(x)) > 0
    model.check_attitude(x[3:6])
