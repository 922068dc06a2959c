"""The optimality-gap report of a scenario's flight, written by ``symheli report`` (the main job).

:func:`write_report` runs :func:`reference_ocp.gap.compute_gap` and writes,
atomically (the folder appears only when complete), to ``reports/<scenario>/``:

* ``report.md`` — scenario, settings, tables, figures, the reference's own
  error bars and a plain statement of what the numbers mean;
* ``data.json`` — every number of the tables (schema version inside, no timings);
* ``timings.json`` — wall times (kept apart so that data.json and report.md are
  reproducible; the only file of the folder that changes between identical runs);
* PNG figures: path, tracking errors, weights Γ̂(t), û_e vs u_e* per channel,
  ε_u(t_k), W* vs Ŵ, cost comparison.
"""

from __future__ import annotations

import json
import platform
import sys
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

from reference_ocp.gap import compute_gap

from .. import __version__
from ..interrupt import handling_interrupts
from ..io import check_output_target, dumps_json, output_directory, write_json, write_text
from ..plotting import plot_path_3d, plot_tracking_errors, plot_weights, plt, save_figure
from ..scenario import Scenario, load_scenario

__all__ = ["DATA_SCHEMA", "validate_data", "write_report"]

DATA_SCHEMA = {
    "schema_version": str,
    "scenario": dict,
    "flight": dict,
    "reference_ocp": dict,
    "samples": list,
    "statistics": dict,
}
"""Top-level keys of data.json and their types (see :func:`validate_data`)."""

_SAMPLE_KEYS = {
    "k": int, "t": float, "success": bool, "status": str, "u_hat": list, "W_hat": float, "u_hat_bias_norm": float,
}  # fmt: skip
_SAMPLE_OK_KEYS = {
    "W_star": float,
    "u_star": list,
    "eps_u": float,
    "eps_u_channels": list,
    "value_gap": float,
}


def validate_data(data: dict) -> None:
    """Check a data.json document against the schema; raise ValueError naming the first problem."""
    for key, typ in DATA_SCHEMA.items():
        if key not in data:
            raise ValueError(f"data.json: missing key {key!r}")
        if not isinstance(data[key], typ):
            raise ValueError(f"data.json: {key!r} must be {typ.__name__}; got {type(data[key]).__name__}")
    for s in data["samples"]:
        keys = dict(_SAMPLE_KEYS, **(_SAMPLE_OK_KEYS if s.get("success") else {}))
        for key, typ in keys.items():
            if key not in s:
                raise ValueError(f"data.json: sample {s.get('k')} lacks {key!r}")
            ok = isinstance(s[key], typ) or (typ is float and isinstance(s[key], int))
            if not ok:
                raise ValueError(f"data.json: sample {s.get('k')} {key!r} must be {typ.__name__}")
        if s.get("success") and len(s["u_star"]) != 4:
            raise ValueError(f"data.json: sample {s['k']} u_star must have 4 entries")
    st = data["statistics"]
    for key in ("eps_u", "value_gap", "eps_u_channels", "samples_failed", "samples_total"):
        if key not in st:
            raise ValueError(f"data.json: statistics lacks {key!r}")


def _fmt(x: object, digits: int = 4) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        if not np.isfinite(x):
            return "—"
        return f"{x:.{digits}g}"
    return str(x)


def _finite(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and bool(np.isfinite(x))


def _sum_finite(*xs: object) -> float | None:
    """Sum of the values, or None if any is missing or non-finite (never a NaN in prose)."""
    if not all(_finite(x) for x in xs):
        return None
    return float(sum(xs))  # type: ignore[arg-type]


def _figures(gap, out: Path) -> dict[str, str]:
    sim = gap.simulation
    rows = gap.data["samples"]
    good = [r for r in rows if r["success"]]
    figs: dict[str, str] = {}

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    plot_path_3d(ax, sim.x[:, 0:3], sim.rho_d)
    figs["path"] = save_figure(fig, out / "path.png").name

    fig, ax = plt.subplots(figsize=(7, 4))
    err = sim.rho_d - sim.x[:, 0:3]
    plot_tracking_errors(ax, sim.t, err, np.angle(np.exp(1j * (sim.psi_d - sim.x[:, 5]))))
    ax.set_title("true tracking errors (online learning run)")
    figs["errors"] = save_figure(fig, out / "errors.png").name

    fig, ax = plt.subplots(figsize=(7, 4))
    plot_weights(ax, sim.t, sim.weights)
    ax.set_title(f"critic weights Γ̂(t), L = {sim.weights.shape[1]}")
    figs["weights"] = save_figure(fig, out / "weights.png").name

    names = ("thrust u [N]", "w1 [N·m]", "w2 [N·m]", "w3 [N·m]")
    fig, axes = plt.subplots(4, 1, figsize=(7, 8), sharex=True)
    for j, ax in enumerate(axes):
        ax.plot([r["t"] for r in rows], [r["u_hat"][j] for r in rows], "o", label="û_e (SOLA)")
        ax.plot([r["t"] for r in good], [r["u_star"][j] for r in good], "kx", ms=8, label="u_e* (reference)")
        ax.plot([r["t"] for r in good], [r["u_lqr"][j] for r in good], "s", mfc="none", label="u_e LQR")
        first = next((tr for tr in gap.ocp_trajectories if tr is not None), None)
        if first is not None:
            ax.plot(
                first["t"], first["u_e"][:, j], "k-", lw=0.8, alpha=0.6, label="u_e*(t) from first sample"
            )
        ax.set_ylabel(names[j])
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    figs["controls"] = save_figure(fig, out / "controls.png").name

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy([r["t"] for r in good], [r["eps_u"] for r in good], "o-", label="ε_u SOLA = ‖u_e* − û_e‖")
    ax.semilogy([r["t"] for r in good], [r["eps_u_lqr"] for r in good], "s--", label="‖u_e* − u_LQR‖")
    ax.semilogy(
        [r["t"] for r in good], [r["eps_u_feedforward"] + 1e-16 for r in good], "^:", label="‖u_e*‖ (û_e ≡ 0)"
    )
    errs = [
        e for e in gap.data["reference_ocp"]["error_estimates"] if e["horizon_u0"] is not None and e["mesh_u0"] is not None
    ]
    if errs:
        ax.semilogy(
            [rows[e["k"]]["t"] for e in errs],
            [e["horizon_u0"] + e["mesh_u0"] + 1e-16 for e in errs],
            "r*",
            ms=10,
            label="estimated error of u_e* itself",
        )
    ax.set_xlabel("t_k [s]")
    ax.set_ylabel("control gap")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="center right")
    figs["eps_u"] = save_figure(fig, out / "eps_u.png").name

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot([r["t"] for r in good], [r["W_star"] for r in good], "kx-", label="W* (reference)")
    ax.plot([r["t"] for r in rows], [r["W_hat"] for r in rows], "o-", label="Ŵ = Γ̂ᵀΦ(e)")
    ax.set_xlabel("t_k [s]")
    ax.set_yscale("symlog", linthresh=1e-5)
    ax.set_ylabel("value (symlog, linear below 1e-5)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    figs["value"] = save_figure(fig, out / "value.png").name

    fig, ax = plt.subplots(figsize=(7, 4))
    tk = np.array([r["t"] for r in good])
    w = 0.8 * (np.min(np.diff(tk)) if len(tk) > 1 else 1.0) / 4
    for j, (key, lab) in enumerate(
        (("W_star", "J* (optimal)"), ("J_lqr", "LQR"), ("J_feedforward", "feedforward only"),
         ("J_sola_frozen", "SOLA, Γ̂(t_k) frozen"))
    ):  # fmt: skip
        ax.bar(tk + (j - 1.5) * w, [r[key] for r in good], width=w, label=lab)
    ax.set_yscale("log")
    ax.set_xlabel("t_k [s]")
    ax.set_ylabel(f"cost over {gap.data['reference_ocp']['horizon']:g} s")
    ax.legend(fontsize=8)
    figs["costs"] = save_figure(fig, out / "costs.png").name
    return figs


def _met(flag: object) -> str:
    return "—" if flag is None else ("yes" if flag else "**no**")


def _tolerance_line(ro: dict) -> str:
    tl = ro.get("tolerance")
    if not tl:
        return "Tolerance: not recorded."
    where = {"all": "every sample", "first": "sample 0 only", "none": "no sample"}.get(tl["checked_at"], "?")
    return (
        f"Requested tolerance: |ΔW*| ≤ {tl['tol']:g}·|W*| and ‖Δu_e*‖∞ ≤ {tl['u_tol']:g}, checked at {where}; "
        "a sample that misses it is a failed sample (status `tolerance_not_met`, kept out of the statistics)."
    )


def _markdown(data: dict, figs: dict[str, str], timings: dict) -> str:
    sc = data["scenario"]
    st = data["statistics"]
    fl = data["flight"]
    ro = data["reference_ocp"]
    rows = data["samples"]
    good = [r for r in rows if r["success"]]
    lines = [
        f"# Optimality-gap report: `{sc['name']}`",
        "",
        f"symheli {__version__}, CasADi {ca.__version__}. Regenerate with "
        f"`symheli report --scenario {sc['name']} --seed {sc['seed']}`; `data.json` holds every number below.",
        "",
        "## Scenario",
        "",
        f"- reference: `{json.dumps(sc['reference'])}`",
        f"- flight: {sc['duration']:g} s at a fixed RK4 step of {sc['dt']:g} s, seed {sc['seed']}",
        f"- critic: SOLA, formulation `{sc['critic'].get('formulation', 'paper')}`, learning "
        f"`{sc['critic'].get('learning', 'gradient')}`, basis `{sc['critic']['basis']}`, α1 = {sc['critic']['alpha1']:g}, "
        f"α2 = {sc['critic']['alpha2']:g}, Q = diag{tuple(sc['critic']['Q'])}, B_e = diag{tuple(sc['critic']['B_e'])}, "
        f"probing amplitude {tuple(sc['critic']['probing_amplitude'])} decaying with τ = {sc['critic']['probing_decay']:g} s",
        f"- disturbance bounds: force {sc['disturbance']['force_bound']:g} N, torque "
        f"{sc['disturbance']['torque_bound']:g} N·m; sensor noise bounds: position "
        f"{sc['disturbance']['noise_position']:g} m, attitude {sc['disturbance']['noise_attitude']:g} rad, "
        f"velocity {sc['disturbance']['noise_velocity']:g} m/s, rate {sc['disturbance']['noise_rate']:g} rad/s",
        "",
        "## Flight (online learning)",
        "",
        f"Status `{fl['status']}`: {fl['message']}. Final position error {_fmt(fl['final_position_error'])} m, "
        f"heading error {_fmt(fl['final_heading_error'])} rad; sup of the position error over the last half "
        f"{_fmt(fl['sup_position_error_last_half'])} m. ‖Γ̂‖ final {_fmt(fl['final_weights_norm'])}, "
        f"max {_fmt(fl['max_weights_norm'])}.",
        "",
        f"![path]({figs['path']}) ![errors]({figs['errors']})",
        "",
        f"![weights]({figs['weights']})",
        "",
        "## Ground truth: the reference optimal-control problem",
        "",
        f"Cost (11), ∫ Q(e) + u_eᵀ B_e u_e dt, on the closed loop plant + kinematic controller + feedforward with "
        f"u_e free (the isolated error system (10) is ill-posed: {ro['isolated_error_system_pbh']}). "
        f"Radau IIA degree {ro['degree']}, {ro['intervals']} intervals graded {ro['grading']:g}:1 toward t_k, "
        f"horizon {ro['horizon']:g} s, IPOPT tol {ro['tol']:g}, noise-free, warm-started from the previous sample.",
        "",
        _tolerance_line(ro),
        "",
        "Its own error: the horizon error is the cost of the tail beyond t_k + T (a tail solve from x(t_k + T)), "
        "the mesh error a Richardson estimate from the bisected mesh; the horizon and mesh are refined until their "
        "sum meets the tolerance:",
        "",
        "| sample | horizon error in W* | mesh error in W* | horizon error in u_e* | mesh error in u_e* | "
        "tolerance met | T [s] | intervals |",
        "|---|---|---|---|---|---|---|---|",
    ]
    by_k = {r["k"]: r for r in rows}
    for e in ro["error_estimates"]:
        r = by_k.get(e["k"], {})
        lines.append(
            f"| {e['k']} | {_fmt(e['horizon_value'], 3)} | {_fmt(e['mesh_value'], 3)} | "
            f"{_fmt(e['horizon_u0'], 3)} | {_fmt(e['mesh_u0'], 3)} | {_met(r.get('tolerance_met'))} | "
            f"{_fmt(r.get('ocp_horizon'), 3)} | {_fmt(r.get('ocp_intervals'))} |"
        )
    if not ro["error_estimates"]:
        lines.append("| — | not estimated | | | | | | |")
    lines += [
        "",
        "## Per sample",
        "",
        "| k | t_k [s] | status | tolerance met | W* | Ŵ | ε_u = ‖u_e* − û_e‖ | ‖u_e* − u_LQR‖ | ‖u_e*‖ | "
        "J_SOLA/J* | J_ff/J* | J_LQR/J* |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        met = _met(r.get("tolerance_met"))
        if r["success"]:
            lines.append(
                f"| {r['k']} | {r['t']:.3g} | {r['status']} | {met} | {_fmt(r['W_star'])} | {_fmt(r['W_hat'])} | "
                f"{_fmt(r['eps_u'])} | {_fmt(r['eps_u_lqr'])} | {_fmt(r['eps_u_feedforward'])} | "
                f"{_fmt(r['ratio_sola'])} | {_fmt(r['ratio_feedforward'])} | {_fmt(r['ratio_lqr'])} |"
            )
        else:
            lines.append(
                f"| {r['k']} | {r['t']:.3g} | **failed: {r['status']}** | {met} | — | {_fmt(r['W_hat'])} | "
                "— | — | — | — | — | — |"
            )
    e = st["eps_u"]
    lines += [
        "",
        f"Failed samples: {st['samples_failed']} of {st['samples_total']} (kept out of the statistics).",
        "",
        "## Statistics over the successful samples",
        "",
        "| quantity | sup | RMS | p50 | p90 |",
        "|---|---|---|---|---|",
    ]
    for key, lab in (
        ("eps_u", "ε_u (SOLA)"),
        ("eps_u_lqr", "‖u_e* − u_LQR‖"),
        ("eps_u_feedforward", "‖u_e*‖ (feedforward only)"),
        ("value_gap", "|W* − Ŵ|"),
        ("ratio_sola", "J_SOLA(Γ̂ frozen)/J*"),
        ("ratio_feedforward", "J_ff/J*"),
        ("ratio_lqr", "J_LQR/J*"),
        ("u_hat_bias_norm", "‖û_e(e = 0)‖ (bias of the learned law)"),
        ("hjb_residual_abs", "|Ĥ| along the run"),
        ("hjb_residual_abs_last_half", "|Ĥ| over the last half"),
    ):
        s = st[key]
        lines.append(f"| {lab} | {_fmt(s['sup'])} | {_fmt(s['rms'])} | {_fmt(s['p50'])} | {_fmt(s['p90'])} |")
    lines.append("")
    lines.append(
        "ε_u per channel (sup / RMS): "
        + ", ".join(f"{c} {_fmt(v['sup'], 3)} / {_fmt(v['rms'], 3)}" for c, v in st["eps_u_channels"].items())
    )
    cs = st["cost_from_start"]
    lines += [
        "",
        f"Cost from the start over {cs['window']:g} s: online learning run (with probing, disturbances and noise) "
        f"J_SOLA = {_fmt(cs['J_sola_online'])}; optimal J* = {_fmt(cs['J_star'])} "
        f"(ratio {_fmt(cs['ratio'])}); the final learned weights frozen and flown noise-free from the start: "
        f"{_fmt(cs['J_sola_frozen_final_weights_from_start'])}.",
        "",
        f"![controls]({figs['controls']})",
        "",
        f"![eps_u]({figs['eps_u']}) ![value]({figs['value']})",
        "",
        f"![costs]({figs['costs']})",
        "",
        "## What the numbers mean",
        "",
    ]
    lines += _interpretation(data)
    lines += [
        "",
        "## Timings",
        "",
        "Wall times (flight, OCP build, each solve) are in `timings.json`, the only file of this folder that "
        "differs between two runs of the same scenario and seed.",
        "",
    ]
    _ = good
    return "\n".join(lines)


def _interpretation(data: dict) -> list[str]:
    st = data["statistics"]
    ro = data["reference_ocp"]
    out = []
    eps = st["eps_u"]
    if eps["count"] == 0:
        return ["No reference solve succeeded, so no gap can be stated."]
    errs = [_sum_finite(e["horizon_u0"], e["mesh_u0"]) for e in ro["error_estimates"]]
    verr = [_sum_finite(e["horizon_value"], e["mesh_value"]) for e in ro["error_estimates"]]
    errs = [x for x in errs if x is not None]
    verr = [x for x in verr if x is not None]
    # per sample: the reference's own error in u_e* against that sample's gap ε_u
    by_k = {e["k"]: _sum_finite(e["horizon_u0"], e["mesh_u0"]) for e in ro["error_estimates"]}
    pairs = [(s["eps_u"], by_k[s["k"]]) for s in data.get("samples", [])
             if s.get("success") and _finite(s.get("eps_u")) and by_k.get(s["k"]) is not None]
    if errs and verr and pairs:
        unresolved = [(g, e) for g, e in pairs if not g > 10 * e]
        head = (
            f"its estimated error in u_e* is at most {_fmt(max(errs), 2)} and in W* at most {_fmt(max(verr), 2)}"
        )
        if not unresolved:
            worst = min(g / max(e, 1e-300) for g, e in pairs)
            out.append(
                f"- The ground truth is trustworthy here: {head}; at every sample it is at least "
                f"{worst:.1e} times smaller than that sample's gap ε_u. The gaps below are properties of the "
                "controllers, not of the reference."
            )
        else:
            gmax = max(g for g, _ in unresolved)
            out.append(
                f"- The ground truth resolves the gap at {len(pairs) - len(unresolved)} of {len(pairs)} samples "
                f"({head}). At the other {len(unresolved)} the gap ε_u (up to {_fmt(gmax, 2)}) is not 10× above "
                "that sample's error estimate: there the learned law equals the optimum to within the ground "
                "truth's accuracy, and ε_u is the size of what the reference can resolve, not a measured gap."
            )
    elif ro["error_estimates"]:
        out.append("- The reference's own error could not be estimated at any successful sample.")
    else:
        out.append("- The reference's own error was not estimated in this run (error_samples = 'none').")
    out.append(
        f"- Near-optimality bound of Theorem 3: the learned feedback term is within ε_u ≤ {_fmt(eps['sup'], 3)} "
        f"(sup over the samples; RMS {_fmt(eps['rms'], 3)}) of the optimal u_e*. For scale, the feedforward-only "
        f"controller (û_e ≡ 0) is {_fmt(st['eps_u_feedforward']['sup'], 3)} away (sup), and an LQR on the "
        f"linearised closed loop {_fmt(st['eps_u_lqr']['sup'], 3)}."
    )
    rs, rf, rl = st["ratio_sola"], st["ratio_feedforward"], st["ratio_lqr"]
    if rs["count"]:
        verdict = "better than" if _finite(rs["p50"]) and _finite(rf["p50"]) and rs["p50"] < rf["p50"] else "worse than"
        out.append(
            f"- In cost, the learned controller with its weights frozen at t_k costs a median {_fmt(rs['p50'], 3)}× the "
            f"optimum from the same state ({verdict} feedforward only, {_fmt(rf['p50'], 3)}×; LQR {_fmt(rl['p50'], 3)}×). "
            "A ratio of 1 is optimal."
        )
    b = st["u_hat_bias_norm"]
    if b["count"] and _finite(b["sup"]) and b["sup"] > 1e-12:
        out.append(
            f"- The learned law is biased: û_e(e = 0) ≠ 0 (up to {_fmt(b['sup'], 3)}, median {_fmt(b['p50'], 3)}). The paper's "
            "basis contains e, sin e, tanh e, …, whose gradients do not vanish at e = 0, so any weights that do not "
            "cancel exactly give a constant control at zero error, which cost (11) integrates over the whole horizon. "
            "A basis with ∇Φ(0) = 0 (e.g. `basis = \"quadratic\"`) has no bias."
        )
    if data.get("scenario", {}).get("critic", {}).get("formulation") == "augmented":
        out.append(
            "- The critic learns on the exact error coordinates z of the closed loop (formulation `augmented`, an "
            "extension beyond the seed): ż = f_z(z, t) + g_z u_e is the true error dynamics and is stabilisable, so "
            "its HJB equation has a solution, the optimum taken here on the same closed loop."
        )
    else:
        out.append(
            "- The critic learns on the model error system (10), ė = f_e(e) + g u_e. That system is not the true "
            "error dynamics off the reference (the feedforward reacts to e) and it is not stabilisable (see above), "
            "so its HJB equation (14) has no solution to converge to; the optimum here is taken on the true closed "
            "loop."
        )
    out.append(
        f"- The HJB residual |Ĥ| that the tuning law (24) drives down is {_fmt(st['hjb_residual_abs_last_half']['rms'], 3)} "
        f"(RMS over the last half of the flight) versus {_fmt(st['hjb_residual_abs']['sup'], 3)} at its worst: a small Ĥ "
        "along the visited states does not by itself make û_e optimal."
    )
    return out


def write_report(
    scenario: Scenario | str | Path | None = None,
    out_dir: str | Path | None = None,
    *,
    samples: int | None = None,
    seed: int | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> Path:
    """Compute the gap and write the report folder atomically; return its path.

    Raises
    ------
    ScenarioError, OutputError
        For a bad scenario, or an output location that is unwritable or not
        symheli's to replace (checked before any work; see :mod:`symheli.io`).
    """
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    out = Path(out_dir) if out_dir is not None else Path("reports") / sc.name
    check_output_target(out, command="report")
    with handling_interrupts():  # Ctrl-C stops the report, also from Python (CasADi would swallow it)
        gap = compute_gap(sc, samples=samples, seed=seed, progress=progress)
        validate_data(json.loads(dumps_json(gap.data)))
        with output_directory(out, command="report") as tmp:
            figs = _figures(gap, tmp)
            write_json(tmp / "data.json", gap.data)
            write_json(tmp / "timings.json", {**gap.timings, "machine": _machine()})
            write_text(tmp / "report.md", _markdown(gap.data, figs, gap.timings))
    return out


def _machine() -> str:
    return f"{platform.processor() or platform.machine()}, Python {sys.version.split()[0]}"
