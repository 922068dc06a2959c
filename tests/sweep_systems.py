"""Control-affine systems with closed-form infinite-horizon solutions, for the sweep tests.

Built by the converse-HJB construction: choose V*, g, Q and R, then the drift
f that makes the HJB equation ∇V f + Q − ¼ ∇V g R⁻¹ gᵀ ∇Vᵀ = 0 hold.

``converse_sine``: V* = x1² + x2², g = (0, 2 + sin x1), R = 1,
Q = 2x1² + (1 + x1²) x2², f = (−x1 + x2, −x1 + ½x2((2 + sin x1)² − 1 − x1²)).
Then u* = −½ R⁻¹ gᵀ ∇V* = −(2 + sin x1) x2, and along the optimal loop
V̇* = −2x1² − x2²((2 + sin x1)² + 1 + x1²) < 0, so V* is the value (not just
a solution of the HJB equation). Checked with SymPy in test_sweep.py.

``coupled_lq``: ẋ = A x + B u, Q = xᵀ Qm x, R: the truth is the CARE solution.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

import symheli


def converse_sine():
    """(system, V*, u*) of the converse-HJB system (CasADi Functions of x)."""
    x = ca.SX.sym("x", 2)
    x1, x2 = x[0], x[1]
    g2 = 2 + ca.sin(x1)
    q = 1 + x1**2
    f = ca.vertcat(-x1 + x2, -x1 + 0.5 * x2 * (g2**2 - q))
    system = symheli.ControlAffine(x, f, ca.vertcat(0, g2), 2 * x1**2 + q * x2**2, [[1.0]], name="converse_sine")
    V = ca.Function("V", [x], [x1**2 + x2**2])
    u = ca.Function("u", [x], [-g2 * x2])
    return system, V, u


A_LQ = np.array([[0.0, 1.0], [2.0, -1.0]])  # open-loop unstable
B_LQ = np.array([[0.0], [1.0]])
Q_LQ = np.array([[2.0, 0.5], [0.5, 1.0]])
R_LQ = np.array([[0.5]])


def coupled_lq():
    """The linear-quadratic system (A, B, Q, R above)."""
    x = ca.SX.sym("x", 2)
    return symheli.ControlAffine(x, ca.DM(A_LQ) @ x, ca.DM(B_LQ), x.T @ ca.DM(Q_LQ) @ x, R_LQ, name="coupled_lq")


def states(k: int, seed: int = 3, bound: float = 1.5) -> np.ndarray:
    """k states uniform in the box [−bound, bound]²."""
    return np.random.default_rng(seed).uniform(-bound, bound, size=(k, 2))
