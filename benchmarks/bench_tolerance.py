"""Benchmark of the tolerance-driven reference solve (:mod:`reference_ocp.adaptive`).

Three measurements, each side by side in the same run (medians over repeats):

1. **Already-accurate default problem** (Nevistić–Primbs / Vamvoudakis–Lewis,
   default transcription, x0 = (1, −1)): a bare solve; the previous default
   (solve + doubled-horizon solve + bisected-mesh solve,
   ``CollocationOCP.estimate_error``); the adaptive solve (solve + bisected
   solve + tail solve, tol 1e-8). Auxiliary problems are built on the first
   call and cached, so every timing after the warm-up is solves only.
2. **Slowly decaying closed-form problems** (``slow_decay_problems``): fixed
   transcription vs adaptive (``horizon_method='tail'``, the default, and
   ``'doubling'``), true relative error and wall time (including the builds of
   the refined problems, which are part of the adaptive cost), and the
   semi-infinite time map t = a·s/(1 − s) on s ∈ [0, 1] (Garg et al. 2011)
   with Gauss–Legendre collocation (its interior points avoid s = 1), at
   several mesh sizes.
3. (full mode) **Helicopter**, default helix, first sample: bare solve, the
   previous estimate (doubled horizon + bisected mesh) and the adaptive solve.

Run ``python -m benchmarks.bench_tolerance`` (``--quick`` for a smoke test).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import casadi as ca
import numpy as np

from reference_ocp import CollocationOCP, CollocationOptions, InfiniteHorizonOCP
from reference_ocp.adaptive import ToleranceOptions
from reference_ocp.validation import slow_decay_problems, vamvoudakis_lewis

from .machine import machine

__all__ = ["bench_tolerance", "main", "time_map_solve"]


def _stats(xs: list[float]) -> dict[str, float]:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs)}


def time_map_solve(problem, x0, intervals: int, degree: int = 5, grading: float = 1.0) -> tuple[float, float, float]:
    """Solve the infinite horizon on s ∈ [0, 1] with t = a·s/(1 − s), a = 1/σ (LQR rate).

    Returns (value, build_s, solve_s). Gauss–Legendre points are interior, so
    dt/ds = a/(1 − s)² is finite at every collocation point; no terminal cost.
    """
    sysm = problem.system
    sigma = -float(np.max(np.linalg.eigvals(problem.A - problem.B @ problem.K).real))
    a = 1.0 / sigma
    x, u, s = sysm.x, sysm.u, ca.SX.sym("s")
    nop = ca.SX(0, 1)
    w = a / (1 - s) ** 2
    F = ca.Function("F_map", [x, u, s], [w * sysm.dynamics(x, u, nop)])
    L = ca.Function("L_map", [x, u, s], [w * sysm.running_cost(x, u, nop)])
    t_b = time.perf_counter()
    opts = CollocationOptions(scheme="legendre", degree=degree, intervals=intervals, horizon=1.0, grading=grading)
    ocp = CollocationOCP(F, L, sysm.n, sysm.m, opts, name="time_map")
    build = time.perf_counter() - t_b
    t_s = time.perf_counter()
    res = ocp.solve(np.asarray(x0, dtype=float), 0.0)
    return (float(res.value) if res.success else float("nan")), build, time.perf_counter() - t_s


def _default_problem(repeats: int) -> dict:
    prob = InfiniteHorizonOCP(vamvoudakis_lewis())
    x0 = np.array([1.0, -1.0])
    V = 0.5 * x0[0] ** 2 + x0[1] ** 2

    def bare():
        return prob.solve(x0, warm_start=False, estimate_error=False)

    def previous():
        r = prob.ocp.solve(x0, 0.0, warm_start=False, guess=prob._lqr_guess(x0))
        prob.ocp.estimate_error(r)
        return r

    def adaptive():
        return prob.solve(x0, warm_start=False, tol=1e-8)

    for fn in (bare, previous, adaptive):  # warm-up: builds the cached auxiliary problems
        fn()
    times: dict[str, list[float]] = {"bare": [], "previous_estimate": [], "adaptive": []}
    ratios, ratios_bare = [], []
    res = None
    for _ in range(repeats):
        row = {}
        for name, fn in (("bare", bare), ("previous_estimate", previous), ("adaptive", adaptive)):
            t = time.perf_counter()
            out = fn()
            row[name] = time.perf_counter() - t
            times[name].append(row[name])
            if name == "adaptive":
                res = out
        ratios.append(row["adaptive"] / row["previous_estimate"])
        ratios_bare.append(row["adaptive"] / row["bare"])
    return {
        "problem": "Vamvoudakis-Lewis 2010, default transcription, x0 = (1, -1)",
        "times_s": {k: _stats(v) for k, v in times.items()},
        "ratio_adaptive_over_previous": _stats(ratios),
        "ratio_adaptive_over_bare": _stats(ratios_bare),
        "refinements": len(res.refinements) - 1,
        "tolerance_met": bool(res.tolerance_met),
        "value_rel_error_true": abs(res.value - V) / V,
        "value_error_estimate_rel": res.value_error / V,
    }


def _slow(repeats: int, quick: bool) -> list[dict]:
    rows = []
    problems = slow_decay_problems()
    if quick:
        problems = problems[:1]
    for cf in problems:
        prob = InfiniteHorizonOCP(cf.system)
        Vf = ca.Function("V", [cf.x], [cf.V])
        states = cf.states[:1] if quick else cf.states
        for x0 in states:
            V = float(Vf(x0))
            row: dict = {"problem": cf.name, "x0": list(x0)}
            t = time.perf_counter()
            plain = prob.solve(x0, warm_start=False, estimate_error=False)
            row["fixed"] = {"rel_error": abs(plain.value - V) / V, "time_s": time.perf_counter() - t}
            for method in ("tail", "doubling"):
                ts, res = [], None
                for _ in range(repeats):
                    t = time.perf_counter()
                    res = prob.solve(x0, warm_start=False, adaptive=ToleranceOptions(horizon_method=method))
                    ts.append(time.perf_counter() - t)
                row[method] = {
                    "rel_error": abs(res.value - V) / V,
                    "estimate_rel": res.value_error / V,
                    "tolerance_met": bool(res.tolerance_met),
                    "horizon": res.horizon,
                    "intervals": res.intervals,
                    "time_s": _stats(ts),
                }
            row["time_map"] = []
            for N in ((80,) if quick else (80, 160, 320)):
                v, b, s = time_map_solve(prob, x0, N)
                row["time_map"].append({"intervals": N, "rel_error": abs(v - V) / V, "build_s": b, "solve_s": s})
            rows.append(row)
    return rows


def _helicopter(repeats: int) -> dict:
    from reference_ocp.helicopter import HelicopterOCP

    ocp = HelicopterOCP()
    xa = ocp.closed_loop.initial_state()[:14]
    out: dict = {"problem": "default helix, sample 0 (t = 0)"}
    t = time.perf_counter()
    base = ocp.solve(xa, 0.0, warm_start=False)
    out["bare_cold_s"] = time.perf_counter() - t
    t = time.perf_counter()
    ocp.ocp.estimate_error(base)
    out["previous_estimate_first_call_s"] = out["bare_cold_s"] + time.perf_counter() - t
    ts, res = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        res = ocp.solve(xa, 0.0, warm_start=False, estimate_error=True)
        ts.append(time.perf_counter() - t)
    out.update(
        adaptive_s=_stats(ts),
        tolerance_met=bool(res.tolerance_met),
        value=float(res.value),
        horizon_error=res.horizon_error.as_dict(),
        mesh_error=res.mesh_error.as_dict(),
        intervals=res.intervals,
        refinements=[{k: v for k, v in s.items()} for s in res.refinements],
    )
    return out


def bench_tolerance(quick: bool = False, repeats: int = 3) -> dict:
    """Run the three measurements (``quick``: one slow-decay case, no helicopter)."""
    out = {"machine": machine(), "default_problem": _default_problem(2 if quick else max(repeats, 5))}
    out["slow_decay"] = _slow(1 if quick else repeats, quick)
    if not quick:
        out["helicopter"] = _helicopter(1)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_tolerance", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    print(json.dumps(bench_tolerance(args.quick, args.repeat), indent=1, default=str))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
