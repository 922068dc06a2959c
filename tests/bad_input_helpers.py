"""Helpers shared by the tests/test_bad_input*.py catalogue."""

from __future__ import annotations

import os
from pathlib import Path

GOOD = 'name = "t"\nduration = 0.5\ndt = 0.005\n[reference]\nkind = "hover"\n'


def snapshot(root: Path, exclude: Path | None = None) -> dict[str, tuple]:
    """Every path below ``root`` (except ``exclude`` and below) with its content/mode."""
    out: dict[str, tuple] = {}
    for p in sorted(root.rglob("*")):
        if exclude is not None and (p == exclude or exclude in p.parents):
            continue
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = ("link", os.readlink(p))
        elif p.is_file():
            out[rel] = ("file", p.read_bytes(), p.stat().st_mode)
        else:
            out[rel] = ("dir", p.stat().st_mode)
    return out


def one_line(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"symheli {command}: error: ") or lines[0].startswith("symheli: error:"), lines[0]
    assert "Traceback" not in err
    return lines[0]
