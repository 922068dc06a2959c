"""The single online approximator (SOLA) adaptive critic, eqs. (18)–(28).

Nodland, Zargarzadeh & Jagannathan approximate the value function of the
infinite-horizon cost (11) of a control-affine system ẋ = f(x) + g(x) u with a
single linear-in-the-weights approximator and tune the weights online:

- (18)/(21)  Ŵ(x) = Γ̂ᵀ Φ(x), with ∇Φ the exact L×n Jacobian of Φ (19);
- (22)       û = −R⁻¹ gᵀ ∇Φᵀ Γ̂ / 2;
- (23)       Ĥ = Q + Γ̂ᵀ ∇Φ f − Γ̂ᵀ ∇Φ C ∇Φᵀ Γ̂ / 4, with C = g R⁻¹ gᵀ;
- (24)       Γ̂̇ = −α1 β̂ / (β̂ᵀβ̂ + 1)² · Ĥ + Σ(x, û) · α2/2 · ∇Φ g R⁻¹ gᵀ J1x,
             with β̂ = ∇Φ f − ∇Φ C ∇Φᵀ Γ̂ / 2 = ∂Ĥ/∂Γ̂;
- (25)       Σ = 0 if J1xᵀ (f − C ∇Φᵀ Γ̂ / 2) < 0, else 1;
- (26)       the first term of (24) is the normalised gradient descent on
             E_HJB = Ĥ² / 2.

Every term is a CasADi SX expression, wrapped in a named ``casadi.Function``
with inputs named ``x``, ``Gamma`` and ``p`` (the system's exogenous
parameter, possibly empty). :meth:`Sola.expressions` returns the same terms
as SX for arbitrary SX arguments, so that a larger closed loop (the
helicopter, with x = e and p = (X, V_d)) can embed the critic.

:meth:`Sola.learn` integrates the plant under û plus a probing signal
together with the tuning law (24) with fixed-step RK4 (the time loop runs in
CasADi or compiled C, see :mod:`symheli.integrators`); a fixed step is used
because Σ (25) is discontinuous. See ``docs/critic.md``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from . import _validation as v
from .basis import paper_basis, polynomial_basis, quadratic_basis, quadratic_weights
from .errors import ParameterError, ShapeError
from .integrators import FixedStepSimulator, rk4_step
from .limits import MAX_STEPS
from .system import ControlAffine
from .taylor_projection import monomials, taylor_model, taylor_projection

__all__ = [
    "DEFAULT_ALPHA1",
    "DEFAULT_ALPHA2",
    "DEFAULT_DT",
    "LearnResult",
    "SinusoidalProbing",
    "Sola",
    "SolaGains",
    "SolaTerms",
]

#: Default gain α1 of the normalised gradient term of (24).
DEFAULT_ALPHA1: float = 100.0
#: Default gain α2 of the stabilising term of (24).
DEFAULT_ALPHA2: float = 1.0
#: Relative size below which entries of the projection's b and Ψ are dropped (see ``projection_points``).
PROJECTION_DROP_TOLERANCE: float = 1e-6
#: Default fixed RK4 step of :meth:`Sola.learn` (seconds).
DEFAULT_DT: float = 0.005

Backend = Literal["auto", "compiled", "vm"]
ProbingArg = Callable[[ca.SX], ca.SX] | Literal["default"] | None | bool


@dataclass(frozen=True)
class SolaGains:
    """Design constants of the tuning law (24) and of the Σ operator (25).

    Parameters
    ----------
    alpha1 : float
        α1 > 0, gain of the normalised gradient descent on E_HJB (26).
    alpha2 : float
        α2 > 0, gain of the stabilising term Σ·α2/2·∇Φ g R⁻¹ gᵀ J1x.
    sigma_smoothing : float or None
        ``None`` (default): Σ is the exact switch (25). A positive ε replaces
        it by the logistic ``1/(1 + exp(−s/ε))`` of s = J1xᵀ(f − C∇ΦᵀΓ̂/2),
        which is smooth and tends to (25) as ε → 0 (an option, not the paper).
    extrapolation_gain : float
        α_c ≥ 0, gain of the Bellman-error-extrapolation (concurrent-learning) term added to
        (24) when extrapolation points are given (an extension beyond the seed; 0 = off).
    """

    alpha1: float = DEFAULT_ALPHA1
    alpha2: float = DEFAULT_ALPHA2
    sigma_smoothing: float | None = None
    extrapolation_gain: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "alpha1", v.positive("alpha1", self.alpha1))
        object.__setattr__(self, "alpha2", v.positive("alpha2", self.alpha2))
        if self.sigma_smoothing is not None:
            object.__setattr__(self, "sigma_smoothing", v.positive("sigma_smoothing", self.sigma_smoothing))
        object.__setattr__(self, "extrapolation_gain", v.nonnegative("extrapolation_gain", self.extrapolation_gain))


@dataclass(frozen=True)
class SolaTerms:
    """SX expressions of the SOLA terms for given SX arguments (x, Γ̂, p).

    Attributes
    ----------
    phi : casadi.SX
        Φ(x), (L, 1), eqs. (18)/(21).
    grad_phi : casadi.SX
        ∇Φ(x) = ∂Φ/∂x, (L, n), eq. (19).
    W_hat : casadi.SX
        Ŵ = Γ̂ᵀ Φ, scalar, eq. (21).
    u_hat : casadi.SX
        û = −R⁻¹ gᵀ ∇Φᵀ Γ̂ / 2, (m, 1), eq. (22).
    H_hat : casadi.SX
        Approximate Hamiltonian Ĥ, scalar, eq. (23).
    beta_hat : casadi.SX
        β̂ = ∇Φ f − ∇Φ C ∇Φᵀ Γ̂ / 2 = ∂Ĥ/∂Γ̂, (L, 1), below eq. (24).
    J1x : casadi.SX
        Gradient of the Lyapunov candidate J1, (n, 1) (Lemma 1).
    Jdot1_hat : casadi.SX
        s = J1xᵀ (f + g û), scalar, the switching function of (25).
    sigma : casadi.SX
        Σ(x, û), scalar, eq. (25) (or its smooth approximation).
    Gamma_dot : casadi.SX
        Tuning law Γ̂̇, (L, 1), eq. (24).
    """

    phi: ca.SX
    grad_phi: ca.SX
    W_hat: ca.SX
    u_hat: ca.SX
    H_hat: ca.SX
    beta_hat: ca.SX
    J1x: ca.SX
    Jdot1_hat: ca.SX
    sigma: ca.SX
    Gamma_dot: ca.SX


_TERM_NAMES: tuple[str, ...] = tuple(SolaTerms.__dataclass_fields__)


@dataclass(frozen=True)
class SinusoidalProbing:
    """Decaying multi-sine probing signal for persistence of excitation.

    Channel j of the m-vector is

        v_j(t) = a · exp(−t/τ) · Σ_k sin(ω_k t + φ_jk) / √K,

    with K frequencies ω_k and phases φ_jk = 2π·frac(0.618·(j+1)·(k+1)), so
    that channels are not in phase. The signal is smooth in t, so RK4 keeps
    its order. It is a callable ``t -> SX (m, 1)`` as :meth:`Sola.learn`
    expects.

    Parameters
    ----------
    m : int
        Number of input channels.
    amplitude : float
        a > 0.
    frequencies : tuple of float
        Angular frequencies ω_k > 0 in rad/s.
    decay_time : float or None
        τ > 0 in seconds; ``None`` means no decay.
    """

    m: int = 1
    amplitude: float = 3.0
    frequencies: tuple[float, ...] = (0.5, 1.1, 2.3, 3.7, 6.1)
    decay_time: float | None = 100.0

    def __post_init__(self) -> None:
        if isinstance(self.m, bool) or not isinstance(self.m, int) or self.m < 1:
            raise ParameterError(f"m must be a positive integer; got {self.m!r}")
        object.__setattr__(self, "amplitude", v.positive("amplitude", self.amplitude))
        freqs = tuple(self.frequencies)
        if not freqs:
            raise ParameterError("frequencies must be a non-empty tuple of positive numbers; got ()")
        object.__setattr__(
            self, "frequencies", tuple(v.positive(f"frequencies[{k}]", w) for k, w in enumerate(freqs))
        )
        if self.decay_time is not None:
            object.__setattr__(self, "decay_time", v.positive("decay_time", self.decay_time))

    def __call__(self, t: ca.SX) -> ca.SX:
        """Probing signal at (symbolic) time ``t``, shape (m, 1)."""
        K = len(self.frequencies)
        env = 1.0 if self.decay_time is None else ca.exp(-t / self.decay_time)
        rows = []
        for j in range(self.m):
            s = 0
            for k, w in enumerate(self.frequencies):
                phase = 2 * math.pi * ((0.618033988749895 * (j + 1) * (k + 1)) % 1.0)
                s = s + ca.sin(w * t + phase)
            rows.append(self.amplitude * env * s / math.sqrt(K))
        return ca.vertcat(*rows)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class LearnResult:
    """Outcome of :meth:`Sola.learn` (arrays are read-only).

    Attributes
    ----------
    success : bool
        True if all steps were taken without a non-finite value or divergence.
    status : str
        ``"ok"``, ``"nonfinite"`` or ``"diverged"``.
    message : str
        Human-readable description.
    t : ndarray, shape (N+1,)
        Times.
    x : ndarray, shape (N+1, n)
        Plant states.
    weights : ndarray, shape (N+1, L)
        Critic weights Γ̂(t).
    u_hat : ndarray, shape (N+1, m)
        Critic control û (22) along the run (without probing).
    probing : ndarray, shape (N+1, m)
        Probing signal; the applied input is ``u_hat + probing``.
    H_hat : ndarray, shape (N+1,)
        Approximate Hamiltonian (23) along the run.
    sigma : ndarray, shape (N+1,)
        Σ (25) along the run.
    cost : ndarray, shape (N+1,)
        Accumulated cost ∫₀ᵗ Q(x) + uᵀ R u dτ of the applied input u.
    dt : float
        Step size.
    """

    success: bool
    status: str
    message: str
    t: np.ndarray
    x: np.ndarray
    weights: np.ndarray
    u_hat: np.ndarray
    probing: np.ndarray
    H_hat: np.ndarray
    sigma: np.ndarray
    cost: np.ndarray
    dt: float

    @property
    def final_weights(self) -> np.ndarray:
        """Γ̂ at the last stored time."""
        return self.weights[-1]


class Sola:
    """SOLA adaptive critic of a control-affine system, eqs. (18)–(26).

    Parameters
    ----------
    system : ControlAffine
        ẋ = f(x, p) + g(x, p) u with running cost Q(x, p) + uᵀ R u (11).
    basis : casadi.SX or callable, optional
        Basis Φ(x) (18): an SX column expression of ``system.x`` only, or a
        callable ``x -> SX`` (called with ``system.x``). Every entry must
        depend on x, Φ(0) = 0 must hold and the entries must be linearly
        independent (checked numerically). Default :func:`~symheli.basis.paper_basis`.
    alpha1, alpha2 : float
        Gains of the tuning law (24), both > 0 (defaults
        :data:`DEFAULT_ALPHA1`, :data:`DEFAULT_ALPHA2`).
    J1 : casadi.SX, optional
        Lyapunov candidate J1(x) of Lemma 1, a scalar SX expression of
        ``system.x`` with ∇J1(0) = 0. Default ½ xᵀx (so J1x = x), DESIGN item 7.
    sigma_smoothing : float, optional
        Width ε of a logistic approximation of Σ; default ``None`` (exact (25)).
    extrapolation_points : casadi.SX or array_like, optional
        Bellman-error extrapolation (concurrent learning; Kamalapurkar, Walters & Dixon,
        Automatica 2016), an extension beyond the seed: an (n, N) matrix of states x_i —
        constants, or SX expressions of ``system.p`` only (points that move with a time
        parameter) — at which the Hamiltonian is evaluated *off* the flown trajectory. The
        tuning law becomes (24) − α_c/N · Σ_i β̂_i Ĥ_i / (β̂_iᵀβ̂_i + 1)², with Ĥ_i, β̂_i the
        terms (23), (24) at x_i. Default ``None``: the printed law (24).
    extrapolation_gain : float
        α_c > 0 when points are given (default 0: the term is off).
    projection_points : array_like, optional
        Projected value iteration (a least-squares critic update on the same basis, an
        extension beyond the seed; continuous-time value iteration after Bian & Jiang,
        Automatica 2016): an (n, N) array of fixed states z_i. The tuning law becomes
        (24) + α_p · Π Ĥ, where Π Ĥ = G⁻¹ (1/N) Σ_i Φ(z_i) Ĥ(z_i) is the least-squares projection
        of the Hamiltonian (23) onto the basis over the points (G = (1/N) Σ Φ(z_i)Φ(z_i)ᵀ).
        Because Ŵ grows by the projected Ĥ, the flow is the Riccati differential equation
        Ṗ = AᵀP + PA + Q − P g R⁻¹ gᵀ P for a linear-quadratic problem, which converges from
        P = 0 to the stabilising solution. Requires the quadratic basis, a constant g and a
        system that does not depend on p (or on which p is fixed, ``projection_parameter``):
        then Π Ĥ = b + Ψ Γ̂ − w(P̂ C P̂) exactly, with b, Ψ computed once from the exact f and Q
        at the points, P̂ the matrix of Γ̂ and w(·) its weights.
    projection_coordinates : casadi.SX, optional
        The Taylor-coefficient form of the projection (:mod:`symheli.taylor_projection`, an
        extension beyond the seed): coordinates y = Y(x), an (n, 1) SX expression of x with
        Y(0) = 0 and ∂Y/∂x(0) invertible, for a basis of *all* monomials of degree 2 … d in y
        (``polynomial_basis(Y, d, 2)``, d = 2, 3 or 4; checked). The tuning law becomes
        (24) + α_p · Π_T Ĥ, Π_T Ĥ the Taylor coefficients of degree 2 … d in y of the Hamiltonian
        (23): the limit of the point projection as its box shrinks to the origin, with no points
        and no requirement on g. Its flow is the Taylor (Al'brekht) hierarchy of the HJB equation:
        the Riccati differential equation in the degree-2 block, linear equations in the higher
        ones. Exclusive with ``projection_points``.
    projection_gain : float
        α_p > 0 when projection points or coordinates are given (default 0: off).
    projection_parameter : array_like, optional
        The p at which f, Q are evaluated for the projection (default zeros); the caller
        asserts the system does not depend on p there (e.g. a reference stationary in the
        heading frame).
    name : str, optional
        Prefix of the Function names (C symbols); default ``"<system.name>_sola"``.

    Attributes
    ----------
    phi, grad_phi, W_hat, H_hat, beta_hat, u_hat, sigma, Gamma_dot : casadi.Function
        Named Functions of the terms (see :class:`SolaTerms`); ``phi`` and
        ``grad_phi`` take ``x``; ``W_hat`` takes ``(x, Gamma)``; the others
        take ``(x, Gamma, p)``. Each has one output named like the attribute.
    projection : casadi.Function or None
        ``Gamma -> Pi_H``: the projection term (point or Taylor-coefficient form) without its
        gain, when one is configured; its zeros are the fixed points of the projected learning.
    projection_degree : int
        d of the Taylor-coefficient projection's basis (0 when it is not used).
    closed_loop : casadi.Function
        ``(x, Gamma, p, v) -> (xdot, Gamma_dot, r)``: the plant under
        u = û + v, the tuning law, and the running cost r = Q + uᵀRu.
    terms : casadi.Function
        ``(x, Gamma, p) ->`` all fields of :class:`SolaTerms`.
    gains : SolaGains
    L, n, m, np : int
        Number of basis functions, states, inputs, parameters.

    Raises
    ------
    TypeError
        If ``system`` is not a :class:`~symheli.system.ControlAffine`.
    ShapeError
        If the basis or J1 has the wrong shape or depends on foreign symbols.
    ParameterError
        If a gain is not positive, Φ(0) ≠ 0, ∇J1(0) ≠ 0 or the basis is
        linearly dependent.
    """

    def __init__(
        self,
        system: ControlAffine,
        basis: ca.SX | Callable[[ca.SX], ca.SX] | None = None,
        alpha1: float = DEFAULT_ALPHA1,
        alpha2: float = DEFAULT_ALPHA2,
        J1: ca.SX | None = None,
        *,
        sigma_smoothing: float | None = None,
        extrapolation_points: ca.SX | np.ndarray | None = None,
        extrapolation_gain: float = 0.0,
        projection_points: np.ndarray | None = None,
        projection_gain: float = 0.0,
        projection_parameter: np.ndarray | None = None,
        projection_coordinates: ca.SX | None = None,
        name: str | None = None,
    ) -> None:
        if not isinstance(system, ControlAffine):
            raise TypeError(f"system must be a ControlAffine; got {type(system).__name__}")
        self.system = system
        self.gains = SolaGains(
            alpha1=alpha1, alpha2=alpha2, sigma_smoothing=sigma_smoothing, extrapolation_gain=extrapolation_gain
        )
        self.name = name if name is not None else f"{system.name}_sola"
        x, p = system.x, system.p
        self.n, self.m, self.np = system.n, system.m, system.np

        phi = _check_basis(basis, x)
        self.L = phi.numel()
        J1x = _check_J1(J1, x)
        points = _check_points(extrapolation_points, system)
        self.n_extrapolation = 0 if points is None else points.shape[1]
        if self.n_extrapolation and self.gains.extrapolation_gain == 0:
            raise ParameterError("extrapolation_gain must be > 0 when extrapolation_points are given; got 0")

        Gamma = ca.SX.sym("Gamma", self.L)
        self._Gamma = Gamma
        t = _terms(system, phi, J1x, Gamma, self.gains, points)
        self.n_projection = 0
        self.projection_degree = 0
        self.projection: ca.Function | None = None
        if projection_points is not None and projection_coordinates is not None:
            raise ParameterError("give projection_points (the point projection) or projection_coordinates "
                                 "(the Taylor-coefficient projection), not both")
        proj = None
        if projection_coordinates is not None:
            proj, self.projection_degree = _taylor_projection_term(
                system, phi, Gamma, projection_coordinates, projection_parameter
            )
        elif projection_points is not None:
            proj = _projection_term(system, phi, Gamma, projection_points, projection_parameter)
            self.n_projection = int(np.asarray(projection_points).shape[1])
        elif projection_gain:
            raise ParameterError(
                "projection_gain is set but neither projection_points nor projection_coordinates are given"
            )
        if proj is not None:
            gp = v.positive("projection_gain", projection_gain)
            t = dataclasses.replace(t, Gamma_dot=t.Gamma_dot + gp * proj)
            self.projection = ca.Function(f"{self.name}_projection", [Gamma], [proj], ["Gamma"], ["Pi_H"])
        self._terms_sx = t
        nm = self.name
        self.phi = ca.Function(f"{nm}_phi", [x], [t.phi], ["x"], ["phi"])
        self.grad_phi = ca.Function(f"{nm}_grad_phi", [x], [t.grad_phi], ["x"], ["grad_phi"])
        self.W_hat = ca.Function(f"{nm}_W_hat", [x, Gamma], [t.W_hat], ["x", "Gamma"], ["W_hat"])
        ins, in_names = [x, Gamma, p], ["x", "Gamma", "p"]
        for label in ("H_hat", "beta_hat", "u_hat", "sigma", "Gamma_dot", "J1x", "Jdot1_hat"):
            setattr(self, label, ca.Function(f"{nm}_{label}", ins, [getattr(t, label)], in_names, [label]))
        self.terms = ca.Function(
            f"{nm}_terms", ins, [getattr(t, k) for k in _TERM_NAMES], in_names, list(_TERM_NAMES)
        )
        vp = ca.SX.sym("v", self.m)
        u = t.u_hat + vp
        xdot = system.f + system.g @ u
        r = system.Q + u.T @ ca.DM(system.R) @ u
        self.closed_loop = ca.Function(
            f"{nm}_closed_loop",
            [x, Gamma, p, vp],
            [xdot, t.Gamma_dot, r],
            ["x", "Gamma", "p", "v"],
            ["xdot", "Gamma_dot", "r"],
        )
        self._sim_cache: dict[tuple, tuple[object, FixedStepSimulator, Callable[[int], ca.Function]]] = {}

    # ------------------------------------------------------------------ symbolic
    def expressions(self, x: ca.SX, Gamma: ca.SX, p: ca.SX | None = None) -> SolaTerms:
        """All SOLA terms as SX expressions of the given SX arguments.

        Parameters
        ----------
        x : casadi.SX
            State (the helicopter loop passes the error e), shape (n, 1).
        Gamma : casadi.SX
            Critic weights Γ̂, shape (L, 1).
        p : casadi.SX, optional
            Exogenous parameter, shape (np, 1); may be omitted if np == 0.

        Returns
        -------
        SolaTerms
            Φ, ∇Φ, Ŵ, û, Ĥ, β̂, J1x, J̇1 estimate, Σ and Γ̂̇ (eqs. 18–25).
        """
        if p is None:
            if self.np:
                raise ShapeError(f"p is required: the system has np={self.np} exogenous parameters")
            p = ca.SX(0, 1)
        for label, val, size in (("x", x, self.n), ("Gamma", Gamma, self.L), ("p", p, self.np)):
            shape = getattr(val, "shape", None)
            if shape != (size, 1) and not (size == 0 and shape is not None and 0 in shape):
                raise ShapeError(f"{label} has the wrong shape; expected ({size}, 1), got {shape}")
        out = self.terms(x, Gamma, p)
        return SolaTerms(*out)

    # ------------------------------------------------------------------ learning
    def learn(
        self,
        x0: np.ndarray,
        duration: float,
        dt: float = DEFAULT_DT,
        probing: ProbingArg = "default",
        weights0: np.ndarray | None = None,
        backend: Backend = "auto",
        *,
        p: np.ndarray | None = None,
        chunk: int = 2000,
        divergence_bound: float = 1e6,
    ) -> LearnResult:
        """Learn the critic online: integrate the plant and the tuning law (24).

        The augmented state z = (x, Γ̂, J) obeys

            ẋ = f + g (û + v(t)),   Γ̂̇ = (24),   J̇ = Q + uᵀ R u,  u = û + v(t),

        integrated with fixed-step RK4 (Σ (25) is discontinuous, so adaptive
        steps collapse at the switching surface) in a CasADi ``mapaccum`` loop
        (compiled C when available). û, Ĥ and Σ along the run are evaluated
        with ``Function.map``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Initial plant state.
        duration : float
            Simulated time > 0; must be an integer multiple of ``dt``.
        dt : float
            RK4 step > 0 (default :data:`DEFAULT_DT` = 5 ms).
        probing : "default", callable, None or False
            Probing signal v(t) added to û for persistence of excitation.
            ``"default"``: :class:`SinusoidalProbing` ``(m=system.m)``
            (amplitude 3, five sines, decaying with τ = 100 s). A callable
            ``t -> SX`` of shape (m, 1) depending only on t. ``None``/``False``:
            no probing.
        weights0 : array_like, shape (L,), optional
            Initial weights Γ̂(0); default zeros.
        backend : {"auto", "compiled", "vm"}
            Time-loop backend (see :class:`~symheli.integrators.FixedStepSimulator`).
        p : array_like, shape (np,), optional
            Constant exogenous parameter; required iff the system has one.
        chunk : int
            Steps per compiled loop call (states are checked between chunks).
        divergence_bound : float
            The run stops with status ``"diverged"`` when |x| or |Γ̂| exceeds it.

        Returns
        -------
        LearnResult
        """
        n, L, m = self.n, self.L, self.m
        x0 = v.vector("x0", x0, n)
        duration = v.positive("duration", duration)
        dt = v.positive("dt", dt)
        if dt > duration:
            raise ParameterError(f"dt must not exceed duration; got dt={dt!r} > duration={duration!r}")
        if duration / dt > MAX_STEPS:  # also catches duration/dt = inf (duration = 1e308)
            raise ParameterError(
                f"duration/dt must be <= {MAX_STEPS} steps (the documented limit); got duration={duration!r}, "
                f"dt={dt!r} ({duration / dt:.3g} steps)"
            )
        n_steps = round(duration / dt)
        if abs(n_steps * dt - duration) > 1e-9 * duration:
            raise ParameterError(
                f"duration must be an integer multiple of dt; got duration={duration!r}, dt={dt!r} "
                f"(ratio {duration / dt:.6g})"
            )
        G0 = np.zeros(L) if weights0 is None else v.vector("weights0", weights0, L)
        if self.np:
            if p is None:
                raise ParameterError(
                    f"p is required: the system has np={self.np} exogenous parameters; learn() "
                    "needs them as a constant vector"
                )
            pv = v.vector("p", p, self.np)
        else:
            if p is not None and np.asarray(p).size:
                raise ShapeError(f"p has the wrong length; expected 0, got {np.asarray(p).size}")
            pv = np.zeros(0)
        if backend not in ("auto", "compiled", "vm"):
            raise ParameterError(f"backend must be one of 'auto', 'compiled', 'vm'; got {backend!r}")
        if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
            raise ParameterError(f"chunk must be a positive integer; got {chunk!r}")
        bound = v.positive("divergence_bound", divergence_bound)

        probe_key, probe_fun = self._probing_function(probing)
        sim, diag = self._simulator(dt, probe_key, probe_fun, backend, chunk)

        def stop(_t: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, str, str]:
            big = np.abs(z[:, : n + L]) > bound
            mask = big.any(axis=1)
            msg = ""
            if mask.any():
                i = int(np.argmax(mask))
                msg = f"diverged: |x| or |Gamma| exceeded divergence_bound={bound:g} at t={_t[i]:.6g}"
            return mask, "diverged", msg

        z0 = np.concatenate([x0, G0, [0.0]])
        w = np.broadcast_to(pv, (n_steps, self.np)) if self.np else None
        res = sim.run(z0, 0.0, n_steps, w=w, stop=stop)
        xs, Gs, J = res.x[:, :n], res.x[:, n : n + L], res.x[:, n + L]
        N = res.t.size
        u_hat, H_hat, sig, vv = diag(N)(xs.T, Gs.T, pv[:, None], res.t[None, :])
        return LearnResult(
            success=res.success,
            status=res.status,
            message=res.message,
            t=_readonly(res.t),
            x=_readonly(xs),
            weights=_readonly(Gs),
            u_hat=_readonly(np.array(u_hat).T.reshape(N, m)),
            probing=_readonly(np.array(vv).T.reshape(N, m)),
            H_hat=_readonly(np.array(H_hat).reshape(N)),
            sigma=_readonly(np.array(sig).reshape(N)),
            cost=_readonly(J),
            dt=dt,
        )

    def _probing_function(self, probing: ProbingArg) -> tuple[object, ca.Function]:
        t = ca.SX.sym("t")
        if probing is None or probing is False:
            return ("none",), ca.Function("probing", [t], [ca.SX.zeros(self.m)], ["t"], ["v"])
        if isinstance(probing, str) and probing == "default":
            probing = SinusoidalProbing(m=self.m)
        if probing is True or not callable(probing):
            raise ParameterError(
                f"probing must be 'default', a callable t -> SX of shape ({self.m}, 1), None or False; "
                f"got {probing!r}"
            )
        expr = ca.SX(probing(t))
        if expr.shape != (self.m, 1):
            raise ShapeError(f"probing(t) has the wrong shape; expected ({self.m}, 1), got {expr.shape}")
        foreign = [s.name() for s in ca.symvar(expr) if not ca.is_equal(s, t)]
        if foreign:
            raise ShapeError(f"probing(t) may depend only on t; it depends on {foreign}")
        key = probing if isinstance(probing, SinusoidalProbing) else ("callable", id(probing), probing)
        return key, ca.Function("probing", [t], [expr], ["t"], ["v"])

    def _simulator(
        self, dt: float, probe_key: object, probe_fun: ca.Function, backend: Backend, chunk: int
    ) -> tuple[FixedStepSimulator, Callable[[int], ca.Function]]:
        key = (dt, probe_key, backend, chunk)
        if key not in self._sim_cache:
            n, L = self.n, self.L
            z = ca.SX.sym("z", n + L + 1)
            t = ca.SX.sym("t")
            p = ca.SX.sym("p", self.np)
            xdot, Gdot, r = self.closed_loop(z[:n], z[n : n + L], p, probe_fun(t))
            rhs = ca.Function(
                f"{self.name}_learn_rhs", [z, t, p], [ca.vertcat(xdot, Gdot, r)], ["x", "t", "w"], ["xdot"]
            )
            step = rk4_step(rhs, dt, name=f"{self.name}_learn_step")
            sim = FixedStepSimulator(step, dt, chunk=chunk, backend=backend)
            xs = ca.SX.sym("x", n)
            G = ca.SX.sym("Gamma", L)
            terms = self.expressions(xs, G, p)
            diag = ca.Function(
                f"{self.name}_learn_diagnostics",
                [xs, G, p, t],
                [terms.u_hat, terms.H_hat, terms.sigma, probe_fun(t)],
                ["x", "Gamma", "p", "t"],
                ["u_hat", "H_hat", "sigma", "v"],
            )
            mapped: dict[int, ca.Function] = {}

            def diag_map(N: int, diag: ca.Function = diag, mapped: dict = mapped) -> ca.Function:
                if N not in mapped:
                    mapped.clear()  # keep one mapped size (runs usually repeat the same length)
                    mapped[N] = diag.map(N)
                return mapped[N]

            # the key holds a reference to a user callable so its id stays unique
            self._sim_cache[key] = (probe_key, sim, diag_map)
        _, sim, diag_map = self._sim_cache[key]
        return sim, diag_map

    def __repr__(self) -> str:
        g = self.gains
        return (
            f"Sola(system={self.system.name!r}, L={self.L}, alpha1={g.alpha1:g}, alpha2={g.alpha2:g}, "
            f"sigma_smoothing={g.sigma_smoothing!r}, extrapolation_points={self.n_extrapolation})"
        )


# ---------------------------------------------------------------------- private
def _foreign_symbols(expr: ca.SX, x: ca.SX) -> list[str]:
    xs = [x[i] for i in range(x.numel())]
    return [s.name() for s in ca.symvar(expr) if not any(ca.is_equal(s, xi) for xi in xs)]


def _check_basis(basis: ca.SX | Callable[[ca.SX], ca.SX] | None, x: ca.SX) -> ca.SX:
    if basis is None:
        basis = paper_basis
    if callable(basis) and not isinstance(basis, ca.SX):
        basis = basis(x)
    if isinstance(basis, (ca.MX, ca.DM)) or not isinstance(basis, (ca.SX, np.ndarray, list, float, int)):
        raise ShapeError(f"basis must be an SX column expression of system.x; got {type(basis).__name__}")
    phi = ca.SX(basis)
    if not phi.is_column() or phi.numel() == 0:
        raise ShapeError(f"basis must be a non-empty SX column vector (L, 1); got shape {phi.shape}")
    foreign = _foreign_symbols(phi, x)
    if foreign:
        raise ShapeError(f"basis depends on symbols {foreign} that are not in system.x")
    const = [k for k in range(phi.numel()) if not ca.depends_on(phi[k], x)]
    if const:
        raise ShapeError(
            f"basis entries {const} do not depend on system.x (a basis must be an expression of the "
            "system's state symbol)"
        )
    fun = ca.Function("phi", [x], [phi])
    phi0 = np.array(fun(np.zeros(x.numel()))).reshape(-1)
    bad = np.flatnonzero(~(np.abs(phi0) <= 1e-12))
    if bad.size:
        raise ParameterError(
            f"basis must satisfy Phi(0) = 0 (eq. 18); entries {bad.tolist()} are "
            f"{phi0[bad].tolist()} at x = 0"
        )
    L = phi.numel()
    rng = np.random.default_rng(12345)
    pts = rng.uniform(-2.0, 2.0, size=(x.numel(), max(4 * L, 64)))
    M = np.array(fun.map(pts.shape[1])(pts)).T
    if np.all(np.isfinite(M)):
        norms = np.linalg.norm(M, axis=0)
        # equilibrated columns: basis functions of very different size (cubics of a nonlinear map)
        # are still independent; a column that vanishes at every point stays a rank defect
        s = np.linalg.svd(M / np.where(norms > 0, norms, 1.0), compute_uv=False)
        rank = int(np.sum(s > 1e-10 * s[0]))
        if rank < L:
            raise ParameterError(
                f"basis entries must be linearly independent (eq. 18); numerical rank {rank} < L = {L} "
                "on random sample points in [-2, 2]^n"
            )
    return phi


def _check_J1(J1: ca.SX | None, x: ca.SX) -> ca.SX:
    if J1 is None:
        return ca.SX(x)
    J1 = ca.SX(J1)
    if J1.shape != (1, 1):
        raise ShapeError(f"J1 must be a scalar SX expression of system.x; expected (1, 1), got {J1.shape}")
    foreign = _foreign_symbols(J1, x)
    if foreign:
        raise ShapeError(f"J1 depends on symbols {foreign} that are not in system.x")
    J1x = ca.gradient(J1, x)
    g0 = np.array(ca.Function("J1x", [x], [J1x])(np.zeros(x.numel()))).reshape(-1)
    if not np.all(np.abs(g0) <= 1e-12):
        raise ParameterError(
            f"J1 must have a minimum at x = 0 (Lemma 1), so grad J1(0) = 0; got {g0.tolist()}"
        )
    return J1x


def _check_points(points: ca.SX | np.ndarray | None, system: ControlAffine) -> ca.SX | None:
    if points is None:
        return None
    if isinstance(points, ca.MX):
        raise ShapeError(f"extrapolation_points must be an SX or numeric (n, N) matrix; got {type(points).__name__}")
    Z = ca.SX(np.asarray(points, dtype=float)) if not isinstance(points, ca.SX) else points
    if Z.shape[0] != system.n or Z.shape[1] < 1:
        raise ShapeError(
            f"extrapolation_points must have shape ({system.n}, N) with N >= 1; got {Z.shape}"
        )
    foreign = _foreign_symbols(Z, system.p) if system.np else [s.name() for s in ca.symvar(Z)]
    if foreign:
        raise ShapeError(f"extrapolation_points may depend only on system.p; they depend on {foreign}")
    return Z


def _projection_term(
    system: ControlAffine, phi: ca.SX, Gamma: ca.SX, points: np.ndarray, p0: np.ndarray | None
) -> ca.SX:
    """Π Ĥ = G⁻¹ (1/N) Σ_i Φ(z_i) Ĥ(z_i) for the quadratic basis: b + Ψ Γ̂ − w(P̂ C P̂) (see Sola)."""
    x = system.x
    n, L = system.n, phi.numel()
    Z = np.asarray(points, dtype=float)
    if Z.ndim != 2 or Z.shape[0] != n or Z.shape[1] < L or not np.isfinite(Z).all():
        raise ShapeError(f"projection_points must be a finite ({n}, N) array with N >= L = {L}; got {Z.shape}")
    q_basis = quadratic_basis(x)
    probe = np.random.default_rng(7).normal(size=(n, 3))
    same = L == q_basis.numel() and np.allclose(
        np.array(ca.Function("a", [x], [phi]).map(3)(probe)),
        np.array(ca.Function("b", [x], [q_basis]).map(3)(probe)),
        rtol=1e-14,
        atol=1e-14,
    )
    if not same:
        raise ParameterError("projection_points need the quadratic basis (the projection is exact only there)")
    if ca.depends_on(system.g, x):
        raise ParameterError("projection_points need an input matrix g that does not depend on the state")
    p0 = np.zeros(system.np) if p0 is None else v.vector("projection_parameter", p0, system.np)
    N = Z.shape[1]
    P0 = np.broadcast_to(p0[:, None], (system.np, N))
    Phi = np.array(ca.Function("phi", [x], [phi]).map(N)(Z))
    q = np.array(system.state_cost.map(N)(Z, P0)).reshape(N)
    F = np.array(system.drift.map(N)(Z, P0))
    dphi = ca.Function("dphi_f", [x, system.p], [ca.jacobian(phi, x) @ system.f])
    Afull = np.array(dphi.map(N)(Z, P0))  # a_i = ∇Φ(z_i) f(z_i), L×N
    del F
    G = Phi @ Phi.T / N
    d = np.sqrt(np.diag(G))  # equilibrate: the monomials of a box with unequal sides differ in scale
    if not (d > 0).all():
        raise ParameterError("projection_points do not span the basis: a basis function vanishes at every point")
    Gh = G / np.outer(d, d)
    cond = np.linalg.cond(Gh)
    if not np.isfinite(cond) or cond > 1e10:
        raise ParameterError(f"projection_points do not span the basis: Gram matrix condition {cond:.3g} > 1e10")
    b = np.linalg.solve(Gh, Phi @ q / N / d) / d
    Psi = np.linalg.solve(Gh, Phi @ Afull.T / N / d[:, None]) / d[:, None]
    # entries below PROJECTION_DROP_TOLERANCE · max|Ψ| are dropped: for a linear f, Ψ is the sparse
    # Lyapunov operator P ↦ AᵀP + PA in weight coordinates, and on a small box the nonlinear part of f
    # contributes entries of relative size ~(box size)²; dropping them keeps the compiled loop small
    for arr in (b, Psi):
        arr[np.abs(arr) < PROJECTION_DROP_TOLERANCE * np.abs(arr).max()] = 0.0
    g0 = np.array(ca.Function("g", [system.p], [system.g])(p0))
    C = g0 @ system.R_inv @ g0.T
    # P̂ from Γ̂ (quadratic_matrix, symbolic) and the weights of P̂ C P̂ (quadratic_weights, symbolic)
    Ph = ca.SX(n, n)
    k = 0
    for i in range(n):
        for j in range(i, n):
            if i == j:
                Ph[i, i] = Gamma[k]
            else:
                Ph[i, j] = Gamma[k] / 2
                Ph[j, i] = Gamma[k] / 2
            k += 1
    M = Ph @ ca.DM(ca.sparsify(ca.DM(C))) @ Ph
    wM = ca.vertcat(*[M[i, j] if i == j else 2 * M[i, j] for i in range(n) for j in range(i, n)])
    assert wM.numel() == quadratic_weights(np.eye(n)).size
    return ca.sparsify(ca.DM(b)) + ca.sparsify(ca.DM(Psi)) @ Gamma - wM


def _taylor_projection_term(
    system: ControlAffine, phi: ca.SX, Gamma: ca.SX, coordinates: ca.SX, p0: np.ndarray | None
) -> tuple[ca.SX, int]:
    """Π_T Ĥ for a basis of all monomials of degree 2 … d in y = Y(x) (see Sola); returns (Π_T Ĥ, d)."""
    x = system.x
    n, L = system.n, phi.numel()
    if not isinstance(coordinates, ca.SX) or coordinates.shape != (n, 1):
        raise ShapeError(f"projection_coordinates must be an SX column of {n} entries; "
                         f"got {getattr(coordinates, 'shape', None)}")
    probe = np.random.default_rng(7).normal(size=(n, 3))
    a = np.array(ca.Function("a", [x], [phi]).map(3)(probe))
    degree = 0
    for d in (2, 3, 4):
        if len(monomials(n, 2, d)) != L:
            continue
        b = np.array(ca.Function("b", [x], [polynomial_basis(coordinates, d, 2)]).map(3)(probe))
        if np.allclose(a, b, rtol=1e-12, atol=1e-12):
            degree = d
    if not degree:
        raise ParameterError(
            "projection_coordinates need the basis of all monomials of degree 2 … d (d = 2, 3 or 4) in "
            f"those coordinates, polynomial_basis(coordinates, d, 2); got a basis of L = {L} other functions"
        )
    p0 = np.zeros(system.np) if p0 is None else v.vector("projection_parameter", p0, system.np)
    model = taylor_model(system, degree, coordinates, p0)
    return taylor_projection(model, Gamma), degree


def _extrapolation_term(system: ControlAffine, H: ca.SX, beta: ca.SX, Gamma: ca.SX, Z: ca.SX) -> ca.SX:
    """(1/N) Σ_i β̂_i Ĥ_i / (β̂_iᵀβ̂_i + 1)², the Hamiltonian (23) and β̂ evaluated at the points x_i."""
    hb = ca.Function("sola_hamiltonian_at", [system.x, Gamma, system.p], [H, beta])
    acc = ca.SX.zeros(Gamma.numel())
    N = Z.shape[1]
    for i in range(N):
        Hi, bi = hb(Z[:, i], Gamma, system.p)
        acc = acc + bi * Hi / (bi.T @ bi + 1) ** 2
    return acc / N


def _terms(
    system: ControlAffine, phi: ca.SX, J1x: ca.SX, Gamma: ca.SX, gains: SolaGains, points: ca.SX | None = None
) -> SolaTerms:
    """Build eqs. (18)–(25) on the system's own symbols (plus the optional extrapolation term)."""
    x, f, g = system.x, system.f, system.g
    Rinv = ca.DM(system.R_inv)
    dphi = ca.jacobian(phi, x)  # ∇Φ, L×n (19)
    C = g @ Rinv @ g.T  # C = g R⁻¹ gᵀ (20)
    W_hat = Gamma.T @ phi  # (21)
    # The products with ∇Φ are formed by AD without the L×n matrix (the same numbers, fewer
    # operations for a large basis): ∇ΦᵀΓ̂ = ∇Ŵ by reverse mode, ∇Φ·v by forward mode.
    Wx = ca.gradient(W_hat, x)  # ∇ΦᵀΓ̂, the critic's value gradient (19)
    u_hat = -0.5 * Rinv @ g.T @ Wx  # (22)
    xdot_hat = f - 0.5 * C @ Wx  # f + g û
    H_hat = system.Q + Wx.T @ f - 0.25 * Wx.T @ C @ Wx  # (23)
    beta, dphi_CJ1x = ca.horzsplit(ca.jtimes(phi, x, ca.horzcat(xdot_hat, C @ J1x)))  # β̂ = ∂Ĥ/∂Γ̂ = ∇Φ(f + gû)
    s = J1x.T @ xdot_hat  # J1xᵀ ė under û (25)
    if gains.sigma_smoothing is None:
        sigma = ca.if_else(s < 0, 0, 1)
    else:
        sigma = 0.5 * (1 + ca.tanh(s / (2 * gains.sigma_smoothing)))  # logistic 1/(1+e^{-s/ε})
    rho = beta.T @ beta + 1
    Gamma_dot = -gains.alpha1 * beta / rho**2 * H_hat + sigma * gains.alpha2 / 2 * dphi_CJ1x  # (24)
    if points is not None:  # Bellman-error extrapolation (concurrent learning), beyond the seed
        Gamma_dot = Gamma_dot - gains.extrapolation_gain * _extrapolation_term(system, H_hat, beta, Gamma, points)
    return SolaTerms(
        phi=phi,
        grad_phi=dphi,
        W_hat=W_hat,
        u_hat=u_hat,
        H_hat=H_hat,
        beta_hat=beta,
        J1x=J1x,
        Jdot1_hat=s,
        sigma=sigma,
        Gamma_dot=Gamma_dot,
    )
