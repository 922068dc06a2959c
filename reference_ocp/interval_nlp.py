"""The collocation NLP assembled from compiled per-interval derivative pieces.

IPOPT needs, at every iteration, the objective and constraints, the gradient
of the objective, the constraint Jacobian and the Hessian of the Lagrangian
σ f + λᵀ g. On a direct-collocation mesh each of these is a sum (or a
stacking) of the same per-interval quantity evaluated on N intervals: the
interval Function's constraints g_k and cost c_k, ∂g_k/∂v_k, ∂c_k/∂v_k and
∇²_{v_k}(σ c_k + λ_kᵀ g_k), where v_k = (x_{k,0}, interior states, x_{k+1,0} or
x_{k,d}, controls) are the interval's variables. So instead of letting CasADi
differentiate the whole NLP (expensive to build when expanded, slow to run
through an MX ``map`` when not), this module

1. expands the interval Function to SX and forms those four pieces
   symbolically (small: one interval);
2. compiles each to C once (:func:`symheli.compiled.compile_function`, cached on
   disk by a digest of the generated source) and keeps the loaded Functions in
   a per-process table keyed by a digest of the interval Function, so that the
   error-estimate problems (bisected mesh, doubled horizon) and any new mesh of
   the same problem reuse them without regenerating anything;
3. evaluates each piece on all intervals with one ``map`` and scatters the
   interval blocks into the NLP's sparse Jacobian and (upper-triangular)
   Hessian with one constant sparse matrix product each; the overlapping mesh
   states x_k (end of interval k−1, start of interval k) get the sum of the two
   contributions.

The assembled Functions are passed to ``nlpsol`` as ``grad_f``, ``jac_g`` and
``hess_lag``. The NLP's own f and g are the ``map`` of the compiled
constraint/cost piece, which carries its reverse derivative in the same library
(``nlpsol`` always differentiates its oracle once, when it builds the multiplier
Function; a compiled Function without derivatives would not allow it). The
multipliers of the NLP parameters (x0, t0, p), from which the value gradient
∂W/∂x0 is read, come from a fifth piece, ∂(σ c_k + λ_kᵀ g_k)/∂(x_{k,0}, t_k, p),
evaluated after the solve (``calc_lam_p`` is off).

:func:`assemble_stagewise_nlp` assembles the same NLP in the stage-wise layout
that fatrop's Riccati recursion needs (measured, not the default: see
docs/benchmarks.md).
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sps

from symheli.compiled import CompilerUnavailableError, compile_function

__all__ = [
    "AssembledNLP",
    "IntervalPieces",
    "StagewiseNLP",
    "assemble_nlp",
    "assemble_stagewise_nlp",
    "clear_loaded_pieces",
    "interval_pieces",
    "mesh_parameters",
]

#: Optimisation level of the compiled pieces. -O1 is the measured compromise on the
#: helicopter problem (docs/benchmarks.md): -O2 compiles the Hessian piece ~1.6× slower
#: for no measurable gain in a solve.
COMPILE_FLAGS: tuple[str, ...] = ("-O1",)

_TABLE: dict[str, object] = {}
_LOCK = threading.Lock()


@dataclass(frozen=True)
class IntervalPieces:
    """Per-interval callbacks of the collocation NLP (SX-expanded, compiled if possible).

    Attributes
    ----------
    eval : casadi.Function
        ``(v, q) -> (g, c)``: constraints g_k (defects, then continuity) and cost c_k
        (compiled with its reverse derivative ``adj1_…``, so CasADi can differentiate through it).
    eval_sx : casadi.Function
        The same as ``eval``, in SX (never compiled: nlpsol differentiates it).
    grad : casadi.Function
        ``(v, q) -> (c, dc)``: the cost and its dense gradient ∂c_k/∂v_k.
    jac : casadi.Function
        ``(v, q) -> (g, J)``: the constraints and the nonzeros of ∂g_k/∂v_k.
    hess : casadi.Function
        ``(v, q, lam, sigma) -> H``: nonzeros of the upper triangle of ∇²_v(σ c_k + λᵀ g_k).
    sens : casadi.Function
        ``(v, q, lam, sigma) -> s``: ∂(σ c_k + λᵀ g_k)/∂(x_{k,0}, t_k, p).
    jac_sparsity, hess_sparsity : casadi.Sparsity
        Patterns of the local Jacobian (ng × nv) and upper-triangular Hessian (nv × nv).
    compiled : bool
        True if the Functions run compiled C, False if they run in CasADi's SX
        virtual machine (no C compiler available).
    digest : str
        Content digest of the expanded interval Function (the table key).
    """

    eval: ca.Function
    eval_sx: ca.Function
    grad: ca.Function
    jac: ca.Function
    hess: ca.Function
    sens: ca.Function
    jac_sparsity: ca.Sparsity
    hess_sparsity: ca.Sparsity
    compiled: bool
    digest: str


def clear_loaded_pieces() -> None:
    """Forget the pieces loaded in this process (the on-disk cache is kept): as in a new process."""
    with _LOCK:
        _TABLE.clear()


def loaded(key: str, build: Callable[[], object]) -> object:
    """The object stored under ``key`` in this process's table of loaded pieces, built once by ``build()``.

    Also used for other compiled Functions of the NLP's solvers (the Newton–Riccati stage
    steps), so that :func:`clear_loaded_pieces` makes a build measure what a new process pays.
    """
    with _LOCK:
        hit = _TABLE.get(key)
        if hit is None:
            hit = _TABLE[key] = build()
        return hit


def interval_pieces(interval: ca.Function, n: int, *, compile: bool = True) -> IntervalPieces:
    """Expand, differentiate and (if ``compile``) compile the pieces of one interval Function.

    Parameters
    ----------
    interval : casadi.Function
        The interval Function of :class:`~reference_ocp.collocation.CollocationOCP`, inputs
        (xa, Xi, xb, U, t, h, p), outputs (defect, continuity, cost).
    n : int
        State dimension (the size of xa).
    compile : bool
        Compile to C (cached on disk); if False, or if no C compiler works, the SX
        Functions are used as they are.

    Returns
    -------
    IntervalPieces
        From the per-process table if the same interval was prepared before.
    """
    ie = interval.expand()
    # the digest is of the content only: the same interval under another problem's name (the
    # error-estimate problems, a refined mesh) shares the pieces
    sx_in = ie.sx_in()
    ie = ca.Function("interval", sx_in, ie.call(sx_in), ie.name_in(), ie.name_out())
    key = hashlib.sha256((ie.serialize() + f"\0{compile}\0{' '.join(COMPILE_FLAGS)}").encode()).hexdigest()[:24]
    with _LOCK:
        hit = _TABLE.get(key)
        if hit is not None:
            return hit
        pieces = _build(ie, n, key, compile)
        _TABLE[key] = pieces
        return pieces


def _build(ie: ca.Function, n: int, key: str, compile: bool) -> IntervalPieces:
    xa, Xi, xb, U, tk, h, p = ie.sx_in()
    v = ca.vertcat(ca.vec(xa), ca.vec(Xi), ca.vec(xb), ca.vec(U))
    q = ca.vertcat(tk, h, p)
    defect, cont, cost = ie(xa, Xi, xb, U, tk, h, p)
    g = ca.vertcat(ca.vec(defect), ca.vec(cont))
    lam = ca.SX.sym("lam", g.numel())
    sigma = ca.SX.sym("sigma")
    lag = sigma * cost + ca.dot(lam, g)
    J = ca.jacobian(g, v)
    H = ca.triu(ca.hessian(lag, v)[0])
    sens = ca.gradient(lag, ca.vertcat(xa, tk, p))
    tag = f"ocp_iv_{key[:12]}"
    fns = [
        ca.Function(f"{tag}_eval", [v, q], [g, cost], ["v", "q"], ["g", "c"]),
        ca.Function(f"{tag}_grad", [v, q], [cost, ca.densify(ca.gradient(cost, v))], ["v", "q"], ["c", "dc"]),
        ca.Function(f"{tag}_jac", [v, q], [g, _nonzeros(J)], ["v", "q"], ["g", "J"]),
        ca.Function(f"{tag}_hess", [v, q, lam, sigma], [_nonzeros(H)], ["v", "q", "lam", "sigma"], ["H"]),
        ca.Function(f"{tag}_sens", [v, q, lam, sigma], [ca.densify(sens)], ["v", "q", "lam", "sigma"], ["s"]),
    ]
    eval_sx = fns[0]
    # the eval piece carries its reverse derivative in the same library (``adj1_<name>``, the
    # name CasADi's external looks up): nlpsol differentiates its oracle f, g once when it is
    # built, so the NLP's f and g can then run compiled too
    rev = eval_sx.reverse(1)
    rev = ca.Function(f"adj1_{eval_sx.name()}", rev.sx_in(), rev.call(rev.sx_in()), rev.name_in(), rev.name_out())
    extras: list[tuple[ca.Function, ...]] = [(rev,)] + [()] * (len(fns) - 1)
    compiled = False
    if compile:
        try:
            # gcc runs in subprocesses: compile the pieces concurrently
            with ThreadPoolExecutor(max_workers=len(fns)) as pool:
                fns = list(pool.map(lambda fe: compile_function(fe[0], flags=COMPILE_FLAGS, extra=fe[1]),
                                    zip(fns, extras, strict=True)))
            compiled = True
        except CompilerUnavailableError:
            compiled = False
    return IntervalPieces(fns[0], eval_sx, *fns[1:], J.sparsity(), H.sparsity(), compiled, key)


def terminal_expression(terminal_cost: ca.Function, n: int, npar: int) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """SX symbols (x, t, p) and the expanded expression Φ(x[, t[, p]]) of a terminal cost."""
    xs, ts, ps = ca.SX.sym("x", n), ca.SX.sym("t"), ca.SX.sym("p", npar)
    out = terminal_cost(*[xs, ts, ps][: terminal_cost.n_in()])
    return xs, ts, ps, (out[0] if isinstance(out, (list, tuple)) else out)


def _terminal_pieces(terminal_cost: ca.Function, n: int, npar: int, name: str) -> tuple[ca.Function, ca.Sparsity]:
    """``(x, t, p) -> (Φ, ∇_xΦ, nonzeros of triu ∇²_xΦ, ∇_(t,p)Φ)`` and the Hessian's pattern."""
    xs, ts, ps, phi = terminal_expression(terminal_cost, n, npar)
    Hphi = ca.triu(ca.hessian(phi, xs)[0])
    fn = ca.Function(name, [xs, ts, ps], [phi, ca.densify(ca.gradient(phi, xs)), _nonzeros(Hphi),
                                          ca.densify(ca.gradient(phi, ca.vertcat(ts, ps)))])
    return fn, Hphi.sparsity()


def _nonzeros(M: ca.SX) -> ca.SX:
    """The structural nonzeros of M as a dense column (column-major order)."""
    nz = M.nonzeros()
    return ca.vertcat(*nz) if nz else ca.SX(0, 1)


def mesh_parameters(mesh: np.ndarray) -> np.ndarray:
    """The mesh as NLP parameters: (τ_0 … τ_{N−1}, h_0 … h_{N−1}, T), appended to P = (x0, t0, p).

    :func:`assemble_nlp` and :class:`~reference_ocp.newton_kkt.NewtonKKT` take the interval start
    times τ_k, lengths h_k = τ_{k+1} − τ_k and the horizon T as parameters, so that one assembled NLP
    (and its IPOPT solver) serves every mesh with the same number of intervals: the arithmetic is
    that of constant breakpoints (t_k = t0 + τ_k, the same h_k), so the solutions are the same.
    """
    mesh = np.asarray(mesh, dtype=float).reshape(-1)
    return np.concatenate([mesh[:-1], np.diff(mesh), mesh[-1:]])


@dataclass(frozen=True)
class AssembledNLP:
    """The NLP of one mesh, ready for ``nlpsol``.

    Attributes
    ----------
    nlp : dict
        ``{"x", "p", "f", "g"}`` (MX; f and g from the ``map`` of the eval piece); the parameter
        vector is P = (x0, t0, p, :func:`mesh_parameters`), so the NLP serves any mesh of N intervals.
    callbacks : dict
        ``{"grad_f", "jac_g", "hess_lag"}`` nlpsol options.
    lagrangian_p_gradient : casadi.Function
        ``(w, P, sigma, lam_g) -> ∂(σ f + λᵀ g)/∂(x0, t0, p)`` (the mesh parameters of P excluded).
    """

    nlp: dict
    callbacks: dict
    lagrangian_p_gradient: ca.Function


def assemble_nlp(
    pieces: IntervalPieces,
    *,
    n: int,
    m: int,
    degree: int,
    interior: int,
    n_cont: int,
    npar: int,
    mesh: np.ndarray,
    terminal_cost: ca.Function | None,
    name: str,
) -> AssembledNLP:
    """Assemble f, g, ∇f, ∂g/∂w and the upper triangle of ∇²(σ f + λᵀ g) on ``mesh``.

    The decision vector and constraint order are those of
    :class:`~reference_ocp.collocation.CollocationOCP`: w = (vec X_mesh, vec X_interior,
    vec U), g = (all defects, all continuity conditions).
    """
    N = mesh.size - 1
    d = degree
    a, b, c = n * N, n * interior * N, m * d * N
    nw = a + b + c
    nd = n * d  # defect rows per interval
    ng_loc = nd + n_cont
    ng = ng_loc * N
    w = ca.MX.sym("w", nw)
    nP = n + 1 + npar
    P = ca.MX.sym("P", nP + 2 * N + 1)  # (x0, t0, p, mesh_parameters(mesh))
    sigma = ca.MX.sym("sigma")
    lam_g = ca.MX.sym("lam_g", ng)
    x0, t0, p = P[:n], P[n], P[n + 1 : nP]
    tau, hk, T = P[nP : nP + N], P[nP + N : nP + 2 * N], P[nP + 2 * N]
    Xm = ca.reshape(w[:a], n, N)
    Xi = ca.reshape(w[a : a + b], n * interior, N) if interior else ca.MX(0, N)
    Uc = ca.reshape(w[a + b :], m * d, N)
    V = ca.vertcat(ca.horzcat(x0, Xm[:, : N - 1]), Xi, Xm, Uc)
    Q = ca.vertcat(t0 + tau.T, hk.T, ca.repmat(p, 1, N))
    lam_parts = [ca.reshape(lam_g[: nd * N], nd, N)]
    if n_cont:
        lam_parts.append(ca.reshape(lam_g[nd * N :], n_cont, N))
    LAM = ca.vertcat(*lam_parts)

    # local -> global index maps (variables: -1 = the parameter x0; constraints)
    k = np.arange(N)
    iv = np.concatenate([
        n * (k[None, :] - 1) + np.arange(n)[:, None],
        a + n * interior * k[None, :] + np.arange(n * interior)[:, None],
        n * k[None, :] + np.arange(n)[:, None],
        a + b + m * d * k[None, :] + np.arange(m * d)[:, None],
    ])
    iv[:n, 0] = -1
    ig = np.concatenate([nd * k[None, :] + np.arange(nd)[:, None],
                         nd * N + n_cont * k[None, :] + np.arange(n_cont)[:, None]])

    # terminal cost Φ(x_N, t0 + T, p), expanded (small)
    term = _terminal_pieces(terminal_cost, n, npar, f"{name}_terminal") if terminal_cost is not None else None
    xN = Xm[:, N - 1]
    tN = t0 + T

    # f and g: the map of the eval piece (compiled with its reverse derivative, which nlpsol
    # needs to build its multiplier Function; the SX piece when nothing is compiled)
    g_all, c_all = pieces.eval.map(N)(V, Q)
    f = ca.sum2(c_all)
    if term is not None:
        f = f + term[0](xN, tN, p)[0]
    g = ca.vertcat(ca.vec(g_all[:nd, :]), ca.vec(g_all[nd:, :]))

    # ∇f: dense, overlaps summed
    c_j, dc_all = pieces.grad.map(N)(V, Q)
    rows = [iv.T.ravel()] + ([np.arange(a - n, a)] if term is not None else [])
    grad_stack = [ca.vec(dc_all)] + ([term[0](xN, tN, p)[1]] if term is not None else [])
    S_grad, _ = _scatter(np.concatenate(rows), None, nw, 1)
    grad = ca.mtimes(S_grad, ca.vertcat(*grad_stack))
    f_j = ca.sum2(c_j) + (term[0](xN, tN, p)[0] if term is not None else 0)

    # ∂g/∂w
    g_j, J_all = pieces.jac.map(N)(V, Q)
    jr, jc = (np.asarray(x, dtype=np.int64) for x in pieces.jac_sparsity.get_triplet())
    S_J, spJ = _scatter(ig[jr[None, :], k[:, None]].ravel(), iv[jc[None, :], k[:, None]].ravel(), ng, nw)
    jac = ca.MX(spJ, ca.mtimes(S_J, ca.vec(J_all)))
    g_jac = ca.vertcat(ca.vec(g_j[:nd, :]), ca.vec(g_j[nd:, :]))

    # upper triangle of ∇²(σ f + λᵀ g), overlaps summed
    hr, hc = (np.asarray(x, dtype=np.int64) for x in pieces.hess_sparsity.get_triplet())
    Hr = iv[hr[None, :], k[:, None]].ravel()
    Hc = iv[hc[None, :], k[:, None]].ravel()
    H_all = pieces.hess.map(N)(V, Q, LAM, sigma)
    stack = [ca.vec(H_all)]
    if term is not None:
        tr, tc = term[1].get_triplet()
        Hr = np.concatenate([Hr, a - n + np.asarray(tr, dtype=np.int64)])
        Hc = np.concatenate([Hc, a - n + np.asarray(tc, dtype=np.int64)])
        stack.append(sigma * term[0](xN, tN, p)[2])
    keep = (Hr >= 0) & (Hc >= 0)
    lo, hi = np.minimum(Hr, Hc), np.maximum(Hr, Hc)
    S_H, spH = _scatter(np.where(keep, lo, -1), np.where(keep, hi, -1), nw, nw)
    hess = ca.MX(spH, ca.mtimes(S_H, ca.vertcat(*stack)))

    # ∂(σ f + λᵀ g)/∂(x0, t0, p)
    s_all = pieces.sens.map(N)(V, Q, LAM, sigma)
    dP = [s_all[:n, 0], ca.sum2(s_all[n : n + 1, :]), ca.sum2(s_all[n + 1 :, :])]
    if term is not None:
        tp = sigma * term[0](xN, tN, p)[3]
        dP[1] = dP[1] + tp[0]
        if npar:
            dP[2] = dP[2] + tp[1:]
    return AssembledNLP(
        nlp={"x": w, "p": P, "f": f, "g": g},
        callbacks={
            "grad_f": ca.Function(f"{name}_grad_f", [w, P], [f_j, grad], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function(f"{name}_jac_g", [w, P], [g_jac, jac], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function(f"{name}_hess_lag", [w, P, sigma, lam_g], [hess],
                                    ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]),
        },
        lagrangian_p_gradient=ca.Function(f"{name}_lag_p", [w, P, sigma, lam_g], [ca.vertcat(*dP)],
                                          ["x", "p", "lam_f", "lam_g"], ["grad_p"]),
    )


def _scatter(rows: np.ndarray, cols: np.ndarray | None, nrow: int, ncol: int) -> tuple[ca.DM, ca.Sparsity]:
    """Constant 0/1 matrix S with S @ (stacked local values) = global nonzeros (duplicates summed).

    ``rows``/``cols`` give the global entry of each local value (−1: dropped, a parameter).
    Returns S (nnz × len(rows)) and the global sparsity (column-major nonzero order).
    """
    cols = np.zeros_like(rows) if cols is None else cols
    keep = (rows >= 0) & (cols >= 0)
    key = cols * nrow + rows
    uniq, inv = np.unique(key[keep], return_inverse=True)
    src = np.flatnonzero(keep)
    S = sps.csc_matrix((np.ones(src.size), (inv, src)), shape=(uniq.size, rows.size))
    S.sum_duplicates()
    sp = ca.Sparsity.triplet(nrow, ncol, (uniq % nrow).tolist(), (uniq // nrow).tolist())
    Sdm = ca.DM(ca.Sparsity(S.shape[0], S.shape[1], S.indptr.tolist(), S.indices.tolist()), S.data.tolist())
    return Sdm, sp


@dataclass(frozen=True)
class StagewiseNLP:
    """The same NLP in the stage-wise layout of structure-exploiting solvers (fatrop).

    Stage k < N has the state x_k (n) and the "controls" u_k = (interior states, a copy
    x̂_{k+1} of the end-of-interval state, controls) — exactly the interval's variables
    v_k = (x_k, u_k) — with the gap-closing constraint x_{k+1} − x̂_{k+1} = 0 followed by
    the interval's constraints g_k (stage 0 also x_0 − x0 = 0); stage N has x_N only.
    The copy makes the Hessian block-diagonal by stage, which the Riccati recursion needs;
    the optimum is that of :func:`assemble_nlp` (the copy equals x_{k+1}).

    Attributes
    ----------
    nlp, callbacks, lagrangian_p_gradient
        As in :class:`AssembledNLP`.
    nx, nu, ng : list of int
        Stage sizes (length N + 1) for ``structure_detection="manual"``.
    to_w : numpy.ndarray
        Index into the stage-wise vector z of each entry of the mesh-wise vector w (w = z[to_w]).
    g_rows : numpy.ndarray
        Index into the stage-wise constraints of each mesh-wise constraint.
    """

    nlp: dict
    callbacks: dict
    lagrangian_p_gradient: ca.Function
    nx: list
    nu: list
    ng: list
    to_w: np.ndarray
    g_rows: np.ndarray


def assemble_stagewise_nlp(
    pieces: IntervalPieces,
    *,
    n: int,
    m: int,
    degree: int,
    interior: int,
    n_cont: int,
    npar: int,
    mesh: np.ndarray,
    terminal_cost: ca.Function | None,
    name: str,
) -> StagewiseNLP:
    """Assemble the NLP of :func:`assemble_nlp` in the stage-wise layout (see :class:`StagewiseNLP`)."""
    N = mesh.size - 1
    d = degree
    nu = n * interior + n + m * d
    nv = n + nu
    nd = n * d
    ng_loc = nd + n_cont
    nz = N * nv + n
    z = ca.MX.sym("z", nz)
    P = ca.MX.sym("P", n + 1 + npar)
    sigma = ca.MX.sym("sigma")
    x0, t0, p = P[:n], P[n], P[n + 1 :]
    V = ca.reshape(z[: N * nv], nv, N)
    Q = ca.vertcat(t0 + ca.DM(mesh[:-1]).T, ca.DM(np.diff(mesh)).T, ca.repmat(p, 1, N))
    xN = z[N * nv :]
    tN = t0 + float(mesh[-1])
    # constraint rows: [gap_0 (n), init (n), g_0, gap_1, g_1, ..., gap_{N-1}, g_{N-1}]
    k = np.arange(N)
    stage_row = k * (n + ng_loc) + np.where(k > 0, n, 0)  # first row (the gap) of stage k
    gap_rows = stage_row[None, :] + np.arange(n)[:, None]  # (n, N)
    init_rows = n + np.arange(n)
    g_rows_loc = (stage_row + n + np.where(k == 0, n, 0))[None, :] + np.arange(ng_loc)[:, None]  # (ng_loc, N)
    ng = N * (n + ng_loc) + n
    lam_g = ca.MX.sym("lam_g", ng)
    LAM = ca.reshape(_take(lam_g, g_rows_loc.T.ravel()), ng_loc, N)
    xb_cols = (k * nv + n + n * interior)[None, :] + np.arange(n)[:, None]  # copy x̂_{k+1}
    xnext_cols = ((k + 1) * nv)[None, :] + np.arange(n)[:, None]
    vcols = (k * nv)[None, :] + np.arange(nv)[:, None]  # (nv, N)

    term = _terminal_pieces(terminal_cost, n, npar, f"{name}_terminal_sw") if terminal_cost is not None else None
    tval = term[0](xN, tN, p) if term is not None else None

    g_all, c_all = pieces.eval_sx.map(N)(V, Q)
    f = ca.sum2(c_all) + (tval[0] if term is not None else 0)
    gap = ca.reshape(_take(z, xnext_cols.T.ravel()) - _take(z, xb_cols.T.ravel()), n, N)
    blocks = []
    for j in range(N):  # row order of the stage layout (a few MX slices per stage: cheap)
        blocks.append(gap[:, j])
        if j == 0:
            blocks.append(z[:n] - x0)
        blocks.append(g_all[:, j])
    g = ca.vertcat(*blocks)

    c_j, dc_all = pieces.grad.map(N)(V, Q)
    rows = [vcols.T.ravel()] + ([N * nv + np.arange(n)] if term is not None else [])
    S_grad, _ = _scatter(np.concatenate(rows), None, nz, 1)
    grad = ca.mtimes(S_grad, ca.vertcat(ca.vec(dc_all), *([tval[1]] if term is not None else [])))
    f_j = ca.sum2(c_j) + (tval[0] if term is not None else 0)

    g_j, J_all = pieces.jac.map(N)(V, Q)
    jr, jc = (np.asarray(x, dtype=np.int64) for x in pieces.jac_sparsity.get_triplet())
    R = [g_rows_loc[jr[None, :], k[:, None]].ravel(), gap_rows.T.ravel(), gap_rows.T.ravel(), init_rows]
    C = [vcols[jc[None, :], k[:, None]].ravel(), xnext_cols.T.ravel(), xb_cols.T.ravel(), np.arange(n)]
    S_J, spJ = _scatter(np.concatenate(R), np.concatenate(C), ng, nz)
    consts = ca.DM(np.concatenate([np.ones(n * N), -np.ones(n * N), np.ones(n)]))
    jac = ca.MX(spJ, ca.mtimes(S_J, ca.vertcat(ca.vec(J_all), consts)))
    g_blocks = []
    for j in range(N):
        g_blocks.append(gap[:, j])
        if j == 0:
            g_blocks.append(z[:n] - x0)
        g_blocks.append(g_j[:, j])
    g_jac = ca.vertcat(*g_blocks)

    hr, hc = (np.asarray(x, dtype=np.int64) for x in pieces.hess_sparsity.get_triplet())
    Hr = vcols[hr[None, :], k[:, None]].ravel()
    Hc = vcols[hc[None, :], k[:, None]].ravel()
    H_all = pieces.hess.map(N)(V, Q, LAM, sigma)
    stack = [ca.vec(H_all)]
    if term is not None:
        tr, tc = term[1].get_triplet()
        Hr = np.concatenate([Hr, N * nv + np.asarray(tr, dtype=np.int64)])
        Hc = np.concatenate([Hc, N * nv + np.asarray(tc, dtype=np.int64)])
        stack.append(sigma * tval[2])
    S_H, spH = _scatter(np.minimum(Hr, Hc), np.maximum(Hr, Hc), nz, nz)
    hess = ca.MX(spH, ca.mtimes(S_H, ca.vertcat(*stack)))

    s_all = pieces.sens.map(N)(V, Q, LAM, sigma)
    dP = [-_take(lam_g, init_rows), ca.sum2(s_all[n : n + 1, :]), ca.sum2(s_all[n + 1 :, :])]
    if term is not None:
        tp = sigma * tval[3]
        dP[1] = dP[1] + tp[0]
        if npar:
            dP[2] = dP[2] + tp[1:]
    # mesh-wise w = (X_1..X_N, interior states, controls) as indices into z
    Xm = ((k + 1) * nv)[None, :] + np.arange(n)[:, None]
    Xi = (k * nv + n)[None, :] + np.arange(n * interior)[:, None]
    Uc = (k * nv + n + n * interior + n)[None, :] + np.arange(m * d)[:, None]
    to_w = np.concatenate([Xm.T.ravel(), Xi.T.ravel(), Uc.T.ravel()])
    # mesh-wise g = (all defects, all continuity) -> stage-wise rows
    g_rows = np.concatenate([g_rows_loc[:nd].T.ravel(), g_rows_loc[nd:].T.ravel()])
    return StagewiseNLP(
        nlp={"x": z, "p": P, "f": f, "g": g},
        callbacks={
            "grad_f": ca.Function(f"{name}_sw_grad_f", [z, P], [f_j, grad], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function(f"{name}_sw_jac_g", [z, P], [g_jac, jac], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function(f"{name}_sw_hess_lag", [z, P, sigma, lam_g], [hess],
                                    ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]),
        },
        lagrangian_p_gradient=ca.Function(f"{name}_sw_lag_p", [z, P, sigma, lam_g], [ca.vertcat(*dP)]),
        nx=[n] * (N + 1),
        nu=[nu] * N + [0],
        ng=[n + ng_loc] + [ng_loc] * (N - 1) + [0],
        to_w=to_w,
        g_rows=g_rows,
    )


def _take(v: ca.MX, idx: np.ndarray) -> ca.MX:
    """v[idx] for an integer array (one nonzero-gather node)."""
    return v[[int(i) for i in idx]]
