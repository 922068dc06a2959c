"""Tests of reference_ocp.interval_nlp: the NLP assembled from compiled per-interval pieces.

Truths used: CasADi's own automatic differentiation of the plain mapped NLP
(``expand="nlp"``: the whole NLP expanded to SX, Jacobian and Hessian derived
by CasADi) for the assembled gradient, Jacobian and Hessian at random points;
the SX pieces for their compiled C versions; the plain expanded NLP's optimum
for the optimum of the compiled one; and the files in a fresh on-disk cache
for the cache behaviour.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from reference_ocp import CollocationOCP, CollocationOptions
from reference_ocp import interval_nlp as inlp


def _problem(scheme: str = "radau", degree: int = 3, *, shift: float = 0.0, **opts) -> CollocationOCP:
    """Pendulum with a parameter p (gravity), a time-varying cost and a terminal cost Φ(x, t, p)."""
    x, u, t, p = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("t"), ca.SX.sym("p")
    F = ca.Function("F", [x, u, t, p], [ca.vertcat(x[1], -p * ca.sin(x[0]) - 0.1 * x[1] + u + shift)])
    L = ca.Function("L", [x, u, t, p], [(x[0] - 0.2 * ca.sin(t)) ** 2 + x[1] ** 2 + u**2 + 0.1 * p * u**4])
    Phi = ca.Function("Phi", [x, t, p], [p * x[0] ** 2 + x[1] ** 2 * (1 + 0.1 * t) + ca.cos(x[0]) * x[1]])
    o = CollocationOptions(scheme=scheme, degree=degree, intervals=12, horizon=3.0, grading=3.0, tol=1e-13, **opts)
    return CollocationOCP(F, L, 2, 1, o, Phi, name="pend")


@pytest.mark.parametrize(("scheme", "degree"), [("radau", 3), ("legendre", 2), ("radau", 1)])
def test_assembled_callbacks_equal_casadi_ad_of_the_plain_nlp(scheme, degree):
    comp = _problem(scheme, degree)
    plain = _problem(scheme, degree, expand="nlp")
    assert comp.pieces is not None and comp.pieces.compiled
    nlp = plain._nlp
    lam_f, lam_g = ca.MX.sym("lf"), ca.MX.sym("lg", plain.constraints)
    lag = lam_f * nlp["f"] + ca.dot(lam_g, nlp["g"])
    ref = ca.Function("ref", [nlp["x"], nlp["p"], lam_f, lam_g],
                      [nlp["f"], ca.gradient(nlp["f"], nlp["x"]), nlp["g"], ca.jacobian(nlp["g"], nlp["x"]),
                       ca.triu(ca.hessian(lag, nlp["x"])[0]), ca.gradient(lag, nlp["p"])]).expand()
    rng = np.random.default_rng(0)
    cb = comp._callbacks
    for _ in range(3):
        w = rng.normal(size=comp.variables)
        P = np.r_[rng.normal(size=2), rng.uniform(0, 2), 1.0 + rng.uniform()]
        Pc = np.r_[P, inlp.mesh_parameters(comp.mesh)]  # the compiled NLP takes the mesh as parameters
        sig, lg = rng.uniform(0.5, 2), rng.normal(size=comp.constraints)
        f, gf, g, J, H, gp = ref(w, P, sig, lg)
        f2, gf2 = cb["grad_f"](w, Pc)
        g2, J2 = cb["jac_g"](w, Pc)
        H2 = cb["hess_lag"](w, Pc, sig, lg)
        scale = 1 + float(np.max(np.abs(np.array(H))))
        np.testing.assert_allclose(float(f2), float(f), rtol=1e-13)
        np.testing.assert_allclose(np.array(gf2).ravel(), np.array(gf).ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.array(g2).ravel(), np.array(g).ravel(), rtol=1e-12, atol=1e-12)
        assert J2.sparsity().is_subset(J.sparsity()) or J.sparsity().is_subset(J2.sparsity())
        np.testing.assert_allclose(np.array(ca.densify(J2)), np.array(ca.densify(J)), atol=1e-12)
        np.testing.assert_allclose(np.array(ca.densify(H2)), np.array(ca.densify(H)), atol=1e-12 * scale)
        assert H2.sparsity().is_triu()
        gp2 = comp._lag_p(w, Pc, sig, lg)
        np.testing.assert_allclose(np.array(gp2).ravel(), np.array(gp).ravel(), rtol=1e-12, atol=1e-11)


def test_compiled_pieces_equal_their_sx_versions():
    ocp = _problem()
    sx = inlp.interval_pieces(ocp.interval, ocp.n, compile=False)
    assert not sx.compiled and ocp.pieces.compiled and sx.digest != ocp.pieces.digest
    rng = np.random.default_rng(1)
    for name in ("eval", "grad", "jac", "hess", "sens"):
        a, b = getattr(ocp.pieces, name), getattr(sx, name)
        assert a.class_name() == "External" and b.class_name() == "SXFunction"
        for _ in range(3):
            args = [rng.normal(size=b.size_in(i)) for i in range(b.n_in())]
            for oa, ob in zip(a.call(args), b.call(args), strict=True):
                np.testing.assert_allclose(np.array(oa), np.array(ob), rtol=1e-14, atol=1e-14)
    # the eval piece's compiled reverse derivative (adj1_…, generated into the same library so that
    # nlpsol can differentiate the NLP's f and g) against CasADi's reverse mode of the SX piece
    ra, rb = ocp.pieces.eval.reverse(1), sx.eval.reverse(1)
    assert ra.class_name() == "External" and ra.name().startswith("adj1_")
    for _ in range(3):
        args = [rng.normal(size=rb.size_in(i)) for i in range(rb.n_in())]
        for oa, ob in zip(ra.call(args), rb.call(args), strict=True):
            np.testing.assert_allclose(np.array(oa), np.array(ob), rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("bounded", [False, True])
def test_compiled_nlp_gives_the_plain_expanded_solution(bounded):
    kw = {"x_bounds": ([-2, -0.6], [2, 2]), "u_bounds": ([-1.5], [1.5])} if bounded else {}
    x0, p = np.array([1.0, 0.0]), np.array([1.3])
    out = {}
    for mode in ("compiled", "nlp"):
        x, u, t, pp = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("t"), ca.SX.sym("p")
        F = ca.Function("F", [x, u, t, pp], [ca.vertcat(x[1], -pp * ca.sin(x[0]) - 0.1 * x[1] + u)])
        L = ca.Function("L", [x, u, t, pp], [x[0] ** 2 + x[1] ** 2 + u**2])
        o = CollocationOptions(degree=3, intervals=15, horizon=4.0, grading=2.0, tol=1e-13, expand=mode)
        ocp = CollocationOCP(F, L, 2, 1, o, name="b", **kw)
        cold = ocp.solve(x0, 0.5, p=p)
        warm = ocp.solve(x0 + np.array([0.01, 0.0]), 0.5, p=p)
        out[mode] = (cold, warm)
    for k in range(2):
        a, b = out["compiled"][k], out["nlp"][k]
        assert a.success and b.success
        assert abs(a.value - b.value) <= 1e-12 * abs(b.value)
        np.testing.assert_allclose(a["_w"], b["_w"], atol=1e-9)
        np.testing.assert_allclose(a.value_gradient, b.value_gradient, atol=1e-9)
        np.testing.assert_allclose(a.u0, b.u0, atol=1e-9)
    if bounded:  # the bounds are active: the test exercises the interior-point path
        assert np.min(out["compiled"][0].x_colloc[1]) < -0.6 + 1e-6


def test_pieces_are_shared_across_meshes_and_keyed_by_content(tmp_path, monkeypatch):
    monkeypatch.setenv("SYMHELI_CACHE", str(tmp_path))
    monkeypatch.setattr(inlp, "_TABLE", {})
    shift = float(np.random.default_rng().uniform(1e-3, 1e-2))  # content nobody compiled before
    ocp = _problem(shift=shift)
    libs = sorted(tmp_path.glob("[!.]*.so"))
    pieces_libs = [p for p in libs if p.name.startswith("ocp_iv_")]
    assert len(pieces_libs) == 5  # eval, grad, jac, hess, sens
    # anything else is a Newton–Riccati stage step of the warm re-solve (sizes only; once per process)
    assert {p.name.split("_step_")[0] for p in libs if p not in pieces_libs} <= {"newton_riccati", "newton_sweep"}
    libs = pieces_libs
    # the error-estimate problems (other meshes, other names) reuse the same pieces
    assert ocp.refined().pieces is ocp.pieces and ocp.extended().pieces is ocp.pieces
    # a fresh process (empty table) finds the compiled libraries on disk: nothing recompiled
    monkeypatch.setattr(inlp, "_TABLE", {})
    mtimes = {p: p.stat().st_mtime_ns for p in libs}
    again = _problem(shift=shift)
    assert again.pieces is not ocp.pieces and again.pieces.digest == ocp.pieces.digest
    assert {p: p.stat().st_mtime_ns for p in sorted(tmp_path.glob("ocp_iv_*.so"))} == mtimes
    # other content -> another key and other libraries
    other = _problem(shift=2 * shift)
    assert other.pieces.digest != ocp.pieces.digest
    assert len(list(tmp_path.glob("ocp_iv_*.so"))) == 10
    x0 = np.array([0.5, 0.0])
    assert abs(again.solve(x0, p=[1.0]).value - ocp.solve(x0, p=[1.0]).value) <= 1e-14


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
def test_stagewise_layout_has_the_same_optimum_with_fatrop_and_exact_callbacks(scheme):
    ocp = _problem(scheme, 2)
    s = ocp.scheme
    sw = inlp.assemble_stagewise_nlp(
        ocp.pieces, n=2, m=1, degree=2, interior=s.interior, n_cont=2 if scheme == "legendre" else 0,
        npar=1, mesh=ocp.mesh, terminal_cost=ocp.terminal_cost, name="sw",
    )
    x0, t0, p = np.array([0.8, -0.2]), 0.3, np.array([1.2])
    ref = ocp.solve(x0, t0, p=p)
    P = np.r_[x0, t0, p]
    # the assembled callbacks equal CasADi's AD of the stage-wise NLP itself
    nlp = sw.nlp
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", nlp["g"].numel())
    lag = lf * nlp["f"] + ca.dot(lg, nlp["g"])
    ad = ca.Function("ad", [nlp["x"], nlp["p"], lf, lg],
                     [ca.gradient(nlp["f"], nlp["x"]), ca.jacobian(nlp["g"], nlp["x"]),
                      ca.triu(ca.hessian(lag, nlp["x"])[0]), ca.gradient(lag, nlp["p"])]).expand()
    rng = np.random.default_rng(3)
    z, lam = rng.normal(size=nlp["x"].numel()), rng.normal(size=nlp["g"].numel())
    gf, J, H, gp = ad(z, P, 0.7, lam)
    np.testing.assert_allclose(np.array(sw.callbacks["grad_f"](z, P)[1]).ravel(), np.array(gf).ravel(), atol=1e-11)
    np.testing.assert_allclose(np.array(ca.densify(sw.callbacks["jac_g"](z, P)[1])), np.array(ca.densify(J)),
                               atol=1e-11)
    np.testing.assert_allclose(np.array(ca.densify(sw.callbacks["hess_lag"](z, P, 0.7, lam))),
                               np.array(ca.densify(H)), atol=1e-10)
    np.testing.assert_allclose(np.array(sw.lagrangian_p_gradient(z, P, 0.7, lam)).ravel(), np.array(gp).ravel(),
                               atol=1e-10)
    # fatrop (Riccati on the stage structure) reaches the mesh-wise optimum
    N = ocp.intervals
    solver = ca.nlpsol("fat", "fatrop", nlp, {
        "structure_detection": "manual", "N": N, "nx": sw.nx, "nu": sw.nu, "ng": sw.ng,
        "equality": [True] * nlp["g"].numel(), "expand": True, "print_time": False,
        "fatrop": {"print_level": 0, "tol": 1e-12}})
    sol = solver(x0=np.zeros(nlp["x"].numel()), p=P, lbg=0, ubg=0)
    assert solver.stats()["success"]
    assert abs(float(sol["f"]) - ref.value) <= 1e-10 * abs(ref.value)
    np.testing.assert_allclose(np.array(sol["x"]).ravel()[sw.to_w], ref["_w"], atol=1e-7)
    np.testing.assert_allclose(np.array(sol["lam_g"]).ravel()[sw.g_rows], ref["_lam_g"], atol=1e-7)
    np.testing.assert_allclose(np.array(sw.lagrangian_p_gradient(sol["x"], P, 1.0, sol["lam_g"])).ravel()[:2],
                               ref.value_gradient, atol=1e-7)


def test_one_nlp_per_interval_count_serves_every_mesh():
    """Two meshes of 12 intervals share one assembled NLP (mesh as parameters); the answer on mesh B is the
    same, bit for bit, as from an NLP assembled on B itself, and equals the plain expanded NLP on B."""
    from reference_ocp.collocation import clear_structures

    a = _problem()
    mesh_b = np.sort(np.r_[0.0, np.random.default_rng(5).uniform(0.05, 2.9, size=11), 3.3])
    b = a._like(mesh_b, "b")
    assert b.intervals == a.intervals and b.solver is a.solver and b._newton is a._newton
    x0 = np.array([0.4, -0.2])
    res_b = b.solve(x0, 0.3, p=[1.3])
    warm_b = b.solve(x0 + 1e-3, 0.3, p=[1.3], warm_start=True)  # the Newton–Riccati re-solve on mesh B
    clear_structures()
    fresh = a._like(mesh_b, "b_fresh")
    assert fresh.solver is not a.solver
    res_f = fresh.solve(x0, 0.3, p=[1.3])
    warm_f = fresh.solve(x0 + 1e-3, 0.3, p=[1.3], warm_start=True)
    assert res_b.success and warm_b.status == warm_f.status == "Newton_Converged"
    for r, f in ((res_b, res_f), (warm_b, warm_f)):
        assert r.value == f.value and np.array_equal(r["_w"], f["_w"]) and np.array_equal(r.u0, f.u0)
        np.testing.assert_array_equal(r.value_gradient, f.value_gradient)
    plain = CollocationOCP(a.F, a.L, 2, 1, a.options.replace(expand="nlp"), a.terminal_cost, mesh=mesh_b)
    ref = plain.solve(x0, 0.3, p=[1.3])
    np.testing.assert_allclose(res_b.value, ref.value, rtol=1e-11)
    np.testing.assert_allclose(res_b.value_gradient, ref.value_gradient, rtol=1e-8, atol=1e-10)
