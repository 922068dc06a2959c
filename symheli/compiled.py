"""Compile a CasADi Function to native code and load it back (``ca.external``).

Used to run the fixed-step time loops (``mapaccum``) at C speed. Generated
libraries are cached on disk, keyed by a hash of the generated C source and
the compiler flags, so that a Function is compiled once per machine.

The cache directory is ``$SYMHELI_CACHE`` if set, else ``~/.cache/symheli``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["CompilerUnavailableError", "cache_dir", "compile_function", "find_compiler"]


class CompilerUnavailableError(RuntimeError):
    """No working C compiler was found (or it failed on generated code)."""


def cache_dir() -> Path:
    """Directory where compiled Functions are cached."""
    root = os.environ.get("SYMHELI_CACHE")
    path = Path(root) if root else Path.home() / ".cache" / "symheli"
    path.mkdir(parents=True, exist_ok=True)
    return path


def find_compiler(cc: str | None = None) -> str:
    """Return the path of a C compiler (``cc``, ``$CC``, ``gcc``, ``clang`` or ``cc``).

    Raises
    ------
    CompilerUnavailableError
        If none is on the PATH.
    """
    candidates = [cc] if cc else [os.environ.get("CC"), "gcc", "clang", "cc"]
    for c in candidates:
        if c and shutil.which(c):
            return shutil.which(c)  # type: ignore[return-value]
    raise CompilerUnavailableError(
        f"no C compiler found (tried {[c for c in candidates if c]}); install gcc or set CC"
    )


def compile_function(
    fun: ca.Function,
    *,
    flags: tuple[str, ...] = ("-O2",),
    cc: str | None = None,
    directory: Path | None = None,
) -> ca.Function:
    """Generate C for ``fun``, compile it to a shared library and load it.

    Parameters
    ----------
    fun : casadi.Function
        Function to compile (SX or MX; its dependencies are generated too).
    flags : tuple of str
        Extra compiler flags (optimisation level).
    cc : str, optional
        Compiler to use (default: :func:`find_compiler`).
    directory : Path, optional
        Cache directory (default: :func:`cache_dir`).

    Returns
    -------
    casadi.Function
        An external Function with the same name, inputs and outputs.
    """
    compiler = find_compiler(cc)
    directory = directory or cache_dir()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{fun.name()}.c", {"with_header": False})
        cg.add(fun)
        src_path = Path(cg.generate(tmp + os.sep))
        source = src_path.read_text()
    key = hashlib.sha256(
        (source + "\0" + " ".join(flags) + "\0" + compiler + "\0" + ca.__version__).encode()
    ).hexdigest()[:20]
    lib = directory / f"{fun.name()}_{key}.so"
    if not lib.exists():
        src = directory / f"{fun.name()}_{key}.c"
        src.write_text(source)
        tmp_lib = lib.with_suffix(f".{os.getpid()}.tmp.so")
        cmd = [compiler, "-shared", "-fPIC", *flags, "-o", str(tmp_lib), str(src), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise CompilerUnavailableError(
                f"compiling {fun.name()} failed ({' '.join(cmd)}): {proc.stderr.strip()[:2000]}"
            )
        os.replace(tmp_lib, lib)  # atomic: concurrent builders never see a partial .so
    return ca.external(fun.name(), str(lib))
