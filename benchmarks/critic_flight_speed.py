"""Flight speed of the cubic augmented critics, side by side: repeated ``simulate()`` of helix_augmented and
hover_augmented (medians of 5 after a warm-up, one process), the learning loop alone, and the post-run
diagnostics against the former padded whole chunks.

Usage::

    python -m benchmarks.critic_flight_speed

Prints one line per scenario and the machine (other jobs on the machine change the numbers: the load
average is printed).
"""

from __future__ import annotations

import os
import time

import numpy as np

from symheli.closed_loop import closed_loop_for
from symheli.integrators import map_over_trajectory
from symheli.scenario import load_scenario
from symheli.simulation import simulate

from .machine import machine_line

NAMES = ("helix_augmented", "hover_augmented")


def measure(repeats: int = 5) -> dict:
    """Median wall times [s] per scenario: whole ``simulate()``, the loop, the diagnostics (and padded)."""
    scs = {n: load_scenario(n) for n in NAMES}
    for sc in scs.values():
        simulate(sc)  # warm-up: closed loop built, compiled loops loaded
    keys = ("simulate", "loop", "diagnostics", "diagnostics_padded")
    w: dict = {n: {k: [] for k in keys} for n in NAMES}
    for _ in range(repeats):
        for n, sc in scs.items():
            t = time.perf_counter()
            sim = simulate(sc)
            w[n]["simulate"].append(time.perf_counter() - t)
            w[n]["loop"].append(sim.wall_time)
            f = closed_loop_for(sc).functions["closed_loop_outputs"]
            N = len(sim.t)
            s = np.hstack([sim.x, sim.xc, sim.weights, sim.cost[:, None]])
            t = time.perf_counter()
            map_over_trajectory(f, [s, sim.t, np.zeros((N, 18))])
            w[n]["diagnostics"].append(time.perf_counter() - t)
            M = -(-N // 5000) * 5000  # the former form: whole chunks of 5 000, the last one padded
            pad = M - N
            t = time.perf_counter()
            map_over_trajectory(f, [np.vstack([s, np.repeat(s[-1:], pad, 0)]),
                                    np.concatenate([sim.t, np.repeat(sim.t[-1], pad)]), np.zeros((M, 18))])
            w[n]["diagnostics_padded"].append(time.perf_counter() - t)
    return {n: {k: float(np.median(v)) for k, v in d.items()} | {"duration": scs[n].duration} for n, d in w.items()}


def main() -> int:
    res = measure()
    print(f"{machine_line()}; load average {os.getloadavg()[0]:.1f}")
    for n, r in res.items():
        print(f"{n}: simulate() {r['simulate'] * 1e3:.0f} ms (RTF {r['duration'] / r['simulate']:.0f}), learning loop "
              f"{r['loop'] * 1e3:.0f} ms (RTF {r['duration'] / r['loop']:.0f}), "
              f"diagnostics {r['diagnostics'] * 1e3:.0f} ms "
              f"(padded whole chunks {r['diagnostics_padded'] * 1e3:.0f} ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
