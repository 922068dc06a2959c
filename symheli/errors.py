"""Exception types of symheli.

All input-validation errors derive from :class:`ValueError` or :class:`TypeError`
so that callers can catch them generically, and every message names the
offending argument, the expected value and the received one.
"""

from __future__ import annotations

__all__ = [
    "IllPosedProblemError",
    "ParameterError",
    "ScenarioError",
    "ShapeError",
    "SingularAttitudeError",
]


class ParameterError(ValueError):
    """A physical or tuning parameter is out of its admissible range."""


class ShapeError(ValueError):
    """An array or symbolic expression has the wrong shape."""


class SingularAttitudeError(ValueError):
    """An attitude is too close to the Euler-angle singularity |θ| = π/2."""


class ScenarioError(ValueError):
    """A scenario file or dictionary is malformed (unknown key, wrong type, bad value)."""


class IllPosedProblemError(ValueError):
    """An infinite-horizon optimal-control problem is not well posed.

    Raised, for example, when the linearisation at the equilibrium has
    directions that no input can stabilise (PBH test), so that the cost (11)
    with a positive-definite state penalty diverges.
    """
