"""Projected value iteration in Taylor-coefficient form (an extension beyond the seed).

The projection option of the critic (:class:`symheli.critic.Sola`, ``projection_points``) grows the
weights by the least-squares projection of the Hamiltonian (23) on the basis over N fixed points in
a small box around the origin. As the box shrinks, that projection tends to the **Taylor
coefficients** of Ĥ: for a basis of all monomials of degree 2 … d in coordinates y = Y(x) (a
diffeomorphism near 0 with Y(0) = 0), the least-squares fit of Ĥ(x(y)) by those monomials on a box
of size δ differs from its Taylor coefficients of degree 2 … d by O(δ²). This module builds that
limit exactly, from the Taylor coefficients of the system (by CasADi AD at the origin), with no
points:

    Π_T Ĥ(Γ̂) = [ Ĥ(x(y); Γ̂) ]_{y^α, 2 ≤ |α| ≤ d},
    Ĥ = Q_y + ∇_yŴᵀ f_y − ¼ ∇_yŴᵀ C_y ∇_yŴ   (23 in y),  Ŵ = Σ_α Γ̂_α y^α (21),

with f_y = ∂Y/∂x · f, C_y = (∂Y/∂x g) R⁻¹ (∂Y/∂x g)ᵀ and Q_y = Q, all at x = x(y) and expanded to
the degrees Ĥ needs: f_y to d − 1, C_y to d − 2, Q_y to d. The inverse x(y) is expanded by the
fixed-Jacobian Newton iteration x_{k+1} = x_k − T⁻¹(Y(x_k) − y), x_0 = T⁻¹ y, T = ∂Y/∂x(0), which
gains one correct Taylor degree per iteration.

The weight flow Γ̂̇ = α_p Π_T Ĥ(Γ̂) is then the **Taylor (Al'brekht) hierarchy as value iteration**:
its degree-2 block is the Riccati differential equation Ṗ = Q₂ + AᵀP + PA − PC₀P of the
linearisation (it does not see the higher blocks), and the degree-k block, given the lower ones, is
linear in the degree-k weights with the closed-loop operator W_k ↦ ∇W_kᵀ(A − C₀P)y, stable once P is
stabilising. Its fixed point is the degree-d Taylor polynomial of the value function in y. Each
block's coefficients are polynomial in Γ̂ and are built here as SX with sparse tensor contractions,
so the compiled learning loop evaluates a few ten thousand operations per RK4 stage (the general
point projection of the same basis would need millions, ``docs/critic.md``).

Polynomials are dicts ``{α: coefficient}`` keyed by the sorted index tuple of the monomial
(``(0, 0, 3)`` is y₀² y₃), the order of :func:`symheli.basis.polynomial_basis`.

:func:`projection_fixed_point` solves Π_T Ĥ(Γ̂) = 0 offline by Newton's method: the weights the flow
converges to, computed without flying (the controller kind ``"albrekht"`` of :mod:`reference_ocp.gap`
flies them frozen).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .errors import ParameterError, ShapeError
from .system import ControlAffine

__all__ = ["TaylorModel", "monomials", "projection_fixed_point", "taylor_model", "taylor_projection"]

Poly = dict[tuple[int, ...], object]

#: Taylor coefficients of the system below this size (relative to the largest derivative of the same
#: entry) are dropped: they are round-off of the AD evaluation at the origin, not structure.
TAYLOR_DROP_TOLERANCE: float = 1e-13


def monomials(n: int, lo: int, hi: int) -> list[tuple[int, ...]]:
    """Index tuples of all monomials of degree lo … hi in n variables, in :func:`polynomial_basis` order."""
    return [idx for d in range(lo, hi + 1) for idx in itertools.combinations_with_replacement(range(n), d)]


@dataclass(frozen=True)
class TaylorModel:
    """Taylor polynomials at y = 0 of the system in the coordinates y = Y(x) (numeric, exact AD).

    Attributes
    ----------
    n, degree : int
        State size and the degree d of the basis the model serves (f_y to d − 1, C_y to d − 2,
        Q_y to d).
    f : list of Poly
        f_y,k(y) = Σ_α f[k][α] y^α, degrees 1 … d − 1.
    C : dict of (k, l) -> Poly
        The nonzero entries of C_y(y) = g_y R⁻¹ g_yᵀ, degrees 0 … d − 2.
    Q : Poly
        Q_y(y), degrees 2 … d (Q(0) = 0 and ∇Q(0) = 0 are required).
    """

    n: int
    degree: int
    f: list[Poly] = field(repr=False)
    C: dict[tuple[int, int], Poly] = field(repr=False)
    Q: Poly = field(repr=False)


def _taylor(expr: ca.SX, y: ca.SX, lo: int, hi: int) -> list[Poly]:
    """Taylor coefficients at y = 0 of each entry of ``expr`` for the degrees lo … hi (exact AD).

    The coefficient of y^α is ∂^α h(0) / α! (α! = Π_i α_i!). The k-th derivative is the vectorised
    Jacobian of the (k − 1)-th, so its flat index is e + m·i₁ + m·n·i₂ + …: a Fortran-order array
    D[e, i₁, …, i_k], symmetric in the i's.
    """
    n = y.numel()
    flat = ca.vec(expr)
    m = flat.numel()
    derivs = [flat]
    for _ in range(hi):
        derivs.append(ca.vec(ca.jacobian(derivs[-1], y)))
    fn = ca.Function("taylor_derivatives", [y], [derivs[k] for k in range(lo, hi + 1)])
    vals = [np.array(v).ravel() for v in fn.call([np.zeros(n)])]
    arrays = [vk.reshape((m,) + (n,) * k, order="F") for k, vk in zip(range(lo, hi + 1), vals, strict=True)]
    # per entry, relative to its largest derivative of any order: round-off of the AD evaluation
    # (e.g. 1e-19 third derivatives of an exactly quadratic cost) is not kept as structure
    scale = np.max([np.abs(D.reshape(m, -1)).max(axis=1) for D in arrays], axis=0)
    out: list[Poly] = [{} for _ in range(m)]
    for k, D in zip(range(lo, hi + 1), arrays, strict=True):
        for idx in itertools.combinations_with_replacement(range(n), k):
            alpha_fact = float(np.prod([math.factorial(c) for c in np.bincount(idx, minlength=n)])) if k else 1.0
            col = D[(slice(None), *idx)]
            for e in np.flatnonzero(np.abs(col) > TAYLOR_DROP_TOLERANCE * scale):
                out[e][idx] = float(col[e]) / alpha_fact
    return out


def _check_coordinates(coordinates: ca.SX, x: ca.SX) -> tuple[ca.Function, np.ndarray]:
    n = x.numel()
    if not isinstance(coordinates, ca.SX) or coordinates.shape != (n, 1):
        raise ShapeError(f"coordinates must be an SX column of {n} entries; got {getattr(coordinates, 'shape', None)}")
    foreign = [s.name() for s in ca.symvar(coordinates) if not ca.depends_on(x, s)]
    if foreign:
        raise ShapeError(f"coordinates may depend only on the state x; they depend on {foreign}")
    Yf = ca.Function("taylor_coordinates", [x], [coordinates])
    y0 = np.array(Yf(np.zeros(n))).ravel()
    if np.abs(y0).max() > 1e-12:
        raise ParameterError(f"coordinates must vanish at x = 0 (Y(0) = 0); got max|Y(0)| = {np.abs(y0).max():.3g}")
    T = np.array(ca.Function("T", [x], [ca.jacobian(coordinates, x)])(np.zeros(n)))
    cond = np.linalg.cond(T)
    if not np.isfinite(cond) or cond > 1e12:
        raise ParameterError(f"coordinates must be a local diffeomorphism: cond(∂Y/∂x(0)) = {cond:.3g} > 1e12")
    return Yf, T


def taylor_model(
    system: ControlAffine, degree: int, coordinates: ca.SX | None = None, p0: np.ndarray | None = None
) -> TaylorModel:
    """The Taylor polynomials of ``system`` in the coordinates y = Y(x) that Π_T Ĥ of degree d needs.

    Parameters
    ----------
    system : ControlAffine
        ẋ = f(x, p) + g(x, p) u, cost Q(x, p) + uᵀRu (11), with f(0) = 0, Q(0) = 0, ∇Q(0) = 0.
    degree : int
        d ≥ 2, the largest degree of the basis.
    coordinates : casadi.SX, optional
        Y(x), an (n, 1) SX expression of ``system.x`` with Y(0) = 0 and ∂Y/∂x(0) invertible
        (default: y = x).
    p0 : array_like, optional
        The parameter at which the system is expanded (default zeros); the caller asserts the
        system does not depend on p there.

    Returns
    -------
    TaylorModel
    """
    if isinstance(degree, bool) or not isinstance(degree, int) or degree < 2:
        raise ParameterError(f"degree must be an integer >= 2; got {degree!r}")
    x, n = system.x, system.n
    Y = x if coordinates is None else coordinates
    Yf, T = _check_coordinates(Y, x)
    p0 = np.zeros(system.np) if p0 is None else np.asarray(p0, dtype=float).reshape(system.np)
    y = ca.SX.sym("y", n)
    Tinv = ca.DM(np.linalg.inv(T))
    X = Tinv @ y
    for _ in range(degree - 1):  # fixed-Jacobian Newton: one correct Taylor degree of x(y) per step
        X = X - Tinv @ (Yf(X) - y)
    DY = ca.Function("dY", [x], [ca.jacobian(Y, x)])(X)
    fx = ca.Function("f", [x, system.p], [system.f])(X, p0)
    gx = ca.Function("g", [x, system.p], [system.g])(X, p0)
    Qx = ca.Function("Q", [x, system.p], [system.Q])(X, p0)
    gy = DY @ gx
    f_poly = _taylor(DY @ fx, y, 1, degree - 1)
    f0 = np.array(ca.Function("f0", [x, system.p], [system.f])(np.zeros(n), p0)).ravel()
    if np.abs(f0).max() > 1e-12:
        raise ParameterError(f"the origin must be an equilibrium: max|f(0)| = {np.abs(f0).max():.3g}")
    C_flat = _taylor(gy @ ca.DM(system.R_inv) @ gy.T, y, 0, degree - 2)
    C = {(e % n, e // n): c for e, c in enumerate(C_flat) if c}
    (Q_poly,) = _taylor(Qx, y, 0, degree)
    low = {a: c for a, c in Q_poly.items() if len(a) < 2}
    if low:
        raise ParameterError(f"the state cost must vanish to second order at 0 (Q(0) = 0, ∇Q(0) = 0); got {low}")
    return TaylorModel(n=n, degree=degree, f=f_poly, C=C, Q=Q_poly)


def _grad_matrices(basis: list[tuple[int, ...]], n: int, d: int) -> tuple[list[tuple[int, ...]], list[dict]]:
    """∂Ŵ/∂y_k = Σ_m (D_k Γ̂)_m y^m as sparse maps: the monomials m of degree 1 … d − 1 and, per k,
    {(m index, Γ index): count}."""
    lower = monomials(n, 1, d - 1)
    pos = {m: i for i, m in enumerate(lower)}
    D: list[dict] = [{} for _ in range(n)]
    for j, a in enumerate(basis):
        for k in set(a):
            i = a.index(k)
            D[k][(pos[a[:i] + a[i + 1 :]], j)] = float(a.count(k))
    return lower, D


def taylor_projection(model: TaylorModel, Gamma: ca.SX, basis: list[tuple[int, ...]] | None = None) -> ca.SX:
    """Π_T Ĥ(Γ̂): the Taylor coefficients of degree 2 … d of the Hamiltonian (23) in y, as SX of Γ̂.

    Parameters
    ----------
    model : TaylorModel
        From :func:`taylor_model`.
    Gamma : casadi.SX
        The weights of the monomials ``basis`` (default: all monomials of degree 2 … d in
        :func:`~symheli.basis.polynomial_basis` order), shape (L, 1).
    basis : list of tuple, optional
        The monomials' index tuples.

    Returns
    -------
    casadi.SX
        (L, 1): the coefficient of y^α of Q_y + ∇Ŵᵀf_y − ¼∇ŴᵀC_y∇Ŵ for each α of the basis, with
        Ŵ = Σ_α Γ̂_α y^α. Terms of degree ≥ d + 1 are truncated, which is the projection.

    Notes
    -----
    Built as b + Ψ Γ̂ − Σ_a [u_a(y)²] with numeric b (the coefficients of Q_y) and sparse Ψ (those of
    ∇Ŵᵀf_y, linear in Γ̂), and u_a = c_aᵀ∇Ŵ/2 for the factorisation C₀ = Σ_a c_a c_aᵀ of the
    constant part of C_y (its coefficients D Γ̂ are linear in Γ̂, the square costs one multiply-add
    per pair of monomials of degrees summing to ≤ d). The non-constant part of C_y, if any, is
    expanded term by term.
    """
    n, d = model.n, model.degree
    basis = monomials(n, 2, d) if basis is None else list(basis)
    L = len(basis)
    if Gamma.shape != (L, 1):
        raise ShapeError(f"Gamma must have shape ({L}, 1); got {Gamma.shape}")
    if any(len(a) < 2 or len(a) > d for a in basis) or len(set(basis)) != L:
        raise ParameterError(f"the basis monomials must be distinct, of degrees 2 … {d}")
    out = {a: i for i, a in enumerate(basis)}
    lower, D = _grad_matrices(basis, n, d)
    b = np.zeros(L)
    for a, c in model.Q.items():
        if a in out:
            b[out[a]] += c
    # ∇Ŵᵀ f_y: linear in Γ̂
    Psi: dict[tuple[int, int], float] = {}
    for k in range(n):
        for (mi, j), cnt in D[k].items():
            m = lower[mi]
            for beta, c in model.f[k].items():
                key = tuple(sorted(m + beta))
                if key in out:
                    Psi[(out[key], j)] = Psi.get((out[key], j), 0.0) + cnt * c
    rows, cols = zip(*Psi.keys(), strict=True) if Psi else ((), ())
    Psi_dm = ca.DM.triplet(list(rows), list(cols), ca.DM(list(Psi.values())), L, L)
    res = ca.DM(b) + ca.mtimes(Psi_dm, Gamma)
    # −¼ ∇Ŵᵀ C₀ ∇Ŵ = −Σ_a u_a², u_a = c_aᵀ∇Ŵ / 2
    C0 = np.zeros((n, n))
    for (k, l), poly in model.C.items():
        C0[k, l] = poly.get((), 0.0)
    C0 = (C0 + C0.T) / 2
    lam, V = np.linalg.eigh(C0)
    keep = lam > 1e-12 * max(lam.max(), 0.0) if lam.size and lam.max() > 0 else np.zeros(n, bool)
    quad: list[list] = [[] for _ in range(L)]
    deg = [len(m) for m in lower]
    for lam_a, c_a in zip(lam[keep], V[:, keep].T, strict=True):
        c_a = np.where(np.abs(c_a) > 1e-14, c_a, 0.0) * np.sqrt(lam_a) / 2
        U: dict[tuple[int, int], float] = {}
        for k in np.flatnonzero(c_a):
            for (mi, j), cnt in D[k].items():
                U[(mi, j)] = U.get((mi, j), 0.0) + c_a[k] * cnt
        if not U:
            continue
        r_, c_ = zip(*U.keys(), strict=True)
        u = ca.mtimes(ca.DM.triplet(list(r_), list(c_), ca.DM(list(U.values())), len(lower), L), Gamma)
        u2 = 2 * u
        used = sorted({mi for mi, _ in U})
        for x1, m1 in enumerate(used):
            for m2 in used[x1:]:
                if deg[m1] + deg[m2] > d:
                    continue
                key = tuple(sorted(lower[m1] + lower[m2]))
                if key in out:
                    quad[out[key]].append(u[m1] * (u[m1] if m1 == m2 else u2[m2]))
    # the non-constant part of C_y (zero when g_y is constant): expanded term by term
    higher = {kl: {a: c for a, c in poly.items() if a} for kl, poly in model.C.items()}
    if any(higher.values()):
        gsx = []
        for k in range(n):
            poly: Poly = {}
            for (mi, j), cnt in D[k].items():
                poly[lower[mi]] = poly.get(lower[mi], 0) + cnt * Gamma[j]
            gsx.append(poly)
        for (k, l), poly in higher.items():
            for beta, c in poly.items():
                for m1, v1 in gsx[k].items():
                    for m2, v2 in gsx[l].items():
                        key = tuple(sorted(beta + m1 + m2))
                        if key in out:
                            quad[out[key]].append((0.25 * c) * (v1 * v2))
    neg = ca.vertcat(*[ca.sum1(ca.vertcat(*q)) if q else ca.SX(0) for q in quad])
    return res - neg


def projection_fixed_point(
    projection: ca.Function, *, weights0: np.ndarray | None = None, rtol: float = 1e-12, max_iter: int = 30
) -> np.ndarray:
    """The weights Γ̂ at which a projection term Π Ĥ(Γ̂) vanishes, by Newton's method (offline).

    For the Taylor-coefficient projection of degree d (:func:`taylor_projection`, the critic's
    ``Sola.projection``) this is the degree-d Taylor (Al'brekht) polynomial of the value in the basis'
    coordinates, the fixed point of the weight flow Γ̂̇ = α_p Π_T Ĥ(Γ̂): its degree-2 block solves the
    CARE of the linearisation, and each higher block the linear equation of its degree given the lower
    ones. Newton on the quadratic block is Kleinman's iteration (one Newton step is one Kleinman step),
    so it converges to the stabilising solution from a start whose law stabilises the linearisation —
    Γ̂ = 0 for a stable linearisation such as the helicopter's backstepping loop.

    Parameters
    ----------
    projection : casadi.Function
        ``Gamma (L, 1) -> Pi_H (L, 1)``, differentiable (its Jacobian is taken by CasADi AD).
    weights0 : array_like, optional
        Start of the iteration (default zeros).
    rtol : float
        Stop when the step is ≤ rtol·‖Γ̂‖.
    max_iter : int
        Newton steps at most; if the step has not reached ``rtol`` by then (round-off), the iterate is
        accepted only when its residual ‖Π Ĥ‖ is ≤ 1e-10 max(1, ‖Π Ĥ(Γ̂₀)‖).

    The zero returned is checked to be an attractor of the flow Γ̂̇ = α_p Π Ĥ(Γ̂) (every eigenvalue of
    ∂Π/∂Γ̂ with negative real part; for the Taylor projection this is the stabilising Riccati solution
    in the quadratic block): Newton can reach another zero from a non-stabilising start.

    Returns
    -------
    ndarray
        Γ̂ (L,).

    Raises
    ------
    ParameterError
        If ``projection`` is not a one-input, one-output Function of matching sizes, or Newton does
        not converge (a singular Jacobian, a non-finite step, or ``max_iter`` steps without reaching
        ``rtol`` and a final residual that is not small), or reaches a zero that is not an attractor.
    """
    if not isinstance(projection, ca.Function) or projection.n_in() != 1 or projection.n_out() != 1:
        raise ParameterError(f"projection must be a casadi.Function Gamma -> Pi_H; got {projection!r}")
    L = projection.size1_in(0)
    if projection.size_in(0) != (L, 1) or projection.size_out(0) != (L, 1):
        raise ParameterError(
            f"projection must map (L, 1) to (L, 1); got {projection.size_in(0)} -> {projection.size_out(0)}"
        )
    G = ca.SX.sym("G", L)
    pi = projection(G)
    F = ca.Function("projection_newton", [G], [pi, ca.jacobian(pi, G)])
    Gv = np.zeros(L) if weights0 is None else np.asarray(weights0, dtype=float).reshape(L)
    r0 = None
    for _ in range(max_iter):
        r, J = (np.array(a) for a in F(Gv))
        r = r.ravel()
        r0 = np.linalg.norm(r) if r0 is None else r0
        try:
            dx = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            raise ParameterError("projection_fixed_point: the Jacobian of the projection is singular") from None
        if not np.isfinite(dx).all():
            raise ParameterError("projection_fixed_point: a Newton step is not finite")
        Gv = Gv + dx
        if np.linalg.norm(dx) <= rtol * max(np.linalg.norm(Gv), 1e-300):
            break
    else:
        res = float(np.linalg.norm(np.array(F(Gv)[0]).ravel()))
        if not np.isfinite(res) or res > 1e-10 * max(r0, 1.0):
            raise ParameterError(
                f"projection_fixed_point: Newton did not converge in {max_iter} steps (residual {res:.3g})"
            )
    # the flow's attractor: every eigenvalue of ∂Π/∂Γ̂ in the open left half-plane (for the Taylor
    # projection: the quadratic block's closed loop is stable, i.e. the stabilising Riccati solution)
    growth = float(np.max(np.linalg.eigvals(np.array(F(Gv)[1])).real))
    if not growth < 0:
        raise ParameterError(
            f"projection_fixed_point: Newton reached a zero that is not an attractor of the flow "
            f"(max Re eig ∂Π/∂Γ̂ = {growth:.3g} >= 0: not the stabilising solution); start from stabilising weights"
        )
    return Gv
