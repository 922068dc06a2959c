"""Well-posedness of the infinite-horizon cost (11): stabilisability of the linearisation.

If the linearisation ẋ = A x + B u at the equilibrium has a mode with
Re λ ≥ 0 that no input can move (PBH: wᵀ[A − λI, B] = 0 for some w ≠ 0), then
the coordinate wᵀx is not driven to zero by any control near the equilibrium,
and the cost ∫ Q(x) + uᵀRu dt with a positive-definite Q diverges for initial
states with wᵀx ≠ 0 (DESIGN item 8: the helicopter's isolated error system
(10) at hover has A = 0 and rank B = 4 < 6, so the lateral body-velocity errors
e_vx, e_vy cannot be moved).

The test here is the PBH test computed robustly: the left-uncontrollable
subspace is the orthogonal complement of the controllable (Krylov) subspace,
which is Aᵀ-invariant; the restriction of Aᵀ to it carries the uncontrollable
modes, and its ordered real Schur form separates the ones with
Re λ ≥ −tol (non-stabilisable) from the stable ones. This handles repeated and
defective eigenvalues (A = 0 above), where a mode-by-mode rank test on
[A − λ̂I, B] with a computed λ̂ is fragile.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from symheli.errors import IllPosedProblemError, ShapeError

__all__ = ["StabilizabilityResult", "check_stabilizable", "require_stabilizable"]


@dataclass(frozen=True)
class StabilizabilityResult:
    """Outcome of :func:`check_stabilizable`.

    Attributes
    ----------
    stabilizable : bool
        True if every uncontrollable mode has Re λ < −tol.
    directions : numpy.ndarray, shape (k, n)
        Rows w spanning the non-stabilisable left subspace: the coordinates
        wᵀx cannot be moved by the input (row-reduced so that a direction
        that is a single state reads as that state).
    eigenvalues : numpy.ndarray, shape (k,)
        The uncontrollable eigenvalues with Re λ ≥ −tol.
    uncontrollable_eigenvalues : numpy.ndarray
        All uncontrollable eigenvalues (stable ones included).
    names : tuple of str
        State names used in :attr:`labels`.
    labels : tuple of str
        Each direction written as a combination of the named states.
    """

    stabilizable: bool
    directions: np.ndarray
    eigenvalues: np.ndarray
    uncontrollable_eigenvalues: np.ndarray
    names: tuple[str, ...]
    labels: tuple[str, ...]

    def __bool__(self) -> bool:
        return self.stabilizable

    def describe(self) -> str:
        """One-sentence human description of the result."""
        if self.stabilizable:
            return "the linearisation is stabilisable"
        eig = ", ".join(_fmt_complex(z) for z in self.eigenvalues)
        dirs = "; ".join(self.labels)
        return (
            f"the linearisation is not stabilisable: {len(self.labels)} direction(s) [{dirs}] "
            f"cannot be moved by the input (uncontrollable eigenvalue(s) with Re >= 0: {eig})"
        )


def check_stabilizable(
    A: np.ndarray,
    B: np.ndarray,
    names: Sequence[str] | None = None,
    tol: float = 1e-9,
) -> StabilizabilityResult:
    """PBH stabilisability test of (A, B), returning the non-stabilisable directions.

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix of the linearisation at the equilibrium.
    B : array_like, shape (n, m)
        Input matrix.
    names : sequence of str, optional
        State names for the labels (default ``x0 … x{n-1}``).
    tol : float
        Relative tolerance: ranks are decided at ``tol·max(1, ‖[A B]‖)`` and a
        mode counts as stable if ``Re λ < −tol·max(1, ‖A‖)``.

    Returns
    -------
    StabilizabilityResult
        With ``directions`` (k×n) and their ``labels``.

    Raises
    ------
    ShapeError
        If A is not square, B has a different number of rows, or names has
        the wrong length.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float)
    if B.ndim == 1:
        B = B.reshape(-1, 1)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ShapeError(f"A must be square; expected ({n}, {n}), got {A.shape}")
    if B.ndim != 2 or B.shape[0] != n:
        raise ShapeError(f"B has the wrong number of rows; expected {n}, got {B.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ShapeError("A and B must be finite")
    if names is None:
        names = tuple(f"x{i}" for i in range(n))
    else:
        names = tuple(str(s) for s in names)
        if len(names) != n:
            raise ShapeError(f"names has the wrong length; expected {n}, got {len(names)}")
    scale = max(1.0, float(np.linalg.norm(np.hstack([A, B]), 2)))
    # Orthonormal basis of the controllable subspace span[B, AB, …, A^{n−1}B].
    ctrl = np.zeros((n, 0))
    block = B
    for _ in range(n):  # at most n Krylov steps; stops when the subspace stalls
        cand = np.hstack([ctrl, block]) if ctrl.size else block
        U, s, _ = np.linalg.svd(cand, full_matrices=False) if cand.size else (np.zeros((n, 0)), [], None)
        r = int(np.sum(np.asarray(s) > tol * scale))
        new = U[:, :r]
        if new.shape[1] == ctrl.shape[1] or r == n:
            ctrl = new
            break
        ctrl = new
        block = A @ ctrl
    Uf = np.linalg.svd(ctrl, full_matrices=True)[0] if ctrl.size else np.eye(n)
    N = Uf[:, ctrl.shape[1] :]  # left-uncontrollable subspace (Aᵀ-invariant)
    if N.shape[1] == 0:
        return StabilizabilityResult(True, np.zeros((0, n)), np.zeros(0), np.zeros(0), names, ())
    M = N.T @ A.T @ N
    unc_eig = np.linalg.eigvals(M)
    stab_tol = tol * max(1.0, float(np.linalg.norm(A, 2)))
    T, Z, k = sla.schur(M, output="real", sort=lambda re, im: re >= -stab_tol)
    if k == 0:
        return StabilizabilityResult(True, np.zeros((0, n)), np.zeros(0), unc_eig, names, ())
    W = _row_reduce((N @ Z[:, :k]).T)
    bad = np.linalg.eigvals(T[:k, :k])
    labels = tuple(_label(w, names) for w in W)
    return StabilizabilityResult(False, W, bad, unc_eig, names, labels)


def require_stabilizable(
    A: np.ndarray,
    B: np.ndarray,
    names: Sequence[str] | None = None,
    tol: float = 1e-9,
    *,
    what: str = "the infinite-horizon problem",
) -> StabilizabilityResult:
    """Run :func:`check_stabilizable` and raise if the linearisation is not stabilisable.

    Raises
    ------
    IllPosedProblemError
        Naming the non-stabilisable directions and their eigenvalues.
    """
    res = check_stabilizable(A, B, names, tol)
    if not res.stabilizable:
        raise IllPosedProblemError(
            f"{what} is ill posed: {res.describe()}; the cost with a positive-definite "
            f"state penalty diverges from any initial state with a component along "
            f"{', '.join(res.labels)}"
        )
    return res


def _row_reduce(W: np.ndarray, tol: float = 1e-10) -> np.ndarray:
    """Reduced row-echelon basis of the row space of W (pivots at the largest entries)."""
    W = W.copy()
    k, n = W.shape
    row = 0
    for col in range(n):
        if row == k:
            break
        piv = row + int(np.argmax(np.abs(W[row:, col])))
        if abs(W[piv, col]) <= tol:
            continue
        W[[row, piv]] = W[[piv, row]]
        W[row] /= W[row, col]
        for r in range(k):
            if r != row:
                W[r] -= W[r, col] * W[row]
        row += 1
    W[np.abs(W) < tol] = 0.0
    return W / np.linalg.norm(W, axis=1, keepdims=True)


def _label(w: np.ndarray, names: tuple[str, ...]) -> str:
    big = np.flatnonzero(np.abs(w) > 1e-8 * np.abs(w).max())
    if big.size == 1:
        return names[int(big[0])]
    return " + ".join(f"{w[i]:.4g}·{names[i]}" for i in big)


def _fmt_complex(z: complex) -> str:
    z = complex(z)
    return f"{z.real:.4g}" if abs(z.imag) < 1e-12 else f"{z.real:.4g}{z.imag:+.4g}j"
