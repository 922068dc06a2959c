"""Tests of ``symheli simulate``: files and figures written, bad input refused in one line."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from symheli.cli import main
from symheli.io import MARKER
from symheli.simulation import SimulationResult

SHORT = (
    'name = "short"\nduration = 0.5\ndt = 0.005\n'
    '[reference]\nkind = "helix"\n'
    "[disturbance]\nforce_bound = 0.2\nnoise_position = 0.001\n"
)
FIGURES = ("path.png", "errors.png", "controls.png", "weights.png")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture()
def short_toml(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    return path


@pytest.fixture()
def bad_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('name = "bad"\nduration = -3.0\n')
    return path


def test_simulate_writes_data_and_figures(short_toml, tmp_path, capsys) -> None:
    out = tmp_path / "run"
    rc = main(["simulate", "--scenario", str(short_toml), "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert cap.err == ""
    assert "short: ok" in cap.out and "final position error" in cap.out and str(out) in cap.out
    res = SimulationResult.load(out / "simulation.npz")
    assert res.success and res.scenario.name == "short" and len(res.t) == 101
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000, name
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "simulation.npz", *FIGURES])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no partial folders left


def test_simulate_json_no_plots_no_critic(short_toml, tmp_path, capsys) -> None:
    out = tmp_path / "run_json"
    rc = main(
        [
            "simulate",
            "--scenario",
            str(short_toml),
            "--out",
            str(out),
            "--format",
            "json",
            "--no-plots",
            "--no-critic",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "simulation.json"]
    res = SimulationResult.load(out / "simulation.json")
    assert not res.scenario.critic.enabled
    np.testing.assert_array_equal(res.u_e, 0.0)


def test_rerun_replaces_the_output_folder_but_never_a_foreign_file(short_toml, tmp_path, capsys) -> None:
    out = tmp_path / "run"
    assert main(["simulate", "--scenario", str(short_toml), "--out", str(out), "--no-plots"]) == 0
    first = (out / "simulation.npz").stat().st_ino
    assert main(["simulate", "--scenario", str(short_toml), "--out", str(out), "--no-plots"]) == 0
    assert (out / "simulation.npz").stat().st_ino != first  # replaced: symheli wrote it
    capsys.readouterr()
    (out / "notes.txt").write_text("mine")  # a file symheli did not write: the folder is no longer replaced
    assert main(["simulate", "--scenario", str(short_toml), "--out", str(out), "--no-plots"]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "notes.txt", "simulation.npz"]


def test_bad_scenario_file_one_line_no_traceback(bad_toml, tmp_path, capsys) -> None:
    out = tmp_path / "never"
    rc = main(["simulate", "--scenario", str(bad_toml), "--out", str(out)])
    cap = capsys.readouterr()
    assert rc != 0
    lines = cap.err.splitlines()
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("symheli simulate: error:")
    assert "duration" in lines[0] and "bad.toml" in lines[0]
    assert "Traceback" not in cap.err and cap.out == ""
    assert not out.exists()


@pytest.mark.parametrize(
    ("text", "word"),
    [
        ("speed = 3\n", "unknown key 'speed'"),
        ("duration = 'long'\n", "duration"),
        ("[critic]\nalpha3 = 1\n", "alpha3"),
        ('[reference]\nkind = "circle"\nradius = 1.0\nperiod = 0.4\n', "roll phi"),
        ("duration = = 1\n", "not valid TOML"),
    ],
)
def test_bad_settings_one_line(tmp_path, capsys, text: str, word: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["simulate", "--scenario", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and word in err, err


def test_unknown_scenario_name_and_bad_option(capsys) -> None:
    assert main(["simulate", "--scenario", "nonesuch"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "nonesuch" in err
    assert main(["simulate", "--format", "csv"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "csv" in err


def test_failed_run_exits_1_and_keeps_its_data(tmp_path, capsys) -> None:
    path = tmp_path / "wild.toml"
    text = SHORT.replace("dt = 0.005\n", "dt = 0.005\ninitial_offset = [0,0,0, 0,0,0, 0,0,0, 100,100,0]\n")
    path.write_text(text)
    out = tmp_path / "wild"
    rc = main(["simulate", "--scenario", str(path), "--out", str(out), "--no-plots"])
    cap = capsys.readouterr()
    assert rc == 1
    assert "singular" in cap.out
    res = SimulationResult.load(out / "simulation.npz")
    assert not res.success and len(res.t) < 101


def test_subprocess_bad_scenario(bad_toml, tmp_path) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "symheli.cli",
            "simulate",
            "--scenario",
            str(bad_toml),
            "--out",
            str(tmp_path / "x"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and "duration" in proc.stderr
