"""Result objects of the reference OCP solvers.

A solve never raises for a solver outcome: IPOPT's return status is recorded in
``status`` with ``success`` and ``message`` (python-control / SciPy style).
The state and control are returned as the collocation polynomials themselves
(:class:`PolynomialTrajectory`), so x(t) and u(t) can be read anywhere in the
window with the accuracy of the transcription, not of a linear interpolation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scheme import CollocationScheme, lagrange_basis

__all__ = ["CollocationResult", "ErrorEstimate", "InfiniteHorizonResult", "PolynomialTrajectory"]


@dataclass(frozen=True)
class PolynomialTrajectory:
    """Piecewise-polynomial state and control of a collocation solution.

    Attributes
    ----------
    scheme : CollocationScheme
        Nodes of the transcription.
    t0 : float
        Absolute initial time.
    mesh : numpy.ndarray, shape (N + 1,)
        Breakpoints relative to t0.
    x_nodes : numpy.ndarray, shape (n, N, d + 1)
        State at τ = 0 and at the d collocation points of every interval.
    u_nodes : numpy.ndarray, shape (m, N, d)
        Control at the collocation points of every interval.
    """

    scheme: CollocationScheme
    t0: float
    mesh: np.ndarray
    x_nodes: np.ndarray
    u_nodes: np.ndarray

    @property
    def t_final(self) -> float:
        """Absolute end time t0 + T."""
        return self.t0 + float(self.mesh[-1])

    def state(self, t: float | np.ndarray, *, extrapolate: bool = False) -> np.ndarray:
        """State polynomial at absolute time(s) t.

        Parameters
        ----------
        t : float or array_like, shape (K,)
            Absolute times in [t0, t0 + T].
        extrapolate : bool
            Clamp times outside the window to its ends instead of refusing them.

        Returns
        -------
        numpy.ndarray
            Shape (n,) for scalar t, (n, K) otherwise.
        """
        nodes = np.concatenate(([0.0], self.scheme.nodes))
        return self._evaluate(t, self.x_nodes, nodes, extrapolate)

    def control(self, t: float | np.ndarray, *, extrapolate: bool = False) -> np.ndarray:
        """Control polynomial at absolute time(s) t (right-continuous at mesh points).

        At t0 this is the control polynomial of the first interval extrapolated
        to τ = 0 (for Radau IIA there is no collocation point at t0).
        """
        return self._evaluate(t, self.u_nodes, self.scheme.nodes, extrapolate)

    def _evaluate(self, t: float | np.ndarray, values: np.ndarray, nodes: np.ndarray, extrapolate: bool):
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, dtype=float)) - self.t0
        T = float(self.mesh[-1])
        span = 1e-12 * max(1.0, T)
        if not extrapolate and (np.any(tt < -span) or np.any(tt > T + span) or not np.all(np.isfinite(tt))):
            raise ValueError(
                f"t must lie in the solution window [{self.t0}, {self.t_final}]; "
                f"got values in [{np.min(tt) + self.t0}, {np.max(tt) + self.t0}]"
            )
        tt = np.clip(tt, 0.0, T)
        N = self.mesh.size - 1
        k = np.clip(np.searchsorted(self.mesh, tt, side="right") - 1, 0, N - 1)
        h = self.mesh[k + 1] - self.mesh[k]
        tau = (tt - self.mesh[k]) / h
        # all times at once: the basis at each τ, contracted with the node values of its interval
        out = np.einsum("nkq,kq->nk", values[:, k, :], lagrange_basis(nodes, tau))
        return out[:, 0] if scalar else out


@dataclass(frozen=True)
class ErrorEstimate:
    """Estimated error of a reference solution, from one auxiliary solve.

    :meth:`between` gives the plain difference to a more accurate solve; the
    tolerance loop (:mod:`reference_ocp.adaptive`) builds its estimates
    (tail cost, Richardson extrapolation) directly with the constructor.

    Attributes
    ----------
    value : float
        Estimated |V − V_true| (absolute, in units of the cost).
    u0 : float
        Estimated max_i |u0_i − u0_true,i| (absolute, in units of the input).
    success : bool
        Whether the auxiliary solve converged (if not, value and u0 are NaN).
    status : str
        IPOPT status of the auxiliary solve.
    """

    value: float
    u0: float
    success: bool
    status: str

    @classmethod
    def between(cls, base: CollocationResult, aux: CollocationResult) -> ErrorEstimate:
        """Error estimate of ``base`` from a more accurate solve ``aux``."""
        if not aux.success:
            return cls(float("nan"), float("nan"), False, aux.status)
        return cls(
            abs(float(aux.value) - float(base.value)),
            float(np.max(np.abs(np.asarray(aux.u0) - np.asarray(base.u0)))),
            True,
            aux.status,
        )

    def as_dict(self) -> dict[str, float | bool | str]:
        """JSON-serialisable form."""
        return {"value": self.value, "u0": self.u0, "success": self.success, "status": self.status}


class _Result(dict):
    """A dict whose keys are also attributes (the behaviour of ``scipy.optimize.OptimizeResult``,
    without importing scipy.optimize: ~0.4 s at the start of every CLI command)."""

    def __getattr__(self, name: str):
        try:
            return self[name]
        except KeyError as exc:
            raise AttributeError(name) from exc

    __setattr__ = dict.__setitem__  # type: ignore[assignment]
    __delattr__ = dict.__delitem__  # type: ignore[assignment]

    def __repr__(self) -> str:
        keys = sorted(k for k in self if not k.startswith("_"))
        width = max(map(len, keys), default=0) + 1
        return "\n".join(f"{k.rjust(width)}: {self[k]!r}" for k in keys)

    def __dir__(self) -> list[str]:
        return list(self.keys())


class CollocationResult(_Result):
    """Solution of a :class:`~reference_ocp.collocation.CollocationOCP`.

    Keys (also attributes)
    ----------------------
    success : bool
        IPOPT reported convergence (``Solve_Succeeded`` or acceptable level).
    status : str
        IPOPT's return status, e.g. ``'Solve_Succeeded'``, ``'Maximum_Iterations_Exceeded'``.
    message : str
        Human-readable outcome.
    iterations : int
        IPOPT iterations.
    value : float
        Optimal cost of the transcription (running-cost quadrature + terminal cost).
    value_gradient : numpy.ndarray, shape (n,)
        ∂value/∂x0, from IPOPT's parameter multipliers (the costate at t0).
    x0, t0, p : initial state, initial time and extra parameters of the solve.
    u0 : numpy.ndarray, shape (m,)
        Optimal control at t0 (control polynomial of the first interval at τ = 0).
    t_mesh : numpy.ndarray, shape (N + 1,)
        Absolute mesh times.
    x_mesh : numpy.ndarray, shape (n, N + 1)
        State at the mesh times.
    t_colloc : numpy.ndarray, shape (N·d,)
        Absolute collocation times.
    x_colloc, u_colloc : numpy.ndarray, shapes (n, N·d), (m, N·d)
        State and control at the collocation times.
    trajectory : PolynomialTrajectory
        The collocation polynomials (see :meth:`state`, :meth:`control`).
    build_time : float
        Wall time [s] spent building this problem's NLP and solver (once per problem).
    solve_time : float
        Wall time [s] of this IPOPT call.
    warm_started : bool
        Whether the solve started from a previous primal-dual solution.
    warm_abandoned : str, optional
        Present when a warm start did not converge within
        :data:`~reference_ocp.collocation.WARM_MAX_ITER` iterations and the result is the cold
        solve's: the warm run's status and iterations.
    """

    def state(self, t: float | np.ndarray, *, extrapolate: bool = False) -> np.ndarray:
        """State x(t) from the collocation polynomials (see :meth:`PolynomialTrajectory.state`)."""
        return self.trajectory.state(t, extrapolate=extrapolate)

    def control(self, t: float | np.ndarray, *, extrapolate: bool = False) -> np.ndarray:
        """Control u(t) from the collocation polynomials (see :meth:`PolynomialTrajectory.control`)."""
        return self.trajectory.control(t, extrapolate=extrapolate)


class InfiniteHorizonResult(CollocationResult):
    """Solution of :func:`~reference_ocp.infinite_horizon.solve_infinite_horizon`.

    In addition to the keys of :class:`CollocationResult`:

    horizon_error : ErrorEstimate or None
        Truncation: the tail cost beyond T priced by a tail solve (None if not estimated).
    mesh_error : ErrorEstimate or None
        Discretisation: Richardson estimate from the bisected mesh (the reported one).
    value_error, u0_error : float
        Sum of the two estimates (NaN if not estimated or an auxiliary solve failed).
    tolerance_met : bool or None
        Whether the estimates meet ``tolerance`` (None: not estimated).
    tolerance : dict or None
        ``tol`` (relative on V), ``u_tol`` (absolute on u0), ``horizon_method``.
    refinements : list of dict
        One entry per step of :func:`~reference_ocp.adaptive.solve_to_tolerance`.
    bracket : reference_ocp.bracket.Bracket or None
        Continuous-time bounds lower − lower_error ≤ V* ≤ upper + upper_error (issue 26; None when
        not computed: the estimates or the lower bound did not pass yet, or ``bracket=False``).
    observed_order : dict or None
        The orders the mesh estimate used (``value``, ``u0``) and the declared ones.
    horizon : float
        Horizon T of the reported solution (may exceed the initial one).
    intervals, degree : int
        Mesh intervals and collocation degree of the reported solution.
    P, K : numpy.ndarray
        Riccati matrix and LQR gain of the linearisation (terminal cost x(T)ᵀ P x(T)),
        or None when no LQR terminal cost was used.
    lqr_value : float
        x0ᵀ P x0, the value of the linearised problem (for comparison).
    """
