"""Docs that run (issue 23): every ```python block of README.md and docs/*.md runs as written.

The blocks of one file run in order in one fresh interpreter (a later block may use an earlier one's
names), in an empty working directory, with the repository on the path; a block that raises fails
this test, naming the file and the block's first line.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)


def python_blocks(path: Path) -> list[tuple[int, str]]:
    """(line number, code) of every ```python block of a Markdown file."""
    text = path.read_text()
    return [(text.count("\n", 0, m.start()) + 2, m.group(1)) for m in FENCE.finditer(text)]


def _program(path: Path, blocks: list[tuple[int, str]]) -> str:
    parts = ["import sys\n"]
    for line, code in blocks:
        parts.append(f"print('block at line {line}', file=sys.stderr, flush=True)\n")
        parts.append(f"exec(compile({code!r}, {f'{path.name}:{line}'!r}, 'exec'))\n")
    return "".join(parts)


def test_the_fence_finder_finds_blocks():
    blocks = python_blocks(ROOT / "README.md")
    assert blocks and "import symheli" in blocks[0][1]


@pytest.mark.parametrize("path", [p for p in FILES if python_blocks(p)], ids=lambda p: p.name)
def test_python_blocks_run(path, tmp_path):
    blocks = python_blocks(path)
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    res = subprocess.run(
        [sys.executable, "-c", _program(path, blocks)], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=900,
    )  # fmt: skip
    assert res.returncode == 0, f"{path.name}: a Python block failed:\n{res.stderr[-3000:]}"
