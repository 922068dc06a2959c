"""Output folders (issue 16, classes 1, 3, 4, 9): symheli replaces only what it wrote, atomically,
with the user's umask; file-system errors are one line; JSON is strict; no NaN in report prose."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bad_input_helpers import GOOD, digests, one_line, snapshot, write_manifest

import symheli.io as io
from symheli.cli import main
from symheli.io import (
    MARKER,
    OutputError,
    append_line,
    check_output_target,
    claim_directory,
    dumps_json,
    output_directory,
    read_lines,
    write_json,
    write_owned,
)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def short(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(GOOD)
    return path


def _previous(out: Path) -> dict:
    """A previous ``symheli simulate`` output at ``out``; return its snapshot."""
    with output_directory(out, command="simulate") as tmp:
        (tmp / "report.md").write_text("previous report\n")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "data.bin").write_bytes(b"\x00\x01")
    return snapshot(out)


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# ------------------------------------------------------------------------------------- class 1 via the CLI
@pytest.mark.parametrize("command", ["simulate", "report", "ocp"])
def test_folder_with_foreign_files_is_never_replaced(tmp_path, capsys, short, command):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("irreplaceable")
    before = snapshot(tmp_path)
    assert main([command, "--scenario", str(short), "--out", str(out)]) == 2
    line = one_line(capsys.readouterr().err, command)
    assert "thesis.tex" in line and "did not write" in line
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("command", ["simulate", "report", "ocp"])
def test_out_onto_a_regular_file_is_refused(tmp_path, capsys, short, command):
    target = tmp_path / "notes.txt"
    target.write_text("keep me")
    before = snapshot(tmp_path)
    assert main([command, "--scenario", str(short), "--out", str(target)]) == 2
    assert "is a file" in one_line(capsys.readouterr().err, command)
    assert snapshot(tmp_path) == before  # not renamed to a hidden name either


def test_out_symlink_and_current_directory_refused(tmp_path, capsys, short, monkeypatch):
    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "link"
    link.symlink_to(real)
    before = snapshot(tmp_path)
    assert main(["simulate", "--scenario", str(short), "--out", str(link)]) == 2
    assert "symbolic link" in one_line(capsys.readouterr().err, "simulate")
    monkeypatch.chdir(real)  # an empty current directory: still never swapped away
    for out in (".", str(real), "..", "/"):
        assert main(["simulate", "--scenario", str(short), "--out", out]) == 2
        assert "refusing" in one_line(capsys.readouterr().err, "simulate")
    assert snapshot(tmp_path) == before


def test_symheli_folder_with_a_user_file_added_is_refused(tmp_path, capsys, short):
    out = tmp_path / "run"
    assert main(["simulate", "--scenario", str(short), "--out", str(out), "--no-plots"]) == 0
    (out / "my_notes.md").write_text("mine")
    before = snapshot(tmp_path)
    assert main(["simulate", "--scenario", str(short), "--out", str(out), "--no-plots"]) == 2
    assert "my_notes.md" in one_line(capsys.readouterr().err, "simulate")
    assert snapshot(tmp_path) == before


def test_forged_or_foreign_marker_is_not_trusted(tmp_path):
    out = tmp_path / "f"
    out.mkdir()
    (out / MARKER).write_text(json.dumps({"format": "something-else/1", "files": ["a"]}))
    (out / "a").write_text("x")
    with pytest.raises(OutputError, match="did not write"):
        check_output_target(out)
    (out / MARKER).write_text("not json")
    with pytest.raises(OutputError, match="did not write"):
        check_output_target(out)


def test_empty_folder_and_own_folder_are_replaced(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with output_directory(empty) as tmp:
        (tmp / "a.txt").write_text("a")
    assert sorted(p.name for p in empty.iterdir()) == [MARKER, "a.txt"]
    marker = json.loads((empty / MARKER).read_text())
    assert marker["format"] == io.MARKER_FORMAT and list(marker["files"]) == ["a.txt"]
    assert marker["files"]["a.txt"] == {"sha256": hashlib.sha256(b"a").hexdigest(), "size": 1}
    with output_directory(empty) as tmp:
        (tmp / "b.txt").write_text("b")
    assert sorted(p.name for p in empty.iterdir()) == [MARKER, "b.txt"]  # replaced whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two_renames"])
def test_failed_body_leaves_previous_output_and_no_leftovers(tmp_path, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setenv("SYMHELI_NO_RENAME_EXCHANGE", "1")
    out = tmp_path / "r"
    before = _previous(out)
    with pytest.raises(RuntimeError, match="boom"), output_directory(out, command="simulate") as tmp:
        (tmp / "half.txt").write_text("half")
        raise RuntimeError("boom")
    assert snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]
    with output_directory(out, command="simulate") as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "new.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_renameat2_exchange_is_available_here():
    """On this Linux/glibc the swap is the atomic exchange (no window without a report)."""
    if not sys.platform.startswith("linux"):
        pytest.skip("RENAME_EXCHANGE is Linux-only")
    assert io._renameat2 is not None


def test_leftovers_of_killed_runs_are_cleaned_and_a_lost_swap_is_restored(tmp_path):
    out = tmp_path / "r"
    before = _previous(out)
    dead = _dead_pid()
    # a run killed while assembling (partial: one finished file recorded, one temporary file announced)
    partial = tmp_path / f".r.partial-{dead}-abc123"
    partial.mkdir()
    (partial / "x.png").write_bytes(b"png")
    (partial / ".y.png.123-ab.symheli-tmp").write_bytes(b"half a png")
    write_manifest(partial, record=("x.png",), state="partial", owner=dead,
                   pending={".y.png.123-ab.symheli-tmp": dead})  # fmt: skip
    os.rename(out, tmp_path / f".r.old-{dead}-def456")  # one killed between the two renames: the report is missing
    # a hidden folder of the user's that merely looks similar: never touched
    lookalike = tmp_path / f".r.partial-{dead}-user"
    lookalike.mkdir()
    (lookalike / "keep.txt").write_text("keep")
    # a manifest that does not list a file: nothing in that folder is removed (not rmtree'd)
    forged = tmp_path / f".r.partial-{dead}-forged"
    forged.mkdir()
    (forged / "listed.txt").write_text("listed")
    (forged / "thesis.tex").write_text("not listed")
    write_manifest(forged, record=("listed.txt",), state="partial", owner=dead)
    alive = tmp_path / f".r.partial-{os.getppid()}-live"  # a run still in progress: never touched
    alive.mkdir()
    write_manifest(alive, state="partial", owner=os.getppid())
    decoys = digests(tmp_path / forged.name) | digests(lookalike)
    check_output_target(out, command="simulate")  # the next run's first step
    assert snapshot(out) == before  # restored
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["r", lookalike.name, alive.name, forged.name])
    assert digests(tmp_path / forged.name) | digests(lookalike) == decoys
    assert sorted(p.name for p in forged.iterdir()) == [MARKER, "listed.txt", "thesis.tex"]


def test_outputs_follow_the_umask(tmp_path, short):
    old = os.umask(0o027)
    try:
        out = tmp_path / "run"
        assert main(["simulate", "--scenario", str(short), "--out", str(out)]) == 0
    finally:
        os.umask(old)
    assert out.stat().st_mode & 0o777 == 0o750
    modes = {p.name: p.stat().st_mode & 0o777 for p in out.iterdir()}
    assert set(modes.values()) == {0o640}, modes
    old = os.umask(0o022)
    try:
        with output_directory(tmp_path / "w") as tmp:
            write_json(tmp / "d.json", {"a": 1})
    finally:
        os.umask(old)
    assert (tmp_path / "w").stat().st_mode & 0o777 == 0o755
    assert (tmp_path / "w" / "d.json").stat().st_mode & 0o777 == 0o644


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_read_only_parent_refused_before_work(tmp_path, capsys, short):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["simulate", "--scenario", str(short), "--out", str(ro / "out")]) == 2
        assert "not writable" in one_line(capsys.readouterr().err, "simulate")
    finally:
        ro.chmod(0o755)


# ---------------------------------------------------------------------- class 6: OSErrors while writing
@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EBUSY, errno.EIO])
def test_file_system_errors_while_writing_are_one_line(tmp_path, capsys, short, monkeypatch, code):
    """The disk fills (or turns read-only, busy, failing) while the output is written: one line, exit 1,
    the previous output unchanged, nothing left behind. (The OS error is injected at the write.)"""
    from symheli.simulation import SimulationResult

    out = tmp_path / "run"
    before = _previous(out)

    def failing_save(self, path):
        Path(path).write_bytes(b"partial")
        raise OSError(code, os.strerror(code), str(path))

    monkeypatch.setattr(SimulationResult, "save", failing_save)
    assert main(["simulate", "--scenario", str(short), "--out", str(out), "--no-plots"]) == 1
    line = one_line(capsys.readouterr().err, "simulate")
    assert os.strerror(code) in line and "simulation.npz" in line
    assert snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "short.toml"]


def test_file_too_large_for_the_limit_subprocess(tmp_path, short):
    """A real write failure (RLIMIT_FSIZE → EFBIG) in a real process: one line, exit 1, no leftovers."""
    import resource
    import signal

    out = tmp_path / "run"
    before = _previous(out)

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, "-m", "symheli.cli", "simulate", "--scenario", str(short), "--out", str(out)],
        capture_output=True, text=True, timeout=300, preexec_fn=limit, env=env,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    errors = [ln for ln in lines if not ln.startswith("symheli simulate: warning: ")]
    assert len(errors) == 1 and "File too large" in errors[0], proc.stderr
    # a cold compile cache cannot compile under the limit either: at most one warning line saying so
    assert len(lines) - len(errors) <= 1 and "Traceback" not in proc.stderr, proc.stderr
    assert snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "short.toml"]


# --------------------------------------------------------------------------------------- append mode API
def test_claim_and_append_into_an_owned_folder(tmp_path):
    out = tmp_path / "sweep"
    claim_directory(out, command="sweep")
    append_line(out, "rows.jsonl", json.dumps({"k": 0}))
    append_line(out, "rows.jsonl", json.dumps({"k": 1}))
    write_owned(out, "summary.md", "# sweep\n")
    io.release_directory(out)
    whole = (out / "rows.jsonl").read_bytes()
    with open(out / "rows.jsonl", "r+b") as fh:  # a run killed in the middle of its last append
        fh.truncate(len(whole) - 4)
    claim_directory(out, command="sweep")  # --resume: the folder is ours; the cut append is truncated back
    assert read_lines(out, "rows.jsonl") == ['{"k": 0}']
    append_line(out, "rows.jsonl", json.dumps({"k": 1}))
    assert [json.loads(x)["k"] for x in read_lines(out, "rows.jsonl")] == [0, 1]
    marker = json.loads((out / MARKER).read_text())
    assert sorted(marker["files"]) == [io.LOCK, "rows.jsonl", "summary.md"]
    assert marker["files"]["rows.jsonl"]["sha256"] == hashlib.sha256((out / "rows.jsonl").read_bytes()).hexdigest()
    io.release_directory(out)
    check_output_target(out, command="sweep")  # still replaceable: every file is accounted for
    with pytest.raises(OutputError, match=r"written by `symheli sweep`, not by `symheli simulate`"):
        check_output_target(out, command="simulate")
    (out / "other.csv").write_text("x")
    with pytest.raises(OutputError, match=r"other\.csv"):
        claim_directory(out, command="sweep")
    (out / "other.csv").unlink()
    claim_directory(out, command="sweep")
    with pytest.raises(ValueError, match="newline"):
        append_line(out, "rows.jsonl", "a\nb")
    with pytest.raises(OutputError, match="relative path"):
        append_line(out, "../escape.txt", "x")
    io.release_directory(out)
    with open(out / "rows.jsonl", "ab") as fh:  # the user appends to symheli's file: it is theirs now
        fh.write(b'{"k": 2}\n')
    with pytest.raises(OutputError, match=r"rows\.jsonl', changed since symheli wrote it"):
        claim_directory(out, command="sweep")


def test_claim_refuses_foreign_folder_and_file(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        claim_directory(tmp_path / "f")
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "x").write_text("x")
    with pytest.raises(OutputError, match="did not write"):
        claim_directory(tmp_path / "d")
    assert (tmp_path / "f").read_text() == "x" and (tmp_path / "d" / "x").read_text() == "x"


# --------------------------------------------------------------------------------- class 4: strict JSON
def _strict_loads(text: str):
    def bad(token: str):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=bad)


def test_json_is_strict_everywhere(tmp_path):
    data = {"a": float("nan"), "b": [1.0, float("inf"), -np.inf], "c": np.array([np.nan, 2.0]), "d": np.float64("nan")}
    assert _strict_loads(dumps_json(data)) == {"a": None, "b": [1.0, None, None], "c": [None, 2.0], "d": None}
    write_json(tmp_path / "x.json", data)
    assert _strict_loads((tmp_path / "x.json").read_text())["c"] == [None, 2.0]
    assert _strict_loads(json.dumps(io.strict_json({"n": np.int64(3)}))) == {"n": 3}


def test_simulation_json_is_strict_and_round_trips_nan(tmp_path):
    from symheli.scenario import Scenario
    from symheli.simulation import SimulationResult, simulate

    res = simulate(Scenario.from_toml(_write(tmp_path / "s.toml", GOOD)))
    res.H_hat[3] = np.nan
    path = res.save(tmp_path / "s.json")
    raw = _strict_loads(path.read_text())
    assert raw["H_hat"][3] is None
    back = SimulationResult.load(path)
    assert np.isnan(back.H_hat[3]) and np.array_equal(back.x, res.x)


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_no_nan_in_report_prose_when_estimates_are_missing():
    """The "trustworthy … at most nan" sentence: with non-finite or missing estimates, no NaN is printed."""
    from symheli.cli.gap_report import _interpretation

    stat = {"count": 2, "sup": 1.0, "rms": 0.5, "p50": 0.1, "p90": 0.9}
    nan_stat = {"count": 0, "sup": None, "rms": None, "p50": None, "p90": None}
    data = {
        "statistics": {
            "eps_u": stat, "eps_u_feedforward": stat, "eps_u_lqr": stat, "ratio_sola": stat,
            "ratio_feedforward": stat, "ratio_lqr": {**stat, "p50": float("nan")}, "u_hat_bias_norm": nan_stat,
            "hjb_residual_abs": stat, "hjb_residual_abs_last_half": {**stat, "rms": float("inf")},
        },
        "reference_ocp": {"error_estimates": [
            {"k": 0, "horizon_value": float("nan"), "mesh_value": 1e-8, "horizon_u0": None, "mesh_u0": 1e-7},
        ]},
        "samples": [{"k": 0, "success": True, "eps_u": float("nan")}, {"k": 1, "success": True, "eps_u": 0.1},
                    {"k": 2, "success": True, "eps_u": 0.2}],
    }  # fmt: skip
    text = "\n".join(_interpretation(data))
    assert "nan" not in text.lower() and "inf" not in text.lower()
    assert "could not be estimated" in text
    data["reference_ocp"]["error_estimates"].append(
        {"k": 1, "horizon_value": 1e-9, "mesh_value": 1e-8, "horizon_u0": 1e-8, "mesh_u0": 1e-7}
    )
    text = "\n".join(_interpretation(data))
    assert "trustworthy" in text and "nan" not in text.lower()
    # a gap below the reference's own error is reported as unresolved, not as a measured gap
    data["reference_ocp"]["error_estimates"].append(
        {"k": 2, "horizon_value": 1e-9, "mesh_value": 1e-8, "horizon_u0": 0.05, "mesh_u0": 0.05}
    )
    text = "\n".join(_interpretation(data))
    assert "resolves the gap at 1 of 2 samples" in text and "nan" not in text.lower()


def test_non_finite_solution_is_a_failed_result():
    """A solve that reports success with a non-finite value or control becomes a failed result."""
    from reference_ocp.helicopter import _refuse_non_finite
    from reference_ocp.result import CollocationResult

    for value, u0 in ((float("nan"), np.zeros(4)), (1.0, np.array([0.0, np.inf, 0.0, 0.0]))):
        res = CollocationResult(success=True, status="Solve_Succeeded", message="IPOPT returned …", value=value, u0=u0)
        _refuse_non_finite(res, "the solution")
        assert not res.success and res.status == "NonFinite_Result" and "non-finite" in res.message
    ok = CollocationResult(success=True, status="Solve_Succeeded", message="m", value=1.0, u0=np.zeros(4))
    _refuse_non_finite(ok, "the solution")
    assert ok.success


# ----------------------------------------------------------------------------- class 9: the working tree
def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)


def test_quick_start_writes_only_untracked_ignored_files():
    """`symheli report` (the Quick start) writes reports/default/, which git ignores; timings are never
    tracked; every committed report folder carries the manifest, so regenerating it is allowed."""
    if _git("rev-parse", "--is-inside-work-tree").stdout.strip() != "true":
        pytest.skip("not a git checkout")
    ignored = _git("check-ignore", "reports/default/report.md", "reports/default/timings.json",
                   "reports/helix/timings.json", "runs/helix/simulation.npz").stdout.split()  # fmt: skip
    assert ignored == ["reports/default/report.md", "reports/default/timings.json",
                       "reports/helix/timings.json", "runs/helix/simulation.npz"]  # fmt: skip
    tracked = _git("ls-files", "reports").stdout.split()
    assert tracked and not [p for p in tracked if p.endswith("timings.json") or p.startswith("reports/default/")]
    folders = {Path(p).parent for p in tracked if p.endswith("/report.md")}
    assert Path("reports/helix") in folders
    for folder in folders:
        assert str(folder / MARKER) in tracked, folder
        kind = json.loads((ROOT / folder / MARKER).read_text())["command"]
        is_sweep = (ROOT / folder / "sweep.json").is_file()
        expected = {"validation": "validation"}.get(folder.name, "sweep" if is_sweep else "report")
        assert kind == expected, (folder, kind)
        check_output_target(ROOT / folder, command=kind)  # symheli may replace it: every byte is as recorded
        text = (ROOT / folder / "report.md").read_text()
        assert re.search(r"\b(nan|inf)\b", text, re.IGNORECASE) is None, folder
