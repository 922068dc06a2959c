"""Benchmark of :meth:`symheli.critic.Sola.learn` (compiled C vs CasADi VM).

The problem is the 2-state system with a closed-form HJB solution
(Vamvoudakis & Lewis 2010), quadratic basis, default gains and probing:
200 s of simulated time at dt = 5 ms (40 000 RK4 steps) per run. Each backend
is warmed up once (code generation and compilation are excluded from the
timings and reported separately), then timed over several runs.

Run ``python -m benchmarks.bench_critic`` (``--quick`` for a smoke test).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence

import casadi as ca
import numpy as np

from symheli.basis import quadratic_basis
from symheli.compiled import CompilerUnavailableError, find_compiler
from symheli.critic import Sola
from symheli.system import ControlAffine

from .machine import machine

__all__ = ["bench_critic", "machine", "main"]

#: Weights of V* = x1²/2 + x2² in the quadratic basis [x1², x1 x2, x2²].
TRUE_WEIGHTS = np.array([0.5, 0.0, 1.0])


def _vl_system() -> ControlAffine:
    x = ca.SX.sym("x", 2)
    c = ca.cos(2 * x[0]) + 2
    f = ca.vertcat(-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c**2))
    return ControlAffine(x, f, ca.vertcat(0, c), x[0] ** 2 + x[1] ** 2, [[1.0]], name="vl")


def bench_critic(duration: float = 200.0, dt: float = 0.005, repeats: int = 7) -> dict[str, object]:
    """Time ``learn`` on the 2-state problem for each available backend.

    Parameters
    ----------
    duration : float
        Simulated time per run (s).
    dt : float
        RK4 step (s).
    repeats : int
        Timed runs per backend (after one warm-up run).

    Returns
    -------
    dict
        ``{"machine": {...}, "steps": N, "duration": T, "dt": dt,
        "backends": {name: {"median_s", "min_s", "max_s", "steps_per_s",
        "warmup_s", "weight_error"}}}``; a backend that is unavailable has
        ``{"unavailable": reason}``.
    """
    steps = round(duration / dt)
    out: dict[str, object] = {"machine": machine(), "steps": steps, "duration": duration, "dt": dt}
    backends: dict[str, dict[str, object]] = {}
    for backend in ("compiled", "vm"):
        if backend == "compiled":
            try:
                find_compiler()
            except CompilerUnavailableError as exc:
                backends[backend] = {"unavailable": str(exc)}
                continue
        sola = Sola(_vl_system(), quadratic_basis)
        t0 = time.perf_counter()
        res = sola.learn([1.0, -1.0], duration, dt=dt, backend=backend)
        warmup = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = sola.learn([1.0, -1.0], duration, dt=dt, backend=backend)
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        backends[backend] = {
            "median_s": med,
            "min_s": min(times),
            "max_s": max(times),
            "steps_per_s": steps / med,
            "warmup_s": warmup,
            "success": res.success,
            "weight_error": float(np.abs(res.final_weights - TRUE_WEIGHTS).max()),
        }
    out["backends"] = backends
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; prints a table and returns 0."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_critic", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 s of simulated time, 2 repeats (smoke test)")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    duration, repeats = (2.0, 2) if args.quick else (200.0, args.repeats)
    r = bench_critic(duration=duration, repeats=repeats)
    m = r["machine"]
    print("Sola.learn, 2-state Vamvoudakis-Lewis system, quadratic basis (L=3)")
    print(f"machine: {m['cpu']}, {m['cores']} cores; python {m['python']}, casadi {m['casadi']}")
    print(f"{r['duration']:g} s simulated at dt={r['dt']:g} s = {r['steps']} RK4 steps, median of {repeats} runs")
    print(f"{'backend':<10}{'median [s]':>12}{'min [s]':>10}{'max [s]':>10}{'steps/s':>12}{'warm-up [s]':>13}")
    for name, b in r["backends"].items():
        if "unavailable" in b:
            print(f"{name:<10}unavailable: {b['unavailable']}")
            continue
        print(
            f"{name:<10}{b['median_s']:>12.4f}{b['min_s']:>10.4f}{b['max_s']:>10.4f}"
            f"{b['steps_per_s']:>12.3g}{b['warmup_s']:>13.3f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
