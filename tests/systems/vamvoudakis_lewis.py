"""A user-written system file (issue 23): the Vamvoudakis–Lewis (2010) system, whose optimal value is
known in closed form, V*(x) = x1²/2 + x2², so u*(x) = −½ R⁻¹ g(x)ᵀ ∇V*(x) = −(cos 2x1 + 2) x2.

Used by ``symheli sweep --system tests/systems/vamvoudakis_lewis.py`` in tests/test_system_sweep.py.
"""

import casadi as ca
import numpy as np

import symheli
from reference_ocp import Controller

x = ca.SX.sym("x", 2)
c = ca.cos(2 * x[0]) + 2
system = symheli.ControlAffine(
    x, ca.vertcat(-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c**2)), ca.vertcat(0, c), x[0] ** 2 + x[1] ** 2, [[1.0]]
)


def optimal(x, t):
    """u*(x), written by hand in NumPy: the optimal feedback."""
    return [-(np.cos(2 * x[0]) + 2) * x[1]]


def half_gain(x, t):
    """A sub-optimal feedback: half of u*."""
    return [-0.5 * (np.cos(2 * x[0]) + 2) * x[1]]


controllers = [
    Controller("optimal", optimal),
    Controller("half", half_gain),
    Controller("lqr", "lqr"),
]
bounds = [1.0, 1.0]
samples = 6
seed = 3
batch_size = 2
