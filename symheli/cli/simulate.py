"""``symheli simulate``: fly a scenario's closed loop and write its data and figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..io import check_output_target, output_directory
from ..limits import check_memory
from ..plotting import save_simulation_figures
from ..scenario import load_scenario
from ..simulation import simulate
from .args import add_scenario, out_dir

__all__ = ["register", "run"]


def run(args: argparse.Namespace) -> int:
    """Fly ``--scenario``, write ``simulation.npz|json`` and the figures to ``--out``."""
    sc = load_scenario(args.scenario)
    out = out_dir(args, Path("runs") / sc.name)
    check_memory(sc, ocp=False)
    check_output_target(out, what="--out", command="simulate")
    res = simulate(sc, critic=False if args.no_critic else None)
    with output_directory(out, what="--out", command="simulate") as tmp:
        res.save(tmp / f"simulation.{args.format}")
        if not args.no_plots:
            save_simulation_figures(res, tmp)
    pe = res.position_error
    print(
        f"{sc.name}: {res.status} ({res.message}); {len(res.t) - 1} steps in {res.wall_time:.3g} s; "
        f"final position error {pe[-1]:.3g} m, heading error {res.heading_error[-1]:.3g} rad, "
        f"cost {res.cost[-1]:.6g}; wrote {out}/"
    )
    return 0 if res.success else 1


def register(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    """Add the ``simulate`` sub-command."""
    s = sub.add_parser(name, help="fly a scenario's closed loop and write data and plots")
    add_scenario(s)
    s.add_argument("--out", default=None, help="output directory (default: runs/<scenario>)")
    s.add_argument("--format", choices=("npz", "json"), default="npz", help="data file format")
    s.add_argument("--no-plots", action="store_true", help="skip the figures")
    s.add_argument("--no-critic", action="store_true", help="feedforward only (û_e ≡ 0)")
    s.set_defaults(func=run)
    return s
