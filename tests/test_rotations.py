"""Tests of :mod:`symheli.rotations` against independent truth.

Oracles: elementary rotations built with numpy, scipy's
``Rotation.from_euler('ZYX', [ψ, θ, φ])``, and direct integration of the
rotation-matrix kinematics Ṙ = R skew(ω) (body angular velocity).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from symheli.rotations import (
    euler_rate_matrix,
    rotation_functions,
    rotation_matrix,
    seed_printed_rotation,
    skew,
)

FNS = rotation_functions()
R_FN = FNS["R"]
T_FN = FNS["T"]
SKEW_FN = FNS["skew"]

_TH = ca.SX.sym("Theta", 3)
SEED_R_FN = ca.Function("seed_R", [_TH], [seed_printed_rotation(_TH)])

# Generic angles away from the pitch singularity.
angle = st.floats(-np.pi, np.pi, allow_nan=False)
pitch = st.floats(-1.5, 1.5, allow_nan=False)


# ----------------------------------------------------------------- oracles
def rx(a: float) -> np.ndarray:
    """Elementary rotation about x by ``a`` (active, right-handed).

    Parameters
    ----------
    a : float
        Angle [rad].

    Returns
    -------
    ndarray, shape (3, 3)
    """
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def ry(a: float) -> np.ndarray:
    """Elementary rotation about y by ``a`` (see :func:`rx`)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rz(a: float) -> np.ndarray:
    """Elementary rotation about z by ``a`` (see :func:`rx`)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def zyx(theta: np.ndarray) -> np.ndarray:
    """Independent ZYX body-to-inertial rotation Rz(ψ) Ry(θ) Rx(φ).

    Parameters
    ----------
    theta : array_like, shape (3,)
        (φ, θ, ψ) roll, pitch, yaw [rad].

    Returns
    -------
    ndarray, shape (3, 3)
    """
    phi, th, psi = theta
    return rz(psi) @ ry(th) @ rx(phi)


def vee(S: np.ndarray) -> np.ndarray:
    """Inverse of the hat map: the vector ``w`` with ``skew(w) == S`` (antisymmetric part)."""
    A = 0.5 * (S - S.T)
    return np.array([A[2, 1], A[0, 2], A[1, 0]])


def omega_of_t(t: float) -> np.ndarray:
    """A smooth, time-varying body angular velocity [rad/s] used as test input."""
    return np.array(
        [0.6 * np.sin(1.3 * t) + 0.2, 0.4 * np.cos(0.7 * t), -0.5 + 0.3 * np.sin(2.1 * t + 0.4)]
    )


def random_angles(rng: np.random.Generator, n: int, pitch_max: float = 1.4) -> np.ndarray:
    """``n`` random (φ, θ, ψ) with |θ| ≤ ``pitch_max``, shape (n, 3)."""
    return np.column_stack(
        [
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(-pitch_max, pitch_max, n),
            rng.uniform(-np.pi, np.pi, n),
        ]
    )


def R_num(theta: np.ndarray) -> np.ndarray:
    """Evaluate the package's R(Θ) Function."""
    return np.array(R_FN(theta))


def T_num(theta: np.ndarray) -> np.ndarray:
    """Evaluate the package's T(Θ) Function."""
    return np.array(T_FN(theta))


# --------------------------------------------------------------- skew
def test_skew_is_the_cross_product_matrix():
    rng = np.random.default_rng(0)
    for _ in range(20):
        w, a = rng.normal(size=3), rng.normal(size=3)
        S = np.array(SKEW_FN(w))
        np.testing.assert_allclose(S @ a, np.cross(w, a), rtol=0, atol=1e-14)
        np.testing.assert_array_equal(S, -S.T)


def test_rotation_functions_named_io():
    assert (R_FN.name(), R_FN.name_in(), R_FN.name_out()) == ("R", ["Theta"], ["R"])
    assert (T_FN.name(), T_FN.name_in(), T_FN.name_out()) == ("T", ["Theta"], ["T"])
    assert (SKEW_FN.name(), SKEW_FN.name_in(), SKEW_FN.name_out()) == ("skew", ["w"], ["S"])
    for f in (R_FN, T_FN):
        assert f.size_in(0) == (3, 1) and f.size_out(0) == (3, 3)


# --------------------------------------------------------------- R(Θ)
@settings(derandomize=True, max_examples=200, deadline=None)
@given(angle, pitch, angle)
def test_R_is_a_proper_rotation(phi, th, psi):
    R = R_num(np.array([phi, th, psi]))
    np.testing.assert_allclose(R.T @ R, np.eye(3), rtol=0, atol=1e-14)
    assert abs(np.linalg.det(R) - 1.0) < 1e-14


def test_R_equals_independent_zyx_product_and_scipy():
    rng = np.random.default_rng(1)
    Th = random_angles(rng, 500, pitch_max=np.pi)
    Rs = np.array(R_FN.map(len(Th))(Th.T)).T.reshape(len(Th), 3, 3).transpose(0, 2, 1)
    ref_np = np.array([zyx(t) for t in Th])
    ref_sp = Rotation.from_euler("ZYX", Th[:, ::-1]).as_matrix()
    np.testing.assert_allclose(Rs, ref_np, rtol=0, atol=1e-14)
    np.testing.assert_allclose(Rs, ref_sp, rtol=0, atol=1e-14)


def test_R_maps_body_to_inertial():
    # Pure yaw by +90°: the body x axis (nose) points along inertial y (east).
    R = R_num(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    # Pure pitch up by +θ: the nose rises, i.e. its NED z (down) component is −sin θ.
    th = 0.3
    R = R_num(np.array([0.0, th, 0.0]))
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [np.cos(th), 0.0, -np.sin(th)], atol=1e-15)
    # Roll right by +φ: the right wing (body y) dips, NED z component +sin φ.
    phi = 0.4
    R = R_num(np.array([phi, 0.0, 0.0]))
    np.testing.assert_allclose(R @ [0.0, 1.0, 0.0], [0.0, np.cos(phi), np.sin(phi)], atol=1e-15)


def test_seed_printed_R_is_not_orthogonal():
    """Deviation D1: the printed (1,3) entry cφ sθ cψ + sθ sψ breaks orthogonality."""
    rng = np.random.default_rng(2)
    Th = random_angles(rng, 200)
    worst_orth, worst_det = [], []
    for t in Th:
        Rp = np.array(SEED_R_FN(t))
        worst_orth.append(np.abs(Rp.T @ Rp - np.eye(3)).max())
        worst_det.append(abs(np.linalg.det(Rp) - 1.0))
    # Every generic sample is far from a rotation (not a rounding effect).
    assert min(worst_orth) > 1e-6
    assert np.median(worst_orth) > 1e-2
    assert np.median(worst_det) > 1e-3
    # A concrete, reproducible witness.
    t = np.array([0.3, -0.7, 1.1])
    Rp = np.array(SEED_R_FN(t))
    assert np.abs(Rp.T @ Rp - np.eye(3)).max() > 0.2
    assert abs(np.linalg.det(Rp) - 1.0) > 1e-2


def test_seed_printed_R_differs_only_in_entry_13_by_the_typo():
    rng = np.random.default_rng(3)
    for t in random_angles(rng, 50):
        phi, th, psi = t
        diff = np.array(SEED_R_FN(t)) - zyx(t)
        expected = np.zeros((3, 3))
        expected[0, 2] = (np.sin(th) - np.sin(phi)) * np.sin(psi)
        np.testing.assert_allclose(diff, expected, rtol=0, atol=1e-14)
    # ...so it happens to be right only when sin φ = sin θ or sin ψ = 0.
    t = np.array([0.5, 0.5, 1.0])
    np.testing.assert_allclose(np.array(SEED_R_FN(t)), zyx(t), atol=1e-15)


# --------------------------------------------------------------- T(Θ)
def test_T_matches_definition_via_R_derivative():
    """Along Θ(s) = Θ0 + s Θ̇, ω = vee(Rᵀ dR/ds) and T(Θ0) ω must return Θ̇."""
    rng = np.random.default_rng(4)
    h = 1e-6
    for t0 in random_angles(rng, 50):
        thdot = rng.normal(size=3)
        dR = (zyx(t0 + h * thdot) - zyx(t0 - h * thdot)) / (2 * h)
        omega = vee(zyx(t0).T @ dR)
        np.testing.assert_allclose(T_num(t0) @ omega, thdot, rtol=1e-7, atol=1e-7)


def test_T_inverse_is_the_standard_body_rate_map():
    rng = np.random.default_rng(5)
    for phi, th, _ in random_angles(rng, 50):
        cf, sf, ct, s_t = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th)
        W = np.array([[1.0, 0.0, -s_t], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])
        np.testing.assert_allclose(T_num(np.array([phi, th, 0.3])) @ W, np.eye(3), atol=1e-12)
    # T does not depend on yaw.
    np.testing.assert_array_equal(T_num(np.array([0.2, 0.3, 0.0])), T_num(np.array([0.2, 0.3, 2.0])))


def test_T_is_singular_at_pitch_pi_over_2():
    # det T = 1/cos θ → ∞ as θ → π/2.
    for th in (0.0, 0.5, 1.0, 1.5, 1.57):
        assert np.linalg.det(T_num(np.array([0.3, th, 0.0]))) == pytest.approx(1 / np.cos(th), rel=1e-12)


def test_integrated_euler_rates_reproduce_rotation_kinematics():
    """Integrate Θ̇ = T(Θ) ω(t) and Ṙ = R skew(ω(t)) independently; R(Θ(t)) must equal R(t)."""
    theta0 = np.array([0.2, -0.3, 0.5])
    t_eval = np.linspace(0.0, 4.0, 41)
    tol = {"rtol": 1e-12, "atol": 1e-12, "method": "DOP853"}

    def euler_ode(t, th):
        return T_num(th) @ omega_of_t(t)

    def rot_ode(t, r):
        R = r.reshape(3, 3)
        w = omega_of_t(t)
        S = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        return (R @ S).ravel()

    sol_e = solve_ivp(euler_ode, (0.0, 4.0), theta0, t_eval=t_eval, **tol)
    sol_r = solve_ivp(rot_ode, (0.0, 4.0), zyx(theta0).ravel(), t_eval=t_eval, **tol)
    assert sol_e.success and sol_r.success
    # The attitude actually moves a lot, and stays away from the singularity.
    assert np.abs(sol_e.y[:, -1] - theta0).max() > 0.5
    assert np.abs(sol_e.y[1]).max() < 1.45
    for k in range(len(t_eval)):
        np.testing.assert_allclose(zyx(sol_e.y[:, k]), sol_r.y[:, k].reshape(3, 3), rtol=0, atol=1e-9)


def test_symbolic_helpers_agree_with_functions():
    th = ca.SX.sym("th", 3)
    w = ca.SX.sym("w", 3)
    f = ca.Function("f", [th, w], [rotation_matrix(th), euler_rate_matrix(th), skew(w)])
    t0, w0 = np.array([0.1, 0.2, 0.3]), np.array([1.0, -2.0, 0.5])
    R, T, S = (np.array(o) for o in f(t0, w0))
    np.testing.assert_array_equal(R, R_num(t0))
    np.testing.assert_array_equal(T, T_num(t0))
    np.testing.assert_array_equal(S, np.array(SKEW_FN(w0)))
