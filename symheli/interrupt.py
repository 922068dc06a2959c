"""Ctrl-C that stops: a SIGINT handler that CasADi/IPOPT cannot swallow.

CasADi calls Python's signal machinery while IPOPT iterates; a
``KeyboardInterrupt`` raised there is caught inside CasADi, which ends the
solve (``NonIpopt_Exception_Thrown``) and returns normally, so the program
would go on and publish a result computed after the user asked it to stop.

:func:`handling_interrupts` installs a handler that *records* the interrupt
and raises ``KeyboardInterrupt``: in Python code the exception stops the run
at once; inside CasADi it ends the solve early, and the record survives.
:func:`check_interrupt` re-raises a recorded interrupt; it is called after
every reference solve and before any output folder is published
(:func:`symheli.io.output_directory`), so an interrupted run never replaces
a previous output. The CLI dispatcher wraps every command in
:func:`handling_interrupts` and exits with status 130.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["check_interrupt", "handling_interrupts", "interrupt_requested"]

_state = {"requested": False}


def _handler(signum: int, frame: object) -> None:
    _state["requested"] = True
    raise KeyboardInterrupt


def interrupt_requested() -> bool:
    """True once SIGINT arrived inside :func:`handling_interrupts`."""
    return _state["requested"]


def check_interrupt() -> None:
    """Raise ``KeyboardInterrupt`` if an interrupt was recorded (also one CasADi swallowed)."""
    if _state["requested"]:
        raise KeyboardInterrupt


@contextmanager
def handling_interrupts() -> Iterator[None]:
    """Record SIGINT (and raise ``KeyboardInterrupt``) while the block runs.

    Outside the main thread this is a no-op (signals go to the main thread).
    The previous handler is restored and the record cleared on exit.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, _handler)
    _state["requested"] = False
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _state["requested"] = False
