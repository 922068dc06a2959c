"""Exact tracking-error coordinates z of the closed loop and their dynamics ż = f_z(z, t) + g_z u_e.

The seed's critic learns on the *model* error system (10), ė = f(X, V_d + e) − f(X, V_d) + g u_e,
which is neither the true error dynamics (V_d depends on the state and on time) nor
stabilisable (docs/deviations.md D14). This module builds the error system the closed loop
actually has (an extension beyond the seed, docs/critic.md "The augmented formulation"):

* the closed-loop state xa = (ρ, Θ, v, ω, ζ, ζ̇) ∈ R¹⁴ (plant + thrust extension of the
  feedforward), driven by ẋa = F(xa, u_e, t) = plant(x, u_d(xa, t) + u_e) ⊕ ẋc(xa, t);
* the reference state xa_ref(t) (position, flat attitude, body velocity, rates, thrust and its
  rate on the reference — :meth:`ErrorCoordinates.reference_state`);
* the error z = Ψ(xa, t) = D(t)(xa − xa_ref(t)), with the position error rotated into the
  reference heading frame, Rz(ψ_d(t))ᵀ(ρ − ρ_d(t)), and the heading error wrapped. Every other
  component (attitude, body velocity, body rate, ζ, ζ̇) is already expressed in the body frame.
  In this frame a helix flown tangentially (constant yaw rate, constant climb) and a hover are
  stationary: f_z does not depend on t (tested);
* its exact dynamics, by the chain rule in CasADi (no hand-derived formula):
  ż = ∂Ψ/∂xa · F(Ψ⁻¹(z, t), u_e, t) + ∂Ψ/∂t = f_z(z, t) + g_z u_e, with
  f_z(0, t) = 0 (z = 0 is the reference) and g_z = ∂Ψ/∂xa · ∂F/∂u_e constant;
* the running cost (11) in these coordinates: Q(e(z, t)) with e = V − V_d the velocity error (9).

For other references (e.g. the figure eight) f_z depends on t through the reference's
derivatives ρ̇_d … ρ⁗_d, ψ̇_d, ψ̈_d expressed in the heading frame, and through the flat
attitude they imply; :meth:`ErrorCoordinates.time_dependence` measures ‖∂f_z/∂t‖.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.linalg as sla

from . import _validation as v
from .model import HelicopterModel
from .rotations import euler_rate_matrix, rotation_matrix
from .system import ControlAffine
from .tracking import TrackingController

__all__ = ["J1_REGULARISATION", "Z_NAMES", "ErrorCoordinates", "heading_frame_error", "reference_state_expr"]

Z_NAMES = (
    "dx_h", "dy_h", "dz", "dphi", "dtheta", "dpsi", "dvx", "dvy", "dvz", "dwx", "dwy", "dwz", "dzeta", "dzeta_dot",
)  # fmt: skip
"""Names of the components of z: heading-frame position error, attitude, body velocity, rate, thrust errors."""

J1_REGULARISATION: float = 1e-3
"""ε of the Lyapunov candidate J1 = ½ zᵀ P_ε z, P_ε the CARE solution for Q_z + ε I (Lemma 1)."""


def reference_state_expr(controller: TrackingController, t: ca.SX) -> ca.SX:
    """Symbolic xa_ref(t): position, flat attitude, body velocities, ω_d, ζ = m‖ḡe3 − ρ̈_d‖, ζ̇.

    The attitude is the flat one (thrust axis along ḡe3 − ρ̈_d, heading ψ_d), the body rate
    ω = T(Θ)⁻¹ Θ̇ along it, the thrust state ζ = m‖ḡe3 − ρ̈_d‖ and its time derivative.
    """
    m, g0 = controller.model.params.mass, controller.model.params.gravity
    ref = controller.reference.function(t)
    rd, rd1, rd2 = ref[0], ref[1], ref[2]
    psi = ref[5]
    a = g0 * ca.DM([0, 0, 1]) - rd2
    nrm = ca.norm_2(a)
    b3 = a / nrm
    c, s = ca.cos(psi), ca.sin(psi)
    bx = c * b3[0] + s * b3[1]
    by = -s * b3[0] + c * b3[1]
    phi = -ca.asin(by)
    th = ca.atan2(bx, b3[2])
    Theta = ca.vertcat(phi, th, psi)
    R = rotation_matrix(Theta)
    vel = R.T @ rd1
    Theta_dot = ca.jacobian(Theta, t)
    om = ca.solve(euler_rate_matrix(Theta), Theta_dot)
    zeta = m * nrm
    zeta_dot = ca.jacobian(zeta, t)
    return ca.vertcat(rd, Theta, vel, om, zeta, zeta_dot)


def heading_frame_error(controller: TrackingController, xa: ca.SX, t: ca.SX) -> ca.SX:
    """z = Ψ(xa, t): xa − xa_ref(t) with the position error in the reference heading frame, ψ wrapped."""
    ref = controller.reference.function(t)
    psi = ref[5]
    c, s = ca.cos(psi), ca.sin(psi)
    Rz_T = ca.vertcat(ca.horzcat(c, s, 0), ca.horzcat(-s, c, 0), ca.horzcat(0, 0, 1))
    d = xa - reference_state_expr(controller, t)
    dpsi = ca.atan2(ca.sin(d[5]), ca.cos(d[5]))
    return ca.vertcat(Rz_T @ d[0:3], d[3:5], dpsi, d[6:14])


def _heading_frame_inverse(controller: TrackingController, z: ca.SX, t: ca.SX) -> ca.SX:
    """xa = Ψ⁻¹(z, t) (the heading error is taken as is, so Ψ(Ψ⁻¹(z)) = z for |z_ψ| < π)."""
    psi = controller.reference.function(t)[5]
    c, s = ca.cos(psi), ca.sin(psi)
    Rz = ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
    return reference_state_expr(controller, t) + ca.vertcat(Rz @ z[0:3], z[3:14])


@dataclass(frozen=True)
class ErrorCoordinates:
    """The exact error coordinates of a tracking closed loop (see the module docstring).

    Parameters
    ----------
    model : HelicopterModel
    controller : TrackingController
        Kinematic controller + feedforward with its reference.
    Q : sequence of 6 float
        Diagonal of the weight on the velocity error e (cost (11)).
    B_e : sequence of 4 float
        Diagonal of the input weight B_e (cost (11)).

    Attributes
    ----------
    functions : dict of casadi.Function
        ``error_coordinates(xa, t) -> z`` (Ψ), ``error_coordinates_inverse(z, t) -> xa`` (Ψ⁻¹),
        ``reference_state(t) -> xa_ref``, ``f_z(z, t) -> f_z``, ``g_z(z, t) -> g_z``,
        ``error_cost(z, t) -> Q`` (Q(e(z, t))), ``z_dot_chain_rule(xa, u_e, t) -> z_dot``
        (∂Ψ/∂xa·F + ∂Ψ/∂t in the original coordinates) and ``f_z_time_derivative(z, t) -> df_dt``.
    system : ControlAffine
        ż = f_z(z, p) + g_z u_e with p = (t,), cost Q(e(z, t)) + u_eᵀ B_e u_e, named ``heli_z``.
    """

    model: HelicopterModel
    controller: TrackingController
    Q: tuple[float, ...]
    B_e: tuple[float, ...]
    functions: dict[str, ca.Function] = field(init=False, repr=False, compare=False)
    system: ControlAffine = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "Q", tuple(float(x) for x in v.vector("Q", self.Q, 6)))
        object.__setattr__(self, "B_e", tuple(float(x) for x in v.vector("B_e", self.B_e, 4)))
        ctl, model = self.controller, self.model
        xa = ca.SX.sym("xa", 14)
        u = ca.SX.sym("u_e", 4)
        t = ca.SX.sym("t")
        law = ctl.expressions(xa[0:12], xa[12:14], t)
        F = ca.vertcat(model.rhs_expr(xa[0:12], law["u_d"] + u, None), law["xc_dot"])
        e = xa[6:12] - law["V_d"]
        psi = heading_frame_error(ctl, xa, t)
        z_dot = ca.jacobian(psi, xa) @ F + ca.jacobian(psi, t)  # chain rule: ż = ∂Ψ/∂xa ẋa + ∂Ψ/∂t
        chain = ca.Function("z_dot_chain_rule", [xa, u, t], [z_dot], ["xa", "u_e", "t"], ["z_dot"])
        err = ca.Function("velocity_error", [xa, t], [e], ["xa", "t"], ["e"])

        z = ca.SX.sym("z", 14)
        ts = ca.SX.sym("t")
        xa_z = _heading_frame_inverse(ctl, z, ts)
        zd = chain(xa_z, u, ts)
        f_z = ca.substitute(zd, u, ca.DM.zeros(4))
        g_z = ca.jacobian(zd, u)
        e_z = err(xa_z, ts)
        Qz = e_z.T @ ca.diag(ca.DM(self.Q)) @ e_z
        fns = {
            "error_coordinates": ca.Function("error_coordinates", [xa, t], [ca.cse(psi)], ["xa", "t"], ["z"]),
            "error_coordinates_inverse": ca.Function(
                "error_coordinates_inverse", [z, ts], [ca.cse(xa_z)], ["z", "t"], ["xa"]
            ),
            "reference_state": ca.Function(
                "reference_state", [ts], [reference_state_expr(ctl, ts)], ["t"], ["xa_ref"]
            ),
            "f_z": ca.Function("f_z", [z, ts], [ca.cse(f_z)], ["z", "t"], ["f_z"]),
            "g_z": ca.Function("g_z", [z, ts], [g_z], ["z", "t"], ["g_z"]),
            "error_cost": ca.Function("error_cost", [z, ts], [ca.cse(Qz)], ["z", "t"], ["Q"]),
            "velocity_error": ca.Function("velocity_error_z", [z, ts], [ca.cse(e_z)], ["z", "t"], ["e"]),
            "z_dot_chain_rule": chain,
            "f_z_time_derivative": ca.Function(
                "f_z_time_derivative", [z, ts], [ca.cse(ca.jacobian(f_z, ts))], ["z", "t"], ["df_dt"]
            ),
        }
        object.__setattr__(self, "functions", fns)
        sys_z = ControlAffine(z, ca.cse(f_z), g_z, ca.cse(Qz), np.diag(self.B_e), p=ts, name="heli_z")
        object.__setattr__(self, "system", sys_z)

    def velocity_coordinates(self, z: ca.SX, t: float = 0.0) -> ca.SX:
        """y(z) = (z_ρ, z_Θ, e(z, t), z_ζ, z_ζ̇): z with its body-velocity block replaced by the velocity error.

        e = V − V_d (9) of the closed loop at xa = Ψ⁻¹(z, t); the cost (11) is exactly quadratic
        in it (Q(e) = eᵀ diag(Q) e). y(0) = 0 and ∂y/∂z is unit lower block triangular, so y is a
        diffeomorphism of z; a basis in y is a basis on z, Φ(z) = φ(y(z)). For a reference
        stationary in the heading frame (hover, helix) e(z, t) does not depend on t.
        """
        e = self.functions["velocity_error"](z, t)
        return ca.vertcat(z[0:6], e, z[12:14])

    # ----------------------------------------------------------------- numeric
    def linearize(self, t: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact (AD) linearisation of ż at z = 0, u_e = 0, time t: (A_z, B_z, Q_zz) with Q ≈ ½zᵀQ_zz z."""
        return self.system.linearize(p=np.array([float(t)]))

    def riccati(self, t: float = 0.0, regularisation: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
        """CARE of the linearisation at t: returns (P, K) with u_e = −K z, V(z) ≈ zᵀ P z.

        Q(e) ≈ zᵀ (Q_zz/2) z, so the Riccati equation is Aᵀ P + P A − P B B_e⁻¹ Bᵀ P + Q_zz/2 + εI = 0
        (ε = ``regularisation``; Q_zz has rank 6 < 14, the ε makes P positive definite).
        """
        A, B, Qzz = self.linearize(t)
        R = np.diag(self.B_e)
        P = sla.solve_continuous_are(A, B, 0.5 * (Qzz + Qzz.T) / 2 + regularisation * np.eye(14), R)
        return P, np.linalg.solve(R, B.T @ P)

    def time_dependence(self, z: np.ndarray, times: np.ndarray) -> float:
        """max over the given times of ‖∂f_z/∂t (z, t)‖∞ (0 for a reference stationary in the heading frame)."""
        z = v.vector("z", z, 14)
        fn = self.functions["f_z_time_derivative"]
        return float(max(np.max(np.abs(np.array(fn(z, float(tk))))) for tk in np.atleast_1d(times)))
