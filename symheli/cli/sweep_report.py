"""The report of a sweep of any control-affine system: :func:`write_sweep_report`.

From a :class:`reference_ocp.SweepResult` it writes, atomically (the folder
appears only when complete, :func:`symheli.io.output_directory`):

* ``table.csv`` — one row per state (the columns of :func:`reference_ocp.sweep.table_columns`);
* ``summary.json`` — schema-versioned statistics (strict JSON: a number that does not exist is null);
* ``report.md`` — the set, the statistics per controller, the reference's own error, the figures;
* ``ecdf.png`` (ECDFs of ε_u and J/J*), ``eps_u_vs_state.png`` (ε_u against ‖x0‖) and
  ``states.png`` (the states, coloured by the first controller's ε_u).

``symheli sweep --system FILE.py`` writes the same files (its table grows in place as batches finish).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.ticker import NullFormatter

from reference_ocp.sweep import RATIO_THRESHOLD, SweepResult, SweepTable, table_columns

from ..io import check_output_target, output_directory, write_text
from ..markdown import Comparison, table, verdict_lines
from ..plotting import plt, save_figure

__all__ = ["SWEEP_REPORT_SCHEMA_VERSION", "render_sweep_report", "write_sweep_report"]

SWEEP_REPORT_SCHEMA_VERSION = "1.0"
FIGURES = ("ecdf.png", "eps_u_vs_state.png", "states.png")


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _states(result: SweepResult) -> np.ndarray:
    n = sum(1 for k in result.rows[0] if k.startswith("x_")) if result.rows else 0
    return np.array([[r[f"x_{i}"] for i in range(n)] for r in result.rows], dtype=float).reshape(len(result.rows), n)


def _figures(result: SweepResult, folder: Path) -> list[str]:
    rows, controllers = result.rows, result.controllers
    ok = result.success
    X = _states(result)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for c in controllers:
        for ax, vals in zip(axes, (result.eps_u[c.name], result.ratios[c.name]), strict=True):
            v = np.sort(vals[ok & np.isfinite(vals)])
            if v.size:
                ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=c.name)
    axes[0].set_xscale("symlog", linthresh=1e-12)
    axes[0].set_xlabel("ε_u = ‖u* − π(x0)‖ (symlog, linear below 1e-12)")
    axes[1].axvline(RATIO_THRESHOLD, color="k", lw=0.6, ls=":")
    axes[1].set_xscale("log")
    axes[1].xaxis.set_minor_formatter(NullFormatter())  # the labels of the minor ticks overlap on a short range
    axes[1].set_xlabel("J / J* (log)")
    for ax in axes:
        ax.set_ylabel("fraction of the solved states")
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    save_figure(fig, folder / FIGURES[0])

    norm = np.linalg.norm(X, axis=1) if X.size else np.zeros(len(rows))
    fig, ax = plt.subplots(figsize=(7, 4))
    for c in controllers:
        e = result.eps_u[c.name]
        sel = ok & np.isfinite(e)
        ax.plot(norm[sel], e[sel], ".", alpha=0.7, label=c.name)
    ax.set_yscale("symlog", linthresh=1e-12)
    ax.set_xlabel("‖x0‖")
    ax.set_ylabel("ε_u (symlog, linear below 1e-12)")
    ax.grid(True, which="both", alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    save_figure(fig, folder / FIGURES[1])

    fig, ax = plt.subplots(figsize=(6, 5))
    first = controllers[0].name if controllers else None
    if first is not None and X.shape[1] >= 1:
        e = result.eps_u[first]
        y = X[:, 1] if X.shape[1] >= 2 else np.zeros(len(rows))
        sel = ok & np.isfinite(e)
        sc = ax.scatter(X[sel, 0], y[sel], c=np.log10(e[sel] + 1e-16), cmap="viridis", s=25)
        fig.colorbar(sc, ax=ax, label=f"log10(ε_u + 1e-16) of {first}")
        if (~ok).any():
            ax.plot(X[~ok, 0], y[~ok], "rx", label="reference failed")
            ax.legend(fontsize=8)
    ax.set_xlabel("x0[0]")
    ax.set_ylabel("x0[1]" if X.shape[1] >= 2 else "")
    ax.set_title("initial states", fontsize=9)
    save_figure(fig, folder / FIGURES[2])
    return list(FIGURES)


def _summary(result: SweepResult, meta: Mapping[str, Any]) -> dict:
    stats = result.statistics()
    return {
        "schema_version": SWEEP_REPORT_SCHEMA_VERSION,
        **{k: v for k, v in meta.items() if k != "run"},
        "controllers": [c.as_dict() for c in result.controllers],
        "counts": {
            "samples": stats["samples"],
            "succeeded": stats["succeeded"],
            "failed": stats["failed"],
            "failed_status": stats["failed_status"],
        },
        "statistics": stats,
        **({"run": meta["run"]} if "run" in meta else {}),
    }


def _verdict(st: dict, counts: dict) -> list[str]:
    """The three verdict lines (:func:`symheli.markdown.verdict_lines`): the learned controller (the first of
    kind ``sola``, else the first one) against the optimum and each other controller."""
    ctl = st["controllers"]
    if not ctl:
        return []

    def comp(cname: str) -> Comparison:
        v = ctl[cname]
        return Comparison(cname, v["ratio"]["p50"], v["ratio"]["sup"], v["fraction_ratio_within"],
                          v.get("ratio_threshold", RATIO_THRESHOLD))

    learned = next((k for k, v in ctl.items() if v["kind"] == "sola"), next(iter(ctl)))
    transient = ("none in these states: each controller is flown with fixed parameters (the SOLA weights given), "
                 "not while learning." if ctl[learned]["kind"] == "sola" else "no learned controller in this sweep.")
    return verdict_lines(comp(learned), [comp(k) for k in ctl if k != learned],
                         f"{counts['succeeded']} solved states", transient)


def _markdown(s: dict, figs: list[str]) -> str:
    st = s["statistics"]
    c = s["counts"]
    name = s.get("system", "system")
    lines = [f"# Optimality-gap sweep: `{name}`", "", *_verdict(st, c), ""]
    if s.get("command"):
        lines += [f"Regenerate with `{s['command']}`; `table.csv` holds one row per state, `summary.json` "
                  "every number below.", ""]  # fmt: skip
    lines += [
        "## The set of initial states",
        "",
        f"{c['samples']} states of the system ({s.get('n', '?')} states, {s.get('m', '?')} controls): "
        f"{s.get('set', 'given as an array')}.",
        "",
        f"Reference: the infinite-horizon optimal control problem solved by collocation from each state (W* = V*(x0), "
        f"u* = u*(x0)){', refined until its error estimate meets ' + s['tolerance'] if s.get('tolerance') else ''}. "
        f"Samples: {c['succeeded']} solved, {c['failed']} failed"
        f"{' ' + json.dumps(c['failed_status']) if c['failed'] else ''} (failed states are kept in the table with "
        "their status and out of the statistics).",
        "",
        "A controller's cost J is its rollout's ∫₀ᵀ Q(x) + uᵀRu dt plus the reference problem's terminal cost "
        "x(T)ᵀPx(T) (P of the LQR of the linearisation), so that J ≥ J* up to discretisation: J/J* = 1 is optimal.",
        "",
        "## Statistics over the solved states",
        "",
        table(["controller", "kind", "ε_u sup [units of u]", "ε_u RMS", "ε_u p50", "ε_u p90", "J/J* p50 [–]",
               "J/J* p90", "J/J* sup", f"fraction J/J* ≤ {RATIO_THRESHOLD:g} [–]"],
              [[cname, v["kind"], _fmt(v["eps_u"]["sup"]), _fmt(v["eps_u"]["rms"]), _fmt(v["eps_u"]["p50"]),
                _fmt(v["eps_u"]["p90"]), _fmt(v["ratio"]["p50"]), _fmt(v["ratio"]["p90"]), _fmt(v["ratio"]["sup"]),
                _fmt(v["fraction_ratio_within"], 3)] for cname, v in st["controllers"].items()]),
    ]
    ve, ue = st["reference_value_error"], st["reference_u0_error"]
    lines += [
        "",
        f"The reference's own estimated error (horizon and mesh): in W* at most {_fmt(ve['sup'], 3)} (median "
        f"{_fmt(ve['p50'], 3)}), in u* at most {_fmt(ue['sup'], 3)} (median {_fmt(ue['p50'], 3)}); W* ranges up to "
        f"{_fmt(st['W_star']['sup'], 4)} (median {_fmt(st['W_star']['p50'], 4)}). An ε_u below the error in u* is "
        "the reference's resolution, not a measured gap.",
        "",
        f"![ECDFs]({figs[0]})",
        "",
        f"![eps_u vs |x0|]({figs[1]}) ![states]({figs[2]})",
        "",
    ]
    run = s.get("run")
    if run:
        resumed = " (resumed)" if run.get("resumed") else ""
        lines += [
            "## Run",
            "",
            f"Dask scheduler `{run.get('scheduler')}`, {run.get('workers')} workers; wall time of this run "
            f"{_fmt(run.get('wall_time'), 3)} s{resumed}.",
            "",
        ]
    return "\n".join(lines)


def render_sweep_report(result: SweepResult, folder: Path, meta: Mapping[str, Any] | None = None) -> dict[str, str]:
    """Save the figures into ``folder``; return the text files: ``{"summary.json": …, "report.md": …}``.

    ``meta`` adds keys to summary.json (e.g. ``system``, ``n``, ``m``, ``set``, ``command``,
    ``tolerance``, ``run``); the report uses them where present.
    """
    if not isinstance(result, SweepResult):
        raise TypeError(f"result must be a reference_ocp.SweepResult; got {type(result).__name__}")
    meta = dict(meta or {})
    meta.setdefault("n", _states(result).shape[1])
    meta.setdefault("m", result.m)
    summary = _summary(result, meta)
    figs = _figures(result, folder)
    return {
        "summary.json": json.dumps(summary, indent=2, sort_keys=True, allow_nan=False) + "\n",
        "report.md": _markdown(summary, figs),
    }


def write_sweep_report(result: SweepResult, out: str | Path, *, meta: Mapping[str, Any] | None = None) -> Path:
    """Write the report folder of a sweep (any system): report.md, summary.json, table.csv and the figures.

    Parameters
    ----------
    result : reference_ocp.SweepResult
        What :func:`reference_ocp.sweep` returned.
    out : path
        The folder; written whole and atomically, and only if it is new, empty or
        symheli's own output (:func:`symheli.io.output_directory`).
    meta : mapping, optional
        Extra keys of summary.json, used by the report where present: ``system`` (its
        name), ``set`` (a sentence describing the states), ``command`` (how to regenerate).

    Returns
    -------
    Path
        ``out``.

    Examples
    --------
    >>> from symheli.cli import write_sweep_report           # doctest: +SKIP
    >>> write_sweep_report(sweep(system, states, controllers=ctl), "reports/mine")  # doctest: +SKIP
    """
    if not isinstance(result, SweepResult):
        raise TypeError(f"result must be a reference_ocp.SweepResult; got {type(result).__name__}")
    out = Path(out)
    check_output_target(out, command="sweep-report")
    n = _states(result).shape[1]
    with output_directory(out, command="sweep-report") as tmp:
        files = render_sweep_report(result, tmp, meta)
        table = SweepTable(tmp / "table.csv", table_columns(n, result.m, result.controllers))
        table.rewrite_sorted({r["index"]: r for r in result.rows})
        for name, text in files.items():
            write_text(tmp / name, text)
    return out
