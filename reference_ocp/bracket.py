"""A two-sided bracket on the infinite-horizon value V*(x0, t0).

The tolerance loop's estimates (:mod:`reference_ocp.adaptive`) are first-order checks made at the
solution they check; a terminal cost that overprices the tail can make them small while the value
is far off. The bracket does not rely on either:

**Lower bound.** With L ≥ 0 the optimal cost of the window [t0, t0 + T] *without* a terminal cost
is ≤ V*(x0, t0) (any control of [t0, ∞) restricted to the window costs at least that much on it)::

    V_lower = V_T^0(x0, t0)            (the collocation solution of the window without Φ)

Its discretisation error is the Richardson estimate of that problem (its own coarse and bisected
meshes, the observed order: :func:`reference_ocp.adaptive.richardson`).

**Upper bound.** The cost of any admissible control is ≥ V*. The control used is the reported
u*(t) (the collocation control polynomial) on [t0, t0 + T], followed by a stabilising feedback
κ(x, t) (the LQR of the linearisation for :class:`~reference_ocp.infinite_horizon.InfiniteHorizonOCP`,
u_e ≡ 0 on the helicopter's exponentially stable closed loop), integrated with CVODES (BDF, rtol
:data:`UPPER_RTOL`) until the tail has converged::

    V_upper = ∫_{t0}^{t0+T} L(x̃, u*, t) dt + ∫_{t0+T}^{∞} L(x̃, κ(x̃, t), t) dt,   x̃ the replayed state

The window is integrated interval by interval (the control polynomial is smooth inside an interval
and only continuous or discontinuous across them), all intervals in one CasADi ``mapaccum`` call.
The tail is integrated in chunks of ``chunk`` seconds until a chunk costs ≤ :data:`TAIL_STOP` of
the budget while the chunk costs decrease geometrically (ratio ρ < 1); the geometric remainder
c·ρ/(1 − ρ) is added to the upper bound's error, which is otherwise the difference to the same
integration :data:`LOOSE_FACTOR` = 10× looser (conservative: with a global error roughly proportional to
rtol, ~9× the tight replay's own); where that exceeds a quarter of the budget both are tightened, down to
:data:`TIGHTEST_RTOL`. A tail that does not decay within :data:`MAX_TAIL_CHUNKS` chunks, or a failed
integration, gives V_upper = +inf (the bracket cannot close; the status says so).

Guaranteed: V_lower − e_lower ≤ V* ≤ V_upper + e_upper for the continuous-time problem, up to the
stated discretisation errors e_lower (a Richardson estimate, like every mesh estimate here) and
e_upper (the integrator's, measured); tests/test_bracket.py checks it against closed-form V*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .collocation import CollocationOCP
from .result import CollocationResult

__all__ = ["LOOSE_FACTOR", "MAX_TAIL_CHUNKS", "TAIL_STOP", "TIGHTEST_RTOL", "UPPER_RTOL", "Bracket", "FeasibleCost"]

#: Relative (and, times 1e-2, absolute) tolerance of the CVODES replay of the upper bound.
UPPER_RTOL = 1e-12
#: The second replay is this factor looser; the difference of the two is the upper bound's integration
#: error (with a global error roughly proportional to rtol, ~9× the tight replay's own).
LOOSE_FACTOR = 10.0
#: The tightest rtol tried when the integration error exceeds a quarter of the value budget.
TIGHTEST_RTOL = 1e-13
#: The tail stops when a chunk costs at most this fraction of the value budget (and decays).
TAIL_STOP = 1e-3
#: Cap on the number of tail chunks (each ``chunk`` seconds long).
MAX_TAIL_CHUNKS = 64


@dataclass(frozen=True)
class Bracket:
    """Continuous-time bounds on V*: ``lower − lower_error ≤ V* ≤ upper + upper_error``.

    Attributes
    ----------
    lower, lower_error : float
        The window's optimal cost without terminal cost and its discretisation (Richardson) error.
    upper, upper_error : float
        The cost of u* on the window then the feedback tail (CVODES), and its integration plus
        truncated-tail error; ``inf`` when the tail did not converge.
    status : str
        ``'closed'`` computed (whether narrow enough is the tolerance loop's verdict), or why not.
    """

    lower: float
    lower_error: float
    upper: float
    upper_error: float
    status: str

    @property
    def width(self) -> float:
        """(upper + upper_error) − (lower − lower_error): what the bracket certifies, or inf."""
        w = (self.upper + self.upper_error) - (self.lower - self.lower_error)
        return w if math.isfinite(w) else float("inf")

    def deviation(self, value: float) -> float:
        """The largest |value − V*| the bracket allows: max(value − (lower − lower_error), upper + upper_error −
        value); what the tolerance loop compares with tol·|V| (inf if a side is missing)."""
        d = max(value - (self.lower - self.lower_error), (self.upper + self.upper_error) - value)
        return d if not math.isnan(d) else float("inf")

    def contains(self, value: float) -> bool:
        """Whether ``value`` lies in [lower − lower_error, upper + upper_error]."""
        return self.lower - self.lower_error <= value <= self.upper + self.upper_error

    def as_dict(self) -> dict[str, float | str | None]:
        """JSON-serialisable form (non-finite numbers as None)."""
        def f(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"lower": f(self.lower), "lower_error": f(self.lower_error), "upper": f(self.upper),
                "upper_error": f(self.upper_error), "width": f(self.width), "status": self.status}

    @property
    def replayed(self) -> bool:
        """Whether the upper bound is a computed feasible cost (not the value plus its estimates)."""
        return self.status == "closed"


class FeasibleCost:
    """The cost of a collocation control followed by a feedback tail, by CVODES (upper bound on V*).

    Parameters
    ----------
    ocp : CollocationOCP
        Gives F, L (inputs (x, u, t[, p])), n, m, np and the scheme (nodes, degree).
    feedback : casadi.Function
        κ(x, t, p) → u (inputs x (n), t (1), p (np); output m): a stabilising feedback for the tail.
    chunk : float
        Length [s] of one tail chunk (> 0).
    """

    def __init__(self, ocp: CollocationOCP, feedback: ca.Function, chunk: float) -> None:
        self.ocp, self.feedback, self.chunk = ocp, feedback, float(chunk)
        self._window: dict[tuple[int, float], ca.Function] = {}
        self._tail: dict[float, ca.Function] = {}

    def _f_l(self, x, u, t, p):
        o = self.ocp
        args = [x, u, t] + ([p] if o.np else [])
        f = o.F(*args[: o.F.n_in()])
        l_ = o.L(*args[: o.L.n_in()])
        return (f[0] if isinstance(f, (list, tuple)) else f), (l_[0] if isinstance(l_, (list, tuple)) else l_)

    def _window_step(self, rtol: float) -> ca.Function:
        """(x_k, [t_k, h_k, vec X_k, vec U_k, p]) → (x_{k+1}, cost of interval k): CVODES on τ ∈ [0, 1].

        The control is the collocation control polynomial plus the feedback's correction toward the
        collocation state polynomial, u = u*(τ) + κ(x, t) − κ(x*(τ), t): an admissible control (a
        feedback law), so its cost is still ≥ V*, and — unlike the open-loop replay of u*, whose error
        grows like e^{λ t} on an open-loop unstable system over a long window — the replay stays at x*.
        """
        o, d = self.ocp, self.ocp.options.degree
        x, tau = ca.MX.sym("x", o.n), ca.MX.sym("tau")
        tk, h, p = ca.MX.sym("tk"), ca.MX.sym("h"), ca.MX.sym("p", o.np)
        X, U = ca.MX.sym("X", o.n, d + 1), ca.MX.sym("U", o.m, d)
        c = o.scheme.nodes
        u_ref = ca.mtimes(U, _lagrange(list(c), tau))
        x_ref = ca.mtimes(X, _lagrange([0.0, *c], tau))
        t = tk + h * tau
        fb, fb_ref = self.feedback(x, t, p), self.feedback(x_ref, t, p)
        fb = fb[0] if isinstance(fb, (list, tuple)) else fb
        fb_ref = fb_ref[0] if isinstance(fb_ref, (list, tuple)) else fb_ref
        f, l_ = self._f_l(x, u_ref + fb - fb_ref, t, p)
        pars = ca.vertcat(tk, h, ca.vec(X), ca.vec(U), p)
        dae = {"x": x, "t": tau, "p": pars, "ode": h * f, "quad": h * l_}
        integ = ca.integrator("upper_window", "cvodes", dae, 0.0, 1.0, _cvodes_opts(rtol))
        xs, ps = ca.MX.sym("xk", o.n), ca.MX.sym("pk", pars.numel())
        out = integ(x0=xs, p=ps)
        return ca.Function("upper_window_step", [xs, ps], [out["xf"], out["qf"]])

    def _tail_integrator(self, rtol: float) -> ca.Function:
        o = self.ocp
        x, s, ts, p = ca.MX.sym("x", o.n), ca.MX.sym("s"), ca.MX.sym("ts"), ca.MX.sym("p", o.np)
        t = ts + s
        fb = self.feedback(x, t, p)
        u = fb[0] if isinstance(fb, (list, tuple)) else fb
        f, l_ = self._f_l(x, u, t, p)
        dae = {"x": x, "t": s, "p": ca.vertcat(ts, p), "ode": f, "quad": l_}
        return ca.integrator("upper_tail", "cvodes", dae, 0.0, self.chunk, _cvodes_opts(rtol))

    def _window_fn(self, N: int, rtol: float) -> ca.Function:
        key = (N, rtol)
        if key not in self._window:
            self._window[key] = self._window_step(rtol).mapaccum("upper_window", N)
        return self._window[key]

    def cost(self, res: CollocationResult, budget: float, rtol: float = UPPER_RTOL) -> tuple[float, float, str]:
        """(upper value, truncated-tail error, status) of ``res``'s control then the feedback tail."""
        o = self.ocp
        traj = res.trajectory
        mesh, t0 = traj.mesh, float(traj.t0)
        N, d = mesh.size - 1, o.options.degree
        pv = np.asarray(res.p, dtype=float).reshape(-1) if o.np else np.zeros(0)
        h = np.diff(mesh)
        U = traj.u_nodes  # (m, N, d)
        # column k: vec(X_k), vec(U_k), column-major as ca.vec
        Xv = traj.x_nodes.transpose(1, 2, 0).reshape(N, (d + 1) * o.n).T
        Uv = U.transpose(1, 2, 0).reshape(N, d * o.m).T
        P = np.vstack([(t0 + mesh[:-1])[None, :], h[None, :], Xv, Uv, np.tile(pv[:, None], (1, N))])
        try:
            X, q = self._window_fn(N, rtol)(np.asarray(res.x0, dtype=float), P)
        except RuntimeError as exc:
            return float("inf"), float("inf"), f"window integration failed: {exc}"
        X, q = np.array(X), np.array(q).ravel()
        total = float(np.sum(q))
        xT = X[:, -1]
        if not (math.isfinite(total) and np.all(np.isfinite(xT))):
            return float("inf"), float("inf"), "window integration not finite"
        key = rtol
        if key not in self._tail:
            self._tail[key] = self._tail_integrator(rtol)
        integ = self._tail[key]
        ts, prev, stop = t0 + float(mesh[-1]), float("inf"), TAIL_STOP * budget
        x = xT
        for _ in range(MAX_TAIL_CHUNKS):
            try:
                out = integ(x0=x, p=np.concatenate([[ts], pv]))
            except RuntimeError as exc:
                return float("inf"), float("inf"), f"tail integration failed: {exc}"
            c = float(out["qf"])
            x = np.array(out["xf"]).ravel()
            if not (math.isfinite(c) and np.all(np.isfinite(x))):
                return float("inf"), float("inf"), "tail integration not finite"
            total += c
            ts += self.chunk
            if c <= stop and c <= 0.5 * prev:
                rho = c / prev if prev > 0 and math.isfinite(prev) else 0.5
                return total, c * rho / (1.0 - rho) if c > 0 else 0.0, "closed"
            if c == 0.0:
                return total, 0.0, "closed"
            prev = c
        return float("inf"), float("inf"), f"tail not converged in {MAX_TAIL_CHUNKS} chunks of {self.chunk:g} s"

    def bound(self, res: CollocationResult, budget: float) -> tuple[float, float, str]:
        """(V_upper, its error, status): the tight replay (rtol :data:`UPPER_RTOL`), its error the difference
        to the replay :data:`LOOSE_FACTOR` looser plus the tail remainder; tightened to
        :data:`TIGHTEST_RTOL` when that error exceeds a quarter of ``budget``."""
        rtol, out = UPPER_RTOL, (float("inf"), float("inf"), "not computed")
        while True:
            up, rem, status = self.cost(res, budget, rtol)
            if status != "closed":
                return up, rem, status
            loose, _, st2 = self.cost(res, budget, rtol * LOOSE_FACTOR)
            err = abs(up - loose) if st2 == "closed" else float("inf")
            out = (up, err + rem, status)
            if err + rem <= 0.25 * budget or rtol <= TIGHTEST_RTOL * (1 + 1e-9):
                return out
            rtol = max(TIGHTEST_RTOL, rtol / 10.0)


def _lagrange(nodes: list[float], tau: ca.MX) -> ca.MX:
    """The Lagrange basis of ``nodes`` at τ (column)."""
    out = []
    for r, cr in enumerate(nodes):
        term = ca.MX(1)
        for j, cj in enumerate(nodes):
            if j != r:
                term = term * (tau - cj) / (cr - cj)
        out.append(term)
    return ca.vertcat(*out)


def _cvodes_opts(rtol: float) -> dict:
    return {"abstol": 1e-2 * rtol, "reltol": rtol, "max_num_steps": 200000, "show_eval_warnings": False,
            "expand": True,
            "quad_err_con": True}


def feasible_cost(ocp: CollocationOCP, feedback: ca.Function, chunk: float) -> FeasibleCost:
    """The :class:`FeasibleCost` of ``ocp`` with ``feedback`` (kept with the problem, built once)."""
    fc = ocp._derived.get("feasible_cost")
    if fc is None or fc.feedback is not feedback or fc.chunk != float(chunk):
        fc = ocp._derived["feasible_cost"] = FeasibleCost(ocp, feedback, chunk)
    return fc
