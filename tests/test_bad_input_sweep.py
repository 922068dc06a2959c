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
import shutil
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
        with pytest.raises(ClusterError, match="sent nothing within 1 s"):
            connect(f"tcp://127.0.0.1:{port}", timeout=1.0)
        assert time.monotonic() - t0 < 30  # a deadline, not a hang (generous: loaded machine)
    finally:
        srv.close()


def test_closed_port_is_refused():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(ClusterError, match="cannot connect"):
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
