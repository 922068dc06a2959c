"""Which critic basis can represent the optimal value at the hover samples: measurements.

Usage::

    python -m benchmarks.critic_basis [--scenario hover_augmented helix_augmented]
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
* the cost J (11) of each variant's frozen law û_e = −½B_e⁻¹g_zᵀ∇Ŵ from every sample state over the
  report's horizon (RK4 at 1 ms, as the report's J_SOLA), divided by W*;
* the size of the projection's linear operator Ψ for each basis (nonzeros above 1e-6 of its largest
  equilibrated entry), which the compiled learning loop would multiply in every RK4 stage.

Writes ``basis.md`` and ``basis.json`` (atomically) to ``--out``. The degree-2–4 basis (L = 3045)
takes several minutes (Newton on 6090 points).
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
BOXES = (100.0, 1000.0)
"""Projection boxes (multiples of the scenario's) for the quadratic basis: up to about the visited region."""


def _basis(z: ca.SX, lo: int, hi: int, even: bool, subset: tuple[int, ...] | None = None) -> ca.SX:
    """Monomials of degree lo … hi (even degrees only if ``even``); degrees > 2 on ``subset`` of z only."""
    zs = z if subset is None else ca.vertcat(*[z[i] for i in subset])
    return ca.vertcat(*[polynomial_basis(z if d == 2 else zs, d, d) for d in range(lo, hi + 1)
                        if not (even and d % 2)])


def projected_fixed_point(
    cl: ClosedLoop, phi: ca.SX, rng_seed: int = 1, max_iter: int = 8, box: float = 1.0
) -> dict:
    """Γ with G⁻¹(1/N)ΣΦ(z_i)Ĥ(z_i; Γ) = 0 on N = 2L points of the scenario's box × ``box`` (Newton from Riccati)."""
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

    P, _ = ec.riccati(0.0)
    Gv = np.zeros(L)
    Gv[:105] = quadratic_weights(P)  # the degree-2 block comes first in every basis here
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
    z = ca.SX.sym("z", 14)
    y = ca.vertcat(z[0:6], ec.functions["velocity_error"](z, 0.0), z[12:14])
    T = ca.Function("T", [z], [y])
    Tz = np.array(ca.Function("Tz", [z], [ca.jacobian(y, z)])(np.zeros(14)))
    Py = np.linalg.solve(Tz.T, np.linalg.solve(Tz.T, P).T).T
    Py = (Py + Py.T) / 2
    ysym = ca.vertcat(zsym[0:6], ec.functions["velocity_error"](zsym, 0.0), zsym[12:14])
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
    if not skip_degree_4:
        phi = _basis(zsym, 2, 4, False, NO_RATES)
        fp = projected_fixed_point(cl, phi)
        Wf, Gv = fp.pop("W"), fp.pop("weights")
        out["variants"]["projected fixed point, degree 2 on z, 3–4 on z without the body rates"] = {
            **fp, "ratio": [float(np.array(Wf(zk)).ravel() @ Gv / w) for zk, w in zip(zs, Wstar, strict=True)],
            "J_ratio": j_ratios(phi, Gv)}
    return out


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
            lines.append(f"| {label} | {v['L']} | {nz} | {', '.join(f'{x:.4f}' for x in v['ratio'])} | "
                         f"{_jr(v['J_ratio'], ray['sample'])} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.critic_basis", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["hover_augmented", "helix_augmented"])
    ap.add_argument("--out", default="reports/augmented_critic_basis")
    ap.add_argument("--skip-degree-4", action="store_true", help="only the quadratic bases (fast)")
    args = ap.parse_args(argv)
    results = [measure(s, args.skip_degree_4) for s in args.scenario]
    with output_directory(Path(args.out)) as tmp:  # replaces only a folder symheli wrote
        write_text(tmp / "basis.json", dumps_json(results, indent=2) + "\n")
        write_text(tmp / "basis.md", _markdown(results))
    print(_markdown(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
