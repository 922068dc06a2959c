"""A recorded flight and injected faults, flown bare-metal by the float controller on the emulated Cortex-M4F.

:func:`flight_program` writes the C program (and its data header) that :mod:`benchmarks.mcu` builds:

1. the recorded flight: ``NAME_step`` on every recorded plant state (float32-rounded), printing the
   status and the command of every tick, and the SysTick counts of the steps (instructions, see
   :func:`benchmarks.mcu.run`), and of the generated core ``NAME_controller_tick`` alone on the same
   ticks (what the wrapper's checks cost is the difference);
2. the stack: the region below ``main``'s frame painted, one step, the high-water mark;
3. faults at tick ``k0``: from a snapshot of the state before tick ``k0``, one faulty call (a measurement
   value, a NULL argument, a bad parameter, a backwards ``set_tick``, an uninitialised state), then
   ``n_after`` good ticks of the recording; it prints the faulty call's status, whether the controller
   state and the whole state (clocks included, diagnostics excluded) are unchanged by it, the
   diagnostics' rejected index, how many of the following ticks were not OK, and the final weights.

Floats are printed as their IEEE bits in hex (no printf, no double arithmetic in the image).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["FAULT_KINDS", "Fault", "FaultResult", "FlightOutput", "flight_program", "parse_flight", "write_program"]

#: Kinds of injected faults (the C enum of the program, in this order).
FAULT_KINDS = ("none", "value", "null_state", "null_x", "null_params", "null_u", "param", "tick_back", "uninit")


@dataclass(frozen=True)
class Fault:
    """One injected fault: ``kind`` (:data:`FAULT_KINDS`), the component/parameter ``index`` and ``value``."""

    kind: str
    index: int = 0
    value: float = 0.0
    n_after: int = 1000


@dataclass(frozen=True)
class FaultResult:
    fault: Fault
    status: int
    controller_unchanged: bool  # xc, gamma, u_last, x_acc as before the call
    state_unchanged: bool  # everything but the diagnostics (clocks included)
    rejected_index: int
    not_ok_after: int
    weights: np.ndarray


@dataclass(frozen=True)
class FlightOutput:
    status: np.ndarray  # (N,)
    U: np.ndarray  # (N, 4)
    step_instructions: float  # per NAME_step, mean over the flight
    core_instructions: float  # per NAME_controller_tick alone, mean over the same ticks
    stack_bytes: int
    faults: list[FaultResult]


def _f32_bits(v: float) -> str:
    return f"0x{struct.unpack('<I', struct.pack('<f', v))[0]:08x}u"


def _from_bits(h: str) -> float:
    return struct.unpack("<f", struct.pack("<I", int(h, 16)))[0]


_MAIN = r"""
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include "{name}.h"
#include "{name}_casadi.h"
#include "flight.h"

void mcu_puts(const char* s);
uint32_t mcu_ticks(void);
uint32_t mcu_elapsed(uint32_t start, uint32_t end);
uint32_t mcu_calibrate(uint32_t n);

static char line[2048];
static int pos;
static void put_str(const char* s) {{ while (*s) line[pos++] = *s++; }}
static void put_hex(uint32_t v) {{
  int k;
  line[pos++] = ' ';
  for (k = 28; k >= 0; k -= 4) line[pos++] = "0123456789abcdef"[(v >> k) & 15u];
}}
static void put_f(float f) {{ uint32_t b; memcpy(&b, &f, 4); put_hex(b); }}
static void flush(void) {{ line[pos++] = '\n'; line[pos] = 0; mcu_puts(line); pos = 0; }}

static {name}_state s, snap, before;
static {name}_params p, p0;
static {name}_diag dg;
/* the macros of the header used in float arithmetic: must not pull in any double code */
volatile float sink;

static uint32_t sp_now(void) {{ uint32_t sp; __asm__ volatile("mov %0, sp" : "=r"(sp)); return sp; }}
static void paint(uint32_t lo, uint32_t hi) {{
  volatile uint32_t* w;
  for (w = (uint32_t*)lo; w < (uint32_t*)hi; ++w) *w = 0xA5A5A5A5u;
}}
static uint32_t high_water(uint32_t lo, uint32_t hi) {{
  const volatile uint32_t* w = (const uint32_t*)lo;
  while (w < (const uint32_t*)hi && *w == 0xA5A5A5A5u) ++w;
  return (uint32_t)w;
}}

static int core_tick(const {name}_real* x, const {name}_state* st, {name}_real* u) {{
  static const {name}_casadi_real* arg[{name}_controller_tick_SZ_ARG];
  static {name}_casadi_real* res[{name}_controller_tick_SZ_RES];
  static {name}_casadi_int iw[{name}_controller_tick_SZ_IW + 1];
  static {name}_casadi_real w[{name}_controller_tick_SZ_W + 1];
  static {name}_real t_ref, t_probe, xc[{NAME}_NXC], g[{NAME}_NW], h, sg;
  t_ref = (float)st->ref_tick * {NAME}_DT;
  t_probe = (float)st->probe_tick * {NAME}_DT;
  arg[0] = x; arg[1] = &t_ref; arg[2] = &t_probe; arg[3] = st->xc; arg[4] = st->gamma; arg[5] = p.q;
  res[0] = u; res[1] = xc; res[2] = g; res[3] = &h; res[4] = &sg;
  return {name}_controller_tick(arg, res, iw, w, 0);
}}

int main(void) {{
  {name}_real u[{NAME}_NU], x[{NAME}_NX];
  uint32_t a, b, cyc = 0, cyc_core = 0, sp, lo, used;
  const size_t ctl_lo = offsetof({name}_state, xc), ctl_hi = offsetof({name}_state, since_acc);
  const size_t all_hi = offsetof({name}_state, diag);
  int k, st, f, j, bad;

  sink = {NAME}_DT * {NAME}_ATTITUDE_MARGIN + {NAME}_WEIGHT_BOUND;
  put_str("CAL"); put_hex(mcu_calibrate(1000u)); put_hex(mcu_calibrate(101000u)); flush();
  /* stack: paint below main's frame, one first step (the full parameter check) and one more */
  {name}_init(&s); {name}_params_default(&p);
  sp = sp_now(); lo = sp - 16384u;
  paint(lo, sp - 256u);
  (void){name}_step(&s, XS[0], &p, u);
  (void){name}_step(&s, XS[1], &p, u);
  used = sp - high_water(lo, sp - 256u);
  put_str("STACK"); put_hex(used); flush();

  /* the recorded flight */
  {name}_init(&s); {name}_params_default(&p); p0 = p;
  for (k = 0; k < N_TICKS; ++k) {{
    if (k == K0) snap = s;
    if (k >= 1 && k <= N_CORE) {{
      {name}_real uc[{NAME}_NU];
      a = mcu_ticks(); (void)core_tick(XS[k], &s, uc); b = mcu_ticks();
      cyc_core += mcu_elapsed(a, b);
    }}
    a = mcu_ticks();
    st = {name}_step(&s, XS[k], &p, u);
    b = mcu_ticks();
    if (k >= 1 && k <= N_CORE) cyc += mcu_elapsed(a, b);
    put_str("U"); put_hex((uint32_t)st);
    for (j = 0; j < {NAME}_NU; ++j) put_f(u[j]);
    flush();
  }}
  put_str("CYC"); put_hex(cyc); put_hex(cyc_core); put_hex((uint32_t)N_CORE); flush();

  /* faults at tick K0 */
  for (f = 0; f < N_FAULTS; ++f) {{
    s = snap; p = p0;
    memcpy(x, XS[K0], sizeof x);
    before = s;
    switch (FAULTS[f].kind) {{
      case 1: memcpy(&x[FAULTS[f].index], &FAULTS[f].bits, 4); st = {name}_step(&s, x, &p, u); break;
      case 2: st = {name}_step(0, x, &p, u); break;
      case 3: st = {name}_step(&s, 0, &p, u); break;
      case 4: st = {name}_step(&s, x, 0, u); break;
      case 5: st = {name}_step(&s, x, &p, 0); break;
      case 6: memcpy(&p.q[FAULTS[f].index], &FAULTS[f].bits, 4); st = {name}_step(&s, x, &p, u); break;
      case 7: st = {name}_set_tick(&s, s.tick - 1u, &p); break;
      case 8: s.layout = 0u; st = {name}_step(&s, x, &p, u); s.layout = before.layout; break;
      default: st = {name}_step(&s, x, &p, u); break;
    }}
    put_str("F"); put_hex((uint32_t)f); put_hex((uint32_t)st);
    put_hex(memcmp((const char*)&before + ctl_lo, (const char*)&s + ctl_lo, ctl_hi - ctl_lo) == 0);
    put_hex(memcmp(&before, &s, all_hi) == 0);
    (void){name}_diagnostics(&s, &dg);
    put_hex((uint32_t)dg.rejected_index);
    p = p0;
    bad = 0;
    for (j = 1; j <= FAULTS[f].n_after; ++j) bad += {name}_step(&s, XS[K0 + j], &p, u) != {NAME}_OK;
    put_hex((uint32_t)bad);
    for (j = 0; j < {NAME}_NW; ++j) put_f(s.gamma[j]);
    flush();
  }}
  put_str("END"); flush();
  return 0;
}}
"""


def flight_program(gen, xs: np.ndarray, faults: list[Fault], *, k0: int, n_core: int = 1000) -> tuple[str, str]:
    """(main.c, flight.h) for the float controller ``gen`` flying the recorded states ``xs`` (N, 12)."""
    name = gen.name
    n = len(xs)
    if not all(k0 + f.n_after < n for f in faults) or not 0 < k0 < n:
        raise ValueError("every fault's n_after ticks must lie inside the recording")
    kinds = {k: i for i, k in enumerate(FAULT_KINDS)}
    rows = ",\n".join("  {" + ", ".join(f"{float(np.float32(v))!r}f" for v in row) + "}" for row in xs)
    fl = ",\n".join(f"  {{{kinds[f.kind]}, {f.index}, {_f32_bits(f.value)}, {f.n_after}}}" for f in faults)
    header = (
        f"#define N_TICKS {n}\n#define K0 {k0}\n#define N_CORE {min(n_core, n - 1)}\n#define N_FAULTS {len(faults)}\n"
        f"static const float XS[N_TICKS][12] = {{\n{rows}\n}};\n"
        "typedef struct { int kind; int index; uint32_t bits; int n_after; } fault_t;\n"
        f"static const fault_t FAULTS[N_FAULTS] = {{\n{fl}\n}};\n"
    )
    return _MAIN.format(name=name, NAME=name.upper()), header


def parse_flight(lines: list[str], faults: list[Fault]) -> FlightOutput:
    """The program's output as arrays (raises ValueError if it is incomplete)."""
    if not lines or lines[-1] != "END":
        raise ValueError(f"incomplete output: {lines[-3:]}")
    cal = [int(h, 16) for h in next(ln for ln in lines if ln.startswith("CAL")).split()[1:]]
    per_count = 2 * (101000 - 1000) / (cal[1] - cal[0])  # instructions per SysTick count
    stack = int(next(ln for ln in lines if ln.startswith("STACK")).split()[1], 16)
    cyc = [int(h, 16) for h in next(ln for ln in lines if ln.startswith("CYC")).split()[1:]]
    rows = [ln.split()[1:] for ln in lines if ln.startswith("U ")]
    status = np.array([int(r[0], 16) for r in rows])
    U = np.array([[_from_bits(h) for h in r[1:5]] for r in rows])
    res = []
    for ln, f in zip((ln for ln in lines if ln.startswith("F ")), faults, strict=True):
        h = ln.split()[1:]
        res.append(
            FaultResult(
                fault=f,
                status=int(h[1], 16),
                controller_unchanged=bool(int(h[2], 16)),
                state_unchanged=bool(int(h[3], 16)),
                rejected_index=struct.unpack("<i", struct.pack("<I", int(h[4], 16)))[0],
                not_ok_after=int(h[5], 16),
                weights=np.array([_from_bits(v) for v in h[6:]], dtype=float),
            )
        )
    return FlightOutput(
        status=status,
        U=U,
        step_instructions=cyc[0] * per_count / cyc[2],
        core_instructions=cyc[1] * per_count / cyc[2],
        stack_bytes=stack,
        faults=res,
    )


def write_program(gen, out: Path, xs: np.ndarray, faults: list[Fault], *, k0: int) -> str:
    """Write ``flight.h`` into ``out`` and return ``main.c``'s text (for :func:`benchmarks.mcu.build_image`)."""
    main, header = flight_program(gen, xs, faults, k0=k0)
    out.mkdir(parents=True, exist_ok=True)
    (out / "flight.h").write_text(header)
    return main
