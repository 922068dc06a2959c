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
        sig, lg = rng.uniform(0.5, 2), rng.normal(size=comp.constraints)
        f, gf, g, J, H, gp = ref(w, P, sig, lg)
        f2, gf2 = cb["grad_f"](w, P)
        g2, J2 = cb["jac_g"](w, P)
        H2 = cb["hess_lag"](w, P, sig, lg)
        scale = 1 + float(np.max(np.abs(np.array(H))))
        np.testing.assert_allclose(float(f2), float(f), rtol=1e-13)
        np.testing.assert_allclose(np.array(gf2).ravel(), np.array(gf).ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.array(g2).ravel(), np.array(g).ravel(), rtol=1e-12, atol=1e-12)
        assert J2.sparsity().is_subset(J.sparsity()) or J.sparsity().is_subset(J2.sparsity())
        np.testing.assert_allclose(np.array(ca.densify(J2)), np.array(ca.densify(J)), atol=1e-12)
        np.testing.assert_allclose(np.array(ca.densify(H2)), np.array(ca.densify(H)), atol=1e-12 * scale)
        assert H2.sparsity().is_triu()
        gp2 = comp._lag_p(w, P, sig, lg)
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
    libs = sorted(tmp_path.glob("*.so"))
    assert len(libs) == 5  # eval, grad, jac, hess, sens
    # the error-estimate problems (other meshes, other names) reuse the same pieces
    assert ocp.refined().pieces is ocp.pieces and ocp.extended().pieces is ocp.pieces
    # a fresh process (empty table) finds the compiled libraries on disk: nothing recompiled
    monkeypatch.setattr(inlp, "_TABLE", {})
    mtimes = {p: p.stat().st_mtime_ns for p in libs}
    again = _problem(shift=shift)
    assert again.pieces is not ocp.pieces and again.pieces.digest == ocp.pieces.digest
    assert {p: p.stat().st_mtime_ns for p in sorted(tmp_path.glob("*.so"))} == mtimes
    # other content -> another key and other libraries
    other = _problem(shift=2 * shift)
    assert other.pieces.digest != ocp.pieces.digest
    assert len(list(tmp_path.glob("*.so"))) == 10
    x0 = np.array([0.5, 0.0])
    assert abs(again.solve(x0, p=[1.0]).value - ocp.solve(x0, p=[1.0]).value) <= 1e-14
