"""Attitude kinematics: skew(·), R(Θ) and T(Θ) (eqs. 2–3 of the seed paper).

Conventions: Θ = (φ, θ, ψ) are roll, pitch, yaw (ZYX Euler angles); R(Θ) maps
body-frame vectors to the inertial NED frame, R = R_z(ψ) R_y(θ) R_x(φ); T(Θ)
maps body angular velocity to Euler-angle rates, Θ̇ = T(Θ) ω. T is singular at
θ = ±π/2.

The seed prints R(Θ) with entry (1,3) = cφ sθ cψ + sθ sψ, which is not
orthogonal; the ZYX entry is cφ sθ cψ + sφ sψ (docs/deviations.md, D1).
:func:`seed_printed_rotation` keeps the printed matrix for the test that shows it.
"""

from __future__ import annotations

import casadi as ca

__all__ = [
    "euler_rate_matrix",
    "rotation_functions",
    "rotation_matrix",
    "seed_printed_rotation",
    "skew",
]


def skew(w: ca.SX) -> ca.SX:
    """Skew-symmetric matrix with ``skew(w) @ a == cross(w, a)``."""
    return ca.vertcat(
        ca.horzcat(0, -w[2], w[1]),
        ca.horzcat(w[2], 0, -w[0]),
        ca.horzcat(-w[1], w[0], 0),
    )


def rotation_matrix(Theta: ca.SX) -> ca.SX:
    """Body-to-inertial rotation R(Θ) (ZYX, φ roll, θ pitch, ψ yaw), used in (2)."""
    phi, th, psi = Theta[0], Theta[1], Theta[2]
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, st = ca.cos(th), ca.sin(th)
    cp, sp = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp),
        ca.horzcat(ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
        ca.horzcat(-st, sf * ct, cf * ct),
    )


def seed_printed_rotation(Theta: ca.SX) -> ca.SX:
    """R(Θ) exactly as printed in the seed, with the typo in entry (1,3).

    Kept only to demonstrate (in the tests) that the printed matrix is not a
    rotation. Do not use it in models.
    """
    phi, th, psi = Theta[0], Theta[1], Theta[2]
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, st = ca.cos(th), ca.sin(th)
    cp, sp = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(ct * cp, sf * st * cp - cf * sp, cf * st * cp + st * sp),
        ca.horzcat(ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
        ca.horzcat(-st, sf * ct, cf * ct),
    )


def euler_rate_matrix(Theta: ca.SX) -> ca.SX:
    """Euler-rate map T(Θ) of (3), Θ̇ = T(Θ) ω (singular at θ = ±π/2)."""
    phi, th = Theta[0], Theta[1]
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, tt = ca.cos(th), ca.tan(th)
    return ca.vertcat(
        ca.horzcat(1, sf * tt, cf * tt),
        ca.horzcat(0, cf, -sf),
        ca.horzcat(0, sf / ct, cf / ct),
    )


def rotation_functions() -> dict[str, ca.Function]:
    """Named Functions ``R(Theta)->R``, ``T(Theta)->T`` and ``skew(w)->S``."""
    Theta = ca.SX.sym("Theta", 3)
    w = ca.SX.sym("w", 3)
    return {
        "R": ca.Function("R", [Theta], [rotation_matrix(Theta)], ["Theta"], ["R"]),
        "T": ca.Function("T", [Theta], [euler_rate_matrix(Theta)], ["Theta"], ["T"]),
        "skew": ca.Function("skew", [w], [skew(w)], ["w"], ["S"]),
    }
