"""Files symheli reads are opened only if they are regular files, their size checked before reading; an
ambiguous scenario name is refused; a cache that cannot compile warns once and says why; limits that
used to overflow are refused in one line (issue 25: hangs, tracebacks and unclear messages).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from bad_input_helpers import GOOD, one_line, snapshot

from symheli.cli import main
from symheli.compiled import CacheWarning, CompilerUnavailableError, compile_function
from symheli.errors import ParameterError, ScenarioError
from symheli.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def work(tmp_path, monkeypatch):
    w = tmp_path / "work"
    w.mkdir()
    monkeypatch.chdir(w)
    return w


def _in_thread(fn, timeout: float = 60.0):
    """Run ``fn`` in a thread; fail (instead of hanging the suite) if it does not return in time."""
    box: dict = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # handed to the test
            box["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), "blocked"
    if "error" in box:
        raise box["error"]
    return box.get("value")


def test_fifo_as_scenario_file_is_refused_without_blocking(work, capsys):
    fifo = work / "s.toml"
    os.mkfifo(fifo)
    code = _in_thread(lambda: main(["simulate", "--scenario", str(fifo), "--no-plots"]))
    assert code == 2
    line = one_line(capsys.readouterr().err, "simulate")
    assert "s.toml" in line and "FIFO" in line and "not a regular file" in line


def test_symlink_to_dev_zero_is_refused_before_reading(work, capsys):
    link = work / "zero.toml"
    link.symlink_to("/dev/zero")
    code = _in_thread(lambda: main(["simulate", "--scenario", str(link), "--no-plots"]), timeout=20)
    assert code == 2
    line = one_line(capsys.readouterr().err, "simulate")
    assert "zero.toml" in line and "character device" in line


def test_symlink_to_a_regular_scenario_file_is_fine(work):
    real = work / "real.toml"
    real.write_text(GOOD)
    (work / "link.toml").symlink_to(real)
    assert load_scenario(str(work / "link.toml")).name == "t"


def test_a_file_growing_past_the_limit_while_read_is_refused(tmp_path):
    from symheli.io import read_regular_file

    p = tmp_path / "f"
    p.write_bytes(b"x" * 10)
    with pytest.raises(ScenarioError, match="larger than 5 bytes"):
        read_regular_file(p, limit=5, what="scenario file", error=ScenarioError)
    assert read_regular_file(p, limit=10) == b"x" * 10


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_an_existing_path_named_like_a_shipped_scenario_is_ambiguous(work, capsys, kind):
    """`touch small; symheli simulate --scenario small` used to fly the default helix from the empty file."""
    if kind == "file":
        (work / "small").write_text("")
    else:
        (work / "small").mkdir()
    before = snapshot(work)
    assert main(["simulate", "--scenario", "small", "--no-plots"]) == 2
    line = one_line(capsys.readouterr().err, "simulate")
    assert "ambiguous" in line and "'./small'" in line and "shipped scenario" in line
    assert snapshot(work) == before
    # each is still reachable: './small' is the file (an empty TOML file is every default), and from
    # another folder the bare name is the shipped scenario
    if kind == "file":
        assert load_scenario("./small").name == "helix"  # an empty TOML file: every default
    os.chdir(work.parent)
    assert load_scenario("small").name == "small"


def test_learn_with_an_absurd_duration_is_refused_in_one_line():
    from symheli import ControlAffine
    from symheli.critic import Sola

    x = ca.SX.sym("x", 1)
    sola = Sola(ControlAffine(x, -x, ca.SX(1), x**2, [[1.0]]), ca.vertcat(x**2))
    for duration in (1e308, 1e7):
        with pytest.raises(ParameterError, match=r"duration/dt must be <= 5000000"):
            sola.learn([1.0], duration=duration)


def test_sweep_samples_limit_matches_the_documented_limit(tmp_path):
    from symheli.limits import MAX_SWEEP_SAMPLES
    from symheli.scenario import SweepSettings

    assert MAX_SWEEP_SAMPLES == 1_000_000
    doc = (ROOT / "docs" / "reliability.md").read_text()
    assert "| `[sweep] samples` (also `sweep --samples`) | 1 000 000 |" in doc
    SweepSettings(samples=MAX_SWEEP_SAMPLES)
    with pytest.raises(ParameterError, match="samples must be <= 1000000"):
        SweepSettings(samples=MAX_SWEEP_SAMPLES + 1)


# ----------------------------------------------------------------------------------------------- cache
def _fun() -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("round3_fifo", [x], [ca.sin(x) * 2.5 + x**2])


def test_fifo_as_cache_sidecar_does_not_block(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    f = _fun()
    fc = compile_function(f, directory=cache)
    sidecar = next(cache.glob("round3_fifo_*.json"))
    sidecar.unlink()
    os.mkfifo(sidecar)
    import symheli.compiled as compiled

    g = _in_thread(lambda: compiled.compile_function(f, directory=cache), timeout=120)  # rebuilt, not blocked
    x = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(np.asarray(g(x)).ravel(), np.asarray(f(x)).ravel(), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(fc(x)).ravel(), np.asarray(f(x)).ravel(), rtol=1e-14)
    assert sidecar.is_file() and not sidecar.is_fifo()


def _tmpfs(path: Path, size: str) -> bool:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    path.mkdir()
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=0700", "tmpfs", str(path)],
                          capture_output=True).returncode == 0  # fmt: skip


def test_full_cache_file_system_warns_once_and_says_why(tmp_path):
    """A real full tmpfs as the cache: the compile fails with ENOSPC; one warning naming the reason, every
    later compile of the process silent, the results right (uncompiled)."""
    cache = tmp_path / "full"
    if not _tmpfs(cache, "64k"):
        pytest.skip("needs root and tmpfs")
    try:
        (cache / "filler").write_bytes(b"\0" * (60 * 1024))
        import symheli.compiled as compiled

        compiled._WARNED.clear()
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            for k in range(3):
                x = ca.SX.sym("x", 60)
                f = ca.Function(f"round3_full{k}", [x], [ca.sin(x) * ca.cos(x) + x**3 + k])
                with pytest.raises(CompilerUnavailableError):
                    compile_function(f, directory=cache)
        msgs = [str(m.message) for m in w if issubclass(m.category, CacheWarning)]
        assert len(msgs) == 1, msgs
        assert "No space left on device" in msgs[0] and str(cache) in msgs[0] and "uncompiled" in msgs[0]
        assert sorted(p.name for p in cache.iterdir()) == ["filler"]  # no temporary file left
    finally:
        subprocess.run(["umount", str(cache)], check=False)


def test_full_cache_through_the_cli_is_one_warning_line(tmp_path):
    cache = tmp_path / "full"
    if not _tmpfs(cache, "64k"):
        pytest.skip("needs root and tmpfs")
    try:
        (cache / "filler").write_bytes(b"\0" * (60 * 1024))
        scenario = tmp_path / "s.toml"
        scenario.write_text(GOOD.replace('"t"', '"fullcache"'))
        env = dict(os.environ, PYTHONPATH=str(ROOT), SYMHELI_CACHE=str(cache), MPLBACKEND="Agg")
        proc = subprocess.run(
            [sys.executable, "-m", "symheli.cli", "simulate", "--scenario", str(scenario), "--out",
             str(tmp_path / "o"), "--no-plots"], capture_output=True, text=True, timeout=300, env=env,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("symheli simulate: warning: "), proc.stderr
        assert "No space left on device" in lines[0] and "uncompiled" in lines[0]
    finally:
        subprocess.run(["umount", str(cache)], check=False)


def test_scenario_object_from_toml_names_the_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_bytes(b"name = \"a\xff\"\n")
    with pytest.raises(ScenarioError, match=r"bad\.toml.*0xff"):
        Scenario.from_toml(p)
