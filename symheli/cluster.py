"""Dask clusters for ``symheli sweep`` that never wait for ever, and that Ctrl-C stops in one line.

* :func:`check_scheduler_address` refuses a malformed ``--scheduler`` (empty, unknown scheme such as
  ``bogus://``, no or a bad port) before any work, in one line.
* :func:`connect` has a hard deadline (:data:`CONNECT_TIMEOUT`): for ``tcp://`` addresses it first
  checks that a Dask scheduler answers (a scheduler sends its handshake as soon as a client
  connects; a silent TCP listener never does), then creates the client in a helper thread it stops
  waiting for at the deadline. Dask's own ``timeout`` does not cover a listener that accepts the
  connection and stays silent.
* :func:`local_cluster` starts the worker processes with SIGINT ignored, so that Ctrl-C in a terminal
  (sent to the whole process group) reaches only symheli, which stops the cluster itself: no worker
  tracebacks.
* :data:`NO_WORKER_TIMEOUT`: how long a sweep waits while its cluster has no worker at all before it
  gives up (:class:`ClusterError`), keeping the finished rows (``--resume`` continues).

Both timeouts can be changed with the environment variables ``SYMHELI_CONNECT_TIMEOUT`` and
``SYMHELI_NO_WORKER_TIMEOUT`` (seconds), documented in docs/reliability.md.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import threading
import time
from typing import Any
from urllib.parse import urlsplit

from .errors import ParameterError

__all__ = [
    "CONNECT_TIMEOUT",
    "NO_WORKER_TIMEOUT",
    "ClusterError",
    "check_scheduler_address",
    "connect",
    "connect_timeout",
    "local_cluster",
    "no_worker_timeout",
    "wait_for_workers",
]

CONNECT_TIMEOUT = 10.0
"""Seconds within which a Dask scheduler must accept the client (default of ``SYMHELI_CONNECT_TIMEOUT``)."""

NO_WORKER_TIMEOUT = 60.0
"""Seconds a sweep waits while its cluster has no worker before it stops (``SYMHELI_NO_WORKER_TIMEOUT``)."""

_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")


class ClusterError(ConnectionError):
    """The Dask cluster cannot be reached, or has had no worker for too long (one line)."""


def _seconds(env: str, default: float) -> float:
    text = os.environ.get(env)
    if text is None or text == "":
        return default
    try:
        value = float(text)
    except ValueError:
        raise ParameterError(f"{env} must be a number of seconds; got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ParameterError(f"{env} must be a positive number of seconds; got {text!r}")
    return value


def connect_timeout() -> float:
    """The connection deadline [s]: ``SYMHELI_CONNECT_TIMEOUT`` or :data:`CONNECT_TIMEOUT`."""
    return _seconds("SYMHELI_CONNECT_TIMEOUT", CONNECT_TIMEOUT)


def no_worker_timeout() -> float:
    """How long [s] a sweep tolerates a cluster without workers: ``SYMHELI_NO_WORKER_TIMEOUT`` or the default."""
    return _seconds("SYMHELI_NO_WORKER_TIMEOUT", NO_WORKER_TIMEOUT)


def check_scheduler_address(address: object) -> str:
    """``address`` if it is a usable Dask scheduler address (``tcp://host:port``, ``host:port``, …).

    Raises
    ------
    ParameterError
        One line naming ``--scheduler``, what is expected and what was given.
    """
    expected = f"an address such as tcp://host:8786 (schemes: {', '.join(s + '://' for s in _SCHEMES)})"
    if not isinstance(address, str) or not address.strip():
        raise ParameterError(f"--scheduler must be {expected}; got {address!r}")
    text = address.strip()
    if any(c.isspace() for c in text) or not text.isprintable():
        raise ParameterError(f"--scheduler must be {expected}; got {address!r}")
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    if scheme not in _SCHEMES:
        raise ParameterError(f"--scheduler: unknown scheme {scheme + '://'!r}; expected {expected}; got {address!r}")
    if scheme in ("inproc", "ucx"):
        if not rest:
            raise ParameterError(f"--scheduler must be {expected}; got {address!r}")
        return text
    parts = urlsplit(f"//{rest}")
    try:
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None or not 0 < port < 65536 or parts.path not in ("", "/"):
        raise ParameterError(f"--scheduler must give a host and a port 1-65535, e.g. tcp://host:8786; got {address!r}")
    return text


def _probe_tcp(host: str, port: int, deadline: float, address: str) -> None:
    """A Dask scheduler sends its handshake at once; refuse anything that does not within the deadline."""
    try:
        sock = socket.create_connection((host, port), timeout=deadline)
    except OSError as exc:
        raise ParameterError(f"--scheduler: cannot connect to {address!r}: {exc.strerror or exc}") from None
    try:
        sock.settimeout(deadline)
        data = sock.recv(8)
    except TimeoutError:
        raise ParameterError(
            f"--scheduler: {address!r} accepted the connection but sent nothing within {deadline:g} s; "
            "it is not a Dask scheduler (or not answering)"
        ) from None
    except OSError as exc:
        raise ParameterError(f"--scheduler: cannot connect to {address!r}: {exc.strerror or exc}") from None
    finally:
        sock.close()
    if not data:
        raise ParameterError(f"--scheduler: {address!r} closed the connection; it is not a Dask scheduler")


def connect(address: str, *, timeout: float | None = None) -> Any:
    """A ``distributed.Client`` on the scheduler at ``address``, within a hard deadline.

    Raises
    ------
    ParameterError
        A malformed address (see :func:`check_scheduler_address`).
        Also when nothing answers as a Dask scheduler within ``timeout`` seconds (default
        :func:`connect_timeout`): the address is wrong (exit status 2 in the CLI).
    """
    address = check_scheduler_address(address)
    deadline = connect_timeout() if timeout is None else float(timeout)
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme == "tcp":
        parts = urlsplit(f"//{rest}")
        _probe_tcp(parts.hostname or "", int(parts.port or 0), deadline, address)
    box: dict[str, Any] = {}

    def make() -> None:
        from distributed import Client

        try:
            box["client"] = Client(address, timeout=f"{deadline}s")
        except BaseException as exc:  # reported by the caller's thread
            box["error"] = exc

    worker = threading.Thread(target=make, name="symheli-connect", daemon=True)
    worker.start()
    worker.join(deadline + 5.0)
    if worker.is_alive():
        raise ParameterError(f"--scheduler: no Dask scheduler answered at {address!r} within {deadline:g} s")
    if "error" in box:
        exc = box["error"]
        if isinstance(exc, KeyboardInterrupt):
            raise exc
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParameterError(f"--scheduler: cannot connect to {address!r}: {reason}") from None
    return box["client"]


def local_cluster(workers: int) -> tuple[Any, Any]:
    """(client, cluster): a new ``LocalCluster`` of ``workers`` single-threaded processes.

    The worker processes are started with SIGINT ignored (the disposition survives ``exec``, and
    Python then installs no ``KeyboardInterrupt`` handler): Ctrl-C stops symheli, which closes the
    cluster, instead of printing a traceback from every worker.
    """
    import logging

    from distributed import Client, LocalCluster

    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
            silence_logs=logging.CRITICAL,
        )  # fmt: skip
        client = Client(cluster)
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
    return client, cluster


def wait_for_workers(client: Any, address: str, timeout: float | None = None) -> None:
    """Return once the cluster has a worker; :class:`ClusterError` after ``timeout`` s without one."""
    limit = no_worker_timeout() if timeout is None else timeout
    t0 = time.monotonic()
    while True:
        try:
            n = len(client.scheduler_info().get("workers", {}))
        except Exception:  # the scheduler is going away: count it as no worker
            n = 0
        if n > 0:
            return
        if time.monotonic() - t0 > limit:
            raise ClusterError(
                f"the Dask cluster at {address!r} has had no worker for {limit:g} s; start workers "
                "(dask worker ADDRESS) and run again with --resume"
            )
        time.sleep(min(0.5, limit / 10))
