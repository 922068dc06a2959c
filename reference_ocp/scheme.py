"""Collocation schemes: nodes, differentiation matrix, continuity and quadrature weights.

On one mesh interval [t_k, t_k + h_k], with τ = (t − t_k)/h_k ∈ [0, 1], the
state is the polynomial of degree d through the start value x_k (at τ_0 = 0)
and the values x_{k,j} at the collocation points c_1 < … < c_d, and the control
is the polynomial of degree d − 1 through the values u_{k,j} at the same points
(one control value per collocation point). The scheme supplies

- ``C`` (d+1, d): ``h_k ẋ(c_r) = Σ_j C[j, r] x_{k,j}`` (j = 0 … d),
- ``D`` (d+1,): ``x(t_k + h_k) = Σ_j D[j] x_{k,j}`` (end value, continuity),
- ``b`` (d,): ``∫_0^1 φ(τ) dτ ≈ Σ_r b[r] φ(c_r)`` (quadrature of the running cost,
  exact for polynomials of degree 2d − 2 (Radau) or 2d − 1 (Legendre)).

Radau IIA has c_d = 1 (so ``D`` selects the last point) and order 2d − 1 at
the mesh points; Gauss–Legendre has interior points only and order 2d.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

__all__ = ["CollocationScheme", "lagrange_basis"]


@dataclass(frozen=True)
class CollocationScheme:
    """Nodes and weights of one collocation scheme of a given degree.

    Parameters
    ----------
    name : {'radau', 'legendre'}
        Family of collocation points.
    degree : int
        Number of collocation points d ≥ 1.
    """

    name: str
    degree: int
    nodes: np.ndarray = field(init=False, repr=False)
    C: np.ndarray = field(init=False, repr=False)
    D: np.ndarray = field(init=False, repr=False)
    b: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        c = np.array(ca.collocation_points(self.degree, self.name), dtype=float)
        tau = np.concatenate(([0.0], c))
        object.__setattr__(self, "nodes", c)
        # Barycentric differentiation matrix on {0, c_1..c_d}: Dm[r, j] = ℓ_j'(τ_r).
        w = _barycentric_weights(tau)
        diff = tau[:, None] - tau[None, :]
        np.fill_diagonal(diff, 1.0)
        Dm = (w[None, :] / w[:, None]) / diff
        np.fill_diagonal(Dm, 0.0)
        np.fill_diagonal(Dm, -Dm.sum(axis=1))
        object.__setattr__(self, "C", np.ascontiguousarray(Dm[1:, :].T))
        object.__setattr__(self, "D", lagrange_basis(tau, np.array([1.0]))[0])
        # Quadrature weights: integrate the control-node basis exactly (Gauss rule
        # with enough points for a polynomial of degree d − 1).
        gx, gw = np.polynomial.legendre.leggauss(self.degree + 1)
        gx, gw = 0.5 * (gx + 1.0), 0.5 * gw
        object.__setattr__(self, "b", gw @ lagrange_basis(c, gx))

    @property
    def interior(self) -> int:
        """Number of collocation states per interval that are not mesh states."""
        return self.degree - 1 if self.name == "radau" else self.degree

    @property
    def order(self) -> int:
        """Classical order of the state at the mesh points (2d − 1 Radau IIA, 2d Gauss)."""
        return 2 * self.degree - 1 if self.name == "radau" else 2 * self.degree


def lagrange_basis(nodes: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Values of the Lagrange basis on ``nodes`` at the points ``tau``.

    Parameters
    ----------
    nodes : numpy.ndarray, shape (q,)
        Distinct interpolation nodes.
    tau : numpy.ndarray, shape (K,)
        Evaluation points (anywhere; outside the nodes' hull is extrapolation).

    Returns
    -------
    numpy.ndarray, shape (K, q)
        ``out[k, j] = ℓ_j(tau[k])``; rows sum to one.
    """
    nodes = np.asarray(nodes, dtype=float)
    tau = np.asarray(tau, dtype=float).reshape(-1)
    q = nodes.size
    out = np.ones((tau.size, q))
    for j in range(q):  # q ≤ 10: a loop over the basis, not over time
        for i in range(q):
            if i != j:
                out[:, j] *= (tau - nodes[i]) / (nodes[j] - nodes[i])
    return out


def _barycentric_weights(nodes: np.ndarray) -> np.ndarray:
    diff = nodes[:, None] - nodes[None, :]
    np.fill_diagonal(diff, 1.0)
    return 1.0 / diff.prod(axis=1)
