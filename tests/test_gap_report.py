"""Tests of the optimality-gap computation and report (issue 7): reference_ocp.gap, symheli.cli.gap_report.

Run on the 4 s ``small`` scenario with a reduced reference mesh so that one
report takes a few seconds; the full ``small`` report config is exercised by
the CLI tests and the committed reports.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

import reference_ocp.gap as gap_mod
from reference_ocp.helicopter import HelicopterOCP
from symheli.cli import gap_report as report_mod
from symheli.cli.gap_report import validate_data, write_report
from symheli.io import MARKER, output_directory
from symheli.scenario import load_scenario

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FIGURES = ("path", "errors", "weights", "controls", "eps_u", "value", "costs")


def _scenario(samples: int = 2, error_samples: str = "none", intervals: int = 15):
    # a tolerance this reduced mesh meets in a refinement or two (the default 1e-8 needs ~200 intervals)
    sc = load_scenario("small")
    return sc.replace(
        report=dataclasses.replace(sc.report, samples=samples, intervals=intervals, error_samples=error_samples,
                                   tol=1e-5, u_tol=1e-3)
    )


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory) -> Path:
    """One full report (3 samples, error estimate at the first) on the reduced mesh."""
    out = tmp_path_factory.mktemp("rep") / "small"
    write_report(_scenario(samples=3, error_samples="first"), out)
    return out


@pytest.fixture(scope="module")
def data(report_dir) -> dict:
    return json.loads((report_dir / "data.json").read_text())


def test_report_files_exist(report_dir):
    names = {p.name for p in report_dir.iterdir()}
    assert {"report.md", "data.json", "timings.json"} <= names
    assert {f"{f}.png" for f in FIGURES} <= names
    assert not any(n.startswith(".") for n in names - {MARKER})  # no temporaries left
    assert (report_dir / MARKER).is_file()  # marked as symheli's: a rerun may replace it
    md = (report_dir / "report.md").read_text()
    for f in FIGURES:
        assert f"({f}.png)" in md
    assert "Failed samples: 0 of 3" in md


def test_data_validates_and_is_consistent(data, report_dir):
    validate_data(data)
    assert data["schema_version"] == gap_mod.SCHEMA_VERSION
    st = data["statistics"]
    assert st["samples_total"] == 3 and st["samples_failed"] == 0
    for r in data["samples"]:
        assert r["success"]
        assert r["eps_u"] >= 0 and all(c >= 0 for c in r["eps_u_channels"])
        # ε_u is the 2-norm of the channel gaps
        assert r["eps_u"] == pytest.approx(np.linalg.norm(r["eps_u_channels"]), rel=1e-12)
        assert r["W_star"] > 0
        assert r["J_lqr"] >= r["W_star"] * (1 - 1e-6)
        assert r["J_feedforward"] >= r["W_star"] * (1 - 1e-6)
    for key in ("eps_u", "eps_u_lqr", "eps_u_feedforward", "value_gap"):
        s = st[key]
        assert s["count"] == 3
        assert s["sup"] >= s["rms"] >= 0 and s["sup"] >= s["p90"] >= s["p50"] >= 0
    ests = data["reference_ocp"]["error_estimates"]
    assert len(ests) == 1 and ests[0]["k"] == 0
    assert ests[0]["horizon_value"] >= 0 and ests[0]["mesh_value"] >= 0
    # timings are kept out of data.json
    assert "timings" not in data and "total" in json.loads((report_dir / "timings.json").read_text())
    assert "wall_time" not in json.dumps(data)


def test_report_adds_states_of_upsilon_and_separates_the_headline(data, report_dir):
    """The Υ states are the sweep's first states with the same seed; the headline keeps the learning
    transient (Γ̂ ≈ 0 at sample 0) apart from the along-flight statistics."""
    from reference_ocp.upsilon import sample_upsilon

    sc = _scenario(samples=3, error_samples="first")
    up = data["upsilon"]
    assert up["samples"] == sc.report.upsilon_samples == len(up["rows"]) == 1
    _, _, xa = sample_upsilon(sc, sc.sweep, 4, sc.seed)  # a longer draw starts with the same states
    np.testing.assert_array_equal(np.array([r["state"] for r in up["rows"]]), xa[:1])
    assert up["controllers"] == ["sola", "feedforward", "lqr"]  # no Al'brekht baseline: not a Taylor critic
    for r in up["rows"]:
        assert r["success"] and r["J_lqr"] >= r["W_star"] * (1 - 1e-6)
    h = data["headline"]
    assert [r["k"] for r in h["learning_transient"]] == [0]  # Γ̂(0) = 0
    assert h["along_flight"]["ks"] == [1, 2] and h["along_flight"]["sola"]["count"] == 2
    assert h["over_upsilon"]["succeeded"] == 1
    md = (report_dir / "report.md").read_text()
    for head in ("**Along the flight**", "**Learning transient**", "**Over Υ**", "## Off the flight: states of Υ"):
        assert head in md


def test_validate_data_rejects_broken_documents(data):
    bad = json.loads(json.dumps(data))
    del bad["statistics"]
    with pytest.raises(ValueError, match="statistics"):
        validate_data(bad)
    bad = json.loads(json.dumps(data))
    bad["samples"][0]["u_star"] = [0.0, 0.0]
    with pytest.raises(ValueError, match="u_star"):
        validate_data(bad)


@pytest.mark.parametrize("name", FIGURES)
def test_figures_are_nonempty_png(report_dir, name):
    path = report_dir / f"{name}.png"
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100 and img.shape[2] in (3, 4)
    assert np.ptp(img[..., :3]) > 0  # not a blank canvas


def test_same_seed_gives_identical_data_and_other_seed_differs(tmp_path):
    sc = _scenario()
    a = write_report(sc, tmp_path / "a")
    b = write_report(sc, tmp_path / "b")
    assert (a / "data.json").read_bytes() == (b / "data.json").read_bytes()
    c = write_report(sc, tmp_path / "c", seed=7)
    da, dc = (json.loads((p / "data.json").read_text()) for p in (a, c))
    assert dc["scenario"]["seed"] == 7
    assert da["flight"]["cost_online_total"] != dc["flight"]["cost_online_total"]
    ea = [r["eps_u"] for r in da["samples"][1:]]
    ec = [r["eps_u"] for r in dc["samples"][1:]]
    assert ea != ec
    assert da["samples"][1]["state"] != dc["samples"][1]["state"]


@pytest.mark.parametrize("mode", ["status", "raise"])
def test_failed_sample_is_recorded_not_fatal(tmp_path, monkeypatch, mode):
    sc = _scenario(samples=2)
    original = HelicopterOCP.solve
    t_fail = 2.0  # sample k = 1 of 2 on the 4 s flight

    def solve(self, xa0, t0=0.0, **kw):
        res = original(self, xa0, t0, **kw)
        if abs(t0 - t_fail) < 1e-9:
            if mode == "raise":
                raise ValueError("injected failure")
            res["success"], res["status"], res["message"] = False, "Injected_Failure", "injected"
        return res

    monkeypatch.setattr(HelicopterOCP, "solve", solve)
    out = write_report(sc, tmp_path / "r")
    d = json.loads((out / "data.json").read_text())
    validate_data(d)
    st = d["statistics"]
    assert st["samples_total"] == 2 and st["samples_failed"] == 1
    assert st["eps_u"]["count"] == 1
    bad = d["samples"][1]
    assert bad["t"] == pytest.approx(t_fail) and bad["success"] is False
    assert bad["status"] == ("error" if mode == "raise" else "Injected_Failure")
    assert "W_star" not in bad
    if mode == "raise":
        assert "injected failure" in bad["message"]
    md = (out / "report.md").read_text()
    assert "failed:" in md and "Failed samples: 1 of 2" in md


@pytest.fixture(scope="module")
def cheap_gap():
    return gap_mod.compute_gap(_scenario())


def test_report_written_atomically(tmp_path, monkeypatch, cheap_gap):
    monkeypatch.setattr(gap_mod, "compute_gap", lambda *a, **k: cheap_gap)
    real_write_json = report_mod.write_json
    calls = []

    def failing_write_json(path, obj):
        calls.append(Path(path).name)
        real_write_json(path, obj)
        if Path(path).name == "data.json":  # figures and data.json already written
            raise OSError("disk full (injected)")

    monkeypatch.setattr(report_mod, "write_json", failing_write_json)
    target = tmp_path / "new"
    with pytest.raises(OSError, match="injected"):
        write_report(_scenario(), target)
    assert calls == ["data.json"]
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []  # no partial folder left behind

    existing = tmp_path / "old"
    with output_directory(existing, command="report") as tmp:  # a previous symheli report
        (tmp / "report.md").write_text("previous report")
    with pytest.raises(OSError, match="injected"):
        write_report(_scenario(), existing)
    assert sorted(p.name for p in existing.iterdir()) == [MARKER, "report.md"]
    assert (existing / "report.md").read_text() == "previous report"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old"]

    monkeypatch.setattr(report_mod, "write_json", real_write_json)
    write_report(_scenario(), existing)  # a successful run replaces the old folder whole
    assert (existing / "data.json").exists()
    assert (existing / "report.md").read_text().startswith("# Optimality-gap report")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old"]


def test_summary_statistics():
    s = gap_mod.summary_statistics(np.array([3.0, 4.0, np.nan]))
    assert s["count"] == 2 and s["sup"] == 4.0
    assert s["rms"] == pytest.approx(np.sqrt(12.5)) and s["mean"] == 3.5
    assert gap_mod.summary_statistics(np.zeros(0))["sup"] is None
