"""Ctrl-C that stops: a SIGINT handler that CasADi/IPOPT cannot swallow.

CasADi calls Python's signal machinery while IPOPT iterates; a
``KeyboardInterrupt`` raised there is caught inside CasADi, which ends the
solve (``NonIpopt_Exception_Thrown``) and returns normally, so the program
would go on and publish a result computed after the user asked it to stop.

:func:`handling_interrupts` installs a handler that *records* the interrupt
and raises ``KeyboardInterrupt``: in Python code the exception stops the run
at once; inside CasADi it ends the solve early, and the record survives.
:func:`check_interrupt` re-raises a recorded interrupt; it is called after
every reference solve (which runs through :func:`call_interruptibly`, so
this holds from Python too, not only from the CLI) and before any output
folder is published (:func:`symheli.io.output_directory`), so an
interrupted run never replaces a previous output. The CLI dispatcher wraps
every command in :func:`handling_interrupts` and exits with status 130.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

__all__ = ["call_interruptibly", "check_interrupt", "handling_interrupts", "interrupt_requested"]

_state: dict[str, Any] = {"requested": False, "depth": 0}
T = TypeVar("T")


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

    Blocks nest: only the outermost one installs the handler and, on exit,
    restores the previous handler and clears the record. Outside the main
    thread this is a no-op (signals go to the main thread).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    outermost = _state["depth"] == 0
    previous = signal.signal(signal.SIGINT, _handler) if outermost else None
    if outermost:
        _state["requested"] = False
    _state["depth"] += 1
    try:
        yield
    finally:
        _state["depth"] -= 1
        if outermost:
            signal.signal(signal.SIGINT, previous)
            _state["requested"] = False


def call_interruptibly(fun: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """Call ``fun`` (e.g. a CasADi ``nlpsol`` Function) so that Ctrl-C inside it is not swallowed.

    Returns its result, or raises ``KeyboardInterrupt`` if SIGINT arrived during the call, also when
    the callee caught the exception and returned normally (as CasADi/IPOPT do).
    """
    with handling_interrupts():
        try:
            out = fun(*args, **kwargs)
        except Exception:
            check_interrupt()  # the callee turned the interrupt into an error: it is an interrupt
            raise
        check_interrupt()
    return out
