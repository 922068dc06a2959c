"""The true-plant ground truth: the reference problem (11) posed on the true plant of a ``[plant]`` table.

A scenario with a ``[plant]`` table flies a plant that differs from the model its controllers use
(symheli.scenario.PlantSettings). The optimum a controller that *knows* the plant would reach is
the reference problem on the loop true plant + kinematic controller + feedforward (built on the
model, as flown), u_e free (``ClosedLoop.functions['true_tracking_rhs']``). Under a steady model
error that loop cannot sit on the reference with u_e = 0: holding it there takes a steady
correction, the **trim** (δ*, u*), and cost (11) of any controller would grow without bound. So the
cost is measured from the true plant's own trim along the reference::

    W*_true(xa0, t0) = min ∫ Q(e(xa, t) − e*(t)) + (u_e − u*)ᵀ B_e (u_e − u*) dt,
    ẋa = F_true(xa, u_e, t),
    e*(t) = e(xa*(t), t),   xa*(t) = Ψ⁻¹(δ*, t)

where Ψ is the heading-frame error of :mod:`symheli.error_coordinates` and (δ*, u*) ∈ R¹⁴ × R⁴
solves, at t_s = 0,

    d/dt Ψ(xa, t) = ∂Ψ/∂xa F_true(xa, u*, t) + ∂Ψ/∂t = 0,   δ*_ρ = 0,   δ*_ψ = 0     (18 equations)

(Newton's method on the exact CasADi Jacobian): the state in which the true closed loop, with the
constant correction u*, stays on the reference position and heading for ever. It exists as a
constant when the reference and the plant force are stationary in the reference's heading frame
(hover with any constant wind; a tangential helix or circle without a horizontal wind force); the
residual is checked at other times and a trim that is not stationary is refused
(:class:`~symheli.errors.ParameterError`). Without mismatch δ* = 0, u* = 0 and the problem is
(11) itself. ``J/W*_true`` of a controller that does not know the plant is the price of not knowing
it; feedforward only (u_e ≡ 0) pays u*ᵀB_e u* per second for ever.

The horizon, mesh, tail model and tolerance loop are those of :class:`HelicopterOCP`, unchanged
(linearised at the trim). The baselines: ``"zero"`` = feedforward only, ``"lqr"`` = the **nominal**
LQR (designed on the model's linearisation, acting on the error from the model's reference: it
does not know the plant; :meth:`TruePlantOCP.true_lqr_gain` is the one that does), ``"sola"`` = the
critic's law (built on the model).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg as sla

from symheli.closed_loop import ClosedLoop
from symheli.error_coordinates import _heading_frame_inverse, heading_frame_error, reference_state_expr
from symheli.errors import ParameterError
from symheli.scenario import Scenario, load_scenario

from .helicopter import HelicopterOCP
from .options import CollocationOptions

__all__ = ["TRIM_CHECK_TIMES", "Trim", "TruePlantOCP", "ground_truth_ocp", "trim_states", "true_trim"]

TRIM_CHECK_TIMES = (0.37, 1.3, 4.1, 11.7)
"""Times [s] at which the trim found at t = 0 is checked to hold (stationarity)."""

TRIM_TOL = 1e-10
"""Max-norm of the trim equations' residual accepted (at t = 0 and at :data:`TRIM_CHECK_TIMES`)."""


@dataclass(frozen=True)
class Trim:
    """The true plant's trim along the reference (see the module docstring).

    Attributes
    ----------
    delta : ndarray (14,)
        δ*: the trim state in heading-frame error coordinates Ψ (δ*_ρ = 0, δ*_ψ = 0).
    u : ndarray (4,)
        u*: the constant correction u_e that holds the true loop there.
    residual : float
        Max-norm of the trim equations at t = 0 and at :data:`TRIM_CHECK_TIMES`.
    iterations : int
        Newton iterations.
    """

    delta: np.ndarray
    u: np.ndarray
    residual: float
    iterations: int

    def as_dict(self) -> dict:
        """JSON-ready form."""
        return {"delta": self.delta.tolist(), "u": self.u.tolist(), "residual": self.residual,
                "iterations": self.iterations}


def _trim_equations(closed_loop: ClosedLoop) -> ca.Function:
    """``trim_equations(w, t) -> r``: the 18 trim equations in w = (δ, u)."""
    c = closed_loop.controller
    F = closed_loop.functions["true_tracking_rhs"]
    xa = ca.SX.sym("xa", 14)
    u = ca.SX.sym("u", 4)
    t = ca.SX.sym("t")
    d = heading_frame_error(c, xa, t)
    d_dot = ca.jacobian(d, xa) @ F(xa, u, t) + ca.jacobian(d, t)
    w = ca.SX.sym("w", 18)
    xa_w = _heading_frame_inverse(c, w[0:14], t)
    r = ca.substitute(d_dot, ca.vertcat(xa, u), ca.vertcat(xa_w, w[14:18]))
    r = ca.vertcat(r, w[0:3], w[5])
    return ca.Function("trim_equations", [w, t], [r, ca.jacobian(r, w)], ["w", "t"], ["r", "J"])


def true_trim(closed_loop: ClosedLoop, *, max_iterations: int = 50) -> Trim:
    """The trim (δ*, u*) of the true loop of ``closed_loop`` (a scenario with a ``[plant]`` table).

    Raises
    ------
    ParameterError
        If the scenario has no ``[plant]`` table, Newton's method does not converge, or the trim
        found at t = 0 does not hold at the other check times (not stationary in the heading frame:
        e.g. a horizontal wind on a helix, or a gust).
    """
    if "true_tracking_rhs" not in closed_loop.functions:
        raise ParameterError("true_trim needs a scenario with a [plant] table")
    pl = closed_loop.scenario.plant
    if any(pl.gust_amplitude):
        raise ParameterError(
            "the true-plant ground truth needs a trim that is stationary along the reference; "
            f"plant.gust_amplitude = {list(pl.gust_amplitude)} makes it time-varying"
        )
    fn = _trim_equations(closed_loop)
    w = np.zeros(18)
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007
        r, J = (np.array(a) for a in fn(w, 0.0))
        r = r.reshape(-1)
        step = np.linalg.solve(J, -r)
        w = w + step
        if float(np.max(np.abs(step))) <= 1e-13 * (1.0 + float(np.max(np.abs(w)))):
            break
    else:
        raise ParameterError(f"the true plant's trim did not converge in {max_iterations} Newton iterations")
    res = [float(np.max(np.abs(np.array(fn(w, t)[0])))) for t in (0.0, *TRIM_CHECK_TIMES)]
    if not np.all(np.isfinite(w)) or res[0] > TRIM_TOL:
        raise ParameterError(f"the true plant's trim did not converge (residual {res[0]:.3g})")
    worst = max(res)
    if worst > TRIM_TOL:
        t_bad = (0.0, *TRIM_CHECK_TIMES)[int(np.argmax(res))]
        raise ParameterError(
            "the true-plant ground truth needs a trim that is stationary in the reference's heading frame "
            f"(hover with any constant wind; a tangential helix without a horizontal wind force); the trim at "
            f"t = 0 leaves a residual {worst:.3g} at t = {t_bad:g} s"
        )
    return Trim(delta=w[0:14].copy(), u=w[14:18].copy(), residual=worst, iterations=it)


def trim_states(closed_loop: ClosedLoop, trim: Trim, times: np.ndarray) -> np.ndarray:
    """The trim states xa*(t) = Ψ⁻¹(δ*, t) at ``times``, shape (len(times), 14)."""
    ts = ca.SX.sym("t")
    fn = ca.Function("trim_state", [ts], [_heading_frame_inverse(closed_loop.controller, ca.DM(trim.delta), ts)])
    times = np.atleast_1d(np.asarray(times, dtype=float))
    return np.array(fn.map(times.size)(times[None, :])).T


class TruePlantOCP(HelicopterOCP):
    """The reference problem (11) on the true plant, with the cost measured from its trim.

    Parameters
    ----------
    scenario : Scenario, str or None
        A scenario with a ``[plant]`` table.
    options : CollocationOptions, optional
        As :class:`HelicopterOCP`.
    closed_loop : ClosedLoop, optional
        Pre-built closed loop of the same scenario.
    rollout_dt : float
        Step of the baseline rollouts.

    Attributes
    ----------
    trim : Trim
        (δ*, u*) of :func:`true_trim`.
    """

    def __init__(
        self,
        scenario: Scenario | str | None = None,
        options: CollocationOptions | None = None,
        *,
        closed_loop: ClosedLoop | None = None,
        rollout_dt: float = 1e-3,
    ) -> None:
        sc = closed_loop.scenario if closed_loop is not None else (
            scenario if isinstance(scenario, Scenario) else load_scenario(scenario))
        if sc.plant is None:
            raise ParameterError("TruePlantOCP needs a scenario with a [plant] table; use HelicopterOCP")
        cl = closed_loop if closed_loop is not None else ClosedLoop(sc)
        self.trim = true_trim(cl)
        self._nominal_lin: tuple[ca.Function, ca.Function] | None = None
        super().__init__(sc, options, closed_loop=cl, rollout_dt=rollout_dt)
        self._trim_input = self.trim.u.copy()

    def _problem_functions(self) -> tuple[ca.Function, ca.Function]:
        """(F_true, L_true): the true loop and cost (11) measured from the trim."""
        cl = self.closed_loop
        F = cl.functions["true_tracking_rhs"]
        xa = ca.SX.sym("xa", 14)
        u = ca.SX.sym("u_e", 4)
        t = ca.SX.sym("t")
        e_fn = cl.functions["tracking_error"]
        de = e_fn(xa, t) - e_fn(self._reference_state_expr(t), t)
        du = u - ca.DM(self.trim.u)
        r = de.T @ ca.diag(ca.DM(cl.scenario.critic.Q)) @ de + du.T @ ca.diag(ca.DM(cl.scenario.critic.B_e)) @ du
        L = ca.Function("true_tracking_cost", [xa, u, t], [ca.cse(r)], ["xa", "u_e", "t"], ["r"])
        return F, L

    def _heading_frame_error(self, xa: ca.SX, t: ca.SX) -> ca.SX:
        """Ψ(xa, t) − δ*: the heading-frame error from the trim."""
        return heading_frame_error(self.closed_loop.controller, xa, t) - ca.DM(self.trim.delta)

    def _reference_state_expr(self, t: ca.SX) -> ca.SX:
        """xa*(t) = Ψ⁻¹(δ*, t): the true loop's trim state on the reference."""
        return _heading_frame_inverse(self.closed_loop.controller, ca.DM(self.trim.delta), t)

    def reference_state(self, t: float) -> np.ndarray:
        """The trim state xa*(t)."""
        return np.array(self._reference_function()(t)).reshape(-1)

    # ---------------------------------------------------------------- baselines
    def _policy(self, policy: str, npar: int) -> ca.Function:
        """As :meth:`HelicopterOCP._policy`, the linear law on the error from the **model's** reference
        (the nominal LQR does not know the trim)."""
        if policy != "linear":
            return super()._policy(policy, npar)
        xa = ca.SX.sym("xa", 14)
        t = ca.SX.sym("t")
        par = ca.SX.sym("par", npar)
        u = -ca.reshape(par, 4, 14) @ heading_frame_error(self.closed_loop.controller, xa, t)
        return ca.Function("policy_linear", [xa, t, par], [u], ["xa", "t", "par"], ["u_e"])

    def lqr_gain(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The **nominal** LQR: CARE of the model's loop linearised on the model's reference (as
        :meth:`HelicopterOCP.lqr_gain` of the scenario without its ``[plant]`` table). Returns (K, P)."""
        if self._nominal_lin is None:
            cl = self.closed_loop
            c = cl.controller
            xa = ca.SX.sym("xa", 14)
            u = ca.SX.sym("u_e", 4)
            ts = ca.SX.sym("t")
            d = heading_frame_error(c, xa, ts)
            Jd = ca.jacobian(d, xa)
            d_dot = Jd @ cl.functions["tracking_rhs"](xa, u, ts) + ca.jacobian(d, ts)
            outs = [ca.jacobian(d_dot, xa), ca.jacobian(d_dot, u),
                    ca.jacobian(cl.functions["tracking_error"](xa, ts), xa), Jd]
            lin = ca.Function("nominal_linearisation", [xa, u, ts], outs, ["xa", "u_e", "t"], ["A", "B", "J_e", "D"])
            xr = ca.Function("nominal_reference_state", [ts], [reference_state_expr(c, ts)], ["t"], ["xa_ref"])
            self._nominal_lin = (lin, xr)
        lin, xr = self._nominal_lin
        A, B, Je, D = (np.array(M) for M in lin(xr(float(t)), np.zeros(4), float(t)))
        Dinv = np.linalg.inv(D)
        Q_d = Dinv.T @ Je.T @ np.diag(self.scenario.critic.Q) @ Je @ Dinv
        R = np.diag(self.scenario.critic.B_e)
        P = sla.solve_continuous_are(A @ Dinv, B, Q_d + 1e-12 * np.eye(14), R)
        return np.linalg.solve(R, B.T @ P), P

    def true_lqr_gain(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The LQR that knows the plant: CARE of the true loop linearised at the trim (acts on Ψ − δ*)."""
        return super().lqr_gain(t)


def ground_truth_ocp(scenario: Scenario, options: CollocationOptions | None = None) -> HelicopterOCP:
    """The scenario's ground truth: :class:`TruePlantOCP` with a ``[plant]`` table, else :class:`HelicopterOCP`."""
    if scenario.plant is not None:
        return TruePlantOCP(scenario, options)
    return HelicopterOCP(scenario, options)
