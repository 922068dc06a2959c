"""Ownership by content (issue 25, class "a manifest is not a licence to delete"): symheli deletes or
replaces a file only if its bytes are those it recorded, never through a pattern; a folder only if every
entry is accounted for; the check and the swap leave no window; each folder belongs to one command kind.

Every case plants decoys (user files) and checks their SHA-256 afterwards: nothing symheli did not
write changes.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from bad_input_helpers import GOOD, digests, one_line, snapshot, write_manifest

import symheli.io as io
from symheli.cli import main
from symheli.io import MARKER, OutputError, check_output_target, claim_directory, output_directory, write_text

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def short(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(GOOD)
    return path


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _user_folder(tmp_path: Path) -> Path:
    d = tmp_path / "D"
    d.mkdir()
    (d / "thesis.tex").write_text("\\documentclass{article} years of work")
    (d / "sub").mkdir()
    (d / "sub" / "data.csv").write_text("1,2,3\n")
    return d


@pytest.mark.parametrize(
    "forged",
    [
        {"files": ["thesis.tex"]},  # the old format's list of names
        {"format": "symheli-output/1", "files": ["thesis.tex", "sub/data.csv"]},
        {"products": ["*"]},  # a pattern that used to cross '/'
        {"products": ["thesis.tex", "sub/data.csv"]},  # exact names, but not build products
        {"files": {"thesis.tex": {"sha256": "0" * 64, "size": 3}}},  # a digest that does not match
        {"pending": {"thesis.tex": 1}},  # announced as a temporary file of a process that is gone
    ],
    ids=["names", "format1", "glob_star", "exact_products", "wrong_digest", "pending"],
)
def test_forged_manifest_never_deletes_the_users_files(tmp_path, capsys, short, forged):
    d = _user_folder(tmp_path)
    m = {"format": "symheli-output/2", "state": "complete", "command": "simulate", "files": {}, **forged}
    (d / MARKER).write_text(json.dumps(m))
    before = digests(tmp_path)
    assert main(["simulate", "--scenario", str(short), "--out", str(d), "--no-plots"]) == 2
    line = one_line(capsys.readouterr().err, "simulate")
    assert "'D'" in line or str(d) in line
    assert digests(tmp_path) == before


def test_user_file_named_like_a_temporary_file_is_the_users(tmp_path):
    d = tmp_path / "D"
    with output_directory(d, command="x") as tmp:
        write_text(tmp / "a.txt", "a\n")
    (d / "notes.symheli-tmp").write_text("mine, whatever the suffix")
    (d / ".a.txt.123-abcd.symheli-tmp").write_text("mine too")
    before = digests(tmp_path)
    with pytest.raises(OutputError, match="symheli did not write"), output_directory(d, command="x"):
        pass
    with pytest.raises(OutputError, match="symheli did not write"):
        claim_directory(d, command="x")
    assert digests(tmp_path) == before


def test_a_folder_is_replaced_only_if_every_entry_is_accounted_for(tmp_path):
    d = tmp_path / "D"
    with output_directory(d, command="x") as tmp:
        write_text(tmp / "a.txt", "a\n")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "b.bin").write_bytes(b"\x00\x01")  # written by another library: recorded at the end
    m = json.loads((d / MARKER).read_text())
    assert m["files"]["sub/b.bin"] == {"sha256": hashlib.sha256(b"\x00\x01").hexdigest(), "size": 2}
    assert m["command"] == "x" and m["dirs"] == ["sub"]
    for make, undo in [
        (lambda: (d / "empty_dir").mkdir(), lambda: (d / "empty_dir").rmdir()),
        (lambda: (d / "sub" / "mine.txt").write_text("x"), lambda: (d / "sub" / "mine.txt").unlink()),
        (lambda: (d / "link").symlink_to(tmp_path), lambda: (d / "link").unlink()),
        (lambda: os.mkfifo(d / "fifo"), lambda: (d / "fifo").unlink()),
        (lambda: (d / "a.txt").write_text("edited\n"), lambda: (d / "a.txt").write_text("a\n")),
        (lambda: (d / "a.txt").write_text("a"), lambda: (d / "a.txt").write_text("a\n")),  # truncated
    ]:
        make()
        before = snapshot(tmp_path)
        with pytest.raises(OutputError), output_directory(d, command="x") as tmp:
            (tmp / "new.txt").write_text("new")
        assert snapshot(tmp_path) == before  # nothing changed, no leftovers
        undo()
    (d / "a.txt").unlink()  # a file symheli wrote that the user deleted: no obstacle
    with output_directory(d, command="x") as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in d.iterdir()) == [MARKER, "new.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["D"]


def test_each_folder_belongs_to_one_command(tmp_path, capsys, short):
    sim = tmp_path / "sim"
    assert main(["simulate", "--scenario", str(short), "--out", str(sim), "--no-plots"]) == 0
    assert json.loads((sim / MARKER).read_text())["command"] == "simulate"
    before = digests(tmp_path)
    assert main(["ocp", "--scenario", str(short), "--out", str(sim)]) == 2
    line = one_line(capsys.readouterr().err, "ocp")
    assert "`symheli simulate`" in line and "`symheli ocp`" in line
    with pytest.raises(OutputError, match="`symheli simulate`, not by `symheli sweep`"):
        claim_directory(sim, command="sweep")
    assert digests(tmp_path) == before
    assert main(["simulate", "--scenario", str(short), "--out", str(sim), "--no-plots"]) == 0  # its own kind


def test_stale_partial_folder_is_removed_only_when_proven_ours(tmp_path):
    d = tmp_path / "D"
    with output_directory(d, command="x") as tmp:
        write_text(tmp / "a.txt", "a\n")
    dead = _dead_pid()
    proven = tmp_path / f".D.partial-{dead}-aaaa"
    proven.mkdir()
    (proven / "done.txt").write_text("done")
    (proven / ".half.png.1-ab.symheli-tmp").write_bytes(b"half")
    write_manifest(proven, record=("done.txt",), state="partial", owner=dead,
                   pending={".half.png.1-ab.symheli-tmp": dead})  # fmt: skip
    unlisted = tmp_path / f".D.partial-{dead}-bbbb"  # the reproducer: a manifest and a file it does not list
    unlisted.mkdir()
    (unlisted / "thesis.tex").write_text("mine")
    write_manifest(unlisted, state="partial", owner=dead)
    wrong_owner = tmp_path / f".D.partial-{dead}-cccc"  # a manifest of another process: not this leftover's
    wrong_owner.mkdir()
    (wrong_owner / "x.txt").write_text("x")
    write_manifest(wrong_owner, record=("x.txt",), state="partial", owner=dead + 1)
    decoys = digests(unlisted) | {f"w/{k}": v for k, v in digests(wrong_owner).items()}
    check_output_target(d, command="x")
    assert not proven.exists()
    assert digests(unlisted) | {f"w/{k}": v for k, v in digests(wrong_owner).items()} == decoys


def _writer(folder: str, log: str, seconds: float) -> None:
    """A user's program that keeps creating a file in the folder symheli replaces, then deleting it."""
    created = lost = late = 0
    t_end = time.time() + seconds
    Path(log).write_text("started\n")
    while time.time() < t_end:
        p = Path(folder, f"user-{os.getpid()}-{created}.txt")
        try:
            p.write_text("user data\n")
        except OSError:
            continue
        created += 1
        time.sleep(0.002)
        t0 = time.time()
        while True:  # the file may be away for a moment (in the swapped-out folder): it must come back
            try:
                p.unlink()
                break
            except FileNotFoundError:
                # a loaded machine can hold the swapped-out folder for seconds: only a file that never
                # comes back (60 s) is lost; one away for over 3 s is counted as late
                if time.time() - t0 > 60.0:
                    lost += 1
                    break
                time.sleep(0.001)
        late += time.time() - t0 > 3.0
    Path(log).write_text(json.dumps({"created": created, "lost": lost, "late": late}))


def test_no_window_between_the_check_and_the_swap(tmp_path):
    """A concurrent writer keeps putting a file into D while symheli replaces D: not one user file is ever
    deleted (symheli used to delete 7 in 300 tries); replacements go through while D is clean."""
    d = tmp_path / "D"
    with output_directory(d, command="x") as tmp:
        write_text(tmp / "a.txt", "a\n")
    log = tmp_path / "writer.log"
    proc = mp.get_context("spawn").Process(target=_writer, args=(str(d), str(log), 4.0))
    proc.start()
    t0 = time.time()
    while not log.exists():
        assert time.time() - t0 < 120 and proc.is_alive()
        time.sleep(0.01)
    tries = 0
    while proc.is_alive() and tries < 2000:
        tries += 1
        try:
            with output_directory(d, command="x") as tmp:
                write_text(tmp / "a.txt", "a\n")
        except OutputError:
            pass
    proc.join(timeout=180)
    result = json.loads(log.read_text())
    assert result["created"] > 50 and result["lost"] == 0, result
    assert sorted(p.name for p in tmp_path.iterdir()) == ["D", "writer.log"]  # nothing left behind
    assert not [p for p in d.iterdir() if p.name.startswith("user-")]


def test_a_swap_lost_to_a_late_user_file_is_undone(tmp_path, monkeypatch):
    """Deterministic version: the user's file appears after the check, before the exchange."""
    d = tmp_path / "D"
    with output_directory(d, command="x") as tmp:
        write_text(tmp / "a.txt", "a\n")
    real = io._exchange

    def late_user_then_exchange(a, b):
        (Path(b) / "late.txt").write_text("the user's, written just now")
        return real(a, b)

    monkeypatch.setattr(io, "_exchange", late_user_then_exchange)
    with pytest.raises(OutputError, match=r"late\.txt"), output_directory(d, command="x") as tmp:
        write_text(tmp / "a.txt", "new\n")
    assert sorted(p.name for p in d.iterdir()) == [MARKER, "a.txt", "late.txt"]
    assert (d / "a.txt").read_text() == "a\n" and (d / "late.txt").read_text().startswith("the user's")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["D"]


def test_temporary_names_are_unique_per_process_and_cleaned(tmp_path):
    d = tmp_path / "D"
    seen = []
    real = io._new_temp_name

    def spy(path):
        name = real(path)
        seen.append(name.name)
        return name

    io._new_temp_name, saved = spy, io._new_temp_name
    try:
        with output_directory(d, command="x") as tmp:
            write_text(tmp / "a.txt", "a\n")
            write_text(tmp / "a.txt", "b\n")
    finally:
        io._new_temp_name = saved
    assert len(set(seen)) == 2 and all(f".{os.getpid()}-" in n for n in seen)
    assert sorted(p.name for p in d.iterdir()) == [MARKER, "a.txt"]
    m = json.loads((d / MARKER).read_text())
    assert m["pending"] == {} and (d / "a.txt").read_text() == "b\n"
    assert m["files"]["a.txt"]["sha256"] == hashlib.sha256(b"b\n").hexdigest()


def test_claim_lock_stops_a_second_process(tmp_path):
    d = tmp_path / "D"
    claim_directory(d, command="sweep")
    code = (
        "import sys; from symheli.io import claim_directory, OutputError\n"
        f"try: claim_directory({str(d)!r}, command='sweep')\n"
        "except OutputError as e: print(e); sys.exit(3)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 3 and "being written by another symheli process" in proc.stdout
    io.release_directory(d)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_append_through_a_symlink_is_refused(tmp_path):
    d = tmp_path / "D"
    outside = tmp_path / "outside.csv"
    outside.write_text("the user's file\n")
    claim_directory(d, command="sweep")
    io.append_line(d, "table.csv", "a,b")
    io.release_directory(d)
    (d / "table.csv").unlink()
    (d / "table.csv").symlink_to(outside)
    before = digests(tmp_path)
    with pytest.raises(OutputError, match=r"table\.csv"):
        claim_directory(d, command="sweep")
    assert digests(tmp_path) == before and (d / "table.csv").is_symlink()
