"""Two fresh runs of ``symheli report`` give the same files; other BLAS kernels change only the stated fields.

Truth: the files of a second fresh process (nothing shared in memory), and — for the machine
dependence — a run with another OpenBLAS kernel (``OPENBLAS_CORETYPE=Sandybridge``: no AVX2/FMA, as
on another CPU), compared field by field with the tolerances the report states
(:data:`symheli.cli.gap_report.MACHINE_DEPENDENT`).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

_CMD = [sys.executable, "-c", "import sys; from symheli.cli import main; sys.exit(main())", "report",
        "--scenario", "small", "--samples", "2"]


def _run(out: Path, **env: str) -> Path:
    e = {**os.environ, **env}
    proc = subprocess.run([*_CMD, "--out", str(out)], capture_output=True, text=True, env=e, timeout=900)
    assert proc.returncode == 0, proc.stderr
    return out


def test_two_fresh_runs_give_identical_data_and_report(tmp_path):
    a, b = _run(tmp_path / "a"), _run(tmp_path / "b")
    assert (a / "data.json").read_bytes() == (b / "data.json").read_bytes()
    assert (a / "report.md").read_bytes() == (b / "report.md").read_bytes()
    data = json.loads((a / "data.json").read_text())
    assert data["machine_dependent"], "data.json states its machine-dependent fields"


_ESTIMATES = ("horizon_error", "mesh_error", "value_error_estimate", "u0_error_estimate", "error_estimates")


def _compare(x, y, path: str, out: list) -> None:
    if isinstance(x, dict):
        assert set(x) == set(y), path
        for k in x:
            _compare(x[k], y[k], f"{path}.{k}", out)
    elif isinstance(x, list):
        assert len(x) == len(y), path
        for i, (u, v) in enumerate(zip(x, y, strict=True)):
            _compare(u, v, f"{path}[{i}]", out)
    elif isinstance(x, float) and isinstance(y, float):
        if x != y:
            rel = abs(x - y) / max(abs(x), abs(y))
            estimate = any(k in path for k in _ESTIMATES)
            ok = rel <= 1e-2 if estimate else (rel <= 1e-8 or abs(x - y) <= 1e-12)
            out.append((path, x, y, rel, ok))
    elif x != y:
        out.append((path, x, y, math.nan, path.endswith(".message")))


@pytest.mark.slow
def test_another_blas_kernel_changes_only_the_stated_fields(tmp_path):
    a = _run(tmp_path / "default")
    b = _run(tmp_path / "sandybridge", OPENBLAS_CORETYPE="Sandybridge")
    da, db = (json.loads((p / "data.json").read_text()) for p in (a, b))
    diffs: list = []
    _compare(da, db, "", diffs)
    bad = [d for d in diffs if not d[4]]
    assert not bad, bad[:10]
    assert (a / "report.md").read_text() == (b / "report.md").read_text()
