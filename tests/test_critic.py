"""Tests of the SOLA critic (eqs. 18–28) against independent truth.

Truth used here:

- finite differences of Φ (oracle for the CasADi Jacobian ∇Φ);
- the closed-form HJB solution of Vamvoudakis & Lewis (Automatica 2010, also
  Nevistić & Primbs 1996): ẋ1 = −x1 + x2,
  ẋ2 = −x1/2 − x2 (1 − (cos 2x1 + 2)²)/2 + (cos 2x1 + 2) u, Q = x1² + x2², R = 1,
  V* = x1²/2 + x2², u* = −(cos 2x1 + 2) x2;
- the algebraic Riccati equation (scipy.linalg.solve_continuous_are) for a
  linear-quadratic problem;
- the declared order 4 of RK4 on a smooth right-hand side.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sl
from scipy.special import expit

from symheli.basis import paper_basis, quadratic_basis, quadratic_weights
from symheli.compiled import CompilerUnavailableError, find_compiler
from symheli.critic import LearnResult, SinusoidalProbing, Sola, SolaGains
from symheli.errors import ParameterError, ShapeError
from symheli.system import ControlAffine

try:
    find_compiler()
    HAVE_CC = True
except CompilerUnavailableError:
    HAVE_CC = False


# --------------------------------------------------------------------- problems
def vl_system() -> ControlAffine:
    x = ca.SX.sym("x", 2)
    c = ca.cos(2 * x[0]) + 2
    f = ca.vertcat(-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c**2))
    g = ca.vertcat(0, c)
    return ControlAffine(x, f, g, x[0] ** 2 + x[1] ** 2, [[1.0]], name="vl")


def vl_value(x: np.ndarray) -> np.ndarray:
    return 0.5 * x[..., 0] ** 2 + x[..., 1] ** 2


def vl_u_star(x: np.ndarray) -> np.ndarray:
    return -(np.cos(2 * x[..., 0]) + 2) * x[..., 1]


#: True weights: quadratic basis [x1², x1x2, x2²] and paper basis (blocks of 2).
VL_TRUE_QUADRATIC = np.array([0.5, 0.0, 1.0])
VL_TRUE_PAPER = np.zeros(14)
VL_TRUE_PAPER[2:4] = [0.5, 1.0]  # the x² block


def lq_problem(seed: int = 0, n: int = 3, m: int = 2):
    """Random LQ problem (A = 0.7 N(0,1) − I/2, B ~ N(0,1), Q = I, R = I) and its ARE solution."""
    rng = np.random.default_rng(seed)
    A = 0.7 * rng.normal(size=(n, n)) - 0.5 * np.eye(n)
    B = rng.normal(size=(n, m))
    P = sl.solve_continuous_are(A, B, np.eye(n), np.eye(m))
    x = ca.SX.sym("x", n)
    system = ControlAffine(x, ca.DM(A) @ x, ca.DM(B), ca.sumsqr(x), np.eye(m), name="lq")
    return system, A, B, P


def quadratic_truth(P: np.ndarray) -> np.ndarray:
    """Weights of [x_i x_j, i ≤ j] with Γᵀ Φ = xᵀ P x, written out directly."""
    n = P.shape[0]
    return np.array([P[i, i] if i == j else 2 * P[i, j] for i in range(n) for j in range(i, n)])


def _random_points(n: int, k: int, seed: int, scale: float = 2.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale, scale, size=(n, k))


# -------------------------------------------------------------- basis / grad
@pytest.mark.parametrize("basis", [paper_basis, quadratic_basis], ids=["paper", "quadratic"])
def test_grad_phi_matches_central_differences(basis) -> None:
    sola = Sola(vl_system(), basis)
    h = 1e-6
    for pt in _random_points(2, 20, seed=1).T:
        J = np.array(sola.grad_phi(pt))
        assert J.shape == (sola.L, 2)
        fd = np.column_stack(
            [
                (np.array(sola.phi(pt + h * e)) - np.array(sola.phi(pt - h * e))).reshape(-1) / (2 * h)
                for e in np.eye(2)
            ]
        )
        np.testing.assert_allclose(J, fd, rtol=1e-7, atol=1e-8)
    np.testing.assert_array_equal(np.array(sola.phi(np.zeros(2))).reshape(-1), np.zeros(sola.L))


def test_functions_have_named_inputs_and_outputs() -> None:
    sola = Sola(vl_system(), quadratic_basis)
    assert sola.phi.name_in() == ["x"] and sola.phi.name_out() == ["phi"]
    assert sola.grad_phi.name_in() == ["x"] and sola.grad_phi.name_out() == ["grad_phi"]
    assert sola.W_hat.name_in() == ["x", "Gamma"]
    for label in ("H_hat", "beta_hat", "u_hat", "sigma", "Gamma_dot"):
        fun = getattr(sola, label)
        assert fun.name_in() == ["x", "Gamma", "p"], label
        assert fun.name_out() == [label]
        assert fun.name() == f"vl_sola_{label}"
    assert sola.closed_loop.name_in() == ["x", "Gamma", "p", "v"]
    assert sola.closed_loop.name_out() == ["xdot", "Gamma_dot", "r"]


# ------------------------------------------------- closed-form HJB solution
@pytest.mark.parametrize(
    ("basis", "truth"),
    [(paper_basis, VL_TRUE_PAPER), (quadratic_basis, VL_TRUE_QUADRATIC)],
    ids=["paper", "quadratic"],
)
def test_hamiltonian_vanishes_and_u_hat_is_optimal_at_true_weights(basis, truth) -> None:
    sola = Sola(vl_system(), basis)
    pts = _random_points(2, 500, seed=2)
    N = pts.shape[1]
    G = np.repeat(truth[:, None], N, axis=1)
    p = np.zeros((0, N))
    H = np.array(sola.H_hat.map(N)(pts, G, p)).reshape(-1)
    u = np.array(sola.u_hat.map(N)(pts, G, p)).reshape(-1)
    W = np.array(sola.W_hat.map(N)(pts, G)).reshape(-1)
    np.testing.assert_allclose(H, 0.0, atol=1e-12)
    np.testing.assert_allclose(u, vl_u_star(pts.T), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(W, vl_value(pts.T), rtol=1e-13, atol=1e-13)


def test_hamiltonian_vanishes_at_riccati_solution() -> None:
    system, _A, B, P = lq_problem()
    sola = Sola(system, quadratic_basis)
    Gamma = quadratic_truth(P)
    for pt in _random_points(3, 50, seed=3).T:
        assert float(sola.H_hat(pt, Gamma, [])) == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(
            np.array(sola.u_hat(pt, Gamma, [])).reshape(-1), -B.T @ P @ pt, rtol=1e-12, atol=1e-12
        )


def test_hamiltonian_matches_numpy_formula_off_optimum() -> None:
    """(23) at arbitrary weights, against a numpy transcription with ∇Φ written by hand."""
    sola = Sola(vl_system(), quadratic_basis)
    rng = np.random.default_rng(4)
    for _ in range(20):
        x1, x2 = rng.uniform(-2, 2, 2)
        G = rng.normal(size=3)
        c = np.cos(2 * x1) + 2
        f = np.array([-x1 + x2, -0.5 * x1 - 0.5 * x2 * (1 - c**2)])
        g = np.array([0.0, c])
        dphi = np.array([[2 * x1, 0.0], [x2, x1], [0.0, 2 * x2]])
        Wx = dphi.T @ G
        H = x1**2 + x2**2 + G @ dphi @ f - (Wx @ g) ** 2 / 4
        beta = dphi @ f - dphi @ g * (g @ Wx) / 2
        s = np.array([x1, x2]) @ (f - g * (g @ Wx) / 2)
        sigma = 0.0 if s < 0 else 1.0
        a1, a2 = sola.gains.alpha1, sola.gains.alpha2
        Gdot = -a1 * beta / (beta @ beta + 1) ** 2 * H + sigma * a2 / 2 * dphi @ g * (g @ [x1, x2])
        pt = [x1, x2]
        assert float(sola.H_hat(pt, G, [])) == pytest.approx(H, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(
            np.array(sola.beta_hat(pt, G, [])).reshape(-1), beta, rtol=1e-12, atol=1e-12
        )
        assert float(sola.sigma(pt, G, [])) == sigma
        np.testing.assert_allclose(
            np.array(sola.Gamma_dot(pt, G, [])).reshape(-1), Gdot, rtol=1e-11, atol=1e-11
        )
        assert float(sola.u_hat(pt, G, [])) == pytest.approx(-(g @ Wx) / 2, rel=1e-12, abs=1e-12)


def test_beta_is_the_gradient_of_the_hamiltonian() -> None:
    sola = Sola(vl_system(), paper_basis)
    x, G = ca.SX.sym("xx", 2), ca.SX.sym("G", sola.L)
    terms = sola.expressions(x, G)
    jac = ca.Function("j", [x, G], [ca.jacobian(terms.H_hat, G).T, terms.beta_hat])
    rng = np.random.default_rng(5)
    for _ in range(10):
        dH, beta = jac(rng.uniform(-2, 2, 2), rng.normal(size=sola.L))
        np.testing.assert_allclose(np.array(dH), np.array(beta), rtol=1e-12, atol=1e-12)


def test_stabilising_term_decreases_jdot1() -> None:
    """With Σ = 1 the second term of (24) moves û so that J̇1 = J1xᵀ(f + g û) decreases."""
    sola = Sola(vl_system(), quadratic_basis, alpha1=1e-12, alpha2=1.0)
    rng = np.random.default_rng(6)
    checked = 0
    for _ in range(200):
        pt, G = rng.uniform(-2, 2, 2), rng.normal(size=3)
        if float(sola.sigma(pt, G, [])) != 1.0 or np.linalg.norm(pt) < 0.1:
            continue
        Gd = np.array(sola.Gamma_dot(pt, G, [])).reshape(-1)
        x1, x2 = pt
        c = np.cos(2 * x1) + 2
        f = np.array([-x1 + x2, -0.5 * x1 - 0.5 * x2 * (1 - c**2)])
        g = np.array([0.0, c])

        def jdot(Gamma: np.ndarray, f=f, g=g, pt=pt) -> float:
            u = float(sola.u_hat(pt, Gamma, []))
            return float(pt @ (f + g * u))

        h = 1e-4
        assert jdot(G + h * Gd) < jdot(G)
        checked += 1
    assert checked > 20


def test_sigma_is_the_exact_switch_and_smoothing_approximates_it() -> None:
    exact = Sola(vl_system(), quadratic_basis)
    smooth = Sola(vl_system(), quadratic_basis, sigma_smoothing=1e-3)
    assert SolaGains().sigma_smoothing is None
    rng = np.random.default_rng(7)
    for _ in range(50):
        pt, G = rng.uniform(-2, 2, 2), rng.normal(size=3)
        s = float(exact.Jdot1_hat(pt, G, []))
        assert float(exact.sigma(pt, G, [])) == (0.0 if s < 0 else 1.0)
        sm = float(smooth.sigma(pt, G, []))
        assert sm == pytest.approx(expit(s / 1e-3), abs=1e-12)
        if abs(s) > 0.05:
            assert sm == pytest.approx(0.0 if s < 0 else 1.0, abs=1e-12)


def test_expressions_embed_with_parameters() -> None:
    """A system with exogenous p: expressions(x, Γ, p) with foreign SX symbols evaluate like the Functions."""
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p", 2)
    system = ControlAffine(
        x,
        ca.vertcat(-p[0] * x[0] + x[1], -x[1] + p[1] * ca.sin(x[0])),
        ca.vertcat(0, 1),
        ca.sumsqr(x),
        [[2.0]],
        p=p,
        name="par",
    )
    sola = Sola(system, quadratic_basis)
    e, G, q = ca.SX.sym("e", 2), ca.SX.sym("G", 3), ca.SX.sym("q", 2)
    t = sola.expressions(e, G, q)
    fun = ca.Function("emb", [e, G, q], [t.H_hat, t.u_hat, t.Gamma_dot, t.sigma])
    rng = np.random.default_rng(8)
    for _ in range(5):
        args = (rng.normal(size=2), rng.normal(size=3), rng.uniform(0.5, 2, 2))
        out = fun(*args)
        for got, ref in zip(out, (sola.H_hat, sola.u_hat, sola.Gamma_dot, sola.sigma), strict=True):
            np.testing.assert_allclose(np.array(got), np.array(ref(*args)), rtol=1e-14, atol=1e-14)
    with pytest.raises(ShapeError, match="p is required"):
        sola.expressions(e, G)
    with pytest.raises(ShapeError, match="Gamma has the wrong shape"):
        sola.expressions(e, ca.SX.sym("G", 4), q)


# ------------------------------------------------------------------ learning
def test_learn_at_true_weights_keeps_them_and_accumulates_the_optimal_cost() -> None:
    """Without probing, starting at Γ*, the weights stay put and ∫ r dt → V*(x0)."""
    sola = Sola(vl_system(), quadratic_basis)
    x0 = np.array([0.8, -0.6])
    res = sola.learn(x0, 30.0, dt=0.005, probing=None, weights0=VL_TRUE_QUADRATIC)
    assert res.success and res.status == "ok"
    np.testing.assert_allclose(res.weights, np.tile(VL_TRUE_QUADRATIC, (res.t.size, 1)), atol=1e-12)
    assert res.cost[-1] == pytest.approx(vl_value(x0), rel=1e-8)
    np.testing.assert_allclose(res.u_hat[:, 0], vl_u_star(res.x), atol=1e-12)
    np.testing.assert_allclose(res.H_hat, 0.0, atol=1e-12)
    np.testing.assert_array_equal(res.probing, 0.0)


def test_learn_converges_on_closed_form_problem() -> None:
    """Quadratic basis, default gains and probing, from Γ̂ = 0: Γ̂ → (1/2, 0, 1) within 1e-2."""
    sola = Sola(vl_system(), quadratic_basis)
    res = sola.learn([1.0, -1.0], 200.0)
    assert res.success, res.message
    np.testing.assert_allclose(res.final_weights, VL_TRUE_QUADRATIC, atol=1e-2)
    pts = _random_points(2, 100, seed=9, scale=1.0)
    u = np.array(sola.u_hat.map(100)(pts, res.final_weights, np.zeros((0, 1)))).reshape(-1)
    np.testing.assert_allclose(u, vl_u_star(pts.T), atol=1e-6)


def test_learn_matches_riccati_on_linear_quadratic_problem() -> None:
    system, _A, _B, P = lq_problem()
    truth = quadratic_truth(P)
    sola = Sola(system, quadratic_basis)
    res = sola.learn(np.ones(3), 200.0)
    assert res.success, res.message
    rel = np.abs(res.final_weights - truth) / np.abs(truth).max()
    assert rel.max() < 1e-2, (res.final_weights, truth)


@pytest.mark.parametrize("seed", [0, 4, 7, 10])
def test_learn_matches_riccati_over_seeds(seed: int) -> None:
    system, A, B, P = lq_problem(seed)
    K = B.T @ P
    # precondition of Lemma 1 with J1 = |x|²/2: J1 decreases along the optimal loop
    assert np.linalg.eigvalsh((A - B @ K) + (A - B @ K).T).max() < 0
    sola = Sola(system, quadratic_basis)
    res = sola.learn(np.ones(3), 400.0)
    assert res.success
    truth = quadratic_truth(P)
    assert np.abs(res.final_weights - truth).max() / np.abs(truth).max() < 1e-2


def test_learn_with_constant_parameter_equals_substituted_system() -> None:
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p", 1)
    f = ca.vertcat(-p[0] * x[0] + x[1], -x[1] + 0.5 * ca.sin(x[0]))
    g = ca.vertcat(0, 1)
    par = ControlAffine(x, f, g, ca.sumsqr(x), [[1.0]], p=p, name="par")
    fixed = ControlAffine(x, ca.substitute(f, p, ca.DM([1.5])), g, ca.sumsqr(x), [[1.0]], name="fix")
    a = Sola(par, quadratic_basis).learn([0.5, 0.5], 5.0, p=[1.5], backend="vm")
    b = Sola(fixed, quadratic_basis).learn([0.5, 0.5], 5.0, backend="vm")
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(a.cost, b.cost, rtol=1e-13, atol=1e-13)
    with pytest.raises(ParameterError, match="p is required"):
        Sola(par, quadratic_basis).learn([0.5, 0.5], 5.0)


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_compiled_and_vm_backends_agree() -> None:
    sola = Sola(vl_system(), quadratic_basis)
    a = sola.learn([1.0, -1.0], 10.0, backend="compiled")
    b = sola.learn([1.0, -1.0], 10.0, backend="vm")
    np.testing.assert_allclose(a.x, b.x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-10, atol=1e-12)


def test_rk4_order_four_on_smooth_case() -> None:
    """Σ smoothed (ε = 0.5) makes the loop smooth: the global error of RK4 scales as dt⁴."""
    sola = Sola(vl_system(), quadratic_basis, alpha1=10.0, sigma_smoothing=0.5)
    T = 2.0

    def final(dt: float) -> np.ndarray:
        r = sola.learn([1.0, -1.0], T, dt=dt, backend="vm")
        return np.concatenate([r.x[-1], r.weights[-1], [r.cost[-1]]])

    ref = final(T / 12800)
    dts = np.array([T / 200, T / 400, T / 800])
    errs = np.array([np.abs(final(h) - ref).max() for h in dts])
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert 3.7 < slope < 4.3, (errs, slope)


def test_learn_reports_divergence_and_keeps_the_prefix() -> None:
    sola = Sola(vl_system(), quadratic_basis)
    res = sola.learn([1.0, -1.0], 20.0, probing=SinusoidalProbing(amplitude=20.0), divergence_bound=1.5)
    assert not res.success and res.status == "diverged"
    assert "divergence_bound" in res.message
    assert res.t[-1] < 20.0
    assert res.x.shape == (res.t.size, 2) and res.weights.shape == (res.t.size, 3)
    assert np.abs(res.x).max() <= 1.5


def test_result_is_frozen_and_read_only() -> None:
    res = Sola(vl_system(), quadratic_basis).learn([0.1, 0.1], 0.1, backend="vm")
    assert isinstance(res, LearnResult)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.success = False  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        res.weights[0, 0] = 1.0


def test_custom_probing_callable_is_applied() -> None:
    sola = Sola(vl_system(), quadratic_basis)
    res = sola.learn([0.0, 0.0], 1.0, probing=lambda t: ca.sin(3 * t), backend="vm")
    np.testing.assert_allclose(res.probing[:, 0], np.sin(3 * res.t), atol=1e-15)
    default = SinusoidalProbing(m=1)
    assert default.decay_time is not None  # the default decays


# ------------------------------------------------------------------ bad input
def test_constructor_refuses_bad_input() -> None:
    system = vl_system()
    x = system.x
    with pytest.raises(ParameterError, match="alpha1 must be positive"):
        Sola(system, alpha1=0.0)
    with pytest.raises(ParameterError, match="alpha2 must be positive"):
        Sola(system, alpha2=-1.0)
    with pytest.raises(ParameterError, match="alpha1 must be finite"):
        Sola(system, alpha1=float("nan"))
    with pytest.raises(ParameterError, match="sigma_smoothing must be positive"):
        Sola(system, sigma_smoothing=0.0)
    with pytest.raises(ParameterError, match=r"Phi\(0\) = 0.*entries \[1\]"):
        Sola(system, ca.vertcat(x[0] ** 2, ca.cos(x[1])))
    with pytest.raises(ShapeError, match=r"not in system\.x"):
        Sola(system, ca.vertcat(x[0] ** 2, ca.SX.sym("y") ** 2))
    with pytest.raises(ShapeError, match=r"do not depend on system\.x"):
        Sola(system, ca.vertcat(x[0] ** 2, ca.SX(0)))
    with pytest.raises(ShapeError, match="column"):
        Sola(system, ca.horzcat(x[0] ** 2, x[1] ** 2))
    with pytest.raises(ParameterError, match="linearly independent"):
        Sola(system, ca.vertcat(x[0] ** 2, 2 * x[0] ** 2, x[1] ** 2))
    with pytest.raises(ParameterError, match="J1 must have a minimum"):
        Sola(system, quadratic_basis, J1=ca.sumsqr(x) + x[0])
    with pytest.raises(ShapeError, match="J1 must be a scalar"):
        Sola(system, quadratic_basis, J1=x)
    with pytest.raises(TypeError, match="ControlAffine"):
        Sola("not a system")  # type: ignore[arg-type]


def test_indefinite_R_is_refused_when_building_the_system_for_sola() -> None:
    x = ca.SX.sym("x", 2)
    with pytest.raises(ParameterError, match="R must be positive definite"):
        Sola(ControlAffine(x, -x, np.eye(2), ca.sumsqr(x), [[1.0, 0.0], [0.0, -1.0]]))


def test_learn_refuses_bad_input() -> None:
    sola = Sola(vl_system(), quadratic_basis)
    with pytest.raises(ShapeError, match="x0 has the wrong length; expected 2, got 3"):
        sola.learn([1.0, 2.0, 3.0], 1.0)
    with pytest.raises(ShapeError, match="weights0 has the wrong length; expected 3, got 2"):
        sola.learn([1.0, 2.0], 1.0, weights0=[0.0, 0.0])
    with pytest.raises(ParameterError, match="duration must be positive"):
        sola.learn([1.0, 2.0], 0.0)
    with pytest.raises(ParameterError, match="dt must be positive"):
        sola.learn([1.0, 2.0], 1.0, dt=-0.1)
    with pytest.raises(ParameterError, match="integer multiple of dt"):
        sola.learn([1.0, 2.0], 1.0, dt=0.3)
    with pytest.raises(ParameterError, match="backend"):
        sola.learn([1.0, 2.0], 1.0, backend="gpu")  # type: ignore[arg-type]
    with pytest.raises(ShapeError, match=r"probing\(t\) has the wrong shape; expected \(1, 1\)"):
        sola.learn([1.0, 2.0], 1.0, probing=lambda t: ca.vertcat(t, t))
    with pytest.raises(ShapeError, match="depend only on t"):
        sola.learn([1.0, 2.0], 1.0, probing=lambda t: ca.SX.sym("q") * t)
    with pytest.raises(ParameterError, match="probing must be"):
        sola.learn([1.0, 2.0], 1.0, probing="loud")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="amplitude must be positive"):
        SinusoidalProbing(amplitude=0.0)


def test_benchmark_quick_smoke(capsys: pytest.CaptureFixture[str]) -> None:
    from benchmarks.bench_critic import bench_critic, main

    assert main(["--quick"]) == 0
    assert "steps/s" in capsys.readouterr().out
    r = bench_critic(duration=0.5, repeats=1)
    assert r["steps"] == 100 and "vm" in r["backends"]
    assert r["backends"]["vm"]["steps_per_s"] > 0


def test_lemma1_candidate_matters_on_a_non_normal_problem() -> None:
    """Seed 6: A − BK is Hurwitz but not J1-decreasing for J1 = |x|²/2, so Σ = 1 at the true
    weights somewhere and Γ* is not an equilibrium of (24); with J1 = xᵀPx (Lemma 1 holds,
    J̇1 = −xᵀ(Q + PBR⁻¹BᵀP)x < 0) learning converges to the Riccati weights."""
    system, A, B, P = lq_problem(6)
    Acl = A - B @ B.T @ P
    lam, vec = np.linalg.eigh(Acl + Acl.T)
    assert lam.max() > 0  # x = vec[:, -1] has xᵀ A_cl x > 0
    truth = quadratic_truth(P)
    default = Sola(system, quadratic_basis)
    assert float(default.sigma(vec[:, -1], truth, [])) == 1.0
    x = system.x
    lyap = Sola(system, quadratic_basis, J1=x.T @ ca.DM(P) @ x)
    assert float(lyap.sigma(vec[:, -1], truth, [])) == 0.0
    res = lyap.learn(0.5 * np.ones(3), 400.0)
    assert res.success, res.message
    assert np.abs(res.final_weights - truth).max() / np.abs(truth).max() < 1e-2


# ------------------------------------------------------- Bellman-error extrapolation (extension)
def _lq3() -> tuple[ControlAffine, np.ndarray, ca.SX]:
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, -2.0, -1.5]])
    B = np.array([[0.0], [0.0], [1.0]])
    Qm, R = np.diag([1.0, 0.5, 0.1]), np.array([[0.5]])
    x = ca.SX.sym("x", 3)
    system = ControlAffine(x, ca.DM(A) @ x, ca.DM(B), x.T @ ca.DM(Qm) @ x, R, name="lq3")
    return system, sl.solve_continuous_are(A, B, Qm, R), x


def test_extrapolation_learns_riccati_weights_from_zero_where_the_printed_law_does_not() -> None:
    """Concurrent learning at 30 fixed points (Kamalapurkar et al. 2016) reaches the CARE solution
    (scipy) from Γ̂(0) = 0 without probing; the printed law (24) alone, same run, stays far off."""
    system, P, x = _lq3()
    G_true = quadratic_weights(P)
    Z = np.random.default_rng(1).uniform(-1.0, 1.0, size=(3, 30))
    J1 = 0.5 * x.T @ ca.DM(P) @ x
    plain = Sola(system, quadratic_basis, alpha1=10.0, alpha2=0.1, J1=J1)
    ext = Sola(
        system, quadratic_basis, alpha1=10.0, alpha2=0.1, J1=J1, extrapolation_points=Z, extrapolation_gain=2000.0
    )
    r0 = plain.learn([1.0, 0.0, 0.0], 20.0, probing=None)
    r1 = ext.learn([1.0, 0.0, 0.0], 20.0, probing=None)
    err0 = np.linalg.norm(r0.final_weights - G_true) / np.linalg.norm(G_true)
    err1 = np.linalg.norm(r1.final_weights - G_true) / np.linalg.norm(G_true)
    assert r1.success and err1 < 1e-8
    assert err0 > 0.5


def test_extrapolation_term_matches_numpy_sum() -> None:
    system, _, _ = _lq3()
    Z = np.random.default_rng(2).normal(size=(3, 5))
    gain = 7.0
    ext = Sola(system, quadratic_basis, extrapolation_points=Z, extrapolation_gain=gain)
    plain = Sola(system, quadratic_basis)
    G = np.random.default_rng(3).normal(size=ext.L)
    x0 = np.array([0.3, -0.2, 0.1])
    acc = np.zeros(ext.L)
    for i in range(Z.shape[1]):
        H = float(plain.H_hat(Z[:, i], G, []))
        b = np.array(plain.beta_hat(Z[:, i], G, [])).ravel()
        acc += b * H / (b @ b + 1) ** 2
    expected = np.array(plain.Gamma_dot(x0, G, [])).ravel() - gain * acc / Z.shape[1]
    np.testing.assert_allclose(np.array(ext.Gamma_dot(x0, G, [])).ravel(), expected, rtol=1e-12, atol=1e-12)


def test_extrapolation_points_are_validated() -> None:
    system, _, x = _lq3()
    with pytest.raises(ShapeError, match="extrapolation_points"):
        Sola(system, quadratic_basis, extrapolation_points=np.zeros((2, 4)), extrapolation_gain=1.0)
    with pytest.raises(ShapeError, match=r"depend only on system\.p"):
        Sola(system, quadratic_basis, extrapolation_points=ca.repmat(x, 1, 2), extrapolation_gain=1.0)
    with pytest.raises(ParameterError, match="extrapolation_gain"):
        Sola(system, quadratic_basis, extrapolation_points=np.ones((3, 4)))


def test_projection_learns_riccati_weights_from_zero() -> None:
    """Projected value iteration (the Riccati differential equation for an LQ problem) at 30 fixed
    points reaches the CARE solution (scipy) from Γ̂(0) = 0 without probing."""
    system, P, x = _lq3()
    Z = np.random.default_rng(1).uniform(-1.0, 1.0, size=(3, 30))
    sola = Sola(
        system, quadratic_basis, alpha1=10.0, alpha2=0.1, J1=0.5 * x.T @ ca.DM(P) @ x,
        projection_points=Z, projection_gain=5.0,
    )  # fmt: skip
    r = sola.learn([1.0, 0.0, 0.0], 20.0, probing=None)
    G_true = quadratic_weights(P)
    assert r.success
    assert np.linalg.norm(r.final_weights - G_true) / np.linalg.norm(G_true) < 1e-10


def test_projection_of_the_hamiltonian_matches_least_squares() -> None:
    """Π Ĥ (the added term / α_p) equals numpy's least-squares fit of Ĥ(z_i) on Φ(z_i) (nonlinear f)."""
    x = ca.SX.sym("x", 2)
    system = ControlAffine(
        x, ca.vertcat(-x[0] + x[1] + 0.3 * x[0] ** 2, -x[1] - 0.2 * x[0] * x[1]), ca.DM([[0.0], [1.0]]),
        x[0] ** 2 + x[1] ** 2, [[1.0]],
    )  # fmt: skip
    Z = np.random.default_rng(4).uniform(-0.5, 0.5, size=(2, 40))
    plain = Sola(system, quadratic_basis, alpha1=1.0)
    proj = Sola(system, quadratic_basis, alpha1=1.0, projection_points=Z, projection_gain=1.0)
    G = np.array([0.7, -0.2, 1.3])
    Phi = np.array(plain.phi.map(40)(Z)).T
    H = np.array(plain.H_hat.map(40)(Z, G, np.zeros((0, 40)))).ravel()
    fit = np.linalg.lstsq(Phi, H, rcond=None)[0]
    x0 = np.array([0.1, 0.2])
    term = np.array(proj.Gamma_dot(x0, G, [])).ravel() - np.array(plain.Gamma_dot(x0, G, [])).ravel()
    np.testing.assert_allclose(term, fit, rtol=1e-6, atol=1e-8)


def test_projection_input_is_validated() -> None:
    system, _, _ = _lq3()
    with pytest.raises(ShapeError, match="N >= L"):
        Sola(system, quadratic_basis, projection_points=np.ones((3, 4)), projection_gain=1.0)
    with pytest.raises(ParameterError, match="quadratic basis"):
        Sola(system, paper_basis, projection_points=np.ones((3, 40)), projection_gain=1.0)
    with pytest.raises(ParameterError, match="projection_gain"):
        Sola(system, quadratic_basis, projection_gain=1.0)
