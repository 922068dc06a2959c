"""Tests of ``symheli sweep``: bad input refused in one stderr line (exit 2), a tiny real sweep, resume.

The helicopter runs use a 6-sample sweep of the 4 s ``small`` scenario on a
coarse reference mesh (15 intervals) so that one run takes seconds.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from symheli.cli import main
from symheli.cli.sweep import sample_upsilon
from symheli.scenario import load_scenario

SMALL = Path(__file__).resolve().parents[1] / "symheli" / "scenarios" / "small.toml"
FILES = ("table.csv", "summary.json", "report.md", "sweep.json", "ecdf.png", "eps_u_vs_perturbation.png",
         "heatmap.png")  # fmt: skip


def _tiny(tmp_path: Path, sweep: str = "samples = 6\nbatch_size = 2\n", name: str = "tiny") -> Path:
    text = SMALL.read_text().replace('name = "small"', f'name = "{name}"').replace("intervals = 30", "intervals = 15")
    # a coarse mesh with a loose requested tolerance: no refinement loop (issue 11), seconds per run
    text = re.sub(r"(?m)^tol = .*$", "tol = 0.01", re.sub(r"(?m)^u_tol = .*$", "u_tol = 0.1", text))
    assert "tol = 0.01" in text and "u_tol = 0.1" in text
    path = tmp_path / f"{name}.toml"
    path.write_text(text + "\n[sweep]\n" + sweep)
    return path


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("symheli") and "error" in lines[0] and "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ("bogus = 1\n", "sweep: unknown key 'bogus'"),
        ('sampler = "halton"\n', "sampler must be one of"),
        ("position = -1.0\n", "position must be non-negative"),
        ("times = [1.0, 99.0]\n", "sweep.times must lie in [0, duration"),
        ('controllers = ["sola", "mpc"]\n', "controllers must be distinct names among"),
        ("samples = 0\n", "samples must be a positive integer"),
        ('slice = ["x"]\n', "slice must be two distinct names"),
        ("error_estimates = 1\n", "error_estimates must be true or false"),
    ],
)
def test_bad_sweep_table_refused(tmp_path, capsys, table, needle):
    code = main(["sweep", "--scenario", str(_tiny(tmp_path, table)), "--out", str(tmp_path / "o")])
    assert code == 2
    assert needle in _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--workers", "0"], "--workers: expected a positive integer, got 0"),
        (["--samples", "-3"], "--samples: expected a positive integer, got -3"),
        (["--seed", "x"], "--seed: expected a non-negative integer"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:9"], "not allowed with argument"),
    ],
)
def test_bad_arguments_refused(tmp_path, capsys, args, needle):
    code = main(["sweep", "--out", str(tmp_path / "o"), *args])
    assert code == 2
    assert needle in _one_error_line(capsys.readouterr().err)


def test_unreachable_scheduler_refused(tmp_path, capsys):
    code = main(["sweep", "--scenario", str(_tiny(tmp_path, "samples = 2\ncontrollers = [\"lqr\"]\n")),
                 "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "o"), "--quiet"])  # fmt: skip
    assert code == 2
    assert "--scheduler: cannot connect to 'tcp://127.0.0.1:9'" in _one_error_line(capsys.readouterr().err)


def test_existing_out_and_missing_resume_refused(tmp_path, capsys):
    sc = str(_tiny(tmp_path))
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert main(["sweep", "--scenario", sc, "--out", str(other)]) == 2
    assert "symheli did not write" in _one_error_line(capsys.readouterr().err)
    assert (other / "notes.txt").read_text() == "mine" and len(list(other.iterdir())) == 1
    assert main(["sweep", "--scenario", sc, "--out", str(tmp_path / "none"), "--resume"]) == 2
    assert "holds no sweep" in _one_error_line(capsys.readouterr().err)


def test_upsilon_samples_stay_in_the_box_and_depend_only_on_the_seed():
    sc = load_scenario("small")
    st = sc.sweep
    t, d, xa = sample_upsilon(sc, st, 16, seed=1)
    assert set(t.tolist()) <= set(st.sample_times(sc.duration)) and len(set(t.tolist())) > 1
    assert (np.abs(d) <= st.bounds).all() and np.abs(d).max(axis=0).min() > 0.2 * st.bounds.min()
    _, d2, xa2 = sample_upsilon(sc, st, 8, seed=1)  # Sobol': a prefix of the longer design
    assert np.array_equal(d[:8], d2) and np.array_equal(xa[:8], xa2)
    assert not np.array_equal(sample_upsilon(sc, st, 8, seed=2)[1], d2)
    # the thrust extension is the reference's at t, and δ is the offset of x from the state on the reference
    from symheli.closed_loop import ClosedLoop

    ctl = ClosedLoop(sc).controller
    k = 3
    np.testing.assert_allclose(xa[k, :12] - ctl.state_on_reference(t[k]), d[k], atol=1e-12)
    np.testing.assert_allclose(xa[k, 12:], ctl.initial_extension(t[k]), atol=1e-12)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    out = tmp / "out"
    code = main(["sweep", "--scenario", str(_tiny(tmp)), "--workers", "2", "--out", str(out), "--quiet"])
    assert code == 0
    return out


def test_tiny_sweep_outputs(tiny_run):
    import pandas as pd

    from symheli.io import LOCK, MARKER

    names = {p.name for p in tiny_run.iterdir()}
    assert set(FILES) <= names and not any(n.startswith(".") for n in names - {MARKER, LOCK})
    assert set(FILES) <= set(json.loads((tiny_run / MARKER).read_text())["files"])  # all registered as symheli's
    df = pd.read_csv(tiny_run / "table.csv")
    assert list(df["index"]) == list(range(6)) and df["success"].all()
    # every feedback costs at least the optimum (up to the reference's own estimated error)
    for c in ("sola", "feedforward", "lqr"):
        assert (df[f"J_{c}"] >= df["W_star"] - 10 * df["value_error"]).all()
        eps = np.linalg.norm(df[[f"u_star_{j}" for j in range(4)]].to_numpy()
                             - df[[f"u_{c}_{j}" for j in range(4)]].to_numpy(), axis=1)  # fmt: skip
        np.testing.assert_allclose(df[f"eps_u_{c}"], eps, rtol=1e-12)
    np.testing.assert_allclose(df[[f"u_feedforward_{j}" for j in range(4)]].to_numpy(), 0.0)
    s = json.loads((tiny_run / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    assert s["schema_version"] == "1.0" and s["counts"] == {"samples": 6, "succeeded": 6, "failed": 0,
                                                            "failed_status": {}}  # fmt: skip
    assert s["cluster"]["workers"] == 2 and s["cluster"]["threads"] == 2
    assert s["cluster"]["scheduler"].startswith("tcp://")
    lqr = s["statistics"]["controllers"]["lqr"]
    assert lqr["eps_u"]["sup"] == pytest.approx(df["eps_u_lqr"].max(), rel=1e-12)
    assert lqr["fraction_ratio_within"] == pytest.approx(float((df["ratio_lqr"] <= 1.05).mean()))
    md = (tiny_run / "report.md").read_text()
    assert re.search(r"(?m)^\| lqr +\|", md) and "(ecdf.png)" in md and "2 workers" in md
    assert md.splitlines()[2].startswith("**Learned controller (sola) vs the optimum**")  # the verdict comes first


def test_rerun_into_a_finished_sweep_refused(tiny_run, capsys):
    before = (tiny_run / "table.csv").read_bytes()
    assert main(["sweep", "--scenario", str(tiny_run.parent / "tiny.toml"), "--out", str(tiny_run)]) == 2
    assert "holds a sweep; pass --resume" in _one_error_line(capsys.readouterr().err)
    assert (tiny_run / "table.csv").read_bytes() == before


@pytest.mark.slow
def test_same_seed_same_table_on_one_and_two_workers(tiny_run, tmp_path):
    """The table does not depend on the number of workers: a 1-worker run gives the same bytes."""
    out = tmp_path / "one"
    sc = _tiny(tmp_path)
    assert main(["sweep", "--scenario", str(sc), "--workers", "1", "--out", str(out), "--quiet"]) == 0
    assert (out / "table.csv").read_bytes() == (tiny_run / "table.csv").read_bytes()


_CMD = [sys.executable, "-c", "import sys; from symheli.cli import main; sys.exit(main())", "sweep"]


@pytest.mark.slow
def test_interrupted_client_then_resume_gives_the_uninterrupted_table(tiny_run, tmp_path):
    sc = _tiny(tmp_path)
    out = tmp_path / "cut"
    proc = subprocess.Popen([*_CMD, "--scenario", str(sc), "--workers", "1", "--out", str(out), "--quiet"],
                            stderr=subprocess.PIPE, text=True, env=os.environ.copy())  # fmt: skip
    t0 = time.time()
    table = out / "table.csv"
    while time.time() - t0 < 300 and proc.poll() is None:
        if table.exists() and len(table.read_text().splitlines()) >= 3:  # header + one batch of 2
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "finished rows are kept" in err and "--resume" in err
    assert sum("interrupted" in line for line in err.splitlines()) == 1, err  # one line, not two contradictory
    n_kept = len(table.read_text().splitlines()) - 1
    assert 2 <= n_kept < 6
    assert main(["sweep", "--scenario", str(sc), "--workers", "2", "--out", str(out), "--resume", "--quiet"]) == 0
    assert table.read_bytes() == (tiny_run / "table.csv").read_bytes()
    s = json.loads((out / "summary.json").read_text())
    assert s["resumed"] is True and s["counts"]["succeeded"] == 6


@pytest.mark.slow
def test_bench_sweep_quick_runs():
    from benchmarks.bench_sweep import bench_sweep

    r = bench_sweep(quick=True)
    assert r["identical_rows_across_worker_counts"]
    for run in r["runs"].values():
        assert run["succeeded"] == run["samples"] == 8 and run["samples_per_s"] > 0 and run["cpu_s_per_sample"] > 0
    from benchmarks.bench_sweep import markdown_lines

    md = "\n".join(markdown_lines(r))  # the report section, from this real result
    for w in r["runs"]:
        assert f"\n| {w} | " in md
    assert "nan" not in md.lower() and "Speed-up" in md


def test_interrupt_note_says_what_was_kept(tmp_path):
    """Ctrl-C before the sweep started, before the first batch finished, and after some batches: one true line."""
    from symheli.cli.sweep import _interrupt_note

    out = tmp_path / "run"
    assert _interrupt_note(out, False) == "interrupted before the sweep started; nothing was written"
    out.mkdir()
    (out / "sweep.json").write_text("{}")
    note = _interrupt_note(out, False)
    assert "before a batch finished" in note and "no rows yet" in note and "--resume" in note
    (out / "table.csv").write_text("index,t0\n0,0.0\n1,0.0\n")
    assert _interrupt_note(out, False).startswith("interrupted; 2 finished rows are kept in ")
