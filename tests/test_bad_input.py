"""Catalogue of bad input through the CLI (in process): exit code, one stderr line naming the problem,
nothing changed outside the output path (issue 16, classes 2, 6, 7, 8).

Every case runs ``symheli <command> …`` with the working directory inside ``tmp_path`` (so that default
output locations are inside the snapshot too) and compares a snapshot of the whole tree before and after.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from bad_input_helpers import GOOD, one_line, snapshot

from symheli.cli import main


@pytest.fixture()
def work(tmp_path, monkeypatch):
    w = tmp_path / "work"
    w.mkdir()
    monkeypatch.chdir(w)
    return tmp_path


def run_refused(work: Path, capsys, argv: list[str], rc: int, words: tuple[str, ...], out: Path | None = None) -> str:
    before = snapshot(work, exclude=out)
    code = main(argv)
    cap = capsys.readouterr()
    assert code == rc, cap.err
    line = one_line(cap.err, argv[0])
    for w in words:
        assert w in line, (w, line)
    assert snapshot(work, exclude=out) == before  # nothing outside the output path changed
    if out is not None:
        assert not out.exists() or (out.is_dir() and not any(out.iterdir())) or out.is_file()
    return line


# ------------------------------------------------------------------------------------------ scenario files
BAD_SCENARIOS = [
    # class 2: names that are paths or carry control characters
    ("name_dot", 'name = "."\n', ("name",)),
    ("name_dotdot", 'name = ".."\n', ("name",)),
    ("name_slash", 'name = "a/b"\n', ("name",)),
    ("name_newline", 'name = "a\\nb:\\n\\trm -rf x"\n', ("name",)),
    ("name_quote", 'name = "a\\"b"\n', ("name",)),
    ("name_empty", 'name = ""\n', ("name",)),
    ("name_dash", 'name = "-rf"\n', ("name",)),
    ("name_long", f'name = "{"a" * 65}"\n', ("name",)),
    ("name_int", "name = 3\n", ("name",)),
    ("name_space", 'name = "my run"\n', ("name",)),
    ("reference_name", '[reference]\nkind = "custom"\nrho = ["t", "0", "-10"]\nname = "../x"\n', ("name",)),
    # class 8: dt that does not divide duration (consistent with Sola.learn)
    ("dt_not_dividing", "duration = 1.0\ndt = 0.003\n", ("duration", "dt", "multiple")),
    # class 7: documented size limits
    ("steps_limit", "duration = 1e7\ndt = 0.001\n", ("duration/dt", "5000000")),
    ("samples_limit", "[report]\nsamples = 10000000\n", ("samples", "1000")),
    ("intervals_limit", "[report]\nintervals = 1000000\n", ("intervals", "2000")),
    ("horizon_limit", "[report]\nhorizon = 1e7\n", ("horizon",)),
    # class 6: expressions that fail when evaluated, deep or long expressions
    ("expr_div_zero", '[reference]\nkind = "custom"\nrho = ["1/0", "0", "-10"]\n', ("rho[0]", "division by zero")),
    ("expr_overflow", '[reference]\nkind = "custom"\nrho = ["t", "10.0**400", "-10"]\n', ("rho[1]", "overflow")),
    ("expr_arity", '[reference]\nkind = "custom"\nrho = ["sin(t, 2)", "0", "-10"]\n', ("rho[0]", "argument")),
    ("expr_arity2", '[reference]\nkind = "custom"\nrho = ["atan2(t)", "0", "-10"]\n', ("rho[0]", "2 arguments")),
    ("expr_inf_literal", '[reference]\nkind = "custom"\nrho = ["1e400*t", "0", "-10"]\n', ("rho[0]", "non-finite")),
    ("expr_log0", '[reference]\nkind = "custom"\nrho = ["t", "0", "log(0)"]\n', ("rho[2]", "not finite")),
    ("expr_complex", '[reference]\nkind = "custom"\nrho = ["(-1)**0.5", "0", "-10"]\n', ("rho[0]", "complex")),
    ("expr_import", '[reference]\nkind = "custom"\nrho = ["__import__(1)", "0", "-10"]\n', ("rho[0]", "unknown")),
    ("expr_attribute", '[reference]\nkind = "custom"\nrho = ["t", "0", "-10"]\npsi = "t.real"\n', ("psi",)),
    ("expr_deep", '[reference]\nkind = "custom"\nrho = ["' + "-" * 500 + 't", "0", "-10"]\n', ("rho[0]", "nested")),
    ("expr_parens", '[reference]\nkind = "custom"\nrho = ["' + "(" * 900 + "t" + ")" * 900 + '", "0", "-10"]\n',
     ("rho[0]",)),
    ("expr_long", '[reference]\nkind = "custom"\nrho = ["' + "+".join(["t"] * 3000) + '", "0", "-10"]\n',
     ("rho[0]", "4000")),
    ("expr_nan_at_runtime", '[reference]\nkind = "custom"\nrho = ["sqrt(t - 5)", "0", "-10"]\n', ("non-finite",)),
    # other bad values: still one line naming the key
    ("duration_nan", "duration = nan\n", ("duration",)),
    ("dt_inf", "dt = inf\n", ("dt",)),
    ("offset_short", "initial_offset = [0.0, 0.0]\n", ("initial_offset",)),
    ("basis_unknown", '[critic]\nbasis = "sextic"\n', ("basis",)),
    ("velocity_basis_on_paper", '[critic]\nbasis = "velocity_cubic"\n', ("basis", "formulation")),
    ("taylor_on_paper", '[critic]\nlearning = "taylor"\nextrapolation_gain = 1.0\n', ("learning", "formulation")),
    ("taylor_on_paper_basis", '[critic]\nformulation = "augmented"\nbasis = "paper"\nlearning = "taylor"\n'
     'extrapolation_gain = 1.0\n', ("learning", "basis")),
    ("taylor_without_gain", '[critic]\nformulation = "augmented"\nlearning = "taylor"\n', ("extrapolation_gain",)),
    ("weight_update_unknown", '[critic]\nweight_update = "discrete"\n', ("weight_update",)),
    ("update_period_continuous", '[critic]\nupdate_period = 2\n', ("update_period", "weight_update")),
    ("update_period_zero", '[critic]\nweight_update = "sampled"\nupdate_period = 0\n', ("update_period",)),
    ("seed_negative", "seed = -1\n", ("seed",)),
    ("unknown_key", "speed = 3\n", ("speed",)),
    ("unknown_section_key", "[report]\nsample = 3\n", ("sample",)),
    ("toml_syntax", "duration = = 1\n", ("not valid TOML",)),
    ("toml_deep", "x = " + "[" * 3000 + "]" * 3000 + "\n", ("scenario file",)),
]


def _scenario_text(extra: str) -> str:
    """GOOD with the keys of ``extra`` replacing its own (top-level keys first, then tables)."""
    top = [ln for ln in GOOD.splitlines() if ln and not ln.startswith("[") and "kind" not in ln]
    keys = {ln.split("=")[0].strip() for ln in extra.splitlines() if "=" in ln and not extra.startswith("[")}
    head = "\n".join(ln for ln in top if ln.split("=")[0].strip() not in keys)
    if extra.startswith("["):
        return head + "\n" + extra if "[reference]" in extra else head + '\n[reference]\nkind = "hover"\n' + extra
    return extra + head + '\n[reference]\nkind = "hover"\n'


@pytest.mark.parametrize(("case", "extra", "words"), BAD_SCENARIOS, ids=[c[0] for c in BAD_SCENARIOS])
def test_bad_scenario_file_simulate(work, capsys, case, extra, words):
    path = work / f"{case}.toml"
    path.write_text(_scenario_text(extra))
    out = work / "out"
    run_refused(work, capsys, ["simulate", "--scenario", str(path), "--out", str(out)], 2, words, out)
    assert not out.exists()


@pytest.mark.parametrize("command", ["report", "ocp", "codegen"])
@pytest.mark.parametrize("case", ["name_newline", "expr_div_zero", "dt_not_dividing", "samples_limit"])
def test_bad_scenario_file_every_command(work, capsys, command, case):
    extra, words = next((e, w) for c, e, w in BAD_SCENARIOS if c == case)
    path = work / f"{case}.toml"
    path.write_text(_scenario_text(extra))
    out = work / "out"
    argv = [command, "--scenario", str(path), "--out", str(out)] + (["--no-build"] if command == "codegen" else [])
    run_refused(work, capsys, argv, 2, words, out)


def test_non_utf8_scenario(work, capsys):
    path = work / "latin1.toml"
    path.write_bytes(GOOD.replace('"t"', '"caf\xe9"').encode("latin-1"))
    line = run_refused(work, capsys, ["simulate", "--scenario", str(path)], 2, ("UTF-8", "latin1.toml"))
    assert "0xe9" in line


def test_huge_scenario_file(work, capsys):
    path = work / "huge.toml"
    path.write_text(GOOD + "# " + "x" * 1_100_000 + "\n")
    run_refused(work, capsys, ["simulate", "--scenario", str(path)], 2, ("larger than 1 MB",))


@pytest.mark.parametrize("where", ["missing.toml", "a_dir.toml"])
def test_unreadable_scenario_file(work, capsys, where):
    if where == "a_dir.toml":
        (work / where).mkdir()
    run_refused(work, capsys, ["simulate", "--scenario", str(work / where)], 2, ("cannot read scenario file",))


# -------------------------------------------------------------------------------------- command arguments
@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["report", "--scenario", "small", "--samples", "1001"], ("--samples", "1001", "1000")),
        (["report", "--scenario", "small", "--samples", "0"], ("--samples",)),
        (["report", "--scenario", "small", "--samples", "1e3"], ("--samples",)),
        (["report", "--scenario", "small", "--seed", "-1"], ("--seed",)),
        (["simulate", "--out", ""], ("--out", "empty")),
        (["report", "--scenario", "small", "--out", ""], ("--out", "empty")),
        (["ocp", "--scenario", "small", "--out", ""], ("--out", "empty")),
        (["codegen", "--out", "", "--no-build"], ("--out", "empty")),
        (["ocp", "--scenario", "small", "--time", "-1"], ("--time",)),
        (["ocp", "--scenario", "small", "--time", "nan"], ("--time",)),
        (["ocp", "--scenario", "small", "--time", "99"], ("--time", "duration")),
        (["simulate", "--format", "csv"], ("csv",)),
        (["simulate", "--scenario", "nonesuch"], ("nonesuch",)),
    ],
    ids=lambda x: "_".join(x) if isinstance(x, list) else None,
)
def test_bad_arguments(work, capsys, argv, words):
    run_refused(work, capsys, argv, 2, words)
    assert not any((work / "work").iterdir())  # no default output folder created either


def test_ocp_time_past_an_early_stop_is_refused(work, capsys):
    """The flight stops at the pitch singularity before --time: refuse instead of solving from the stop."""
    path = work / "wild.toml"
    path.write_text(_scenario_text("initial_offset = [0,0,0, 0,0,0, 0,0,0, 100,100,0]\n"))
    out = work / "o"
    line = run_refused(work, capsys, ["ocp", "--scenario", str(path), "--time", "0.4", "--out", str(out)], 2,
                       ("--time 0.4", "stopped at t ="), out)
    assert not out.exists() and "singular" in line


def test_memory_estimate_refused(work, capsys, monkeypatch):
    """A run whose estimated memory exceeds what the machine has is refused before any work."""
    import symheli.limits as limits
    from symheli.scenario import load_scenario

    need = limits.estimate_memory(load_scenario("small"))
    assert 10e6 < need < 5e9  # the estimate of the small report: tens to hundreds of MB
    monkeypatch.setattr(limits, "available_memory", lambda: need // 2)
    out = work / "o"
    run_refused(work, capsys, ["report", "--scenario", "small", "--out", str(out)], 2, ("GiB", "available"), out)


def test_memory_estimate_grows_with_the_sizes():
    import dataclasses

    from symheli.limits import estimate_memory
    from symheli.scenario import load_scenario

    sc = load_scenario("small")
    big_mesh = sc.replace(report=dataclasses.replace(sc.report, intervals=300))
    long_flight = sc.replace(duration=400.0)
    assert estimate_memory(big_mesh) > 5 * estimate_memory(sc)
    assert estimate_memory(long_flight, ocp=False) == 100 * estimate_memory(sc, ocp=False)
