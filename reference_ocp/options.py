"""Options of the direct-collocation transcription (frozen, validated on construction).

One :class:`CollocationOptions` describes the whole transcription: the
collocation scheme and its degree, the mesh (number of intervals, horizon,
geometric grading toward the initial time) and the IPOPT settings. Invalid
values are refused when the object is built, with a message naming the field,
the expected value and the received one.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from symheli.errors import ParameterError

__all__ = ["EXPAND_MODES", "SCHEMES", "WARM_SOLVERS", "CollocationOptions", "graded_mesh"]

#: Collocation schemes understood by :class:`~reference_ocp.collocation.CollocationOCP`.
SCHEMES: tuple[str, ...] = ("radau", "legendre")

#: Solvers of a warm re-solve (see :class:`CollocationOptions`).
WARM_SOLVERS: tuple[str, ...] = ("newton", "ipopt")

#: How much of the NLP is expanded from MX to SX (see :class:`CollocationOptions`).
EXPAND_MODES: tuple[str, ...] = ("compiled", "nlp", "interval", "none")

_MAX_DEGREE = 9
# IPOPT options that have a dedicated field; passing them through ``ipopt`` would
# make two sources of truth for the same setting.
_DEDICATED = {"tol": "tol", "max_iter": "max_iter", "print_level": "print_level"}


@dataclass(frozen=True, kw_only=True)
class CollocationOptions:
    """Settings of the direct-collocation transcription and of IPOPT.

    Parameters
    ----------
    scheme : {'radau', 'legendre'}
        Collocation points: Radau IIA (right end point included, stiffly
        accurate; the default) or Gauss–Legendre (interior points only).
    degree : int
        Number of collocation points per interval, 1 … 9. The state is a
        polynomial of this degree on each interval and the control a
        polynomial of degree ``degree − 1`` through its values at the
        collocation points. Default 5 (DESIGN: "Collocation that can be
        trusted as ground truth").
    intervals : int
        Number of mesh intervals N ≥ 1.
    horizon : float or None
        Length T of the time window [t0, t0 + T]. ``None`` lets
        :func:`~reference_ocp.infinite_horizon.solve_infinite_horizon` choose
        it from the closed-loop LQR decay rate; the low-level
        :class:`~reference_ocp.collocation.CollocationOCP` requires a number.
    grading : float
        Ratio of the last interval length to the first, ≥ 1. Interval lengths
        grow geometrically, ``h_k ∝ grading**(k / (N − 1))``, so the mesh is
        finer near t0, where the solution moves fastest and where u(t0) is
        read. ``1`` is a uniform mesh.
    tol : float
        IPOPT convergence tolerance (``tol``), > 0. Default 1e-12.
    max_iter : int
        IPOPT iteration limit (``max_iter``), ≥ 0.
    print_level : int
        IPOPT verbosity 0 … 12 (``print_level``). Default 0 (silent).
    warm_start : bool
        Start each solve after the first from the previous solution of the
        same problem (primal and dual), unless the call says otherwise.
    expand : {'compiled', 'nlp', 'interval', 'none'}
        How IPOPT's callbacks are made. ``'compiled'`` (default): the interval
        Function is expanded to SX, its constraint Jacobian, cost gradient and
        Hessian of the interval Lagrangian are compiled to C once (cached on
        disk by content digest) and ``map``ped over the mesh
        (:mod:`reference_ocp.interval_nlp`); builds in ~0.1 s with a warm cache
        and runs the fastest iterations (measured on the helicopter problem,
        N = 100, degree 3: build 0.1–0.2 s, warm re-solve ~2× faster than
        ``'nlp'``; see docs/benchmarks.md). Falls back to the same pieces run
        in CasADi's SX virtual machine if no C compiler works. ``'nlp'``:
        expand the whole mapped NLP to SX before CasADi derives the Jacobian
        and Hessian — the build grows like N·n² and more (same problem: 5 s).
        ``'interval'``: expand only the interval Function and keep the ``map``
        in MX — cheap build, each iteration ~2–3× slower than ``'nlp'``.
        ``'none'``: pure MX (for F, L that cannot be expanded, e.g. external
        or compiled Functions).
    warm_solver : {'newton', 'ipopt'}
        Solver of a warm re-solve (a start from a previous primal-dual solution
        of the same problem). ``'newton'`` (default): Newton's method on the
        KKT conditions with a Riccati recursion over the mesh
        (:mod:`reference_ocp.newton_kkt`), used when the pieces are compiled
        (``expand='compiled'``), the scheme is Radau and there are no bounds;
        it stops when the unscaled KKT residual is ≤ ``tol`` and hands the
        solve to IPOPT (same warm start) whenever it cannot converge.
        ``'ipopt'``: always IPOPT.
    ipopt : mapping
        Further IPOPT options passed verbatim, e.g. ``{"linear_solver": "ma57"}``;
        they override the defaults of :attr:`ipopt_options` (``sb``, and MUMPS's
        approximate-minimum-fill ordering ``mumps_pivot_order = 2``).
        Options with a dedicated field (``tol``, ``max_iter``,
        ``print_level``) are refused here. Stored as a sorted tuple of pairs
        so that the options stay hashable; read it with :attr:`ipopt_options`.

    Raises
    ------
    ParameterError
        If a field has an invalid value (the message names the field).
    TypeError
        If an unknown field is passed.
    """

    scheme: str = "radau"
    degree: int = 5
    intervals: int = 100
    horizon: float | None = None
    grading: float = 1.0
    tol: float = 1e-12
    max_iter: int = 3000
    print_level: int = 0
    warm_start: bool = True
    expand: str = "compiled"
    warm_solver: str = "newton"
    ipopt: Any = field(default=())

    def __post_init__(self) -> None:
        if not isinstance(self.scheme, str) or self.scheme not in SCHEMES:
            raise ParameterError(f"scheme must be one of {list(SCHEMES)}; got {self.scheme!r}")
        object.__setattr__(self, "degree", _integer("degree", self.degree, 1, _MAX_DEGREE))
        object.__setattr__(self, "intervals", _integer("intervals", self.intervals, 1, None))
        if self.horizon is not None:
            object.__setattr__(self, "horizon", _real("horizon", self.horizon, positive=True))
        grading = _real("grading", self.grading, positive=True)
        if grading < 1.0:
            raise ParameterError(
                f"grading must be >= 1 (ratio of the last interval length to the first); got {grading!r}"
            )
        object.__setattr__(self, "grading", grading)
        object.__setattr__(self, "tol", _real("tol", self.tol, positive=True))
        object.__setattr__(self, "max_iter", _integer("max_iter", self.max_iter, 0, None))
        object.__setattr__(self, "print_level", _integer("print_level", self.print_level, 0, 12))
        if self.expand not in EXPAND_MODES:
            raise ParameterError(f"expand must be one of {list(EXPAND_MODES)}; got {self.expand!r}")
        if self.warm_solver not in WARM_SOLVERS:
            raise ParameterError(f"warm_solver must be one of {list(WARM_SOLVERS)}; got {self.warm_solver!r}")
        for name in ("warm_start",):
            if not isinstance(getattr(self, name), bool):
                raise ParameterError(f"{name} must be a bool; got {getattr(self, name)!r}")
        object.__setattr__(self, "ipopt", _ipopt_pairs(self.ipopt))

    @property
    def ipopt_options(self) -> dict[str, Any]:
        """All IPOPT options as a dict (dedicated fields merged with :attr:`ipopt`)."""
        opts: dict[str, Any] = {
            "tol": self.tol,
            "max_iter": self.max_iter,
            "print_level": self.print_level,
            "sb": "yes",
            # MUMPS's automatic ordering switches to METIS on the larger collocation KKT systems
            # (from ~10^4 unknowns) and is then 2-3x slower than the approximate minimum fill
            # ordering on these banded matrices (docs/benchmarks.md); override with ``ipopt``
            "mumps_pivot_order": 2,
        }
        opts.update(dict(self.ipopt))
        return opts

    def mesh(self) -> np.ndarray:
        """Breakpoints 0 = τ_0 < … < τ_N = T of the graded mesh (relative to t0).

        Raises
        ------
        ParameterError
            If :attr:`horizon` is ``None``.
        """
        if self.horizon is None:
            raise ParameterError("horizon must be a positive number to build a mesh; got None")
        return graded_mesh(self.horizon, self.intervals, self.grading)

    def replace(self, **changes: Any) -> CollocationOptions:
        """Return a copy with some fields changed (validated like the constructor)."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            valid = [f.name for f in dataclasses.fields(self)]
            raise TypeError(f"unknown CollocationOptions field(s) {unknown}; valid fields are {valid}")
        return dataclasses.replace(self, **changes)


def graded_mesh(horizon: float, intervals: int, grading: float) -> np.ndarray:
    """Breakpoints of a geometrically graded mesh on [0, horizon].

    Parameters
    ----------
    horizon : float
        Length of the window, > 0.
    intervals : int
        Number of intervals N ≥ 1.
    grading : float
        Ratio h_{N−1} / h_0 ≥ 1 of the last interval length to the first.

    Returns
    -------
    numpy.ndarray, shape (N + 1,)
        Increasing breakpoints, first 0, last exactly ``horizon``.
    """
    if intervals == 1 or grading == 1.0:
        h = np.ones(intervals)
    else:
        h = grading ** (np.arange(intervals) / (intervals - 1))
    tau = np.concatenate(([0.0], np.cumsum(h)))
    tau *= horizon / tau[-1]
    tau[-1] = horizon
    return tau


def _integer(name: str, value: object, lo: int, hi: int | None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ParameterError(f"{name} must be an integer; got {value!r} ({type(value).__name__})")
    v = int(value)
    if v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ParameterError(f"{name} must be {rng}; got {v}")
    return v


def _real(name: str, value: object, *, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(f"{name} must be a real number; got {value!r} ({type(value).__name__})")
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0.0):
        raise ParameterError(f"{name} must be a finite positive number; got {value!r}")
    return v


def _ipopt_pairs(value: object) -> tuple[tuple[str, Any], ...]:
    if isinstance(value, Mapping):
        items = list(value.items())
    else:
        try:
            items = [tuple(kv) for kv in value]  # type: ignore[union-attr]
        except TypeError as exc:
            raise ParameterError(
                f"ipopt must be a mapping of IPOPT option names to values; got {value!r}"
            ) from exc
        if any(len(kv) != 2 for kv in items):
            raise ParameterError(
                f"ipopt must be a mapping or a sequence of (name, value) pairs; got {value!r}"
            )
    for key, val in items:
        if not isinstance(key, str):
            raise ParameterError(f"ipopt option names must be strings; got {key!r}")
        if key in _DEDICATED:
            raise ParameterError(
                f"ipopt option {key!r} has a dedicated field; pass {_DEDICATED[key]}={val!r} instead"
            )
    return tuple(sorted(items, key=lambda kv: kv[0]))
