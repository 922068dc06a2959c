"""Run every benchmark and write ``reports/benchmarks.md`` + ``reports/benchmarks.json`` (+ figures).

Usage::

    python -m benchmarks [--quick] [--only NAME ...] [--repeat N] [--out reports]

Each benchmark module lives in ``benchmarks/`` and exposes a function that
returns its numbers as a dict (medians of several runs with min and max; each
comparison is a ratio measured in the same run). A module that is not present
(or fails to import) is skipped with a note in the report; a benchmark that
raises is recorded with its error and the others still run.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

from symheli.io import dumps_json

from .machine import machine, machine_line

#: name -> (module, function, kwargs(quick, repeat))
BENCHMARKS: dict[str, tuple[str, Sequence[str], Callable[[bool, int], dict]]] = {
    "critic": ("bench_critic", ("bench_critic",),
               lambda q, r: {"duration": 2.0, "repeats": 2} if q else {"repeats": r}),
    "simulation": ("bench_simulation", ("bench_simulation",),
                   lambda q, r: {"duration": 2.0, "repeats": 2, "vm_repeats": 1, "python_budget": 1.0,
                                 "profile_steps": 500} if q
                   else {"duration": 30.0, "repeats": r, "vm_repeats": 2, "python_budget": 10.0}),
    "codegen": ("bench_codegen", ("bench_codegen",),
                lambda q, r: {"n_c": 2000, "n_map": 200, "n_py": 50, "repeats": 3} if q else {"repeats": r}),
    "ocp_rockit": ("bench_ocp_rockit", ("bench_ocp_rockit",),
                   lambda q, r: {"intervals": 10, "repeats": 1} if q else {"repeats": r}),
    "loop": ("bench_loop", ("bench_loop",),
             lambda q, r: {"duration": 0.5, "repeats": 1, "budget": 5.0, "python_steps": 500}
             if q else {"repeats": r, "budget": 60.0}),
    "scaling": ("bench_scaling", ("bench_scaling",), lambda q, r: {"quick": q, "repeats": r}),
    "tolerance": ("bench_tolerance", ("bench_tolerance",), lambda q, r: {"quick": q, "repeats": r}),
    "sweep": ("bench_sweep", ("bench_sweep",), lambda q, r: {"quick": q, "samples": 48}),
}
# bench_ocp_scaling (pendulum chain) is collected inside "scaling" (ocp_pendulum).


def _call(fn: Callable[..., dict], kwargs: dict) -> dict:
    import inspect

    params = inspect.signature(fn).parameters
    if not any(p.kind == p.VAR_KEYWORD for p in params.values()):
        dropped = {k: v for k, v in kwargs.items() if k not in params}
        kwargs = {k: v for k, v in kwargs.items() if k in params}
        if dropped.get("quick"):
            raise TypeError(f"{fn.__name__} has no quick mode (no 'quick' argument)")
    return fn(**kwargs)


def run_all(quick: bool = False, only: Sequence[str] | None = None, repeat: int = 3) -> dict:
    """Run the selected benchmarks; return ``{"machine", "mode", "benchmarks": {name: result}}``."""
    out: dict = {"machine": machine(), "mode": "quick" if quick else "full", "repeat": repeat, "benchmarks": {},
                 "load_average_start": _load()}
    for name, (mod, fns, kw) in BENCHMARKS.items():
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        try:
            module = importlib.import_module(f"benchmarks.{mod}")
        except ImportError as exc:
            out["benchmarks"][name] = {"skipped": f"benchmarks/{mod}.py not present or not importable: {exc}"}
            print(f"[{name}] skipped: {exc}", flush=True)
            continue
        fn = next((getattr(module, f) for f in fns if callable(getattr(module, f, None))), None)
        if fn is None:
            out["benchmarks"][name] = {"skipped": f"benchmarks/{mod}.py has none of {list(fns)}"}
            continue
        print(f"[{name}] running {mod}.{fn.__name__} ...", flush=True)
        try:
            res = _call(fn, kw(quick, repeat))
        except Exception as exc:
            res = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=5)}
        res["_wall_s"] = time.perf_counter() - t0
        out["benchmarks"][name] = res
        print(f"[{name}] done in {res['_wall_s']:.1f} s", flush=True)
    out["load_average_end"] = _load()
    return out


def _load() -> float:
    """1-minute load average (NaN where the OS has none): other jobs on the machine inflate every timing."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return float("nan")


# ---------------------------------------------------------------- rendering
def _f(x: object, unit: str = "") -> str:
    if isinstance(x, float):
        if math.isnan(x):
            return "n/a"
        return f"{x:.4g}{unit}"
    return f"{x}{unit}"


def _mmm(s: dict, scale: float = 1.0, unit: str = " s") -> str:
    return f"{s['median'] * scale:.4g}{unit} [{s['min'] * scale:.4g}, {s['max'] * scale:.4g}]"


def _md_critic(r: dict) -> list[str]:
    lines = [f"Sola.learn, 2-state system, {r['steps']} RK4 steps; median [min, max] of the timed runs.", "",
             "| backend | median [s] | min [s] | max [s] | steps/s | warm-up [s] |", "|---|---|---|---|---|---|"]
    for k, b in r["backends"].items():
        if "unavailable" in b:
            lines.append(f"| {k} | unavailable: {b['unavailable']} | | | | |")
        else:
            lines.append(f"| {k} | {b['median_s']:.4g} | {b['min_s']:.4g} | {b['max_s']:.4g} | "
                         f"{b['steps_per_s']:.3g} | {b['warmup_s']:.3g} |")
    return lines


def _md_rockit(r: dict) -> list[str]:
    lines = [r["problem"] + ".", "",
             "| solver | value | build | cold solve (IPOPT) | cold build+solve | warm re-solve "
             "| iterations cold/warm |",
             "|---|---|---|---|---|---|---|"]
    for name in ("ours", "ours_nlp", "ours_interval", "rockit_matched", "rockit_native"):
        e = r.get(name, {})
        if not e:
            continue
        if "unavailable" in e:
            lines.append(f"| {name} | unavailable: {e['unavailable']} | | | | | |")
            continue
        s, r0 = e["stats"], e["runs"][0]
        lines.append(f"| {name} | {e['value']:.12g} | {_mmm(s['build_s'])} | {_mmm(s['cold_solve_s'])} | "
                     f"{_mmm(s['cold_total_s'])} | {_mmm(s['warm_solve_s'], 1e3, ' ms')} | "
                     f"{r0['cold_iterations']}/{r0['warm_iterations']} |")
    for name in ("ours", "ours_nlp", "ours_interval"):
        o = r.get(name, {})
        if "runs" in o and "cold_feedforward_guess_total_s" in o["stats"]:
            lines.append(
                f"| {name}, default cold start (feedforward-rollout guess) | "
                f"{o['runs'][0]['value_feedforward_guess']:.12g} | | "
                f"{_mmm(o['stats']['cold_feedforward_guess_s'])} | "
                f"{_mmm(o['stats']['cold_feedforward_guess_total_s'])} "
                f"| | {o['runs'][0]['cold_feedforward_guess_iterations']}/– |"
            )
    cc = r.get("ours_cold_cache")
    if cc:
        lines += ["", f"- **ours, first build with an empty compile cache** (generate + compile the interval pieces, "
                  f"gcc {cc['flags']}, in parallel): {cc['build_cold_cache_s']:.3g} s"
                  f"{'' if cc['compiled'] else ' (no C compiler: SX pieces)'}; every later build (any mesh of "
                  "the same problem, any process) loads them from the cache."]
    o = r.get("ours", {})
    if "runs" in o and "sample_ratio" in o["stats"]:
        s = o["stats"]
        lines += ["", "**Report sample** (ours, the scenario's default graded mesh): a warm solve with the error "
                  "estimates (and the refinement to the `[report]` tolerance they drive), as "
                  "`HelicopterOCP.solve(..., estimate_error=True)` in a report.", "",
                  "| what | wall: median [min, max] |", "|---|---|",
                  f"| first sample with estimates (builds the two auxiliary problems) | {_mmm(s['sample_first_s'])} |",
                  f"| plain warm solve (`HelicopterOCP.solve`) | {_mmm(s['sample_plain_s'], 1e3, ' ms')} |",
                  f"| sample with both estimates | {_mmm(s['sample_with_estimates_s'], 1e3, ' ms')} |",
                  f"| ratio (with estimates / plain) | {_mmm(s['sample_ratio'], unit='×')} |"]
        if "sample_ratio_reported" in s:
            r0 = o["runs"][0]
            lines += [f"| plain warm solve of the reported problem ({r0['sample_intervals']} intervals, the "
                      "bisection of the mesh the samples settled on) | "
                      f"{_mmm(s['sample_reported_plain_s'], 1e3, ' ms')} |",
                      f"| ratio (with estimates / plain warm solve of the reported problem) | "
                      f"{_mmm(s['sample_ratio_reported'], unit='×')} |"]
        lines += ["", f"Estimates of that sample: mesh error {o['runs'][0]['sample_mesh_error']:.3g}, "
                  f"horizon error {o['runs'][0]['sample_horizon_error']:.3g}."]
    cmp = r.get("comparison", {})
    if cmp:
        lines += ["", "Same-run ratios rockit / ours (ours = the default, compiled), median [min, max]:", "",
                  "| peer | value difference (relative) | cold build+solve, same guess | cold build+solve vs our "
                  "default guess | build | cold IPOPT | warm re-solve |", "|---|---|---|---|---|---|---|"]
        for name, c in cmp.items():
            lines.append(
                f"| {name} | {c['relative_difference']:.3g} (default guess: "
                f"{c.get('relative_difference_default_guess', float('nan')):.3g}) | "
                f"{_mmm(c['cold_total_ratio_rockit_over_ours'], unit='×')} | "
                f"{_mmm(c['cold_total_ratio_rockit_over_ours_default_guess'], unit='×')} | "
                f"{_mmm(c['build_ratio_rockit_over_ours'], unit='×')} | "
                f"{_mmm(c['cold_solve_ratio_rockit_over_ours'], unit='×')} | "
                f"{_mmm(c['warm_solve_ratio_rockit_over_ours'], unit='×')} |")
    return lines


def _md_simulation(r: dict) -> list[str]:
    sc = r["scenario"]
    lines = [f"Scenario `{sc['name']}`, {sc['duration_s']:g} s of flight at dt = {sc['dt_s']:g} s "
             f"({sc['steps']} steps, state size {sc['state_size']}, {sc['critic_weights']} critic weights); "
             f"real-time factor (RTF) = simulated time / wall time, target {r.get('target_rtf', float('nan')):g}.",
             "", "| backend | what | wall: median [min, max] | RTF (median) |", "|---|---|---|---|"]
    for backend in ("compiled", "vm"):
        for what, e in r.get(backend, {}).items():
            if isinstance(e, dict) and "median_s" in e:
                lines.append(f"| {backend} | {what} | {e['median_s']:.4g} s [{e['min_s']:.4g}, {e['max_s']:.4g}] | "
                             f"{e.get('rtf', float('nan')):.4g} |")
    for what, e in r.get("python", {}).items():
        note = " (extrapolated)" if e.get("extrapolated") else ""
        lines.append(f"| Python step loop | {what}{note} | {e['full_run_s']:.4g} s | {e['rtf']:.4g} |")
    prof = r.get("profile", {})
    if prof.get("loop_variants"):
        lines += ["", f"Compiler flags of the compiled loop (closed_loop_rhs {prof.get('rhs_instructions')} "
                  f"SX instructions, RK4 step {prof.get('step_instructions')}):", "",
                  "| flags | wall: median [min, max] | µs / step | RTF | compile [s] |", "|---|---|---|---|---|"]
        for flags, e in prof["loop_variants"].items():
            lines.append(f"| `{flags}` | {e['median_s']:.4g} s [{e['min_s']:.4g}, {e['max_s']:.4g}] | "
                         f"{e.get('us_per_step', float('nan')):.3g} | {e.get('rtf', float('nan')):.4g} | "
                         f"{e.get('compile_s', float('nan')):.3g} |")
    return lines


def _md_table(r: dict) -> list[str]:
    """Any result dict as a two-column table of its numbers and short strings (nested keys joined by '.')."""
    rows: list[tuple[str, str]] = []

    def walk(x: object, key: str) -> None:
        if isinstance(x, dict):
            for k, v in x.items():
                if k not in ("machine", "_wall_s", "traceback"):
                    walk(v, f"{key}.{k}" if key else str(k))
        elif isinstance(x, list):
            if all(isinstance(v, dict) for v in x):
                for i, v in enumerate(x):
                    walk(v, f"{key}[{i}]")
            else:
                rows.append((key, ", ".join(_f(v) for v in x[:12]) + (" …" if len(x) > 12 else "")))
        elif isinstance(x, (int, float, bool)) or (isinstance(x, str) and len(x) < 200):
            rows.append((key, _f(x)))

    walk(r, "")
    return ["| quantity | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows[:300]]


def _summary(out: dict) -> list[str]:
    """One table of the headline figures: ours, the peer measured in the same run, the ratio."""
    rows: list[str] = []
    b = out["benchmarks"]
    oc = b.get("ocp_rockit", {})
    o, rk = oc.get("ours", {}), oc.get("rockit_matched", {})
    cmp = oc.get("comparison", {}).get("rockit_matched", {})
    if "stats" in o:
        s = o["stats"]
        peer = "stats" in rk
        rs = rk.get("stats", {})

        def row(what: str, ours: str, peer_txt: str, ratio: str, target: str) -> None:
            rows.append(f"| {what} | {ours} | {peer_txt} | {ratio} | {target} |")

        row(f"OCP build, warm compile cache (N = {oc['intervals']}, Radau {oc['degree']})", _mmm(s["build_s"]),
            f"rockit build {_mmm(rs['build_s'])}" if peer else "–",
            _mmm(cmp["build_ratio_rockit_over_ours"], unit="×") if cmp else "–", "≤ 1 s")
        if "ours_cold_cache" in oc:
            row("OCP first build, empty compile cache", f"{oc['ours_cold_cache']['build_cold_cache_s']:.3g} s",
                "–", "–", "reported")
        row("OCP cold build + solve, our default guess", _mmm(s["cold_feedforward_guess_total_s"]),
            f"rockit (same transcription, its default guess) {_mmm(rs['cold_total_s'])}" if peer else "–",
            _mmm(cmp["cold_total_ratio_rockit_over_ours_default_guess"], unit="×") if cmp else "–", "≥ 10×")
        if cmp:
            rel = max(cmp["relative_difference"], cmp.get("relative_difference_default_guess", 0.0))
            row("same optimum (relative value difference, ours vs rockit)", f"{rel:.2g}", "", "", "≤ 1e-9")
        row("OCP warm re-solve from a state 1 cm away", _mmm(s["warm_solve_s"], 1e3, " ms"),
            f"rockit {_mmm(rs['warm_solve_s'], 1e3, ' ms')}" if peer else "–",
            _mmm(cmp["warm_solve_ratio_rockit_over_ours"], unit="×") if cmp else "–", "≤ 30 ms and ≥ 5×")
        if "sample_ratio" in s:
            row("report sample with both error estimates", _mmm(s["sample_with_estimates_s"], 1e3, " ms"),
                f"plain warm solve {_mmm(s['sample_plain_s'], 1e3, ' ms')}", _mmm(s["sample_ratio"], unit="×"),
                "≤ 3× one solve")
            if "sample_ratio_reported" in s:
                row("report sample with both error estimates, vs the reported mesh",
                    _mmm(s["sample_with_estimates_s"], 1e3, " ms"),
                    f"plain warm solve of the reported problem {_mmm(s['sample_reported_plain_s'], 1e3, ' ms')}",
                    _mmm(s["sample_ratio_reported"], unit="×"), "≤ 3× one solve")
    h = b.get("scaling", {}).get("ocp_helicopter", {})
    for k, f in h.get("fits", {}).items():
        Ns = [r["intervals"] for r in h["rows"]]
        rows.append(f"| OCP scaling, helicopter {k}, N = {min(Ns)}…{max(Ns)} | build ∝ N^{f['build_exponent']:.2f}, "
                    f"cold solve ∝ N^{f['solve_exponent']:.2f}, warm ∝ N^{f.get('warm_exponent', float('nan')):.2f}"
                    " | | | ∝ N^≤1.1 |")
    sim = b.get("simulation", {})
    if "compiled" in sim and "vm" in sim:
        c, v = sim["compiled"]["loop"], sim["vm"]["loop"]
        rows.append(f"| closed-loop flight, {sim['scenario']['duration_s']:g} s, compiled loop | "
                    f"{c['median_s']:.3g} s (RTF {c['rtf']:.3g}) | VM {v['median_s']:.3g} s | "
                    f"{v['median_s'] / c['median_s']:.3g}× | RTF ≥ {sim.get('target_rtf', 300):g} |")
    cr = b.get("critic", {}).get("backends", {})
    if "median_s" in cr.get("compiled", {}) and "median_s" in cr.get("vm", {}):
        rows.append(f"| `Sola.learn`, {b['critic'].get('steps', '?')} RK4 steps, compiled | "
                    f"{cr['compiled']['median_s']:.3g} s | VM {cr['vm']['median_s']:.3g} s | "
                    f"{cr['vm']['median_s'] / cr['compiled']['median_s']:.3g}× | |")
    if not rows:
        return []
    return ["## Summary", "", "| headline | ours | peer, same run | ratio peer / ours | target |",
            "|---|---|---|---|---|", *rows, ""]


def _md_loop(r: dict) -> list[str]:
    lines = [f"Scenario `{r['scenario']}`, {r['duration']:g} s of flight at dt = {r['dt']:g} s, held inputs w = 0; "
             f"scipy RK45 (rtol 1e-8, atol 1e-10) budget {r['scipy_budget_s']:g} s per run.", "",
             "| run | method | wall: median [min, max] | per step | ratio to compiled |", "|---|---|---|---|---|"]
    for label, o in r["runs"].items():
        for k in ("compiled", "vm", "python_loop"):
            ratio = 1.0 if k == "compiled" else o["speedup_vs_compiled"][k]
            note = f" (extrapolated from {o[k]['timed_steps']} steps)" if o[k].get("extrapolated") else ""
            lines.append(f"| {label} | {k}{note} | {_mmm(o[k]['wall'])} | {o[k]['ns_per_step'] / 1e3:.3g} µs | "
                         f"{ratio:.3g}× |")
        sp = o["solve_ivp"]
        ratio = o["speedup_vs_compiled"]["solve_ivp"]
        verdict = _f(ratio) + "×" if ratio else "did not finish"
        lines.append(f"| {label} | solve_ivp RK45 | {sp['wall_s']:.4g} s (1 run), nfev {sp['nfev']} | | {verdict} |")
        lines.append(f"| {label} | | {sp['message']} | | |")
    return lines


def _md_scaling(r: dict) -> list[str]:
    h = r["ocp_helicopter"]
    lines = [f"**OCP, {h['problem']}** (figure `bench_ocp_scaling.png`)", "",
             "| degree | N | variables | build [s] | cold solve [s] | IPOPT iterations | ms / iteration "
             "| warm re-solve [ms] |", "|---|---|---|---|---|---|---|---|"]
    for row in h["rows"]:
        warm = f"{1e3 * row['warm_s']:.3g}" if "warm_s" in row else "–"
        lines.append(f"| {row['degree']} | {row['intervals']} | {row['variables']} | {row['build_s']:.3g} | "
                     f"{row['solve_s']:.3g} | {row['iterations']} | {1e3 * row['s_per_iteration']:.3g} | {warm} |")
    lines.append("")
    for k, f in h["fits"].items():
        lines.append(f"- {k}: build ∝ N^{f['build_exponent']:.2f}, solve ∝ N^{f['solve_exponent']:.2f} = "
                     f"iterations ∝ N^{f['iterations_exponent']:.2f} × time per iteration ∝ "
                     f"N^{f['per_iteration_exponent']:.2f}"
                     + (f"; warm re-solve ∝ N^{f['warm_exponent']:.2f}" if "warm_exponent" in f else ""))
    p = r.get("ocp_pendulum", {})
    lines += ["", "**OCP, pendulum chain** (`bench_ocp_scaling.run`)", ""]
    if "rows" in p:
        lines += [p["problem"], "", "| expand | degree | N | variables | build [s] | solve [s] | iterations |",
                  "|---|---|---|---|---|---|---|"]
        for row in p["rows"]:
            lines.append(f"| {row['expand']} | {row['degree']} | {row['intervals']} | {row['variables']} | "
                         f"{row['build_s']:.3g} | {row['solve_s']:.3g} | {row['iterations']} |")
        lines.append("")
        for k, f in p["fits"].items():
            lines.append(f"- {k}: build ∝ N^{f['build_exponent']:.2f}, solve ∝ N^{f['solve_exponent']:.2f}")
    else:
        lines.append(f"skipped: {p.get('skipped', p)}")
    s = r["simulation"]
    lines += ["", f"**Simulation**, {s['problem']} (figure `bench_sim_duration.png`)", "",
              "| flight [s] | steps | wall: median [min, max] | ns / step |", "|---|---|---|---|"]
    for row in s["rows"]:
        lines.append(f"| {row['duration_s']:g} | {row['steps']} | {row['wall_s']:.4g} s [{row['min_s']:.4g}, "
                     f"{row['max_s']:.4g}] | {row['ns_per_step']:.0f} |")
    lines += ["", f"- wall ∝ duration^{s['exponent']:.2f}"]
    c = r["codegen"]
    lines += ["", f"**Code generation**, {c['problem']} (figure `bench_codegen_compile.png`)", "",
              "| basis | critic | L | SX instructions | compile: median [min, max] |", "|---|---|---|---|---|"]
    for row in c["rows"]:
        lines.append(f"| {row['basis']} | {row['critic']} | {row['L']} | {row['instructions']} | "
                     f"{row['compile_s']:.3g} s [{row['min_s']:.3g}, {row['max_s']:.3g}] |")
    lines += ["", f"- compile time ∝ instructions^{c['exponent']:.2f}"]
    return lines


_RENDER = {"critic": _md_critic, "ocp_rockit": _md_rockit, "loop": _md_loop, "scaling": _md_scaling,
           "simulation": _md_simulation}


def render_markdown(out: dict) -> str:
    """The report as Markdown."""
    m = out["machine"]
    lines = ["# symheli benchmarks", "",
             f"Generated by `python -m benchmarks{' --quick' if out['mode'] == 'quick' else ''}` on {m['date']}.", "",
             f"**Machine:** {machine_line(m)}; {m['platform']}; scipy {m['scipy']}; rockit {m['rockit']}.", "",
             "Timings are wall-clock medians with [min, max] over the repeats; ratios are per run "
             "(both sides measured in the same run), then summarised the same way. Benchmarks are not tests.", ""]
    if "load_average_start" in out or "load_note" in out:
        note = out.get("load_note") or (
            f"1-minute load average {out.get('load_average_start', float('nan')):.1f} at the start, "
            f"{out.get('load_average_end', float('nan')):.1f} at the end, on {m.get('cores', '?')} logical cores")
        lines += [f"**Load:** {note} (a load above the core count slows every absolute figure; "
                  "the same-run ratios are less affected).", ""]
    try:
        lines += _summary(out)
    except (KeyError, TypeError, ValueError) as exc:  # a benchmark changed its dict: the sections still render
        lines += [f"(summary table unavailable: {exc!r})", ""]
    for name, r in out["benchmarks"].items():
        lines += [f"## {name}", ""]
        if "skipped" in r:
            lines += [f"Skipped: {r['skipped']}", ""]
            continue
        if "error" in r:
            lines += [f"Failed: `{r['error']}`", ""]
            continue
        fn = _RENDER.get(name, _md_table)
        try:
            lines += fn(r)
        except (KeyError, TypeError, ValueError) as exc:  # a sibling changed its dict: a plain table of it
            lines += [f"(could not tabulate as designed: {exc!r})", "", *_md_table(r)]
        lines += ["", f"_wall time of this benchmark: {r['_wall_s']:.1f} s_", ""]
    return "\n".join(lines) + "\n"


def plot(out: dict, directory: Path) -> list[Path]:
    """Write the scaling figures (log–log) and the loop comparison; return the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    sc = out["benchmarks"].get("scaling", {})
    if "ocp_helicopter" in sc:
        fig, ax = plt.subplots(figsize=(6, 4))
        for d in sorted({r["degree"] for r in sc["ocp_helicopter"]["rows"]}):
            rows = [r for r in sc["ocp_helicopter"]["rows"] if r["degree"] == d]
            N = [r["intervals"] for r in rows]
            f = sc["ocp_helicopter"]["fits"][f"degree{d}"]
            ax.loglog(N, [r["build_s"] for r in rows], "o-", label=f"heli build, d={d} (p={f['build_exponent']:.2f})")
            ax.loglog(N, [r["solve_s"] for r in rows], "s-", label=f"heli solve, d={d} (p={f['solve_exponent']:.2f})")
        for key, f in sc.get("ocp_pendulum", {}).get("fits", {}).items():
            mode, deg = key.split("/")
            rows = [r for r in sc["ocp_pendulum"]["rows"] if r["expand"] == mode and f"degree{r['degree']}" == deg]
            ax.loglog([r["intervals"] for r in rows], [r["solve_s"] for r in rows], "^--", alpha=0.6,
                      label=f"pendulum solve {key} (p={f['solve_exponent']:.2f})")
        ax.set_xlabel("intervals N")
        ax.set_ylabel("time [s]")
        ax.set_title("Collocation OCP: build and cold solve vs N")
        ax.legend(fontsize=7)
        paths.append(_save(fig, directory / "bench_ocp_scaling.png"))
    if "simulation" in sc:
        rows = sc["simulation"]["rows"]
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.loglog([r["duration_s"] for r in rows], [r["wall_s"] for r in rows], "o-",
                  label=f"compiled RK4 (p={sc['simulation']['exponent']:.2f})")
        ax.set_xlabel("flight duration [s]")
        ax.set_ylabel("wall time [s]")
        ax.legend()
        paths.append(_save(fig, directory / "bench_sim_duration.png"))
    if "codegen" in sc:
        rows = sc["codegen"]["rows"]
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.loglog([r["instructions"] for r in rows], [r["compile_s"] for r in rows], "o-",
                  label=f"gcc -O2 (p={sc['codegen']['exponent']:.2f})")
        for r in rows:
            ax.annotate(f"{r['basis']}{'' if r['critic'] else ', no critic'}", (r["instructions"], r["compile_s"]),
                        fontsize=7)
        ax.set_xlabel("SX instructions of the RK4 step")
        ax.set_ylabel("generate + compile [s]")
        ax.legend()
        paths.append(_save(fig, directory / "bench_codegen_compile.png"))
    lp = out["benchmarks"].get("loop", {})
    if "runs" in lp:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        labels, vals = [], []
        for label, o in lp["runs"].items():
            for k in ("compiled", "vm", "python_loop"):
                labels.append(f"{k}\n{label}")
                vals.append(o[k]["wall"]["median"])
            if o["solve_ivp"]["finished"]:
                labels.append(f"solve_ivp\n{label}")
                vals.append(o["solve_ivp"]["wall_s"])
        ax.bar(range(len(vals)), vals)
        ax.set_yscale("log")
        ax.set_xticks(range(len(vals)), labels, fontsize=6)
        ax.set_ylabel("wall time [s]")
        ax.set_title(f"{lp['duration']:g} s flight of '{lp['scenario']}'")
        paths.append(_save(fig, directory / "bench_loop.png"))
    return paths


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _atomic_write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes (smoke run, < 1 min)")
    ap.add_argument("--only", action="append", choices=list(BENCHMARKS), help="run only this benchmark (repeatable)")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per figure (default 3)")
    ap.add_argument("--out", default="reports", help="output directory (default: reports)")
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1; got {args.repeat}")
    t0 = time.perf_counter()
    out = run_all(args.quick, args.only, args.repeat)
    out["total_wall_s"] = time.perf_counter() - t0
    d = Path(args.out)
    d.mkdir(parents=True, exist_ok=True)
    figs = [] if args.no_plots else plot(out, d)
    out["figures"] = [p.name for p in figs]
    _atomic_write(d / "benchmarks.json", dumps_json(out, indent=1))
    md = render_markdown(out) + f"\nTotal wall time: {out['total_wall_s']:.0f} s. Figures: " + \
        ", ".join(f"`{p.name}`" for p in figs) + "\n"
    _atomic_write(d / "benchmarks.md", md)
    print(f"wrote {d / 'benchmarks.md'}, {d / 'benchmarks.json'} ({out['total_wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
