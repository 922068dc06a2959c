"""Build and solve time of the collocation OCP vs number of intervals and degree.

Problem: a chain of ``k`` coupled damped pendulums (n = 2k states, the first
``m`` driven), tracking a time-varying reference θ_ref(t) = 0.3 sin t on the
first pendulum — nonlinear and time-varying like the helicopter problem the
reference OCP is built for (default k = 7: 14 states, 4 inputs).

Run ``python -m benchmarks.bench_ocp_scaling`` (``--quick`` for a smoke run).
Reports medians over ``--repeats`` runs, the machine, and the fitted log-log
exponent of time vs intervals per degree and expand mode.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections.abc import Sequence

import casadi as ca
import numpy as np

from reference_ocp import CollocationOCP, CollocationOptions

from .machine import machine

__all__ = ["main", "pendulum_chain", "run"]


def pendulum_chain(k: int = 7, m: int = 4) -> tuple[ca.Function, ca.Function, int, int]:
    """Dynamics F(x, u, t) and tracking cost L(x, u, t) of ``k`` coupled pendulums."""
    n = 2 * k
    x, u, t = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("t")
    th, om = x[:k], x[k:]
    acc = []
    for i in range(k):
        left = th[i - 1] if i > 0 else 0.0
        right = th[i + 1] if i < k - 1 else 0.0
        a = -ca.sin(th[i]) - 0.1 * om[i] + 0.5 * (left - 2 * th[i] + right)
        acc.append(a + (u[i] if i < m else 0.0))
    F = ca.Function("F", [x, u, t], [ca.vertcat(om, *acc)], ["x", "u", "t"], ["xdot"])
    ref = ca.vertcat(0.3 * ca.sin(t), ca.DM.zeros(n - 1))
    L = ca.Function("L", [x, u, t], [ca.sumsqr(x - ref) + 0.1 * ca.sumsqr(u)], ["x", "u", "t"], ["L"])
    return F, L, n, m


def run(
    intervals: Sequence[int] = (50, 100, 200, 400),
    degrees: Sequence[int] = (3, 5),
    expand: Sequence[str] = ("compiled", "nlp", "interval"),
    repeats: int = 3,
    k: int = 7,
    horizon: float = 10.0,
) -> dict:
    """Time build and solve; return a JSON-serialisable dict of medians and fitted exponents."""
    F, L, n, m = pendulum_chain(k, min(4, k))
    x0 = np.concatenate([np.linspace(0.5, -0.5, k), np.zeros(k)])
    rows = []
    for mode in expand:
        for d in degrees:
            for N in intervals:
                build, solve, iters, value, ok = [], [], [], [], True
                for _ in range(repeats):
                    opts = CollocationOptions(degree=d, intervals=N, horizon=horizon, grading=5.0, expand=mode)
                    ocp = CollocationOCP(F, L, n, m, opts, name="bench")
                    res = ocp.solve(x0, 0.0, warm_start=False)
                    build.append(ocp.build_time)
                    solve.append(res.solve_time)
                    iters.append(res.iterations)
                    value.append(res.value)
                    ok &= bool(res.success)
                rows.append(
                    {
                        "expand": mode,
                        "degree": d,
                        "intervals": N,
                        "variables": ocp.variables,
                        "build_s": statistics.median(build),
                        "solve_s": statistics.median(solve),
                        "iterations": int(statistics.median(iters)),
                        "value": float(np.median(value)),
                        "success": ok,
                    }
                )
    fits = {}
    for mode in expand:
        for d in degrees:
            sel = [r for r in rows if r["expand"] == mode and r["degree"] == d]
            if len(sel) >= 2:
                Ns = np.log([r["intervals"] for r in sel])
                fits[f"{mode}/degree{d}"] = {
                    "build_exponent": float(np.polyfit(Ns, np.log([r["build_s"] for r in sel]), 1)[0]),
                    "solve_exponent": float(np.polyfit(Ns, np.log([r["solve_s"] for r in sel]), 1)[0]),
                }
    return {
        "problem": f"pendulum chain, n={n} states, m={m} inputs, horizon {horizon}, Radau IIA",
        "machine": machine(),
        "repeats": repeats,
        "rows": rows,
        "fits": fits,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry: print a table (and optionally write JSON)."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_ocp_scaling", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="tiny smoke run (2 sizes, degree 3, 1 repeat)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", help="write the results to this file")
    args = ap.parse_args(argv)
    if args.quick:
        out = run(intervals=(10, 20), degrees=(3,), expand=("compiled", "nlp", "interval"), repeats=1, k=2)
    else:
        out = run(repeats=args.repeats)
    print(out["problem"])
    print(json.dumps(out["machine"]))
    print(f"{'expand':>8} {'deg':>3} {'N':>5} {'vars':>7} {'build s':>9} {'solve s':>9} {'iter':>5}")
    for r in out["rows"]:
        flag = "" if r["success"] else "  FAILED"
        print(
            f"{r['expand']:>8} {r['degree']:>3} {r['intervals']:>5} {r['variables']:>7} "
            f"{r['build_s']:>9.3f} {r['solve_s']:>9.3f} {r['iterations']:>5}{flag}"
        )
    for key, fit in out["fits"].items():
        print(f"{key}: build ∝ N^{fit['build_exponent']:.2f}, solve ∝ N^{fit['solve_exponent']:.2f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
