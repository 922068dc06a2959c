"""Scaling study: OCP build/solve vs intervals and degree, flight time vs duration, C compile time vs size.

Three studies, each with a fitted log–log exponent (time ∝ size^p):

``ocp_helicopter``
    The helicopter reference OCP (14 states, 4 inputs, T = 20 s, uniform mesh,
    Radau degree 3, the default options; degree 5 is in ``ocp_pendulum``) for
    N = 50 … 800: build time (warm disk cache), cold solve time, IPOPT
    iterations and time per iteration, so a solve exponent ≠ 1 is split into
    (iterations × time per iteration), and the warm re-solve from 1 cm away.
``ocp_pendulum``
    :func:`benchmarks.bench_ocp_scaling.run` (pendulum chain, 14 states),
    collected as is when that script is present.
``simulation``
    Compiled fixed-step RK4 ``mapaccum`` of the helix closed loop (critic on,
    paper basis) vs flight duration (the compiled chunk is built once).
``codegen``
    Generate-and-compile time (gcc -O2, fresh directory, no cache) of the one-step
    RK4 map of the closed loop vs its size (SX instructions): quadratic basis
    (L = 21) vs paper basis (L = 42), critic on and off.

Run ``python -m benchmarks.bench_scaling`` (``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import statistics
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from reference_ocp import interval_nlp
from reference_ocp.helicopter import DEFAULT_HELICOPTER_OPTIONS, HelicopterOCP
from symheli.closed_loop import ClosedLoop
from symheli.compiled import compile_function
from symheli.integrators import FixedStepSimulator, rk4_step
from symheli.scenario import load_scenario

from .machine import machine

__all__ = ["bench_scaling", "fit_exponent", "main"]


def fit_exponent(x: Sequence[float], y: Sequence[float]) -> float:
    """Slope p of log y = p log x + c (least squares); NaN with fewer than 2 points."""
    if len(x) < 2:
        return float("nan")
    return float(np.polyfit(np.log(np.asarray(x, float)), np.log(np.asarray(y, float)), 1)[0])


def ocp_helicopter(intervals: Sequence[int], degrees: Sequence[int], repeats: int = 1) -> dict:
    cl = ClosedLoop(load_scenario("helix"))
    xa0 = cl.initial_state()[:14]
    rows = []
    for d in degrees:
        for N in intervals:
            b, s, it, wm, wf = [], [], [], [], []
            for _ in range(repeats):
                interval_nlp.clear_loaded_pieces()  # each build as in a new process (warm disk cache)
                opts = DEFAULT_HELICOPTER_OPTIONS.replace(degree=d, intervals=N, horizon=20.0, grading=1.0)
                ocp = HelicopterOCP(closed_loop=cl, options=opts)
                res = ocp.solve(xa0, 0.0, warm_start=False)
                # 5 consecutive warm re-solves, each 1 cm from the previous (as bench_ocp_rockit's):
                # the first of a problem also pays one-off allocations (≈ +50 % at N = 800)
                chain = [ocp.solve(xa0 + np.r_[0.01 * ((k + 1) % 2), np.zeros(13)], 0.0) for k in range(5)]
                warm = chain[0]
                ok = all(r.success for r in chain)
                b.append(ocp.build_time)
                s.append(res.solve_time)
                it.append(res.iterations)
                wm.append(statistics.median(r.solve_time for r in chain))
                wf.append(warm.solve_time)
            rows.append({"degree": d, "intervals": N, "variables": ocp.ocp.variables,
                         "build_s": statistics.median(b), "build_min_s": min(b), "build_max_s": max(b),
                         "solve_s": statistics.median(s), "solve_min_s": min(s), "solve_max_s": max(s),
                         "iterations": int(statistics.median(it)),
                         "s_per_iteration": statistics.median(s) / max(1, int(statistics.median(it))),
                         "warm_s": statistics.median(wm), "warm_first_s": statistics.median(wf),
                         "warm_iterations": int(warm.iterations),
                         "value": float(res.value), "success": bool(res.success and ok)})
    fits = {}
    for d in degrees:
        sel = [r for r in rows if r["degree"] == d]
        N = [r["intervals"] for r in sel]
        fits[f"degree{d}"] = {
            "build_exponent": fit_exponent(N, [r["build_s"] for r in sel]),
            "solve_exponent": fit_exponent(N, [r["solve_s"] for r in sel]),
            "iterations_exponent": fit_exponent(N, [r["iterations"] for r in sel]),
            "per_iteration_exponent": fit_exponent(N, [r["s_per_iteration"] for r in sel]),
            "warm_exponent": fit_exponent(N, [r["warm_s"] for r in sel]),
        }
    return {"problem": "helicopter closed loop (helix), 14 states, 4 inputs, T=20 s, uniform, "
                       "DEFAULT_HELICOPTER_OPTIONS (compiled interval pieces, IPOPT tol 1e-10; "
                       "warm re-solve: Newton–Riccati, median of 5 consecutive re-solves 1 cm apart)",
            "rows": rows, "fits": fits}


def ocp_pendulum(quick: bool) -> dict:
    try:
        mod = importlib.import_module("benchmarks.bench_ocp_scaling")
    except ImportError as exc:
        return {"skipped": f"benchmarks/bench_ocp_scaling.py not importable: {exc}"}
    if quick:
        return mod.run(intervals=(10, 20), degrees=(3,), expand=("compiled",), repeats=1, k=2)
    return mod.run(intervals=(50, 100, 200, 400), degrees=(3, 5), expand=("compiled", "nlp"), repeats=1)


def simulation(durations: Sequence[float], repeats: int) -> dict:
    sc = load_scenario("helix")
    cl = ClosedLoop(sc)
    step = rk4_step(cl.functions["closed_loop_rhs"], sc.dt, name="scal_rk4")
    chunk = round(min(durations) / sc.dt)  # every duration is a multiple: one compiled chunk
    sim = FixedStepSimulator(step, sc.dt, chunk=chunk, backend="auto")
    s0 = cl.initial_state()
    sim.run(s0, 0.0, chunk)  # compile the chunk once
    rows = []
    for T in durations:
        n = round(T / sc.dt)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            sim.run(s0, 0.0, n)
            times.append(time.perf_counter() - t0)
        rows.append({"duration_s": T, "steps": n, "wall_s": statistics.median(times), "min_s": min(times),
                     "max_s": max(times), "ns_per_step": 1e9 * statistics.median(times) / n})
    return {"problem": f"helix closed loop, critic on ({sc.critic.basis} basis), dt={sc.dt:g} s, compiled mapaccum",
            "rows": rows, "exponent": fit_exponent([r["duration_s"] for r in rows], [r["wall_s"] for r in rows])}


def codegen(variants: Sequence[tuple[str, bool]], repeats: int) -> dict:
    rows = []
    base = load_scenario("helix")
    for basis, on in variants:
        sc = dataclasses.replace(base, critic=dataclasses.replace(base.critic, basis=basis, enabled=on))
        cl = ClosedLoop(sc)
        step = rk4_step(cl.functions["closed_loop_rhs"], sc.dt, name=f"cg_{basis}_{int(on)}")
        times = []
        for _ in range(repeats):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                compile_function(step, directory=Path(tmp))
                times.append(time.perf_counter() - t0)
        rows.append({"basis": basis, "critic": on, "L": cl.L, "instructions": int(step.n_instructions()),
                     "nodes": int(step.n_nodes()), "compile_s": statistics.median(times), "min_s": min(times),
                     "max_s": max(times)})
    return {"problem": "one RK4 step of closed_loop_rhs, gcc -O2, generate + compile + load",
            "rows": rows, "exponent": fit_exponent([r["instructions"] for r in rows], [r["compile_s"] for r in rows])}


def bench_scaling(quick: bool = False, repeats: int = 3) -> dict:
    """Run the studies of the module docstring; JSON-serialisable dict."""
    if quick:
        return {"machine": machine(),
                "ocp_helicopter": ocp_helicopter((5, 10), (3,)),
                "ocp_pendulum": ocp_pendulum(True),
                "simulation": simulation((0.1, 0.2), 1),
                "codegen": codegen((("quadratic", False), ("quadratic", True)), 1)}
    return {"machine": machine(),
            "ocp_helicopter": ocp_helicopter((50, 100, 200, 400, 800), (3,), repeats=min(repeats, 2)),
            "ocp_pendulum": ocp_pendulum(False),
            "simulation": simulation((5.0, 10.0, 20.0, 40.0, 80.0), repeats),
            "codegen": codegen((("quadratic", False), ("quadratic", True), ("paper", True)), min(repeats, 2))}


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point: print the tables (and optionally write JSON)."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_scaling", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    r = bench_scaling(args.quick, args.repeats)
    h = r["ocp_helicopter"]
    print(h["problem"])
    for row in h["rows"]:
        print(f"  deg {row['degree']} N {row['intervals']:4d}: build {row['build_s']:.3f} s, "
              f"solve {row['solve_s']:.3f} s, {row['iterations']} it, {1e3 * row['s_per_iteration']:.2f} ms/it")
    for k, f in h["fits"].items():
        print(f"  {k}: build ∝ N^{f['build_exponent']:.2f}, solve ∝ N^{f['solve_exponent']:.2f} "
              f"(iterations ∝ N^{f['iterations_exponent']:.2f} × per-iteration ∝ N^{f['per_iteration_exponent']:.2f})")
    s = r["simulation"]
    print(s["problem"], f"wall ∝ duration^{s['exponent']:.2f}")
    c = r["codegen"]
    for row in c["rows"]:
        print(f"  {row['basis']:<9} critic={row['critic']!s:<5} {row['instructions']:7d} instr: "
              f"{row['compile_s']:.2f} s")
    print(f"  compile ∝ size^{c['exponent']:.2f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(r, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
