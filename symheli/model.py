"""Symbolic 6-DOF helicopter model in the paper's backstepping form (eqs. 1–6).

State: X = (ρ, Θ) with ρ the inertial NED position and Θ = (φ, θ, ψ) the ZYX
Euler angles; V = (v, ω) with v the body translational and ω the body angular
velocity. The full state is x = (ρ, Θ, v, ω) ∈ R¹². Input U = (u, w1, w2, w3):
main-rotor thrust u [N] and torque inputs w [N·m], scaled by P = diag(p_ii).

Equations as implemented (see docs/model.md and docs/deviations.md)::

    Ẋ = A(Θ) V,                 A = diag(R(Θ), T(Θ))                    (5)
    V̇ = f(X, V) + g U + M⁻¹ τ_d                                         (6)
    f(X, V) = [ −ω×v + ḡ Rᵀ e3 ;  𝒥⁻¹(−ω×𝒥ω + N2) ],  N2 = Q_M e3 − Q_T e2
    g = M⁻¹ [ −e3  0 ; 0  P ],   M = diag(m I, 𝒥)

i.e. m v̇ = −ω×(m v) + m ḡ Rᵀe3 − u e3 + τ_d1 (body-frame Newton, thrust
along −z_b, so hover is u = m ḡ) and 𝒥ω̇ = −ω×𝒥ω + N2 + P w + τ_d2 (Euler).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import _validation as v
from .errors import ParameterError, ShapeError, SingularAttitudeError
from .params import HeliParams
from .rotations import euler_rate_matrix, rotation_matrix

__all__ = ["NU", "NV", "NX", "HelicopterModel"]

NX = 6
"""Size of X = (ρ, Θ)."""
NV = 6
"""Size of V = (v, ω)."""
NU = 4
"""Size of U = (u, w1, w2, w3)."""

E3 = ca.DM([0.0, 0.0, 1.0])
E2 = ca.DM([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class HelicopterModel:
    """The helicopter's equations of motion as CasADi expressions and Functions.

    Parameters
    ----------
    params : HeliParams
        Physical parameters (default: the X-Cell 60 set).
    singularity_margin : float
        Distance [rad] from |θ| = π/2 at which an attitude is declared
        singular by :meth:`check_attitude` and by the ``attitude_margin``
        Function (positive while the attitude is acceptable). In (0, π/2).

    Notes
    -----
    All Functions are built once on construction (``functions``) and have
    named inputs and outputs, which become the C symbol names on code
    generation.
    """

    params: HeliParams = field(default_factory=HeliParams)
    singularity_margin: float = 0.05
    functions: dict[str, ca.Function] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.params, HeliParams):
            raise ParameterError(
                f"params must be a HeliParams; got {type(self.params).__name__}"
            )
        m = v.positive("singularity_margin", self.singularity_margin)
        if m >= math.pi / 2:
            raise ParameterError(f"singularity_margin must be < pi/2; got {m!r}")
        object.__setattr__(self, "singularity_margin", m)
        object.__setattr__(self, "functions", self._build_functions())

    # ------------------------------------------------------------------ symbolic
    @property
    def M(self) -> np.ndarray:
        """Mass-inertia matrix M = diag(m I, 𝒥) (6×6)."""
        out = np.zeros((6, 6))
        out[:3, :3] = self.params.mass * np.eye(3)
        out[3:, 3:] = self.params.J
        return out

    @property
    def N2(self) -> np.ndarray:
        """Aerodynamic torque N2 = Q_M e3 − Q_T e2 (constant, eq. 4)."""
        return np.array([0.0, -self.params.Q_T, self.params.Q_M])

    @property
    def input_matrix(self) -> np.ndarray:
        """Generalised-force map B_U with M V̇ = … + B_U U: [−e3 0; 0 P] (6×4)."""
        B = np.zeros((6, 4))
        B[2, 0] = -1.0
        B[3:, 1:] = self.params.P
        return B

    @property
    def g(self) -> np.ndarray:
        """Input matrix g = M⁻¹ B_U of (6) and (10), constant (6×4)."""
        return np.linalg.solve(self.M, self.input_matrix)

    def A_expr(self, Theta: ca.SX) -> ca.SX:
        """A(Θ) = diag(R(Θ), T(Θ)) of (5) (corrected, see deviations D2)."""
        return ca.diagcat(rotation_matrix(Theta), euler_rate_matrix(Theta))

    def f_expr(self, X: ca.SX, V: ca.SX) -> ca.SX:
        """Drift f(X, V) of (6): body-frame Newton–Euler without the inputs."""
        p = self.params
        R = rotation_matrix(X[3:6])
        vel, om = V[0:3], V[3:6]
        J = ca.DM(p.J)
        Jinv = ca.DM(np.linalg.inv(p.J))
        vdot = -ca.cross(om, vel) + p.gravity * (R.T @ E3)
        wdot = Jinv @ (-ca.cross(om, J @ om) + ca.DM(self.N2))
        return ca.vertcat(vdot, wdot)

    def Vdot_expr(self, X: ca.SX, V: ca.SX, U: ca.SX, tau_d: ca.SX | None = None) -> ca.SX:
        """V̇ = f(X, V) + g U + M⁻¹ τ_d (6)."""
        out = self.f_expr(X, V) + ca.DM(self.g) @ U
        if tau_d is not None:
            out = out + ca.DM(np.linalg.inv(self.M)) @ tau_d
        return out

    def rhs_expr(self, x: ca.SX, U: ca.SX, tau_d: ca.SX | None = None) -> ca.SX:
        """Full 12-state right-hand side ẋ = (A(Θ)V, V̇)."""
        X, V = x[0:6], x[6:12]
        return ca.vertcat(self.A_expr(X[3:6]) @ V, self.Vdot_expr(X, V, U, tau_d))

    def attitude_margin_expr(self, x: ca.SX) -> ca.SX:
        """π/2 − margin − |θ|: positive while T(Θ) is safely invertible."""
        return math.pi / 2 - self.singularity_margin - ca.fabs(x[4])

    # --------------------------------------------------------------- functions
    def _build_functions(self) -> dict[str, ca.Function]:
        X = ca.SX.sym("X", 6)
        V = ca.SX.sym("V", 6)
        U = ca.SX.sym("U", 4)
        tau = ca.SX.sym("tau_d", 6)
        x = ca.SX.sym("x", 12)
        fns = {
            "heli_A": ca.Function("heli_A", [X], [self.A_expr(X[3:6])], ["X"], ["A"]),
            "heli_kinematics": ca.Function(
                "heli_kinematics", [X, V], [self.A_expr(X[3:6]) @ V], ["X", "V"], ["Xdot"]
            ),
            "heli_f": ca.Function("heli_f", [X, V], [self.f_expr(X, V)], ["X", "V"], ["f"]),
            "heli_g": ca.Function("heli_g", [], [ca.DM(self.g)], [], ["g"]),
            "heli_dynamics": ca.Function(
                "heli_dynamics",
                [X, V, U, tau],
                [self.Vdot_expr(X, V, U, tau)],
                ["X", "V", "U", "tau_d"],
                ["Vdot"],
            ),
            "heli_rhs": ca.Function(
                "heli_rhs", [x, U, tau], [self.rhs_expr(x, U, tau)], ["x", "U", "tau_d"], ["xdot"]
            ),
            "attitude_margin": ca.Function(
                "attitude_margin", [x], [self.attitude_margin_expr(x)], ["x"], ["margin"]
            ),
        }
        return fns

    def __getitem__(self, name: str) -> ca.Function:
        """Shortcut for ``model.functions[name]``."""
        try:
            return self.functions[name]
        except KeyError:
            raise KeyError(
                f"no model Function named {name!r}; available: {sorted(self.functions)}"
            ) from None

    # ----------------------------------------------------------------- numeric
    def hover_input(self) -> np.ndarray:
        """Input U that holds level hover: u = m ḡ and P w = −N2."""
        w = -np.linalg.solve(self.params.P, self.N2)
        return np.concatenate([[self.params.hover_thrust], w])

    def check_attitude(self, Theta: np.ndarray | list[float], *, where: str = "attitude") -> None:
        """Raise :class:`SingularAttitudeError` if |θ| ≥ π/2 − margin.

        Parameters
        ----------
        Theta : array_like, shape (3,)
            (φ, θ, ψ) in radians.
        where : str
            Name used in the message (e.g. ``"x0"`` or ``"state at t=3.2 s"``).
        """
        th = np.asarray(Theta, dtype=float).reshape(-1)
        if th.shape != (3,):
            raise ShapeError(f"Theta must have 3 entries (phi, theta, psi); got {th.shape[0]}")
        limit = math.pi / 2 - self.singularity_margin
        if not np.isfinite(th).all() or abs(th[1]) >= limit:
            raise SingularAttitudeError(
                f"{where}: pitch theta={th[1]:.6g} rad is within {self.singularity_margin:g} rad "
                f"of the Euler singularity |theta| = pi/2 (limit {limit:.6g} rad)"
            )
