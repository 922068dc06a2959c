"""The closed loop of Fig. 2: plant + kinematic controller + feedforward u_d + SOLA critic.

Signals (all symbolic, one set of CasADi Functions):

* the plant state x = (ρ, Θ, v, ω) ∈ R¹², the thrust dynamic extension
  xc = (ζ, ζ̇), the critic weights Γ̂ ∈ R^L and the running cost J = ∫ r dt of (11);
* the measured state x_m = x + ξ (bounded sensor noise), the desired velocity
  V_d(x_m, xc, t) and feedforward u_d(x_m, xc, t) of :mod:`symheli.tracking`;
* the error e = V_m − V_d (9) and the helicopter error system (10)
  ė = f_e(e) + g u_e with f_e(e) = f(X, V_d + e) − f(X, V_d), built as a
  :class:`~symheli.system.ControlAffine` whose exogenous parameters are
  p = (X, V_d), to which the :class:`~symheli.critic.Sola` critic is applied;
* the total control U = u_d + û_e (+ a decaying probing signal) (17).

The same plant + controllers with u_e as a *free input* and no noise is the
system on which the reference optimal-control problem poses cost (11)
(DESIGN item 8: not on the isolated, non-stabilisable (10)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .basis import paper_basis, quadratic_basis
from .critic import Sola
from .model import HelicopterModel
from .reference import Reference
from .scenario import Scenario
from .system import ControlAffine
from .tracking import TrackingController

__all__ = ["OUTPUT_NAMES", "ClosedLoop", "helicopter_error_system"]

OUTPUT_NAMES = (
    "e",
    "V_d",
    "u_d",
    "u_e",
    "U",
    "H_hat",
    "W_hat",
    "sigma",
    "r",
    "delta1",
    "e_psi",
)
"""Outputs of the ``closed_loop_outputs`` Function, in order."""


def helicopter_error_system(
    model: HelicopterModel, Q_diag: np.ndarray | tuple, B_e: np.ndarray | tuple
) -> ControlAffine:
    """The helicopter error system (10) as a control-affine system.

    ``ė = f_e(e) + g u_e`` with ``f_e(e) = f(X, V_d + e) − f(X, V_d)``, state
    e ∈ R⁶, input u_e ∈ R⁴, exogenous parameters p = (X, V_d) ∈ R¹², cost
    Q(e) = eᵀ diag(Q) e and input weight B_e (diagonal given, or a 4×4 matrix).
    f_e(0) = 0 for every X and V_d by construction.
    """
    e = ca.SX.sym("e", 6)
    X = ca.SX.sym("X", 6)
    Vd = ca.SX.sym("V_d", 6)
    f_e = model.f_expr(X, Vd + e) - model.f_expr(X, Vd)
    Q = e.T @ ca.diag(ca.DM(np.asarray(Q_diag, dtype=float))) @ e
    Bm = np.asarray(B_e, dtype=float)
    Bm = np.diag(Bm) if Bm.ndim == 1 else Bm
    return ControlAffine(e, f_e, ca.DM(model.g), Q, Bm, p=ca.vertcat(X, Vd), name="heli_error")


@dataclass(frozen=True)
class ClosedLoop:
    """Every symbolic piece of a scenario's closed loop, built once.

    Parameters
    ----------
    scenario : Scenario
        The run description.

    Attributes
    ----------
    model, reference, controller, error_system, critic
        The building blocks (``critic`` is the :class:`~symheli.critic.Sola`).
    n_state : int
        Size of the simulation state s = (x, xc, Γ̂, J): 12 + 2 + L + 1.
    n_held : int
        Size of the per-step held input w = (τ_d, ξ): 6 + 12.
    functions : dict of casadi.Function
        ``closed_loop_rhs(s, t, w) -> sdot``;
        ``closed_loop_outputs(s, t, w) ->`` :data:`OUTPUT_NAMES`;
        ``tracking_rhs(xa, u_e, t) -> xa_dot`` (xa = (x, xc), noise-free, u_e free);
        ``tracking_cost(xa, u_e, t) -> r`` (the integrand of (11));
        ``tracking_error(xa, t) -> e``; ``probing(t) -> v``.
    """

    scenario: Scenario
    model: HelicopterModel = field(init=False)
    controller: TrackingController = field(init=False)
    error_system: ControlAffine = field(init=False)
    critic: Sola = field(init=False)
    functions: dict[str, ca.Function] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        sc = self.scenario
        model = HelicopterModel(sc.params, sc.singularity_margin)
        controller = TrackingController(model, sc.reference.build(), sc.gains)
        err = helicopter_error_system(model, sc.critic.Q, sc.critic.B_e)
        basis = paper_basis(err.x) if sc.critic.basis == "paper" else quadratic_basis(err.x)
        critic = Sola(
            err,
            basis,
            alpha1=sc.critic.alpha1,
            alpha2=sc.critic.alpha2,
            sigma_smoothing=sc.critic.sigma_smoothing or None,
            name="heli_sola",
        )
        object.__setattr__(self, "model", model)
        object.__setattr__(self, "controller", controller)
        object.__setattr__(self, "error_system", err)
        object.__setattr__(self, "critic", critic)
        object.__setattr__(self, "functions", self._build())

    @property
    def reference(self) -> Reference:
        """The scenario's :class:`~symheli.reference.Reference`."""
        return self.controller.reference

    @property
    def L(self) -> int:
        """Number of critic weights."""
        return self.critic.L

    @property
    def n_state(self) -> int:
        """Size of the simulation state (x, xc, Γ̂, J)."""
        return 12 + 2 + self.L + 1

    @property
    def n_held(self) -> int:
        """Size of the held input (τ_d, ξ)."""
        return 18

    # ------------------------------------------------------------------ symbolic
    def probing_expr(self, t: ca.SX, amplitude: ca.SX | None = None) -> ca.SX:
        """Exploration signal added to û_e: a(t) ⊙ Σ_k sin(ω_k t + k·j)/3, a(t) = a0 e^{−t/τ}.

        Frequencies ω_k = (1.3, 3.1, 7.3) rad/s with per-channel phase shifts;
        |v_j| ≤ a0_j. Zero when the critic is disabled. ``amplitude`` (4,
        e.g. symbolic) replaces the scenario's a0.
        """
        cs = self.scenario.critic
        if not cs.enabled:
            return ca.SX.zeros(4)
        amp = np.asarray(cs.probing_amplitude) if amplitude is None else amplitude
        decay = ca.exp(-t / cs.probing_decay)
        chans = []
        for j in range(4):
            s = sum(ca.sin(w * t + 0.9 * (j + 1) * k) for k, w in enumerate((1.3, 3.1, 7.3)))
            chans.append(amp[j] * decay * s / 3.0)
        return ca.vertcat(*chans)

    def loop_expressions(
        self,
        x: ca.SX,
        xc: ca.SX,
        Gamma: ca.SX,
        t: ca.SX,
        xi: ca.SX,
        *,
        critic: bool | None = None,
        controller: Any = None,
        probing_amplitude: ca.SX | None = None,
        probing_time: ca.SX | None = None,
    ) -> dict[str, ca.SX]:
        """Controller-side signals for true state ``x``, noise ``xi``, weights ``Gamma`` at ``t``.

        Returns a dict with ``e``, ``V_d``, ``u_d``, ``u_e`` (û_e + probing, or
        0), ``U``, ``Gamma_dot``, ``H_hat``, ``W_hat``, ``sigma``, ``r``,
        ``delta1``, ``e_psi``, ``xc_dot``. For generated code with runtime
        parameters, ``controller`` (an object with ``expressions(x, xc, t)``,
        e.g. :class:`~symheli.tracking.ParametricLaw`), ``probing_amplitude``
        and ``probing_time`` (the probing signal's own clock) replace the
        scenario's law, a0 and ``t``.
        """
        use_critic = self.scenario.critic.enabled if critic is None else critic
        xm = x + xi
        ctl = (self.controller if controller is None else controller).expressions(xm, xc, t)
        V_d = ctl["V_d"]
        e = xm[6:12] - V_d
        p = ca.vertcat(xm[0:6], V_d)
        terms = self.critic.expressions(e, Gamma, p)
        if use_critic:
            u_e = terms.u_hat + self.probing_expr(t if probing_time is None else probing_time, probing_amplitude)
            Gamma_dot = terms.Gamma_dot
        else:
            u_e = ca.SX.zeros(4)
            Gamma_dot = ca.SX.zeros(self.L)
        Q = self.error_system.Q
        Qe = ca.substitute(Q, self.error_system.x, e)
        r = Qe + u_e.T @ ca.DM(self.error_system.R) @ u_e
        return {
            "e": e,
            "V_d": V_d,
            "u_d": ctl["u_d"],
            "u_e": u_e,
            "U": ctl["u_d"] + u_e,
            "Gamma_dot": Gamma_dot,
            "H_hat": terms.H_hat,
            "W_hat": terms.W_hat,
            "sigma": terms.sigma,
            "r": r,
            "delta1": ctl["delta1"],
            "e_psi": ctl["e_psi"],
            "xc_dot": ctl["xc_dot"],
        }

    def _build(self) -> dict[str, ca.Function]:
        L = self.L
        s = ca.SX.sym("s", 12 + 2 + L + 1)
        t = ca.SX.sym("t")
        w = ca.SX.sym("w", 18)
        x, xc, Gamma = s[0:12], s[12:14], s[14 : 14 + L]
        tau_d, xi = w[0:6], w[6:18]
        ex = self.loop_expressions(x, xc, Gamma, t, xi)
        xdot = self.model.rhs_expr(x, ex["U"], tau_d)
        sdot = ca.vertcat(xdot, ex["xc_dot"], ex["Gamma_dot"], ex["r"])
        # common-subexpression elimination (ca.cse) merges the repeated trigonometry of R(Θ), T(Θ)
        # and the controller's derivatives: same arithmetic, ~13–30 % fewer instructions
        fns = {
            "closed_loop_rhs": ca.Function("closed_loop_rhs", [s, t, w], [ca.cse(sdot)], ["s", "t", "w"], ["sdot"]),
            "closed_loop_outputs": ca.Function(
                "closed_loop_outputs",
                [s, t, w],
                ca.cse([ex[k] for k in OUTPUT_NAMES]),
                ["s", "t", "w"],
                list(OUTPUT_NAMES),
            ),
        }
        # the reference-OCP system: plant + controllers, u_e free, noise-free
        xa = ca.SX.sym("xa", 14)
        u_e = ca.SX.sym("u_e", 4)
        ctl = self.controller.expressions(xa[0:12], xa[12:14], t)
        e = xa[6:12] - ctl["V_d"]
        xa_dot = ca.vertcat(self.model.rhs_expr(xa[0:12], ctl["u_d"] + u_e, None), ctl["xc_dot"])
        Qe = ca.substitute(self.error_system.Q, self.error_system.x, e)
        r = Qe + u_e.T @ ca.DM(self.error_system.R) @ u_e
        fns["tracking_rhs"] = ca.Function(
            "tracking_rhs", [xa, u_e, t], [ca.cse(xa_dot)], ["xa", "u_e", "t"], ["xa_dot"]
        )
        fns["tracking_cost"] = ca.Function("tracking_cost", [xa, u_e, t], [ca.cse(r)], ["xa", "u_e", "t"], ["r"])
        fns["tracking_error"] = ca.Function("tracking_error", [xa, t], [ca.cse(e)], ["xa", "t"], ["e"])
        fns["probing"] = ca.Function("probing", [t], [self.probing_expr(t)], ["t"], ["v"])
        return fns

    # ----------------------------------------------------------------- numeric
    def initial_state(self) -> np.ndarray:
        """s(0) = (x_ref(0) + offset, ζ(0) = m‖ḡe3 − ρ̈_d(0)‖, ζ̇ = 0, Γ̂(0), J = 0)."""
        x0 = self.controller.state_on_reference(0.0) + np.asarray(self.scenario.initial_offset)
        xc0 = self.controller.initial_extension(0.0)
        G0 = np.full(self.L, self.scenario.critic.weights0)
        return np.concatenate([x0, xc0, G0, [0.0]])

    def held_inputs(self, n_steps: int, t0: float = 0.0, seed: int | None = None) -> np.ndarray:
        """Seeded disturbance τ_d and sensor noise ξ for each step, shape (n_steps, 18).

        τ_d is a sum of 4 sinusoids per group (force, torque) with random unit
        directions, frequencies in [0.2, 2] rad/s·2π/… and phases, scaled so
        that its norm never exceeds the bound; it is sampled at mid-step. ξ is
        uniform in [−b, b] per component, independent per step.
        """
        ds = self.scenario.disturbance
        dt = self.scenario.dt
        rng = np.random.default_rng(self.scenario.seed if seed is None else seed)
        tm = t0 + dt * (np.arange(n_steps) + 0.5)
        out = np.zeros((n_steps, 18))
        for g, bound in enumerate((ds.force_bound, ds.torque_bound)):
            dirs = rng.normal(size=(4, 3))
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
            freqs = rng.uniform(0.2, 2.0, size=4) * 2 * math.pi / 2.0
            phases = rng.uniform(0, 2 * math.pi, size=4)
            sig = np.sin(np.outer(tm, freqs) + phases) @ dirs / 4.0
            out[:, 3 * g : 3 * g + 3] = bound * sig
        b = ds.noise_bounds
        out[:, 6:18] = rng.uniform(-1.0, 1.0, size=(n_steps, 12)) * b
        return out
