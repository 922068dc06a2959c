"""Infinite-horizon optimal control of a control-affine system: the ground truth for cost (11).

For ``ẋ = f(x) + g(x) u`` (a :class:`symheli.ControlAffine` with x = 0, u = 0
an equilibrium) this minimises ``V(x0) = ∫_0^∞ Q(x) + uᵀRu dt`` by Radau
collocation on a long, geometrically graded window [0, T] with the terminal
cost ``x(T)ᵀ P x(T)``, P the stabilising Riccati solution (scipy CARE) of the
linearisation with the quadratic part ½ xᵀ∇²Q(0)x of Q. The tail beyond T is
then priced exactly up to the cubic terms of the value function at x(T), which
are negligible once the state has decayed.

Well-posedness is checked first (DESIGN item 8): a linearisation with a
non-stabilisable direction is refused with :class:`~symheli.errors.IllPosedProblemError`
naming the directions (:mod:`reference_ocp.wellposed`).

The error of the reference is estimated, not assumed, and acted on: the tail
beyond T is priced by a tail solve and the mesh error by Richardson
extrapolation of a bisected mesh; the horizon is doubled and the mesh refined
until both meet the requested tolerance (:mod:`reference_ocp.adaptive`), and a
solve that cannot reach it within the caps says so (``success=False``,
status ``'tolerance_not_met'``).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np
import scipy.linalg as sla

from symheli.errors import IllPosedProblemError, ParameterError, ShapeError
from symheli.system import ControlAffine

from .adaptive import ToleranceOptions, solve_to_tolerance
from .collocation import CollocationOCP, _vector
from .options import CollocationOptions
from .result import InfiniteHorizonResult
from .wellposed import require_stabilizable

__all__ = [
    "DEFAULT_INFINITE_HORIZON_OPTIONS",
    "HORIZON_DECAY_FACTOR",
    "InfiniteHorizonOCP",
    "solve_infinite_horizon",
]

#: Default transcription for the infinite-horizon problem: Radau IIA degree 5,
#: 80 intervals graded 1000:1 toward t0, horizon chosen from the LQR decay rate.
DEFAULT_INFINITE_HORIZON_OPTIONS = CollocationOptions(degree=5, intervals=80, grading=1000.0)

#: Automatic horizon T = HORIZON_DECAY_FACTOR / σ, with σ the slowest decay rate
#: −max Re λ(A − BK) of the LQR closed loop: the linearised state has decayed by
#: e^{−16} ≈ 1e-7 at T, so the neglected cubic tail of V is ~1e-21·|x0|³.
HORIZON_DECAY_FACTOR = 16.0

_EQUILIBRIUM_TOL = 1e-10


class InfiniteHorizonOCP:
    """The infinite-horizon problem of a control-affine system, built once, solved from many x0.

    Parameters
    ----------
    system : symheli.ControlAffine
        System with no parameters (``system.np == 0``) and an equilibrium at
        x = 0, u = 0 with Q(0) = 0.
    options : CollocationOptions, optional
        Transcription (default :data:`DEFAULT_INFINITE_HORIZON_OPTIONS`).
        ``horizon=None`` chooses T = :data:`HORIZON_DECAY_FACTOR` / σ.
    terminal : {'lqr', 'none'}
        Terminal cost x(T)ᵀ P x(T) from the LQR of the linearisation, or none
        (then the horizon must be long enough on its own).
    names : sequence of str, optional
        State names for messages (default: the names of ``system.x``'s elements).
    check : bool
        Run the PBH stabilisability check and refuse an ill-posed problem.

    Raises
    ------
    IllPosedProblemError
        If x = 0, u = 0 is not an equilibrium, Q(0) ≠ 0, or the linearisation
        is not stabilisable (the message names the directions).
    ParameterError
        If the LQR does not exist and no horizon is given, or ``terminal`` is unknown.
    ShapeError
        If ``system`` is not a parameter-free ControlAffine.
    """

    def __init__(
        self,
        system: ControlAffine,
        options: CollocationOptions | None = None,
        *,
        terminal: str = "lqr",
        names: Sequence[str] | None = None,
        check: bool = True,
    ) -> None:
        if not isinstance(system, ControlAffine):
            raise ShapeError(f"system must be a symheli.ControlAffine; got {type(system).__name__}")
        if system.np != 0:
            raise ShapeError(
                f"system must have no parameters p for the infinite-horizon problem; got np = {system.np}"
            )
        if terminal not in ("lqr", "none"):
            raise ParameterError(f"terminal must be 'lqr' or 'none'; got {terminal!r}")
        options = DEFAULT_INFINITE_HORIZON_OPTIONS if options is None else options
        if not isinstance(options, CollocationOptions):
            raise ParameterError(f"options must be a CollocationOptions; got {type(options).__name__}")
        n, m = system.n, system.m
        self.system = system
        self.names = _state_names(system) if names is None else tuple(str(s) for s in names)
        if len(self.names) != n:
            raise ShapeError(f"names has the wrong length; expected {n}, got {len(self.names)}")
        zero_x, zero_u = np.zeros(n), np.zeros(m)
        f0 = np.array(system.dynamics(zero_x, zero_u, [])).ravel()
        Q0 = float(system.running_cost(zero_x, zero_u, []))
        if np.max(np.abs(f0)) > _EQUILIBRIUM_TOL or abs(Q0) > _EQUILIBRIUM_TOL:
            raise IllPosedProblemError(
                f"x = 0, u = 0 must be an equilibrium with zero cost; got f(0) = {f0.tolist()}, Q(0) = {Q0}"
            )
        A, B, Qxx = system.linearize()
        self.A, self.B = A, B
        self.stabilizability = (
            require_stabilizable(A, B, self.names, what=f"the infinite-horizon cost of {system.name!r}")
            if check
            else None
        )
        self.P: np.ndarray | None = None
        self.K: np.ndarray | None = None
        decay = None
        try:
            # Q(x) ≈ ½ xᵀ ∇²Q(0) x near the equilibrium.
            P = sla.solve_continuous_are(A, B, 0.25 * (Qxx + Qxx.T), system.R)
            K = system.R_inv @ B.T @ P
            eig = np.linalg.eigvals(A - B @ K)
            if np.all(np.isfinite(P)) and np.max(eig.real) < 0:
                self.P, self.K = 0.5 * (P + P.T), K
                decay = -float(np.max(eig.real))
        except (np.linalg.LinAlgError, ValueError):
            pass
        if terminal == "lqr" and self.P is None:
            raise IllPosedProblemError(
                "the LQR of the linearisation (A, B, ½∇²Q(0), R) has no stabilising solution, "
                "so no terminal cost can be formed; pass terminal='none' with an explicit horizon"
            )
        horizon = options.horizon
        if horizon is None:
            if decay is None:
                raise ParameterError(
                    "options.horizon must be given when the LQR of the linearisation does not exist; got None"
                )
            horizon = HORIZON_DECAY_FACTOR / decay
        self.options = options.replace(horizon=horizon)
        self.horizon = float(horizon)
        self.terminal = terminal
        x, u, t = system.x, system.u, ca.SX.sym("t")
        nop = ca.SX(0, 1)
        ins = ["x", "u", "t"]
        F = ca.Function(f"{system.name}_F", [x, u, t], [system.dynamics(x, u, nop)], ins, ["xdot"])
        L = ca.Function(f"{system.name}_L", [x, u, t], [system.running_cost(x, u, nop)], ins, ["L"])
        Tc = None
        if terminal == "lqr":
            Tc = ca.Function(f"{system.name}_lqr_tail", [x], [x.T @ ca.DM(self.P) @ x], ["x"], ["V"])
        self.ocp = CollocationOCP(F, L, n, m, self.options, Tc, name=f"{system.name}_ih")
        if self.K is not None:  # an abandoned warm start restarts from the LQR closed loop (issue 26)
            self.ocp.cold_guess = self._lqr_guess
        #: κ(x, t, p) = −Kx, the LQR of the linearisation: the tail of the bracket's upper bound (None
        #: without an LQR; the bracket then checks its lower side only)
        self.tail_feedback: ca.Function | None = None
        if self.K is not None:
            ts, ps = ca.SX.sym("t"), ca.SX.sym("p", 0)
            self.tail_feedback = ca.Function(f"{system.name}_lqr_feedback", [x, ts, ps], [-ca.DM(self.K) @ x],
                                             ["x", "t", "p"], ["u"])
        # one tail chunk of the upper bound: 4 LQR time constants (a quarter of the default horizon)
        self._tail_chunk = 4.0 / decay if decay is not None else 0.25 * self.horizon

    @property
    def build_time(self) -> float:
        """Wall time [s] spent building the main NLP and solver."""
        return self.ocp.build_time

    def solve(
        self,
        x0: Sequence[float] | np.ndarray,
        *,
        estimate_error: bool = True,
        warm_start: bool | None = None,
        tol: float | None = None,
        u_tol: float | None = None,
        adaptive: ToleranceOptions | None = None,
    ) -> InfiniteHorizonResult:
        """Solve from x0 and (by default) refine until the estimated error meets the tolerance.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Initial state.
        estimate_error : bool
            Estimate the horizon and mesh errors and refine the horizon and the
            mesh until they are below the tolerance
            (:func:`~reference_ocp.adaptive.solve_to_tolerance`; an already
            accurate problem costs one bisected-mesh solve and one tail solve
            more). ``False``: one plain solve, ``tolerance_met`` is None and
            ``success`` is IPOPT's.
        warm_start : bool, optional
            Start from the previous solution of this problem instead of the
            LQR closed-loop trajectory (default ``options.warm_start``; the
            first solve always starts from the LQR trajectory).
        tol, u_tol : float, optional
            Relative value tolerance and absolute u(t0) tolerance (override
            ``adaptive``; defaults 1e-8 and 1e-6).
        adaptive : ToleranceOptions, optional
            Tolerances, caps and the horizon-estimate method.

        Returns
        -------
        InfiniteHorizonResult
            ``success`` is True only if IPOPT converged and (with
            ``estimate_error``) the estimates meet the tolerance; otherwise the
            status is IPOPT's or ``'tolerance_not_met'``.
        """
        x0 = _vector("x0", x0, self.system.n)
        topts = (ToleranceOptions() if adaptive is None else adaptive)
        if not isinstance(topts, ToleranceOptions):
            raise ParameterError(f"adaptive must be a ToleranceOptions; got {type(topts).__name__}")
        topts = topts.with_tolerances(tol, u_tol)
        warm = self.options.warm_start if warm_start is None else bool(warm_start)
        guess = None
        if not (warm and self.ocp._last is not None) and self.K is not None:
            guess = self._lqr_guess(x0)
        extra = {
            "P": self.P,
            "K": self.K,
            "lqr_value": float(x0 @ self.P @ x0) if self.P is not None else float("nan"),
        }
        if not estimate_error:
            base = self.ocp.solve(x0, 0.0, warm_start=warm, guess=guess)
            res = InfiniteHorizonResult(**base)
            res.update(extra, horizon=self.horizon, horizon_error=None, mesh_error=None,
                       value_error=float("nan"), u0_error=float("nan"), tolerance_met=None, tolerance=None,
                       refinements=[], intervals=self.ocp.intervals, degree=self.options.degree)
            return res
        guess_fn = (lambda x, t: self._lqr_guess(x, t)) if self.K is not None else None
        out = solve_to_tolerance(self.ocp, x0, 0.0, options=topts, guess=guess, warm_start=warm, guess_fn=guess_fn,
                                 tail_feedback=self.tail_feedback, tail_chunk=self._tail_chunk)
        res = InfiniteHorizonResult(**out)
        res.update(extra)
        return res

    def _lqr_guess(self, x0: np.ndarray, t_start: float = 0.0):
        """Closed-loop trajectory of the linearisation under the LQR gain from x0 at t_start, as a guess."""
        Acl = self.A - self.B @ self.K
        lam, Vr = np.linalg.eig(Acl)
        diagonal = np.linalg.cond(Vr) < 1e8  # e^{Acl t} = V e^{Λt} V⁻¹: one eigendecomposition, not one expm per t
        c = np.linalg.solve(Vr, x0) if diagonal else None

        def x_fn(t: np.ndarray) -> np.ndarray:
            tt = np.asarray(t, dtype=float).reshape(-1) - t_start
            if diagonal:
                return np.real(Vr @ (np.exp(np.outer(lam, tt)) * c[:, None]))
            E = sla.expm(tt[:, None, None] * Acl[None, :, :])
            return (E @ x0).T

        def u_fn(t: np.ndarray) -> np.ndarray:
            return -self.K @ x_fn(t)

        return x_fn, u_fn


def solve_infinite_horizon(
    system: ControlAffine,
    x0: Sequence[float] | np.ndarray,
    *,
    options: CollocationOptions | None = None,
    estimate_error: bool = True,
    terminal: str = "lqr",
    names: Sequence[str] | None = None,
    check: bool = True,
    tol: float | None = None,
    u_tol: float | None = None,
    adaptive: ToleranceOptions | None = None,
) -> InfiniteHorizonResult:
    """Minimise ∫_0^∞ Q(x) + uᵀRu dt from x0 (cost (11)) by Radau collocation.

    Parameters
    ----------
    system : symheli.ControlAffine
        ẋ = f(x) + g(x)u with Q(x), R; no parameters; equilibrium at 0.
    x0 : array_like, shape (n,)
        Initial state.
    options : CollocationOptions, optional
        Default :data:`DEFAULT_INFINITE_HORIZON_OPTIONS` (Radau IIA, degree 5,
        80 intervals graded 1000:1, automatic horizon).
    estimate_error : bool
        Estimate ``horizon_error`` (tail beyond T) and ``mesh_error``
        (Richardson on the bisected mesh) and refine until they meet the
        tolerance (default True); False: one plain solve.
    terminal : {'lqr', 'none'}
        Terminal cost x(T)ᵀPx(T) from the LQR of the linearisation (default).
    names : sequence of str, optional
        State names for messages.
    check : bool
        Refuse a linearisation that is not stabilisable (PBH test).
    tol, u_tol : float, optional
        Relative value and absolute u(t0) tolerances (default 1e-8, 1e-6).
    adaptive : ToleranceOptions, optional
        Tolerances, caps, horizon-estimate method (:mod:`reference_ocp.adaptive`).

    Returns
    -------
    InfiniteHorizonResult
        ``value`` ≈ V*(x0), ``u0`` ≈ u*(x0), trajectories ``state(t)``,
        ``control(t)``, error estimates, IPOPT ``success``/``status``/``message``.

    Raises
    ------
    IllPosedProblemError
        If the problem is not well posed (see :class:`InfiniteHorizonOCP`).
    ShapeError, ParameterError
        On bad input (x0 of the wrong length or not finite, bad options).

    Examples
    --------
    >>> import casadi as ca, numpy as np, symheli
    >>> from reference_ocp import solve_infinite_horizon
    >>> x = ca.SX.sym("x", 1)
    >>> sys = symheli.ControlAffine(x, -x, ca.SX(1), x**2, [[1.0]])
    >>> res = solve_infinite_horizon(sys, [1.0], estimate_error=False)
    >>> bool(res.success), round(res.value, 10)  # V = (√2 − 1) x0²
    (True, 0.4142135624)
    """
    if not isinstance(system, ControlAffine):
        raise ShapeError(f"system must be a symheli.ControlAffine; got {type(system).__name__}")
    x0 = _vector("x0", x0, system.n)
    problem = InfiniteHorizonOCP(system, options, terminal=terminal, names=names, check=check)
    return problem.solve(x0, estimate_error=estimate_error, tol=tol, u_tol=u_tol, adaptive=adaptive)


def _state_names(system: ControlAffine) -> tuple[str, ...]:
    names = []
    for i in range(system.n):
        el = system.x[i]
        names.append(el.name() if el.is_symbolic() else f"x{i}")
    return tuple(names)
