"""Small validation helpers shared by the dataclasses (private)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .errors import ParameterError, ShapeError


def positive(name: str, value: float) -> float:
    """Return ``float(value)`` if it is finite and > 0, else raise naming ``name``."""
    v = _finite(name, value)
    if v <= 0.0:
        raise ParameterError(f"{name} must be positive; got {value!r}")
    return v


def nonnegative(name: str, value: float) -> float:
    """Return ``float(value)`` if it is finite and >= 0, else raise naming ``name``."""
    v = _finite(name, value)
    if v < 0.0:
        raise ParameterError(f"{name} must be non-negative; got {value!r}")
    return v


def finite(name: str, value: float) -> float:
    """Return ``float(value)`` if it is a finite real number."""
    return _finite(name, value)


def _finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ParameterError(f"{name} must be a real number; got {value!r} ({type(value).__name__})")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{name} must be finite; got {value!r}")
    return v


def matrix(name: str, value: object, shape: tuple[int, int]) -> np.ndarray:
    """Convert ``value`` to a float matrix of ``shape`` or raise :class:`ShapeError`."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a numeric {shape[0]}x{shape[1]} matrix; got {value!r}") from exc
    if a.ndim == 1 and shape[1] == 1 and a.shape[0] == shape[0]:
        a = a.reshape(shape)
    if a.shape != shape:
        raise ShapeError(f"{name} has the wrong shape; expected {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{name} must be finite; got {a.tolist()}")
    return a


def spd(name: str, value: object, n: int, *, semidefinite: bool = False) -> np.ndarray:
    """Return ``value`` as a symmetric positive-(semi)definite n×n matrix, or raise."""
    a = matrix(name, value, (n, n))
    if not np.allclose(a, a.T, rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(a).max()))):
        raise ParameterError(f"{name} must be symmetric; got {a.tolist()}")
    eig = np.linalg.eigvalsh(0.5 * (a + a.T))
    lo = float(eig.min())
    if (lo < 0.0) if semidefinite else (lo <= 0.0):
        kind = "positive semi-definite" if semidefinite else "positive definite"
        raise ParameterError(f"{name} must be {kind}; its smallest eigenvalue is {lo:.6g}")
    return a


def vector(name: str, value: Sequence[float] | np.ndarray, n: int) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``n``, or raise."""
    try:
        a = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a numeric vector of length {n}; got {value!r}") from exc
    if a.shape != (n,):
        raise ShapeError(f"{name} has the wrong length; expected {n}, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{name} must be finite; got {a.tolist()}")
    return a
