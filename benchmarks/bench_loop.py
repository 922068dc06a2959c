"""Closed-loop flight: compiled ``mapaccum`` vs CasADi VM vs a Python step loop vs scipy ``solve_ivp``.

All four integrate the *same* right-hand side, ``ClosedLoop.functions['closed_loop_rhs']``
of a scenario (default ``helix``: 30 s at dt = 1 ms, paper basis), with the held
inputs w (disturbance, sensor noise) set to zero so that the rhs is the same
function of (s, t) for every method:

* ``compiled``: fixed-step RK4 ``mapaccum`` generated as C and compiled (compile time reported apart);
* ``vm``: the same ``mapaccum`` in CasADi's SX virtual machine;
* ``python_loop``: the RK4 step Function called once per step from a Python ``for`` loop;
* ``solve_ivp``: scipy's adaptive RK45 (rtol 1e-8, atol 1e-10) calling the rhs Function,
  with a stated wall-clock budget; if it does not finish, the simulated time reached is reported.

The Σ switch (25) of the tuning law is discontinuous, so the fair adaptive-step comparison is
the feedforward-only loop (critic off, smooth rhs); the run with the critic on is reported too.

Run ``python -m benchmarks.bench_loop`` (``--quick``: 0.5 s of flight, 1 repeat).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from collections.abc import Sequence

import numpy as np
from scipy.integrate import solve_ivp

from symheli.closed_loop import ClosedLoop
from symheli.integrators import FixedStepSimulator, rk4_step
from symheli.scenario import load_scenario

from .machine import machine

__all__ = ["bench_loop", "main"]


class _Budget(Exception):
    pass


def _stat(v: Sequence[float]) -> dict[str, float]:
    return {"median": float(statistics.median(v)), "min": float(min(v)), "max": float(max(v)), "n": len(v)}


def _scipy(cl: ClosedLoop, s0: np.ndarray, T: float, budget: float, ref_final: np.ndarray) -> dict:
    rhs = cl.functions["closed_loop_rhs"]
    w0 = np.zeros(rhs.size1_in(2))
    start = time.perf_counter()
    reached = [0.0]
    nfev = [0]

    def f(t: float, s: np.ndarray) -> np.ndarray:
        nfev[0] += 1
        if t > reached[0]:
            reached[0] = t
        if nfev[0] % 200 == 0 and time.perf_counter() - start > budget:
            raise _Budget
        return np.asarray(rhs(s, t, w0)).ravel()

    try:
        sol = solve_ivp(f, (0.0, T), s0, method="RK45", rtol=1e-8, atol=1e-10)
        wall = time.perf_counter() - start
        diff = float(np.abs(sol.y[:12, -1] - ref_final[:12]).max())
        return {"finished": bool(sol.success), "wall_s": wall, "simulated_s": float(sol.t[-1]), "nfev": nfev[0],
                "steps": int(sol.t.size - 1), "max_state_difference_vs_rk4": diff, "budget_s": budget,
                "message": str(sol.message)}
    except _Budget:
        wall = time.perf_counter() - start
        return {"finished": False, "wall_s": wall, "simulated_s": reached[0], "nfev": nfev[0], "budget_s": budget,
                "message": f"did not finish: reached t={reached[0]:.4g} s of {T:g} s within the {budget:g} s budget"}


def _one(cl: ClosedLoop, T: float, dt: float, repeats: int, budget: float, python_steps: int) -> dict:
    n = round(T / dt)
    step = rk4_step(cl.functions["closed_loop_rhs"], dt, name="bench_rk4")
    s0 = cl.initial_state()
    out: dict = {"steps": n, "state_size": int(s0.size)}
    finals = {}
    for backend in ("compiled", "vm"):
        sim = FixedStepSimulator(step, dt, chunk=min(n, 5000), backend=backend)
        t0 = time.perf_counter()
        res = sim.run(s0, 0.0, n)  # warm-up: code generation + compilation (compiled)
        warm = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = sim.run(s0, 0.0, n)
            times.append(time.perf_counter() - t0)
        finals[backend] = res.x[-1]
        out[backend] = {"wall": _stat(times), "first_call_s": warm, "ns_per_step": 1e9 * statistics.median(times) / n,
                        "success": bool(res.success)}
    # Python loop over steps (timed over python_steps steps, scaled to n when fewer)
    k = min(n, python_steps)
    times = []
    for _ in range(repeats):
        x = s0.copy()
        wz = np.zeros(step.size1_in(2))
        t0 = time.perf_counter()
        for i in range(k):
            x = step(x, i * dt, wz)
        times.append(time.perf_counter() - t0)
    x = np.asarray(x).ravel()
    per = statistics.median(times) / k
    out["python_loop"] = {"wall": _stat([t * n / k for t in times]), "ns_per_step": 1e9 * per, "timed_steps": k,
                          "extrapolated": k < n,
                          "max_state_difference_vs_compiled":
                              float(np.abs(x - (finals["compiled"] if k == n else x)).max())}
    out["solve_ivp"] = _scipy(cl, s0, T, budget, finals["compiled"])
    c = out["compiled"]["wall"]["median"]
    out["speedup_vs_compiled"] = {
        "vm": out["vm"]["wall"]["median"] / c,
        "python_loop": out["python_loop"]["wall"]["median"] / c,
        "solve_ivp": (out["solve_ivp"]["wall_s"] / c) if out["solve_ivp"]["finished"] else None,
    }
    out["vm_vs_compiled_state_difference"] = float(np.abs(finals["vm"] - finals["compiled"]).max())
    return out


def bench_loop(
    scenario: str = "helix", duration: float | None = None, repeats: int = 3, budget: float = 60.0,
    python_steps: int = 5000,
) -> dict:
    """Time one flight by each method, critic off and critic on (see module docstring)."""
    sc = load_scenario(scenario)
    if duration is not None:
        sc = dataclasses.replace(sc, duration=float(duration))
    out: dict = {"machine": machine(), "scenario": scenario, "duration": sc.duration, "dt": sc.dt,
                 "repeats": repeats, "scipy_budget_s": budget, "runs": {}}
    for label, on in (("critic_off", False), ("critic_on", True)):
        s = dataclasses.replace(sc, critic=dataclasses.replace(sc.critic, enabled=on))
        out["runs"][label] = _one(ClosedLoop(s), sc.duration, sc.dt, repeats, budget, python_steps)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point: print a table (and optionally write JSON)."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_loop", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="0.5 s of flight, 1 repeat, 5 s scipy budget")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--budget", type=float, default=60.0, help="wall-clock budget of solve_ivp per run [s]")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if args.quick:
        r = bench_loop(duration=0.5, repeats=1, budget=5.0, python_steps=500)
    else:
        r = bench_loop(repeats=args.repeats, budget=args.budget)
    print(f"closed loop '{r['scenario']}', {r['duration']:g} s at dt={r['dt']:g} s, w = 0")
    for label, o in r["runs"].items():
        print(f"[{label}] {o['steps']} steps, state size {o['state_size']}")
        for k in ("compiled", "vm", "python_loop"):
            print(f"  {k:<12} {o[k]['wall']['median']:9.4f} s  ({o[k]['ns_per_step']:9.0f} ns/step)")
        sp = o["solve_ivp"]
        print(f"  solve_ivp    {sp['wall_s']:9.4f} s  nfev={sp['nfev']}  {sp['message']}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(r, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
