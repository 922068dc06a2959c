"""Atomic file output: nothing half-written is ever left behind.

Files are written to a temporary sibling and moved into place with
``os.replace``; whole output folders are assembled in a temporary sibling
folder and swapped in at the end (:func:`atomic_directory`).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["OutputError", "atomic_directory", "check_writable", "json_default", "write_json", "write_text"]


class OutputError(OSError):
    """An output location cannot be created or written."""


def check_writable(directory: str | Path, *, what: str = "output directory") -> Path:
    """Create ``directory`` (and parents) and check that it is writable.

    Raises
    ------
    OutputError
        With a one-line message naming the directory and the reason.
    """
    path = Path(directory)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {what} {str(path)!r}: {exc.strerror or exc}") from None
    if not path.is_dir():
        raise OutputError(f"{what} {str(path)!r} is not a directory")
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {str(path)!r} is not writable")
    try:
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-"):
            pass
    except OSError as exc:
        raise OutputError(f"{what} {str(path)!r} is not writable: {exc.strerror or exc}") from None
    return path


def json_default(obj: Any) -> Any:
    """``json.dumps`` hook for numpy scalars and arrays."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__}")


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` atomically to ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented, key-sorted JSON, atomically."""
    return write_text(path, json.dumps(data, indent=2, sort_keys=True, default=json_default) + "\n")


@contextmanager
def atomic_directory(target: str | Path) -> Iterator[Path]:
    """Build a folder in a temporary sibling and swap it in only on success.

    On an exception (or interruption) the temporary folder is removed and an
    existing ``target`` is left untouched.
    """
    target = Path(target)
    parent = check_writable(target.parent if str(target.parent) else Path("."), what="parent directory")
    tmp = Path(tempfile.mkdtemp(dir=parent, prefix=f".{target.name}.partial-"))
    try:
        yield tmp
        old = None
        if target.exists():
            old = parent / f".{target.name}.old-{os.getpid()}"
            os.replace(target, old)
        os.replace(tmp, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
