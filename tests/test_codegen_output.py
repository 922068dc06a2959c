"""``symheli codegen --out DIR`` writes through symheli.io: only a new, empty or symheli-generated folder is
(re)generated, whole and atomically; a folder holding anything else (a user's file, a generated file the user
edited) or a regular file is refused in one line, exit 2, nothing changed. Build products of the generated
Makefile (``make lib``, ``make``) do not make the folder foreign (docs/reliability.md, docs/codegen.md)."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from bad_input_helpers import one_line, snapshot

import symheli.codegen as codegen
from symheli.cli import main
from symheli.codegen import generate, make_products
from symheli.compiled import CompilerUnavailableError
from symheli.controller_step import SampledDataLoop
from symheli.io import MARKER, OutputError, output_directory
from symheli.scenario import load_scenario

SCENARIO = "hover"
HAVE_MAKE = shutil.which("make") is not None and shutil.which("gcc") is not None


@pytest.fixture(scope="module")
def loop() -> SampledDataLoop:
    return SampledDataLoop(load_scenario(SCENARIO))


def _gen(out: Path, loop: SampledDataLoop, **kw):
    return generate(out, loop.scenario, loop=loop, build=kw.pop("build", False), **kw)


def _only(parent: Path, *names: str) -> None:
    """Nothing but ``names`` in ``parent``: no hidden .NAME.partial-* / .NAME.old-* left behind."""
    assert sorted(p.name for p in parent.iterdir()) == sorted(names)


def _ownership(out: Path) -> dict:
    return json.loads((out / MARKER).read_text())


# -------------------------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("user_file", ["Makefile", "example_main.c", "notes.txt"])
def test_plain_folder_with_a_users_file_is_refused_and_untouched(tmp_path, capsys, user_file):
    """The motivating bug: codegen used to overwrite a user's Makefile or example_main.c in --out."""
    out = tmp_path / "firmware"
    out.mkdir()
    (out / user_file).write_text("the user's own\n")
    before = snapshot(tmp_path)
    assert main(["codegen", "--out", str(out), "--scenario", SCENARIO, "--no-build"]) == 2
    line = one_line(capsys.readouterr().err, "codegen")
    assert user_file in line and "did not write" in line and str(out) in line
    assert snapshot(tmp_path) == before


def test_users_file_added_to_a_generated_folder_is_refused(tmp_path, capsys, loop):
    out = tmp_path / "heli"
    _gen(out, loop)
    (out / "notes.txt").write_text("flight log\n")
    before = snapshot(tmp_path)
    assert main(["codegen", "--out", str(out), "--scenario", SCENARIO, "--no-build"]) == 2
    line = one_line(capsys.readouterr().err, "codegen")
    assert "'notes.txt'" in line and "did not write" in line
    assert snapshot(tmp_path) == before


def test_edited_generated_file_is_protected(tmp_path, loop):
    """A generated file whose bytes changed is the user's work now: refused, named; a deleted one is fine."""
    out = tmp_path / "heli"
    _gen(out, loop)
    main_c = out / "example_main.c"
    original = main_c.read_text()
    main_c.write_text(original + "/* my logging */\n")
    before = snapshot(tmp_path)
    with pytest.raises(OutputError) as exc:
        _gen(out, loop)
    msg = str(exc.value)
    assert "\n" not in msg and "'example_main.c'" in msg and "changed since symheli wrote it" in msg
    assert snapshot(tmp_path) == before
    main_c.unlink()  # the user deletes it (or moves it away): nothing left to protect
    _gen(out, loop)
    assert main_c.read_text() == original
    _only(tmp_path, "heli")


def test_out_naming_a_regular_file_is_refused(tmp_path, capsys):
    target = tmp_path / "Makefile"
    target.write_text("all:\n\techo mine\n")
    before = snapshot(tmp_path)
    assert main(["codegen", "--out", str(target), "--scenario", SCENARIO, "--no-build"]) == 2
    line = one_line(capsys.readouterr().err, "codegen")
    assert "is a file" in line and str(target) in line
    assert snapshot(tmp_path) == before


def test_out_naming_a_symbolic_link_is_refused(tmp_path, capsys):
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "link").symlink_to(real)
    before = snapshot(tmp_path)
    assert main(["codegen", "--out", str(tmp_path / "link"), "--no-build"]) == 2
    assert "symbolic link" in one_line(capsys.readouterr().err, "codegen")
    assert snapshot(tmp_path) == before


# -------------------------------------------------------------------------------------------- regenerate
def test_regenerate_over_an_owned_folder(tmp_path, capsys, loop):
    """Regenerating replaces the whole folder: files of the previous name are gone, nothing left over."""
    out = tmp_path / "heli"
    old = _gen(out, loop, name="alpha")
    assert (out / "alpha.h").is_file()
    listed = set(_ownership(out)["files"])
    assert listed == {p.name for p in out.iterdir()} - {MARKER} == {p.name for p in old.files}
    assert set(_ownership(out)["products"]) == set(make_products("alpha"))
    assert main(["codegen", "--out", str(out), "--scenario", SCENARIO, "--no-build", "--name", "beta"]) == 0
    assert capsys.readouterr().out.count("\n") == 1
    names = {p.name for p in out.iterdir()}
    assert "beta.h" in names and not any(n.startswith("alpha") for n in names)
    assert names - {MARKER} == set(_ownership(out)["files"])
    _only(tmp_path, "heli")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _gen(empty, loop).header.is_file()  # an empty folder is fine too


def test_make_products_are_the_makefile_clean_list():
    """make_products = the files `make clean` removes (read from the generated Makefile itself)."""
    mk = codegen._makefile("heli", "hover", "double")
    var = {m.group(1): m.group(2).strip() for m in re.finditer(r"^(\w+)\s*=\s*(.*)$", mk, re.M)}
    found = re.search(r"^clean:\n\trm -f (.*)$", mk, re.M)
    assert found is not None
    clean = found.group(1)
    for key in ("PICOBJ", "OBJ", "NAME"):
        clean = clean.replace(f"$({key})", var[key])
    assert sorted(clean.split()) == sorted(make_products("heli"))


@pytest.mark.skipif(not HAVE_MAKE, reason="needs make and gcc")
def test_regenerate_after_make_in_the_folder(tmp_path, loop):
    """The user's workflow: generate, `make lib` (then `make`) inside the folder, regenerate. Real make and gcc
    (-O0 to keep it quick). The products are exactly the declared ones, and they are removed as stale."""
    out = tmp_path / "heli"
    _gen(out, loop, name="heli")
    sources = {p.name for p in out.iterdir()}
    proc = subprocess.run(["make", "lib", "CFLAGS=-O0"], cwd=out, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (out / "libheli.a").is_file()
    _gen(out, loop, name="heli")
    assert {p.name for p in out.iterdir()} == sources  # the stale library went with the old folder
    _only(tmp_path, "heli")
    proc = subprocess.run(["make", "-j2", "CFLAGS=-O0"], cwd=out, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    built = {p.name for p in out.iterdir()} - sources
    assert built == set(make_products("heli"))
    run = subprocess.run([str(out / "example_main")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stdout.count("\n") > 10
    (out / "trajectory.csv").write_text(run.stdout)  # the user's data, next to the products: protected
    with pytest.raises(OutputError, match=r"'trajectory\.csv'"):
        _gen(out, loop, name="heli")
    (out / "trajectory.csv").unlink()
    _gen(out, loop, name="heli")
    assert {p.name for p in out.iterdir()} == sources
    _only(tmp_path, "heli")


# ------------------------------------------------------------------------------------- failure midway
@pytest.fixture()
def previous(tmp_path, loop):
    out = tmp_path / "heli"
    _gen(out, loop, name="prev")
    return out, snapshot(tmp_path)


def test_late_compiler_failure_leaves_previous_output(tmp_path, previous, loop):
    """A compiler that exists but fails is only discovered in the build, after all sources were written."""
    out, before = previous
    false = shutil.which("false")
    assert false is not None
    with pytest.raises(CompilerUnavailableError) as exc:
        _gen(out, loop, name="next", build=True, cc=false)
    assert "\n" not in str(exc.value) and "failed" in str(exc.value)
    assert snapshot(tmp_path) == before
    _only(tmp_path, "heli")


@pytest.mark.parametrize("where", ["_makefile", "_build"])
def test_injected_exception_midway_leaves_previous_output(tmp_path, previous, loop, monkeypatch, where):
    out, before = previous

    def boom(*args, **kwargs):
        assert any(p.name.startswith(".heli.partial-") for p in tmp_path.iterdir())  # really midway
        raise RuntimeError("injected failure")

    monkeypatch.setattr(codegen, where, boom)
    with pytest.raises(RuntimeError, match="injected"):
        _gen(out, loop, name="next", build=where == "_build", cc=shutil.which("false"))
    assert snapshot(tmp_path) == before
    _only(tmp_path, "heli")


@pytest.mark.parametrize(("exc", "code"), [(KeyboardInterrupt, 130), (OSError(28, "No space left on device"), 1)])
def test_cli_interrupt_or_disk_full_midway(tmp_path, previous, capsys, monkeypatch, exc, code):
    """Ctrl-C (exit 130) or ENOSPC (exit 1) while writing the sources: one line, previous folder as it was."""
    out, before = previous

    def stop(*args, **kwargs):
        raise exc

    monkeypatch.setattr(codegen, "_makefile", stop)
    assert main(["codegen", "--out", str(out), "--scenario", SCENARIO, "--no-build", "--name", "next"]) == code
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    assert ("interrupted; previous output left unchanged" if code == 130 else "No space left") in err[0]
    assert snapshot(tmp_path) == before
    _only(tmp_path, "heli")


# ------------------------------------------------------------------------------- the io declarations
def test_products_and_checksums_in_the_io_api(tmp_path):
    """output_directory(products=…) independent of codegen: exact names only, and only binary build outputs."""
    out = tmp_path / "o"
    with output_directory(out, command="build", products=["a.o", "app"]) as tmp:
        (tmp / "a.c").write_text("int a;\n")
    marker = _ownership(out)
    assert marker["products"] == ["a.o", "app"] and set(marker["files"]) == {"a.c"}
    assert marker["files"]["a.c"]["sha256"] == hashlib.sha256(b"int a;\n").hexdigest()
    (out / "a.o").write_bytes(b"\x7fELF\x02\x01")
    (out / "app").write_bytes(b"\x7fELF\x02\x01")
    with output_directory(out, command="build", products=["a.o"]) as tmp:
        (tmp / "b.c").write_text("int b;\n")
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "b.c"]
    (out / "b.obj").write_text("not a declared product")
    with pytest.raises(OutputError, match=r"'b\.obj'"), output_directory(out, command="build"):
        pass
    (out / "b.obj").unlink()
    (out / "a.o").write_text("a user's text under a product's name")  # not an object file: the user's
    with pytest.raises(OutputError, match=r"'a\.o', which symheli did not write"):
        with output_directory(out, command="build"):
            pass
    (out / "a.o").unlink()
    (out / "b.c").write_text("int b = 1;\n")
    with pytest.raises(OutputError, match=r"'b\.c', changed"), output_directory(out, command="build"):
        pass
    (out / "b.c").write_text("int b;\n")  # restored byte for byte: symheli's again
    with output_directory(out, command="build") as tmp:
        (tmp / "c.txt").write_text("c\n")
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "c.txt"]
    for bad in (["../x"], ["*.o"], ["lib[ab].a"], ["*"]):
        with pytest.raises(ValueError, match="products"), output_directory(out, command="build", products=bad):
            pass


def test_name_example_main_is_refused(tmp_path, capsys):
    """`--name example_main` would write the API source over the example (example_main.c): refused."""
    out = tmp_path / "o"
    assert main(["codegen", "--out", str(out), "--scenario", SCENARIO, "--no-build", "--name", "example_main"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "name" in err[0]
    assert "example_main" in err[0] and not out.exists()
