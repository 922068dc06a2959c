"""Output folders symheli owns: written atomically, replaced only where symheli can prove it wrote them.

This module is *the* API for writing outputs. Two ways to write a folder:

* :func:`output_directory` — "write an output folder I own", whole: the
  folder is assembled in a hidden sibling (``.NAME.partial-PID-XXXX``) and
  swapped in only when complete. On Linux the swap is
  ``renameat2(RENAME_EXCHANGE)``: at every instant either the previous or the
  new folder is at ``NAME``, never neither; elsewhere two renames are used and
  a run killed between them is recovered by the next one.
* :func:`claim_directory` + :func:`append_line` / :func:`write_owned` /
  :func:`record_owned` — "append into an output folder I own" (a sweep that
  adds rows and can ``--resume``). The claim holds a lock
  (``.symheli-lock``, ``flock``) until :func:`release_directory` or the end
  of the process, so two processes never write one folder.

Ownership is by content, never by name or pattern. Every folder symheli
writes carries a manifest ``.symheli-output.json`` (format
:data:`MARKER_FORMAT`) that records, for every file symheli wrote, its
SHA-256 and size, and the command kind that owns the folder. symheli deletes
or replaces a file only if its current bytes are the recorded ones, and a
folder only if *every* entry in it is accounted for:

* a file whose bytes match its record (an appended file also matches its
  record before the last append, and a last append cut by a kill is
  truncated back to it);
* a declared build product (exact names, e.g. ``libNAME.a`` of
  ``symheli codegen``) that is a regular file holding an ELF object or an
  ``ar`` archive;
* a temporary file of symheli's announced in the manifest *before* it was
  created (unique name per process, created with ``O_EXCL``) by a process
  that is gone;
* a folder that is listed, or holds a listed entry.

Anything else — a user's file, an edited or truncated file, a symbolic link,
a FIFO — makes the folder foreign: it is refused with :class:`OutputError`
(one line naming the entry) and nothing in it is touched. A folder written
by one command kind (``simulate``, ``report``, ``sweep`` …) is refused by
another. The swap leaves no window between the check and the replacement:
the new folder is exchanged in first, the previous folder's contents are
then verified, and if they fail (someone added a file meanwhile) the
exchange is undone; verified files are deleted one by one (never
``rmtree``).

Leftovers of killed runs (``.NAME.partial-*``, ``.NAME.old-*``) carry the
manifest; the next run on ``NAME`` removes those whose process is gone and
whose every entry is accounted for (or restores an ``.old`` folder if
``NAME`` itself is missing); anything else is left alone.

Files symheli *reads* (scenario files, manifests, sidecars, a sweep's
``sweep.json`` and ``table.csv``) are opened only if they are regular files
(a FIFO or a device is refused without blocking), and their size is checked
before reading (:func:`read_regular_file`).

Permissions follow the user's umask (folders ``0o777 & ~umask``, files
``0o666 & ~umask``), like any other tool.

JSON is strict everywhere (:func:`dumps_json`): non-finite floats become
``null``, never the non-standard tokens ``NaN``/``Infinity``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import hashlib
import json
import math
import os
import stat
import tempfile
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "LOCK",
    "MARKER",
    "MARKER_FORMAT",
    "OutputError",
    "append_line",
    "atomic_directory",
    "check_output_target",
    "check_writable",
    "claim_directory",
    "dumps_json",
    "json_default",
    "output_directory",
    "owned_temp",
    "read_lines",
    "read_owned",
    "read_regular_file",
    "record_owned",
    "release_directory",
    "sha256_file",
    "strict_json",
    "write_json",
    "write_owned",
    "write_text",
]

MARKER = ".symheli-output.json"
"""File name of the manifest that marks a folder as symheli's output."""

MARKER_FORMAT = "symheli-output/2"
"""Format tag inside the manifest (version 2: a digest per file, the owning command)."""

LOCK = ".symheli-lock"
"""Lock file of a claimed (append) folder; held with ``flock`` while a process writes the folder."""

_MAX_NAME = 200  # bytes of a folder name: NAME_MAX (255) minus room for ".NAME.partial-PID-XXXXXXXX"
_MAX_MANIFEST = 16 << 20  # a manifest larger than this is not symheli's
_ELF, _AR = b"\x7fELF", b"!<arch>\n"


class OutputError(OSError):
    """An output location cannot be created, written, or is not symheli's to replace."""


# --------------------------------------------------------------------------- umask
def _umask() -> int:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # not thread-safe, only where /proc is missing
    os.umask(mask)
    return mask


def _dir_mode() -> int:
    return 0o777 & ~_umask()


def _file_mode() -> int:
    return 0o666 & ~_umask()


# ---------------------------------------------------------------------------- JSON
def strict_json(obj: Any) -> Any:
    """Return ``obj`` with numpy types made plain and every non-finite float replaced by ``None``."""
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, np.generic):
        return strict_json(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def json_default(obj: Any) -> Any:
    """``json.dumps`` hook for numpy scalars and arrays (prefer :func:`dumps_json`)."""
    if isinstance(obj, (np.ndarray, np.generic, Path)):
        return strict_json(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__}")


def dumps_json(data: Any, **kwargs: Any) -> str:
    """Strict JSON text of ``data``: numpy converted, NaN/±inf written as ``null``.

    Keyword arguments go to :func:`json.dumps` (``indent``, ``sort_keys``, …).
    """
    return json.dumps(strict_json(data), allow_nan=False, default=json_default, **kwargs)


# ------------------------------------------------------------------ plain writing
def _one_line(exc: OSError) -> str:
    return exc.strerror or str(exc).splitlines()[0]


def check_writable(directory: str | Path, *, what: str = "output directory") -> Path:
    """Create ``directory`` (and parents) and check that it is writable.

    Raises
    ------
    OutputError
        With a one-line message naming the directory and the reason.
    """
    path = Path(directory)
    if path.is_symlink() and not path.is_dir():
        raise OutputError(f"{what} {str(path)!r} is a dangling symbolic link")
    if path.exists() and not path.is_dir():
        raise OutputError(f"{what} {str(path)!r} is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {what} {str(path)!r}: {_one_line(exc)}") from None
    if not path.is_dir():
        raise OutputError(f"{what} {str(path)!r} is not a directory")
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {str(path)!r} is not writable")
    try:
        with tempfile.NamedTemporaryFile(dir=path, prefix=f".symheli-probe-{os.getpid()}-"):
            pass
    except OSError as exc:
        raise OutputError(f"{what} {str(path)!r} is not writable: {_one_line(exc)}") from None
    return path


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    return "not a regular file"


def _size_text(n: int) -> str:
    if n % 1_000_000 == 0:
        return f"{n // 1_000_000} MB"
    return f"{n} bytes"


_OPEN_READ = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOCTTY", 0)
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


def read_regular_file(
    path: str | Path,
    *,
    limit: int,
    what: str = "file",
    error: type[Exception] = OutputError,
    follow_symlinks: bool = True,
) -> bytes:
    """The bytes of ``path`` if it is a regular file of at most ``limit`` bytes; else raise ``error``.

    The file is opened without blocking (a FIFO is refused, never waited on) and checked on the open
    descriptor (``fstat``: no race with a swap); its size is checked before reading and at most
    ``limit + 1`` bytes are read (a symlink to ``/dev/zero`` is a character device: refused at once).
    With ``follow_symlinks=False`` a symbolic link itself is refused. The message is one line naming
    ``what``, the path and the reason.
    """
    shown = str(path)
    flags = _OPEN_READ | (0 if follow_symlinks else _NOFOLLOW)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        if exc.errno == errno.ELOOP and not follow_symlinks:
            raise error(f"{what} {shown!r} is a symbolic link; refusing to follow it") from None
        raise error(f"cannot read {what} {shown!r}: {_one_line(exc)}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"cannot read {what} {shown!r}: it is {_kind(st.st_mode)}, not a regular file")
        if st.st_size > limit:
            raise error(f"{what} {shown!r} is larger than {_size_text(limit)} ({st.st_size} bytes)")
        chunks: list[bytes] = []
        total = 0
        while True:
            try:
                block = os.read(fd, min(1 << 20, limit + 1 - total))
            except OSError as exc:
                raise error(f"cannot read {what} {shown!r}: {_one_line(exc)}") from None
            if not block:
                break
            chunks.append(block)
            total += len(block)
            if total > limit:
                raise error(f"{what} {shown!r} is larger than {_size_text(limit)} (it grew while being read)")
        return b"".join(chunks)
    finally:
        os.close(fd)


def _new_temp_name(path: Path) -> Path:
    """A temporary sibling name unique to this process: ``.NAME.PID-RANDOM.symheli-tmp``."""
    return path.with_name(f".{path.name[:80]}.{os.getpid()}-{os.urandom(4).hex()}.symheli-tmp")


def _create_exclusive(path: Path) -> int:
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | getattr(os, "O_CLOEXEC", 0), 0o600)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


@contextmanager
def owned_temp(path: str | Path) -> Iterator[Path]:
    """A temporary name to write ``path`` through; renamed onto ``path`` when the block succeeds.

    Usage (for files written by other libraries, e.g. ``fig.savefig`` or ``np.savez``)::

        with owned_temp(out / "plot.png") as tmp:
            fig.savefig(tmp, format="png")

    The temporary name is unique to this process and created empty with ``O_EXCL`` (so it was
    symheli's); inside a folder symheli is writing (:func:`output_directory`, :func:`claim_directory`)
    it is announced in the manifest first, and the finished file's digest is recorded after the
    rename. On an exception the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    tmp = _new_temp_name(path)
    session = _session_for(path)
    if session is not None:
        session.announce(tmp)
    try:
        os.close(_create_exclusive(tmp))
        yield tmp
        os.chmod(tmp, _file_mode())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if session is not None:
            session.forget(tmp)
        raise
    if session is not None:
        session.record(path, pending=tmp)


def _write_bytes(path: Path, data: bytes) -> Path:
    with owned_temp(path) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC | _NOFOLLOW)
        try:
            _write_all(fd, data)
        finally:
            os.close(fd)
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` atomically to ``path`` (unique temporary sibling, then ``os.replace``).

    The file gets mode ``0o666 & ~umask``. Inside a folder from :func:`output_directory` (or a claimed
    one) its digest is recorded in the manifest.
    """
    return _write_bytes(Path(path), text.encode("utf-8"))


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented, key-sorted, strict JSON (:func:`dumps_json`), atomically."""
    return write_text(path, dumps_json(data, indent=2, sort_keys=True) + "\n")


# ---------------------------------------------------------------------- digests
def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _hash_regular(path: Path, prefix: int | None = None) -> tuple[Any, int] | None:
    """(hasher, size) of the regular file ``path`` (not a link; of its first ``prefix`` bytes); None otherwise."""
    try:
        fd = os.open(path, _OPEN_READ | _NOFOLLOW)
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            return None
        h = hashlib.sha256()
        left = st.st_size if prefix is None else prefix
        size = 0
        while left > 0:
            block = os.read(fd, min(1 << 20, left))
            if not block:
                break
            h.update(block)
            size += len(block)
            left -= len(block)
        if prefix is None:
            rest = os.read(fd, 1 << 20)
            while rest:  # grew while hashed
                h.update(rest)
                size += len(rest)
                rest = os.read(fd, 1 << 20)
        return h, size
    except OSError:
        return None
    finally:
        os.close(fd)


def _magic(path: Path) -> bytes:
    try:
        fd = os.open(path, _OPEN_READ | _NOFOLLOW)
    except OSError:
        return b""
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return b""
        return os.read(fd, 8)
    except OSError:
        return b""
    finally:
        os.close(fd)


def _is_binary_product(path: Path) -> bool:
    head = _magic(path)
    return head.startswith(_ELF) or head.startswith(_AR)


# ---------------------------------------------------------------------- manifest
_HEX = set("0123456789abcdef")


def _valid_rel(rel: object) -> bool:
    if not isinstance(rel, str) or not rel or rel != rel.strip("/") or "\x00" in rel or rel.startswith("/"):
        return False
    parts = rel.split("/")
    return all(p not in ("", ".", "..") for p in parts) and rel != MARKER


def _valid_record(rec: object) -> bool:
    return (
        isinstance(rec, dict)
        and isinstance(rec.get("sha256"), str)
        and len(rec["sha256"]) == 64
        and set(rec["sha256"]) <= _HEX
        and isinstance(rec.get("size"), int)
        and not isinstance(rec.get("size"), bool)
        and rec["size"] >= 0
    )


def _parse_manifest(raw: bytes) -> tuple[dict | None, str]:
    """(manifest, "") if ``raw`` is a valid manifest of this format; else (None, reason)."""
    try:
        data = json.loads(raw.decode("utf-8"))
    except (ValueError, UnicodeDecodeError):
        return None, "damaged"
    if not isinstance(data, dict):
        return None, "damaged"
    if data.get("format") == "symheli-output/1":
        return None, "legacy"
    if data.get("format") != MARKER_FORMAT:
        return None, "foreign"
    files, dirs = data.get("files"), data.get("dirs", [])
    products, pending = data.get("products", []), data.get("pending", {})
    command = data.get("command")
    ok = (
        isinstance(files, dict)
        and all(_valid_rel(k) and _valid_record(r) for k, r in files.items())
        and all(_valid_record(r["previous"]) for r in files.values() if "previous" in r)
        and isinstance(dirs, list)
        and all(_valid_rel(d) for d in dirs)
        and isinstance(products, list)
        and all(_valid_rel(p) for p in products)
        and isinstance(pending, dict)
        and all(_valid_rel(k) and isinstance(v, int) and not isinstance(v, bool) for k, v in pending.items())
        and (command is None or isinstance(command, str))
        and (data.get("next") is None or (_valid_rel(data["next"]) and "/" not in data["next"]))
        and data.get("state") in ("partial", "complete", "append")
    )
    if not ok:
        return None, "damaged"
    data.setdefault("dirs", [])
    data.setdefault("products", [])
    data.setdefault("pending", {})
    return data, ""


def _read_manifest(folder: Path) -> tuple[dict | None, str]:
    """The folder's manifest (or None and why: "missing", "damaged", "legacy", "foreign")."""
    p = folder / MARKER
    try:
        st = os.lstat(p)
    except OSError:
        return None, "missing"
    if not stat.S_ISREG(st.st_mode):
        return None, "damaged"
    try:
        raw = read_regular_file(p, limit=_MAX_MANIFEST, what="manifest", follow_symlinks=False)
    except OutputError:
        return None, "damaged"
    return _parse_manifest(raw)


def _read_marker(folder: Path) -> dict | None:
    """The folder's manifest if it is a valid symheli manifest, else None."""
    return _read_manifest(folder)[0]


def _command_text(command: str | None) -> str:
    return f"`symheli {command}`" if command else "a symheli program that is not a command"


class _Session:
    """A folder this process writes (a partial folder or a claimed one) and its manifest in memory."""

    def __init__(self, root: Path, data: dict, *, durable: bool) -> None:
        self.root = root
        self.data = data
        self.durable = durable  # fsync the manifest (append folders: they outlive a crash)
        self.lock_fd: int | None = None
        self.hashers: dict[str, Any] = {}
        self.mutex = threading.RLock()

    def rel(self, path: Path) -> str:
        return Path(os.path.abspath(path)).relative_to(self.root).as_posix()

    def save(self) -> None:
        """Write the manifest atomically through the temporary name the manifest on disk announced."""
        with self.mutex:
            target = self.root / MARKER
            current = self.data.get("next")
            self.data["next"] = f".symheli-output.{os.getpid()}-{os.urandom(4).hex()}.symheli-tmp"
            payload = (dumps_json(self.data, indent=1, sort_keys=True) + "\n").encode()
            if current is None or not os.path.lexists(target):
                tmp = self.root / f".symheli-output.first-{os.getpid()}-{os.urandom(4).hex()}.symheli-tmp"
            else:
                tmp = self.root / current
                _unlink_regular(tmp)  # a killed manifest write of ours (announced by the manifest in place)
            fd = _create_exclusive(tmp)
            try:
                _write_all(fd, payload)
                os.fchmod(fd, _file_mode())
                if self.durable:
                    os.fsync(fd)
            except BaseException:
                os.close(fd)
                _unlink_regular(tmp)
                raise
            os.close(fd)
            try:
                os.replace(tmp, target)
            except BaseException:
                _unlink_regular(tmp)
                raise

    def announce(self, tmp: Path) -> None:
        with self.mutex:
            self.data["pending"][self.rel(tmp)] = os.getpid()
            self.save()

    def forget(self, tmp: Path) -> None:
        with self.mutex:
            self.data["pending"].pop(self.rel(tmp), None)
            try:
                self.save()
            except OSError:
                pass

    def record(self, path: Path, *, pending: Path | None = None, digest: tuple[Any, int] | None = None) -> None:
        """Record the current bytes of ``path`` (a regular file) as symheli's."""
        with self.mutex:
            rel = self.rel(path)
            got = digest if digest is not None else _hash_regular(path)
            if got is None:
                raise OutputError(f"{str(path)!r} is not a regular file; symheli cannot record it")
            h, size = got
            self.data["files"][rel] = {"sha256": h.hexdigest(), "size": size}
            self.hashers[rel] = h
            if pending is not None:
                self.data["pending"].pop(self.rel(pending), None)
            parent = str(Path(rel).parent)
            while parent not in (".", ""):
                if parent not in self.data["dirs"]:
                    self.data["dirs"].append(parent)
                parent = str(Path(parent).parent)
            self.data["dirs"].sort()
            self.save()


_ACTIVE: dict[str, _Session] = {}
_ACTIVE_MUTEX = threading.RLock()


def _session_for(path: Path) -> _Session | None:
    if not _ACTIVE:
        return None
    p = Path(os.path.abspath(path)).parent
    with _ACTIVE_MUTEX:
        while True:
            s = _ACTIVE.get(str(p))
            if s is not None:
                return s
            if p.parent == p:
                return None
            p = p.parent


def _unlink_regular(path: Path) -> bool:
    """Remove ``path`` if it is a regular file (never a link target or a folder)."""
    try:
        if stat.S_ISREG(os.lstat(path).st_mode):
            os.unlink(path)
            return True
    except OSError:
        pass
    return False


# ---------------------------------------------------------------------- ownership
def _scan(folder: Path) -> list[tuple[str, int]]:
    """(relative path, lstat mode) of every entry below ``folder``; links are not followed."""
    out: list[tuple[str, int]] = []
    for root, dirs, files in os.walk(folder, followlinks=False):
        rel_root = Path(root).relative_to(folder)
        for name in dirs + files:
            p = Path(root) / name
            try:
                mode = os.lstat(p).st_mode
            except OSError:
                continue
            out.append(((rel_root / name).as_posix(), mode))
    return sorted(out)


def _account(folder: Path, m: dict, *, stale: bool, tails: bool = False) -> tuple[str | None, dict]:
    """Account for every entry of ``folder`` with its manifest ``m``; return (reason it is not ours, plan).

    ``stale``: announced temporary files are removable (their writer is gone or is this process).
    ``tails``: an appended file cut inside its last append (a killed run) is accepted, to be truncated.
    The plan lists what may be removed: verified files, products, temporary files, folders, truncations.
    """
    files, products, pending = m["files"], set(m["products"]), m["pending"]
    listed_dirs = set(m["dirs"])
    plan: dict[str, list] = {"files": [], "temps": [], "dirs": [], "truncate": []}
    children: set[str] = set()
    dirs_seen: list[str] = []
    for rel, mode in _scan(folder):
        if rel == MARKER:
            continue
        parent = str(Path(rel).parent)
        if parent != ".":
            children.add(parent)
        p = folder / rel
        if stat.S_ISDIR(mode):
            dirs_seen.append(rel)
            continue
        if not stat.S_ISREG(mode):
            return f"holds {rel!r} ({_kind(mode)}), which symheli did not write; move it away", plan
        if rel in files:
            rec = files[rel]
            got = _hash_regular(p)
            if got is not None and got[0].hexdigest() == rec["sha256"] and got[1] == rec["size"]:
                plan["files"].append(rel)
                continue
            prev = rec.get("previous")
            if got is not None and prev is not None and got[1] == prev["size"]:
                if got[0].hexdigest() == prev["sha256"]:  # the last append never reached the file
                    plan["files"].append(rel)
                    plan["truncate"].append((rel, prev["size"]))
                    continue
            if tails and got is not None and prev is not None and prev["size"] < got[1] < rec["size"]:
                head = _hash_regular(p, prefix=prev["size"])
                if head is not None and head[0].hexdigest() == prev["sha256"]:  # a last append cut by a kill
                    plan["files"].append(rel)
                    plan["truncate"].append((rel, prev["size"]))
                    continue
            if rel in products and _is_binary_product(p):
                plan["files"].append(rel)
                continue
            return f"holds {rel!r}, changed since symheli wrote it; move it away to regenerate", plan
        if rel in products and _is_binary_product(p):
            plan["files"].append(rel)
            continue
        announced = rel in pending or rel == m.get("next")
        if announced:
            pid = pending.get(rel, os.getpid())
            if stale or not _pid_alive(pid) or pid == os.getpid():
                plan["temps"].append(rel)
                continue
            return f"is being written by another symheli process (pid {pid}); wait for it to finish", plan
        return f"holds {rel!r}, which symheli did not write; move it away or choose another folder", plan
    for rel in dirs_seen:
        if rel not in listed_dirs and rel not in children:
            return f"holds the folder {rel!r}, which symheli did not create; move it away", plan
        plan["dirs"].append(rel)
    return None, plan


def _ownership(folder: Path, command: str | None, *, check_command: bool = True) -> tuple[dict | None, str | None]:
    """(manifest, None) if symheli may replace ``folder`` (empty: ({}, None)); else (None, reason)."""
    try:
        names = os.listdir(folder)
    except OSError as exc:
        return None, f"cannot be read: {_one_line(exc)}"
    if not names:
        return {}, None
    m, why = _read_manifest(folder)
    if m is None:
        if why == "legacy":
            return None, (
                f"was written by an older symheli (manifest without digests: {MARKER}); "
                "move it away or choose another folder"
            )
        shown = sorted(n for n in names if n != MARKER)[:1] or [MARKER]
        return None, f"holds files symheli did not write (e.g. {shown[0]!r}); choose a new or empty folder"
    if check_command and m.get("command") != command:
        return None, (
            f"was written by {_command_text(m.get('command'))}, not by {_command_text(command)}; "
            "choose another folder"
        )
    if _lock_held(folder):
        return None, "is being written by another symheli process (its lock is held); wait for it or choose another"
    reason, _ = _account(folder, m, stale=True, tails=True)
    if reason is not None:
        return None, reason
    return m, None


def _is_ours(folder: Path, command: str | None = None) -> tuple[bool, str]:
    """(True, "") if symheli may replace ``folder``; else (False, reason)."""
    _, reason = _ownership(folder, command)
    return reason is None, reason or ""


def _remove_accounted(folder: Path, m: dict, plan: dict) -> bool:
    """Delete what ``plan`` proved symheli's, re-checking each file's bytes just before; True if ``folder`` is gone.

    Never ``rmtree``: a file that changed, or appeared, since the check stays, and so do its folders.
    """
    files, products = m.get("files", {}), set(m.get("products", []))
    for rel in plan["files"]:
        p = folder / rel
        rec = files.get(rel)
        got = _hash_regular(p)
        ok = got is not None and rec is not None and got[0].hexdigest() == rec["sha256"] and got[1] == rec["size"]
        prev = rec.get("previous") if rec else None
        if not ok and got is not None and prev is not None:
            if got[1] == prev["size"] and got[0].hexdigest() == prev["sha256"]:
                ok = True
            elif prev["size"] < got[1] < rec["size"]:
                head = _hash_regular(p, prefix=prev["size"])
                ok = head is not None and head[0].hexdigest() == prev["sha256"]
        if not ok and rel in products:
            ok = _is_binary_product(p)
        if ok:
            _unlink_regular(p)
    for rel in plan["temps"]:
        _unlink_regular(folder / rel)
    for rel in sorted(plan["dirs"], key=lambda r: r.count("/"), reverse=True):
        try:
            os.rmdir(folder / rel)
        except OSError:
            pass
    try:
        left = os.listdir(folder)
    except OSError:
        return False
    if left == [MARKER]:
        _unlink_regular(folder / MARKER)
        left = []
    if not left:
        try:
            os.rmdir(folder)
            return True
        except OSError:
            return False
    return False


def _split(target: str | Path, what: str) -> tuple[Path, Path]:
    if str(target) == "":
        raise OutputError(f"{what} must not be empty")
    raw = Path(target)
    absolute = Path(os.path.abspath(raw))
    if absolute.parent == absolute:
        raise OutputError(f"{what} {str(raw)!r} is the root directory; refusing to replace it")
    cwd = Path.cwd()
    if absolute == cwd or absolute in cwd.parents:
        raise OutputError(f"{what} {str(raw)!r} is the current directory or one of its parents; refusing to replace it")
    if absolute.name in (".", ".."):
        raise OutputError(f"{what} {str(raw)!r} is not a folder name")
    if len(os.fsencode(absolute.name)) > _MAX_NAME:
        raise OutputError(
            f"{what} name is {len(os.fsencode(absolute.name))} bytes long; the limit is {_MAX_NAME} "
            "(file systems allow 255, symheli needs room for its temporary sibling)"
        )
    return absolute.parent, absolute


def check_output_target(target: str | Path, *, what: str = "output folder", command: str | None = None) -> Path:
    """Check, before any work, that symheli may write the folder ``target``; return it.

    Allowed: a missing path (its parent is created), an empty folder, or a folder whose manifest
    accounts for every entry (see the module docstring) and names the same ``command``. Refused with
    :class:`OutputError`: a regular file, a symbolic link, a folder with other or changed contents, a
    folder of another command kind or being written by another process, an unwritable parent, a name
    too long for the file system. Leftovers of killed runs on the same folder are cleaned up (or, if
    the folder itself is missing, its previous version is restored).
    """
    parent, absolute = _split(target, what)
    shown = str(target)
    if parent.is_dir():
        _clean_leftovers(parent, absolute.name)
    if os.path.islink(absolute):
        raise OutputError(f"{what} {shown!r} is a symbolic link; refusing to replace it")
    if os.path.lexists(absolute):
        if not absolute.is_dir():
            raise OutputError(f"{what} {shown!r} is a file, not a folder symheli wrote; refusing to replace it")
        if str(absolute) not in _ACTIVE:  # a folder this process has claimed is checked by the claim
            _, reason = _ownership(absolute, command)
            if reason is not None:
                raise OutputError(f"{what} {shown!r} {reason}")
    try:
        check_writable(parent, what="parent folder")
    except OutputError as exc:
        raise OutputError(f"{what} {shown!r}: {exc}") from None
    return Path(target)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def _leftovers(parent: Path, name: str) -> list[tuple[Path, str, int, dict]]:
    """Hidden siblings ``.name.partial-PID-*`` / ``.name.old-PID-*`` that carry a valid manifest."""
    found = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return []
    for p in entries:
        for kind in ("partial", "old"):
            prefix = f".{name}.{kind}-"
            if not p.name.startswith(prefix):
                continue
            pid_text = p.name[len(prefix) :].split("-", 1)[0]
            try:
                is_dir = stat.S_ISDIR(os.lstat(p).st_mode)
            except OSError:
                continue
            if not (pid_text.isdigit() and is_dir):
                continue
            m = _read_marker(p)
            if m is None or (kind == "partial" and m.get("owner") != int(pid_text)):
                continue
            found.append((p, kind, int(pid_text), m))
    return found


def _clean_leftovers(parent: Path, name: str) -> None:
    """Remove (or, for a missing target, restore) what killed runs left, where every entry is accounted for."""
    target = parent / name
    for p, kind, pid, m in sorted(_leftovers(parent, name), key=lambda x: x[1]):  # "old" before "partial"
        if _pid_alive(pid):
            continue
        reason, plan = _account(p, m, stale=True)
        if reason is not None:
            continue  # something in it is not provably symheli's: left alone
        try:
            if kind == "old" and not os.path.lexists(target):
                os.rename(p, target)  # the fallback swap was killed between its two renames: restore
                continue
            _remove_accounted(p, m, plan)
        except OSError:
            pass  # a leftover we cannot remove is harmless (hidden, marked); the next run tries again


# -------------------------------------------------------------------- atomic swap
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _load_renameat2() -> Any:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_renameat2 = _load_renameat2()


def _exchange(a: Path, b: Path) -> bool:
    """Atomically exchange ``a`` and ``b`` (both exist); False if the system cannot."""
    if _renameat2 is None or os.environ.get("SYMHELI_NO_RENAME_EXCHANGE"):
        return False
    rc = _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _finish(session: _Session, products: Sequence[str]) -> None:
    """Record every file of the finished partial folder (also those other libraries wrote) as complete."""
    root, data = session.root, session.data
    for rel in list(data["pending"]):
        _unlink_regular(root / rel)  # a temporary file that was never renamed into place
    data["pending"] = {}
    for rel, mode in _scan(root):
        if rel == MARKER or rel == data.get("next"):
            continue
        if stat.S_ISDIR(mode):
            if rel not in data["dirs"]:
                data["dirs"].append(rel)
        elif stat.S_ISREG(mode):
            rec = data["files"].get(rel)
            got = _hash_regular(root / rel)
            if got is not None and (rec is None or rec["sha256"] != got[0].hexdigest() or rec["size"] != got[1]):
                data["files"][rel] = {"sha256": got[0].hexdigest(), "size": got[1]}
    data["files"] = {k: v for k, v in data["files"].items() if os.path.lexists(root / k)}
    data["dirs"] = sorted(set(data["dirs"]))
    data["products"] = sorted(products)
    data["state"] = "complete"
    data.pop("owner", None)
    session.save()


def _commit(session: _Session, target: Path, command: str | None, products: Sequence[str]) -> None:
    """Put the finished folder at ``target``; remove the previous one after verifying it was symheli's."""
    from .interrupt import check_interrupt

    check_interrupt()  # an interrupt recorded during the work never publishes its output
    tmp = session.root
    _finish(session, products)
    shown = str(target)
    if not os.path.lexists(target):
        try:
            os.rename(tmp, target)
        except OSError as exc:
            raise OutputError(f"output folder {shown!r} appeared while symheli was writing; not replaced") from exc
        return
    if not os.path.isdir(target) or os.path.islink(target):
        raise OutputError(f"output folder {shown!r} became a file while symheli was writing; not replaced")
    try:
        if not os.listdir(target):
            os.replace(tmp, target)  # rename(2) replaces an empty folder atomically, fails on a non-empty one
            return
    except OSError as exc:
        if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
            raise
    if _exchange(tmp, target):
        old, undo = tmp, lambda: _exchange(tmp, target)
    else:  # two renames; a kill in between leaves .NAME.old-PID-*, restored by the next run
        old = target.parent / f".{target.name}.old-{os.getpid()}-{os.urandom(3).hex()}"
        os.rename(target, old)
        os.rename(tmp, target)

        def undo() -> None:
            os.rename(target, tmp)
            os.rename(old, target)

    # the previous folder is now at `old`: verify it (nobody can reach it by its old name any more)
    m, reason = _ownership(old, command)
    if reason is not None:
        undo()  # someone put a file there while we worked: it goes back, untouched; ours is discarded
        raise OutputError(f"output folder {shown!r} {reason}")
    empty: dict[str, list] = {"files": [], "temps": [], "dirs": [], "truncate": []}
    _, plan = _account(old, m, stale=True, tails=True) if m else (None, empty)
    _remove_accounted(old, m or {}, plan)


def _check_products(products: Sequence[str]) -> list[str]:
    names = list(products)
    for pat in names:
        if not isinstance(pat, str) or not _valid_rel(pat) or any(c in pat for c in "*?[]"):
            raise ValueError(f"products must be exact relative file names inside the folder (no patterns); got {pat!r}")
    return names


@contextmanager
def output_directory(
    target: str | Path,
    *,
    what: str = "output folder",
    command: str | None = None,
    products: Sequence[str] = (),
    checksums: bool = True,
) -> Iterator[Path]:
    """Write an output folder symheli owns, whole and atomically.

    Usage::

        with output_directory(out, command="report") as tmp:
            write_json(tmp / "data.json", data)   # any files, any sub-folders
            save_figure(fig, tmp / "plot.png")

    The body writes into ``tmp``, a hidden sibling of ``target`` marked with the manifest from the
    start (files written through :func:`write_text`, :func:`write_json` or :func:`owned_temp` are
    recorded as they are finished; the rest when the body ends). On normal exit the manifest records
    every file's digest and ``tmp`` replaces ``target`` (atomic exchange; the previous folder is then
    verified and removed file by file, or the exchange is undone if it is no longer symheli's). On an
    exception or a Ctrl-C (also one that CasADi swallowed, see :mod:`symheli.interrupt`) ``tmp`` is
    removed and ``target`` is left exactly as it was.

    Parameters
    ----------
    target : str or Path
        The folder to (re)write.
    what : str
        How error messages name it.
    command : str, optional
        The command kind that owns the folder (``"simulate"``, ``"report"``, …); a folder of another
        kind is refused.
    products : sequence of str
        Exact relative names (no patterns) of files that programs run in the folder later make from
        its files, e.g. the targets of a generated Makefile. Such a file counts as symheli's only if
        it is a regular file holding an ELF object or an ``ar`` archive.
    checksums : bool
        Accepted for compatibility; digests are always recorded.

    Raises
    ------
    OutputError
        Before the body runs, if ``target`` is not symheli's to replace (see
        :func:`check_output_target`); at the end, if someone put files there meanwhile (the new
        output is then discarded and the previous folder left in place).
    """
    del checksums
    target = Path(target)
    names = _check_products(products)
    check_output_target(target, what=what, command=command)
    parent, absolute = _split(target, what)
    try:
        tmp = Path(tempfile.mkdtemp(dir=parent, prefix=f".{absolute.name}.partial-{os.getpid()}-"))
    except OSError as exc:
        raise OutputError(f"cannot create a folder next to {what} {str(target)!r}: {_one_line(exc)}") from None
    token = os.urandom(8).hex()
    data = {"format": MARKER_FORMAT, "state": "partial", "owner": os.getpid(), "token": token, "command": command,
            "files": {}, "dirs": [], "products": names, "pending": {}}  # fmt: skip
    session = _Session(tmp, data, durable=False)
    try:
        os.chmod(tmp, _dir_mode())
        session.save()
        with _ACTIVE_MUTEX:
            _ACTIVE[str(tmp)] = session
        yield tmp
        _fix_modes(tmp)
        with _ACTIVE_MUTEX:
            _ACTIVE.pop(str(tmp), None)
        _commit(session, absolute, command, names)
    except BaseException:
        with _ACTIVE_MUTEX:
            _ACTIVE.pop(str(tmp), None)
        if os.path.isdir(tmp) and not os.path.islink(tmp):
            m = _read_marker(tmp)
            if m is not None and m.get("token") == token:  # our unpublished folder (not a previous one swapped back)
                _finish_discard(tmp)
        raise


def _finish_discard(tmp: Path) -> None:
    """Remove an abandoned partial folder of this process: what it recorded, then what it wrote unrecorded."""
    # the folder was created by mkdtemp for this process and never published: everything in it is ours
    for rel, mode in sorted(_scan(tmp), key=lambda e: e[0].count("/"), reverse=True):
        p = tmp / rel
        try:
            if stat.S_ISDIR(mode):
                os.rmdir(p)
            else:
                os.unlink(p)
        except OSError:
            pass
    try:
        os.rmdir(tmp)
    except OSError:
        pass


atomic_directory = output_directory
"""Former name of :func:`output_directory` (kept for callers)."""


def _fix_modes(folder: Path) -> None:
    """Give files written by other libraries (numpy, matplotlib via temp files) umask modes."""
    dmode, fmode = _dir_mode(), _file_mode()
    for root, dirs, files in os.walk(folder):
        for d in dirs:
            p = os.path.join(root, d)
            if not os.path.islink(p):
                os.chmod(p, dmode)
        for f in files:
            p = os.path.join(root, f)
            if not os.path.islink(p) and (os.stat(p).st_mode & 0o777) in (0o600, 0o700):
                os.chmod(p, fmode)


# ------------------------------------------------------------------- append mode
def _lock_held(folder: Path) -> bool:
    """True if another process holds the folder's lock (``flock`` on ``.symheli-lock``)."""
    import fcntl

    if str(Path(os.path.abspath(folder))) in _ACTIVE:
        return False
    try:
        fd = os.open(folder / LOCK, _OPEN_READ | _NOFOLLOW)
    except OSError:
        return False
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return True
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def claim_directory(target: str | Path, *, what: str = "output folder", command: str | None = None) -> Path:
    """Append into an output folder symheli owns: create it, or check that it is symheli's; lock it.

    A missing or empty ``target`` is created and marked; a folder whose manifest accounts for every
    entry (and names the same ``command``) is accepted, after removing the temporary files of a
    killed run of symheli's and truncating an append it cut; anything else is refused with
    :class:`OutputError`. The folder's lock (``.symheli-lock``, ``flock``) is held by this process
    until :func:`release_directory` (or its exit): a second process claiming it is refused. Add files
    with :func:`append_line`, :func:`write_owned` and :func:`owned_temp`; read them back with
    :func:`read_owned` (their bytes are checked against the manifest).
    """
    import fcntl

    target = Path(target)
    _, absolute = _split(target, what)
    shown = str(target)
    if str(absolute) in _ACTIVE:
        return target
    check_output_target(target, what=what, command=command)
    created = False
    try:
        os.mkdir(absolute, _dir_mode())
        created = True
    except FileExistsError:
        pass
    except OSError as exc:
        raise OutputError(f"cannot create {what} {shown!r}: {_one_line(exc)}") from None
    lock_path = absolute / LOCK
    lock_existed = os.path.lexists(lock_path)
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NONBLOCK | _NOFOLLOW | getattr(os, "O_CLOEXEC", 0),
                     _file_mode())  # fmt: skip
    except OSError as exc:
        raise OutputError(f"{what} {shown!r}: cannot open its lock {LOCK}: {_one_line(exc)}") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OutputError(f"{what} {shown!r} holds {LOCK!r}, which is not a regular file; move it away")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise OutputError(
                f"{what} {shown!r} is being written by another symheli process (its lock is held); "
                "wait for it or choose another folder"
            ) from None
        m, _why = _read_manifest(absolute)
        if m is None:
            others = [n for n in os.listdir(absolute) if n != LOCK]
            if others:
                _, reason = _ownership(absolute, command)
                raise OutputError(f"{what} {shown!r} {reason}")
            m = {"format": MARKER_FORMAT, "state": "append", "command": command, "files": {}, "dirs": [],
                 "products": [], "pending": {}}  # fmt: skip
            plan: dict[str, list] = {"files": [], "temps": [], "dirs": [], "truncate": []}
        else:
            if m.get("command") != command:
                raise OutputError(
                    f"{what} {shown!r} was written by {_command_text(m.get('command'))}, not by "
                    f"{_command_text(command)}; choose another folder"
                )
            if not lock_existed and LOCK not in m["files"]:
                m["files"][LOCK] = {"sha256": hashlib.sha256(b"").hexdigest(), "size": 0}
            reason, plan = _account(absolute, m, stale=True, tails=True)
            if reason is not None:
                raise OutputError(f"{what} {shown!r} {reason}")
        session = _Session(absolute, m, durable=True)
        session.lock_fd = fd
        for rel in plan["temps"]:
            _unlink_regular(absolute / rel)
        for rel, size in plan["truncate"]:
            _truncate_regular(absolute / rel, size)
            m["files"][rel] = dict(m["files"][rel]["previous"])
        m["pending"] = {}
        m["state"] = "append"
        m["files"][LOCK] = {"sha256": hashlib.sha256(b"").hexdigest(), "size": 0}
        session.save()
        with _ACTIVE_MUTEX:
            _ACTIVE[str(absolute)] = session
    except BaseException:
        os.close(fd)
        if not lock_existed:
            _unlink_regular(lock_path)
        if created:
            try:
                os.rmdir(absolute)
            except OSError:
                pass
        raise
    return target


def release_directory(target: str | Path) -> None:
    """Release the lock of a folder this process claimed (:func:`claim_directory`)."""
    key = os.path.abspath(target)
    with _ACTIVE_MUTEX:
        session = _ACTIVE.pop(key, None)
    if session is not None and session.lock_fd is not None:
        os.close(session.lock_fd)


def _truncate_regular(path: Path, size: int) -> None:
    fd = os.open(path, os.O_WRONLY | _NOFOLLOW)
    try:
        if stat.S_ISREG(os.fstat(fd).st_mode):
            os.ftruncate(fd, size)
            os.fsync(fd)
    finally:
        os.close(fd)


def _claimed(folder: str | Path) -> _Session:
    key = os.path.abspath(folder)
    s = _ACTIVE.get(key)
    if s is None or s.lock_fd is None:
        raise OutputError(f"output folder {str(folder)!r} is not claimed by this process; use claim_directory")
    return s


def _owned_path(folder: str | Path, name: str) -> Path:
    if not _valid_rel(name) or name == LOCK or (os.sep != "/" and os.sep in name):
        raise OutputError(f"file name {name!r} must be a relative path inside the output folder")
    return Path(os.path.abspath(folder)) / name


def _check_inside(session: _Session, path: Path) -> None:
    """Refuse a path whose folders inside the claimed folder are links or not folders (nothing points outside)."""
    p = path.parent
    while p != session.root:
        try:
            mode = os.lstat(p).st_mode
        except FileNotFoundError:
            p = p.parent
            continue
        if not stat.S_ISDIR(mode):
            raise OutputError(f"{str(p)!r} inside the output folder is {_kind(mode)}; refusing to write through it")
        p = p.parent


def write_owned(folder: str | Path, name: str, text: str | bytes) -> Path:
    """Write (or replace) the file ``name`` of a claimed folder atomically; its digest is recorded."""
    session = _claimed(folder)
    path = _owned_path(folder, name)
    _check_inside(session, path)
    if os.path.lexists(path) and session.rel(path) not in session.data["files"]:
        raise OutputError(f"{str(path)!r} was not written by symheli; refusing to replace it")
    if not path.parent.exists():
        path.parent.mkdir(parents=True, mode=_dir_mode())
    return _write_bytes(path, text.encode("utf-8") if isinstance(text, str) else bytes(text))


def record_owned(folder: str | Path, name: str) -> Path:
    """Record the current bytes of ``name`` (written by another library into a claimed folder) as symheli's."""
    session = _claimed(folder)
    path = _owned_path(folder, name)
    session.record(path)
    return path


_register = record_owned  # former name


def append_bytes(folder: str | Path, name: str, data: bytes) -> Path:
    """Append ``data`` to the file ``name`` of a claimed folder (created if new), fsync'd; digest recorded.

    The manifest records the new digest *before* the write, keeping the previous one: a run killed
    during the write leaves a file whose bytes are the previous ones plus part of ``data``, which the
    next :func:`claim_directory` truncates back (nothing else is ever truncated).
    """
    session = _claimed(folder)
    path = _owned_path(folder, name)
    _check_inside(session, path)
    with session.mutex:
        rel = session.rel(path)
        rec = session.data["files"].get(rel)
        if rec is None:
            if os.path.lexists(path):
                raise OutputError(f"{str(path)!r} was not written by symheli; refusing to append to it")
            h, size = hashlib.sha256(), 0
        else:
            h = session.hashers.get(rel)
            if h is None or h.hexdigest() != rec["sha256"]:
                got = _hash_regular(path)
                if got is None or got[0].hexdigest() != rec["sha256"] or got[1] != rec["size"]:
                    raise OutputError(f"{str(path)!r} changed since symheli wrote it; refusing to append to it")
                h = got[0]
            size = rec["size"]
        new = h.copy()
        new.update(data)
        session.data["files"][rel] = {"sha256": new.hexdigest(), "size": size + len(data),
                                      "previous": {"sha256": h.hexdigest(), "size": size}}  # fmt: skip
        session.save()
        if not path.parent.exists():
            path.parent.mkdir(parents=True, mode=_dir_mode())
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | _NOFOLLOW | getattr(os, "O_CLOEXEC", 0),
                     _file_mode())  # fmt: skip
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode) or st.st_size != size:
                raise OutputError(f"{str(path)!r} changed since symheli wrote it; refusing to append to it")
            _write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        session.hashers[rel] = new
    return path


def append_line(folder: str | Path, name: str, line: str) -> Path:
    """Append one line (a newline is added) to the file ``name`` of a claimed folder; see :func:`append_bytes`."""
    if "\n" in line or "\r" in line:
        raise ValueError(f"line must not contain a newline; got {line[:60]!r}")
    return append_bytes(folder, name, (line + "\n").encode("utf-8"))


def read_owned(folder: str | Path, name: str, *, limit: int = 1 << 30, what: str | None = None) -> bytes | None:
    """The bytes of ``name`` in a claimed folder, checked against its recorded digest (None if absent).

    Raises
    ------
    OutputError
        If the file is not a regular file, is larger than ``limit``, or its bytes are not those symheli
        recorded (edited, truncated, replaced by a link).
    """
    session = _claimed(folder)
    path = _owned_path(folder, name)
    _check_inside(session, path)
    shown = what or str(path)
    rel = session.rel(path)
    rec = session.data["files"].get(rel)
    if rec is None:
        if os.path.lexists(path):
            raise OutputError(f"{shown!r} was not written by symheli; refusing to read it")
        return None
    if not os.path.lexists(path):
        return None
    data = read_regular_file(path, limit=limit, what="file", follow_symlinks=False)
    if hashlib.sha256(data).hexdigest() != rec["sha256"] or len(data) != rec["size"]:
        raise OutputError(f"{shown!r} changed since symheli wrote it; move the folder away or start a new one")
    return data


def read_lines(folder: str | Path, name: str) -> list[str]:
    """The lines of an appended file of a claimed folder (bytes checked against the manifest)."""
    data = read_owned(folder, name)
    if data is None:
        return []
    keep = data.rfind(b"\n") + 1
    try:
        return data[:keep].decode("utf-8").splitlines()
    except UnicodeDecodeError as exc:
        raise OutputError(
            f"{str(Path(folder) / name)!r} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})"
        ) from None
