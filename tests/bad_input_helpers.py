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


def write_manifest(folder: Path, *, record: tuple[str, ...] = (), state: str = "complete", owner: int | None = None,
                   command: str | None = None, **extra) -> None:  # fmt: skip
    """Write a symheli manifest into ``folder`` by hand, recording the current bytes of ``record``.

    Independent of symheli.io's writer: used to forge manifests (the ownership checks must not trust them
    beyond what the bytes prove) and to imitate what a killed run leaves.
    """
    import hashlib
    import json

    files = {}
    for rel in record:
        data = (folder / rel).read_bytes()
        files[rel] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
    m = {"format": "symheli-output/2", "state": state, "command": command, "files": files, **extra}
    if owner is not None:
        m["owner"] = owner
    (folder / ".symheli-output.json").write_text(json.dumps(m))


def digests(root: Path) -> dict[str, str]:
    """SHA-256 of every regular file below ``root`` (decoys: proves which files changed)."""
    import hashlib

    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and not p.is_symlink()}  # fmt: skip
