"""Basis vectors Φ(x) for the single online approximator (SOLA), eq. (18).

The critic represents the value function as W(x) = Γᵀ Φ(x) + ε(x) (18) with a
basis Φ: Rⁿ → R^L that is linearly independent and satisfies Φ(0) = 0. This
module builds such bases as CasADi SX expressions of a state symbol; the
critic (:mod:`symheli.critic`) differentiates them exactly with CasADi.

- :func:`paper_basis` — the basis of the paper, taken elementwise:
  Φ(x) = [x, x², x³, sin x, sin 2x, tanh x, tanh 2x], L = 7n. The printed
  paper puts stray ∇ symbols inside this vector (a typo, DESIGN item 5).
- :func:`quadratic_basis` — all monomials x_i x_j with i ≤ j, L = n(n+1)/2,
  which contains every quadratic form xᵀPx (linear-quadratic problems).
- :func:`polynomial_basis` — all monomials of total degree in a range.

:func:`quadratic_weights` and :func:`quadratic_matrix` convert between a
symmetric matrix P and the weights Γ of :func:`quadratic_basis` with
Γᵀ Φ(x) = xᵀ P x.
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np

from .errors import ShapeError

__all__ = [
    "PAPER_BASIS_FUNCTIONS",
    "paper_basis",
    "polynomial_basis",
    "quadratic_basis",
    "quadratic_matrix",
    "quadratic_weights",
]

#: Names of the seven scalar functions of :func:`paper_basis`, in block order.
PAPER_BASIS_FUNCTIONS: tuple[str, ...] = ("x", "x^2", "x^3", "sin(x)", "sin(2x)", "tanh(x)", "tanh(2x)")


def _column(x: ca.SX, name: str = "x") -> ca.SX:
    if not isinstance(x, ca.SX):
        x = ca.SX(x)
    if not x.is_column() or x.numel() == 0:
        raise ShapeError(f"{name} must be a non-empty SX column vector (n, 1); got shape {x.shape}")
    return x


def paper_basis(x: ca.SX) -> ca.SX:
    """The elementwise basis of the paper, Φ(x) = [x, x², x³, sin x, sin 2x, tanh x, tanh 2x].

    The paper (Section III-D, basis "the same as in the previous section")
    prints the vector with stray ∇ symbols; taken literally that would be a
    basis of gradients. The intended basis is elementwise (DESIGN item 5).

    Parameters
    ----------
    x : casadi.SX
        Column of the state, shape (n, 1).

    Returns
    -------
    casadi.SX
        Column of length L = 7n, in blocks of n:
        ``Φ[k*n + i] = φ_k(x_i)`` with φ_k the k-th entry of
        :data:`PAPER_BASIS_FUNCTIONS`. Φ(0) = 0.
    """
    x = _column(x)
    return ca.vertcat(x, x**2, x**3, ca.sin(x), ca.sin(2 * x), ca.tanh(x), ca.tanh(2 * x))


def polynomial_basis(x: ca.SX, max_degree: int, min_degree: int = 1) -> ca.SX:
    """All monomials of x with total degree between ``min_degree`` and ``max_degree``.

    Parameters
    ----------
    x : casadi.SX
        Column of the state, shape (n, 1).
    max_degree : int
        Largest total degree (≥ ``min_degree``).
    min_degree : int
        Smallest total degree (≥ 1, so that Φ(0) = 0).

    Returns
    -------
    casadi.SX
        Column of monomials, ordered by degree and, within a degree, by the
        lexicographic order of the index tuples i1 ≤ i2 ≤ … (so for degree 2:
        x0², x0 x1, …, x0 x_{n-1}, x1², …).
    """
    x = _column(x)
    if isinstance(min_degree, bool) or not isinstance(min_degree, int) or min_degree < 1:
        raise ShapeError(f"min_degree must be an integer >= 1; got {min_degree!r}")
    if isinstance(max_degree, bool) or not isinstance(max_degree, int) or max_degree < min_degree:
        raise ShapeError(f"max_degree must be an integer >= min_degree={min_degree}; got {max_degree!r}")
    n = x.numel()
    # each monomial of degree d is one product of a monomial of degree d − 1 and a variable, so the
    # expression graph shares the lower-degree products (x_i x_j x_k = (x_i x_j)·x_k, the same
    # rounding as the left-to-right product): evaluating the basis and its derivatives by AD costs
    # O(1) operations per monomial instead of O(d)
    prev: dict[tuple[int, ...], ca.SX] = {(i,): x[i] for i in range(n)}
    terms = list(prev.values()) if min_degree == 1 else []
    for d in range(2, max_degree + 1):
        cur = {idx: prev[idx[:-1]] * x[idx[-1]] for idx in itertools.combinations_with_replacement(range(n), d)}
        if d >= min_degree:
            terms.extend(cur.values())
        prev = cur
    return ca.vertcat(*terms)


def quadratic_basis(x: ca.SX) -> ca.SX:
    """All quadratic monomials x_i x_j with i ≤ j (L = n(n+1)/2).

    With weights Γ from :func:`quadratic_weights`, Γᵀ Φ(x) = xᵀ P x, so a
    linear-quadratic value function is represented exactly.

    Parameters
    ----------
    x : casadi.SX
        Column of the state, shape (n, 1).

    Returns
    -------
    casadi.SX
        Column ``[x0², x0 x1, …, x0 x_{n-1}, x1², x1 x2, …, x_{n-1}²]``.
    """
    return polynomial_basis(x, 2, 2)


def _quadratic_pairs(n: int) -> list[tuple[int, int]]:
    return list(itertools.combinations_with_replacement(range(n), 2))


def quadratic_weights(P: np.ndarray) -> np.ndarray:
    """Weights Γ of :func:`quadratic_basis` with Γᵀ Φ(x) = xᵀ P x.

    Parameters
    ----------
    P : array_like, shape (n, n)
        Matrix of the quadratic form (only its symmetric part matters).

    Returns
    -------
    ndarray, shape (n(n+1)/2,)
        Γ_(ii) = P_ii, Γ_(ij) = P_ij + P_ji for i < j.
    """
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        raise ShapeError(f"P must be a square matrix; got shape {P.shape}")
    return np.array([P[i, j] if i == j else P[i, j] + P[j, i] for i, j in _quadratic_pairs(P.shape[0])])


def quadratic_matrix(Gamma: np.ndarray, n: int) -> np.ndarray:
    """Symmetric P with xᵀ P x = Γᵀ Φ(x) for the weights of :func:`quadratic_basis`.

    Parameters
    ----------
    Gamma : array_like, shape (n(n+1)/2,)
        Weights of :func:`quadratic_basis`.
    n : int
        State dimension.

    Returns
    -------
    ndarray, shape (n, n)
        Symmetric matrix (inverse of :func:`quadratic_weights` on symmetric P).
    """
    pairs = _quadratic_pairs(n)
    Gamma = np.asarray(Gamma, dtype=float).reshape(-1)
    if Gamma.shape != (len(pairs),):
        raise ShapeError(f"Gamma has the wrong length for n={n}; expected {len(pairs)}, got {Gamma.shape[0]}")
    P = np.zeros((n, n))
    for w, (i, j) in zip(Gamma, pairs, strict=True):
        if i == j:
            P[i, i] = w
        else:
            P[i, j] = P[j, i] = w / 2
    return P
