"""Command-line interface: ``symheli <command> [options]``.

Commands: ``simulate`` (fly a scenario), ``codegen`` (C code of the
controller), ``ocp`` (reference optimal-control problem), ``report`` (the
optimality-gap report, the main job), ``scenarios`` (list shipped scenarios).

Every command validates its arguments first; on bad input it prints one line
(``symheli: error: …``) to stderr and exits with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from . import __version__

__all__ = ["main"]

_COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _positive_int(text: str) -> int:
    try:
        val = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if val <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {val}")
    return val


def _nonneg_int(text: str) -> int:
    try:
        val = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if val < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {val}")
    return val


def _nonneg_float(text: str) -> float:
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not val >= 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text}")
    return val


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from .scenario import available_scenarios

    for name in available_scenarios():
        print(name)
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .io import atomic_directory
    from .plotting import save_simulation_figures
    from .scenario import load_scenario
    from .simulation import simulate

    sc = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("runs") / sc.name
    with atomic_directory(out) as tmp:
        res = simulate(sc, critic=False if args.no_critic else None)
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


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="symheli",
        description="Symbolic SOLA adaptive-critic tracking control of a helicopter UAV "
        "(simulation, C code generation, reference OCPs, optimality-gap reports).",
    )
    p.add_argument("--version", action="version", version=f"symheli {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    s = sub.add_parser("scenarios", help="list the shipped scenarios")
    s.set_defaults(func=_cmd_scenarios)

    s = sub.add_parser("simulate", help="fly a scenario's closed loop and write data and plots")
    s.add_argument("--scenario", default=None, help="shipped scenario name or TOML file (default: helix)")
    s.add_argument("--out", default=None, help="output directory (default: runs/<scenario>)")
    s.add_argument("--format", choices=("npz", "json"), default="npz", help="data file format")
    s.add_argument("--no-plots", action="store_true", help="skip the figures")
    s.add_argument("--no-critic", action="store_true", help="feedforward only (û_e ≡ 0)")
    s.set_defaults(func=_cmd_simulate)

    for name, register in _EXTRA_COMMANDS.items():
        register(sub, name)
    return p


_EXTRA_COMMANDS: dict[str, Callable] = {}


def _known_errors() -> tuple[type[BaseException], ...]:
    from .compiled import CompilerUnavailableError
    from .errors import IllPosedProblemError, ParameterError, ScenarioError, ShapeError, SingularAttitudeError
    from .io import OutputError

    return (
        ScenarioError,
        ParameterError,
        ShapeError,
        SingularAttitudeError,
        IllPosedProblemError,
        OutputError,
        CompilerUnavailableError,
        FileNotFoundError,
        PermissionError,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``symheli`` console script."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return int(args.func(args))
    except _known_errors() as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        sys.stderr.write(f"symheli {args.command}: error: {msg}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"symheli {args.command}: interrupted; no partial output was kept\n")
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
