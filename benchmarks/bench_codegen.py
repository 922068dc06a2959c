"""Benchmark of the generated C: ns per call, stack usage and code size.

For each Function, side by side:

* ``c_loop`` — the generated C called in a C loop (a small timing harness,
  written and compiled by this script against the generated library with
  ``-O2``; the inputs change every call so nothing is hoisted);
* ``sx_vm`` — CasADi's SX virtual machine: one ``Function.map(N)`` evaluation
  of N calls, divided by N;
* ``python_call`` — one Python-level call ``f(*args)`` (CasADi's Python
  overhead included).

Each figure is the median of several runs; the Function's instruction count
(``n_instructions()``) and the machine (CPU model, cores, gcc version) are
reported. Code generation and compilation are not timed.

For every generated Function and the API's ``NAME_step``, the resources a
firmware engineer budgets: stack bytes (gcc ``-fstack-usage`` of the function
that does the work, at ``-O2`` on this host) and code bytes (``nm -S`` sizes
of its text symbols in the ``-O2`` object).

Run ``python -m benchmarks.bench_codegen`` (``--quick`` for a smoke test).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from symheli.codegen import generate
from symheli.compiled import find_compiler
from symheli.controller_step import SampledDataLoop
from symheli.scenario import load_scenario

from .machine import machine, machine_line
from .tables import DASH, md_table, mmm_runs, num, ratio

__all__ = ["bench_codegen", "cli_text", "machine", "main", "markdown_lines"]

_HARNESS = r"""
#include <stdio.h>
#include <time.h>
#include "symheli_heli_casadi.h"
typedef symheli_heli_casadi_real casadi_real; /* the generated header's own typedefs */
typedef symheli_heli_casadi_int casadi_int;

#define MAX2(a, b) ((a) > (b) ? (a) : (b))
static double now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static const casadi_real* arg[64];
static casadi_real* res[64];
static casadi_int iw[1024];
static casadi_real w[65536];
static casadi_real in[8][256], out[8][256];

/* time one generated function: n calls, inputs perturbed every call */
static double bench(int (*f)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int),
                    casadi_int (*n_in)(void), casadi_int (*n_out)(void), long n) {
  long k;
  casadi_int i;
  double t0, t1, sink = 0;
  for (i = 0; i < n_in(); ++i) arg[i] = in[i];
  for (i = 0; i < n_out(); ++i) res[i] = out[i];
  t0 = now();
  for (k = 0; k < n; ++k) {
    in[1][0] += (casadi_real)1e-9;   /* t (both functions have t as input 1) */
    f(arg, res, iw, w, 0);
    sink += out[0][0];
  }
  t1 = now();
  if (sink != sink) printf("nan\n");
  return 1e9 * (t1 - t0) / (double)n;
}

int main(int argc, char** argv) {
  long n = argc > 1 ? atol(argv[1]) : 100000;
  FILE* fin = fopen("inputs.txt", "r");
  int fn, i, j, ni, sz;
  /* inputs.txt: for each of the 2 functions: n_in, then per input: size, values */
  for (fn = 0; fn < 2; ++fn) {
    double v;
    if (fscanf(fin, "%d", &ni) != 1) return 1;
    for (i = 0; i < ni; ++i) {
      if (fscanf(fin, "%d", &sz) != 1) return 1;
      for (j = 0; j < sz; ++j) {
        if (fscanf(fin, "%lf", &v) != 1) return 1;
        in[i][j] = (casadi_real)v;
      }
    }
    if (fn == 0)
      printf("closed_loop_rhs %.6g\n", bench(symheli_heli_closed_loop_rhs, symheli_heli_closed_loop_rhs_n_in,
                                             symheli_heli_closed_loop_rhs_n_out, n));
    else
      printf("controller_step %.6g\n", bench(symheli_heli_controller_step, symheli_heli_controller_step_n_in,
                                             symheli_heli_controller_step_n_out, n));
  }
  fclose(fin);
  return 0;
}
"""


def _inputs(loop: SampledDataLoop) -> dict[str, list[np.ndarray]]:
    cl = loop.closed_loop
    s0 = cl.initial_state()
    return {
        "closed_loop_rhs": [s0, np.array([0.5]), np.zeros(18)],
        "controller_step": [s0[:12], np.array([0.5]), s0[12:14], s0[14 : 14 + cl.L]],
    }


def bench_codegen(
    scenario: str = "hover", *, n_c: int = 200_000, n_map: int = 20_000, n_py: int = 2_000, repeats: int = 7
) -> dict[str, object]:
    """Measure ns per call of ``closed_loop_rhs`` and ``controller_step``.

    Parameters
    ----------
    scenario : str
        Shipped scenario name or TOML path.
    n_c, n_map, n_py : int
        Calls per run in the C loop, in one ``map`` evaluation, and in the
        Python loop.
    repeats : int
        Runs per measurement; the median is reported.

    Returns
    -------
    dict
        ``{"machine": {...}, "scenario": name, "repeats": r, "functions": {name:
        {"n_instructions", "c_loop_ns", "sx_vm_ns", "python_call_ns", "c_loop_runs_ns", ...}}}``.
    """
    loop = SampledDataLoop(load_scenario(scenario))
    ins = _inputs(loop)
    out: dict[str, dict[str, object]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_codegen_") as tmp:
        gen = generate(tmp, loop.scenario, loop=loop, build=True)
        d = Path(tmp)
        lines = []
        for name in ("closed_loop_rhs", "controller_step"):
            lines.append(str(len(ins[name])))
            for a in ins[name]:
                lines.append(" ".join([str(a.size), *(f"{v:.17g}" for v in a)]))
        (d / "inputs.txt").write_text("\n".join(lines) + "\n")
        (d / "harness.c").write_text(_HARNESS)
        cc = gen.compiler or find_compiler()
        resources = _resources(d, gen.name, list(gen.function_names), cc)
        subprocess.run(
            [cc, "-std=c99", "-O2", "-D_POSIX_C_SOURCE=199309L", "-include", "stdlib.h", "-o", "harness",
             "harness.c", f"lib{gen.name}.a", "-lm"],
            cwd=d, check=True, capture_output=True, text=True,
        )  # fmt: skip
        c_runs: dict[str, list[float]] = {"closed_loop_rhs": [], "controller_step": []}
        for _ in range(repeats):
            proc = subprocess.run(["./harness", str(n_c)], cwd=d, check=True, capture_output=True, text=True)
            for ln in proc.stdout.split("\n"):
                if ln.strip():
                    k, val = ln.split()
                    c_runs[k].append(float(val))
    funs = {name: loop.functions["controller_step"] if name == "controller_step" else
            loop.closed_loop.functions[name] for name in ("closed_loop_rhs", "controller_step")}  # fmt: skip
    for name, f in funs.items():
        args = ins[name]
        mapped = f.map(n_map)
        margs = [np.tile(a.reshape(-1, 1), (1, n_map)) for a in args]
        mapped(*margs)  # warm up
        vm_runs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            mapped(*margs)
            vm_runs.append(1e9 * (time.perf_counter() - t0) / n_map)
        py_runs = []
        f(*args)
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _k in range(n_py):
                f(*args)
            py_runs.append(1e9 * (time.perf_counter() - t0) / n_py)
        out[name] = {
            "n_instructions": f.n_instructions(),
            "c_loop_ns": statistics.median(c_runs[name]),
            "sx_vm_ns": statistics.median(vm_runs),
            "python_call_ns": statistics.median(py_runs),
            "c_loop_runs_ns": c_runs[name],
            "sx_vm_runs_ns": vm_runs,
            "python_call_runs_ns": py_runs,
        }
    return {
        "machine": machine(),
        "scenario": loop.scenario.name,
        "repeats": repeats,
        "functions": out,
        "resources": resources,
        "mcu": bench_mcu(seconds=2.0 if repeats > 3 else 1.2),
    }


def bench_mcu(scenario: str = "helix", *, seconds: float = 2.0) -> dict[str, object]:
    """Instructions per ``NAME_step`` and stack on the emulated Cortex-M4F (float, :mod:`benchmarks.mcu`).

    The float controller flies ``seconds`` of the double Python run's recorded plant states bare-metal
    under ``qemu-system-arm -M mps2-an386 -icount shift=0``; SysTick, calibrated on a loop of known
    length, counts the instructions of every step (ticks 1..1000: the first tick runs the full parameter
    check once) and of the generated ``NAME_controller_tick`` alone on the same ticks (the difference is
    what the API's checks, clocks, projection and commit cost). The stack is the high-water mark of a
    painted region below ``main`` over two steps. Exact under ``-icount``, so the shared machine does not
    disturb them. Returns ``{"skipped": reason}`` without the tools.
    """
    from symheli.controller_step import simulate_sampled

    from .mcu import build_image, missing_tools, run
    from .mcu_flight import Fault, parse_flight, write_program

    reason = missing_tools()
    if reason is not None:
        return {"skipped": reason}
    loop = SampledDataLoop(load_scenario(scenario))
    rec = simulate_sampled(loop.scenario, seconds, disturbances=False, loop=loop)
    with tempfile.TemporaryDirectory(prefix="bench_mcu_") as tmp:
        d = Path(tmp)
        gen = generate(d / "src", loop.scenario, loop=loop, name="helf", real="float", build=False)
        faults = [Fault("none", n_after=0)]
        elf = build_image(gen, write_program(gen, d / "fw", rec.x, faults, k0=1), d / "fw")
        out = parse_flight(run(elf), faults)
        size = subprocess.run(["arm-none-eabi-size", str(elf)], capture_output=True, text=True, check=True)
        nm = subprocess.run(["arm-none-eabi-nm", "-S", str(elf)], capture_output=True, text=True, check=True).stdout
        data = sum(int(ln.split()[1], 16) for ln in nm.splitlines() if ln.split()[-1] in ("XS", "FAULTS"))
        text_bytes = int(size.stdout.splitlines()[1].split()[0]) - data  # without the recording
        host = _callgrind_step(gen, d / "fw", n_ticks=min(1001, len(rec.x)))
    return {
        "scenario": loop.scenario.name,
        "target": "qemu-system-arm -M mps2-an386 -icount shift=0, arm-none-eabi-gcc -O2, float",
        "step_instructions": round(out.step_instructions),
        "controller_tick_instructions": round(out.core_instructions),
        "api_instructions": round(out.step_instructions - out.core_instructions),
        "stack_bytes": out.stack_bytes,
        "image_text_bytes": text_bytes,
        "all_ok": bool(np.all(out.status == 0)),
        "host_callgrind_instructions": host,
        "host": "x86-64, gcc -O2, callgrind, the same ticks",
    }


_HOST_STEP = r"""
#include <stdint.h>
#include <stdio.h>
#include "helf.h"
#include "flight.h"
int main(void) {
  static helf_state s;
  static helf_params p;
  helf_real u[HELF_NU];
  int k, bad = 0;
  helf_init(&s);
  helf_params_default(&p);
  for (k = 0; k < N_RUN; ++k) bad += helf_step(&s, XS[k], &p, u) != HELF_OK;
  printf("%d\n", bad);
  return bad != 0;
}
"""


def _callgrind_step(gen, fw: Path, *, n_ticks: int) -> float | None:
    """x86-64 instructions per ``NAME_step`` (valgrind's callgrind, inclusive, mean over ``n_ticks``); None without
    valgrind. The second figure next to the emulated Cortex-M4F's."""
    import shutil

    if shutil.which("valgrind") is None:
        return None
    cc = find_compiler()
    (fw / "host.c").write_text(f"#define N_RUN {n_ticks}\n" + _HOST_STEP)
    subprocess.run(
        [cc, "-std=c99", "-O2", f"-I{gen.out_dir}", f"-I{fw}", str(fw / "host.c"), str(gen.api_source),
         str(gen.source), "-lm", "-o", str(fw / "host")], check=True, capture_output=True, text=True,
    )  # fmt: skip
    out = fw / "callgrind.out"
    subprocess.run(
        ["valgrind", "--tool=callgrind", "--collect-atstart=no", "--toggle-collect=helf_step",
         f"--callgrind-out-file={out}", str(fw / "host")], check=True, capture_output=True, text=True,
    )  # fmt: skip
    totals = next(ln for ln in out.read_text().splitlines() if ln.startswith(("totals:", "summary:")))
    return int(totals.split()[1]) / n_ticks


def _mcu_lines(m: dict[str, object]) -> list[str]:
    if "skipped" in m:
        return ["", f"Cortex-M4F (emulated): skipped, {m['skipped']}."]
    rows = [
        ("`NAME_step` (API)", num(m["step_instructions"], "d")),
        ("`NAME_controller_tick` (the generated core) alone", num(m["controller_tick_instructions"], "d")),
        ("the API: checks, clocks, weight projection, commit", num(m["api_instructions"], "d")),
    ]
    if m.get("host_callgrind_instructions"):
        rows.append((f"`NAME_step` on the host ({m['host']})", num(round(m["host_callgrind_instructions"]), "d")))
    return [
        "",
        f"Cortex-M4F, emulated ({m['target']}), scenario `{m['scenario']}`: instructions per tick, mean of "
        f"1000 recorded-flight ticks (exact counts); stack high-water mark {m['stack_bytes']} bytes; image "
        f"text {m['image_text_bytes']} bytes (the test program, startup, newlib memcpy/memset, float libm, "
        "`--gc-sections`; without the recorded states).",
        "",
        *md_table(["per tick", "instructions"], rows),
    ]


def _resources(d: Path, name: str, functions: list[str], cc: str) -> dict[str, dict[str, int | None]]:
    """Stack bytes (-fstack-usage) and code bytes (nm -S) per generated Function and for NAME_step.

    The exported ``NAME_fn`` forwards to a static ``NAME_fK`` that does the
    work (CasADi's layout); both are counted. ``NAME_step`` also counts the
    ``NAME_controller_tick`` it calls (stack: the sum, the call is nested).
    """
    import re

    src = (d / f"{name}_casadi.c").read_text()
    target = {
        fn: m.group(1)
        for fn in functions
        if (m := re.search(rf"int {name}_{fn}\(const \w*casadi_real\*\* arg[^{{]*\){{\s*return (casadi_f\d+)\(", src))
    }
    su: dict[str, int] = {}
    sizes: dict[str, int] = {}
    for stem in (f"{name}_casadi", name):
        obj = d / f"{stem}.su.o"
        subprocess.run([cc, "-std=c99", "-O2", "-fstack-usage", "-c", f"{stem}.c", "-o", obj.name], cwd=d, check=True,
                       capture_output=True, text=True)  # fmt: skip
        for line in (d / f"{stem}.su.su").read_text().splitlines() if (d / f"{stem}.su.su").exists() else []:
            loc, nbytes, _kind = line.split("\t")
            base = loc.rsplit(":", 1)[-1].split(".")[0]  # gcc clones: NAME_f16.constprop
            su[base] = max(su.get(base, 0), int(nbytes))
        nm = subprocess.run(["nm", "-S", "--defined-only", obj.name], cwd=d, capture_output=True, text=True, check=True)
        for ln in nm.stdout.splitlines():
            parts = ln.split()
            if len(parts) == 4 and parts[2] in "tT":
                base = parts[3].split(".")[0]
                sizes[base] = sizes.get(base, 0) + int(parts[1], 16)
    out: dict[str, dict[str, int | None]] = {}
    for fn in functions:
        sym = f"{name}_{fn}"
        inner = f"{name}_{target[fn][len('casadi_'):]}" if fn in target else None
        # an inner function missing from the .su file was inlined into the wrapper
        stack = [su.get(sym), su.get(inner, 0) if inner else 0]
        out[fn] = {
            "stack_bytes": None if stack[0] is None else int(sum(stack)),  # type: ignore[arg-type]
            "code_bytes": sizes.get(sym, 0) + (sizes.get(inner, 0) if inner else 0),
        }
    tick = out.get("controller_tick", {})
    step_stack = su.get(f"{name}_step")
    tick_stack = tick.get("stack_bytes")
    out["NAME_step (API)"] = {
        "stack_bytes": None if step_stack is None or tick_stack is None else step_stack + tick_stack,
        "code_bytes": sizes.get(f"{name}_step", 0) + int(tick.get("code_bytes") or 0),
    }
    return out


def _resource_table(res: dict[str, object]) -> str:
    """Stack and code bytes per generated Function (and ``NAME_step``) as a Markdown table."""
    rows = [(f"`{name}`", num(r.get("stack_bytes"), "d"), num(r.get("code_bytes"), "d"))
            for name, r in res.get("resources", {}).items()]  # type: ignore[union-attr]  # fmt: skip
    return "\n".join(md_table(["Function", "stack [bytes]", "code [bytes]"], rows))


def _table(res: dict[str, object]) -> str:
    """ns per call of each method (median [min, max] of the runs) and the speed-ups, as a Markdown table."""
    rows = []
    for name, r in res["functions"].items():  # type: ignore[union-attr]
        rows.append((
            f"`{name}`", num(r.get("n_instructions"), "d"),
            mmm_runs(r.get("c_loop_runs_ns"), 1e9, "time"), mmm_runs(r.get("sx_vm_runs_ns"), 1e9, "time"),
            mmm_runs(r.get("python_call_runs_ns"), 1e9, "time"),
            ratio(r.get("sx_vm_ns"), r.get("c_loop_ns")), ratio(r.get("python_call_ns"), r.get("c_loop_ns")),
        ))  # fmt: skip
    header = ["Function", "SX instructions", "generated C, C loop", "SX VM (`map`)", "Python call",
              "C speed-up over the VM", "C speed-up over a Python call"]  # fmt: skip
    return "\n".join(md_table(header, rows))


def markdown_lines(res: dict[str, object]) -> list[str]:
    """The benchmark's section of ``reports/benchmarks.md``: the timing table, then the resources table."""
    lines = [
        f"Scenario `{res.get('scenario', DASH)}`; time per call, median [min, max] of {res.get('repeats', DASH)} runs: "
        "the generated C called in a C loop (`-O2` harness, inputs changed every call), CasADi's SX virtual "
        "machine (one `map(N)` evaluation / N) and one Python-level call. Speed-ups are ratios of the medians, "
        "measured in the same run.",
        "",
        _table(res),
    ]
    if res.get("resources"):
        lines += ["", "Resources a firmware engineer budgets: stack (gcc `-fstack-usage`, `-O2`, this host; the "
                  "exported function plus the static one it forwards to) and code (`nm -S` text size, `-O2` object); "
                  "`NAME_step (API)` includes the `controller_tick` it calls.", "", _resource_table(res)]
    if res.get("mcu"):
        lines += _mcu_lines(res["mcu"])  # type: ignore[arg-type]
    return lines


def cli_text(res: dict[str, object]) -> str:
    """What ``python -m benchmarks.bench_codegen`` prints: the machine line, then :func:`markdown_lines`."""
    return "\n".join([f"machine: {machine_line(res['machine'])}", "", *markdown_lines(res)])  # type: ignore[arg-type]


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry: print the machine, a Markdown table and (``--json``) the raw numbers."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_codegen", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="few calls and runs (smoke test)")
    p.add_argument("--scenario", default="hover")
    p.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    args = p.parse_args(argv)
    kw = dict(n_c=2000, n_map=200, n_py=50, repeats=3) if args.quick else {}
    res = bench_codegen(args.scenario, **kw)
    print(cli_text(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
