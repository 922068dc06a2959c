"""Generic control-affine system ẋ = f(x) + g(x) u with cost Q(x) + uᵀ R u.

This is the abstraction the SOLA critic (eqs. 11–28) and the reference
optimal-control problems are written against. The helicopter error system
(10) is one instance (with the exogenous signals X, V_d as parameters ``p``);
linear-quadratic problems and systems with closed-form HJB solutions are
others, used to verify the machinery where the truth is known.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from . import _validation as v
from .errors import ShapeError

__all__ = ["ControlAffine"]


def _is_column_symbol(x: object) -> bool:
    return isinstance(x, ca.SX) and x.is_column() and x.is_valid_input() and x.numel() > 0


class ControlAffine:
    """A control-affine system with a quadratic-in-u running cost.

    ``ẋ = f(x, p) + g(x, p) u``,  ``r(x, u) = Q(x, p) + uᵀ R u``  (eq. 11).

    Parameters
    ----------
    x : casadi.SX
        Column symbol of the state, shape (n, 1).
    f : casadi.SX
        Drift, shape (n, 1), an expression of ``x`` (and ``p``).
    g : casadi.SX or array_like
        Input matrix, shape (n, m), an expression of ``x`` (and ``p``) or constant.
    Q : casadi.SX
        Scalar state penalty Q(x) ≥ 0 (the paper's Q(e)).
    R : array_like
        Symmetric positive-definite m×m input weight (the paper's B_e).
    p : casadi.SX, optional
        Column symbol of exogenous parameters (e.g. the helicopter's X and V_d
        on which f_e depends). Default: no parameters.
    name : str
        Name used as a prefix for the generated Functions.

    Raises
    ------
    ShapeError
        If a shape does not match (the message names the argument, expected
        and actual shapes) or an expression depends on a foreign symbol.
    ParameterError
        If R is not symmetric positive definite.
    """

    def __init__(
        self,
        x: ca.SX,
        f: ca.SX,
        g: ca.SX | np.ndarray,
        Q: ca.SX,
        R: np.ndarray | ca.DM | list,
        *,
        p: ca.SX | None = None,
        name: str = "system",
    ) -> None:
        if not _is_column_symbol(x):
            raise ShapeError(
                f"x must be a purely symbolic SX column vector (n, 1); got "
                f"{type(x).__name__} of shape {getattr(x, 'shape', '?')}"
            )
        n = x.numel()
        if p is None:
            p = ca.SX.sym("p", 0, 1)
        elif not (isinstance(p, ca.SX) and p.is_column() and p.is_valid_input()):
            raise ShapeError(
                f"p must be a purely symbolic SX column vector; got {type(p).__name__} "
                f"of shape {getattr(p, 'shape', '?')}"
            )
        f = ca.SX(f)
        if f.shape != (n, 1):
            raise ShapeError(f"f has the wrong shape; expected ({n}, 1), got {f.shape}")
        g = ca.SX(g)
        if g.size1() != n or g.size2() < 1:
            raise ShapeError(f"g has the wrong shape; expected ({n}, m) with m >= 1, got {g.shape}")
        m = g.size2()
        Q = ca.SX(Q)
        if Q.shape != (1, 1):
            raise ShapeError(f"Q must be a scalar expression; expected (1, 1), got {Q.shape}")
        Rm = v.spd("R", np.array(ca.DM(R)) if isinstance(R, ca.DM) else R, m)
        allowed = {s.name() for s in ca.symvar(ca.vertcat(x, p))}
        for label, expr in (("f", f), ("g", g), ("Q", Q)):
            foreign = [s.name() for s in ca.symvar(expr) if s.name() not in allowed]
            if foreign:
                raise ShapeError(
                    f"{label} depends on symbols {foreign} that are neither in x nor in p"
                )
        self.x, self.p, self.f, self.g, self.Q = x, p, f, g, Q
        self.R = Rm
        self.R_inv = np.linalg.inv(Rm)
        self.n, self.m, self.np = n, m, p.numel()
        self.name = name
        u = ca.SX.sym("u", m)
        self.u = u
        xdot = f + g @ u
        cost = Q + u.T @ ca.DM(Rm) @ u
        ins, names = [x, u, p], ["x", "u", "p"]
        self.dynamics = ca.Function(f"{name}_dynamics", ins, [xdot], names, ["xdot"])
        self.running_cost = ca.Function(f"{name}_running_cost", ins, [cost], names, ["r"])
        self.drift = ca.Function(f"{name}_f", [x, p], [f], ["x", "p"], ["f"])
        self.input_matrix = ca.Function(f"{name}_g", [x, p], [g], ["x", "p"], ["g"])
        self.state_cost = ca.Function(f"{name}_Q", [x, p], [Q], ["x", "p"], ["Q"])
        self.jacobians = ca.Function(
            f"{name}_jacobians",
            [x, u, p],
            [ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.hessian(Q, x)[0]],
            ["x", "u", "p"],
            ["A", "B", "Qxx"],
        )

    def linearize(
        self,
        x0: np.ndarray | None = None,
        u0: np.ndarray | None = None,
        p: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact (AD) linearisation at (x0, u0): returns (A, B, ∇²Q/2·2 = Qxx).

        Defaults are the origin and zero input. ``Qxx`` is the Hessian of Q, so
        the quadratic approximation of the running cost is ½ xᵀ Qxx x + uᵀ R u.
        """
        x0 = np.zeros(self.n) if x0 is None else v.vector("x0", x0, self.n)
        u0 = np.zeros(self.m) if u0 is None else v.vector("u0", u0, self.m)
        p = np.zeros(self.np) if p is None else v.vector("p", p, self.np)
        A, B, H = self.jacobians(x0, u0, p)
        return np.array(A), np.array(B), np.array(H)

    def __repr__(self) -> str:
        return f"ControlAffine(name={self.name!r}, n={self.n}, m={self.m}, np={self.np})"
