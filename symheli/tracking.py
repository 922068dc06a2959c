"""Kinematic controller (III-B) and backstepping feedforward u_d (III-E, eq. 29).

The printed feedforward formulas of the seed (after Mahony & Hamel) are
garbled (circular definitions, mismatched sizes; docs/deviations.md D6). This
module implements a correct law with the same structure — kinematic loop →
desired V_d, feedforward u_d = [ζ, w1d, w2d, w3d] with the thrust dynamic
extension ζ̈ = ζ̃ — derived by backstepping on the differentially flat outputs
(ρ, ψ). The derivation is in docs/controller.md; in short:

* Kinematic controller (III-B): δ1 = ρ_d − ρ (7), desired body velocity
  v_d = Rᵀ(ρ̇_d + k_v δ1).
* With ζ the thrust (a controller state), ρ̈ = ḡe3 − (ζ/m)Re3 and
  ρ⃛ = −(1/m) R Ξ(ζ) z with z = (ω1, ω2, ζ̇) and Ξ(ζ) = [[0, ζ, 0], [−ζ, 0, 0], [0, 0, 1]]
  (the matrix of the seed's w̃_d formula).
* Desired jerk ρ⃛_des = ρ⃛_d + a2 δ̈1 + a1 δ̇1 + a0 δ1 (Hurwitz gains from the
  position poles) gives z_des = −m Ξ(ζ)⁻¹ Rᵀ ρ⃛_des, hence ω1d, ω2d, ζ̇_des.
* Heading: ψ̇_des = ψ̇_d + k_ψ wrap(ψ_d − ψ), ω3d = (cθ ψ̇_des − sφ ω2)/cφ.
  V_d = (v_d, ω_d) is the desired velocity of (9).
* Backstepping step: ż = ż_des + K_z (z_des − z), ω̇3 = ω̇3d + k_r (ω3d − ω3),
  where ż_des, ω̇3d are exact time derivatives along the nominal dynamics
  (CasADi differentiation; they need no ω̇ or ζ̈). This gives w̃_d = ω̇_cmd and
  ζ̃ = ζ̈, and finally w_d = P⁻¹(𝒥 w̃_d + ω×𝒥ω − N2) (the seed's formula).

The position error then obeys δ1⃛ + a2 δ̈1 + a1 δ̇1 + a0 δ1 = (1/m) R Ξ(ζ)(z − z_des),
a Hurwitz chain driven by an exponentially decaying input.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import _validation as v
from .errors import ParameterError
from .model import HelicopterModel
from .reference import Reference
from .rotations import euler_rate_matrix, rotation_matrix

__all__ = ["GAIN_NAMES", "GAIN_UNITS", "ParametricLaw", "TrackingController", "TrackingGains"]

E3 = ca.DM([0.0, 0.0, 1.0])
_LAW_OUTPUTS = (
    "delta1",
    "v_d",
    "omega_d",
    "V_d",
    "w_tilde",
    "zeta_tilde",
    "w_d",
    "u_d",
    "xc_dot",
    "e_psi",
)


GAIN_NAMES = ("pole1", "pole2", "pole3", "k_v", "k_z", "k_psi", "k_r")
"""The gains as runtime parameters, in order (position poles λ1..λ3, k_v, K_z, k_ψ, k_r)."""
GAIN_UNITS = ("1/s",) * 7


@dataclass(frozen=True, kw_only=True)
class TrackingGains:
    """Gains of the kinematic and backstepping feedforward controllers.

    Parameters
    ----------
    position_poles : tuple of 3 float
        Magnitudes λ_i > 0 [1/s] of the poles of the position error chain:
        s³ + a2 s² + a1 s + a0 = Π(s + λ_i).
    kinematic : float
        k_v > 0 [1/s] of the kinematic controller v_d = Rᵀ(ρ̇_d + k_v δ1).
    attitude_rate : float
        K_z > 0 [1/s]: rate at which (ω1, ω2, ζ̇) track their desired values.
    heading : float
        k_ψ > 0 [1/s] of the heading loop.
    yaw_rate : float
        k_r > 0 [1/s] at which ω3 tracks ω3d.
    """

    position_poles: tuple[float, float, float] = (1.0, 1.5, 2.0)
    kinematic: float = 1.0
    attitude_rate: float = 8.0
    heading: float = 2.0
    yaw_rate: float = 8.0

    def __post_init__(self) -> None:
        poles = v.vector("position_poles", self.position_poles, 3)
        for i, lam in enumerate(poles):
            v.positive(f"position_poles[{i}]", float(lam))
        object.__setattr__(self, "position_poles", tuple(float(x) for x in poles))
        for name in ("kinematic", "attitude_rate", "heading", "yaw_rate"):
            object.__setattr__(self, name, v.positive(name, getattr(self, name)))

    @property
    def chain_coefficients(self) -> tuple[float, float, float]:
        """(a2, a1, a0) of Π(s + λ_i) = s³ + a2 s² + a1 s + a0."""
        c = np.poly([-lam for lam in self.position_poles])
        return float(c[1]), float(c[2]), float(c[3])

    def vector(self) -> np.ndarray:
        """The gains in the order of :data:`GAIN_NAMES`."""
        return np.array([*self.position_poles, self.kinematic, self.attitude_rate, self.heading, self.yaw_rate])

    def to_dict(self) -> dict:
        """JSON-serialisable representation."""
        return {
            "position_poles": list(self.position_poles),
            "kinematic": self.kinematic,
            "attitude_rate": self.attitude_rate,
            "heading": self.heading,
            "yaw_rate": self.yaw_rate,
        }


def _wrap(angle: ca.SX) -> ca.SX:
    """Wrap an angle to (−π, π] smoothly away from ±π."""
    return ca.atan2(ca.sin(angle), ca.cos(angle))


@dataclass(frozen=True)
class TrackingController:
    """Kinematic controller + backstepping feedforward for a reference.

    Parameters
    ----------
    model : HelicopterModel
        The plant model (its parameters are assumed known to the controller).
    reference : Reference
        Desired position and heading.
    gains : TrackingGains
        Controller gains.

    Attributes
    ----------
    functions : dict of casadi.Function
        ``kinematic_controller(x, t) -> (delta1, v_d)``,
        ``feedforward(x, xc, t) -> (V_d, u_d, xc_dot)`` where ``xc = (ζ, ζ̇)`` is the
        thrust dynamic extension, and ``tracking_errors(x, t) -> (delta1, e_psi)``.
    """

    model: HelicopterModel
    reference: Reference
    gains: TrackingGains = field(default_factory=TrackingGains)
    functions: dict[str, ca.Function] = field(init=False, repr=False, compare=False)
    _law: ca.Function = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.model, HelicopterModel):
            raise ParameterError(f"model must be a HelicopterModel; got {type(self.model).__name__}")
        if not isinstance(self.reference, Reference):
            raise ParameterError(f"reference must be a Reference; got {type(self.reference).__name__}")
        if not isinstance(self.gains, TrackingGains):
            raise ParameterError(f"gains must be TrackingGains; got {type(self.gains).__name__}")
        object.__setattr__(self, "functions", self._build())

    # ------------------------------------------------------------------ symbolic
    def expressions(self, x: ca.SX, xc: ca.SX, t: ca.SX) -> dict[str, ca.SX]:
        """Symbolic controller outputs for measured state ``x`` (12), ``xc`` = (ζ, ζ̇), time ``t``.

        The arguments may be any SX expressions (e.g. state plus noise); the
        law is built once on pure symbols and inlined.

        Returns
        -------
        dict
            ``delta1`` (7), ``v_d`` (III-B), ``omega_d``, ``V_d`` (9), ``w_tilde``
            (desired ω̇), ``zeta_tilde`` (ζ̈), ``w_d``, ``u_d`` (29), ``xc_dot``, ``e_psi``.
        """
        outs = self._law(x, xc, t)
        return dict(zip(_LAW_OUTPUTS, outs, strict=True))

    def _symbolic_law(
        self,
        x: ca.SX,
        xc: ca.SX,
        t: ca.SX,
        gains: ca.SX | None = None,
        reference: Callable[[ca.SX], Sequence[ca.SX]] | None = None,
    ) -> dict[str, ca.SX]:
        """The law on pure symbols (needed for the exact time derivatives).

        ``gains`` (7, in the order of :data:`GAIN_NAMES`) and ``reference``
        (``t -> REFERENCE_OUTPUTS``) replace the numeric gains and reference
        when given (symbolic runtime parameters, :meth:`parametric`).
        """
        p = self.model.params
        m, g0 = p.mass, p.gravity
        J = ca.DM(p.J)
        reference_fn = self.reference.function if reference is None else reference
        if gains is None:
            a2, a1, a0 = self.gains.chain_coefficients
            kv, kz = self.gains.kinematic, self.gains.attitude_rate
            kpsi, kr = self.gains.heading, self.gains.yaw_rate
        else:
            l1, l2, l3, kv, kz, kpsi, kr = ca.vertsplit(gains)
            a2, a1, a0 = l1 + l2 + l3, l1 * l2 + l1 * l3 + l2 * l3, l1 * l2 * l3
        ref = reference_fn(t)
        rd, rd1 = ref[0], ref[1]
        psid, psid1 = ref[5], ref[6]

        rho, Theta, vel, om = x[0:3], x[3:6], x[6:9], x[9:12]
        zeta, zeta_dot = xc[0], xc[1]

        def jerk_target(rho_: ca.SX, Theta_: ca.SX, vel_: ca.SX, zeta_: ca.SX, t_: ca.SX) -> ca.SX:
            """z_des = (ω1d, ω2d, ζ̇_des) as a function of (ρ, Θ, v, ζ, t)."""
            R_ = rotation_matrix(Theta_)
            r_ = reference_fn(t_)
            d1 = r_[0] - rho_
            d1_dot = r_[1] - R_ @ vel_
            acc = g0 * E3 - (zeta_ / m) * (R_ @ E3)
            d1_ddot = r_[2] - acc
            jerk_des = r_[3] + a2 * d1_ddot + a1 * d1_dot + a0 * d1
            b = -m * (R_.T @ jerk_des)  # = Ξ(ζ) z
            return ca.vertcat(-b[1] / zeta_, b[0] / zeta_, b[2])

        z_des = jerk_target(rho, Theta, vel, zeta, t)
        # exact time derivative of z_des along the nominal dynamics (thrust ζ)
        R = rotation_matrix(Theta)
        T = euler_rate_matrix(Theta)
        vdot_nom = -ca.cross(om, vel) + g0 * (R.T @ E3) - (zeta / m) * E3
        args = ca.vertcat(rho, Theta, vel, zeta)
        rates = ca.vertcat(R @ vel, T @ om, vdot_nom, zeta_dot)
        z_des_dot = ca.jtimes(z_des, args, rates) + ca.jacobian(z_des, t)
        z = ca.vertcat(om[0], om[1], zeta_dot)
        z_dot_cmd = z_des_dot + kz * (z_des - z)
        w1_dot, w2_dot, zeta_ddot = z_dot_cmd[0], z_dot_cmd[1], z_dot_cmd[2]

        # heading loop
        phi, th = Theta[0], Theta[1]
        e_psi = _wrap(psid - Theta[2])
        psi_dot_des = psid1 + kpsi * e_psi
        om3_d = (ca.cos(th) * psi_dot_des - ca.sin(phi) * om[1]) / ca.cos(phi)
        om3_d_dot = ca.jtimes(om3_d, ca.vertcat(Theta, om[1]), ca.vertcat(T @ om, w2_dot)) + ca.jacobian(
            om3_d, t
        )
        w3_dot = om3_d_dot + kr * (om3_d - om[2])

        w_tilde = ca.vertcat(w1_dot, w2_dot, w3_dot)
        Pinv = ca.DM(np.diag(1.0 / np.array(p.p)))
        w_d = Pinv @ (J @ w_tilde + ca.cross(om, J @ om) - ca.DM(self.model.N2))
        delta1 = rd - rho
        v_d = R.T @ (rd1 + kv * delta1)
        omega_d = ca.vertcat(z_des[0], z_des[1], om3_d)
        return {
            "delta1": delta1,
            "v_d": v_d,
            "omega_d": omega_d,
            "V_d": ca.vertcat(v_d, omega_d),
            "w_tilde": w_tilde,
            "zeta_tilde": zeta_ddot,
            "w_d": w_d,
            "u_d": ca.vertcat(zeta, w_d),
            "xc_dot": ca.vertcat(zeta_dot, zeta_ddot),
            "e_psi": e_psi,
        }

    def _build(self) -> dict[str, ca.Function]:
        x = ca.SX.sym("x", 12)
        xc = ca.SX.sym("xc", 2)
        t = ca.SX.sym("t")
        sym = self._symbolic_law(x, xc, t)
        law = ca.Function("tracking_law", [x, xc, t], [sym[k] for k in _LAW_OUTPUTS])
        object.__setattr__(self, "_law", law)
        ex = self.expressions(x, xc, t)
        return {
            "kinematic_controller": ca.Function(
                "kinematic_controller", [x, t], [ex["delta1"], ex["v_d"]], ["x", "t"], ["delta1", "v_d"]
            ),
            "feedforward": ca.Function(
                "feedforward",
                [x, xc, t],
                [ex["V_d"], ex["u_d"], ex["xc_dot"]],
                ["x", "xc", "t"],
                ["V_d", "u_d", "xc_dot"],
            ),
            "tracking_errors": ca.Function(
                "tracking_errors",
                [x, xc, t],
                [ex["delta1"], ex["e_psi"]],
                ["x", "xc", "t"],
                ["delta1", "e_psi"],
            ),
        }

    def parametric(self, gains: ca.SX, reference: Callable[[ca.SX], Sequence[ca.SX]], q: ca.SX) -> ParametricLaw:
        """The same law with symbolic gains and reference (runtime parameters of generated code).

        Parameters
        ----------
        gains : casadi.SX
            7 expressions of ``q`` in the order of :data:`GAIN_NAMES`.
        reference : callable
            ``t -> REFERENCE_OUTPUTS`` as expressions of ``t`` and ``q`` (e.g.
            :class:`~symheli.reference.ParametricReference` bound to ``q``).
        q : casadi.SX
            The parameter symbols (a column of pure symbols).

        Returns
        -------
        ParametricLaw
            ``.expressions(x, xc, t)`` as :meth:`expressions`, in terms of ``q``.
        """
        x = ca.SX.sym("x", 12)
        xc = ca.SX.sym("xc", 2)
        t = ca.SX.sym("t")
        sym = self._symbolic_law(x, xc, t, gains=gains, reference=reference)
        law = ca.Function("tracking_law_p", [x, xc, t, q], [sym[k] for k in _LAW_OUTPUTS])
        return ParametricLaw(law, q)

    # ----------------------------------------------------------------- numeric
    def initial_extension(self, t0: float) -> np.ndarray:
        """Thrust extension (ζ, ζ̇) at t0 matching the reference's thrust and its rate.

        ζ = m‖a‖ and ζ̇ = m d‖a‖/dt = −m aᵀρ⃛_d/‖a‖ with a = ḡe3 − ρ̈_d(t0).
        """
        p = self.model.params
        ev = self.reference.evaluate(np.array([t0]))
        a = p.gravity * np.array([0.0, 0.0, 1.0]) - ev["rho_d_ddot"][0]
        nrm = float(np.linalg.norm(a))
        return np.array([p.mass * nrm, -p.mass * float(a @ ev["rho_d_dddot"][0]) / nrm])

    def state_on_reference(self, t0: float) -> np.ndarray:
        """Plant state (12) on the reference at t0: position, flat attitude, velocities.

        The angular velocity is the one that realises the reference's jerk and
        yaw rate (from ż_des and ω3d at zero tracking error).
        """
        ev = self.reference.evaluate(np.array([t0]))
        att = self.reference.flat_attitude(np.array([t0]), self.model.params.gravity)
        Theta = np.array([att["phi"][0], att["theta"][0], ev["psi_d"][0]])
        Rf = rotation_function()
        R = np.array(Rf(Theta))
        vel = R.T @ ev["rho_d_dot"][0]
        x = np.concatenate([ev["rho_d"][0], Theta, vel, np.zeros(3)])
        xc = self.initial_extension(t0)
        # fixed point for ω: V_d depends on ω2 only through ω3d
        for _ in range(5):
            Vd = np.array(self.functions["feedforward"](x, xc, t0)[0]).reshape(-1)
            x[9:12] = Vd[3:6]
        return x


@dataclass(frozen=True)
class ParametricLaw:
    """The tracking law as a Function of the runtime parameters ``q`` (see :meth:`TrackingController.parametric`)."""

    law: ca.Function
    q: ca.SX

    def expressions(self, x: ca.SX, xc: ca.SX, t: ca.SX) -> dict[str, ca.SX]:
        """As :meth:`TrackingController.expressions`, with the gains and reference of ``q``."""
        return dict(zip(_LAW_OUTPUTS, self.law(x, xc, t, self.q), strict=True))


_THETA = ca.SX.sym("Theta", 3)
_R_FUN = ca.Function("R", [_THETA], [rotation_matrix(_THETA)], ["Theta"], ["R"])


def rotation_function() -> ca.Function:
    """R(Θ) as a Function (numeric helper)."""
    return _R_FUN
