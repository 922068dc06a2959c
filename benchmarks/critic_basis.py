"""Which critic basis can represent the optimal value at the hover samples: measurements.

Usage::

    python -m benchmarks.critic_basis [--scenario hover_augmented_quadratic helix_augmented]
                                      [--out reports/augmented_critic_basis] [--skip-degree-4]

For an augmented scenario whose gap report is committed (``reports/<scenario>/data.json``, the sample
states and the collocation ground truth W*), this measures:

* **the ray**: W*(z(s)) for z(s) = s·z_k along the ray from the reference to the sample state z_k
  with the worst Ŵ/W* of the committed report (the reference OCP :class:`HelicopterOCP` solved from
  xa = Ψ⁻¹(s·z_k, t_k)), and the least-squares fit W*(s) = a s² + b s³ + c s⁴: a is the quadratic part,
  b the odd (cubic) part, c the quartic part along the ray;
* **the projected fixed points**: for a basis Φ on z, the weights Γ at which the least-squares
  projection of the Hamiltonian (23) on the basis vanishes, G⁻¹ (1/N) Σ_i Φ(z_i) Ĥ(z_i; Γ) = 0, over
  N = 2L points z_i uniform in the scenario's projection box (``critic.extrapolation_scale``). That is
  the equilibrium the projected value iteration (``critic.learning = "projection"``) converges to; on
  the small shipped box it is the Taylor (Al'brekht) solution of the HJB equation up to the basis'
  degree. Solved offline by Newton's method from the Riccati weights (the Jacobian is Σ Φ_i β̂_iᵀ,
  β̂ = ∂Ĥ/∂Γ of (24)), then Ŵ/W* at every sample of the committed report. Bases: quadratic on z
  (the shipped one), even 2 + 4 (``basis = "quartic"``), all monomials of degree 2–4;
* **the Riccati quadratic in velocity-error coordinates** y = (z_ρ, z_Θ, e(z), z_ζ, z_ζ̇) (the cost
  (11) is exactly quadratic in e): Ŵ = yᵀ P_y y with P_y = T⁻ᵀ P T⁻¹, T = ∂y/∂z(0);
* **bases on y** (Φ(z) = φ(y(z)); ∇_zΦ by the chain rule, no inverse map needed): the projected
  fixed point of the quadratic in y (shipped box and × 100), of the union of the quadratics in y and
  in z (L = 174), of the quadratic in y plus degree 3–4 monomials of a few components of y, of all
  monomials of degree 2–3 in y (L = 665) and, for comparison, of degree 2–3 in z;
* the cost J (11) of each variant's frozen law û_e = −½B_e⁻¹g_zᵀ∇Ŵ from every sample state over the
  report's horizon (RK4 at 1 ms, as the report's J_SOLA), divided by W*;
* the size of the projection's linear operator Ψ for each basis (nonzeros above 1e-6 of its largest
  equilibrated entry), which the compiled learning loop would multiply in every RK4 stage;
* the cost of evaluating the whole projection ΠĤ(Γ̂) once (one RK4 stage of a projected-value-
  iteration critic) for the candidate bases: the shipped specialised form (quadratic on z only) and
  the general dense form any other basis needs (:func:`general_projection`).

Writes ``basis.md`` and ``basis.json`` (atomically) to ``--out``. About 4 minutes on 2 shared cores,
most of it the degree-2–4 basis (L = 3045, Newton on 6090 points).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import casadi as ca
import numpy as np

from reference_ocp.helicopter import HelicopterOCP
from symheli.basis import polynomial_basis, quadratic_weights
from symheli.closed_loop import ClosedLoop
from symheli.io import dumps_json, output_directory, write_text
from symheli.scenario import load_scenario

from .machine import machine_line

RAY = (-1.0, -0.5, 0.1, 0.25, 0.5, 0.75, 1.0)
BASES = {"quadratic (shipped)": (2, 2, False), "even 2 + 4 (quartic)": (2, 4, True), "degree 2–4": (2, 4, False)}
NO_RATES = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 13)
"""The components of z without the body rates (the rates carry little of the non-quadratic part)."""
EXTRAPOLATION_SEED_BENCH = 3
"""Seed of the points of :func:`time_projection`."""
Y_SAME = (0, 1, 2, 3, 4, 5, 12, 13)
"""The components of z that y(z) keeps unchanged (position, attitude, ζ, ζ̇)."""
BOXES = (100.0, 1000.0)
"""Projection boxes (multiples of the scenario's) for the quadratic basis: up to about the visited region."""


def _basis(z: ca.SX, lo: int, hi: int, even: bool, subset: tuple[int, ...] | None = None) -> ca.SX:
    """Monomials of degree lo … hi (even degrees only if ``even``); degrees > 2 on ``subset`` of z only."""
    zs = z if subset is None else ca.vertcat(*[z[i] for i in subset])
    return ca.vertcat(*[polynomial_basis(z if d == 2 else zs, d, d) for d in range(lo, hi + 1)
                        if not (even and d % 2)])


def velocity_coordinates(cl: ClosedLoop, z: ca.SX) -> ca.SX:
    """y(z) = (z_ρ, z_Θ, e(z), z_ζ, z_ζ̇): z with its body-velocity block replaced by the velocity error e (9).

    The cost (11) is exactly quadratic in e. At t = 0 (the hover and the helix are stationary in the
    heading frame, so e(z, t) does not depend on t there).
    """
    return cl.error_coordinates.velocity_coordinates(z)


def velocity_riccati(cl: ClosedLoop) -> np.ndarray:
    """P_y = T⁻ᵀ P T⁻¹ with T = ∂y/∂z(0): the Riccati quadratic zᵀPz written in y (to first order)."""
    P, _ = cl.error_coordinates.riccati(0.0)
    z = ca.SX.sym("z", 14)
    Tz = np.array(ca.Function("Tz", [z], [ca.jacobian(velocity_coordinates(cl, z), z)])(np.zeros(14)))
    Py = np.linalg.solve(Tz.T, np.linalg.solve(Tz.T, P).T).T
    return (Py + Py.T) / 2


def projected_fixed_point(
    cl: ClosedLoop, phi: ca.SX, rng_seed: int = 1, max_iter: int = 8, box: float | np.ndarray = 1.0,
    init: np.ndarray | None = None,
) -> dict:
    """Γ with G⁻¹(1/N)ΣΦ(z_i)Ĥ(z_i; Γ) = 0 on N = 2L points of the scenario's box × ``box`` (scalar or per component).

    Newton from ``init`` (default: the Riccati weights in the degree-2 block, zero elsewhere).
    """
    ec = cl.error_coordinates
    sz = ec.system
    z, t = sz.x, sz.p
    L = phi.numel()
    G = ca.SX.sym("G", L)
    dphi = ca.jacobian(phi, z)
    Wx = dphi.T @ G
    C = sz.g @ ca.DM(sz.R_inv) @ sz.g.T
    H = sz.Q + G.T @ dphi @ sz.f - 0.25 * Wx.T @ C @ Wx  # (23)
    beta = dphi @ sz.f - 0.5 * dphi @ C @ Wx  # ∂Ĥ/∂Γ̂ (24)
    chunk = 500
    hb = ca.Function("hb", [z, G, t], [H, beta]).map(chunk)
    fphi = ca.Function("phi", [z], [phi])
    scale = box * np.asarray(cl.scenario.critic.extrapolation_scale)
    N = 2 * L
    Z = scale[:, None] * np.random.default_rng(rng_seed).uniform(-1, 1, size=(14, N))
    Phi = np.array(fphi.map(N)(Z))
    d = np.sqrt(np.mean(Phi**2, axis=1))  # equilibration: monomials of a small box differ in scale

    def normal(Gv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        J, F = np.zeros((L, L)), np.zeros(L)
        for a in range(0, N, chunk):
            n = min(chunk, N - a)
            Zc = np.hstack([Z[:, a : a + n], np.zeros((14, chunk - n))])
            Hh, Bh = (np.array(x)[:, :n] for x in hb(Zc, Gv, 0.0))
            J += Phi[:, a : a + n] @ Bh.T
            F += Phi[:, a : a + n] @ Hh.ravel()
        return J / N, F / N

    if init is None:
        P, _ = ec.riccati(0.0)
        Gv = np.zeros(L)
        Gv[:105] = quadratic_weights(P)  # the degree-2 block comes first in every basis here
    else:
        Gv = np.array(init, dtype=float)
    steps = []
    for _ in range(max_iter):
        J, F = normal(Gv)
        dx = np.linalg.solve(J / np.outer(d, d), -F / d) / d
        Gv = Gv + dx
        steps.append(float(np.linalg.norm(dx * d) / max(np.linalg.norm(Gv * d), 1e-300)))
        if steps[-1] < 1e-7:
            break
    J0, _ = normal(np.zeros(L))  # at Γ = 0, ΦΣβ̂ᵀ is the linear part: Ψ = G⁻¹ J0
    Gram = Phi @ Phi.T / N
    Psi = np.linalg.solve(Gram / np.outer(d, d), J0 / d[:, None]) / d[:, None]
    Ps = np.abs(Psi * d[:, None] / d[None, :])
    return {
        "L": L,
        "points": N,
        "weights": Gv,
        "newton_relative_steps": steps,
        "psi_nonzeros": int(np.sum(Ps > 1e-6 * Ps.max())),
        "W": fphi,
    }


def general_projection(cl: ClosedLoop, phi: ca.SX, points: np.ndarray) -> ca.Function:
    """Π Ĥ(Γ) = G⁻¹(1/N)Σ_i Φ(z_i)Ĥ(z_i; Γ) for any basis Φ on z, as a dense compiled ``Function(Γ) -> ΠĤ``.

    Ĥ(z_i; Γ) = Q(z_i) + a_iᵀΓ − ¼‖M_iΓ‖² (23) with a_i = ∇Φ(z_i) f_z(z_i), M_i = B_e^{-½} g_zᵀ ∇Φ(z_i)ᵀ
    (g_z constant), so Π Ĥ = b + ΨΓ − ¼ G⁻¹(1/N) Φ (‖M_iΓ‖²)_i. For the quadratic basis the last term
    collapses to w(P̂CP̂) (a 14 × 14 product, :func:`symheli.critic._projection_term`); for any other
    basis it needs the 4N × L matrix of the M_i in every evaluation: this is what a projected-value-
    iteration critic on that basis would evaluate in every RK4 stage of the learning loop.
    """
    sz = cl.error_coordinates.system
    z = sz.x
    Z = np.asarray(points, dtype=float)
    N, L = Z.shape[1], phi.numel()
    dphi = ca.jacobian(phi, z)
    g = np.array(ca.Function("g", [z, sz.p], [sz.g])(np.zeros(14), 0.0))
    Rh = np.diag(1.0 / np.sqrt(np.diag(np.linalg.inv(sz.R_inv))))  # B_e^{-1/2} (diagonal B_e)
    pts = ca.Function("pts", [z, sz.p], [phi, dphi @ sz.f, sz.Q, ca.DM(Rh @ g.T) @ dphi.T]).map(N)
    Phi, A, q, M = (np.array(x) for x in pts(Z, np.zeros((1, N))))
    M = M.reshape(4, N, L).transpose(1, 0, 2).reshape(4 * N, L)  # rows 4i … 4i+3: M_i
    Gram = Phi @ Phi.T / N
    d = np.sqrt(np.diag(Gram))
    Gh = Gram / np.outer(d, d)
    proj = np.linalg.solve(Gh, Phi / N / d[:, None]) / d[:, None]  # G⁻¹(1/N)Φ, L × N
    b, Psi = proj @ q.ravel(), proj @ A.T
    G = ca.MX.sym("Gamma", L)
    u = ca.reshape(ca.mtimes(ca.DM(M), G), 4, N)
    out = ca.DM(b) + ca.mtimes(ca.DM(Psi), G) - 0.25 * ca.mtimes(ca.DM(proj), ca.sum1(u**2).T)
    fn = ca.Function("general_projection", [G], [out], ["Gamma"], ["Pi_H"])
    fn.dense = (b, Psi, proj, M)  # the same operator as numpy arrays (for the BLAS timing)
    return fn


def _numpy_projection(dense: tuple, G: np.ndarray) -> np.ndarray:
    b, Psi, proj, M = dense
    u = (M @ G).reshape(-1, 4)
    return b + Psi @ G - 0.25 * proj @ np.sum(u**2, axis=1)


def _loop_time(fn: ca.Function, L: int, G: np.ndarray, steps: int = 200, repeats: int = 5) -> float:
    """Seconds per evaluation of ``fn`` inside a CasADi loop (``mapaccum`` of Γ ← Γ + 10⁻⁹ ΠĤ(Γ)).

    The loop runs in CasADi's virtual machine, so Python's call overhead (~20 µs) is not counted,
    as in the compiled learning loop.
    """
    g = ca.MX.sym("g", L)
    step = ca.Function("projection_step", [g], [g + 1e-9 * fn(g)])
    loop = step.mapaccum(steps)
    loop(G)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        loop(G)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) / steps


def time_projection(cl: ClosedLoop, phi: ca.SX, repeats: int = 21) -> dict:
    """Median wall time of one :func:`general_projection` evaluation on N = 2L points (one RK4 stage's worth)."""
    L = phi.numel()
    rng = np.random.default_rng(EXTRAPOLATION_SEED_BENCH)
    pts = np.asarray(cl.scenario.critic.extrapolation_scale)[:, None] * rng.uniform(-1, 1, size=(14, 2 * L))
    fn = general_projection(cl, phi, pts)
    G = rng.normal(size=L)

    def median(f) -> float:
        f()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            times.append(time.perf_counter() - t0)
        return float(np.median(times))

    stage = _loop_time(fn, L, G)
    stage_np = median(lambda: _numpy_projection(fn.dense, G))
    dt = cl.scenario.dt
    N = 2 * L
    return {"L": L, "points": N, "stage_s": stage, "stage_numpy_s": stage_np, "macs": 4 * N * L + L * L + L * N,
            "rtf_bound": dt / (4 * min(stage, stage_np))}


def frozen_rollout(cl: ClosedLoop, phi: ca.SX, weights: np.ndarray, dt: float = 1e-3):
    """The cost (11) of the frozen critic law û_e = −½B_e⁻¹g_zᵀ∇Φ(z)ᵀΓ: ``cost(xa0, t0, horizon) -> J``.

    As ``HelicopterOCP.rollout(policy="sola")`` (same dynamics ``tracking_rhs``, cost ``tracking_cost``,
    RK4 at 1 ms, loop in compiled CasADi), for a basis that is not the scenario's.
    """
    from symheli.integrators import FixedStepSimulator, rk4_step

    ec = cl.error_coordinates
    sz = ec.system
    g = np.array(ca.Function("g", [sz.x, sz.p], [sz.g])(np.zeros(14), 0.0))
    grad = ca.jacobian(phi, sz.x).T @ ca.DM(weights)  # ∇ΦᵀΓ with the weights as constants
    law = ca.Function("law", [sz.x], [-0.5 * ca.DM(sz.R_inv @ g.T) @ grad])
    s = ca.SX.sym("s", 15)
    t = ca.SX.sym("t")
    u = law(ec.functions["error_coordinates"](s[:14], t))
    F, Lc = cl.functions["tracking_rhs"], cl.functions["tracking_cost"]
    rhs = ca.Function("rollout_basis", [s, t, ca.SX.sym("w", 0)], [ca.vertcat(F(s[:14], u, t), Lc(s[:14], u, t))])
    sim = FixedStepSimulator(rk4_step(rhs, dt), dt, chunk=5000)

    def cost(xa0: np.ndarray, t0: float, horizon: float) -> float:
        res = sim.run(np.concatenate([xa0, [0.0]]), t0, round(horizon / dt))
        return float(res.x[-1, 14]) if res.success else float("nan")

    return cost


def measure(name: str, skip_degree_4: bool = False) -> dict:
    """All measurements of one augmented scenario with a committed report (see the module docstring)."""
    sc = load_scenario(name)
    cl = ClosedLoop(sc)
    ec = cl.error_coordinates
    if ec is None:
        raise ValueError(f"{name}: needs formulation = 'augmented'")
    data = json.loads((Path(__file__).resolve().parents[1] / "reports" / name / "data.json").read_text())
    psi = ec.functions["error_coordinates"]
    samples = [s for s in data["samples"] if s.get("success")]
    zs = [np.array(psi(np.array(s["state"]), s["t"])).ravel() for s in samples]
    Wstar = np.array([s["W_star"] for s in samples])
    shipped = np.array([s["W_hat"] for s in samples]) / Wstar
    P, _ = ec.riccati(0.0)
    out: dict = {"scenario": name, "t": [s["t"] for s in samples], "W_star": Wstar.tolist(),
                 "shipped_flight": shipped.tolist(), "shipped_flight_J_ratio": [s["ratio_sola"] for s in samples],
                 "variants": {}}
    zsym = ec.system.x

    def j_ratios(phi: ca.SX, weights: np.ndarray) -> list[float]:
        """J of the frozen law from every sample state over the report's horizon, divided by W*."""
        cost = frozen_rollout(cl, phi, weights)
        return [cost(np.array(s["state"]), s["t"], s["ocp_horizon"]) / w for s, w in zip(samples, Wstar, strict=True)]

    out["variants"]["Riccati zᵀPz (any quadratic critic near z = 0)"] = {
        "ratio": [float(z @ P @ z / w) for z, w in zip(zs, Wstar, strict=True)], "L": 105,
        "J_ratio": j_ratios(_basis(zsym, 2, 2, False), quadratic_weights(P))}
    # the ray to the worst sample after the first
    k = 1 + int(np.argmax(np.abs(shipped[1:] - 1)))
    ocp = HelicopterOCP(sc, closed_loop=cl)
    inv = ec.functions["error_coordinates_inverse"]
    Wray = [float(ocp.solve(np.array(inv(s * zs[k], samples[k]["t"])).ravel(), samples[k]["t"],
                            warm_start=False)["value"]) for s in RAY]
    s = np.array(RAY)
    coef = np.linalg.lstsq(np.stack([s**2, s**3, s**4], axis=1), np.array(Wray), rcond=None)[0]
    out["ray"] = {"sample": k, "s": list(RAY), "W_star": Wray, "fit_a_b_c": coef.tolist(),
                  "zPz": float(zs[k] @ P @ zs[k])}
    # Riccati quadratic in velocity-error coordinates
    ysym = velocity_coordinates(cl, zsym)
    T = ca.Function("T", [zsym], [ysym])
    Py = velocity_riccati(cl)
    out["variants"]["Riccati yᵀP_y y, y = (z_ρ, z_Θ, e(z), z_ζ) (velocity-error coordinates)"] = {
        "ratio": [float(np.array(T(zk)).ravel() @ Py @ np.array(T(zk)).ravel() / w)
                  for zk, w in zip(zs, Wstar, strict=True)], "L": 105,
        "J_ratio": j_ratios(ysym.T @ ca.DM(Py) @ ysym, np.ones(1))}
    for m in BOXES:
        phi = _basis(zsym, 2, 2, False)
        fp = projected_fixed_point(cl, phi, box=m)
        Wf, Gv = fp.pop("W"), fp.pop("weights")
        out["variants"][f"projected fixed point, quadratic, box × {m:g}"] = {
            **fp, "ratio": [float(np.array(Wf(zk)).ravel() @ Gv / w) for zk, w in zip(zs, Wstar, strict=True)],
            "J_ratio": j_ratios(phi, Gv)}
    for label, (lo, hi, even) in BASES.items():
        if skip_degree_4 and hi == 4:
            continue
        t0 = time.perf_counter()
        phi = _basis(zsym, lo, hi, even)
        fp = projected_fixed_point(cl, phi)
        Wf = fp.pop("W")
        Gv = fp.pop("weights")
        out["variants"][f"projected fixed point, {label}"] = {
            **fp,
            "ratio": [float(np.array(Wf(zk)).ravel() @ Gv / w) for zk, w in zip(zs, Wstar, strict=True)],
            "J_ratio": j_ratios(phi, Gv),
            "wall_s": time.perf_counter() - t0,
        }
    # bases on the velocity-error coordinates y(z) (Φ(z) = φ(y(z)), differentiated by the chain rule)
    ysym = velocity_coordinates(cl, zsym)
    qy = polynomial_basis(ysym, 2, 2)
    wy = quadratic_weights(velocity_riccati(cl))
    zq_extra = [zsym[i] * zsym[j] for i in range(14) for j in range(i, 14)
                if not (i in Y_SAME and j in Y_SAME)]  # z-monomials that are not already y-monomials

    def y_sub(sub: tuple[int, ...], lo: int, hi: int) -> ca.SX:
        return polynomial_basis(ca.vertcat(*[ysym[i] for i in sub]), hi, lo)

    y_variants = [
        ("quadratic in y", qy, 1.0),
        ("quadratic in y, box × 100", qy, 100.0),
        ("quadratic in y ∪ quadratic in z", ca.vertcat(qy, *zq_extra), 1.0),
        ("quadratic in y ∪ quadratic in z, box × 100", ca.vertcat(qy, *zq_extra), 100.0),
        ("quadratic in y + degree 3–4 in (y_ρ, y_ζ, y_ζ̇)", ca.vertcat(qy, y_sub((0, 1, 2, 12, 13), 3, 4)), 1.0),
        ("quadratic in y + degree 3 in (y_ρ, y_Θ, e)", ca.vertcat(qy, y_sub(tuple(range(12)), 3, 3)), 1.0),
        ("degree 2–3 in y", ca.vertcat(qy, polynomial_basis(ysym, 3, 3)), 1.0),
        ("degree 2–3 in z", _basis(zsym, 2, 3, False), 1.0),
    ]
    # a box as large as the visited region: half-widths |z_k| of the worst sample (at least the shipped box)
    visited = np.maximum(np.abs(zs[k]) / np.asarray(sc.critic.extrapolation_scale), 1.0)
    for f in (0.1, 1.0):
        y_variants.append((f"quadratic in y, box = {f:g}·abs(z_{k}) per component", qy, f * visited))
        y_variants.append((f"degree 2–3 in y, box = {f:g}·abs(z_{k}) per component",
                           ca.vertcat(qy, polynomial_basis(ysym, 3, 3)), f * visited))
    for label, phi, m in y_variants:
        t0 = time.perf_counter()
        init = None if "in z" in label and "in y" not in label else np.concatenate([wy, np.zeros(phi.numel() - 105)])
        fp = projected_fixed_point(cl, phi, box=m, init=init)
        Wf, Gv = fp.pop("W"), fp.pop("weights")
        out["variants"][f"projected fixed point, {label}"] = {
            **fp, "ratio": [float(np.array(Wf(zk)).ravel() @ Gv / w) for zk, w in zip(zs, Wstar, strict=True)],
            "J_ratio": j_ratios(phi, Gv), "wall_s": time.perf_counter() - t0}
    if not skip_degree_4:
        phi = _basis(zsym, 2, 4, False, NO_RATES)
        fp = projected_fixed_point(cl, phi)
        Wf, Gv = fp.pop("W"), fp.pop("weights")
        out["variants"]["projected fixed point, degree 2 on z, 3–4 on z without the body rates"] = {
            **fp, "ratio": [float(np.array(Wf(zk)).ravel() @ Gv / w) for zk, w in zip(zs, Wstar, strict=True)],
            "J_ratio": j_ratios(phi, Gv)}
    return out


def projection_costs(name: str) -> list[dict]:
    """Wall time of the projection ΠĤ(Γ) per RK4 stage for the candidate bases (:func:`time_projection`).

    First row: the shipped specialised form for the quadratic basis on z (b + ΨΓ − w(P̂CP̂),
    :func:`symheli.critic._projection_term`, an SX Function on the scenario's points); then the general
    form (the only one for a basis that is not quadratic in z), in CasADi and in numpy/BLAS.
    """
    from symheli.closed_loop import projection_points
    from symheli.critic import _projection_term

    cl = ClosedLoop(load_scenario(name))
    sz = cl.error_coordinates.system
    z = sz.x
    y = velocity_coordinates(cl, z)
    G = ca.SX.sym("G", 105)
    pts = projection_points(210, cl.scenario.critic.extrapolation_scale)
    ship = ca.Function("shipped_projection", [G], [_projection_term(sz, _basis(z, 2, 2, False), G, pts, None)])
    st = _loop_time(ship, 105, np.random.default_rng(EXTRAPOLATION_SEED_BENCH).normal(size=105))
    rows = [{"basis": "quadratic in z, shipped specialised form", "L": 105, "points": 210, "stage_s": st,
             "macs": 105 * 105 + 2 * 14**3,
             "stage_numpy_s": float("nan"), "rtf_bound": cl.scenario.dt / (4 * st)}]
    zq_extra = [z[i] * z[j] for i in range(14) for j in range(i, 14) if not (i in Y_SAME and j in Y_SAME)]
    for label, phi in [("quadratic in z, general form", _basis(z, 2, 2, False)),
                       ("quadratic in y", polynomial_basis(y, 2, 2)),
                       ("quadratic in y ∪ quadratic in z", ca.vertcat(polynomial_basis(y, 2, 2), *zq_extra)),
                       ("degree 2–3 in y", polynomial_basis(y, 3, 2))]:
        rows.append({"basis": label, **time_projection(cl, phi)})
    return rows


def _jr(j: list[float], k: int) -> str:
    fin = [x for x in j if np.isfinite(x)]
    med = f"{np.median(fin):.4f}" if fin else "—"
    jk = f"{j[k]:.4f}" if np.isfinite(j[k]) else "diverged"
    return f"{med}; {jk}" + (f" ({len(j) - len(fin)} diverged)" if len(fin) < len(j) else "")


def _markdown(results: list[dict]) -> str:
    lines = [
        "# Which basis represents W* at the samples: projected fixed points, the ray, coordinates",
        "",
        f"Machine: {machine_line()}. Regenerate: `python -m benchmarks.critic_basis`.",
        "Ŵ/W* at the samples of the committed gap report (W* = collocation ground truth). The projected",
        "fixed point is where projected value iteration converges on the scenario's projection box (offline,",
        "Newton); Ψ nonzeros: entries of the projection's linear operator above 1e-6 of the largest (the",
        "shipped loop multiplies ~3 000 of them per RK4 stage, its whole right-hand side is ~9 000 instructions).",
        "",
    ]
    for r in results:
        ray = r["ray"]
        a, b, c = ray["fit_a_b_c"]
        lines += [
            f"## {r['scenario']}",
            "",
            f"Ray to sample {ray['sample']} (t = {r['t'][ray['sample']]} s): W*(s·z) at s = "
            + ", ".join(f"{s:g}: {w:.4g}" for s, w in zip(ray["s"], ray["W_star"], strict=True))
            + f". Fit a s² + b s³ + c s⁴: a = {a:.4g} (zᵀPz = {ray['zPz']:.4g}), b = {b:.3g}, c = {c:.4g}.",
            "",
            "| variant | L | Ψ nonzeros | Ŵ/W* at t = " + ", ".join(f"{t:g}" for t in r["t"])
            + " | J/J* of the frozen law (median; at t = " + f"{r['t'][ray['sample']]:g}) |",
            "|---|---|---|---|---|",
            f"| flown, shipped scenario (report) | 105 | — | {', '.join(f'{x:.4f}' for x in r['shipped_flight'])} | "
            f"{_jr(r['shipped_flight_J_ratio'], ray['sample'])} |",
        ]
        for label, v in r["variants"].items():
            nz = v.get("psi_nonzeros", "—")
            steps = v.get("newton_relative_steps", [0.0])
            if steps[-1] > 1e-6:
                label = f"{label} (Newton not converged: last relative step {steps[-1]:.2g})"
            lines.append(f"| {label} | {v['L']} | {nz} | {', '.join(f'{x:.4f}' for x in v['ratio'])} | "
                         f"{_jr(v['J_ratio'], ray['sample'])} |")
        lines.append("")
    return "\n".join(lines)


def _cost_markdown(rows: list[dict], name: str) -> str:
    lines = [
        f"## Cost of the projection ΠĤ(Γ̂) per RK4 stage ({name}, N = 2L points)",
        "",
        "CasADi: seconds per evaluation inside a CasADi loop (`mapaccum` over 200 evaluations, median of 5;",
        "no Python overhead, as in the learning loop); numpy: one BLAS evaluation called from Python (median",
        "of 21). Machine shared with other jobs: noisy. RTF bound = dt / (4 × the faster time): the real-time",
        "factor the learning loop could not exceed even if the projection were all it computed (the shipped",
        "loop's whole right-hand side adds f_z, (24) and the controller). Multiply-adds per evaluation: ΨΓ̂ and",
        "w(P̂CP̂) for the specialised form (dense count); 4NL (the M_iΓ̂) + L² (ΨΓ̂) + LN (G⁻¹Φ) for the general",
        "form. The shipped loop is compiled C and runs at RTF ≈ 400, above the first row's bound for the CasADi",
        "virtual machine: compare the rows with each other, not with the compiled loop.",
        "",
        "| basis | L | N | multiply-adds | CasADi loop (ms) | numpy / BLAS (ms) | RTF bound |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        npy = f"{1e3 * r['stage_numpy_s']:.3f}" if np.isfinite(r["stage_numpy_s"]) else "—"
        lines.append(f"| {r['basis']} | {r['L']} | {r['points']} | {r['macs']} | {1e3 * r['stage_s']:.3f} | {npy} | "
                     f"{r['rtf_bound']:.3g} |")
    return "\n".join([*lines, ""])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.critic_basis", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["hover_augmented_quadratic", "helix_augmented"])
    ap.add_argument("--out", default="reports/augmented_critic_basis")
    ap.add_argument("--skip-degree-4", action="store_true", help="only the quadratic bases (fast)")
    args = ap.parse_args(argv)
    results = [measure(s, args.skip_degree_4) for s in args.scenario]
    costs = projection_costs(args.scenario[0])
    md = _markdown(results) + "\n" + _cost_markdown(costs, args.scenario[0])
    with output_directory(Path(args.out), command="critic_basis") as tmp:  # replaces only a folder symheli wrote
        write_text(tmp / "basis.json", dumps_json({"scenarios": results, "projection_cost": costs}, indent=2) + "\n")
        write_text(tmp / "basis.md", md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
