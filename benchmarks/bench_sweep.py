"""Sweep throughput on Dask: samples/s of the helix sweep with 1 and 2 worker processes, side by side.

The same K samples of the helix scenario's Υ (``[sweep]`` defaults, error
estimates on, controllers SOLA/feedforward/LQR) are evaluated on a
``LocalCluster(n_workers=W, threads_per_worker=1, processes=True)`` for each W
in one run. Each cluster's workers first build the OCP (timed apart, as
``build``: once per worker and problem), then the sweep is timed from
submission to the last row (``sweep``); throughput = K / sweep. The build
includes one solve with error estimates, so that the doubled-horizon and
bisected OCPs are built too and the sweep is timed in steady state. The speed-up
2 workers / 1 worker is the ratio of the two throughputs measured in this run.

The 1000-sample estimate extrapolates linearly from the 2-worker throughput
(plus flight, cluster start and build); on a shared machine the workers' CPU
time per sample (psutil) gives a second estimate for a quiet machine,
1000 · CPU-s per sample / workers. ``--samples 1000 --full`` instead runs
``symheli sweep`` end to end and reports the measured wall time.

Run ``python -m benchmarks.bench_sweep [--samples K] [--full]``.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from symheli.io import dumps_json

from .machine import machine, machine_line
from .tables import DASH, md_table, num, seconds, yes_no

__all__ = ["bench_sweep", "main", "markdown_lines"]


def _build(builder, item) -> bool:
    """Build the OCP and, by one solve with error estimates, its doubled-horizon and bisected variants."""
    from reference_ocp.sweep import _problem_for

    problem = _problem_for(builder)
    _, t0, state = item
    problem.solve(np.asarray(state, dtype=float), t0, estimate_error=True, warm_start=False)
    return True


def _cpu() -> float:
    import psutil

    t = psutil.Process().cpu_times()
    return float(t.user + t.system)


def _rss() -> int:
    import psutil

    return int(psutil.Process().memory_info().rss)


def _cluster_run(builder, items, controllers, workers: int, batch_size: int, estimate_error: bool) -> dict:
    from distributed import Client, LocalCluster

    from reference_ocp.sweep import run_batches

    t0 = time.perf_counter()
    cluster = LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=logging.ERROR
    )
    client = Client(cluster)
    try:
        start = time.perf_counter() - t0
        t1 = time.perf_counter()
        addrs = list(client.scheduler_info()["workers"])
        # build the OCP on every worker, in the executor thread the sweep's tasks use (the cache is per thread)
        client.gather([client.submit(_build, builder, items[0], workers=[a], pure=False) for a in addrs])
        build = time.perf_counter() - t1
        cpu0 = client.run(_cpu)
        t2 = time.perf_counter()
        rows = run_batches(builder, items, controllers, client=client, batch_size=batch_size,
                           estimate_error=estimate_error)  # fmt: skip
        sweep = time.perf_counter() - t2
        cpu1 = client.run(_cpu)
        rss = client.run(_rss)
    finally:
        client.close()
        cluster.close()
    ok = sum(1 for r in rows.values() if r["success"])
    return {
        "workers": workers,
        "cluster_start_s": start,
        "build_s": build,
        "sweep_s": sweep,
        "samples": len(items),
        "succeeded": ok,
        "samples_per_s": len(items) / sweep,
        "worker_cpu_s": sum(cpu1[a] - cpu0[a] for a in cpu1 if a in cpu0),
        "cpu_s_per_sample": sum(cpu1[a] - cpu0[a] for a in cpu1 if a in cpu0) / len(items),
        "worker_rss_mb": sorted(v / 1e6 for v in rss.values()),
        "rows": rows,
    }


def bench_sweep(
    samples: int = 48,
    scenario: str = "helix",
    workers: tuple[int, ...] = (1, 2),
    full: bool = False,
    quick: bool = False,
    batch_size: int | None = None,
) -> dict:
    """Throughput of the helicopter sweep with 1 and 2 workers, and the 1000-sample estimate.

    Parameters
    ----------
    samples : int
        Samples per throughput run (the same samples for every worker count).
    scenario : str
        Shipped scenario (default helix; its ``[sweep]`` table, error estimates on).
    workers : tuple of int
        Worker counts compared side by side.
    full : bool
        Also run ``symheli sweep --samples <samples>`` end to end (e.g. 1000) and time it.
    quick : bool
        8 samples on the 4 s ``small`` scenario (a smoke run of the benchmark itself).
    batch_size : int, optional
        Samples per task (default the scenario's). Use K ≥ ~8 batches per worker: with few
        batches the slowest batch (samples that need mesh refinement) sets the wall time.
    """
    from reference_ocp.helicopter import options_from_report
    from reference_ocp.sweep import HelicopterBuilder
    from symheli.cli.sweep import _controllers, helicopter_sweep, sample_upsilon
    from symheli.scenario import SweepSettings, load_scenario
    from symheli.simulation import simulate

    if quick:
        samples, scenario = 8, "small"
    sc = load_scenario(scenario)
    st = sc.sweep
    t0 = time.perf_counter()
    _ = simulate  # the flight runs inside _controllers
    controllers, flight = _controllers(sc, st, progress=False)
    flight_s = time.perf_counter() - t0
    t, _, xa = sample_upsilon(sc, st, samples, sc.seed)
    items = [(k, float(t[k]), xa[k].tolist()) for k in range(samples)]
    builder = HelicopterBuilder(sc.replace(sweep=SweepSettings()), options_from_report(sc.report))
    runs = {}
    for w in workers:
        print(f"[sweep] {samples} samples of {scenario} on {w} worker(s) ...", flush=True)
        runs[w] = _cluster_run(builder, items, controllers, w, batch_size or st.batch_size, st.error_estimates)
    base = runs[workers[0]]
    same = all(r["rows"] == base["rows"] for r in runs.values())
    out: dict = {
        "machine": machine(),
        "scenario": scenario,
        "samples": samples,
        "error_estimates": st.error_estimates,
        "batch_size": batch_size or st.batch_size,
        "flight_s": flight_s,
        "flight": flight,
        "identical_rows_across_worker_counts": same,
        "runs": {str(w): {k: v for k, v in r.items() if k != "rows"} for w, r in runs.items()},
    }
    if len(workers) > 1:
        out["speedup"] = runs[workers[-1]]["samples_per_s"] / base["samples_per_s"]
    last = runs[workers[-1]]
    per = 1.0 / last["samples_per_s"]
    out["estimate_1000_samples_s"] = flight_s + last["cluster_start_s"] + last["build_s"] + 1000 * per
    out["seconds_per_sample_per_worker"] = per * workers[-1]
    # on a machine shared with other jobs the wall times above are inflated; the workers' CPU time per
    # sample is not (much): the estimate for a quiet machine with `workers[-1]` free cores
    cpu = last["cpu_s_per_sample"]
    out["estimate_1000_samples_quiet_s"] = 1000 * cpu / workers[-1]
    if full:
        with tempfile.TemporaryDirectory() as tmp:
            t1 = time.perf_counter()
            s = helicopter_sweep(sc, Path(tmp) / "sweep", samples=samples, workers=workers[-1], quiet=True)
            out["full_run"] = {"samples": samples, "workers": workers[-1], "wall_s": time.perf_counter() - t1,
                               "succeeded": s["counts"]["succeeded"]}  # fmt: skip
    return out


def _rss_cell(mb: object) -> str:
    """Worker RSS in MB: one figure, or "min–max" over the workers."""
    xs = [v for v in (mb if isinstance(mb, list) else [mb]) if num(v) != DASH]
    if not xs:
        return DASH
    return f"{num(min(xs), '.0f')} MB" if len(xs) == 1 else f"{num(min(xs), '.0f')}–{num(max(xs), '.0f')} MB"


def markdown_lines(res: dict) -> list[str]:
    """The benchmark's section of ``reports/benchmarks.md``: one row per worker count, then the estimates."""
    fl = res.get("flight") or {}
    lines = [
        f"Scenario `{res.get('scenario', DASH)}`: the same {num(res.get('samples'), 'd')} samples of Υ on a Dask "
        f"`LocalCluster` of W worker processes (1 thread each), batches of {num(res.get('batch_size'), 'd')}, "
        f"error estimates {'on' if res.get('error_estimates') else 'off'}; one run per worker count, side by side. "
        "Build = the OCP and its error-estimate problems built on every worker (once per worker); sweep = "
        "submission to the last row; CPU = the workers' user + system time during the sweep (psutil); "
        "RSS = resident memory per worker after the sweep.",
        "",
    ]
    body = []
    for w, r in (res.get("runs") or {}).items():
        body.append((num(r.get("workers", w), "d"), seconds(r.get("cluster_start_s")), seconds(r.get("build_s")),
                     seconds(r.get("sweep_s")), num(r.get("samples"), "d"), num(r.get("succeeded"), "d"),
                     num(r.get("samples_per_s")), seconds(r.get("worker_cpu_s")), seconds(r.get("cpu_s_per_sample")),
                     _rss_cell(r.get("worker_rss_mb"))))  # fmt: skip
    lines += md_table(["workers", "cluster start", "build", "sweep wall", "samples", "succeeded", "samples / s",
                       "worker CPU", "CPU / sample", "RSS per worker"], body)  # fmt: skip
    ws = sorted((res.get("runs") or {}), key=int)
    lines += [""]
    if len(ws) > 1:
        lines.append(f"- **Speed-up** {ws[-1]} workers / {ws[0]} worker (throughput ratio, same run): "
                     f"{num(res.get('speedup'))}×; rows identical across worker counts: "
                     f"{yes_no(res.get('identical_rows_across_worker_counts'))}.")
    lines += [
        f"- The flight that learns the SOLA controller's weights Γ̂ (before the sweep): {seconds(res.get('flight_s'))} "
        f"(status {fl.get('status', DASH)}, ‖Γ̂‖ = {num(fl.get('final_weights_norm'))}).",
        f"- **1000 samples, estimated** from the {ws[-1] if ws else DASH}-worker throughput (+ flight, cluster start "
        f"and build): {seconds(res.get('estimate_1000_samples_s'))} "
        f"({seconds(res.get('seconds_per_sample_per_worker'))} per sample per worker); from the workers' CPU time per "
        f"sample (what a quiet machine with {ws[-1] if ws else DASH} free cores would take): "
        f"{seconds(res.get('estimate_1000_samples_quiet_s'))}. An extrapolation, not a measured run.",
    ]
    fr = res.get("full_run")
    if isinstance(fr, dict):
        lines.append(f"- **Measured end to end** (`symheli sweep --samples {num(fr.get('samples'), 'd')}`, "
                     f"{num(fr.get('workers'), 'd')} workers): {seconds(fr.get('wall_s'))}, "
                     f"{num(fr.get('succeeded'), 'd')} succeeded.")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=48)
    p.add_argument("--scenario", default="helix")
    p.add_argument("--full", action="store_true", help="also time `symheli sweep --samples K` end to end")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--out", default=None, help="write the JSON result here")
    a = p.parse_args(argv)
    res = bench_sweep(samples=a.samples, scenario=a.scenario, full=a.full, quick=a.quick, batch_size=a.batch_size)
    if a.out:
        Path(a.out).write_text(dumps_json(res, indent=2) + "\n")
    print(f"machine: {machine_line(res['machine'])}\n")
    print("\n".join(markdown_lines(res)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
