"""System file of the worked example (docs/examples.md): balancing an inverted pendulum.

    θ̈ = (g/l) sin θ − (b/(m l²)) θ̇ + u/(m l²),    x = (θ, ω = θ̇),    cost ∫ θ² + 0.1 ω² + u² dt.

Run: ``symheli sweep --system docs/examples/pendulum.py --workers 2 --out reports/examples/pendulum``.
"""

import casadi as ca
import numpy as np

import symheli
from reference_ocp import Controller

G, L, M, B = 9.81, 1.0, 1.0, 0.1  # gravity [m/s²], length [m], mass [kg], damping [N·m·s]

x = ca.SX.sym("x", 2)  # θ [rad] from upright, ω [rad/s]
f = ca.vertcat(x[1], G / L * ca.sin(x[0]) - B / (M * L**2) * x[1])
g = ca.vertcat(0, 1 / (M * L**2))
system = symheli.ControlAffine(x, f, g, x[0] ** 2 + 0.1 * x[1] ** 2, [[1.0]], name="pendulum")


def feedback_linearisation(x, t):
    """A Python controller: cancel gravity and damping, then a PD law on the linear double integrator."""
    theta, omega = x
    return [M * L**2 * (-G / L * np.sin(theta) + B / (M * L**2) * omega - 4.0 * theta - 3.0 * omega)]


pd = ca.Function("pd", [x], [-(20.0 * x[0] + 6.0 * x[1])])  # a CasADi controller: a stiff PD law

controllers = [
    Controller("lqr", "lqr"),
    Controller("feedback_lin", feedback_linearisation),
    Controller("pd", pd),
]
bounds = [1.0, 1.0]  # |θ| ≤ 1 rad, |ω| ≤ 1 rad/s
samples = 32
seed = 0
x0 = [0.8, 0.0]  # for `symheli ocp --system docs/examples/pendulum.py`
