"""The compile cache cannot lie (issue 16, class 5): corrupted, foreign or planted artefacts are rebuilt
or refused, never loaded; an untrustworthy or read-only cache falls back to the VM with one warning."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from bad_input_helpers import GOOD

from symheli.compiled import CacheError, CacheWarning, compile_function, find_compiler

ROOT = Path(__file__).resolve().parents[1]

try:
    find_compiler()
except Exception:  # pragma: no cover - CI has gcc
    pytest.skip("no C compiler", allow_module_level=True)


def _fun(name: str, k: float) -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [k * ca.sin(x) + x**2])


def _value(f: ca.Function) -> np.ndarray:
    return np.array(f([0.1, 0.2, 0.3])).ravel()


def _artefacts(cache: Path, name: str) -> tuple[Path, Path]:
    libs = [p for p in cache.glob(f"{name}_*.so") if not p.name.startswith(".")]
    assert len(libs) == 1, libs
    return libs[0], libs[0].with_suffix(".json")


@pytest.fixture()
def cache(tmp_path):
    d = tmp_path / "cache"
    d.mkdir(mode=0o700)
    return d


def test_truncated_library_is_rebuilt_not_loaded(cache):
    f = _fun("trunc_f", 2.0)
    compile_function(f, directory=cache)
    lib, _sidecar = _artefacts(cache, "trunc_f")
    size = lib.stat().st_size
    with open(lib, "r+b") as fh:  # what a killed copy or a full disk leaves: loading it raised SIGBUS
        fh.truncate(size // 3)
    g = compile_function(f, directory=cache)
    assert lib.stat().st_size == size
    np.testing.assert_allclose(_value(g), _value(f), rtol=0, atol=1e-15)


def test_foreign_library_under_the_right_name_is_rebuilt(cache):
    f, other = _fun("foreign_f", 2.0), _fun("foreign_f", -7.0)  # same name and signature, other physics
    compile_function(f, directory=cache)
    lib, sidecar = _artefacts(cache, "foreign_f")
    alien = cache / "alien"
    alien.mkdir()
    compile_function(other, directory=alien)
    alien_lib, alien_sidecar = _artefacts(alien, "foreign_f")
    shutil.copyfile(alien_lib, lib)  # the .so only …
    g = compile_function(f, directory=cache)
    np.testing.assert_allclose(_value(g), _value(f), rtol=0, atol=1e-15)
    shutil.copyfile(alien_lib, lib)  # … and with its sidecar too: the key inside does not match
    shutil.copyfile(alien_sidecar, sidecar)
    g = compile_function(f, directory=cache)
    np.testing.assert_allclose(_value(g), _value(f), rtol=0, atol=1e-15)
    assert not np.allclose(_value(f), _value(other))


def test_library_without_sidecar_or_as_symlink_is_rebuilt(cache):
    f = _fun("side_f", 3.0)
    compile_function(f, directory=cache)
    lib, sidecar = _artefacts(cache, "side_f")
    sidecar.unlink()  # a build killed between the library and its digest
    np.testing.assert_allclose(_value(compile_function(f, directory=cache)), _value(f), atol=1e-15)
    assert sidecar.exists()
    target = cache / "elsewhere.so"
    shutil.copyfile(lib, target)
    lib.unlink()
    lib.symlink_to(target)  # a planted link to a file of the right content
    compile_function(f, directory=cache)
    assert not lib.is_symlink()


def test_world_writable_cache_is_refused_with_a_warning(cache):
    cache.chmod(0o777)
    f = _fun("planted_f", 2.0)
    with pytest.warns(CacheWarning, match="world-writable"), pytest.raises(CacheError, match="world-writable"):
        compile_function(f, directory=cache)
    assert not list(cache.iterdir())  # nothing built, nothing loaded


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to give the folder to another user")
def test_cache_owned_by_another_user_is_refused(cache):
    os.chown(cache, 65534, 65534)
    with pytest.warns(CacheWarning), pytest.raises(CacheError, match="not to you"):
        compile_function(_fun("owner_f", 2.0), directory=cache)


def test_read_only_cache_uses_verified_artefacts_and_otherwise_falls_back(cache):
    f = _fun("ro_f", 2.0)
    compile_function(f, directory=cache)
    lib, _ = _artefacts(cache, "ro_f")
    cache.chmod(0o500)
    try:
        np.testing.assert_allclose(_value(compile_function(f, directory=cache)), _value(f), atol=1e-15)
        with pytest.warns(CacheWarning, match="read-only"), pytest.raises(CacheError, match="read-only"):
            compile_function(_fun("ro_g", 5.0), directory=cache)
        cache.chmod(0o700)
        with open(lib, "r+b") as fh:
            fh.truncate(100)
        cache.chmod(0o500)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CacheWarning)
            with pytest.raises(CacheError):  # corrupted and cannot be rebuilt: refused, not loaded
                compile_function(f, directory=cache)
    finally:
        cache.chmod(0o700)


def test_simulate_falls_back_to_the_vm_with_one_warning_line(tmp_path):
    """The CLI with a world-writable $SYMHELI_CACHE: one warning line, the VM backend, the same flight."""
    planted = tmp_path / "shared"
    planted.mkdir()
    planted.chmod(0o777)
    evil = planted / "README"
    evil.write_text("anyone can write here")
    scenario = tmp_path / "s.toml"
    scenario.write_text(GOOD.replace('"t"', '"cachefall"'))
    env = dict(os.environ, PYTHONPATH=str(ROOT), SYMHELI_CACHE=str(planted), MPLBACKEND="Agg")
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "symheli.cli", "simulate", "--scenario", str(scenario), "--out", str(out), "--no-plots"],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("symheli simulate: warning: compile cache"), proc.stderr
    assert "world-writable" in lines[0] and "uncompiled" in lines[0]
    assert sorted(p.name for p in planted.iterdir()) == ["README"]  # nothing written to, or loaded from, it
    from symheli.scenario import Scenario
    from symheli.simulation import SimulationResult, simulate

    vm = simulate(Scenario.from_toml(scenario), backend="vm")
    np.testing.assert_allclose(SimulationResult.load(out / "simulation.npz").x, vm.x, rtol=0, atol=1e-12)
    assert stat.S_IMODE(planted.stat().st_mode) == 0o777
