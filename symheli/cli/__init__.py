"""The application layer: the ``symheli`` command line, ``symheli <command> [options]``.

One module per command in this package — :mod:`~symheli.cli.scenarios`
(list the shipped scenarios), :mod:`~symheli.cli.simulate` (fly a scenario),
:mod:`~symheli.cli.report` (the optimality-gap report, the main job),
:mod:`~symheli.cli.ocp` (reference optimal-control problem),
:mod:`~symheli.cli.codegen` (C code of the controller) and
:mod:`~symheli.cli.sweep` (the gap over a set of initial states, on Dask) —
each with ``register(subparsers, name)`` (adds its sub-parser with
``set_defaults(func=run)``) and ``run(args) -> int``. Shared argument types
are in :mod:`~symheli.cli.args`; the gap-report writer is
:mod:`~symheli.cli.gap_report`. This package is the only part of ``symheli``
that imports :mod:`reference_ocp` (``import symheli`` does not; a test
asserts it); the command modules import only :mod:`symheli`,
:mod:`reference_ocp` and :mod:`.args`, never this module, so there is no
import cycle.

Every command validates its arguments first; on bad input it prints one line
(``symheli <command>: error: …``) to stderr and exits with status 2, without a
traceback. Failures while working (file-system errors such as no space or a
read-only disk, memory exhaustion) also print one line and exit with status 1.
Ctrl-C stops any command promptly with status 130; the previous output is left
as it was (see docs/reliability.md). ``SYMHELI_DEBUG=1`` shows tracebacks.

Commands are registered in one place, :data:`COMMANDS` (name → module);
:func:`main` runs every command inside the one error and interrupt handler,
so a new command gets both for free.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from collections.abc import Sequence
from types import ModuleType

from .. import __version__
from ..compiled import CacheError, CompilerUnavailableError
from ..errors import IllPosedProblemError, ParameterError, ScenarioError, ShapeError, SingularAttitudeError
from ..interrupt import check_interrupt, handling_interrupts, interrupt_requested
from ..io import OutputError
from ..limits import MemoryLimitError
from . import codegen, ocp, report, scenarios, simulate, sweep
from .args import Parser, UsageError
from .gap_report import write_report
from .sweep_report import write_sweep_report
from .system_file import load_system_file

__all__ = ["COMMANDS", "load_system_file", "main", "write_report", "write_sweep_report"]

COMMANDS: dict[str, ModuleType] = {
    "scenarios": scenarios,
    "simulate": simulate,
    "report": report,
    "ocp": ocp,
    "codegen": codegen,
    "sweep": sweep,
}
"""The sub-commands, in the order of ``symheli --help``: name → module with ``register`` and ``run``."""


def _parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="symheli",
        description="Symbolic SOLA adaptive-critic tracking control of a helicopter UAV "
        "(simulation, C code generation, reference OCPs, optimality-gap reports).",
    )
    p.add_argument("--version", action="version", version=f"symheli {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for name, module in COMMANDS.items():
        module.register(sub, name)
    return p


def _usage_errors() -> tuple[type[BaseException], ...]:
    """Bad input: one line, exit 2."""
    return (
        ScenarioError,
        ParameterError,
        ShapeError,
        SingularAttitudeError,
        IllPosedProblemError,
        OutputError,
        CompilerUnavailableError,
        CacheError,
        MemoryLimitError,
        UsageError,
    )


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _os_error_line(exc: OSError) -> str:
    """One line for a file-system error, naming the file and the reason (ENOSPC, EROFS, …)."""
    reason = exc.strerror or _first_line(exc)
    name = exc.filename if exc.filename is not None else None
    if name is not None:
        extra = f" -> {exc.filename2!r}" if exc.filename2 is not None else ""
        return f"{reason}: {str(name)!r}{extra}"
    return reason


def _run(args: argparse.Namespace) -> int:
    """Run one command inside the one error and interrupt handler; return the exit status."""
    def fail(message: str, code: int) -> int:
        sys.stderr.write(f"symheli {args.command}: error: {' '.join(message.split())}\n")
        return code

    def one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
        sys.stderr.write(f"symheli {args.command}: warning: {' '.join(str(message).split())}\n")

    def interrupted() -> int:
        message = getattr(args, "interrupt_message", None)  # a command's own account of what was kept
        message = (message() if callable(message) else message) or "interrupted; previous output left unchanged"
        sys.stderr.write(f"\nsymheli {args.command}: {message}\n")  # one line, whatever was interrupted
        return 130

    with handling_interrupts(), warnings.catch_warnings():
        warnings.showwarning = one_line_warning
        try:
            rc = int(args.func(args))
            check_interrupt()  # an interrupt CasADi swallowed at the very end
            return rc
        except KeyboardInterrupt:
            return interrupted()
        except BaseException as exc:
            if interrupt_requested():  # e.g. CasADi turned the Ctrl-C into a RuntimeError: still an interrupt
                return interrupted()
            if isinstance(exc, _usage_errors()):
                return fail(_first_line(exc), 2)
            if isinstance(exc, (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)):
                return fail(_os_error_line(exc), 2)
            if isinstance(exc, OSError):  # ENOSPC, EROFS, ENAMETOOLONG, EBUSY, … while working
                return fail(_os_error_line(exc), 1)
            if isinstance(exc, MemoryError):
                return fail("out of memory; reduce the problem size (see docs/reliability.md for the limits)", 1)
            if isinstance(exc, RecursionError):
                return fail("an expression is nested too deeply", 2)
            if not isinstance(exc, Exception) or os.environ.get("SYMHELI_DEBUG"):
                raise  # SystemExit, GeneratorExit; or tracebacks asked for
            return fail(f"{type(exc).__name__}: {_first_line(exc)} (set SYMHELI_DEBUG=1 for the traceback)", 1)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``symheli`` console script."""
    try:
        parser = _parser()
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    except KeyboardInterrupt:  # Ctrl-C while starting up
        return 130
    if args.command is None:
        parser.print_help()
        return 0
    if getattr(args, "out", None) == "":
        sys.stderr.write(f"symheli {args.command}: error: --out must not be empty; got ''\n")
        return 2
    return _run(args)
