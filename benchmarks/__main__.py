"""Run every benchmark and write ``reports/benchmarks.md`` + ``reports/benchmarks.json`` (+ figures).

Usage::

    python -m benchmarks [--quick] [--only NAME ...] [--repeat N] [--out reports]
    python -m benchmarks --render-only [--out reports]   # re-render the .md from the .json

Each benchmark module lives in ``benchmarks/`` and exposes a function that
returns its numbers as a dict (medians of several runs with min and max; each
comparison is a ratio measured in the same run). A module that is not present
(or fails to import) is skipped with a note in the report; a benchmark that
raises is recorded with its error and the others still run.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

from symheli.io import dumps_json

from .machine import machine
from .tables import DASH, md_table, mmm, mmm_runs, mmm_time, num, ratio, seconds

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
    """A parameter (``:g``), a count, or a short string; "–" for None / NaN."""
    return num(x, "g", unit) if isinstance(x, (int, float)) or x is None else f"{x}{unit}"


def _mmm(s: dict | None, scale: float = 1.0, unit: str = " s") -> str:
    """Median [min, max]; a duration (``unit=" s"``, ``scale`` 1) in the unit that suits it."""
    return mmm_time(s) if unit == " s" and scale == 1.0 else mmm(s, scale, unit)


def _md_critic(r: dict) -> list[str]:
    lines = [f"`Sola.learn`, 2-state system, {_f(r.get('steps'))} RK4 steps ({_f(r.get('duration'))} s at dt = "
             f"{_f(r.get('dt'))} s); wall time of one call, median [min, max] of the timed runs.", ""]
    rows = []
    for k, b in r["backends"].items():
        if "unavailable" in b:
            rows.append((k, f"unavailable: {b['unavailable']}", DASH, DASH, DASH))
        else:
            rows.append((k, _wall(b), num(b.get("steps_per_s"), ",.0f"), seconds(b.get("warmup_s")),
                         num(b.get("weight_error"))))
    return lines + md_table(["backend", "wall: median [min, max]", "RK4 steps / s", "first call (warm-up)",
                             "weight error vs reference"], rows)  # fmt: skip


def _md_rockit(r: dict) -> list[str]:
    lines = [r["problem"] + ".", "",
             "| solver | value W* | build | cold solve (IPOPT; guess x ≡ x0, u ≡ 0 unless named) | cold build+solve "
             "| warm re-solve "
             "| iterations cold/warm |",
             "|---|---|---|---|---|---|---|"]
    for name in ("ours", "ours_nlp", "ours_interval", "rockit_matched", "rockit_native"):
        e = r.get(name, {})
        if not e:
            continue
        if "unavailable" in e:
            lines.append(f"| {name} | unavailable: {e['unavailable']} | – | – | – | – | – |")
            continue
        s, r0 = e["stats"], e["runs"][0]
        lines.append(f"| {name} | {e['value']:.12g} | {_mmm(s['build_s'])} | {_mmm(s['cold_solve_s'])} | "
                     f"{_mmm(s['cold_total_s'])} | {_mmm(s['warm_solve_s'], 1e3, ' ms')} | "
                     f"{r0['cold_iterations']}/{r0['warm_iterations']} |")
    o = r.get("ours", {})
    if "runs" in o and "warm_ipopt_solve_s" in o["stats"]:
        lines.append(f"| ours, warm re-solve by IPOPT (`warm_solver=\"ipopt\"`) | "
                     f"{o['value']:.12g} | – | – | – | {_mmm(o['stats']['warm_ipopt_solve_s'], 1e3, ' ms')} | "
                     f"–/{o['runs'][0]['warm_ipopt_iterations']} |")
    for name in ("ours", "ours_nlp", "ours_interval"):
        o = r.get(name, {})
        if "runs" in o and "cold_feedforward_guess_total_s" in o["stats"]:
            lines.append(
                f"| {name}, default cold start (feedforward-rollout guess) | "
                f"{o['runs'][0]['value_feedforward_guess']:.12g} | – | "
                f"{_mmm(o['stats']['cold_feedforward_guess_s'])} | "
                f"{_mmm(o['stats']['cold_feedforward_guess_total_s'])} "
                f"| – | {o['runs'][0]['cold_feedforward_guess_iterations']}/– |"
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
        r0 = o["runs"][0]
        rows = [("first sample with estimates (builds the two auxiliary problems, refines)",
                 _mmm(s.get("sample_first_s"))),
                ("plain warm solve, the scenario's mesh (`HelicopterOCP.solve`)", _mmm(s.get("sample_plain_s"))),
                ("sample with both estimates", _mmm(s.get("sample_with_estimates_s"))),
                ("ratio (with estimates / plain)", _mmm(s.get("sample_ratio"), unit="×"))]
        if "sample_reported_plain_s" in s:  # the plain warm solve of the problem the sample reports
            rows += [("plain warm solve of the problem the sample reports (its bisected adapted mesh)",
                      _mmm(s.get("sample_reported_plain_s"))),
                     ("ratio (with estimates / that solve)", _mmm(s.get("sample_ratio_reported"), unit="×"))]
        mesh = ""
        if "sample_intervals" in r0:
            mesh = (f" The sample's mesh: {_f(r0.get('sample_intervals'))} intervals (the scenario's: "
                    f"{_f(r0.get('sample_scenario_intervals'))}); {_f(r0.get('sample_solves'))} solves in the sample.")
        lines += ["", "**Report sample** (ours, the scenario's default graded mesh): a warm solve with the error "
                  "estimates (and the refinement to the `[report]` tolerance they drive), as "
                  "`HelicopterOCP.solve(..., estimate_error=True)` in a report.", "",
                  *md_table(["what", "wall: median [min, max]"], rows), "",
                  f"Estimates of that sample: mesh error {num(r0.get('sample_mesh_error'))}, "
                  f"horizon error {num(r0.get('sample_horizon_error'))}.{mesh}"]
    cmp = r.get("comparison", {})
    if cmp:
        lines += ["", "Same-run ratios rockit / ours (ours = the default, compiled), median [min, max]:", "",
                  "| peer | value difference (relative) | cold build+solve, same guess | cold build+solve vs our "
                  "default guess | build | cold IPOPT | warm re-solve |", "|---|---|---|---|---|---|---|"]
        for name, c in cmp.items():
            lines.append(
                f"| {name} | {_f(c.get('relative_difference'))} (default guess: "
                f"{_f(c.get('relative_difference_default_guess'))}) | "
                f"{_mmm(c['cold_total_ratio_rockit_over_ours'], unit='×')} | "
                f"{_mmm(c['cold_total_ratio_rockit_over_ours_default_guess'], unit='×')} | "
                f"{_mmm(c['build_ratio_rockit_over_ours'], unit='×')} | "
                f"{_mmm(c['cold_solve_ratio_rockit_over_ours'], unit='×')} | "
                f"{_mmm(c['warm_solve_ratio_rockit_over_ours'], unit='×')} |")
    return lines


def _rtf(e: dict) -> str:
    """Real-time factor median [min, max] (``rtf``, ``rtf_min``, ``rtf_max``)."""
    return mmm({"median": e.get("rtf"), "min": e.get("rtf_min"), "max": e.get("rtf_max")}, unit="")


def _md_simulation(r: dict) -> list[str]:
    sc = r["scenario"]
    lines = [f"Scenario `{sc['name']}`, {_f(sc.get('duration_s'))} s of flight at dt = {_f(sc.get('dt_s'))} s "
             f"({_f(sc.get('steps'))} steps, state size {_f(sc.get('state_size'))}, {_f(sc.get('critic_weights'))} "
             "critic weights); real-time factor (RTF) = simulated time / wall time, target "
             f"{_f(r.get('target_rtf'))}. `loop`: the compiled `mapaccum` loop in chunks, as `simulate()` runs it; "
             "`loop_zero_copy`: the same library called through `Function.buffer` on numpy buffers; "
             "`simulate_integration` / `simulate_total`: `simulate()`'s integration / its whole call (cache lookup, "
             "disturbances, diagnostics).", ""]
    rows = []
    for backend in ("compiled", "vm"):
        for what, e in r.get(backend, {}).items():
            if isinstance(e, dict) and "median_s" in e:
                rows.append((backend, f"`{what}`", _wall(e), _rtf(e), num(e.get("runs"), "d")))
    for what, e in r.get("python", {}).items():
        note = f" (extrapolated from {_f(e.get('steps_done'))} steps)" if e.get("extrapolated") else ""
        rows.append(("Python step loop", f"`{what}`{note}", seconds(e.get("full_run_s")), _f(e.get("rtf")), "1"))
    lines += md_table(["backend", "what", "wall: median [min, max]", "RTF: median [min, max]", "runs"], rows,
                      align=["l", "l", "r", "r", "r"])  # fmt: skip
    prof = r.get("profile", {})
    if prof.get("loop_variants"):
        lines += ["", f"Compiler flags of the compiled loop (closed_loop_rhs {_f(prof.get('rhs_instructions'))} "
                  f"SX instructions, RK4 step {_f(prof.get('step_instructions'))}; one zero-copy chunk; "
                  "`cse`: CasADi's common-subexpression elimination; compile = generate + compile, fast on a cache "
                  "hit):", ""]
        lines += md_table(["flags", "wall: median [min, max]", "per step", "RTF", "compile"],
                          [(f"`{flags}`", _wall(e), seconds(e.get("us_per_step"), 1e6), _f(e.get("rtf")),
                            seconds(e.get("compile_s"))) for flags, e in prof["loop_variants"].items()])  # fmt: skip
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


def _met(ok: bool | None) -> str:
    return DASH if ok is None else ("✔" if ok else "✘")


def _med(s: object) -> float | None:
    """The median of a ``{"median", "min", "max"}`` dict (None if absent or not finite)."""
    m = s.get("median") if isinstance(s, dict) else None
    return float(m) if isinstance(m, (int, float)) and math.isfinite(m) else None


def _le(x: object, bound: float) -> bool | None:
    return None if not isinstance(x, (int, float)) or not math.isfinite(x) else x <= bound


def _summary_ocp(b: dict) -> list[tuple]:
    oc = b.get("ocp_rockit", {})
    o, rk = oc.get("ours", {}), oc.get("rockit_matched", {})
    if "stats" not in o:
        return []
    cmp = oc.get("comparison", {}).get("rockit_matched", {})
    s, rs = o["stats"], rk.get("stats", {})
    peer = "rockit (same transcription)"
    rows = [
        (f"OCP build, warm compile cache (N = {oc.get('intervals', DASH)}, Radau {oc.get('degree', DASH)})",
         mmm_time(s.get("build_s")), f"{peer}: {mmm_time(rs.get('build_s'))}" if rs else DASH,
         f"rockit / ours {mmm(cmp.get('build_ratio_rockit_over_ours'), unit='×')}" if cmp else DASH,
         "≤ 1 s", _met(_le(_med(s.get("build_s")), 1.0))),
    ]
    cc = oc.get("ours_cold_cache")
    if isinstance(cc, dict):
        first, rb = cc.get("build_cold_cache_s"), _med(rs.get("build_s"))
        rows.append(("OCP first build, empty compile cache (generate + compile the pieces)", seconds(first),
                     f"{peer}, which has no compile cache: {mmm_time(rs.get('build_s'))}" if rs else DASH,
                     f"rockit / ours {ratio(rb, first)} (medians)" if rs else DASH, "reported", DASH))
    cold = _med(cmp.get("cold_total_ratio_rockit_over_ours_default_guess"))
    rows.append(("OCP cold build + solve, each code's default guess", mmm_time(s.get("cold_feedforward_guess_total_s")),
                 f"{peer}: {mmm_time(rs.get('cold_total_s'))}" if rs else DASH,
                 f"rockit / ours {mmm(cmp.get('cold_total_ratio_rockit_over_ours_default_guess'), unit='×')}"
                 if cmp else DASH, "≥ 10×", _met(None if cold is None else cold >= 10)))  # fmt: skip
    if cmp:
        rels = [v for v in (cmp.get("relative_difference"), cmp.get("relative_difference_default_guess"))
                if isinstance(v, (int, float))]  # fmt: skip
        rel = max(rels) if rels else None
        rows.append(("same optimum: relative value difference, ours vs rockit (both guesses)", num(rel), DASH, DASH,
                     "≤ 1e-9", _met(_le(rel, 1e-9))))
    warm, wr = _med(s.get("warm_solve_s")), _med(cmp.get("warm_solve_ratio_rockit_over_ours"))
    ok = None if warm is None else (warm <= 0.030 and (wr is None or wr >= 5))
    rows.append(("OCP warm re-solve from a state 1 cm away", mmm_time(s.get("warm_solve_s")),
                 f"{peer}: {mmm_time(rs.get('warm_solve_s'))}" if rs else DASH,
                 f"rockit / ours {mmm(cmp.get('warm_solve_ratio_rockit_over_ours'), unit='×')}" if cmp else DASH,
                 "≤ 30 ms and ≥ 5×", _met(ok)))  # fmt: skip
    if "warm_ipopt_solve_s" in s:
        rows.append(("the same warm re-solve by IPOPT (the default is Newton–Riccati)",
                     mmm_time(s.get("warm_ipopt_solve_s")), DASH, DASH, "reported", DASH))
    if "sample_ratio" in s:
        rows.append(("report sample with both error estimates (warm, graded mesh)",
                     mmm_time(s.get("sample_with_estimates_s")),
                     f"plain warm `HelicopterOCP.solve`: {mmm_time(s.get('sample_plain_s'))}",
                     f"ours with / without estimates {mmm(s.get('sample_ratio'), unit='×')}", "≤ 3× one solve",
                     _met(_le(_med(s.get("sample_ratio")), 3.0))))  # fmt: skip
    if "sample_ratio_reported" in s:
        rows.append(("report sample, against a plain warm solve of the problem it reports (bisected adapted mesh)",
                     mmm_time(s.get("sample_with_estimates_s")),
                     f"plain warm solve of that problem: {mmm_time(s.get('sample_reported_plain_s'))}",
                     f"ours with estimates / that solve {mmm(s.get('sample_ratio_reported'), unit='×')}",
                     "≤ 3× one solve", _met(_le(_med(s.get("sample_ratio_reported")), 3.0))))  # fmt: skip
    h = b.get("scaling", {}).get("ocp_helicopter", {})
    Ns = [r["intervals"] for r in h.get("rows", []) if "intervals" in r]
    for k, f in h.get("fits", {}).items():
        exps = [f.get("build_exponent"), f.get("solve_exponent")]
        ok = None if any(not isinstance(e, (int, float)) for e in exps) else max(exps) <= 1.1
        rows.append((f"OCP scaling, helicopter {k.replace('degree', 'Radau ')}, N = {min(Ns, default=DASH)}…"
                     f"{max(Ns, default=DASH)}", f"build ∝ N^{num(f.get('build_exponent'), '.2f')}, cold solve ∝ "
                     f"N^{num(f.get('solve_exponent'), '.2f')}, warm ∝ N^{num(f.get('warm_exponent'), '.2f')}",
                     DASH, DASH, "build, solve ∝ N^≤1.1", _met(ok)))  # fmt: skip
    return rows


def _summary_other(b: dict) -> list[tuple]:
    rows: list[tuple] = []
    sim = b.get("simulation", {})
    if isinstance(sim.get("compiled"), dict) and isinstance(sim.get("vm"), dict):
        c, v = sim["compiled"].get("loop", {}), sim["vm"].get("loop", {})
        rtf, target = c.get("rtf"), sim.get("target_rtf")
        rows.append((f"closed-loop flight, {num(sim.get('scenario', {}).get('duration_s'), 'g')} s of "
                     f"`{sim.get('scenario', {}).get('name', DASH)}`, compiled loop",
                     f"{_wall(c)} (RTF {num(rtf)})", f"SX VM loop: {_wall(v)} (RTF {num(v.get('rtf'))})",
                     f"VM / compiled {ratio(v.get('median_s'), c.get('median_s'))} (medians)",
                     f"RTF ≥ {num(target, 'g')}" if target else DASH,
                     _met(None if not (rtf and target) else rtf >= target)))  # fmt: skip
    cr = b.get("critic", {}).get("backends", {})
    if "median_s" in cr.get("compiled", {}) and "median_s" in cr.get("vm", {}):
        rows.append((f"`Sola.learn`, {num(b['critic'].get('steps'), 'd')} RK4 steps, compiled",
                     _wall(cr["compiled"]), f"SX VM: {_wall(cr['vm'])}",
                     f"VM / compiled {ratio(cr['vm']['median_s'], cr['compiled']['median_s'])} (medians)", DASH, DASH))
    lp = b.get("loop", {}).get("runs", {})
    on, off = lp.get("critic_on", {}), lp.get("critic_off", {})
    if "compiled" in on and "vm" in on:
        rows.append(("closed loop, one RK4 step, critic on, compiled `mapaccum`",
                     seconds(on["compiled"].get("ns_per_step"), 1e9),
                     f"SX VM: {seconds(on['vm'].get('ns_per_step'), 1e9)}",
                     f"VM / compiled {num(on.get('speedup_vs_compiled', {}).get('vm'))}× (medians)",
                     DASH, DASH))  # fmt: skip
    if "compiled" in off and "solve_ivp" in off:
        sp = off["solve_ivp"]
        r = off.get("speedup_vs_compiled", {}).get("solve_ivp")
        rows.append((f"closed loop, {num(b['loop'].get('duration'), 'g')} s, critic off, compiled",
                     mmm_time(off["compiled"].get("wall")),
                     f"scipy `solve_ivp` RK45: {seconds(sp.get('wall_s'))}"
                     + ("" if sp.get("finished") else " (did not finish)"),
                     f"scipy / compiled {num(r)}× (1 scipy run / median)" if r else "scipy did not finish", DASH,
                     DASH))  # fmt: skip
    cg = b.get("codegen", {}).get("functions", {})
    for name in ("closed_loop_rhs", "controller_step"):
        f = cg.get(name)
        if isinstance(f, dict):
            rows.append((f"generated C, `{name}` ({num(f.get('n_instructions'), 'd')} SX instructions), per call",
                         mmm_runs(f.get("c_loop_runs_ns"), 1e9, "time"),
                         f"SX VM: {mmm_runs(f.get('sx_vm_runs_ns'), 1e9, 'time')}",
                         f"VM / C {ratio(f.get('sx_vm_ns'), f.get('c_loop_ns'))} (medians)", DASH, DASH))
    dp = b.get("tolerance", {}).get("default_problem", {})
    if "times_s" in dp:
        t = dp["times_s"]
        rows.append(("tolerance-driven solve, Vamvoudakis–Lewis default problem (tol 1e-8)",
                     mmm_time(t.get("adaptive")), f"previous estimate (doubled + bisected): "
                     f"{mmm_time(t.get('previous_estimate'))}",
                     f"adaptive / previous {mmm(dp.get('ratio_adaptive_over_previous'), unit='×')}", DASH, DASH))
    th = b.get("tolerance", {}).get("helicopter", {})
    if isinstance(th.get("tail"), dict) and isinstance(th.get("doubling"), dict):
        a, d = _med(th["tail"].get("time_s")), _med(th["doubling"].get("time_s"))
        rows.append(("tolerance-driven solve, helicopter sample 0, tail horizon estimate (cold)", seconds(a),
                     f"doubling estimate: {seconds(d)}", f"doubling / tail {ratio(d, a)}", DASH, DASH))
    sw = b.get("sweep", {})
    runs = sw.get("runs", {})
    if isinstance(runs, dict) and len(runs) > 1:
        ws = sorted(runs, key=int)
        lo, hi = runs[ws[0]], runs[ws[-1]]
        rows.append((f"sweep throughput, {num(sw.get('samples'), 'd')} samples of `{sw.get('scenario', DASH)}`, "
                     f"{ws[-1]} workers", f"{num(hi.get('samples_per_s'))} samples/s",
                     f"{ws[0]} worker: {num(lo.get('samples_per_s'))} samples/s",
                     f"{ws[-1]} / {ws[0]} workers {num(sw.get('speedup'))}×", DASH, DASH))
        fr = sw.get("full_run") if isinstance(sw.get("full_run"), dict) else {}
        rows.append((f"1000-sample sweep, {ws[-1]} workers, estimated from the throughput (from the CPU time per "
                     "sample, for a quiet machine)", f"{seconds(sw.get('estimate_1000_samples_s'))} "
                     f"({seconds(sw.get('estimate_1000_samples_quiet_s'))})",
                     f"measured end to end, {num(fr.get('samples'), 'd')} samples: {seconds(fr.get('wall_s'))}"
                     if fr else DASH, DASH, DASH, DASH))  # fmt: skip
    return rows


def _wall(e: dict) -> str:
    """``{"median_s", "min_s", "max_s"}`` as a duration median [min, max]."""
    return mmm_time({"median": e.get("median_s"), "min": e.get("min_s"), "max": e.get("max_s")})


def _summary(out: dict) -> list[str]:
    """One table of the headline figures: ours, the peer measured in the same run, the ratio, the target."""
    b = out["benchmarks"]
    rows: list[tuple] = []
    for part in (_summary_ocp, _summary_other):
        try:
            rows += part(b)
        except (LookupError, TypeError, ValueError, AttributeError) as exc:  # a benchmark changed its dict
            rows.append((f"({part.__name__[9:]} rows unavailable: {exc!r})", DASH, DASH, DASH, DASH, DASH))
    if not rows:
        return []
    return ["## Summary", "",
            "Each headline figure of this run (median [min, max] over the repeats), the peer measured in the same "
            "run, and their ratio (its direction named; per-run ratios summarised the same way unless marked "
            "\"medians\"). ✔ / ✘: the median meets / misses the target; – : no figure or no target."
            + (" **Quick run**: tiny sizes; the targets are for the full sizes." if out.get("mode") == "quick" else ""),
            "",
            *md_table(["headline", "ours", "peer, same run", "ratio", "target", "met"], rows,
                      align=["l", "r", "r", "r", "l", "l"]), ""]  # fmt: skip


def _md_loop(r: dict) -> list[str]:
    lines = [f"Scenario `{r['scenario']}`, {_f(r.get('duration'))} s of flight at dt = {_f(r.get('dt'))} s, held "
             f"inputs w = 0; scipy RK45 (rtol 1e-8, atol 1e-10) budget {_f(r.get('scipy_budget_s'))} s per run. "
             "Ratio = the method's wall time / the compiled loop's (medians).", ""]
    rows = []
    for label, o in r["runs"].items():
        for k in ("compiled", "vm", "python_loop"):
            ratio_k = 1.0 if k == "compiled" else o.get("speedup_vs_compiled", {}).get(k)
            note = f"extrapolated from {_f(o[k].get('timed_steps'))} steps" if o[k].get("extrapolated") else ""
            rows.append((label, k, _mmm(o[k].get("wall")), seconds(o[k].get("ns_per_step"), 1e9),
                         num(ratio_k, unit="×"), note))
        sp = o["solve_ivp"]
        rt = o.get("speedup_vs_compiled", {}).get("solve_ivp")
        rows.append((label, "solve_ivp RK45", f"{seconds(sp.get('wall_s'))} (1 run)", DASH,
                     num(rt, unit="×") if rt else "did not finish", f"nfev {_f(sp.get('nfev'))}; {sp.get('message')}"))
    return lines + md_table(["run", "method", "wall: median [min, max]", "per step", "ratio to compiled", "note"],
                            rows, align=["l", "l", "r", "r", "r", "l"])  # fmt: skip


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
        lines.append(f"| {row['duration_s']:g} | {row['steps']} | "
                     f"{mmm_time({'median': row['wall_s'], 'min': row['min_s'], 'max': row['max_s']})} | "
                     f"{row['ns_per_step']:.0f} |")
    lines += ["", f"- wall ∝ duration^{s['exponent']:.2f}"]
    c = r["codegen"]
    lines += ["", f"**Code generation**, {c['problem']} (figure `bench_codegen_compile.png`)", "",
              "| basis | critic | L | SX instructions | compile: median [min, max] |", "|---|---|---|---|---|"]
    for row in c["rows"]:
        lines.append(f"| {row['basis']} | {'on' if row['critic'] else 'off'} | {row['L']} | {row['instructions']} | "
                     f"{mmm_time({'median': row['compile_s'], 'min': row['min_s'], 'max': row['max_s']})} |")
    lines += ["", f"- compile time ∝ instructions^{c['exponent']:.2f}"]
    return lines


_RENDER = {"critic": _md_critic, "ocp_rockit": _md_rockit, "loop": _md_loop, "scaling": _md_scaling,
           "simulation": _md_simulation}

#: section titles of the report (the benchmark's name follows in backticks)
_TITLES = {
    "critic": "Critic learning: `Sola.learn`, compiled vs SX VM",
    "simulation": "Closed-loop flight: compiled vs SX VM vs Python step loop",
    "codegen": "Generated C: C loop vs SX VM vs Python call; stack and code size",
    "ocp_rockit": "Reference OCP: ours vs rockit",
    "loop": "Closed-loop integration: compiled vs SX VM vs Python loop vs scipy",
    "scaling": "Scaling with problem size",
    "tolerance": "Tolerance-driven reference solve",
    "sweep": "Sweep throughput on Dask",
}


def _renderer(name: str) -> Callable[[dict], list[str]]:
    """The section renderer of a benchmark: here, or ``markdown_lines`` of its module, else the plain table."""
    if name in _RENDER:
        return _RENDER[name]
    mod = BENCHMARKS.get(name, (None,))[0]
    if mod:
        try:
            fn = getattr(importlib.import_module(f"benchmarks.{mod}"), "markdown_lines", None)
        except ImportError:
            fn = None
        if callable(fn):
            return fn
    return _md_table


def _machine_lines(m: dict) -> list[str]:
    keys = [("CPU", "cpu"), ("logical cores", "cores"), ("OS", "platform"), ("Python", "python"),
            ("CasADi", "casadi"), ("numpy", "numpy"), ("scipy", "scipy"), ("C compiler", "gcc"), ("rockit", "rockit")]
    present = [(label, m[k]) for label, k in keys if k in m]
    return ["**Machine**", "", *md_table([label for label, _ in present], [[v for _, v in present]],
                                         align=["l"] * len(present))]


def _load_line(out: dict, m: dict) -> list[str]:
    if "load_note" in out:
        note = out["load_note"]
    elif "load_average_start" in out:
        note = (f"1-minute load average {num(out.get('load_average_start'), '.1f')} at the start, "
                f"{num(out.get('load_average_end'), '.1f')} at the end, on {m.get('cores', DASH)} logical cores")
    else:
        return []
    return [f"**Load:** {note} (a load above the core count slows every absolute figure; "
            "the same-run ratios are less affected).", ""]


def render_markdown(out: dict) -> str:
    """The report as Markdown: header (machine, load), the summary table, one section per benchmark."""
    m = out["machine"]
    cmd = "python -m benchmarks" + (" --quick" if out.get("mode") == "quick" else "")
    if out.get("repeat") not in (None, 3):
        cmd += f" --repeat {out['repeat']}"
    lines = ["# symheli benchmarks", "",
             f"Generated by `{cmd}` on {m.get('date', DASH)}.", "",
             *_machine_lines(m), "",
             "Timings are wall-clock medians with [min, max] over the repeats; ratios are per run "
             "(both sides measured in the same run), then summarised the same way. Benchmarks are not tests.", "",
             *_load_line(out, m)]  # fmt: skip
    try:
        lines += _summary(out)
    except (LookupError, TypeError, ValueError, AttributeError) as exc:  # a benchmark changed its dict
        lines += [f"(summary table unavailable: {exc!r})", ""]
    for name, r in out["benchmarks"].items():
        lines += [f"## {_TITLES.get(name, name)} (`{name}`)", ""]
        if "skipped" in r:
            lines += [f"Skipped: {r['skipped']}", ""]
            continue
        if "error" in r:
            lines += [f"Failed: `{r['error']}`", ""]
            continue
        try:
            lines += _renderer(name)(r)
        except (LookupError, TypeError, ValueError, AttributeError) as exc:  # a sibling changed its dict
            lines += [f"(could not tabulate as designed: {exc!r})", "", *_md_table(r)]
        lines += ["", f"_wall time of this benchmark: {seconds(r.get('_wall_s'))}_", ""]
    if "total_wall_s" in out:
        lines += [f"Total wall time: {seconds(out['total_wall_s'])}. Figures: "
                  + (", ".join(f"`{p}`" for p in out.get("figures", [])) or DASH)]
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


def render_only(directory: Path) -> Path:
    """Re-render ``directory/benchmarks.md`` from ``directory/benchmarks.json`` (nothing is re-run or re-plotted).

    Raises
    ------
    FileNotFoundError, ValueError
        If the JSON file is missing, not JSON, or not a benchmark result.
    """
    src = directory / "benchmarks.json"
    out = json.loads(src.read_text(encoding="utf-8"))
    if not isinstance(out, dict) or not isinstance(out.get("benchmarks"), dict) or "machine" not in out:
        raise ValueError(f"{src} is not a benchmark result (expected keys 'machine' and 'benchmarks')")
    dst = directory / "benchmarks.md"
    _atomic_write(dst, render_markdown(out))
    return dst


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes (smoke run, < 1 min)")
    ap.add_argument("--only", action="append", choices=list(BENCHMARKS), help="run only this benchmark (repeatable)")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per figure (default 3)")
    ap.add_argument("--out", default="reports", help="output directory (default: reports)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--render-only", action="store_true",
                    help="re-render OUT/benchmarks.md from OUT/benchmarks.json without running anything")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1; got {args.repeat}")
    d = Path(args.out)
    if args.render_only:
        try:
            dst = render_only(d)
        except (OSError, ValueError) as exc:  # json.JSONDecodeError is a ValueError
            print(f"python -m benchmarks: --render-only: cannot read {d / 'benchmarks.json'}: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {dst} from {d / 'benchmarks.json'}")
        return 0
    t0 = time.perf_counter()
    out = run_all(args.quick, args.only, args.repeat)
    out["total_wall_s"] = time.perf_counter() - t0
    d.mkdir(parents=True, exist_ok=True)
    figs = [] if args.no_plots else plot(out, d)
    out["figures"] = [p.name for p in figs]
    _atomic_write(d / "benchmarks.json", dumps_json(out, indent=1))
    _atomic_write(d / "benchmarks.md", render_markdown(out))
    print(f"wrote {d / 'benchmarks.md'}, {d / 'benchmarks.json'} ({out['total_wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
