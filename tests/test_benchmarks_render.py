"""The benchmark report's renderers: every section a table, the summary with peers and ratios, no NaN.

The results below are hand-built with the real keys of each benchmark's dict
(a subset of the values of a real run); the committed
``reports/benchmarks.json`` is rendered too. No timing is asserted.
"""

from __future__ import annotations

import copy
import importlib
import json
import math
import re
from pathlib import Path

import pytest

from benchmarks.tables import DASH, md_table, mmm, mmm_runs, mmm_time, num, ratio, seconds, sig

runner = importlib.import_module("benchmarks.__main__")
REPORT_JSON = Path(__file__).resolve().parents[1] / "reports" / "benchmarks.json"

MACHINE = {"cpu": "Test CPU", "cores": 2, "platform": "Linux-x", "python": "3.11.7", "casadi": "3.8.2",
           "numpy": "2.4.6", "scipy": "1.17.1", "gcc": "gcc 12.2.0", "rockit": "0.6.7", "date": "2026-12-16 02:46"}


def _mm(med: float, lo: float, hi: float) -> dict:
    return {"median": med, "min": lo, "max": hi}


def _codegen() -> dict:
    fn = {"n_instructions": 1432, "c_loop_ns": 843.7, "sx_vm_ns": 9711.0, "python_call_ns": 38440.0,
          "c_loop_runs_ns": [534.4, 843.7, 1013.0], "sx_vm_runs_ns": [9711.0, 9810.0, 9232.0],
          "python_call_runs_ns": [37970.0, 38630.0, 38440.0]}
    fn2 = {**fn, "n_instructions": 6268, "c_loop_ns": 1816.0, "c_loop_runs_ns": [1816.0, 1988.0, 1805.0]}
    return {"machine": MACHINE, "scenario": "hover", "repeats": 3,
            "functions": {"closed_loop_rhs": fn, "controller_step": fn2},
            "resources": {"heli_f": {"stack_bytes": 96, "code_bytes": 685},
                          "closed_loop_rhs": {"stack_bytes": None, "code_bytes": 17951},
                          "NAME_step (API)": {"stack_bytes": 3144, "code_bytes": 52187}}}


def _tolerance() -> dict:
    method = {"rel_error": 3.547e-11, "estimate_rel": 4.07e-10, "tolerance_met": True, "horizon": 42.67,
              "intervals": 320, "time_s": _mm(0.2328, 0.2041, 0.2911)}
    step = {"horizon": 20.0, "intervals": 200, "degree": 3, "value": 0.2412082986, "horizon_value": 1.0e-13,
            "mesh_value": 5.63e-09, "horizon_u0": 2.68e-07, "mesh_u0": 1.5e-07, "allowed_value": 2.41e-09,
            "allowed_u0": 1e-06, "action": "split 7 of 100 intervals"}
    heli = {"time_s": _mm(1.106, 1.106, 1.106), "tolerance_met": True, "value": 0.2412083,
            "horizon_error": {"value": 1.0e-13, "u0": 2.7e-07, "success": True, "status": "Solve_Succeeded"},
            "mesh_error": {"value": 2.0e-10, "u0": 5.4e-09, "success": True, "status": "Solve_Succeeded"},
            "intervals": 214, "refinements": [step, {**step, "intervals": 214, "action": "met"}]}
    return {"machine": MACHINE,
            "default_problem": {"problem": "Vamvoudakis-Lewis 2010, default transcription, x0 = (1, -1)",
                                "times_s": {"bare": _mm(0.0169, 0.0135, 0.0196),
                                            "previous_estimate": _mm(0.0573, 0.0544, 0.0695),
                                            "adaptive": _mm(0.0460, 0.0446, 0.0645)},
                                "ratio_adaptive_over_previous": _mm(0.802, 0.712, 0.929),
                                "ratio_adaptive_over_bare": _mm(2.69, 2.28, 4.05), "refinements": 0,
                                "tolerance_met": True, "value_rel_error_true": 2.5e-14,
                                "value_error_estimate_rel": 1.3e-16},
            "slow_decay": [{"problem": "log_scalar", "x0": [5.0], "fixed": {"rel_error": 6.1e-05, "time_s": 0.0328},
                            "tail": method, "doubling": {**method, "time_s": _mm(0.2341, 0.2112, 0.3851)},
                            "time_map": [{"intervals": 80, "rel_error": 0.1156, "build_s": 0.2877, "solve_s": 0.0178},
                                         {"intervals": 160, "rel_error": float("nan"), "build_s": 0.0146,
                                          "solve_s": 0.0276}]},
                           {"problem": "log_planar", "x0": [-10.0, 1.0],
                            "fixed": {"rel_error": 7.3e-05, "time_s": 0.488}, "tail": method, "doubling": method,
                            "time_map": []}],
            "helicopter": {"problem": "default helix, sample 0 (t = 0), tol 1e-8 / u_tol 1e-6", "bare_cold_s": 0.19,
                           "tail": heli, "doubling": {**heli, "time_s": _mm(2.067, 2.067, 2.067)}}}


def _sweep() -> dict:
    run = {"workers": 1, "cluster_start_s": 0.601, "build_s": 2.434, "sweep_s": 65.36, "samples": 48,
           "succeeded": 48, "samples_per_s": 0.7344, "worker_cpu_s": 67.83, "cpu_s_per_sample": 1.413,
           "worker_rss_mb": [696.7]}
    run2 = {**run, "workers": 2, "sweep_s": 32.49, "samples_per_s": 1.477, "worker_rss_mb": [627.8, 660.1]}
    return {"machine": MACHINE, "scenario": "helix", "samples": 48, "error_estimates": True, "batch_size": 8,
            "flight_s": 0.3225, "flight": {"status": "ok", "success": True, "final_weights_norm": 0.0397},
            "identical_rows_across_worker_counts": True, "runs": {"1": run, "2": run2}, "speedup": 2.012,
            "estimate_1000_samples_s": 680.4, "seconds_per_sample_per_worker": 1.354,
            "estimate_1000_samples_quiet_s": 636.7}


def _ocp() -> dict:
    stats = {"build_s": _mm(0.1644, 0.1526, 0.1677), "cold_solve_s": _mm(3.28, 3.15, 3.87),
             "cold_total_s": _mm(3.45, 3.31, 4.04), "cold_feedforward_guess_s": _mm(0.174, 0.171, 0.262),
             "cold_feedforward_guess_total_s": _mm(0.342, 0.323, 0.426), "warm_solve_s": _mm(0.041, 0.0406, 0.0415),
             "sample_first_s": _mm(0.873, 0.85, 0.976), "sample_plain_s": _mm(0.0458, 0.0413, 0.0615),
             "sample_with_estimates_s": _mm(0.782, 0.731, 0.866), "sample_ratio": _mm(17.1, 14.1, 17.7)}
    run = {"cold_iterations": 100, "warm_iterations": 2, "value_feedforward_guess": 0.241184865251,
           "cold_feedforward_guess_iterations": 3, "sample_mesh_error": 2.09e-10, "sample_horizon_error": 1.02e-13}
    rstats = {"build_s": _mm(6.44, 5.59, 7.17), "cold_solve_s": _mm(6.79, 6.42, 6.82),
              "cold_total_s": _mm(13.3, 12.0, 14.0), "warm_solve_s": _mm(0.206, 0.170, 0.235)}
    cmp = {"relative_difference": 2.44e-13, "relative_difference_default_guess": 2.51e-13,
           "cold_total_ratio_rockit_over_ours": _mm(3.48, 3.46, 4.01),
           "cold_total_ratio_rockit_over_ours_default_guess": _mm(40.8, 28.2, 41.0),
           "build_ratio_rockit_over_ours": _mm(42.2, 34.0, 42.7),
           "cold_solve_ratio_rockit_over_ours": _mm(1.96, 1.75, 2.16),
           "warm_solve_ratio_rockit_over_ours": _mm(5.08, 4.14, 5.67)}
    return {"problem": "helicopter closed loop (helix), N=100", "intervals": 100, "degree": 3,
            "ours_cold_cache": {"build_cold_cache_s": 3.97, "flags": "-O1", "compiled": True},
            "ours": {"value": 0.241184865251, "stats": stats, "runs": [run], "success": True},
            "rockit_matched": {"value": 0.241184865251, "stats": rstats, "runs": [run]},
            "comparison": {"rockit_matched": cmp}}


def _out(**benchmarks: dict) -> dict:
    for r in benchmarks.values():
        r.setdefault("_wall_s", 1.0)
    return {"machine": MACHINE, "mode": "full", "repeat": 3, "load_average_start": 0.9, "load_average_end": 1.8,
            "benchmarks": benchmarks, "total_wall_s": 430.0, "figures": ["bench_loop.png"]}


def _compact(md: str) -> str:
    """Table lines with the alignment padding of tabulate removed ("| a   |   b |" -> "| a | b |"), so that
    rows can be matched as text; an empty cell stays visible as "| |"."""
    out = []
    for line in md.splitlines():
        if line.startswith("|") and line.rstrip().endswith("|"):
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
            line = "| " + " | ".join(cells) + " |"
            line = line.replace("|  |", "| |")
        out.append(line)
    return "\n".join(out)


def _render(out):
    return _compact(runner.render_markdown(out))



def _section(md: str, name: str) -> str:
    m = re.search(rf"^## .*\(`{name}`\)$(.*?)(?=^## |\Z)", md, re.S | re.M)
    assert m, f"no section for {name}"
    return m.group(1)


def _no_dump_no_nan(text: str) -> None:
    assert "quantity | value" not in text
    assert "could not tabulate" not in text and "unavailable" not in text
    assert not re.search(r"\bnan\b", text, re.I), "a NaN was published as a number"
    assert "| |" not in text, "an empty table cell (missing figures render as '–')"


# ------------------------------------------------------------------ formatting helpers
def test_missing_and_non_finite_figures_render_as_a_dash():
    for x in (None, float("nan"), float("inf"), "text"):
        assert num(x) == DASH and seconds(x) == DASH
    assert mmm(None) == mmm({"median": float("nan"), "min": 1, "max": 2}) == mmm_time({}) == DASH
    assert mmm_runs([]) == mmm_runs([float("nan")]) == DASH
    assert ratio(1.0, 0.0) == ratio(None, 1.0) == DASH
    lines = md_table(["a", "b"], [("x", None), ("y", "")])[2:]
    cells = [[c.strip() for c in line.strip().strip("|").split("|")] for line in lines]
    assert cells == [["x", "–"], ["y", "–"]]


def test_numbers_to_three_significant_digits_and_durations_in_a_readable_unit():
    assert [sig(v) for v in (9711.0, 1013.0, 0.99951, 42.21, 2.44e-13, 0.001)] == [
        "9710", "1010", "1.00", "42.2", "2.44e-13", "0.00100"]
    assert num(1515) == "1515"  # a count keeps its digits
    assert [seconds(v) for v in (3.97, 0.041, 3.2e-5, 8.4e-7)] == ["3.97 s", "41.0 ms", "32.0 µs", "840 ns"]
    assert mmm_time(_mm(0.041, 0.0406, 0.0415)) == "41.0 ms [40.6, 41.5]"
    assert mmm_runs([534.4, 843.7, 1013.0], 1e9, "time") == "844 ns [534, 1010]"
    assert mmm(_mm(4.71, 4.71, 4.71)) == "4.71 s"  # one run: no spread to show
    assert ratio(9711.0, 843.7) == "11.5×"
    with pytest.raises(ValueError, match="expected 2"):
        md_table(["a", "b"], [("only one",)])


# ------------------------------------------------------------------ sections
def test_codegen_section_is_a_timing_table_and_a_resources_table():
    md = _render(_out(codegen=_codegen()))
    sec = _section(md, "codegen")
    _no_dump_no_nan(sec)
    assert "| Function | SX instructions | generated C, C loop | SX VM (`map`) | Python call |" in sec
    assert ("| `closed_loop_rhs` | 1432 | 844 ns [534, 1010] | 9.71 µs [9.23, 9.81] | 38.4 µs [38.0, 38.6] | 11.5× "
            "| 45.6× |") in sec
    assert "| `controller_step` | 6268 |" in sec
    assert "| Function | stack [bytes] | code [bytes] |" in sec
    assert "| `heli_f` | 96 | 685 |" in sec and "| `closed_loop_rhs` | – | 17951 |" in sec
    assert "| `NAME_step (API)` | 3144 | 52187 |" in sec


def test_codegen_cli_text_names_the_machine():
    from benchmarks.bench_codegen import cli_text

    text = _compact(cli_text(_codegen()))
    assert text.startswith("machine: Test CPU, 2 logical cores") and "| `heli_f` | 96 | 685 |" in text


def test_tolerance_section_tables():
    sec = _section(_render(_out(tolerance=_tolerance())), "tolerance")
    _no_dump_no_nan(sec)
    assert "| bare solve (no estimate) | 16.9 ms [13.5, 19.6] | 2.69× [2.28, 4.05] |" in sec
    assert "| problem | x0 | fixed: error | fixed: time | tail: error | tail: estimate | tail: met |" in sec
    assert ("| log_scalar | (5) | 6.10e-05 | 32.8 ms | 3.55e-11 | 4.07e-10 | yes | 42.7 | 320 | 233 ms [204, 291] |"
            in sec)
    assert "| log_planar | (-10, 1) |" in sec
    assert "| log_scalar | (5) | 160 | – | 14.6 ms | 27.6 ms |" in sec  # the NaN error of the time map
    assert "| tail | 1.11 s | 5.82× | yes |" in sec and "| doubling | 2.07 s | 10.9× | yes |" in sec
    assert "split 7 of 100 intervals" in sec


def test_sweep_section_one_row_per_worker_count():
    sec = _section(_render(_out(sweep=_sweep())), "sweep")
    _no_dump_no_nan(sec)
    assert "| workers | cluster start | build | sweep wall | samples | succeeded | samples / s |" in sec
    assert "| 1 | 601 ms | 2.43 s | 65.4 s | 48 | 48 | 0.734 | 67.8 s | 1.41 s | 697 MB |" in sec
    assert "| 2 | 601 ms | 2.43 s | 32.5 s | 48 | 48 | 1.48 | 67.8 s | 1.41 s | 628–660 MB |" in sec
    assert "2 workers / 1 worker (throughput ratio, same run): 2.01×" in sec
    assert "680 s" in sec and "637 s" in sec


def test_summary_has_the_peer_and_the_ratio_of_every_headline():
    out = _out(ocp_rockit=_ocp(), codegen=_codegen(), tolerance=_tolerance(), sweep=_sweep())
    md = _render(out)
    summary = md.split("## Summary", 1)[1].split("\n## ", 1)[0]
    _no_dump_no_nan(summary)
    rows = {r.split(" | ")[0].lstrip("| "): r for r in summary.splitlines() if r.startswith("| ")}
    build = rows["OCP build, warm compile cache (N = 100, Radau 3)"]
    assert "| 164 ms [153, 168] | rockit (same transcription): 6.44 s [5.59, 7.17] |" in build
    assert "rockit / ours 42.2× [34.0, 42.7]" in build and build.endswith("| ≤ 1 s | ✔ |")
    first = rows["OCP first build, empty compile cache (generate + compile the pieces)"]
    assert "| 3.97 s |" in first and "6.44 s [5.59, 7.17]" in first and "rockit / ours 1.62× (medians)" in first
    warm = rows["OCP warm re-solve from a state 1 cm away"]
    assert "206 ms [170, 235]" in warm and "rockit / ours 5.08× [4.14, 5.67]" in warm and warm.endswith("✘ |")
    assert rows["report sample with both error estimates (warm, graded mesh)"].endswith("| ≤ 3× one solve | ✘ |")
    assert "VM / C 11.5× (medians)" in rows["generated C, `closed_loop_rhs` (1432 SX instructions), per call"]
    tol = rows["tolerance-driven solve, Vamvoudakis–Lewis default problem (tol 1e-8)"]
    assert "| 46.0 ms [44.6, 64.5] | previous estimate (doubled + bisected): 57.3 ms [54.4, 69.5] |" in tol
    assert "adaptive / previous 0.802× [0.712, 0.929]" in tol
    sweep = rows["sweep throughput, 48 samples of `helix`, 2 workers"]
    assert "1 worker: 0.734 samples/s" in sweep and "2 / 1 workers 2.01×" in sweep


def test_report_sample_against_the_reported_problem_when_measured():
    """The keys of the report-sample benchmark's second comparison (the plain solve of the reported mesh)."""
    oc = _ocp()
    oc["ours"]["stats"] |= {"sample_reported_plain_s": _mm(0.3, 0.28, 0.35),
                            "sample_ratio_reported": _mm(2.6, 2.2, 3.1)}
    oc["ours"]["runs"][0] |= {"sample_intervals": 214, "sample_scenario_intervals": 100, "sample_solves": 6}
    md = _render(_out(ocp_rockit=oc))
    _no_dump_no_nan(md)
    row = next(r for r in md.splitlines() if r.startswith("| report sample, against a plain warm solve"))
    assert "| 782 ms [731, 866] | plain warm solve of that problem: 300 ms [280, 350] |" in row
    assert "ours with estimates / that solve 2.60× [2.20, 3.10] | ≤ 3× one solve | ✔ |" in row
    sec = _section(md, "ocp_rockit")
    assert "| ratio (with estimates / that solve) | 2.60× [2.20, 3.10] |" in sec
    assert "The sample's mesh: 214 intervals (the scenario's: 100); 6 solves in the sample." in sec


def test_summary_without_the_peer_renders_dashes():
    oc = _ocp()
    del oc["rockit_matched"], oc["comparison"]
    oc["ours"]["stats"]["warm_solve_s"] = _mm(float("nan"), float("nan"), float("nan"))
    md = _render(_out(ocp_rockit=oc))
    summary = md.split("## Summary", 1)[1].split("\n## ", 1)[0]
    assert not re.search(r"\bnan\b", summary, re.I)
    warm = next(r for r in summary.splitlines() if r.startswith("| OCP warm re-solve"))
    assert warm == "| OCP warm re-solve from a state 1 cm away | – | – | – | ≤ 30 ms and ≥ 5× | – |"


def test_header_names_the_machine_and_the_load():
    md = _render(_out(sweep=_sweep()) | {"load_average_start": float("nan")})
    assert "| CPU | logical cores | OS | Python | CasADi | numpy | scipy | C compiler | rockit |" in md
    assert "| Test CPU | 2 | Linux-x | 3.11.7 | 3.8.2 |" in md
    assert "load average – at the start, 1.8 at the end, on 2 logical cores" in md
    assert "Total wall time: 430 s. Figures: `bench_loop.png`" in md


def test_a_changed_result_dict_still_renders_as_a_plain_table():
    sw = _sweep()
    sw["runs"] = [1, 2]  # not the dict the renderer expects
    sec = _section(_render(_out(sweep=sw)), "sweep")
    assert "could not tabulate as designed" in sec and "| quantity | value |" in sec


@pytest.mark.skipif(not REPORT_JSON.exists(), reason="no committed reports/benchmarks.json")
def test_the_committed_report_renders_every_section_as_tables(tmp_path, capsys):
    """``--render-only`` on the committed JSON of a full run: no JSON dump, no NaN, every section present."""
    (tmp_path / "benchmarks.json").write_text(REPORT_JSON.read_text())
    assert runner.main(["--render-only", "--out", str(tmp_path)]) == 0
    assert "wrote" in capsys.readouterr().out
    md = (tmp_path / "benchmarks.md").read_text()
    data = json.loads(REPORT_JSON.read_text())
    for name, r in data["benchmarks"].items():
        sec = _section(md, name)
        if "skipped" not in r and "error" not in r:
            assert "quantity | value" not in sec and "could not tabulate" not in sec, name
    assert "## Summary" in md
    assert not re.search(r"\bnan\b", md, re.I)


def test_render_only_refuses_a_missing_or_foreign_json(tmp_path, capsys):
    assert runner.main(["--render-only", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "benchmarks.json" in err
    (tmp_path / "benchmarks.json").write_text('{"not": "a result"}')
    assert runner.main(["--render-only", "--out", str(tmp_path)]) == 2
    assert "expected keys 'machine' and 'benchmarks'" in capsys.readouterr().err
    assert not (tmp_path / "benchmarks.md").exists()


def test_render_is_pure():
    """Rendering does not modify the result it renders (the JSON written next to it stays as measured)."""
    out = _out(ocp_rockit=_ocp(), codegen=_codegen(), tolerance=_tolerance(), sweep=_sweep())
    before = copy.deepcopy(out)
    _render(out)
    assert json.dumps(out, default=str) == json.dumps(before, default=str)
    assert math.isnan(out["benchmarks"]["tolerance"]["slow_decay"][0]["time_map"][1]["rel_error"])
