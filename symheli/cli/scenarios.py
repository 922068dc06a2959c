"""``symheli scenarios``: list the shipped scenarios."""

from __future__ import annotations

import argparse

from ..scenario import available_scenarios

__all__ = ["register", "run"]


def run(args: argparse.Namespace) -> int:
    """Print one shipped scenario name a line."""
    for name in available_scenarios():
        print(name)
    return 0


def register(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    """Add the ``scenarios`` sub-command."""
    s = sub.add_parser(name, help="list the shipped scenarios")
    s.set_defaults(func=run)
    return s
