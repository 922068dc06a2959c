"""Physical parameters of the helicopter model (eqs. 1–6 of the seed paper).

The seed paper gives no numerical values. The default rigid-body set is the
Yamaha/MIT **X-Cell 60** small acrobatic helicopter of

    V. Gavrilets, B. Mettler, E. Feron, "Nonlinear model for a small-size
    acrobatic helicopter", AIAA Guidance, Navigation and Control Conference,
    2001, AIAA-2001-4333, Table 1 (m = 8.2 kg, Ixx = 0.18, Iyy = 0.34,
    Izz = 0.28 kg·m²).

The aerodynamic torque constants Q_M, Q_T of N2 = Q_M e3 − Q_T e2 (eq. 4) and
the input gains p_ii are not in that table; the defaults here are illustrative
residual torques (a few tenths of N·m) and unit input gains (w_i in N·m).
Every value can be overridden.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _validation as v

__all__ = ["X_CELL_60", "HeliParams"]


@dataclass(frozen=True, kw_only=True)
class HeliParams:
    """Rigid-body and actuator parameters of the helicopter (SI units).

    Parameters
    ----------
    mass : float
        Mass m [kg], > 0.
    inertia : tuple of tuple of float
        Body inertia matrix 𝒥 [kg·m²], 3×3 symmetric positive definite.
    gravity : float
        Gravitational acceleration ḡ [m/s²], > 0 (NED frame, z down).
    Q_M : float
        Main-rotor aerodynamic torque constant [N·m] in N2 = Q_M e3 − Q_T e2.
    Q_T : float
        Tail-rotor aerodynamic torque constant [N·m].
    p : tuple of float
        Torque input gains (p11, p22, p33) of P = diag(p), each > 0.

    Raises
    ------
    ParameterError, ShapeError
        If a field is out of range; the message names the field and the value.
    """

    mass: float = 8.2
    inertia: tuple[tuple[float, float, float], ...] = field(
        default=((0.18, 0.0, 0.0), (0.0, 0.34, 0.0), (0.0, 0.0, 0.28))
    )
    gravity: float = 9.81
    Q_M: float = 0.4
    Q_T: float = 0.2
    p: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass", v.positive("mass", self.mass))
        J = v.spd("inertia", self.inertia, 3)
        object.__setattr__(self, "inertia", tuple(tuple(float(x) for x in row) for row in J))
        object.__setattr__(self, "gravity", v.positive("gravity", self.gravity))
        object.__setattr__(self, "Q_M", v.finite("Q_M", self.Q_M))
        object.__setattr__(self, "Q_T", v.finite("Q_T", self.Q_T))
        pv = v.vector("p", self.p, 3)
        for i, pi in enumerate(pv):
            v.positive(f"p[{i}] (p{i + 1}{i + 1})", float(pi))
        object.__setattr__(self, "p", tuple(float(x) for x in pv))

    @property
    def J(self) -> np.ndarray:
        """Inertia matrix 𝒥 as a 3×3 array."""
        return np.array(self.inertia, dtype=float)

    @property
    def P(self) -> np.ndarray:
        """Input gain matrix P = diag(p11, p22, p33)."""
        return np.diag(self.p)

    @property
    def hover_thrust(self) -> float:
        """Main-rotor thrust that balances gravity at level attitude, m·ḡ [N]."""
        return self.mass * self.gravity

    def to_dict(self) -> dict:
        """JSON-serialisable representation."""
        return {
            "mass": self.mass,
            "inertia": [list(r) for r in self.inertia],
            "gravity": self.gravity,
            "Q_M": self.Q_M,
            "Q_T": self.Q_T,
            "p": list(self.p),
        }


X_CELL_60 = HeliParams()
"""Default parameter set (X-Cell 60, Gavrilets, Mettler & Feron 2001)."""
