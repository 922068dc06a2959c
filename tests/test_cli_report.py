"""Tests of ``symheli report`` and ``symheli ocp``: bad input refused in one stderr line, outputs written."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from symheli.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture()
def extra_key_toml(tmp_path):
    path = tmp_path / "extra.toml"
    path.write_text('name = "extra"\nduration = 1.0\nbogus_key = 3\n[reference]\nkind = "helix"\n')
    return path


def _one_error_line(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("symheli"), lines[0]
    assert "error" in lines[0] and "Traceback" not in err
    assert command in lines[0]
    return lines[0]


def test_report_unknown_scenario_key_subprocess(extra_key_toml, tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "symheli.cli",
            "report",
            "--scenario",
            str(extra_key_toml),
            "--out",
            str(tmp_path / "r"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    line = _one_error_line(proc.stderr, "report")
    assert "bogus_key" in line
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("command", ["report", "ocp"])
def test_unknown_scenario_key_in_process(extra_key_toml, tmp_path, capsys, command):
    rc = main([command, "--scenario", str(extra_key_toml), "--out", str(tmp_path / "o")])
    cap = capsys.readouterr()
    assert rc != 0
    assert "bogus_key" in _one_error_line(cap.err, command)
    assert cap.out == "" and not (tmp_path / "o").exists()


@pytest.mark.parametrize("value", ["0", "-2", "two"])
def test_report_bad_samples(value, tmp_path, capsys):
    rc = main(["report", "--scenario", "small", "--samples", value, "--out", str(tmp_path / "o")])
    cap = capsys.readouterr()
    assert rc != 0
    line = _one_error_line(cap.err, "report")
    assert "--samples" in line and value in line
    assert not (tmp_path / "o").exists()


def test_report_bad_seed(tmp_path, capsys):
    rc = main(["report", "--scenario", "small", "--seed", "-1", "--out", str(tmp_path / "o")])
    assert rc != 0
    assert "--seed" in _one_error_line(capsys.readouterr().err, "report")


@pytest.mark.parametrize("command", ["report", "ocp"])
def test_unwritable_out_refused_before_work(command, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    for out in ("/proc/symheli-test/out", str(blocker / "sub" / "out")):
        rc = main([command, "--scenario", "small", "--out", out])
        cap = capsys.readouterr()
        assert rc != 0
        line = _one_error_line(cap.err, command)
        assert "output directory" in line or "cannot create" in line, line
    assert blocker.read_text() == "not a directory"


def test_ocp_time_beyond_duration_refused(tmp_path, capsys):
    rc = main(["ocp", "--scenario", "small", "--time", "99", "--out", str(tmp_path / "o")])
    assert rc != 0
    assert "--time" in _one_error_line(capsys.readouterr().err, "ocp")


@pytest.mark.slow
def test_ocp_writes_outputs(tmp_path, capsys):
    """Default reference mesh (100 intervals, T = 20 s) with error estimates: ~1 min."""
    out = tmp_path / "ocp"
    rc = main(["ocp", "--scenario", "small", "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "W* =" in cap.out and str(out) in cap.out
    assert sorted(p.name for p in out.iterdir()) == [".symheli-output.json", "ocp.json", "ocp.png", "trajectory.npz"]
    d = json.loads((out / "ocp.json").read_text())
    assert d["success"] and d["value"] > 0 and len(d["u0"]) == 4 and len(d["xa0"]) == 14
    assert d["horizon_error"]["value"] < 1e-6 and d["mesh_error"]["value"] < 1e-6
    z = np.load(out / "trajectory.npz")
    assert z["xa"].shape == (1001, 14) and z["u_e"].shape == (1001, 4) and z["e"].shape == (1001, 6)
    assert (out / "ocp.png").read_bytes()[:8] == PNG_MAGIC
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
