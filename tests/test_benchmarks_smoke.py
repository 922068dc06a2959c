"""Smoke tests of the benchmarks: each runs in its tiny ``--quick`` size. No timing assertions."""

from __future__ import annotations

import importlib
import json

import pytest

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_machine_names_cpu_and_versions():
    from benchmarks.machine import machine, machine_line

    m = machine()
    for key in ("cpu", "cores", "python", "casadi", "numpy", "gcc"):
        assert m[key]
    assert str(m["casadi"]) in machine_line(m)


def test_loop_quick_runs_every_method(capsys):
    from benchmarks.bench_loop import bench_loop, main

    r = bench_loop(duration=0.05, repeats=1, budget=2.0, python_steps=20)
    for run in r["runs"].values():
        for k in ("compiled", "vm", "python_loop"):
            assert run[k]["wall"]["median"] > 0
        assert "finished" in run["solve_ivp"]
        assert run["vm_vs_compiled_state_difference"] < 1e-9
    assert main(["--quick"]) == 0
    assert "solve_ivp" in capsys.readouterr().out


@pytest.mark.slow
def test_ocp_rockit_quick():
    from benchmarks.bench_ocp_rockit import bench_ocp_rockit

    r = bench_ocp_rockit(intervals=5, repeats=1)
    assert r["ours"]["success"]
    if "runs" in r.get("rockit_matched", {}):  # rockit is an optional extra
        assert r["comparison"]["rockit_matched"]["relative_difference"] < 1e-6


@pytest.mark.slow
def test_scaling_quick():
    from benchmarks.bench_scaling import bench_scaling

    r = bench_scaling(quick=True)
    assert len(r["ocp_helicopter"]["rows"]) == 2
    assert r["codegen"]["rows"][1]["instructions"] > r["codegen"]["rows"][0]["instructions"]


def test_fit_exponent():
    from benchmarks.bench_scaling import fit_exponent

    assert fit_exponent([1, 2, 4], [3, 12, 48]) == pytest.approx(2.0)


def _table_rows(md: str) -> list[list[str]]:
    """The cells of every Markdown table row in ``md``, stripped (tables are aligned by tabulate)."""
    return [[c.strip() for c in ln.strip()[1:-1].split("|")] for ln in md.splitlines()
            if ln.strip().startswith("|") and ln.strip().endswith("|")]


def test_runner_writes_report_and_skips_missing(tmp_path, monkeypatch):
    runner = importlib.import_module("benchmarks.__main__")
    monkeypatch.setitem(runner.BENCHMARKS, "absent", ("bench_does_not_exist", ("run",), lambda q, r: {}))
    assert runner.main(["--quick", "--only", "loop", "--out", str(tmp_path), "--repeat", "1"]) == 0
    data = json.loads((tmp_path / "benchmarks.json").read_text())
    assert "loop" in data["benchmarks"] and data["machine"]["cpu"]
    md = (tmp_path / "benchmarks.md").read_text()
    assert "**Machine**" in md and "(`loop`)\n" in md
    assert any(c[:3] == ["run", "method", "wall: median [min, max]"] for c in _table_rows(md))
    assert (tmp_path / "bench_loop.png").stat().st_size > 0
    out = runner.run_all(quick=True, only=["absent"])
    assert "skipped" in out["benchmarks"]["absent"]


def test_simulation_quick():
    """The closed-loop flight benchmark runs in its tiny size and reports every variant."""
    from benchmarks.__main__ import BENCHMARKS, _call
    from benchmarks.bench_simulation import bench_simulation

    r = _call(bench_simulation, BENCHMARKS["simulation"][2](True, 1))
    assert r["machine"]["cores"] >= 1
    text = repr(r)
    for key in ("compiled", "vm"):
        assert key in text


def test_codegen_quick():
    """The code-generation benchmark compiles its C harness and times every method.

    Its ``--quick`` output (``cli_text``, what ``main(["--quick"])`` prints; once a KeyError 'compiler')
    and its report section are formatted from this real result.
    """
    from benchmarks.__main__ import BENCHMARKS, _call
    from benchmarks.bench_codegen import bench_codegen, cli_text

    r = _call(bench_codegen, BENCHMARKS["codegen"][2](True, 1))
    for row in r["functions"].values():
        assert row["c_loop_ns"] > 0 and row["sx_vm_ns"] > 0 and row["python_call_ns"] > 0
        assert row["n_instructions"] > 0
    text = cli_text(r)
    assert text.startswith(f"machine: {r['machine']['cpu']}")
    rows = _table_rows(text)
    for name, row in r["functions"].items():
        assert any(c[:2] == [f"`{name}`", str(row["n_instructions"])] for c in rows), name
    for name in r["resources"]:
        assert any(c[0] == f"`{name}`" for c in rows), name
    assert "NAME_step (API)" in r["resources"] and "nan" not in text.lower()
    m = r["mcu"]  # the emulated Cortex-M4F: skipped without arm-none-eabi-gcc/qemu, else counted
    assert "skipped" in m or (m["all_ok"] and 0 < m["controller_tick_instructions"] < m["step_instructions"])
    assert "Cortex-M4F" in text
