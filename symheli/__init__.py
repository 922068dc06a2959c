"""symheli — symbolic SOLA adaptive-critic tracking control of a helicopter UAV.

Built on CasADi: the helicopter model (eqs. 1–6 of Nodland, Zargarzadeh &
Jagannathan), the backstepping controllers and every term of the single
online approximator (SOLA) critic are SX expressions wrapped in named
``casadi.Function`` objects, from which simulation, C code generation and the
direct-collocation reference problems (package :mod:`reference_ocp`) derive.
"""

from __future__ import annotations

from .basis import paper_basis, quadratic_basis
from .closed_loop import ClosedLoop, helicopter_error_system
from .critic import LearnResult, Sola
from .errors import (
    IllPosedProblemError,
    ParameterError,
    ScenarioError,
    ShapeError,
    SingularAttitudeError,
)
from .model import HelicopterModel
from .params import X_CELL_60, HeliParams
from .reference import Reference
from .scenario import CriticSettings, DisturbanceSettings, ReferenceSpec, Scenario, load_scenario
from .simulation import SimulationResult, simulate
from .system import ControlAffine
from .tracking import TrackingController, TrackingGains

__version__ = "0.1.0"

__all__ = [
    "X_CELL_60",
    "ClosedLoop",
    "ControlAffine",
    "CriticSettings",
    "DisturbanceSettings",
    "HeliParams",
    "HelicopterModel",
    "IllPosedProblemError",
    "LearnResult",
    "ParameterError",
    "Reference",
    "ReferenceSpec",
    "Scenario",
    "ScenarioError",
    "ShapeError",
    "SimulationResult",
    "SingularAttitudeError",
    "Sola",
    "TrackingController",
    "TrackingGains",
    "__version__",
    "helicopter_error_system",
    "load_scenario",
    "paper_basis",
    "quadratic_basis",
    "simulate",
]
