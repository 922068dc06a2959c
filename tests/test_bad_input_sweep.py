"""A resume trusts no row it cannot check; nothing waits for ever (issue 25).

Part 1, the table API (``reference_ocp.sweep``, no manifest): every kept row must parse completely, be
unique, have an index of the sweep and the t0 and state the sweep gives that index, bit for bit.
Part 2, the cluster: a malformed ``--scheduler`` is refused, a silent TCP listener or a cluster without
workers ends with one line after a documented timeout (real sockets, a real Dask scheduler).
Part 3, ``symheli sweep`` itself (real LocalClusters and processes): see the end of the file.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import sweep_systems as ss
from bad_input_helpers import digests

from reference_ocp import CollocationOptions, Controller, sweep
from symheli.cluster import ClusterError, check_scheduler_address, connect
from symheli.errors import ParameterError

ROOT = Path(__file__).resolve().parents[1]
COARSE = CollocationOptions(degree=3, intervals=20, grading=100.0)
LQR = [Controller("lqr", "lqr")]


def _sweep(table: Path, states: np.ndarray, resume: bool = False):
    system, _, _ = ss.converse_sine()
    return sweep(system, states, controllers=LQR, batch_size=2, table=table, resume=resume, estimate_error=False,
                 options=COARSE)  # fmt: skip


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """A finished 6-sample table of the converse-HJB system (seed-5 states) and the same for other states."""
    tmp = tmp_path_factory.mktemp("tables")
    _sweep(tmp / "full.csv", ss.states(6, seed=5))
    _sweep(tmp / "other.csv", ss.states(6, seed=6))
    return tmp


def _lines(path: Path) -> list[bytes]:
    return path.read_bytes().splitlines(keepends=True)


def _resume_refused(path: Path, *words: str) -> None:
    before = path.read_bytes()
    with pytest.raises(ParameterError) as exc:
        _sweep(path, ss.states(6, seed=5), resume=True)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg, msg
    for w in words:
        assert w in msg, (w, msg)
    assert path.read_bytes() == before  # refused before anything was appended


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        ("duplicate_conflicting", ("repeats sample index 2",)),
        ("row_of_another_seed", ("x_0 of sample 3", "another sweep")),
        ("index_out_of_range", ("sample index 99", "[0, 5]")),
        ("t0_changed", ("t0 of sample 1",)),
        ("field_missing_inside", ("fields, expected",)),
        ("not_a_number", ("line 3",)),
        ("byte_0xff", ("UTF-8", "0xff")),
        ("empty_index", ("must not be empty",)),
    ],
)
def test_resume_refuses_rows_that_are_not_the_samples(full, tmp_path, edit, words):
    path = tmp_path / "t.csv"
    lines = _lines(full / "full.csv")
    other = _lines(full / "other.csv")
    if edit == "duplicate_conflicting":
        dup = lines[3].replace(b",True,", b",False,", 1)
        lines.append(dup)
    elif edit == "row_of_another_seed":
        lines[4] = other[4]  # the same index 3 from another set of states
    elif edit == "index_out_of_range":
        lines[5] = b"99" + lines[5][lines[5].index(b",") :]
    elif edit == "t0_changed":
        parts = lines[2].split(b",")
        parts[1] = b"1e-300"
        lines[2] = b",".join(parts)
    elif edit == "field_missing_inside":
        lines[2] = lines[2].rsplit(b",", 1)[0] + b"\n"
    elif edit == "not_a_number":
        parts = lines[2].split(b",")
        parts[2] = b"1.0.0"
        lines[2] = b",".join(parts)
    elif edit == "byte_0xff":
        lines[3] = lines[3].replace(b"True", b"Tr\xffe", 1)
    elif edit == "empty_index":
        lines[4] = lines[4][lines[4].index(b",") :]
    path.write_bytes(b"".join(lines))
    _resume_refused(path, *words)


@pytest.mark.parametrize("cut", ["inside_last_field", "after_a_comma", "before_the_newline_only"])
def test_a_cut_last_row_is_recomputed_not_kept(full, tmp_path, cut):
    """The last row cut by a kill (no newline) is dropped and recomputed: the table ends as the uninterrupted
    one (it used to keep the cut number, or an empty cell)."""
    path = tmp_path / "t.csv"
    data = (full / "full.csv").read_bytes()
    last = data.rstrip(b"\n").rfind(b"\n") + 1
    if cut == "inside_last_field":
        data = data[:-4]
    elif cut == "after_a_comma":
        data = data[: data.rfind(b",") + 1]
    else:
        data = data[:-1]
    assert len(data) > last
    path.write_bytes(data)
    _sweep(path, ss.states(6, seed=5), resume=True)
    assert path.read_bytes() == (full / "full.csv").read_bytes()


def test_table_through_a_symlink_or_fifo_is_refused(full, tmp_path):
    target = tmp_path / "elsewhere.csv"
    shutil.copy(full / "full.csv", target)
    link = tmp_path / "t.csv"
    link.symlink_to(target)
    before = digests(tmp_path)
    with pytest.raises(ParameterError, match="symbolic link"):
        _sweep(link, ss.states(6, seed=5), resume=True)
    assert digests(tmp_path) == before  # nothing appended to the file outside
    fifo = tmp_path / "f.csv"
    os.mkfifo(fifo)
    with pytest.raises(ParameterError, match="FIFO"):
        _sweep(fifo, ss.states(6, seed=5), resume=True)


# ------------------------------------------------------------------------------------------- cluster
@pytest.mark.parametrize(
    ("address", "words"),
    [
        ("", ("--scheduler must be",)),
        ("   ", ("--scheduler must be",)),
        ("bogus://x:1", ("unknown scheme 'bogus://'",)),
        ("tcp://host", ("port",)),
        ("tcp://host:99999", ("port",)),
        ("tcp://host:abc", ("port",)),
        ("tcp://:8786", ("host",)),
        ("tcp://h:1/path", ("port",)),
        ("tcp://a b:1", ("--scheduler",)),
    ],
)
def test_malformed_scheduler_address_refused(address, words):
    with pytest.raises(ParameterError) as exc:
        check_scheduler_address(address)
    for w in words:
        assert w in str(exc.value)


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:8786", "127.0.0.1:8786", "tls://h.example:1", "inproc://x"])
def test_good_scheduler_addresses_pass(address):
    assert check_scheduler_address(address) == address


def test_silent_tcp_listener_is_refused_within_the_deadline():
    """A listener that accepts and never answers (Dask's own timeout waits for ever there)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    port = srv.getsockname()[1]
    try:
        t0 = time.monotonic()
        with pytest.raises(ParameterError, match="sent nothing within 1 s"):
            connect(f"tcp://127.0.0.1:{port}", timeout=1.0)
        assert time.monotonic() - t0 < 30  # a deadline, not a hang (generous: loaded machine)
    finally:
        srv.close()


def test_closed_port_is_refused():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(ParameterError, match="cannot connect"):
        connect(f"tcp://127.0.0.1:{port}", timeout=2.0)


def _scheduler_process(tmp_path: Path):
    """A real `dask scheduler` process (no workers); returns (process, address)."""
    file = tmp_path / "scheduler.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
         "--dashboard-address", ":0", "--scheduler-file", str(file)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    t0 = time.monotonic()
    while not file.exists() or not file.read_text().strip():
        assert proc.poll() is None and time.monotonic() - t0 < 120, "scheduler did not start"
        time.sleep(0.1)
    return proc, json.loads(file.read_text())["address"]


def test_cluster_without_workers_gives_up_after_the_timeout(tmp_path):
    """A real scheduler with no worker: the sweep says so and stops after the no-worker timeout."""
    proc, address = _scheduler_process(tmp_path)
    try:
        client = connect(address, timeout=20.0)
        try:
            system, _, _ = ss.converse_sine()
            t0 = time.monotonic()
            from reference_ocp.sweep import ControlAffineBuilder, run_batches

            builder = ControlAffineBuilder.from_system(system, COARSE)
            items = [(k, 0.0, x.tolist()) for k, x in enumerate(ss.states(4, seed=5))]
            with pytest.raises(ClusterError, match="no worker for 2 s") as exc:
                run_batches(builder, items, LQR, client=client, batch_size=2, estimate_error=False,
                            no_worker_timeout=2.0)  # fmt: skip
            assert "--resume" in str(exc.value) and "\n" not in str(exc.value)
            assert time.monotonic() - t0 < 60
        finally:
            client.close()
    finally:
        proc.terminate()
        proc.wait(timeout=60)


def test_the_only_worker_dying_ends_the_wait(tmp_path):
    """The cluster's only worker is killed mid-sweep (a real `dask worker` process): one ClusterError."""
    proc, address = _scheduler_process(tmp_path)
    worker = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--no-nanny",
         "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env=dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests")])),
    )  # fmt: skip
    try:
        client = connect(address, timeout=20.0)
        try:
            client.wait_for_workers(1, timeout=120)
            system, _, _ = ss.converse_sine()
            from reference_ocp.sweep import ControlAffineBuilder, run_batches

            builder = ControlAffineBuilder.from_system(system, COARSE)
            items = [(k, 0.0, x.tolist()) for k, x in enumerate(ss.states(40, seed=5))]
            seen = []

            def progress(done, total):
                seen.append(done)
                if done >= 2 and worker.poll() is None:
                    worker.kill()

            with pytest.raises(ClusterError, match="no worker for 3 s"):
                run_batches(builder, items, LQR, client=client, batch_size=2, estimate_error=False,
                            progress=progress, no_worker_timeout=3.0)  # fmt: skip
            assert max(seen) < 40
        finally:
            client.close()
    finally:
        worker.kill()
        worker.wait(timeout=60)
        proc.terminate()
        proc.wait(timeout=60)


# ------------------------------------------------------------------------------------- symheli sweep
SMALL = ROOT / "symheli" / "scenarios" / "small.toml"
_CMD = [sys.executable, "-c", "import sys; from symheli.cli import main; sys.exit(main())", "sweep"]


def _tiny(tmp: Path, sweep_table: str = 'samples = 4\nbatch_size = 2\ncontrollers = ["lqr"]\n',
          name: str = "tiny", extra: str = "") -> Path:  # fmt: skip
    text = SMALL.read_text().replace('name = "small"', f'name = "{name}"').replace("intervals = 30", "intervals = 15")
    text = text.split("\n[sweep]")[0]  # small's own Υ (its last table), replaced by the test's table
    text = re.sub(r"(?m)^tol = .*$", "tol = 0.01", re.sub(r"(?m)^u_tol = .*$", "u_tol = 0.1", text))
    if extra:  # replaces the scenario's own top-level key
        key = extra.split("=")[0].strip()
        text = re.sub(rf"(?m)^{key} = .*$", extra.strip(), text)
    path = tmp / f"{name}.toml"
    path.write_text(text + "\n[sweep]\n" + sweep_table)
    return path


def _cli(capsys, *args: str) -> tuple[int, str]:
    from symheli.cli import main

    code = main(["sweep", *args])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err
    return code, (lines[-1] if lines else "")


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """Two finished tiny sweeps (seed 0 and seed 1) of 4 samples, LQR only, one worker."""
    tmp = tmp_path_factory.mktemp("sweeps")
    sc = _tiny(tmp)
    from symheli.cli import main

    for seed in ("0", "1"):
        out = tmp / f"seed{seed}"
        assert main(["sweep", "--scenario", str(sc), "--workers", "1", "--seed", seed, "--out", str(out),
                     "--quiet"]) == 0  # fmt: skip
    return tmp


def _copy(finished: Path, tmp_path: Path, seed: str = "0") -> Path:
    out = tmp_path / "run"
    shutil.copytree(finished / f"seed{seed}", out, symlinks=True)
    return out


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        ("sweep_json_truncated", ("sweep.json", "not valid JSON")),
        ("sweep_json_list", ("sweep.json", "not a sweep definition", "list")),
        ("sweep_json_seed_edited", ("sweep.json", "digest")),
        ("sweep_json_fifo", ("sweep.json", "FIFO")),
        ("table_0xff", ("table.csv", "changed since symheli wrote it")),
        ("table_row_cut", ("table.csv", "changed since symheli wrote it")),
        ("table_of_seed_1", ("table.csv", "changed since symheli wrote it")),
        ("table_symlink_outside", ("table.csv",)),
        ("success_flipped", ("table.csv", "changed since symheli wrote it")),
        ("sweep_json_deleted", ("holds no sweep", "sweep.json missing")),
    ],
)
def test_resume_refuses_a_changed_sweep_in_one_line(finished, tmp_path, capsys, edit, words):
    out = _copy(finished, tmp_path)
    sj, table = out / "sweep.json", out / "table.csv"
    outside = tmp_path / "outside.csv"
    if edit == "sweep_json_truncated":
        sj.write_bytes(sj.read_bytes()[:-40])
    elif edit == "sweep_json_list":
        sj.write_text("[1, 2, 3]\n")
    elif edit == "sweep_json_seed_edited":
        d = json.loads(sj.read_text())
        d["definition"]["seed"] = 1  # the reproducer: the rows are seed 0's, the file now says seed 1
        sj.write_text(json.dumps(d))
    elif edit == "sweep_json_fifo":
        sj.unlink()
        os.mkfifo(sj)
    elif edit == "table_0xff":
        table.write_bytes(table.read_bytes().replace(b"True", b"Tr\xffe", 1))
    elif edit == "table_row_cut":
        table.write_bytes(table.read_bytes()[:-5])
    elif edit == "table_of_seed_1":
        shutil.copy(finished / "seed1" / "table.csv", table)
    elif edit == "table_symlink_outside":
        shutil.copy(table, outside)
        table.unlink()
        table.symlink_to(outside)
    elif edit == "success_flipped":
        table.write_bytes(table.read_bytes().replace(b",True,", b",False,", 1))
    elif edit == "sweep_json_deleted":
        sj.unlink()
    before = digests(tmp_path)
    seed = "1" if edit == "sweep_json_seed_edited" else "0"
    code, line = _cli(capsys, "--scenario", str(finished / "tiny.toml"), "--workers", "1", "--out", str(out),
                      "--resume", "--quiet", "--seed", seed)  # fmt: skip
    assert code == 2, line
    assert line.startswith("symheli sweep: error: ")
    for w in words:
        assert w in line, (w, line)
    assert digests(tmp_path) == before  # nothing changed, also not the file outside --out


def test_rerun_with_another_seed_after_deleting_sweep_json_is_refused(finished, tmp_path, capsys):
    """It used to publish seed-0 rows as seed 1."""
    out = _copy(finished, tmp_path)
    (out / "sweep.json").unlink()
    before = digests(tmp_path)
    code, line = _cli(capsys, "--scenario", str(finished / "tiny.toml"), "--seed", "1", "--out", str(out), "--quiet")
    assert code == 2 and "holds a sweep table (table.csv) without its sweep.json" in line
    assert digests(tmp_path) == before


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--scheduler", "bogus://x:1"], ("--scheduler", "bogus://")),
        (["--scheduler="], ("--scheduler must be",)),
        (["--samples", "30000000"], ("--samples", "1000000", "documented limit")),
    ],
)
def test_bad_sweep_arguments_refused_before_anything_is_written(tmp_path, capsys, args, words):
    out = tmp_path / "o"
    code, line = _cli(capsys, "--scenario", str(_tiny(tmp_path)), "--out", str(out), "--quiet", *args)
    assert code == 2
    for w in words:
        assert w in line, (w, line)
    assert not out.exists()


def test_refused_resume_creates_no_folders(tmp_path, capsys):
    out = tmp_path / "a" / "b" / "c"
    code, line = _cli(capsys, "--scenario", str(_tiny(tmp_path)), "--out", str(out), "--resume", "--quiet")
    assert code == 2 and "holds no sweep" in line
    assert not (tmp_path / "a").exists()


def test_a_failed_learning_flight_is_refused_not_evaluated(tmp_path, capsys):
    """SOLA used to be evaluated with untrained weights (norm 0) and the sweep exited 0."""
    sc = _tiny(tmp_path, 'samples = 2\nbatch_size = 2\ncontrollers = ["sola", "lqr"]\n', name="wild",
               extra="initial_offset = [0,0,0, 0,0,0, 0,0,0, 100,100,0]\n")  # fmt: skip
    out = tmp_path / "o"
    code, line = _cli(capsys, "--scenario", str(sc), "--out", str(out), "--quiet", "--workers", "1")
    assert code == 2 and "learning flight" in line and "failed" in line and "sola" in line
    assert not out.exists()


def test_sweep_and_simulate_never_take_over_each_others_folders(finished, tmp_path, capsys):
    from symheli.cli import main

    sw = _copy(finished, tmp_path)
    before = digests(tmp_path)
    assert main(["simulate", "--scenario", str(finished / "tiny.toml"), "--out", str(sw), "--no-plots"]) == 2
    assert "`symheli sweep`, not by `symheli simulate`" in capsys.readouterr().err
    sim = tmp_path / "sim"
    assert main(["simulate", "--scenario", str(finished / "tiny.toml"), "--out", str(sim), "--no-plots"]) == 0
    capsys.readouterr()
    before = digests(tmp_path)
    code, line = _cli(capsys, "--scenario", str(finished / "tiny.toml"), "--out", str(sim), "--quiet")
    assert code == 2 and "`symheli simulate`, not by `symheli sweep`" in line
    assert digests(tmp_path) == before


def test_own_leftover_temporary_file_does_not_block_a_resume(finished, tmp_path, capsys):
    """A run killed while saving a figure leaves its announced temporary file: the next resume removes it
    (it used to refuse the folder because of `.ecdf.tmp.png`) and finishes with the same table."""
    out = _copy(finished, tmp_path)
    code = (
        "import os, signal\n"
        "from symheli.io import claim_directory, owned_temp\n"
        f"claim_directory({str(out)!r}, command='sweep')\n"
        f"with owned_temp({str(out / 'ecdf.png')!r}) as tmp:\n"
        "    open(tmp, 'wb').write(b'half a png')\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=120)
    assert proc.returncode == -signal.SIGKILL
    left = [p.name for p in out.iterdir() if p.name.endswith(".symheli-tmp")]
    assert len(left) == 1 and left[0].startswith(".ecdf.png.")
    code, line = _cli(capsys, "--scenario", str(finished / "tiny.toml"), "--workers", "1", "--out", str(out),
                      "--resume", "--quiet")  # fmt: skip
    assert code == 0, line
    assert not [p for p in out.iterdir() if p.name.endswith(".symheli-tmp")]
    assert (out / "table.csv").read_bytes() == (finished / "seed0" / "table.csv").read_bytes()


def _spawn_sweep(args: list[str], cwd: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    return subprocess.Popen([*_CMD, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=cwd, start_new_session=True)  # fmt: skip


def _wait_rows(table: Path, proc: subprocess.Popen, rows: int, timeout: float = 300) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        assert proc.poll() is None, proc.communicate()
        if table.exists() and table.read_bytes().count(b"\n") >= rows + 1:
            return
        time.sleep(0.05)
    pytest.fail("the sweep never wrote its rows")


def test_ctrl_c_in_a_sweep_prints_one_line_and_keeps_the_rows(tmp_path):
    """SIGINT to the whole process group, as a terminal's Ctrl-C: exit 130, one line, no Dask traceback."""
    sc = _tiny(tmp_path, 'samples = 12\nbatch_size = 2\ncontrollers = ["lqr"]\n')
    out = tmp_path / "o"
    proc = _spawn_sweep(["--scenario", str(sc), "--workers", "1", "--out", str(out), "--quiet"], tmp_path)
    _wait_rows(out / "table.csv", proc, 2)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert proc.returncode == 130, err
    assert len(lines) == 1, err
    kept = re.fullmatch(r"symheli sweep: interrupted; (\d+) finished rows are kept in (.+) — continue with --resume",
                        lines[0])
    assert kept and kept.group(2) == str(out / "table.csv"), lines[0]
    n_rows = sum(1 for _ in (out / "table.csv").open()) - 1
    assert int(kept.group(1)) == n_rows >= 2  # the count it names is the table's
    assert "Traceback" not in err
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".o.")]


def test_two_sweeps_on_one_out_the_second_is_refused(tmp_path, capsys):
    sc = _tiny(tmp_path, 'samples = 12\nbatch_size = 2\ncontrollers = ["lqr"]\n')
    out = tmp_path / "o"
    proc = _spawn_sweep(["--scenario", str(sc), "--workers", "1", "--out", str(out), "--quiet"], tmp_path)
    try:
        _wait_rows(out / "table.csv", proc, 2)
        code, line = _cli(capsys, "--scenario", str(sc), "--workers", "1", "--out", str(out), "--resume", "--quiet")
        assert code == 2 and "being written by another symheli process" in line, line
    finally:
        _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    rows = (out / "table.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]] == list(range(12))


def test_sigkill_mid_sweep_then_resume_gives_the_uninterrupted_table(finished, tmp_path, capsys):
    """A real SIGKILL of the sweep (client and workers) after its first batch: the folder stays symheli's
    (locked no more, every entry accounted for) and --resume gives the same bytes as an uninterrupted run."""
    out = tmp_path / "o"
    sc = finished / "tiny.toml"
    proc = _spawn_sweep(["--scenario", str(sc), "--workers", "1", "--out", str(out), "--quiet"], tmp_path)
    _wait_rows(out / "table.csv", proc, 2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=120)
    kept = (out / "table.csv").read_bytes().count(b"\n") - 1
    if kept >= 4:
        pytest.skip("the sweep finished before the kill (machine too fast or too slow)")
    code, line = _cli(capsys, "--scenario", str(sc), "--workers", "1", "--out", str(out), "--resume", "--quiet")
    assert code == 0, line
    assert (out / "table.csv").read_bytes() == (finished / "seed0" / "table.csv").read_bytes()
    assert not [p for p in out.iterdir() if p.name.endswith(".symheli-tmp")]
