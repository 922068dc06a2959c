"""``symheli report``: the optimality-gap report of a scenario's flight (the main job).

The report itself is written by :func:`symheli.cli.gap_report.write_report`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..interrupt import check_interrupt
from ..io import check_output_target
from ..limits import MAX_SAMPLES, check_memory
from ..scenario import load_scenario
from .args import add_scenario, integer_in, nonneg_int, out_dir
from .gap_report import write_report

__all__ = ["progress_bar", "register", "run"]


def progress_bar(k: int, total: int, message: str) -> None:
    """A one-line progress bar on stderr (``progress`` callback of :func:`write_report`)."""
    check_interrupt()  # stop at the next sample if CasADi swallowed a Ctrl-C
    width = 30
    filled = round(width * k / total)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {k}/{total} {message:<40}")
    if k == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def run(args: argparse.Namespace) -> int:
    """Compute the gap of ``--scenario`` and write the report folder ``--out``."""
    sc = load_scenario(args.scenario)
    default_dir = "default" if args.scenario is None else sc.name
    out = out_dir(args, Path("reports") / default_dir)
    check_memory(sc, samples=args.samples)
    check_output_target(out, what="--out", command="report")
    t0 = time.perf_counter()
    if not args.quiet:
        sys.stderr.write(f"{sc.name}: flying the scenario, then {args.samples or sc.report.samples} reference solves\n")
        sys.stderr.flush()
    path = write_report(
        sc, out, samples=args.samples, seed=args.seed, progress=None if args.quiet else progress_bar
    )
    print(f"{sc.name}: report written to {path}/report.md in {time.perf_counter() - t0:.1f} s")
    return 0


def register(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    """Add the ``report`` sub-command."""
    s = sub.add_parser(name, help="the optimality-gap report (main job)")
    add_scenario(s)
    s.add_argument(
        "--out", default=None, help="output directory (default: reports/default, git-ignored, or reports/<scenario>)"
    )
    s.add_argument(
        "--samples",
        type=integer_in(1, MAX_SAMPLES, f"an integer in [1, {MAX_SAMPLES}]"),
        default=None,
        help=f"number K of sample times (1 … {MAX_SAMPLES})",
    )
    s.add_argument("--seed", type=nonneg_int, default=None, help="seed of noise and disturbances")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=run)
    return s
