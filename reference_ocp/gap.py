"""The optimality gap of the learned SOLA controller (ε_u of Theorem 3).

:func:`compute_gap` flies a scenario with the critic learning online, picks K
sample times, and at each solves the reference problem (11) on the closed loop
from the recorded state (warm-started from the previous sample). It compares:

* ε_u(t_k) = ‖u_e*(t_k) − û_e(t_k)‖ (per channel and 2-norm), with û_e the
  critic's control (22) at the recorded weights Γ̂(t_k) and true state;
* the value gap |W*(t_k) − Ŵ(e(t_k))|, Ŵ = Γ̂ᵀΦ(e) (21);
* closed-loop costs over the same horizon from the same state, noise-free:
  the learned controller with Γ̂(t_k) frozen, feedforward only (û_e ≡ 0) and
  an LQR designed on the linearisation of the same closed loop; each as a
  ratio to W*;
* the HJB residual Ĥ (23) along the run, and the online cost J_SOLA from t = 0.

Everything returned is plain data (JSON-serialisable, no timings): the same
scenario and seed give identical numbers. Timings are returned separately.
A sample whose reference solve fails is recorded with its status and kept
out of the statistics.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from symheli.scenario import Scenario, load_scenario
from symheli.simulation import SimulationResult, simulate

from .helicopter import HelicopterOCP, isolated_error_system_check, options_from_report

__all__ = ["SCHEMA_VERSION", "GapResult", "compute_gap", "summary_statistics"]

SCHEMA_VERSION = "1.0"
CHANNELS = ("thrust", "w1", "w2", "w3")


@dataclass
class GapResult:
    """Outcome of :func:`compute_gap`.

    Attributes
    ----------
    data : dict
        Every number of the report (schema :data:`SCHEMA_VERSION`), JSON-ready.
    timings : dict
        Wall times [s] (kept out of ``data`` so that ``data`` is reproducible).
    simulation : SimulationResult
        The online-learning flight.
    ocp_trajectories : list
        Per sample: dict with t, e(t), u_e*(t) of the reference solution (or None).
    """

    data: dict
    timings: dict
    simulation: SimulationResult
    ocp_trajectories: list = field(default_factory=list)


def summary_statistics(values: np.ndarray) -> dict[str, float]:
    """sup, RMS, mean and the 50/90/95th percentiles of non-negative samples (NaN-free)."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"count": 0, "sup": None, "rms": None, "mean": None, "p50": None, "p90": None, "p95": None}
    return {
        "count": int(a.size),
        "sup": float(np.max(a)),
        "rms": float(np.sqrt(np.mean(a**2))),
        "mean": float(np.mean(a)),
        "p50": float(np.percentile(a, 50)),
        "p90": float(np.percentile(a, 90)),
        "p95": float(np.percentile(a, 95)),
    }


def _f(x: float) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def compute_gap(
    scenario: Scenario | str | None = None,
    *,
    samples: int | None = None,
    seed: int | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> GapResult:
    """Measure the optimality gap of the learned controller along a scenario.

    Parameters
    ----------
    scenario : Scenario, str or None
        Default: the embedded helix scenario.
    samples : int, optional
        Override ``scenario.report.samples`` (K ≥ 1).
    seed : int, optional
        Override ``scenario.seed`` (noise and disturbance generator).
    progress : callable, optional
        ``progress(k, K, message)`` after each sample (for a progress bar).

    Returns
    -------
    GapResult
    """
    import dataclasses

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if samples is not None:
        sc = sc.replace(report=dataclasses.replace(sc.report, samples=samples))
    if seed is not None:
        sc = sc.replace(seed=seed)
    rs = sc.report
    timings: dict[str, float] = {}

    t_start = time.perf_counter()
    sim = simulate(sc)
    timings["flight"] = time.perf_counter() - t_start

    t_b = time.perf_counter()
    ocp = HelicopterOCP(sc, options_from_report(rs))
    timings["ocp_build"] = time.perf_counter() - t_b
    cl = ocp.closed_loop
    pbh = isolated_error_system_check(cl)

    K = rs.samples
    n_avail = len(sim.t) - 1
    idx = [min(n_avail, round(k * sc.n_steps / K)) for k in range(K)]
    rows = []
    trajectories = []
    previous = None
    solve_times = []
    for k, i in enumerate(idx):
        tk = float(sim.t[i])
        xa = np.concatenate([sim.x[i], sim.xc[i]])
        Gk = sim.weights[i]
        row: dict = {"k": k, "t": tk, "state": xa.tolist()}
        sola = ocp.rollout(xa, tk, policy="sola", weights=Gk)
        e_k = sola.e[0]
        u_hat = sola.u0
        # Ŵ (21) on the critic's own state (e, or z when augmented) and û_e at zero error with the
        # same weights: nonzero when ∇Φ(0) ≠ 0 (the paper basis)
        cd = cl.critic_diagnostics(xa, tk, Gk)
        W_hat, bias = cd["W_hat"], cd["u_hat_zero_error"]
        ff = ocp.rollout(xa, tk, policy="zero")
        K_lqr, _ = ocp.lqr_gain(tk)
        lqr = ocp.rollout(xa, tk, policy="linear", gain=K_lqr)
        row.update(
            e=e_k.tolist(),
            u_hat=u_hat.tolist(),
            W_hat=W_hat,
            u_hat_zero_error=bias.tolist(),
            u_hat_bias_norm=float(np.linalg.norm(bias)),
            J_sola_frozen=sola.value,
            J_feedforward=ff.value,
            J_lqr=lqr.value,
            u_lqr=lqr.u0.tolist(),
        )
        t_s = time.perf_counter()
        try:
            est = rs.error_samples == "all" or (rs.error_samples == "first" and k == 0)
            res = ocp.solve(xa, tk, guess=previous if previous is not None else None, estimate_error=est)
            ok, status, message = bool(res.success), str(res.status), str(res.message)
        except (ValueError, RuntimeError) as exc:  # refused state or a solver crash: a failed sample
            res, ok, status, message = None, False, "error", f"{type(exc).__name__}: {exc}"
        solve_times.append(time.perf_counter() - t_s)
        row.update(success=ok, status=status, message=message)
        if ok:
            previous = res
            u_star = np.asarray(res.u0, dtype=float)
            W_star = float(res.value)
            diff = u_star - u_hat
            row.update(
                iterations=int(res.iterations),
                W_star=W_star,
                u_star=u_star.tolist(),
                eps_u=float(np.linalg.norm(diff)),
                eps_u_channels=np.abs(diff).tolist(),
                value_gap=abs(W_star - W_hat),
                eps_u_lqr=float(np.linalg.norm(u_star - lqr.u0)),
                eps_u_feedforward=float(np.linalg.norm(u_star)),
                ratio_sola=sola.value / W_star if W_star > 0 else None,
                ratio_feedforward=ff.value / W_star if W_star > 0 else None,
                ratio_lqr=lqr.value / W_star if W_star > 0 else None,
                suboptimality_sola=sola.value - W_star,
                horizon_error=res.horizon_error.as_dict() if res.horizon_error is not None else None,
                mesh_error=res.mesh_error.as_dict() if res.mesh_error is not None else None,
            )
            tt = np.linspace(tk, tk + min(rs.horizon, 10.0), 400)
            trajectories.append(
                {"t": tt, "e": ocp.tracking_error(res, tt), "u_e": np.atleast_2d(res.control(tt)).T}
            )
        else:
            trajectories.append(None)
        rows.append(row)
        if progress is not None:
            progress(k + 1, K, f"t={tk:.3g} s: {status}")
    timings["ocp_solves"] = float(np.sum(solve_times))
    timings["ocp_solve_each"] = [float(x) for x in solve_times]

    good = [r for r in rows if r["success"]]
    eps = np.array([r["eps_u"] for r in good]) if good else np.zeros(0)
    chans = np.array([r["eps_u_channels"] for r in good]) if good else np.zeros((0, 4))
    half = sim.t >= 0.5 * sim.t[-1]
    H = np.abs(sim.H_hat)
    T_on = min(rs.horizon, float(sim.t[-1]))
    j_online = float(np.interp(T_on, sim.t, sim.cost))
    ref_err = [
        {
            "k": r["k"],
            "horizon_value": r["horizon_error"]["value"] if r.get("horizon_error") else None,
            "mesh_value": r["mesh_error"]["value"] if r.get("mesh_error") else None,
            "horizon_u0": r["horizon_error"]["u0"] if r.get("horizon_error") else None,
            "mesh_u0": r["mesh_error"]["u0"] if r.get("mesh_error") else None,
        }
        for r in good
        if r.get("horizon_error") or r.get("mesh_error")
    ]
    data = {
        "schema_version": SCHEMA_VERSION,
        "scenario": sc.to_dict(),
        "flight": {
            "success": sim.success,
            "status": sim.status,
            "message": sim.message,
            "steps": len(sim.t) - 1,
            "final_position_error": float(sim.position_error[-1]),
            "final_heading_error": float(sim.heading_error[-1]),
            "sup_position_error_last_half": float(np.max(sim.position_error[half])),
            "final_weights_norm": float(np.linalg.norm(sim.weights[-1])),
            "max_weights_norm": float(np.max(np.linalg.norm(sim.weights, axis=1))),
            "cost_online_total": float(sim.cost[-1]),
        },
        "reference_ocp": {
            "scheme": "radau",
            "degree": rs.degree,
            "intervals": rs.intervals,
            "horizon": rs.horizon,
            "grading": rs.grading,
            "tol": 1e-10,
            "isolated_error_system_pbh": pbh.describe(),
            "error_estimates": ref_err,
        },
        "samples": rows,
        "statistics": {
            "samples_total": K,
            "samples_failed": K - len(good),
            "eps_u": summary_statistics(eps),
            "eps_u_channels": {c: summary_statistics(chans[:, j]) for j, c in enumerate(CHANNELS)},
            "eps_u_lqr": summary_statistics(np.array([r["eps_u_lqr"] for r in good])),
            "eps_u_feedforward": summary_statistics(np.array([r["eps_u_feedforward"] for r in good])),
            "value_gap": summary_statistics(np.array([r["value_gap"] for r in good])),
            "ratio_sola": summary_statistics(np.array([r["ratio_sola"] or np.nan for r in good])),
            "ratio_feedforward": summary_statistics(
                np.array([r["ratio_feedforward"] or np.nan for r in good])
            ),
            "ratio_lqr": summary_statistics(np.array([r["ratio_lqr"] or np.nan for r in good])),
            "u_hat_bias_norm": summary_statistics(np.array([r["u_hat_bias_norm"] for r in rows])),
            "hjb_residual_abs": summary_statistics(H),
            "hjb_residual_abs_last_half": summary_statistics(H[half]),
            "cost_from_start": {
                "window": T_on,
                "J_sola_online": j_online,
                "J_star": good[0]["W_star"] if good and good[0]["k"] == 0 else None,
                "ratio": (j_online / good[0]["W_star"]) if good and good[0]["k"] == 0 else None,
                "J_sola_frozen_final_weights_from_start": _f(
                    ocp.rollout(
                        np.concatenate([sim.x[0], sim.xc[0]]), 0.0, policy="sola", weights=sim.weights[-1]
                    ).value
                ),
            },
        },
    }
    timings["total"] = time.perf_counter() - t_start
    return GapResult(data=data, timings=timings, simulation=sim, ocp_trajectories=trajectories)
