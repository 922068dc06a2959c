"""Fault injection with real processes (issue 16, class 3): Ctrl-C (SIGINT) at several moments of a
report stops it with exit 130, the previous report byte-identical and nothing left behind; SIGKILL at
the same moments leaves the previous report intact, and the next run cleans up what the killed one left.

The moments are found by watching the process's stderr (its progress lines) and its compile cache, never
by hooks in the code: "flight" = right after the first line (the flight loop is being compiled into a
fresh cache, or flown), "ocp_build" = once the flight's compiled loops are in the cache, "solve" = just
after the first sample's progress line (the second sample's IPOPT solves; CasADi's own warning
``KeyboardInterruptException`` in stderr shows the interrupt landed inside IPOPT; up to three delays are
tried until it does, and the invariants are checked on every attempt), "figures" = right after
the last progress line (the figures and files of the report are being written).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytest
from bad_input_helpers import snapshot

from symheli.io import MARKER, output_directory

ROOT = Path(__file__).resolve().parents[1]

TINY = """name = "tiny"
duration = 1.0
dt = 0.005
[reference]
kind = "hover"
[critic]
basis = "quadratic"
[report]
samples = 2
horizon = 3.0
intervals = 40
degree = 3
grading = 4.0
error_samples = "all"
"""


@pytest.fixture(scope="module")
def shared_cache(tmp_path_factory):
    """The test session's compile cache if set (warm on reruns), else a private one."""
    env = os.environ.get("SYMHELI_CACHE")
    if env and Path(env).is_dir():
        return Path(env)
    d = tmp_path_factory.mktemp("cache")
    d.chmod(0o700)
    return d


class Run:
    """``symheli report`` of the tiny scenario in a real process, its stderr collected as it comes."""

    def __init__(self, tmp: Path, out: Path, cache: Path) -> None:
        scenario = tmp / "tiny.toml"
        scenario.write_text(TINY)
        env = dict(os.environ, PYTHONPATH=str(ROOT), SYMHELI_CACHE=str(cache), MPLBACKEND="Agg")
        self.cache = cache
        self.err = b""
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "symheli.cli", "report", "--scenario", str(scenario), "--out", str(out)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=tmp,
        )  # fmt: skip
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for chunk in iter(lambda: self.proc.stderr.read1(4096), b""):
            self.err += chunk

    def wait_for(self, condition, timeout: float = 240.0) -> None:
        t0 = time.monotonic()
        while not condition():
            assert self.proc.poll() is None, f"exited early ({self.proc.returncode}): {self.err.decode()}"
            assert time.monotonic() - t0 < timeout, f"moment never came: {self.err.decode()}"
            time.sleep(0.02)

    def finish(self, timeout: float = 120.0) -> int:
        rc = self.proc.wait(timeout=timeout)
        self._reader.join(timeout=10)
        return rc


def _moment(run: Run, moment: str, attempt: int = 0) -> None:
    if moment == "flight":
        run.wait_for(lambda: b"flying the scenario" in run.err)
    elif moment == "ocp_build":
        run.wait_for(lambda: len(list(run.cache.glob("closed_loop_*.json"))) >= 2)
        time.sleep(0.3)
    elif moment == "solve":
        run.wait_for(lambda: b" 1/2 " in run.err)
        time.sleep((0.6, 1.0, 0.3)[attempt])  # the second sample's solves take ~1-2 s here
    elif moment == "figures":
        run.wait_for(lambda: b" 2/2 " in run.err)
        time.sleep(0.05)
    else:  # pragma: no cover
        raise ValueError(moment)


def _previous(out: Path) -> dict:
    with output_directory(out, command="report") as tmp:
        (tmp / "report.md").write_text("# the previous report\n")
        (tmp / "data.json").write_text('{"previous": true}\n')
    return snapshot(out)


def _cache_for(moment: str, tmp: Path, shared: Path) -> Path:
    if moment in ("flight", "ocp_build"):  # a fresh cache: the flight compiles its loops (gcc subprocesses)
        fresh = tmp / "fresh-cache"
        fresh.mkdir(mode=0o700)
        return fresh
    return shared


SLOW = pytest.mark.slow


@pytest.mark.parametrize(
    "moment", ["flight", "solve", pytest.param("ocp_build", marks=SLOW), pytest.param("figures", marks=SLOW)]
)
def test_sigint_stops_with_130_and_keeps_the_previous_report(tmp_path, shared_cache, moment):
    out = tmp_path / "report"
    before = _previous(out)
    landed_in_ipopt = False
    for attempt in range(3 if moment == "solve" else 1):
        (tmp_path / f"a{attempt}").mkdir()
        run = Run(tmp_path, out, _cache_for(moment, tmp_path / f"a{attempt}", shared_cache))
        _moment(run, moment, attempt)
        t_sig = time.monotonic()
        run.proc.send_signal(signal.SIGINT)
        rc = run.finish()
        stopped_in = time.monotonic() - t_sig
        err = run.err.decode()
        assert rc == 130, err
        assert err.rstrip().splitlines()[-1] == "symheli report: interrupted; previous output left unchanged", err
        assert "Traceback" not in err
        assert stopped_in < 30, stopped_in  # promptly: not after the remaining solves
        assert snapshot(out) == before  # byte-identical
        assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("a")) == ["report", "tiny.toml"]
        landed_in_ipopt = "KeyboardInterruptException" in err
        if moment != "solve" or landed_in_ipopt:
            break
    if moment == "solve" and not landed_in_ipopt:  # timing under load; the IPOPT path itself is covered
        # deterministically by test_python_api_solve_is_interruptible (which fails without the fix)
        warnings.warn("the SIGINT never landed inside an IPOPT solve in 3 attempts", stacklevel=1)


@pytest.mark.parametrize(
    "moment", ["flight", "figures", pytest.param("ocp_build", marks=SLOW), pytest.param("solve", marks=SLOW)]
)
def test_sigkill_keeps_the_previous_report_and_the_next_run_cleans_up(tmp_path, shared_cache, moment):
    out = tmp_path / "report"
    before = _previous(out)
    (tmp_path / "a0").mkdir()
    run = Run(tmp_path, out, _cache_for(moment, tmp_path / "a0", shared_cache))
    _moment(run, moment)
    run.proc.kill()
    assert run.finish() == -signal.SIGKILL
    assert snapshot(out) == before
    leftovers = [p for p in tmp_path.iterdir() if p.name.startswith(".report.")]
    for p in leftovers:  # whatever the killed run left carries the marker, so it is recognised as symheli's
        assert p.name.startswith(".report.partial-") and (p / MARKER).is_file(), p
    # the next run on the same folder (here a cheap one: a report writer that writes one file) removes
    # them (every entry is accounted for: files recorded as finished, temporary names announced) and replaces it
    env = dict(os.environ, PYTHONPATH=str(ROOT), SYMHELI_CACHE=str(shared_cache), MPLBACKEND="Agg")
    code = ("from symheli.io import output_directory, write_text\n"
            f"with output_directory({str(out)!r}, command='report') as tmp:\n"
            "    write_text(tmp / 'report.md', 'next\\n')\n")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240, env=env,
                          cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a0", "report", "tiny.toml"]
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "report.md"]


def test_python_api_solve_is_interruptible(tmp_path):
    """From Python (no CLI): SIGINT during a reference solve raises KeyboardInterrupt instead of being
    swallowed by CasADi/IPOPT (before: the solve went on and returned a result)."""
    from reference_ocp.helicopter import HelicopterOCP, options_from_report
    from symheli.scenario import Scenario

    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    offset = (3.0, -2.0, 2.0, 0.2, -0.2, 1.0, 1.0, 0.5, -0.5, 0.2, 0.2, 0.2)  # far off: IPOPT needs iterations
    sc = Scenario.from_toml(path).replace(initial_offset=offset)
    # a mesh fine enough that one solve lasts long enough to be hit inside IPOPT on a fast machine
    ocp = HelicopterOCP(sc, options_from_report(sc.report).replace(intervals=300))
    xa0 = ocp.closed_loop.initial_state()[:14]
    first = ocp.ocp.solve(xa0, 0.0, warm_start=False)  # CasADi's one-time setup
    assert first.success and first.iterations >= 5
    t1 = time.monotonic()
    assert ocp.ocp.solve(xa0, 0.0, warm_start=False).success  # the same solve again: how long it lasts
    duration = time.monotonic() - t1
    timer = threading.Timer(duration / 3, os.kill, (os.getpid(), signal.SIGINT))  # a third of the way in
    t0 = time.monotonic()
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):  # the collocation solve itself: nearly all of it inside IPOPT
            ocp.ocp.solve(xa0, 0.0, warm_start=False)
    finally:
        timer.cancel()
    assert time.monotonic() - t0 < 20
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handler is gone again


def test_an_error_after_a_recorded_interrupt_is_an_interrupt(monkeypatch, capsys):
    """CasADi may turn a Ctrl-C into a RuntimeError (or a failed solve that later breaks something): once
    SIGINT was recorded, whatever the command raises ends it as an interrupt (130), not as an error (1)."""
    import symheli.cli as cli

    def command(args) -> int:
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)  # the handler raises KeyboardInterrupt here …
        except KeyboardInterrupt:
            pass  # … which a library swallows, then fails for that reason
        raise RuntimeError("KeyboardInterruptException")

    monkeypatch.setattr(cli.scenarios, "run", command)
    assert cli.main(["scenarios"]) == 130
    err = capsys.readouterr().err
    assert err.strip() == "symheli scenarios: interrupted; previous output left unchanged"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
