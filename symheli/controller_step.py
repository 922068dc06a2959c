"""The controller as a sampled-data system: one control tick, one plant step.

On an embedded target the controller of Fig. 2 runs at a fixed rate. At each
tick k (time t_k = t0 + k·dt) it reads the measured state x_m = x(t_k) + ξ_k
and

1. computes the control U_k = u_d + û_e (+ the probing signal, if the
   scenario's critic is enabled) from (x_m, t_k, xc_k, Γ̂_k) — the same laws as
   the continuous loop of :mod:`symheli.closed_loop` (feedforward (29), critic
   control (22));
2. advances its own state — the thrust dynamic extension xc = (ζ, ζ̇) and the
   critic weights Γ̂ (tuning law (24)) — by one classical RK4 step of length dt
   of ẋc = xc_dot(x_m, xc, t), Γ̂̇ = Γ̂̇(x_m, xc, Γ̂, t), **with the
   measurement x_m held** over the tick (time advances inside the step).

U_k is applied to the plant by a zero-order hold over [t_k, t_k + dt]. The
plant one-step is RK4 of ``heli_rhs`` with U_k and the disturbance τ_d held.

For generated code, :func:`controller_tick_function` builds the same tick
with the runtime parameters q (gains, reference parameters, probing
amplitudes; layout :class:`RuntimeParameters`) and two clocks (the reference
clock, which the C wrapper keeps wrapped to one reference period, and the
probing clock) as symbolic inputs; at the scenario's q and equal clocks it is
``controller_step``.

This is a different (sampled-data) system from the continuous closed loop
integrated by :func:`symheli.simulation.simulate`, where the controller sees
the RK4 stage states of the plant; the two agree to O(dt) (see
docs/codegen.md). The Functions built here, ``controller_step`` and
``plant_step``, are the ones that :mod:`symheli.codegen` turns into C, and
:func:`simulate_sampled` is their Python reference: the sampled loop with the
time loop in CasADi (``mapaccum`` through
:class:`~symheli.integrators.FixedStepSimulator`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import casadi as ca
import numpy as np

from . import _validation as v
from .closed_loop import ClosedLoop
from .errors import ParameterError
from .integrators import Backend, FixedStepSimulator
from .model import HelicopterModel
from .reference import ParametricReference, parametric_reference
from .scenario import Scenario, load_scenario
from .simulation import pitch_singularity_stop
from .tracking import GAIN_NAMES, GAIN_UNITS

#: Radius R of the ball {‖Γ̂‖ ≤ R} the sampled-data controller keeps the critic weights in (parameter
#: projection, docs/deviations.md "Critic weights projected onto a ball"). The shipped scenarios' nominal
#: flights stay below 26 (helix_augmented, L = 105; the paper basis below 0.15), so the projection is inactive
#: in nominal flight and changes no number there (tested); it bounds what any accepted input can do.
WEIGHT_BOUND = 1000.0

#: The probing signal's clock stops at t = PROBING_END_DECAYS · τ (τ the probing
#: decay time): a0 e^{-110} is below the smallest float and ~1e-48 a0 in double.
PROBING_END_DECAYS = 110.0

__all__ = [
    "PROBING_END_DECAYS",
    "WEIGHT_BOUND",
    "RuntimeParameters",
    "SampledDataLoop",
    "SampledResult",
    "controller_step_function",
    "controller_tick_function",
    "plant_step_function",
    "project_weights",
    "runtime_parameters",
    "simulate_sampled",
]


def project_weights(G: ca.SX, bound: float | None) -> ca.SX:
    """Euclidean projection of Γ̂ onto the ball {‖Γ̂‖ ≤ bound}: Γ̂ · min(1, bound/‖Γ̂‖).

    The discrete-time parameter projection of adaptive control (Goodwin & Sin, *Adaptive Filtering,
    Prediction and Control*, 1984, §3.3; Ioannou & Sun, *Robust Adaptive Control*, 1996, §4.11.3): the
    update is computed as before and, if it leaves the ball, mapped to the nearest point of the ball.
    Inside the ball the factor is exactly 1, so Γ̂ · 1 = Γ̂ bit for bit. ``bound=None``: no projection.
    """
    if bound is None:
        return G
    b = v.positive("weight_bound", bound)
    n2 = ca.dot(G, G)
    return G * ca.if_else(n2 > b * b, b / ca.sqrt(n2), 1.0)


def _tick(
    closed_loop: ClosedLoop, h: float, rate: Callable[[ca.SX, ca.SX, float], tuple[ca.SX, ca.SX]],
    xc: ca.SX, G: ca.SX, clock: ca.SX, bound: float | None = WEIGHT_BOUND,
) -> tuple[ca.SX, ca.SX]:
    """(xc_next, Γ̂_next) of one tick: RK4 of (ẋc, Γ̂̇) with ``rate(xc, Γ̂, s)`` at the stage offsets s,
    Γ̂_next projected onto the ball of radius ``bound`` (:func:`project_weights`).

    A sampled critic (``critic.weight_update = "sampled"``, as :meth:`ClosedLoop._sampled_step`) holds
    Γ̂ over the tick and advances it on the ticks k = round(clock/h) ≡ 0 (mod N), N = ``update_period``,
    by the Euler step N·h·Γ̂̇ at the start of the tick (the generated C counts k on its reference clock,
    which restarts at each wrap of a periodic reference).
    """
    cs = closed_loop.scenario.critic
    if cs.weight_update == "sampled":
        a1, b1 = rate(xc, G, 0.0)
        a2, _ = rate(xc + h / 2 * a1, G, h / 2)
        a3, _ = rate(xc + h / 2 * a2, G, h / 2)
        a4, _ = rate(xc + h * a3, G, h)
        per = cs.update_period
        due = ca.fmod(ca.floor(clock / h + 0.5), per) == 0
        G_next = ca.if_else(due, G + per * h * b1, G) if per > 1 else G + h * b1
    else:
        a1, b1 = rate(xc, G, 0.0)
        a2, b2 = rate(xc + h / 2 * a1, G + h / 2 * b1, h / 2)
        a3, b3 = rate(xc + h / 2 * a2, G + h / 2 * b2, h / 2)
        a4, b4 = rate(xc + h * a3, G + h * b3, h)
        G_next = G + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
    return xc + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4), project_weights(G_next, bound)


def controller_step_function(
    closed_loop: ClosedLoop, dt: float, *, name: str = "controller_step", weight_bound: float | None = WEIGHT_BOUND
) -> ca.Function:
    """One tick of the sampled-data controller as an SX Function.

    ``controller_step(x_m[12], t, xc[2], Gamma[L]) -> (U[4], xc_next[2], Gamma_next[L])``

    ``U = u_d + û_e`` (+ probing when the critic is enabled) evaluated at the
    start of the tick; ``(xc_next, Gamma_next)`` is one RK4 step of length
    ``dt`` of the controller's internal dynamics with ``x_m`` held. With a sampled
    critic (``critic.weight_update = "sampled"``) Γ̂ is held over the tick and
    advanced as in the simulation: on the ticks k ≡ 0 (mod ``update_period``), by
    the Euler step update_period·dt·Γ̂̇ at the start of the tick. Γ̂_next is projected onto the ball
    ‖Γ̂‖ ≤ ``weight_bound`` (:func:`project_weights`; inactive in the shipped scenarios' nominal flights).

    Parameters
    ----------
    closed_loop : ClosedLoop
        The scenario's symbolic closed loop (laws, critic, gains).
    dt : float
        Tick length [s], > 0.
    name : str
        Function name (the C symbol).
    weight_bound : float or None
        Radius of the weights' ball (default :data:`WEIGHT_BOUND`); None: no projection.
    """
    h = v.positive("dt", dt)
    L = closed_loop.L
    x_m = ca.SX.sym("x_m", 12)
    t = ca.SX.sym("t")
    xc = ca.SX.sym("xc", 2)
    G = ca.SX.sym("Gamma", L)
    zero = ca.SX.zeros(12)

    def signals(xc_: ca.SX, G_: ca.SX, t_: ca.SX) -> dict[str, ca.SX]:
        return closed_loop.loop_expressions(x_m, xc_, G_, t_, zero)

    def rate(xc_: ca.SX, G_: ca.SX, t_: ca.SX) -> tuple[ca.SX, ca.SX]:
        ex = signals(xc_, G_, t_)
        return ex["xc_dot"], ex["Gamma_dot"]

    U = signals(xc, G, t)["U"]
    xc_next, G_next = _tick(closed_loop, h, lambda xc_, G_, s: rate(xc_, G_, t + s), xc, G, t, weight_bound)
    return ca.Function(
        name,
        [x_m, t, xc, G],
        ca.cse([U, xc_next, G_next]),
        ["x_m", "t", "xc", "Gamma"],
        ["U", "xc_next", "Gamma_next"],
    )


@dataclass(frozen=True)
class RuntimeParameters:
    """Layout of the runtime parameter vector q of the generated controller.

    q = (gains of :data:`~symheli.tracking.GAIN_NAMES`, the reference
    parameters of the scenario's reference kind, the 4 probing amplitudes a0).

    Attributes
    ----------
    names, units, groups : tuple of str
        Per element: name, unit, group (``gain``, ``reference``, ``probing``).
    defaults : ndarray
        The scenario's values (generating with them reproduces the scenario).
    reference : ParametricReference
        The symbolic reference (period and climb-rate parameter names).
    """

    names: tuple[str, ...]
    units: tuple[str, ...]
    groups: tuple[str, ...]
    defaults: np.ndarray
    reference: ParametricReference = field(repr=False, compare=False)
    fixed: tuple[str, ...] = ()
    """Names that must keep their default: the augmented critic's model (f_z, J1, the
    projection) is built from the scenario's gains and reference, so for that formulation they
    are compile-time constants (the generated ``NAME_step`` answers ``ERR_PARAM`` if they change:
    their valid range is [default, default])."""

    @property
    def size(self) -> int:
        """Number of parameters."""
        return len(self.names)

    def index(self, name: str) -> int:
        """Position of parameter ``name`` in q."""
        if name not in self.names:
            raise ParameterError(f"no runtime parameter named {name!r}; available: {list(self.names)}")
        return self.names.index(name)

    def scenario_with(self, scenario: Scenario, q: np.ndarray) -> Scenario:
        """``scenario`` with the values of ``q`` (what regenerating with those values means).

        Raises
        ------
        ParameterError
            If ``q`` has the wrong size or the values are invalid for the scenario.
        """
        import dataclasses

        from .scenario import ReferenceSpec

        q = v.vector("q", q, self.size)
        val = dict(zip(self.names, (float(x) for x in q), strict=True))
        gains = dataclasses.replace(
            scenario.gains,
            position_poles=(val["pole1"], val["pole2"], val["pole3"]),
            kinematic=val["k_v"],
            attitude_rate=val["k_z"],
            heading=val["k_psi"],
            yaw_rate=val["k_r"],
        )
        opts = dict(scenario.reference.options)
        for name in self.reference.names:
            for prefix, key in (("center_", "center"), ("position_", "position")):
                if name.startswith(prefix):
                    vec = list(opts.get(key, self.reference.defaults[[self.reference.names.index(f"{prefix}{c}")
                                                                     for c in "xyz"]]))  # fmt: skip
                    vec["xyz".index(name[-1])] = val[name]
                    opts[key] = vec
                    break
            else:
                opts[name] = val[name]
        critic = dataclasses.replace(
            scenario.critic, probing_amplitude=tuple(val[n] for n in self.names[-4:])
        )
        return scenario.replace(gains=gains, reference=ReferenceSpec(scenario.reference.kind, opts), critic=critic)

    def layout(self) -> list[dict]:
        """JSON rows ``{index, name, unit, group, default}``."""
        return [
            {"index": i, "name": n, "unit": u, "group": g, "default": float(d), "fixed": n in self.fixed}
            for i, (n, u, g, d) in enumerate(zip(self.names, self.units, self.groups, self.defaults, strict=True))
        ]


def runtime_parameters(closed_loop: ClosedLoop) -> RuntimeParameters:
    """The runtime parameter layout and defaults of a scenario's closed loop."""
    import dataclasses

    ref = parametric_reference(closed_loop.reference)
    sc = closed_loop.scenario
    probe = ("probe_thrust", "probe_w1", "probe_w2", "probe_w3")
    fixed: tuple[str, ...] = ()
    if closed_loop.error_coordinates is not None:
        # augmented critic: z = Ψ(xa, t) and its model use the scenario's reference at the true
        # time, so the reference clock is not wrapped and gains/reference stay at their defaults
        fixed = (*GAIN_NAMES, *ref.names)
        ref = dataclasses.replace(ref, period=None, climb=None)
    return RuntimeParameters(
        names=(*GAIN_NAMES, *ref.names, *probe),
        units=(*GAIN_UNITS, *ref.units, "N", "N*m", "N*m", "N*m"),
        groups=("gain",) * len(GAIN_NAMES) + ("reference",) * len(ref.names) + ("probing",) * 4,
        defaults=np.concatenate([sc.gains.vector(), ref.defaults, np.asarray(sc.critic.probing_amplitude)]),
        reference=ref,
        fixed=fixed,
    )


def controller_tick_function(
    closed_loop: ClosedLoop,
    dt: float,
    params: RuntimeParameters | None = None,
    *,
    name: str = "controller_tick",
    weight_bound: float | None = None,
) -> ca.Function:
    """One tick of the sampled-data controller with runtime parameters (the generated C's core).

    ``controller_tick(x_m[12], t_ref, t_probe, xc[2], Gamma[L], q[nq])
    -> (U[4], xc_next[2], Gamma_next[L], H_hat, sigma)``

    As :func:`controller_step_function` with two clocks and the parameters as
    inputs: the reference is evaluated at ``t_ref`` (which the C wrapper keeps
    wrapped to one reference period) and the probing signal at ``t_probe``
    (which stops at :data:`PROBING_END_DECAYS` decay times); with
    ``t_ref = t_probe = t`` and ``q`` = the defaults it is ``controller_step``.
    Both clocks advance by dt/2 and dt in the RK4 stages. ``H_hat`` (23) and ``sigma`` (25) are the
    critic's Hamiltonian estimate and switch at the start of the tick (the C API's diagnostics).
    ``Gamma_next`` is not projected by default (``weight_bound=None``): the generated ``NAME_step``
    projects it onto the ball of radius :data:`WEIGHT_BOUND` in C, with the arithmetic of
    :func:`project_weights` (its squared norm doubles there as the finiteness check), so the flown
    controller is :func:`controller_step_function`'s.
    """
    h = v.positive("dt", dt)
    rp = params if params is not None else runtime_parameters(closed_loop)
    L = closed_loop.L
    x_m = ca.SX.sym("x_m", 12)
    t_ref = ca.SX.sym("t_ref")
    t_probe = ca.SX.sym("t_probe")
    xc = ca.SX.sym("xc", 2)
    G = ca.SX.sym("Gamma", L)
    q = ca.SX.sym("q", rp.size)
    ng, nr = len(GAIN_NAMES), len(rp.reference.names)
    q_ref = q[ng : ng + nr]
    law = closed_loop.controller.parametric(q[0:ng], lambda t_: rp.reference(t_, q_ref), q)
    zero = ca.SX.zeros(12)

    def signals(xc_: ca.SX, G_: ca.SX, s: float) -> dict[str, ca.SX]:
        return closed_loop.loop_expressions(
            x_m, xc_, G_, t_ref + s, zero, controller=law, probing_amplitude=q[ng + nr :], probing_time=t_probe + s
        )

    def rate(xc_: ca.SX, G_: ca.SX, s: float) -> tuple[ca.SX, ca.SX]:
        ex = signals(xc_, G_, s)
        return ex["xc_dot"], ex["Gamma_dot"]

    start = signals(xc, G, 0.0)
    xc_next, G_next = _tick(closed_loop, h, rate, xc, G, t_ref, weight_bound)
    return ca.Function(
        name,
        [x_m, t_ref, t_probe, xc, G, q],
        ca.cse([start["U"], xc_next, G_next, start["H_hat"], start["sigma"]]),
        ["x_m", "t_ref", "t_probe", "xc", "Gamma", "q"],
        ["U", "xc_next", "Gamma_next", "H_hat", "sigma"],
    )


def plant_step_function(model: HelicopterModel, dt: float, *, name: str = "plant_step") -> ca.Function:
    """One RK4 step of the plant ``heli_rhs`` with U and τ_d held (zero-order hold).

    ``plant_step(x[12], U[4], tau_d[6]) -> x_next[12]``.
    """
    h = v.positive("dt", dt)
    x = ca.SX.sym("x", 12)
    U = ca.SX.sym("U", 4)
    tau = ca.SX.sym("tau_d", 6)

    def rhs(x_: ca.SX) -> ca.SX:
        return model.rhs_expr(x_, U, tau)

    k1 = rhs(x)
    k2 = rhs(x + h / 2 * k1)
    k3 = rhs(x + h / 2 * k2)
    k4 = rhs(x + h * k3)
    xn = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(name, [x, U, tau], [xn], ["x", "U", "tau_d"], ["x_next"])


@dataclass(frozen=True)
class SampledDataLoop:
    """The sampled-data loop of a scenario: controller tick + plant step.

    Parameters
    ----------
    scenario : Scenario
        The run description; its ``dt`` is the tick length.
    closed_loop : ClosedLoop, optional
        Pre-built symbolic closed loop of the same scenario.
    weight_bound : float or None
        Radius of the critic weights' ball in ``controller_step`` (default :data:`WEIGHT_BOUND`, what the
        generated ``NAME_step`` flies); None: no projection.

    Attributes
    ----------
    functions : dict of casadi.Function
        ``controller_step`` and ``plant_step`` (SX, see the module docstring),
        and ``sampled_step(z, t, w) -> z_next`` (MX, calling the two), with
        z = (x, xc, Γ̂) and w = (τ_d, ξ) the per-step held disturbance and
        sensor noise of :meth:`ClosedLoop.held_inputs`.
    """

    scenario: Scenario
    closed_loop: ClosedLoop | None = None
    weight_bound: float | None = WEIGHT_BOUND
    functions: dict[str, ca.Function] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, Scenario):
            raise ParameterError(f"scenario must be a Scenario; got {type(self.scenario).__name__}")
        if self.scenario.robust is not None:
            raise ParameterError("the generated controller does not carry the [robust] extensions (integral "
                                 "action) yet; remove the scenario's [robust] table to generate C")
        cl = self.closed_loop if self.closed_loop is not None else ClosedLoop(self.scenario)
        object.__setattr__(self, "closed_loop", cl)
        dt = self.scenario.dt
        ctrl = controller_step_function(cl, dt, weight_bound=self.weight_bound)
        plant = plant_step_function(cl.model, dt)
        L = cl.L
        z = ca.MX.sym("z", 14 + L)
        t = ca.MX.sym("t")
        w = ca.MX.sym("w", 18)
        x, xc, G = z[0:12], z[12:14], z[14 : 14 + L]
        U, xc_n, G_n = ctrl(x + w[6:18], t, xc, G)
        x_n = plant(x, U, w[0:6])
        step = ca.Function("sampled_step", [z, t, w], [ca.vertcat(x_n, xc_n, G_n)], ["z", "t", "w"], ["z_next"])
        object.__setattr__(self, "functions", {"controller_step": ctrl, "plant_step": plant, "sampled_step": step})

    @property
    def L(self) -> int:
        """Number of critic weights."""
        return self.closed_loop.L  # type: ignore[union-attr]

    @cached_property
    def parameters(self) -> RuntimeParameters:
        """Layout and defaults of the runtime parameters of :attr:`controller_tick`."""
        return runtime_parameters(self.closed_loop)  # type: ignore[arg-type]

    @cached_property
    def controller_tick(self) -> ca.Function:
        """``controller_tick`` (:func:`controller_tick_function`), built on first use."""
        return controller_tick_function(self.closed_loop, self.scenario.dt, self.parameters)  # type: ignore[arg-type]

    @property
    def probing_end_ticks(self) -> int:
        """Tick at which the probing clock of the C wrapper stops (:data:`PROBING_END_DECAYS`)."""
        return math.ceil(PROBING_END_DECAYS * self.scenario.critic.probing_decay / self.scenario.dt)

    def initial_state(self) -> np.ndarray:
        """z(0) = (x(0), xc(0), Γ̂(0)) of the scenario (as :meth:`ClosedLoop.initial_state`)."""
        return self.closed_loop.initial_state()[: 14 + self.L]  # type: ignore[union-attr]


@dataclass
class SampledResult:
    """Trajectory of the sampled-data loop (row k is tick k, t_k = k·dt).

    Attributes
    ----------
    t : ndarray (N+1,)
    x : ndarray (N+1, 12)
        Plant state at the ticks.
    xc : ndarray (N+1, 2)
        Controller thrust extension (ζ, ζ̇).
    weights : ndarray (N+1, L)
        Critic weights Γ̂.
    U : ndarray (N+1, 4)
        Control computed at each tick (applied over [t_k, t_k + dt]; the last
        row is computed but not applied).
    success, status, message
        Outcome (see :class:`~symheli.integrators.FixedStepResult`).
    """

    t: np.ndarray
    x: np.ndarray
    xc: np.ndarray
    weights: np.ndarray
    U: np.ndarray
    success: bool
    status: str
    message: str

    def save_csv(self, path: str | Path) -> Path:
        """Write t, x, U as CSV with the columns of ``example_main`` (``%.17g``)."""
        from .io import write_text

        cols = ["t", *[f"x{i}" for i in range(12)], *[f"U{i}" for i in range(4)]]
        data = np.column_stack([self.t, self.x, self.U])
        lines = [",".join(cols)] + [",".join(f"{val:.17g}" for val in row) for row in data]
        return write_text(path, "\n".join(lines) + "\n")


def simulate_sampled(
    scenario: Scenario | str | Path | None = None,
    duration: float | None = None,
    *,
    disturbances: bool = True,
    backend: Backend = "auto",
    chunk: int = 5000,
    loop: SampledDataLoop | None = None,
) -> SampledResult:
    """Fly the sampled-data loop (``controller_step`` + ``plant_step``) in CasADi.

    The Python reference of the generated C ``example_main``: the same two
    Functions, called once per tick, with the time loop in a ``mapaccum``
    (compiled C or the SX virtual machine, see
    :class:`~symheli.integrators.FixedStepSimulator`), never a Python loop.

    Parameters
    ----------
    scenario : Scenario, str or Path, optional
        Scenario, shipped scenario name or TOML path (default ``"helix"``).
    duration : float, optional
        Simulated time [s]; default the scenario's. Rounded to whole ticks.
    disturbances : bool
        Apply the scenario's seeded τ_d and sensor noise ξ (held per tick);
        False flies with none (as ``example_main`` does).
    backend : {"auto", "compiled", "vm"}
        Time-loop backend.
    chunk : int
        Ticks per ``mapaccum`` call.
    loop : SampledDataLoop, optional
        Pre-built loop of the same scenario.

    Returns
    -------
    SampledResult
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    lp = loop if loop is not None else SampledDataLoop(scenario)
    T = scenario.duration if duration is None else v.positive("duration", duration)
    dt = scenario.dt
    n = round(T / dt)
    if n < 1:
        raise ParameterError(f"duration must be at least one tick (dt={dt:g}); got {T!r}")
    cl = lp.closed_loop
    w = cl.held_inputs(n) if disturbances else np.zeros((n, 18))  # type: ignore[union-attr]
    sim = FixedStepSimulator(lp.functions["sampled_step"], dt, chunk=chunk, backend=backend)
    res = sim.run(lp.initial_state(), 0.0, n, w, stop=pitch_singularity_stop(scenario.singularity_margin))
    L = lp.L
    N = len(res.t)
    xs, xcs, Gs = res.x[:, 0:12], res.x[:, 12:14], res.x[:, 14 : 14 + L]
    xi = np.vstack([w[:, 6:18], w[-1:, 6:18]])[:N]
    U = lp.functions["controller_step"].map(N)((xs + xi).T, res.t[None, :], xcs.T, Gs.T)[0]
    return SampledResult(
        t=res.t,
        x=xs,
        xc=xcs,
        weights=Gs,
        U=np.array(U).T,
        success=res.success,
        status=res.status,
        message=res.message,
    )
