"""Output folders symheli owns: written atomically, replaced only if symheli wrote them.

This module is *the* API for writing outputs. Two ways to write a folder:

* :func:`output_directory` — "write an output folder I own", whole: the
  folder is assembled in a hidden sibling (``.NAME.partial-PID-XXXX``) and
  swapped in only when complete. The swap is atomic on Linux
  (``renameat2(RENAME_EXCHANGE)``): at every instant either the previous or
  the new folder is at ``NAME``, never neither. Elsewhere a two-rename
  fallback is used, and a run killed between the renames is *recovered* by
  the next one (the previous folder is renamed back).
* :func:`claim_directory` + :func:`append_line` / :func:`write_owned` —
  "append into an output folder I own" (e.g. a sweep that adds rows and can
  ``--resume``): the folder is created (or checked to be symheli's) and files
  are added to it one by one, each registered in the folder's manifest.

Ownership. Every folder symheli writes carries a manifest
``.symheli-output.json`` (format tag :data:`MARKER_FORMAT`, the list of
files symheli wrote). symheli replaces or appends to a folder only if it is
missing, empty, or carries that manifest and holds nothing else; anything
else — a folder with other files, a regular file, a symlink — is refused
with :class:`OutputError` (one line naming the path and the reason), and
never modified. symheli never deletes a file it did not create.

Two optional declarations in the manifest (used by ``symheli codegen``):
``products`` — glob patterns of files that programs run *inside* the folder
make from symheli's files (the generated Makefile's ``*.o``, ``libNAME.a``…);
they count as symheli's, so building in the folder does not make it foreign;
``sha256`` — the digest of every file symheli wrote (products excepted); a
listed file whose bytes changed is the user's edit, and the folder is refused
until it is moved away. See :func:`output_directory`.

Leftovers of killed runs (``.NAME.partial-*``, ``.NAME.old-*``) carry the
manifest too; the next run on the same ``NAME`` removes those whose process
is gone (or restores an ``.old`` folder if ``NAME`` itself is missing).

Permissions follow the user's umask (folders ``0o777 & ~umask``, files
``0o666 & ~umask``), like any other tool.

JSON is strict everywhere (:func:`dumps_json`): non-finite floats become
``null``, never the non-standard tokens ``NaN``/``Infinity``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import fnmatch
import hashlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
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
    "read_lines",
    "sha256_file",
    "strict_json",
    "write_json",
    "write_owned",
    "write_text",
]

MARKER = ".symheli-output.json"
"""File name of the manifest that marks a folder as symheli's output."""

MARKER_FORMAT = "symheli-output/1"
"""Format tag inside the manifest; a folder is symheli's only if its manifest carries it."""

_TMP_SUFFIX = ".symheli-tmp"
_MAX_NAME = 200  # bytes of a folder name: NAME_MAX (255) minus room for ".NAME.partial-PID-XXXXXXXX"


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
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-", suffix=_TMP_SUFFIX):
            pass
    except OSError as exc:
        raise OutputError(f"{what} {str(path)!r} is not writable: {_one_line(exc)}") from None
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` atomically to ``path`` (temporary sibling, then ``os.replace``).

    The file gets mode ``0o666 & ~umask``. Use it inside a folder from
    :func:`output_directory`; in a claimed folder use :func:`write_owned`.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=_TMP_SUFFIX)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fchmod(fh.fileno(), _file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented, key-sorted, strict JSON (:func:`dumps_json`), atomically."""
    return write_text(path, dumps_json(data, indent=2, sort_keys=True) + "\n")


# ---------------------------------------------------------------------- ownership
def _read_marker(folder: Path) -> dict | None:
    """The folder's manifest if it is a valid symheli manifest, else None."""
    p = folder / MARKER
    try:
        if p.is_symlink() or not p.is_file():
            return None
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(data, dict) or data.get("format") != MARKER_FORMAT or not isinstance(data.get("files"), list):
        return None
    return data


def _write_marker(folder: Path, files: list[str], state: str, extra: dict | None = None) -> None:
    data = {"format": MARKER_FORMAT, "state": state, "files": sorted(files), **(extra or {})}
    write_text(folder / MARKER, dumps_json(data, indent=1))


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _is_product(entry: str, patterns: Sequence[str]) -> bool:
    return any(fnmatch.fnmatchcase(entry, p) for p in patterns)


def _marker_products(marker: dict) -> list[str]:
    products = marker.get("products")
    return [p for p in products if isinstance(p, str)] if isinstance(products, list) else []


def _entries(folder: Path) -> list[str]:
    """Relative paths of everything below ``folder`` (files, links; folders only if empty)."""
    out = []
    for root, dirs, files in os.walk(folder, followlinks=False):
        rel = Path(root).relative_to(folder)
        for name in files + [d for d in dirs if os.path.islink(os.path.join(root, d))]:
            out.append(str(rel / name))
        if not dirs and not files and Path(root) != folder:
            out.append(str(rel) + os.sep)
    return sorted(out)


def _is_ours(folder: Path) -> tuple[bool, str]:
    """(True, "") if symheli may replace ``folder``; else (False, reason)."""
    try:
        names = os.listdir(folder)
    except OSError as exc:
        return False, f"cannot be read: {_one_line(exc)}"
    if not names:
        return True, ""
    marker = _read_marker(folder)
    if marker is None:
        shown = sorted(names)[0]
        return False, f"holds files symheli did not write (e.g. {shown!r}); choose a new or empty folder"
    listed = set(marker["files"]) | {MARKER}
    products = _marker_products(marker)
    foreign = [
        e
        for e in _entries(folder)
        if e not in listed and not e.endswith(_TMP_SUFFIX) and not (e != MARKER and _is_product(e, products))
    ]
    if foreign:
        return False, f"holds {foreign[0]!r}, which symheli did not write; move it away or choose another folder"
    sums = marker.get("sha256")
    for name, digest in sorted(sums.items()) if isinstance(sums, dict) else ():
        p = folder / str(name)
        if not os.path.lexists(p) or _is_product(str(name), products):
            continue  # deleted by the user (nothing to protect), or a build product (rebuilt at will)
        try:
            same = not p.is_symlink() and p.is_file() and sha256_file(p) == digest
        except OSError:
            same = False
        if not same:
            return False, f"holds {str(name)!r}, changed since symheli wrote it; move it away to regenerate"
    return True, ""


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


def check_output_target(target: str | Path, *, what: str = "output folder") -> Path:
    """Check, before any work, that symheli may write the folder ``target``; return it.

    Allowed: a missing path (its parent is created), an empty folder, or a
    folder carrying symheli's manifest and nothing else. Refused with
    :class:`OutputError`: a regular file, a symbolic link, a folder with
    other contents, an unwritable parent, a name too long for the file system.
    Leftovers of killed runs on the same folder are cleaned up (or, if the
    folder itself is missing, its previous version is restored).
    """
    parent, absolute = _split(target, what)
    shown = str(target)
    if parent.is_dir():
        _clean_leftovers(parent, absolute.name)
    if os.path.islink(absolute):
        raise OutputError(f"{what} {shown!r} is a symbolic link; refusing to replace it")
    if absolute.exists():
        if not absolute.is_dir():
            raise OutputError(f"{what} {shown!r} is a file, not a folder symheli wrote; refusing to replace it")
        ok, reason = _is_ours(absolute)
        if not ok:
            raise OutputError(f"{what} {shown!r} {reason}")
    try:
        check_writable(parent, what="parent folder")
    except OutputError as exc:
        raise OutputError(f"{what} {shown!r}: {exc}") from None
    return Path(target)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _leftovers(parent: Path, name: str) -> list[tuple[Path, str, int]]:
    """Hidden siblings ``.name.partial-PID-*`` / ``.name.old-PID-*`` that carry the marker."""
    found = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return []
    for p in entries:
        for kind in ("partial", "old"):
            prefix = f".{name}.{kind}-"
            if p.name.startswith(prefix):
                pid_text = p.name[len(prefix) :].split("-", 1)[0]
                if pid_text.isdigit() and p.is_dir() and not p.is_symlink() and _read_marker(p) is not None:
                    found.append((p, kind, int(pid_text)))
    return found


def _clean_leftovers(parent: Path, name: str) -> None:
    """Remove (or, for a missing target, restore) what killed runs left behind."""
    target = parent / name
    for p, kind, pid in sorted(_leftovers(parent, name), key=lambda x: x[1]):  # "old" before "partial"
        if _pid_alive(pid):
            continue
        try:
            if kind == "old" and not os.path.lexists(target):
                os.rename(p, target)  # the fallback swap was killed between its two renames: restore
                continue
            shutil.rmtree(p)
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


def _commit(tmp: Path, target: Path, products: Sequence[str] = (), checksums: bool = False) -> None:
    """Put the finished folder ``tmp`` at ``target``; remove what was there."""
    from .interrupt import check_interrupt

    check_interrupt()  # an interrupt recorded during the work never publishes its output
    files = [e for e in _entries(tmp) if e != MARKER]
    extra: dict[str, Any] = {}
    if products:
        extra["products"] = list(products)
    if checksums:
        extra["sha256"] = {
            e: sha256_file(tmp / e)
            for e in files
            if not e.endswith(os.sep) and not os.path.islink(tmp / e) and not _is_product(e, products)
        }
    _write_marker(tmp, files, state="complete", extra=extra)
    if not os.path.lexists(target):
        os.rename(tmp, target)
        return
    if not os.path.isdir(target) or os.path.islink(target):
        raise OutputError(f"output folder {str(target)!r} became a file while symheli was writing; not replaced")
    ok, reason = _is_ours(target)
    if not ok:  # someone put files there while we worked
        raise OutputError(f"output folder {str(target)!r} {reason}")
    if not os.listdir(target):
        os.replace(tmp, target)  # an empty folder is replaced atomically by rename(2)
        return
    if _exchange(tmp, target):
        shutil.rmtree(tmp, ignore_errors=True)  # tmp now holds the previous folder
        return
    # fallback: two renames; a kill in between leaves .NAME.old-PID-*, restored by the next run
    old = target.parent / f".{target.name}.old-{os.getpid()}-{os.urandom(3).hex()}"
    os.rename(target, old)
    os.rename(tmp, target)
    shutil.rmtree(old, ignore_errors=True)


@contextmanager
def output_directory(
    target: str | Path,
    *,
    what: str = "output folder",
    products: Sequence[str] = (),
    checksums: bool = False,
) -> Iterator[Path]:
    """Write an output folder symheli owns, whole and atomically.

    Usage::

        with output_directory(out) as tmp:
            write_json(tmp / "data.json", data)   # any files, any sub-folders
            fig.savefig(tmp / "plot.png")

    The body writes into ``tmp``, a hidden sibling of ``target`` marked with
    the manifest from the start. On normal exit the manifest lists every file
    and ``tmp`` replaces ``target`` atomically (the previous folder stays in
    place until that instant). On an exception or a Ctrl-C (also one that
    CasADi swallowed, see :mod:`symheli.interrupt`) ``tmp`` is removed and
    ``target`` is left exactly as it was.

    Parameters
    ----------
    target : str or Path
        The folder to (re)write.
    what : str
        How error messages name it.
    products : sequence of str
        Glob patterns (:func:`fnmatch.fnmatchcase`, relative paths) of files
        that programs run in the folder later make from its files, e.g. the
        targets of a generated Makefile. Recorded in the manifest; such files
        count as symheli's when the folder is next replaced (and are removed
        with it), so building in the folder does not make it foreign.
    checksums : bool
        Record the SHA-256 of every written file (products excepted) in the
        manifest. A later replacement refuses the folder while a listed file
        differs from what was written (the user edited it); a listed file
        that was deleted is fine.

    Raises
    ------
    OutputError
        Before the body runs, if ``target`` is not symheli's to replace (see
        :func:`check_output_target`); at the end, if someone put files there
        meanwhile (the new output is then discarded).
    """
    target = Path(target)
    patterns = list(products)
    for pat in patterns:
        if not isinstance(pat, str) or not pat or os.path.isabs(pat) or ".." in Path(pat).parts or pat == MARKER:
            raise ValueError(f"products must be relative glob patterns inside the folder; got {pat!r}")
    check_output_target(target, what=what)
    parent, absolute = _split(target, what)
    _clean_leftovers(parent, absolute.name)
    try:
        tmp = Path(tempfile.mkdtemp(dir=parent, prefix=f".{absolute.name}.partial-{os.getpid()}-"))
    except OSError as exc:
        raise OutputError(f"cannot create a folder next to {what} {str(target)!r}: {_one_line(exc)}") from None
    try:
        os.chmod(tmp, _dir_mode())
        _write_marker(tmp, [], state="partial")
        yield tmp
        _fix_modes(tmp)
        _commit(tmp, absolute, patterns, checksums)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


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
def claim_directory(target: str | Path, *, what: str = "output folder") -> Path:
    """Append into an output folder symheli owns: create it, or check that it is symheli's.

    A missing or empty ``target`` is created and marked; a folder carrying the
    manifest (and nothing else) is accepted as is; anything else is refused
    with :class:`OutputError`. Add files with :func:`append_line` and
    :func:`write_owned` (both register the file in the manifest, so that the
    folder stays replaceable by :func:`output_directory` and resumable).
    """
    target = Path(target)
    check_output_target(target, what=what)
    parent, absolute = _split(target, what)
    _clean_leftovers(parent, absolute.name)
    if not absolute.exists():
        try:
            os.mkdir(absolute, _dir_mode())
        except FileExistsError:
            pass
        except OSError as exc:
            raise OutputError(f"cannot create {what} {str(target)!r}: {_one_line(exc)}") from None
    if _read_marker(absolute) is None:
        _write_marker(absolute, [], state="append")
    for leftover in absolute.glob(f"*{_TMP_SUFFIX}"):  # temp files of a killed write_owned
        leftover.unlink(missing_ok=True)
    return target


def _register(folder: Path, name: str) -> None:
    marker = _read_marker(folder)
    if marker is None:
        raise OutputError(f"output folder {str(folder)!r} is not claimed by symheli (no {MARKER}); use claim_directory")
    extra = {k: v for k, v in marker.items() if k not in ("format", "state", "files")}
    sums = extra.get("sha256")
    if isinstance(sums, dict) and name in sums:  # rewritten by symheli: its old digest no longer applies
        extra["sha256"] = {k: v for k, v in sums.items() if k != name}
    elif name in marker["files"]:
        return
    _write_marker(folder, sorted({*marker["files"], name}), state=str(marker.get("state", "append")), extra=extra)


def _owned_path(folder: str | Path, name: str) -> Path:
    if not name or Path(name).is_absolute() or ".." in Path(name).parts or name == MARKER:
        raise OutputError(f"file name {name!r} must be a relative path inside the output folder")
    return Path(folder) / name


def write_owned(folder: str | Path, name: str, text: str) -> Path:
    """Write (or replace) the file ``name`` of a claimed folder atomically and register it."""
    path = _owned_path(folder, name)
    _register(Path(folder), name)
    return write_text(path, text)


def append_line(folder: str | Path, name: str, line: str) -> Path:
    """Append one line to the file ``name`` of a claimed folder (created and registered if new).

    The line (a newline is added) is written with a single ``write`` on an
    ``O_APPEND`` descriptor and fsync'd, so a killed run leaves at most one
    incomplete last line, which :func:`read_lines` ignores.
    """
    if "\n" in line or "\r" in line:
        raise ValueError(f"line must not contain a newline; got {line[:60]!r}")
    path = _owned_path(folder, name)
    _register(Path(folder), name)
    data = (line + "\n").encode("utf-8")
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, _file_mode())
    try:
        if os.fstat(fd).st_size > 0:  # a killed run's partial line: drop it before appending
            with open(path, "rb") as fh:
                fh.seek(-1, os.SEEK_END)
                if fh.read(1) != b"\n":
                    _truncate_partial_tail(path)
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    return path


def _truncate_partial_tail(path: Path) -> None:
    content = path.read_bytes()
    keep = content.rfind(b"\n") + 1
    with open(path, "r+b") as fh:
        fh.truncate(keep)


def read_lines(folder: str | Path, name: str) -> list[str]:
    """The complete lines of an appended file (a partial last line from a killed run is ignored)."""
    path = _owned_path(folder, name)
    if not path.exists():
        return []
    content = path.read_bytes()
    keep = content.rfind(b"\n") + 1
    return content[:keep].decode("utf-8").splitlines()
