"""Command-line interface: ``symheli <command> [options]``.

Every command validates its arguments first; on bad input it prints one line
(``symheli: error: …``) to stderr and exits with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from . import __version__

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="symheli",
        description="Symbolic SOLA adaptive-critic tracking control of a helicopter UAV "
        "(simulation, C code generation, reference OCPs, optimality-gap reports).",
    )
    p.add_argument("--version", action="version", version=f"symheli {__version__}")
    p.add_subparsers(dest="command", metavar="COMMAND")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``symheli`` console script."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
