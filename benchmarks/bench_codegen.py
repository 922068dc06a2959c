"""Benchmark of the generated C: ns per call of ``closed_loop_rhs`` and ``controller_step``.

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

from .machine import machine

__all__ = ["bench_codegen", "machine", "main"]

_HARNESS = r"""
#include <stdio.h>
#include <time.h>
#include "symheli_heli.h"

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
      printf("closed_loop_rhs %.6g\n", bench(closed_loop_rhs, closed_loop_rhs_n_in, closed_loop_rhs_n_out, n));
    else
      printf("controller_step %.6g\n", bench(controller_step, controller_step_n_in, controller_step_n_out, n));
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
    return {"machine": machine(), "scenario": loop.scenario.name, "repeats": repeats, "functions": out}


def _table(res: dict[str, object]) -> str:
    rows = [
        "| Function | n_instructions | generated C, C loop [ns] | SX VM, map [ns] | Python call [ns] |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, r in res["functions"].items():  # type: ignore[union-attr]
        rows.append(
            f"| `{name}` | {r['n_instructions']} | {r['c_loop_ns']:.0f} | {r['sx_vm_ns']:.0f} | "
            f"{r['python_call_ns']:.0f} |"
        )
    return "\n".join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry: print the machine, a Markdown table and (``--json``) the raw numbers."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_codegen", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="few calls and runs (smoke test)")
    p.add_argument("--scenario", default="hover")
    p.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    args = p.parse_args(argv)
    kw = dict(n_c=2000, n_map=200, n_py=50, repeats=3) if args.quick else {}
    res = bench_codegen(args.scenario, **kw)
    m = res["machine"]
    print(f"machine: {m['cpu']}, {m['cores']} cores, {m['compiler']}, CasADi {m['casadi']}, Python {m['python']}")
    print(f"scenario: {res['scenario']}; medians of {res['repeats']} runs")
    print(_table(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
