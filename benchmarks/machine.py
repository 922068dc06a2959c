"""Machine description for benchmark reports (CPU, cores, Python, CasADi, numpy, gcc)."""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import sys
import time

import casadi as ca
import numpy as np

__all__ = ["machine", "machine_line"]


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _gcc_version() -> str:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        return "none"
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=10, check=False)
        return out.stdout.splitlines()[0].strip() if out.stdout else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine() -> dict[str, object]:
    """CPU model (from /proc/cpuinfo), logical cores, OS and library versions, date."""
    try:
        from importlib.metadata import version

        import rockit  # noqa: F401

        rockit_v = version("rockit-meco")
    except Exception:  # optional extra
        rockit_v = "not installed"
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "casadi": ca.__version__,
        "numpy": np.__version__,
        "scipy": _version("scipy"),
        "gcc": _gcc_version(),
        "rockit": rockit_v,
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }


def _version(mod: str) -> str:
    try:
        return __import__(mod).__version__
    except Exception:
        return "not installed"


def machine_line(m: dict[str, object] | None = None) -> str:
    """One line naming the machine, e.g. for a report header."""
    m = machine() if m is None else m
    return (
        f"{m['cpu']}, {m['cores']} logical cores; Python {m['python']}, CasADi {m['casadi']}, "
        f"numpy {m['numpy']}, {m['gcc']}"
    )


if __name__ == "__main__":
    print(machine_line())
