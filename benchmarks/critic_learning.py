"""Why the printed tuning law (24) does not learn the augmented critic: measurements.

Usage::

    python -m benchmarks.critic_learning [--scenario hover_augmented ...] [--out reports/augmented_critic]

For each scenario (formulation "augmented") this flies the online-learning run and measures,
against the Riccati solution P of the linearised error dynamics (the quadratic weights
Γ_R = quadratic_weights(P) that a quadratic critic should approach near z = 0, and the LQR gain K):

* weight convergence: ‖Γ̂(t) − Γ_R‖/‖Γ_R‖ and the gain error ‖K̂(t) − K‖/‖K‖ with
  K̂ = B_e⁻¹ g_zᵀ P̂, P̂ the matrix of Γ̂ (at t = 0, ¼, ½, ¾ and the end of the run);
* excitation: eigenvalues of M = mean β̂β̂ᵀ/(β̂ᵀβ̂ + 1)² (β̂ of (24) at Γ_R) along the flown
  trajectory z(t), and the same over N extrapolation points z_i(t) of the concurrent-learning
  option (extrapolation_points_expr) sampled at the same times;
* |Ĥ| (23) along the run;
* the flight's speed, as real-time factors (simulated s per wall s, medians of 3 runs after a warm-up),
  side by side in one process: the compiled learning loop alone (``SimulationResult.wall_time``), the
  whole ``simulate()`` when it builds the scenario's ClosedLoop (the first call for a scenario in a
  process; what every call cost before closed loops were shared) and the whole repeated
  ``simulate()`` (closed loop and RK4 loop reused).

Writes ``measurements.md`` and ``measurements.json`` (atomically) to ``--out``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import casadi as ca
import numpy as np

from symheli.basis import quadratic_matrix, quadratic_weights
from symheli.closed_loop import ClosedLoop, closed_loop_for, extrapolation_points_expr
from symheli.io import dumps_json, output_directory, write_text
from symheli.scenario import Scenario, available_scenarios, load_scenario
from symheli.simulation import SimulationResult, simulate

from .machine import machine_line
from .tables import md_table


def _excitation(hb: ca.Function, Z: np.ndarray, G: np.ndarray, t: np.ndarray) -> np.ndarray:
    B = np.array(hb.map(Z.shape[1])(Z, G, t[None, :])[1])
    rho = np.sum(B**2, axis=0) + 1
    Bn = B / rho
    return np.linalg.eigvalsh(Bn @ Bn.T / Z.shape[1])


def _timed_flight(sc: Scenario, repeats: int = 3) -> tuple[SimulationResult, dict]:
    """The flight and the median wall times [s] of ``repeats`` runs after a warm-up (compiled loop cached).

    ``loop``: the compiled learning loop alone; ``first``: the whole ``simulate()`` building a fresh
    ClosedLoop of the scenario (the first call in a process); ``repeat``: the whole repeated
    ``simulate()`` (the process-wide closed loop of :func:`~symheli.closed_loop.closed_loop_for`).
    """
    sim = simulate(sc, closed_loop=closed_loop_for(sc))
    walls: dict[str, list[float]] = {"loop": [], "first": [], "repeat": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        first = simulate(sc, closed_loop=ClosedLoop(sc))
        walls["first"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        sim = simulate(sc)
        walls["repeat"].append(time.perf_counter() - t0)
        walls["loop"].append(sim.wall_time)
        if not (np.array_equal(first.x, sim.x) and np.array_equal(first.weights, sim.weights)
                and np.array_equal(first.H_hat, sim.H_hat)):
            raise AssertionError(f"{sc.name}: the shared closed loop changed the flight")
    return sim, {k: float(np.median(w)) for k, w in walls.items()}


def taylor_fixed_point(cl: ClosedLoop) -> np.ndarray:
    """The weights at which the scenario's Taylor-coefficient projection Π_T Ĥ vanishes (Newton from Γ = 0).

    :meth:`~symheli.closed_loop.ClosedLoop.albrekht_weights` (the critic's own ``Sola.projection``,
    differentiated by CasADi, :func:`~symheli.taylor_projection.projection_fixed_point`); its degree-2
    block is checked in :func:`measure` against scipy's CARE.
    """
    return cl.albrekht_weights()


def _coordinates_jacobian(cl: ClosedLoop) -> np.ndarray:
    """T = ∂y/∂z(0) of the critic's coordinates (I for a basis on z): the quadratic block in z is TᵀP̂_yT."""
    z = cl.error_coordinates.system.x
    return np.array(ca.Function("T", [z], [ca.jacobian(cl.critic_coordinates, z)])(np.zeros(14)))


def measure(name: str, n_points: int = 16) -> dict:
    """All measurements of one augmented scenario (see the module docstring)."""
    sc = load_scenario(name)
    cl = ClosedLoop(sc)
    taylor = sc.critic.learning == "taylor"
    if cl.error_coordinates is None or not (sc.critic.basis == "quadratic" or taylor):
        raise ValueError(f"{name}: needs formulation = 'augmented' and basis = 'quadratic' or learning = 'taylor'")
    ec = cl.error_coordinates
    sim, wall = _timed_flight(sc)
    base = name.split("_augmented")[0]
    base_rtf = None
    if base != name and base in available_scenarios():
        sc_b = load_scenario(base)
        base_rtf = sc_b.duration / _timed_flight(sc_b)[1]["loop"]
    P, K = ec.riccati(0.0)
    T = _coordinates_jacobian(cl)
    _, Bz, _ = ec.linearize(0.0)
    care_check = None
    if taylor:
        G_R = taylor_fixed_point(cl)
        # its degree-2 block is the CARE solution in y = Tz (+ O(|z|²)): P_y = T⁻ᵀ P T⁻¹ (scipy, independent)
        Ti = np.linalg.inv(T)
        P_y = Ti.T @ P @ Ti
        care_check = float(np.linalg.norm(quadratic_matrix(G_R[:105], 14) - P_y) / np.linalg.norm(P_y))
    else:
        G_R = quadratic_weights(P)
    R = np.diag(sc.critic.B_e)
    N = len(sim.t)
    xa = np.hstack([sim.x, sim.xc])
    Z = np.array(ec.functions["error_coordinates"].map(N)(xa.T, sim.t[None, :]))
    zs = ca.SX.sym("z", 14)
    Gs = ca.SX.sym("G", cl.L)
    ts = ca.SX.sym("t")
    tm = cl.critic.expressions(zs, Gs, ts)
    hb = ca.Function("hb", [zs, Gs, ts], [tm.H_hat, tm.beta_hat])
    sub = np.linspace(0, N - 1, min(N, 2000)).astype(int)
    ev_traj = _excitation(hb, Z[:, sub], G_R, sim.t[sub])
    tsym = ca.SX.sym("t")
    pts = ca.Function("pts", [tsym], [extrapolation_points_expr(tsym, n_points, sc.critic.extrapolation_scale)])
    sub_p = sub[:: max(1, len(sub) // 250)]
    Zp = np.hstack([np.array(pts(sim.t[i])) for i in sub_p])
    tp = np.repeat(sim.t[sub_p], n_points)
    ev_box = _excitation(hb, Zp, G_R, tp)
    checkpoints = [0, N // 4, N // 2, 3 * N // 4, N - 1]
    conv = []
    for i in checkpoints:
        Ph = T.T @ quadratic_matrix(sim.weights[i][:105], 14) @ T  # the quadratic block, in z
        Kh = np.linalg.solve(R, Bz.T @ Ph)
        conv.append(
            {
                "t": float(sim.t[i]),
                "weight_error": float(np.linalg.norm(sim.weights[i] - G_R) / np.linalg.norm(G_R)),
                "gain_error": float(np.linalg.norm(Kh - K) / np.linalg.norm(K)),
            }
        )
    H = np.abs(sim.H_hat)

    def spec(ev: np.ndarray) -> dict:
        return {
            "min": float(ev[0]),
            "max": float(ev[-1]),
            "below_1e-6": int(np.sum(ev < 1e-6)),
            "below_1e-4": int(np.sum(ev < 1e-4)),
            "L": int(ev.size),
        }

    return {
        "scenario": name,
        "duration": sc.duration,
        "dt": sc.dt,
        "alpha1": sc.critic.alpha1,
        "extrapolation_points": sc.critic.extrapolation_points,
        "flight_status": sim.status,
        "flight_wall_s": wall["loop"],
        "real_time_factor": sc.duration / wall["loop"],
        "simulate_wall_s": {"first_call": wall["first"], "repeated": wall["repeat"]},
        "simulate_real_time_factor": {"first_call": sc.duration / wall["first"],
                                      "repeated": sc.duration / wall["repeat"]},
        "paper_formulation_scenario": base if base_rtf is not None else None,
        "paper_formulation_real_time_factor": base_rtf,
        "reference_weights": "Taylor fixed point" if taylor else "Riccati",
        "taylor_degree2_vs_care_relative": care_check,
        "convergence": conv,
        "excitation_along_run": spec(ev_traj),
        "excitation_extrapolation_box": {**spec(ev_box), "points": n_points, "samples": int(Zp.shape[1])},
        "slowest_time_constant_s_along_run": (
            float(1.0 / (sc.critic.alpha1 * ev_traj[0])) if ev_traj[0] > 1e-15 else None
        ),
        "H_hat_abs": {
            "p50": float(np.median(H)),
            "max": float(H.max()),
            "last_half_p50": float(np.median(H[sim.t >= sim.t[-1] / 2])),
        },
    }


def _tau(x: float | None) -> str:
    return "∞ (λ_min ≤ 1e-15)" if x is None else f"{x:.3g} s"


def _rtf(r: dict) -> str:
    if r["paper_formulation_real_time_factor"] is None:
        return "—"
    return f"paper `{r['paper_formulation_scenario']}`: {r['paper_formulation_real_time_factor']:.0f}"


def _markdown(results: list[dict]) -> str:
    lines = [
        "# Learning the augmented critic with the printed tuning law (24): measurements",
        "",
        f"Machine: {machine_line()}. Regenerate: `python -m benchmarks.critic_learning`.",
        "Γ_R, K: Riccati weights and LQR gain of the linearised error dynamics (what a quadratic",
        "critic should approach near z = 0); for a critic learning by the Taylor-coefficient projection",
        "(learning = \"taylor\"), Γ_R is that projection's fixed point (Newton), whose degree-2 block is the",
        "CARE solution in the basis' coordinates (relative difference in the last column), and K̂ is",
        "the linear part of its law. M = mean β̂β̂ᵀ/(β̂ᵀβ̂+1)² at Γ_R.",
        "",
        "Flight RTF: simulated s per wall s, median of 3 runs after a warm-up (compiled loops cached), measured",
        "side by side in one process (other jobs may share the machine): the compiled learning loop (with the",
        "paper formulation's scenario), the whole `simulate()` building the ClosedLoop (first call for a",
        "scenario in a process) and the whole repeated `simulate()`.",
        "",
    ]
    header = ["scenario", "learning loop RTF", "simulate() RTF, first call / repeated",
              "‖Γ̂−Γ_R‖/‖Γ_R‖ at t = ¼, ½, end", "‖K̂−K‖/‖K‖ at end",
              "eig M along the run (min, max, #<1e-6 of L)", "eig M over the extrapolation box",
              "slowest 1/(α1 λ_min)", "|Ĥ| p50 (last half)", "Γ_R", "degree-2 block of Γ_R vs CARE"]
    rows = []
    for r in results:
        c = r["convergence"]
        ea, eb = r["excitation_along_run"], r["excitation_extrapolation_box"]
        care = r["taylor_degree2_vs_care_relative"]
        rows.append([
            r["scenario"], f"{r['real_time_factor']:.0f} ({_rtf(r)})",
            f"{r['simulate_real_time_factor']['first_call']:.0f} / {r['simulate_real_time_factor']['repeated']:.0f}",
            f"{c[1]['weight_error']:.3g}, {c[2]['weight_error']:.3g}, {c[4]['weight_error']:.3g}",
            f"{c[4]['gain_error']:.3g}",
            f"{ea['min']:.2g}, {ea['max']:.2g}, {ea['below_1e-6']} of {ea['L']}",
            f"{eb['min']:.2g}, {eb['max']:.2g}, {eb['below_1e-6']} of {eb['L']} ({eb['points']} points)",
            _tau(r["slowest_time_constant_s_along_run"]),
            f"{r['H_hat_abs']['p50']:.3g} ({r['H_hat_abs']['last_half_p50']:.3g})",
            r["reference_weights"], "—" if care is None else f"{care:.2g}",
        ])
    lines += md_table(header, rows)
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.critic_learning", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+",
                    default=["hover_augmented", "hover_augmented_quadratic", "helix_augmented"])
    ap.add_argument("--out", default="reports/augmented_critic")
    args = ap.parse_args(argv)
    results = [measure(s) for s in args.scenario]
    with output_directory(Path(args.out), command="critic_learning") as tmp:  # replaces only a folder symheli wrote
        write_text(tmp / "measurements.json", dumps_json(results, indent=2) + "\n")
        write_text(tmp / "measurements.md", _markdown(results))
    print(_markdown(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
