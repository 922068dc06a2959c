"""The layering of the package (issue 23, item 6): the library ``symheli`` never imports ``reference_ocp``
or the application layer ``symheli.cli``; the CLI is one module per command with no import cycle and
no function-level imports of the project; ``python -m symheli`` is the ``symheli`` command."""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import symheli
from symheli import cli
from symheli.scenario import available_scenarios

ROOT = Path(symheli.__file__).resolve().parent
CLI = ROOT / "cli"
PROJECT = ("symheli", "reference_ocp")


def _run(code: str) -> str:
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    return res.stdout.strip()


def test_import_symheli_does_not_import_reference_ocp() -> None:
    """The exact check of the issue, in a fresh interpreter."""
    code = "import symheli, sys; print(any(m.startswith('reference_ocp') for m in sys.modules))"
    assert _run(code) == "False"


def test_no_library_module_imports_reference_ocp_or_the_cli() -> None:
    """Every module of the library (all of symheli but symheli.cli) imported in one fresh interpreter:
    neither reference_ocp nor symheli.cli gets loaded."""
    names = [m.name for m in pkgutil.walk_packages([str(ROOT)], "symheli.") if not m.name.startswith("symheli.cli")]
    names = [n for n in names if n != "symheli.__main__"]  # running it would run the CLI
    assert "symheli.codegen" in names and "symheli.critic" in names and "symheli.model" in names
    code = (
        "import importlib, sys\n"
        f"for n in {names!r}: importlib.import_module(n)\n"
        "print(sorted({m.split('.')[0] if m.startswith('reference_ocp') else m for m in sys.modules "
        "if m.startswith(('reference_ocp', 'symheli.cli'))}))"
    )
    assert _run(code) == "[]"


def _imports(path: Path) -> list[tuple[str, int, bool]]:
    """(absolute module imported, line, at module level?) for every import statement of the file."""
    tree = ast.parse(path.read_text(), str(path))
    package = ".".join(path.relative_to(ROOT.parent).with_suffix("").parts)
    if path.name != "__init__.py":
        package = package.rsplit(".", 1)[0]
    top = {id(node) for node in tree.body}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno, id(node) in top) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [mod] if node.module else [f"{mod}.{a.name}" for a in node.names]
            out += [(n, node.lineno, id(node) in top) for n in names]
    return out


def test_library_source_never_imports_reference_ocp_or_the_cli() -> None:
    """Also inside functions: a hidden import upward would be a cycle waiting for its first call."""
    bad = [
        f"{p.relative_to(ROOT.parent)}:{line} imports {mod}"
        for p in ROOT.rglob("*.py")
        if CLI not in p.parents and p.name != "__main__.py"
        for mod, line, _ in _imports(p)
        if mod.startswith(("reference_ocp", "symheli.cli"))
    ]
    assert not bad, bad


def test_cli_is_one_module_per_command_without_cycles_or_hidden_imports() -> None:
    assert list(cli.COMMANDS) == ["scenarios", "simulate", "report", "ocp", "codegen", "sweep"]
    for name, module in cli.COMMANDS.items():
        assert module.__name__ == f"symheli.cli.{name}"
        assert callable(module.register) and callable(module.run)
    problems = []
    for p in CLI.glob("*.py"):
        for mod, line, top in _imports(p):
            project = mod.startswith(PROJECT)
            if project and not top:
                problems.append(f"{p.name}:{line} imports {mod} inside a function")
            if p.name not in ("__init__.py", "__main__.py") and (mod == "symheli.cli" or mod == "symheli.cli.main"):
                problems.append(f"{p.name}:{line} imports the dispatcher symheli.cli (a cycle)")
    assert not problems, problems


def test_python_m_symheli_is_the_command() -> None:
    res = subprocess.run([sys.executable, "-m", "symheli", "scenarios"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == list(available_scenarios())
    res = subprocess.run([sys.executable, "-m", "symheli", "--version"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip() == f"symheli {symheli.__version__}"
