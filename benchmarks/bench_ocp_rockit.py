"""The helicopter reference OCP solved by symheli's collocation and by rockit, side by side.

Problem: cost (11) on the closed loop of the ``helix`` scenario (14 states
xa = (x, ζ, ζ̇), 4 inputs u_e, time-varying), horizon T = 20 s, N = 100 uniform
intervals (``grading=1`` on ours), Radau IIA degree 3, IPOPT tol 1e-10, from
the scenario's initial state. Both transcriptions get the *same* CasADi
Functions F = ``tracking_rhs`` and L = ``tracking_cost``, IPOPT with MUMPS and
the same IPOPT options (:data:`DEFAULT_HELICOPTER_OPTIONS`); rockit with
``expand=True`` (the whole NLP in SX, CasADi's derivatives).

A warm re-solve of ours is taken by the default Newton–Riccati solver
(``warm_solver="newton"``, :mod:`reference_ocp.newton_kkt`); ``ours`` also times
the same warm re-solve by IPOPT (``warm_ipopt_solve_s``), side by side.

Ours, three ways (``expand``): ``ours`` the default ``"compiled"`` (IPOPT's
callbacks assembled from the interval's derivatives compiled to C, cached on
disk; each build starts with an empty in-process table, as a new process
would, so "build" is the build with a warm *disk* cache; the first build with
an empty cache is ``ours_cold_cache``); ``ours_nlp`` the whole mapped NLP
expanded to SX (the previous default); ``ours_interval`` only the interval
expanded. ``ours`` also times a *report sample*: on the scenario's own
transcription (the default graded mesh), a warm solve with the error
estimates (and the refinement to the ``[report]`` tolerance they drive),
against the same warm solve without them and against a plain warm solve of
the problem the sample reports (the bisected mesh of the mesh the adaptation
settled on, which later samples start from: ``ToleranceOptions.reuse_mesh``).

Control parametrisation. Ours has one control value per collocation point
(u is a degree-2 polynomial on each interval); rockit's DirectCollocation
holds u constant over each control interval. Two rockit problems are solved:

``rockit_matched``
    the same discretisation as ours: rockit's control is the 4×3 matrix of
    values at the 3 Radau points of the interval and the dynamics see
    u(t) = Σ_j U_j ℓ_j(τ(t)) (Lagrange interpolation in the interval's local
    time τ, so u = U_j exactly at collocation point j). The NLPs are then the
    same (same unknowns, same collocation equations, same quadrature
    weights), and the optima must agree to 1e-6 relative (measured ~1e-12).
``rockit_native``
    rockit's default piecewise-constant u: a smaller feasible set, so its
    optimum is ≥ ours; the difference is reported, not compared to 1e-6.

Timings: *cold* = build (Function → NLP → IPOPT solver) + first solve from
x ≡ x0, u ≡ 0 (rockit: x ≡ x0 as initial guess); *warm* = re-solve from a
nearby state (position +1 cm) starting at the previous solution, primal and
dual (rockit: ``opti.set_initial`` of x, lam_g). Both warm figures are the
wall time of the solver call (rockit: IPOPT's ``t_wall_total``).

Run ``python -m benchmarks.bench_ocp_rockit`` (``--quick``: N = 10, 1 repeat).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from collections.abc import Sequence

import casadi as ca
import numpy as np

from reference_ocp import interval_nlp
from reference_ocp.helicopter import DEFAULT_HELICOPTER_OPTIONS, HelicopterOCP
from reference_ocp.scheme import CollocationScheme
from symheli.closed_loop import ClosedLoop
from symheli.scenario import load_scenario

from .machine import machine

__all__ = ["bench_ocp_rockit", "main"]

_TOL = 1e-10
_NEARBY = np.r_[0.01, np.zeros(13)]  # 1 cm in x
_WARM = 7  # consecutive warm re-solves per run (the median is the run's figure; both codes alike)
_SAMPLES = 3  # report samples with estimates per run (each against a plain warm solve in between)


def _stat(v: Sequence[float]) -> dict[str, float]:
    return {"median": float(statistics.median(v)), "min": float(min(v)), "max": float(max(v)), "n": len(v)}


def _warm_chain(ocp: HelicopterOCP, xa0: np.ndarray) -> tuple:
    """_WARM consecutive warm re-solves, each 1 cm from the previous: (the first result, median solve time)."""
    times, first = [], None
    for k in range(_WARM):
        r = ocp.solve(xa0 + _NEARBY if k % 2 == 0 else xa0, 0.0, warm_start=True)
        times.append(r.solve_time)
        first = r if first is None else first
    return first, statistics.median(times)


def _ours(cl: ClosedLoop, xa0: np.ndarray, N: int, degree: int, horizon: float, expand: str = "compiled",
          *, sample: bool = False) -> dict:
    opts = DEFAULT_HELICOPTER_OPTIONS.replace(
        degree=degree, intervals=N, horizon=horizon, grading=1.0, tol=_TOL, expand=expand
    )
    interval_nlp.clear_loaded_pieces()  # as in a new process: the compiled pieces come from the disk cache
    t0 = time.perf_counter()
    ocp = HelicopterOCP(closed_loop=cl, options=opts)
    build = time.perf_counter() - t0
    # the same initial guess as rockit's: x ≡ x0, u ≡ 0
    const = (lambda tt: np.tile(xa0[:, None], (1, np.atleast_1d(tt).size)),
             lambda tt: np.zeros((4, np.atleast_1d(tt).size)))  # fmt: skip
    cold = ocp.solve(xa0, 0.0, warm_start=False, guess=const)
    # symheli's default cold start: the feedforward-only rollout as the guess (its time included)
    t1 = time.perf_counter()
    cold_ff = ocp.solve(xa0, 0.0, warm_start=False)
    cold_ff_wall = time.perf_counter() - t1
    warm, warm_s = _warm_chain(ocp, xa0)
    warm_ipopt = None
    if sample:
        # the same warm re-solves by IPOPT (warm_solver="ipopt"): the lever the default Newton–Riccati
        # re-solve replaces, side by side in the same run
        ocp_i = HelicopterOCP(closed_loop=cl, options=opts.replace(warm_solver="ipopt"))
        ocp_i.solve(xa0, 0.0, warm_start=False)
        warm_ipopt, warm_ipopt_s = _warm_chain(ocp_i, xa0)
    out = {
        "build_s": build,
        "cold_solve_s": cold.solve_time,
        "cold_total_s": build + cold.solve_time,
        "cold_iterations": cold.iterations,
        "cold_feedforward_guess_s": cold_ff_wall,
        "cold_feedforward_guess_total_s": build + cold_ff_wall,
        "cold_feedforward_guess_iterations": cold_ff.iterations,
        "warm_solve_s": warm_s,
        "warm_iterations": warm.iterations,
        "warm_status": warm.status,
        "value": cold.value,
        "value_feedforward_guess": cold_ff.value,
        "value_nearby": warm.value,
        "success": bool(cold.success and warm.success),
        "variables": ocp.ocp.variables,
    }
    if warm_ipopt is not None:
        out["warm_ipopt_solve_s"] = warm_ipopt_s
        out["warm_ipopt_iterations"] = warm_ipopt.iterations
        out["warm_ipopt_value_difference"] = abs(warm_ipopt.value - warm.value) / abs(warm.value)
        out["success"] = bool(out["success"] and warm_ipopt.success)
    if sample:
        # a report sample, as `symheli report` solves one: the scenario's own transcription (the
        # default graded mesh), warm from the previous sample, with the error estimates (and the
        # refinement to the scenario's [report] tolerance they drive); against the same solve
        # without estimates, and against a plain warm solve of the problem the sample reports (the
        # bisected mesh of the mesh the adaptation settled on). The first such call also builds the
        # auxiliary problems and refines; later samples start on the mesh it settled on
        # (ToleranceOptions.reuse_mesh). Medians of _SAMPLES interleaved samples, 1 cm apart.
        rep = HelicopterOCP(closed_loop=cl)
        rep.solve(xa0, 0.0)
        t1 = time.perf_counter()
        first = rep.solve(xa0 + _NEARBY, 0.0, estimate_error=True)
        out["sample_first_s"] = time.perf_counter() - t1
        # three chains, each step 1 cm from the previous of its own kind: plain warm solves of the
        # scenario's mesh, samples with estimates (each given the previous sample, as the report
        # does), and plain warm solves of the reported problem from the sample's own solution on it
        plain, with_est, reported, prev = [], [], [], first
        for k in range(2, 2 + _SAMPLES):
            t1 = time.perf_counter()
            rep.solve(xa0 + k * _NEARBY, 0.0)
            plain.append(time.perf_counter() - t1)
            t1 = time.perf_counter()
            est = rep.solve(xa0 + k * _NEARBY, 0.0, estimate_error=True, guess=prev)
            with_est.append(time.perf_counter() - t1)
            fine_ocp = est["_owner"]  # the reported problem
            t1 = time.perf_counter()
            fine_ocp.solve(xa0 + (k + 1) * _NEARBY, 0.0, warm_start=True)
            reported.append(time.perf_counter() - t1)
            prev = est
        out["sample_plain_s"] = statistics.median(plain)
        out["sample_with_estimates_s"] = statistics.median(with_est)
        out["sample_reported_plain_s"] = statistics.median(reported)
        out["sample_ratio"] = out["sample_with_estimates_s"] / out["sample_plain_s"]
        out["sample_ratio_reported"] = out["sample_with_estimates_s"] / out["sample_reported_plain_s"]
        out["sample_intervals"] = int(est["intervals"])
        out["sample_scenario_intervals"] = int(rep.ocp.intervals)
        steps = est["refinements"]  # IPOPT solves: the first, per step the bisected (+ the tail unless the
        # tail model certified it), and one per refinement
        out["sample_solves"] = 1 + sum(1 + (st["horizon_estimate"] != "tail model") for st in steps) + len(steps) - 1
        for key in ("mesh_error", "horizon_error"):
            e = est.get(key)
            v = getattr(e, "value", e)
            out[f"sample_{key}"] = float(v) if isinstance(v, (int, float)) else float("nan")
        out["success"] = bool(out["success"] and first.success and est.success)
    return out


def _cold_cache_build(cl: ClosedLoop, N: int, degree: int, horizon: float) -> dict:
    """First build with an empty compile cache (a fresh machine): generate + compile the pieces."""
    opts = DEFAULT_HELICOPTER_OPTIONS.replace(degree=degree, intervals=N, horizon=horizon, grading=1.0, tol=_TOL)
    old = os.environ.get("SYMHELI_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["SYMHELI_CACHE"] = tmp
        interval_nlp.clear_loaded_pieces()
        try:
            t0 = time.perf_counter()
            ocp = HelicopterOCP(closed_loop=cl, options=opts)
            build = time.perf_counter() - t0
            compiled = bool(ocp.ocp.pieces is not None and ocp.ocp.pieces.compiled)
        finally:
            if old is None:
                os.environ.pop("SYMHELI_CACHE", None)
            else:
                os.environ["SYMHELI_CACHE"] = old
            interval_nlp.clear_loaded_pieces()
    return {"build_cold_cache_s": build, "compiled": compiled, "flags": " ".join(interval_nlp.COMPILE_FLAGS)}


def _rockit(cl: ClosedLoop, xa0: np.ndarray, N: int, degree: int, horizon: float, matched: bool) -> dict:
    from rockit import DirectCollocation, Ocp

    F, L = cl.functions["tracking_rhs"], cl.functions["tracking_cost"]
    t_start = time.perf_counter()
    ocp = Ocp(t0=0.0, T=horizon)
    x = ocp.state(14)
    p0 = ocp.parameter(14)
    t = ocp.t
    if matched:
        tau = CollocationScheme("radau", degree).nodes
        U = ocp.control(4 * degree)
        h = horizon / N
        off = 0.5 * (tau.min() + tau.max())  # every Radau point has |τ_j − off| < 1/2
        k = ca.floor(t / h - off + 0.5)  # interval index of a collocation time (numeric at every root)
        s = t / h - k  # local time τ ∈ (0, 1]
        u = 0
        for j in range(degree):
            lj = 1
            for i in range(degree):
                if i != j:
                    lj = lj * (s - tau[i]) / (tau[j] - tau[i])
            u = u + lj * U[4 * j : 4 * j + 4]
    else:
        u = U = ocp.control(4)
    ocp.set_der(x, F(x, u, t))
    ocp.add_objective(ocp.integral(L(x, u, t)))
    ocp.subject_to(ocp.at_t0(x) == p0)
    ocp.set_value(p0, xa0)
    ocp.set_initial(x, ca.DM(xa0))
    ocp.solver(
        "ipopt",
        {"expand": True, "print_time": False, "record_time": True,
         "ipopt": {"tol": _TOL, "print_level": 0, "sb": "yes", **dict(DEFAULT_HELICOPTER_OPTIONS.ipopt)}},
    )
    ocp.method(DirectCollocation(N=N, degree=degree, scheme="radau"))
    sol = ocp.solve()
    cold_total = time.perf_counter() - t_start
    st = sol.stats
    cold_ipopt = float(st.get("t_wall_total", float("nan")))
    value = float(sol.value(ocp.objective))
    opti = ocp._method.opti
    # _WARM consecutive warm re-solves, each 1 cm from the previous (x0 + δ, x0, x0 + δ, …), each
    # started from the previous primal-dual solution; the median is the figure
    warm_ipopt, warm_wall, prev = [], [], sol
    for k in range(_WARM):
        ocp.set_value(p0, xa0 + _NEARBY if k % 2 == 0 else xa0)
        opti.set_initial(opti.x, prev.value(opti.x))
        opti.set_initial(opti.lam_g, prev.value(opti.lam_g))
        t1 = time.perf_counter()
        prev = ocp.solve()
        warm_wall.append(time.perf_counter() - t1)
        warm_ipopt.append(float(prev.stats.get("t_wall_total", float("nan"))))
        if k == 0:
            sol2 = prev
    warm_total = statistics.median(warm_wall)
    st2 = sol2.stats
    return {
        "build_s": cold_total - cold_ipopt,
        "cold_solve_s": cold_ipopt,
        "cold_total_s": cold_total,
        "cold_iterations": int(st["iter_count"]),
        "warm_solve_s": statistics.median(warm_ipopt),
        "warm_total_s": warm_total,
        "warm_iterations": int(st2["iter_count"]),
        "value": value,
        "value_nearby": float(sol2.value(ocp.objective)),
        "success": bool(st["success"] and st2["success"]),
        "status": str(st2["return_status"]),
    }


def bench_ocp_rockit(
    intervals: int = 100, degree: int = 3, horizon: float = 20.0, repeats: int = 3, scenario: str = "helix"
) -> dict:
    """Solve the helicopter OCP with ours and rockit ``repeats`` times; medians and ratios.

    Returns
    -------
    dict
        ``{"machine", "problem", "ours", "rockit_matched", "rockit_native",
        "comparison"}``; each solver entry has ``runs`` (list of per-run dicts)
        and ``stats`` (median/min/max of every timing). A missing or failing
        rockit is recorded as ``{"unavailable": reason}``.
    """
    cl = ClosedLoop(load_scenario(scenario))
    xa0 = cl.initial_state()[:14]
    out: dict = {
        "machine": machine(),
        "problem": (
            f"helicopter closed loop ({scenario}), 14 states, 4 inputs, T={horizon:g} s, "
            f"N={intervals} uniform intervals, Radau degree {degree}, IPOPT tol {_TOL:g}"
        ),
        "intervals": intervals, "degree": degree, "horizon": horizon, "repeats": repeats,
    }
    try:
        import rockit  # noqa: F401
        rockit_ok = ""
    except ImportError as exc:
        rockit_ok = f"rockit not installed ({exc}); pip install rockit-meco"
    # ours: the default (compiled interval pieces); ours_nlp / ours_interval: the other expansion
    # modes, kept as the record of those levers (one run each: the fully expanded build is slow)
    solvers = {"ours": "compiled", "ours_nlp": "nlp", "ours_interval": "interval",
               "rockit_matched": True, "rockit_native": False}
    out["ours_cold_cache"] = _cold_cache_build(cl, intervals, degree, horizon)
    for name, how in solvers.items():
        if name.startswith("rockit") and rockit_ok:
            out[name] = {"unavailable": rockit_ok}
            continue
        runs = []
        n_runs = repeats if name in ("ours", "rockit_matched") else 1
        try:
            for _ in range(n_runs):
                if name.startswith("ours"):
                    runs.append(_ours(cl, xa0, intervals, degree, horizon, expand=how, sample=name == "ours"))
                else:
                    runs.append(_rockit(cl, xa0, intervals, degree, horizon, how))
        except Exception as exc:  # rockit failure is data, not a crash of the runner
            out[name] = {"unavailable": f"{type(exc).__name__}: {exc}"}
            continue
        keys = [k for k, v in runs[0].items() if k.endswith("_s") or k.startswith("sample_ratio")]
        out[name] = {"runs": runs, "stats": {k: _stat([r[k] for r in runs]) for k in keys},
                     "value": runs[0]["value"], "success": all(r["success"] for r in runs)}
    cmp: dict = {}
    o = out["ours"]
    for name in ("rockit_matched", "rockit_native"):
        r = out.get(name, {})
        if "runs" not in r or "runs" not in o:
            continue
        rel = abs(r["value"] - o["value"]) / abs(o["value"])
        rel_ff = abs(r["value"] - o["runs"][0]["value_feedforward_guess"]) / abs(o["value"])
        c = {"value_ours": o["value"], "value_rockit": r["value"], "relative_difference": rel,
             "relative_difference_default_guess": rel_ff}
        n = min(len(r["runs"]), len(o["runs"]))
        for key in ("cold_total_s", "build_s", "cold_solve_s", "warm_solve_s"):
            ratios = [r["runs"][i][key] / o["runs"][i][key] for i in range(n)]  # same-run ratios
            c[f"{key[:-2]}_ratio_rockit_over_ours"] = _stat(ratios)
        ratios = [r["runs"][i]["cold_total_s"] / o["runs"][i]["cold_feedforward_guess_total_s"] for i in range(n)]
        c["cold_total_ratio_rockit_over_ours_default_guess"] = _stat(ratios)
        cmp[name] = c
    if "rockit_matched" in cmp:
        cmp["rockit_matched"]["agree_1e-6"] = cmp["rockit_matched"]["relative_difference"] < 1e-6
        cmp["rockit_matched"]["agree_1e-9"] = bool(
            max(cmp["rockit_matched"]["relative_difference"],
                cmp["rockit_matched"]["relative_difference_default_guess"]) < 1e-9)
    out["comparison"] = cmp
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point: print the comparison (and optionally write JSON)."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_ocp_rockit", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N=10, 1 repeat (smoke test)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", help="write the results to this file")
    args = ap.parse_args(argv)
    r = bench_ocp_rockit(intervals=10, repeats=1) if args.quick else bench_ocp_rockit(repeats=args.repeats)
    print(r["problem"])
    print(f"ours, first build with an empty compile cache: {r['ours_cold_cache']['build_cold_cache_s']:.2f} s")
    for name in ("ours", "ours_nlp", "ours_interval", "rockit_matched", "rockit_native"):
        e = r[name]
        if "unavailable" in e:
            print(f"{name:<15} unavailable: {e['unavailable']}")
            continue
        s = e["stats"]
        print(
            f"{name:<15} value {e['value']:.12g}  build {s['build_s']['median']:.3f} s  "
            f"cold solve {s['cold_solve_s']['median']:.3f} s ({e['runs'][0]['cold_iterations']} it)  "
            f"cold total {s['cold_total_s']['median']:.3f} s  warm {s['warm_solve_s']['median'] * 1e3:.1f} ms "
            f"({e['runs'][0]['warm_iterations']} it)"
            + (f"; IPOPT warm {s['warm_ipopt_solve_s']['median'] * 1e3:.1f} ms" if "warm_ipopt_solve_s" in s else "")
        )
    for name, c in r["comparison"].items():
        print(f"{name}: relative value difference {c['relative_difference']:.3g}; "
              f"cold total rockit/ours {c['cold_total_ratio_rockit_over_ours']['median']:.2f}x, "
              f"warm rockit/ours {c['warm_solve_ratio_rockit_over_ours']['median']:.2f}x")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(r, fh, indent=2, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
