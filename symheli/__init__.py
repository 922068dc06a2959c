"""symheli — symbolic SOLA adaptive-critic tracking control of a helicopter UAV.

Built on CasADi: the helicopter model (eqs. 1–6 of Nodland, Zargarzadeh &
Jagannathan), the backstepping controllers and every term of the single
online approximator (SOLA) critic are SX expressions wrapped in named
``casadi.Function`` objects, from which simulation, C code generation and the
direct-collocation reference problems (package :mod:`reference_ocp`) derive.
"""

from __future__ import annotations

from .errors import (
    IllPosedProblemError,
    ParameterError,
    ScenarioError,
    ShapeError,
    SingularAttitudeError,
)
from .model import HelicopterModel
from .params import X_CELL_60, HeliParams
from .system import ControlAffine

__version__ = "0.1.0"

__all__ = [
    "X_CELL_60",
    "ControlAffine",
    "HeliParams",
    "HelicopterModel",
    "IllPosedProblemError",
    "ParameterError",
    "ScenarioError",
    "ShapeError",
    "SingularAttitudeError",
    "__version__",
]
