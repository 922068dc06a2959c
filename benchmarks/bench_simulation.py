"""Benchmark of the full helicopter closed loop (Fig. 2): compiled C vs CasADi VM vs a Python loop.

The run is the shipped ``helix`` scenario — plant, kinematic controller,
backstepping feedforward, SOLA critic with the paper's 42-weight basis and its
tuning law (24), running cost (11), disturbances and sensor noise — flown for
60 s at a fixed RK4 step of 1 ms (60 000 steps). Real-time factor
RTF = simulated time / wall time.

Variants timed (medians of several runs, with min/max):

(a) the compiled ``mapaccum`` loop (chunks of 5000 steps, as ``simulate`` runs
    it), on a warmed-up :class:`~symheli.integrators.FixedStepSimulator`; (a')
    the same compiled library called through ``Function.buffer`` with numpy
    buffers (no DM conversion of the 57×5000 chunk outputs); and
    ``simulate()`` end to end (which also regenerates the C source to look it
    up in the cache, draws the disturbances and evaluates the diagnostics);
(b) the same ``mapaccum`` loop in CasADi's SX virtual machine;
(c) the one-step RK4 Function called from Python once per step (VM, and the
    compiled step through ``ca.external``), for at most ``python_budget``
    seconds; the time of 60 000 steps is extrapolated from the steps done,
    and the result says so.

The profile part reports the instruction counts (``Function.n_instructions``)
of the right-hand side and of the RK4 step, the operations by type, and the
loop speed (zero-copy, one chunk) for several compiler flags and with
CasADi's common-subexpression elimination (``cse``).

Code generation and compilation go to a temporary cache (``SYMHELI_CACHE``),
so the first-call time includes compiling; the user's cache is not touched.

Run ``python -m benchmarks.bench_simulation`` (``--quick`` for a smoke test).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence

import casadi as ca
import numpy as np

from benchmarks.machine import machine
from symheli.closed_loop import ClosedLoop
from symheli.compiled import compile_function
from symheli.integrators import FixedStepSimulator, rk4_step
from symheli.scenario import load_scenario
from symheli.simulation import simulate

__all__ = ["bench_simulation", "main"]

TARGET_RTF = 300.0
CHUNK = 5000


def _stats(times: list[float], sim_time: float) -> dict[str, float]:
    med = statistics.median(times)
    return {
        "median_s": med,
        "min_s": min(times),
        "max_s": max(times),
        "runs": len(times),
        "rtf": sim_time / med,
        "rtf_min": sim_time / max(times),
        "rtf_max": sim_time / min(times),
    }


def _time(fn: Callable[[], object], repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


class _Buffered:
    """Zero-copy evaluation of a ``mapaccum`` loop ``(x0, t[1×n], w[nw×n]) -> X[nx×n]`` (``Function.buffer``)."""

    def __init__(self, fun: ca.Function) -> None:
        nx, n, nw = fun.size1_in(0), fun.size2_in(1), fun.size1_in(2)
        self.x0, self.t = np.zeros(nx), np.zeros(n)
        self.w = np.zeros((n, nw))  # row-major n×nw is CasADi's column-major nw×n
        self.out = np.zeros((n, nx))
        self._buf, self._eval = fun.buffer()
        for i, a in enumerate((self.x0, self.t, self.w)):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(self.out))

    def __call__(self, x0: np.ndarray, t: np.ndarray, w: np.ndarray) -> np.ndarray:
        self.x0[:], self.t[:], self.w[:] = x0, t, w
        self._eval()
        return self.out


def _run_buffered(loop: _Buffered, s0: np.ndarray, t: np.ndarray, w: np.ndarray, chunk: int) -> np.ndarray:
    xs, xk = [s0[None, :]], s0
    for a in range(0, len(w), chunk):
        xs.append(loop(xk, t[a : a + chunk], w[a : a + chunk]).copy())
        xk = xs[-1][-1]
    return np.vstack(xs)


def _op_counts(fun: ca.Function) -> dict[str, int]:
    names = {getattr(ca, n): n[3:].lower() for n in dir(ca) if n.startswith("OP_")}
    c = collections.Counter(names.get(fun.instruction_id(k), "?") for k in range(fun.n_instructions()))
    return dict(c.most_common())


def bench_simulation(
    duration: float = 60.0,
    dt: float = 0.001,
    repeats: int = 5,
    vm_repeats: int = 3,
    python_budget: float = 20.0,
    profile: bool = True,
    profile_steps: int = CHUNK,
) -> dict[str, object]:
    """Time the full closed loop for each way of running it.

    Parameters
    ----------
    duration, dt : float
        Simulated time [s] and RK4 step [s].
    repeats, vm_repeats : int
        Timed runs of the compiled and of the VM loop (after a warm-up).
    python_budget : float
        Wall-time budget [s] of each Python step-by-step variant.
    profile : bool
        Also report instruction counts and compile-flag / cse variants.
    profile_steps : int
        Steps per timed call in the profile part.

    Returns
    -------
    dict
        JSON-serialisable numbers (see the module docstring); every timing
        entry has ``median_s``, ``min_s``, ``max_s``, ``runs`` and ``rtf``.
    """
    old_cache = os.environ.get("SYMHELI_CACHE")
    tmp_cache = tempfile.mkdtemp(prefix="symheli-bench-")
    os.environ["SYMHELI_CACHE"] = tmp_cache
    try:
        return _bench(duration, dt, repeats, vm_repeats, python_budget, profile, profile_steps)
    finally:
        if old_cache is None:
            os.environ.pop("SYMHELI_CACHE", None)
        else:
            os.environ["SYMHELI_CACHE"] = old_cache
        shutil.rmtree(tmp_cache, ignore_errors=True)


def _bench(
    duration: float,
    dt: float,
    repeats: int,
    vm_repeats: int,
    python_budget: float,
    profile: bool,
    profile_steps: int,
) -> dict[str, object]:
    sc = load_scenario("helix").replace(duration=duration, dt=dt)
    n = sc.n_steps
    t0 = time.perf_counter()
    cl = ClosedLoop(sc)
    build_s = time.perf_counter() - t0
    rhs = cl.functions["closed_loop_rhs"]
    step = rk4_step(rhs, dt, name="closed_loop_rk4")
    s0, w = cl.initial_state(), cl.held_inputs(n)
    out: dict[str, object] = {
        "machine": machine(),
        "scenario": {
            "name": sc.name,
            "duration_s": duration,
            "dt_s": dt,
            "steps": n,
            "critic_weights": cl.L,
            "state_size": cl.n_state,
            "chunk": CHUNK,
        },
        "build_closed_loop_s": build_s,
        "target_rtf": TARGET_RTF,
    }

    # (a) compiled mapaccum loop
    sim = FixedStepSimulator(step, dt, chunk=CHUNK, backend="compiled")
    t0 = time.perf_counter()
    first = sim.run(s0, 0.0, n, w)
    first_s = time.perf_counter() - t0
    assert first.success, first.message
    loop = _stats(_time(lambda: sim.run(s0, 0.0, n, w), repeats), duration)
    loop["first_call_s"] = first_s  # includes C generation + compilation of the chunk loops
    chunk = min(CHUNK, n)
    buffered = _Buffered(sim._loop(chunk).fun)  # the same compiled library, called without DM copies
    t_grid = dt * np.arange(n)
    xb = _run_buffered(buffered, s0, t_grid, w, chunk)
    buffer_stats = _stats(_time(lambda: _run_buffered(buffered, s0, t_grid, w, chunk), repeats), duration)
    buffer_stats["max_diff_vs_loop"] = float(np.abs(xb - first.x).max())
    simulate(sc, closed_loop=cl)  # warm the cache for simulate's own Functions
    wall: list[float] = []
    totals = _time(lambda: wall.append(simulate(sc, closed_loop=cl).wall_time), repeats)
    out["compiled"] = {
        "loop": loop,
        "loop_zero_copy": buffer_stats,
        "simulate_integration": _stats(wall, duration),
        "simulate_total": _stats(totals, duration),
    }

    # (b) CasADi VM mapaccum
    vm = FixedStepSimulator(step, dt, chunk=CHUNK, backend="vm")
    res_vm = vm.run(s0, 0.0, n, w)
    out["vm"] = {"loop": _stats(_time(lambda: vm.run(s0, 0.0, n, w), vm_repeats), duration)}
    out["vm_vs_compiled_max_diff"] = float(np.abs(res_vm.x - first.x).max())

    # (c) Python loop over the one-step Function
    out["python"] = {}
    for label, fun in (("vm_step", step), ("compiled_step", compile_function(step))):
        s = ca.DM(s0)
        k = 0
        t0 = time.perf_counter()
        while k < n and time.perf_counter() - t0 < python_budget:
            s = fun(s, k * dt, w[k])
            k += 1
        el = time.perf_counter() - t0
        per = el / k
        out["python"][label] = {
            "steps_done": k,
            "elapsed_s": el,
            "per_step_us": per * 1e6,
            "full_run_s": per * n,
            "extrapolated": k < n,
            "rtf": dt / per,
        }

    if profile:
        out["profile"] = _profile(cl, step, dt, s0, w, profile_steps, repeats)
    return out


def _profile(
    cl: ClosedLoop, step: ca.Function, dt: float, s0: np.ndarray, w: np.ndarray, n: int, repeats: int
) -> dict[str, object]:
    rhs = cl.functions["closed_loop_rhs"]
    x = ca.SX.sym("x", step.size1_in(0))
    t = ca.SX.sym("t")
    wv = ca.SX.sym("w", step.size1_in(2))
    step_cse = ca.Function("closed_loop_rk4_cse", [x, t, wv], [step(x, t, wv)], {"cse": True})
    rhs_cse = ca.Function("closed_loop_rhs_cse", [x, t, wv], [rhs(x, t, wv)], {"cse": True})
    prof: dict[str, object] = {
        "rhs_instructions": rhs.n_instructions(),
        "rhs_instructions_cse": rhs_cse.n_instructions(),
        "step_instructions": step.n_instructions(),
        "step_instructions_cse": step_cse.n_instructions(),
        "rhs_operations": _op_counts(rhs),
        "rhs_operations_cse": _op_counts(rhs_cse),
    }
    n = min(n, len(w))
    tt = dt * np.arange(n)
    wT = w[:n]
    variants = {}
    for label, st, flags in (
        ("-O2", step, ("-O2",)),
        ("-O3", step, ("-O3",)),
        ("-O3 -march=native", step, ("-O3", "-march=native")),
        ("cse -O2", step_cse, ("-O2",)),
        ("cse -O3 -march=native", step_cse, ("-O3", "-march=native")),
    ):
        loop = st.mapaccum(f"{st.name()}_loop{n}", n, 1)
        t0 = time.perf_counter()
        f = _Buffered(compile_function(loop, flags=flags))
        compile_s = time.perf_counter() - t0
        f(s0, tt, wT)
        st_ = _stats(_time(lambda f=f: f(s0, tt, wT), repeats), n * dt)
        st_["us_per_step"] = st_["median_s"] / n * 1e6
        st_["compile_s"] = compile_s
        variants[label] = st_
    prof["loop_variants"] = variants
    return prof


def _row(label: str, s: dict[str, float]) -> str:
    return (
        f"{label:<34}{s['median_s']:>10.3f}{s['min_s']:>9.3f}{s['max_s']:>9.3f}"
        f"{s['rtf']:>9.0f}  ({s['rtf_min']:.0f}–{s['rtf_max']:.0f})"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; prints a table (and optionally JSON) and returns 0."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_simulation", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 s of flight, 2 repeats, 1 s budgets (smoke test)")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs of the compiled loop")
    ap.add_argument("--python-budget", type=float, default=20.0, help="seconds per Python-loop variant")
    ap.add_argument("--no-profile", action="store_true", help="skip instruction counts and flag variants")
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    args = ap.parse_args(argv)
    if args.quick:
        r = bench_simulation(2.0, 0.001, 2, 1, 1.0, not args.no_profile, 500)
    else:
        r = bench_simulation(repeats=args.repeats, python_budget=args.python_budget, profile=not args.no_profile)
    m, s = r["machine"], r["scenario"]
    print("Full closed loop (plant + kinematic/feedforward + SOLA critic, paper basis), helix scenario")
    print(f"machine: {m['cpu']}, {m['cores']} cores; python {m['python']}, casadi {m['casadi']}")
    print(
        f"{s['duration_s']:g} s of flight at dt={s['dt_s']:g} s = {s['steps']} RK4 steps, "
        f"L={s['critic_weights']} weights, state size {s['state_size']}; "
        f"closed loop built in {r['build_closed_loop_s']:.3f} s"
    )
    print(f"{'variant':<34}{'median[s]':>10}{'min[s]':>9}{'max[s]':>9}{'RTF':>9}  (range)")
    c = r["compiled"]
    print(_row(f"(a) compiled loop ({c['loop']['runs']} runs)", c["loop"]))
    print(_row("(a') same C loop, zero-copy buffers", c["loop_zero_copy"]))
    print(_row("(a) simulate(): integration", c["simulate_integration"]))
    print(_row("(a) simulate(): total", c["simulate_total"]))
    print(_row(f"(b) VM loop ({r['vm']['loop']['runs']} runs)", r["vm"]["loop"]))
    for label, p in r["python"].items():
        ext = f"extrapolated from {p['steps_done']} steps" if p["extrapolated"] else "measured"
        print(
            f"(c) python loop, {label:<16}{p['full_run_s']:>10.2f}{'':>18}{p['rtf']:>9.1f}  "
            f"({p['per_step_us']:.1f} µs/step, {ext})"
        )
    print(f"first compiled call (generate + compile C): {c['loop']['first_call_s']:.2f} s")
    print(f"max |VM − compiled| over the run: {r['vm_vs_compiled_max_diff']:.2e}")
    for label, key in (("compiled loop as simulate() runs it", "loop"), ("zero-copy", "loop_zero_copy")):
        rtf = c[key]["rtf"]
        verdict = "met" if rtf >= TARGET_RTF else "MISSED"
        print(f"target RTF >= {TARGET_RTF:g}, {label}: {verdict} ({rtf:.0f})")
    if "profile" in r:
        p = r["profile"]
        print(
            f"profile: rhs {p['rhs_instructions']} instructions ({p['rhs_instructions_cse']} with cse), "
            f"RK4 step {p['step_instructions']} ({p['step_instructions_cse']} with cse)"
        )
        top = ", ".join(f"{k} {v}" for k, v in list(p["rhs_operations"].items())[:10])
        print(f"  rhs operations: {top}")
        trig = {k: p["rhs_operations_cse"].get(k, 0) for k in ("sin", "cos", "tan", "tanh", "exp")}
        print(f"  transcendental ops with cse: {trig}")
        for label, v in p["loop_variants"].items():
            print(
                f"  {label:<24} {v['us_per_step']:6.3f} µs/step  RTF {v['rtf']:5.0f} "
                f"({v['rtf_min']:.0f}–{v['rtf_max']:.0f})  compile {v['compile_s']:.2f} s"
            )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(r, fh, indent=2)
            fh.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
