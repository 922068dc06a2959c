"""C code generation of the controller: portable C99, namespaced, exact and verified.

:func:`generate` writes, for one scenario and a base name ``NAME``:

* ``NAME_casadi.c`` / ``NAME_casadi.h`` — CasADi's ``CodeGenerator`` output of
  every named Function of the model, the error system, the SOLA critic, the
  tracking laws, the closed loop and the sampled-data controller; every
  external symbol carries the ``NAME_`` prefix (Functions renamed, CasADi's
  helpers through its ``prefix`` option), so several controllers link into one
  binary;
* ``NAME.h`` / ``NAME.c`` — the documented embedded API (from the templates in
  ``symheli/c_templates``): ``NAME_state``, ``NAME_params`` (runtime
  parameters: gains, reference, probing amplitudes), ``NAME_init``,
  ``NAME_step`` with status codes and optional saturation, the dimensions as
  ``NAME_NX``… macros, units and layout in the comments;
* ``Makefile`` — ``make lib`` (``libNAME.a`` only; cross-compiles with
  ``CC``/``AR``), ``make shared`` (``libNAME.so``, the only ``-fPIC`` build),
  ``make example``; warning flags are kept apart from the user's ``CFLAGS``;
* ``example_main.c`` — flies the scenario in pure C on the API;
* ``manifest.json`` — the Functions with units and element layout of every
  input and output, the work sizes of the generated C, the runtime
  parameters, the scenario and the tool versions.

The folder is written through :func:`symheli.io.output_directory`: whole and
atomically, and only if it is new, empty or symheli's own output. Its
ownership manifest declares the Makefile's build products
(:func:`make_products`) as symheli's, so ``make`` in the folder does not stop
a regeneration, and records the SHA-256 of every file written, so a file the
user edited (or any other file put there) is never overwritten: the
regeneration is refused, naming it (docs/reliability.md).

``real="float"`` generates single precision throughout: ``casadi_real =
float``, float literals and the float libm functions (``sinf``…), checked by
compiling with ``-Wdouble-promotion -Werror``. Time enters the API as an
integer tick count; the wrapper keeps the reference clock wrapped to one
reference period, so a float controller has the same clock resolution at 10 h
as at 0 s (docs/codegen.md).

:class:`GeneratedFunction` calls a generated function of a compiled library
through ``ctypes`` for either precision (``casadi.external`` assumes
``double``).
"""

from __future__ import annotations

import ctypes
import keyword
import math
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from string import Template
from typing import Any, Literal

import casadi as ca
import numpy as np

from .compiled import CompilerUnavailableError, find_compiler
from .controller_step import SampledDataLoop
from .errors import ParameterError
from .io import OutputError, check_output_target, output_directory, write_json, write_text
from .scenario import Scenario, load_scenario

__all__ = [
    "API_VERSION",
    "CFLAGS",
    "DEFAULT_NAME",
    "FLOAT_FLAGS",
    "STRICT_FLAGS",
    "SUPPRESSED_WARNINGS",
    "CodegenResult",
    "GeneratedFunction",
    "codegen_functions",
    "generate",
    "make_products",
    "measurement_bounds",
    "parameter_ranges",
    "to_single_precision",
    "validate_name",
]

Real = Literal["double", "float"]

#: Warning flags every generated file is compiled with (kept apart from the user's CFLAGS).
CFLAGS: tuple[str, ...] = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror")

#: Added for the hand-written wrapper NAME.c / example_main.c (not for CasADi's output).
STRICT_FLAGS: tuple[str, ...] = ("-Wpedantic", "-Wconversion", "-Wshadow")

#: Added for every file of a float build: any promotion to double is an error.
FLOAT_FLAGS: tuple[str, ...] = ("-Wdouble-promotion",)

#: Warnings switched off for CasADi's output only, and why. CasADi gives every
#: generated function the same signature ``f(arg, res, iw, w, mem)`` (and
#: ``f_release(mem)``), and functions that need no work or memory leave those
#: parameters unused; ``-Wextra`` reports each one.
SUPPRESSED_WARNINGS: tuple[str, ...] = ("-Wno-unused-parameter",)

DEFAULT_NAME = "symheli_heli"
"""Default base name of the generated files and prefix of every C symbol."""

_TEMPLATES = Path(__file__).with_name("c_templates")
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if inline int long "
    "register restrict return short signed sizeof static struct switch typedef union unsigned void volatile while "
    "_Bool _Complex _Imaginary".split()
)


#: Names whose files would collide with the fixed files of the folder (``example_main.c``, ``example_main.o``).
_RESERVED_NAMES = frozenset({"example_main"})


def validate_name(name: object, what: str = "name") -> str:
    """``name`` if it is a usable C identifier prefix (ASCII letters, digits, _; at most 40 characters)."""
    if (
        not isinstance(name, str)
        or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,39}", name)
        or name in _C_KEYWORDS
        or keyword.iskeyword(name)
        or name.startswith("casadi")
        or name in _RESERVED_NAMES
    ):
        raise ParameterError(
            f"{what} must be a C identifier (a letter, then letters, digits or _, at most 40 characters, "
            f"not a keyword, casadi* or {', '.join(sorted(_RESERVED_NAMES))}, whose files the folder already has); "
            f"got {name!r}"
        )
    return name


def _comment_safe(text: str, limit: int = 80) -> str:
    """``text`` made safe for a C or Makefile comment: printable ASCII without ``*/``, ``\\``, ``$``, ``#``."""
    out = "".join(c if (c.isascii() and c.isprintable() and c not in "\\$#`\"'") else "?" for c in str(text))
    out = out.replace("*/", "*?").replace("/*", "?*")
    return out[:limit]


# --------------------------------------------------------------------- Functions
@dataclass(frozen=True)
class _Entry:
    fun: ca.Function
    group: str
    description: str


def codegen_functions(loop: SampledDataLoop) -> dict[str, _Entry]:
    """The Functions that :func:`generate` emits, by (unprefixed) name, with group and description."""
    cl = loop.closed_loop
    assert cl is not None
    m, c, tc = cl.model, cl.critic, cl.controller.functions
    rows = [
        (m["heli_f"], "model", "drift f(X, V) of (6)"),
        (m["heli_g"], "model", "constant input matrix g = M^-1 [-e3 0; 0 P] of (6) and (10)"),
        (m["heli_rhs"], "model", "plant right-hand side xdot = (A(Theta) V, Vdot), (5)-(6)"),
        (cl.error_system.drift, "error system", "f_e(e; p) = f(X, V_d + e) - f(X, V_d) of (10), p = (X, V_d)"),
        (c.phi, "critic", "basis Phi(e), (18)/(21)"),
        (c.grad_phi, "critic", "Jacobian grad Phi(e), (19)"),
        (c.W_hat, "critic", "value estimate W_hat = Gamma^T Phi, (21)"),
        (c.H_hat, "critic", "approximate Hamiltonian H_hat, (23)"),
        (c.u_hat, "critic", "critic control u_e_hat = -B_e^-1 g^T grad Phi^T Gamma / 2, (22)"),
        (c.beta_hat, "critic", "beta_hat = dH_hat/dGamma, below (24)"),
        (c.sigma, "critic", "switch Sigma of (25)"),
        (c.Gamma_dot, "critic", "tuning law Gamma_hat_dot, (24)"),
        (tc["kinematic_controller"], "tracking", "kinematic controller delta1 (7), v_d (III-B)"),
        (tc["feedforward"], "tracking", "desired velocity V_d (9), feedforward u_d (29), xc_dot"),
        (cl.functions["closed_loop_rhs"], "closed loop", "Fig. 2 closed loop sdot(s, t, w), s = (x, xc, Gamma, J)"),
        (
            loop.functions["controller_step"],
            "sampled-data",
            "one control tick: U = u_d + u_e (+ probing), (xc, Gamma) advanced by RK4 with x_m held",
        ),
        (
            loop.controller_tick,
            "sampled-data",
            "controller_step with runtime parameters q and two clocks (t_ref, t_probe): the core of NAME_step",
        ),
        (loop.functions["plant_step"], "sampled-data", "one RK4 step of heli_rhs with U and tau_d held"),
    ]
    return {f.name(): _Entry(f, g, d) for f, g, d in rows}


def _renamed(fun: ca.Function, name: str) -> ca.Function:
    """The same SX Function under another name (its C symbol)."""
    ins = fun.sx_in()
    return ca.Function(name, ins, fun.call(ins), fun.name_in(), fun.name_out())


# ---------------------------------------------------------- units and layout
_X12 = [
    ("rho_N", "m"), ("rho_E", "m"), ("rho_D", "m"), ("phi", "rad"), ("theta", "rad"), ("psi", "rad"),
    ("v_x", "m/s"), ("v_y", "m/s"), ("v_z", "m/s"), ("omega_x", "rad/s"), ("omega_y", "rad/s"), ("omega_z", "rad/s"),
]  # fmt: skip
_U4 = [("u", "N"), ("w1", "N*m"), ("w2", "N*m"), ("w3", "N*m")]
_XC = [("zeta", "N"), ("zeta_dot", "N/s")]
_V6_RATE = [(f"d{n}/dt", f"{u}/s") for n, u in _X12[6:]]
_TAU = [("tau_fx", "N"), ("tau_fy", "N"), ("tau_fz", "N"), ("tau_mx", "N*m"), ("tau_my", "N*m"), ("tau_mz", "N*m")]


def _rate(rows: list[tuple[str, str]]) -> list[tuple[str, str]]:
    return [(f"d{n}/dt", f"{u}/s") for n, u in rows]


def _signal_layout(fname: str, name: str, size: int, L: int, q_layout: list[dict]) -> tuple[str, list]:
    """(description, [[element, unit], …]) of a Function input/output; frames: NED inertial, body for v, ω."""
    per = {
        ("x", 12): ("plant state x = (rho NED, Theta ZYX Euler, v body, omega body)", _X12),
        ("x_m", 12): ("measured plant state (layout of x)", _X12),
        ("x_next", 12): ("plant state one tick later", _X12),
        ("xdot", 12): ("time derivative of x", _rate(_X12)),
        ("X", 6): ("X = (rho, Theta)", _X12[:6]),
        ("V", 6): ("V = (v, omega), body frame", _X12[6:]),
        ("f", 6): ("drift of Vdot (6)", _V6_RATE),
        ("U", 4): ("total control U = (thrust u, torque inputs w)", _U4),
        ("u_d", 4): ("feedforward u_d (29)", _U4),
        ("u_hat", 4): ("critic control u_e_hat (22)", _U4),
        ("tau_d", 6): ("disturbance (force body, torque body)", _TAU),
        ("xc", 2): ("thrust dynamic extension (zeta, zeta_dot)", _XC),
        ("xc_next", 2): ("thrust dynamic extension one tick later", _XC),
        ("xc_dot", 2): ("time derivative of xc", _rate(_XC)),
        ("V_d", 6): ("desired velocity V_d (9)", _X12[6:]),
        ("v_d", 3): ("desired body velocity", _X12[6:9]),
        ("delta1", 3): ("position error rho_d - rho (7)", _X12[:3]),
        ("p", 12): ("exogenous parameters p = (X, V_d)", _X12[:6] + _X12[6:]),
        ("t", 1): ("time", [("t", "s")]),
        ("t_ref", 1): ("reference clock (wrapped to one reference period by NAME_step)", [("t_ref", "s")]),
        ("t_probe", 1): ("probing clock (stops after the probing has decayed)", [("t_probe", "s")]),
        ("w", 18): ("held inputs w = (tau_d, sensor noise xi)", _TAU + [(f"xi_{n}", u) for n, u in _X12]),
        ("g", 24): ("input matrix g (6x4, column-major)", [(f"g[{i},{j}]", "1/kg or 1/(kg*m^2)*P") for j in range(4)
                                                         for i in range(6)]),
    }  # fmt: skip
    if (name, size) in per:
        return per[(name, size)]
    if name == "x" and size == 6:
        return "tracking error e = V_m - V_d (9)", _X12[6:]
    if name == "x" and size == 14:  # augmented formulation (symheli.error_coordinates)
        return "exact error coordinates z = Psi(xa, t), reference heading frame", [
            (f"z_{n}", u) for n, u in _X12 + _XC
        ]
    if name == "p" and size == 1:
        return "exogenous parameter p = t (augmented formulation)", [("t", "s")]
    if name in ("Gamma", "Gamma_next", "Gamma_dot", "beta_hat", "phi") and size == L:
        unit = "1/s" if name == "Gamma_dot" else "-"
        return f"critic {name} (one entry per basis function)", [(f"{name}[{i}]", unit) for i in range(L)]
    if name == "grad_phi" and size % L == 0:
        n = size // L
        return f"Jacobian of the basis (L x {n}, column-major)", [(f"dphi[{i}]/de[{j}]", "-") for j in range(n)
                                                                 for i in range(L)]  # fmt: skip
    if name in ("W_hat", "H_hat", "sigma"):
        return {"W_hat": "value estimate", "H_hat": "approximate Hamiltonian", "sigma": "switch (0 or 1)"}[name], [
            (name, "-")
        ]
    if name in ("s", "sdot") and size == 12 + 2 + L + 1:
        rows = _X12 + _XC + [(f"Gamma[{i}]", "-") for i in range(L)] + [("J", "-")]
        return ("closed-loop state s = (x, xc, Gamma, J)" if name == "s" else "time derivative of s"), (
            rows if name == "s" else _rate(rows)
        )
    if name == "q":
        return "runtime parameters", [(r["name"], r["unit"]) for r in q_layout]
    raise KeyError(f"{fname}: no layout for {name!r} of size {size}")


def _io(fname: str, fun: ca.Function, out: bool, L: int, q_layout: list[dict]) -> list[dict[str, Any]]:
    n = fun.n_out() if out else fun.n_in()
    res = []
    for i in range(n):
        sp = fun.sparsity_out(i) if out else fun.sparsity_in(i)
        nm = fun.name_out(i) if out else fun.name_in(i)
        desc, rows = _signal_layout(fname, nm, sp.numel(), L, q_layout)
        res.append(
            {
                "name": nm,
                "shape": [sp.size1(), sp.size2()],
                "nnz": sp.nnz(),
                "description": desc,
                "layout": [{"element": e, "unit": u} for e, u in rows],
            }
        )
    return res


def _function_info(name: str, prefix: str, e: _Entry, work: dict[str, int], L: int, q_layout: list) -> dict[str, Any]:
    f = e.fun
    return {
        "name": name,
        "symbol": f"{prefix}_{name}",
        "group": e.group,
        "description": e.description,
        "inputs": _io(name, f, False, L, q_layout),
        "outputs": _io(name, f, True, L, q_layout),
        "n_instructions": f.n_instructions(),
        "work": work,
    }


# ------------------------------------------------------------------------ result
@dataclass(frozen=True)
class CodegenResult:
    """What :func:`generate` wrote.

    Attributes
    ----------
    out_dir : Path
        The output folder (as given).
    name : str
        Base name and symbol prefix: ``NAME.h``/``NAME.c`` (API),
        ``NAME_casadi.c``/``.h`` (generated Functions), ``libNAME.a``, ``libNAME.so``.
    real : {"double", "float"}
        Precision of the generated code.
    manifest : dict
        Contents of ``manifest.json``.
    files : tuple of Path
        Files written (sources, Makefile, manifest and, if built, binaries).
    built : bool
        True if the libraries and ``example_main`` were compiled.
    compiler : str or None
        Compiler used when built.
    """

    out_dir: Path
    name: str
    real: Real
    manifest: dict[str, Any] = field(repr=False)
    files: tuple[Path, ...] = field(repr=False)
    built: bool = False
    compiler: str | None = None

    @property
    def source(self) -> Path:
        """The generated CasADi C file ``NAME_casadi.c``."""
        return self.out_dir / f"{self.name}_casadi.c"

    @property
    def casadi_header(self) -> Path:
        """The generated CasADi header ``NAME_casadi.h`` (internal to the library)."""
        return self.out_dir / f"{self.name}_casadi.h"

    @property
    def header(self) -> Path:
        """The API header ``NAME.h``."""
        return self.out_dir / f"{self.name}.h"

    @property
    def api_source(self) -> Path:
        """The API implementation ``NAME.c``."""
        return self.out_dir / f"{self.name}.c"

    @property
    def static_library(self) -> Path:
        """``libNAME.a`` (exists once built)."""
        return self.out_dir / f"lib{self.name}.a"

    @property
    def shared_library(self) -> Path:
        """``libNAME.so`` (exists once built, by ``build=True`` or ``make shared``)."""
        return self.out_dir / f"lib{self.name}.so"

    @property
    def example(self) -> Path:
        """The ``example_main`` executable (once built)."""
        return self.out_dir / "example_main"

    @property
    def function_names(self) -> list[str]:
        """Names of the generated Functions (without the prefix)."""
        return [f["name"] for f in self.manifest["functions"]]

    def symbol(self, fun: str) -> str:
        """C symbol of a generated Function: ``NAME_<fun>``."""
        return f"{self.name}_{fun}"

    def load(self, fun: str) -> ca.Function | GeneratedFunction:
        """Load a generated Function (unprefixed name) from the shared library.

        ``casadi.external`` for double code; a :class:`GeneratedFunction`
        (ctypes) for float code, which ``casadi.external`` cannot call.
        """
        if fun not in self.function_names:
            raise ParameterError(f"no generated Function named {fun!r}; available: {self.function_names}")
        if not self.shared_library.exists():
            raise OutputError(f"{str(self.shared_library)!r} does not exist; build first (make shared, or build=True)")
        if self.real == "double":
            return ca.external(self.symbol(fun), str(self.shared_library))
        return GeneratedFunction(self.shared_library, self.symbol(fun), real=self.real)


# ---------------------------------------------------------------------- generate
def generate(
    out_dir: str | Path,
    scenario: Scenario | str | Path | None = None,
    *,
    real: Real = "double",
    name: str = DEFAULT_NAME,
    build: bool = True,
    cc: str | None = None,
    loop: SampledDataLoop | None = None,
) -> CodegenResult:
    """Generate the controller's C code (and, by default, build it) into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Output folder: missing (created), empty, or a folder symheli generated
        before (possibly with the Makefile's build products in it, see
        :func:`make_products`). It is written whole in a hidden sibling and
        swapped in atomically at the end; on any error or Ctrl-C the previous
        folder is left exactly as it was. A folder holding any other file, a
        generated file the user changed, or a regular file is refused before
        any work.
    scenario : Scenario, str or Path, optional
        Scenario (or shipped name / TOML path); default ``"helix"``. It fixes
        the model, critic settings, the tick ``dt`` and the defaults of the
        runtime parameters (gains, reference, probing amplitudes).
    real : {"double", "float"}
        Precision of the generated code (float: single precision throughout).
    name : str
        Base name of the files and prefix ``NAME_`` of every external symbol
        (a C identifier, see :func:`validate_name`).
    build : bool
        Compile ``libNAME.a``, ``libNAME.so`` and ``example_main`` now, with
        the Makefile's warning flags.
    cc : str, optional
        C compiler for ``build`` (default ``$CC``, else gcc/clang/cc).
    loop : SampledDataLoop, optional
        Pre-built sampled-data loop of the same scenario.

    Returns
    -------
    CodegenResult

    Raises
    ------
    OutputError
        If ``out_dir`` is not symheli's to replace (foreign or edited file,
        regular file, symbolic link) or cannot be created or written.
    CompilerUnavailableError
        If ``build`` and the compiler is missing or fails on the code.
    ParameterError
        On a bad ``real`` or ``name``.
    """
    if real not in ("double", "float"):
        raise ParameterError(f"real must be 'double' or 'float'; got {real!r}")
    validate_name(name)
    compiler = _resolve_compiler(cc) if build else None
    check_output_target(out_dir, command="codegen")  # refuse a foreign folder before any work
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    lp = loop if loop is not None else SampledDataLoop(scenario)
    entries = codegen_functions(lp)
    final = Path(out_dir)
    with output_directory(final, command="codegen", products=make_products(name)) as out:
        manifest, written = _write_sources(out, lp, scenario, entries, name=name, real=real)
        if build:
            assert compiler is not None
            written += _build(out, name, real, compiler)
            manifest["built_with"] = compiler
        written.append(write_json(out / "manifest.json", manifest))
        files = tuple(final / p.relative_to(out) for p in written)
    return CodegenResult(
        out_dir=final, name=name, real=real, manifest=manifest, files=files, built=build, compiler=compiler
    )


def make_products(name: str) -> tuple[str, ...]:
    """Every file the generated Makefile (and ``generate(build=True)``) makes in the folder.

    The objects ``NAME_casadi.o``, ``NAME.o``, their ``.pic.o`` twins and
    ``example_main.o``, ``libNAME.a``, ``libNAME.so`` and ``example_main`` —
    exactly the files of ``make clean``. They are declared in the folder's
    ownership manifest, so ``make`` in a generated folder does not make it
    foreign; they are removed (stale) when the folder is regenerated.
    """
    name = validate_name(name)
    objects = [f"{name}_casadi.o", f"{name}.o", f"{name}_casadi.pic.o", f"{name}.pic.o", "example_main.o"]
    return (*objects, f"lib{name}.a", f"lib{name}.so", "example_main")


def _write_sources(
    out: Path, lp: SampledDataLoop, scenario: Scenario, entries: dict[str, _Entry], *, name: str, real: Real
) -> tuple[dict[str, Any], list[Path]]:
    """Write the C sources, headers and Makefile into ``out``; return the manifest.json data and the files."""
    base = f"{name}_casadi"
    cg = ca.CodeGenerator(f"{base}.c", {"with_header": True, "casadi_real": real, "prefix": name})
    for key, e in entries.items():
        cg.add(_renamed(e.fun, f"{name}_{key}"))
    written: list[Path] = []
    with tempfile.TemporaryDirectory(dir=out, prefix=".codegen-") as tmp:
        cg.generate(tmp + os.sep)
        csrc = (Path(tmp) / f"{base}.c").read_text()
        chdr = (Path(tmp) / f"{base}.h").read_text()
    if real == "float":
        csrc = to_single_precision(csrc)
    csrc, chdr = _own_types(csrc, name, real), _own_types(chdr, name, real)
    chdr = _guard(chdr, f"{name}_casadi")
    written.append(write_text(out / f"{base}.c", csrc))
    written.append(write_text(out / f"{base}.h", chdr))
    works = {key: _parse_work(csrc, f"{name}_{key}") for key in entries}
    subst = _substitutions(lp, name, real, works["controller_tick"])
    for tmpl, fname in (("api.h.in", f"{name}.h"), ("api.c.in", f"{name}.c"), ("example_main.c.in", "example_main.c")):
        text = Template((_TEMPLATES / tmpl).read_text()).substitute(subst)
        written.append(write_text(out / fname, text))
    written.append(write_text(out / "Makefile", _makefile(name, scenario.name, real)))

    from . import __version__

    q_layout = lp.parameters.layout()
    z0 = lp.initial_state()
    manifest: dict[str, Any] = {
        "generator": f"symheli {__version__}",
        "casadi_version": ca.__version__,
        "real": real,
        "name": name,
        "prefix": f"{name}_",
        "files": {
            "api_header": f"{name}.h",
            "api_source": f"{name}.c",
            "source": f"{base}.c",
            "header": f"{base}.h",
            "example": "example_main.c",
            "makefile": "Makefile",
            "static_library": f"lib{name}.a",
            "shared_library": f"lib{name}.so",
        },
        "build_products": list(make_products(name)),
        "cflags": _flags(real, strict=False),
        "cflags_api": _flags(real, strict=True),
        "scenario": scenario.to_dict(),
        "dt": scenario.dt,
        "n_weights": lp.L,
        "probing_end_ticks": lp.probing_end_ticks,
        "attitude_limit": math.pi / 2 - scenario.singularity_margin,
        "parameters": q_layout,
        "status_codes": {k: c for k, c, _ in _STATUS},
        "api_version": API_VERSION,
        "layout_hash": _layout_hash(lp, real),
        "weight_bound": lp.weight_bound,
        "parameter_ranges": [{"name": n, "min": float(a), "max": float(b)} for n, a, b in
                             zip(lp.parameters.names, *parameter_ranges(lp), strict=True)],
        "measurement_bounds": dict(zip(("x_min", "x_max", "dx_max"), measurement_bounds(scenario.dt), strict=True)),
        "initial_state": {"x": z0[0:12], "xc": z0[12:14], "Gamma": z0[14:]},
        "functions": [_function_info(k, name, e, works[k], lp.L, q_layout) for k, e in entries.items()],
    }
    return manifest, written


_STATUS = (
    ("OK", 0, "command computed, xc and weights committed"),
    ("ERR_INPUT", 1, "a non-finite measurement component: rejected tick (command held, state kept, clock runs)"),
    ("ERR_OUTPUT", 2, "non-finite command or next state: not committed (rejected tick)"),
    ("ERR_ATTITUDE", 3, "|roll| or |pitch| >= pi/2 - margin: rejected tick"),
    ("ERR_INTERNAL", 4, "a generated function returned an error (not expected): rejected tick"),
    ("ERR_RANGE", 5, "a measurement component outside [x_min, x_max]: rejected tick"),
    ("ERR_RATE", 6, "a measurement component changed more than dx_max per tick: rejected tick"),
    ("ERR_PARAM", 7, "invalid parameters (NAME_params_check): refused, nothing changes, not even the clock"),
    ("ERR_NULL", 8, "a NULL pointer argument: refused, nothing changes"),
    ("ERR_STATE", 9, "the state was not initialised by NAME_init (layout tag): refused, nothing written"),
    ("ERR_TICK", 10, "NAME_set_tick to an earlier tick: refused, nothing changes"),
)

_MATH = (
    "acos asin atan atan2 ceil cos cosh erf exp expm1 fabs floor fmax fmin fmod hypot log log1p log10 pow "
    "round sin sinh sqrt tan tanh trunc copysign"
).split()
_CALL_RE = re.compile(r"(?<![\w.])(" + "|".join(_MATH) + r")\s*\(")
_LITERAL_RE = re.compile(r"(?<![\w.])((?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")


def to_single_precision(source: str) -> str:
    """CasADi's float output (``casadi_real = float``) made single precision throughout.

    Every floating literal gets the ``f`` suffix and every libm call its float
    version (``sin`` → ``sinf``, …); comments and preprocessor lines are left
    as they are. Whether anything double is left is checked by the build with
    ``-Wdouble-promotion -Werror`` and by ``nm -u`` in the tests.
    """
    out = []
    for line in source.splitlines(keepends=True):
        stripped = line.lstrip()
        if stripped.startswith(("#", "/*", "*", "//")):
            out.append(line)
            continue
        line = _CALL_RE.sub(lambda m: m.group(1) + "f(", line)
        line = _LITERAL_RE.sub(lambda m: m.group(1) + "f", line)
        out.append(line)
    return "".join(out)


def _own_types(text: str, name: str, real: str) -> str:
    """CasADi's ``casadi_real``/``casadi_int`` macros replaced by the typedefs ``NAME_casadi_real``/``_int``.

    CasADi's header defines ``casadi_real`` only ``#ifndef casadi_real``, so a float and a double
    ``NAME_casadi.h`` in one translation unit would both use the first one's type. With its own typedef
    names each header (and each generated file) is self-contained.
    """
    out, n_real = re.subn(
        r"#ifndef casadi_real\n#define casadi_real \w+\n#endif\n", f"typedef {real} {name}_casadi_real;\n", text
    )
    out, n_int = re.subn(r"#ifndef casadi_int\n#define casadi_int ([^\n]+)\n#endif\n",
                         lambda m: f"typedef {m.group(1)} {name}_casadi_int;\n", out)
    if n_real != 1 or n_int != 1:
        raise RuntimeError(f"unexpected casadi_real/casadi_int definitions in CasADi {ca.__version__}'s output")
    out = re.sub(r"\bcasadi_real\b", f"{name}_casadi_real", out)
    return re.sub(r"\bcasadi_int\b", f"{name}_casadi_int", out)


def _guard(header: str, stem: str) -> str:
    g = f"{stem.upper()}_H_"
    return f"#ifndef {g}\n#define {g}\n{header}#endif /* {g} */\n"


_WORK_RE = r"int {sym}_work\(\w*casadi_int \*sz_arg, \w*casadi_int\* sz_res, \w*casadi_int \*sz_iw, " \
    r"\w*casadi_int \*sz_w\) \{{\s*" \
    r"if \(sz_arg\) \*sz_arg = (\d+);\s*if \(sz_res\) \*sz_res = (\d+);\s*if \(sz_iw\) \*sz_iw = (\d+);\s*" \
    r"if \(sz_w\) \*sz_w = (\d+);"  # fmt: skip


def _parse_work(source: str, symbol: str) -> dict[str, int]:
    """Work sizes the generated ``<symbol>_work`` reports (read from the C; tests compare with a call)."""
    m = re.search(_WORK_RE.format(sym=re.escape(symbol)), source)
    if m is None:
        raise RuntimeError(f"cannot find {symbol}_work in the generated code (CasADi {ca.__version__})")
    return dict(zip(("sz_arg", "sz_res", "sz_iw", "sz_w"), (int(g) for g in m.groups()), strict=True))


def _flags(real: str, *, strict: bool) -> list[str]:
    fl = [*CFLAGS, *(FLOAT_FLAGS if real == "float" else ())]
    return fl + (list(STRICT_FLAGS) if strict else list(SUPPRESSED_WARNINGS))


def _resolve_compiler(cc: str | None) -> str:
    """The compiler to use: ``cc``, else ``$CC`` (only that one if set), else gcc/clang/cc."""
    explicit = cc or os.environ.get("CC") or None
    if explicit:
        path = shutil.which(explicit)
        if path is None:
            src = "cc" if cc else "$CC"
            raise CompilerUnavailableError(f"C compiler {explicit!r} ({src}) not found; install it or set CC")
        return path
    return find_compiler(None)


def _run(cmd: list[str], cwd: Path, what: str) -> None:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    except OSError as exc:
        raise CompilerUnavailableError(f"cannot run {cmd[0]!r} to build {what}: {exc.strerror or exc}") from None
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.splitlines() if "error" in ln] or proc.stderr.splitlines() or ["?"]
        raise CompilerUnavailableError(
            f"building {what} with {cmd[0]!r} failed (exit {proc.returncode}): {lines[0].strip()}"
        )


def _build(out: Path, name: str, real: str, compiler: str) -> list[Path]:
    """Compile as the Makefile does (without needing make): static and shared library, example."""
    gen, api = _flags(real, strict=False), _flags(real, strict=True)
    files = []
    for src, fl in ((f"{name}_casadi", gen), (name, api)):
        _run([compiler, *fl, "-c", f"{src}.c", "-o", f"{src}.o"], out, f"{src}.c")
        _run([compiler, *fl, "-fPIC", "-c", f"{src}.c", "-o", f"{src}.pic.o"], out, f"{src}.c (PIC)")
        files += [out / f"{src}.o", out / f"{src}.pic.o"]
    so = f"lib{name}.so"
    _run([compiler, "-shared", "-o", so, f"{name}_casadi.pic.o", f"{name}.pic.o", "-lm"], out, so)
    ar = shutil.which(os.environ.get("AR") or "ar") or shutil.which("ar")
    if ar is None:
        raise CompilerUnavailableError("no 'ar' found to build the static library; install binutils or set AR")
    (out / f"lib{name}.a").unlink(missing_ok=True)
    _run([ar, "rcs", f"lib{name}.a", f"{name}_casadi.o", f"{name}.o"], out, f"lib{name}.a")
    _run([compiler, *api, "-c", "example_main.c", "-o", "example_main.o"], out, "example_main.c")
    _run([compiler, "-o", "example_main", "example_main.o", f"lib{name}.a", "-lm"], out, "example_main")
    return [*files, out / so, out / f"lib{name}.a", out / "example_main.o", out / "example_main"]


# --------------------------------------------------------------------- templates
def _c_num(x: float, real: str) -> str:
    txt = repr(float(x))
    if "e" not in txt and "." not in txt and "inf" not in txt and "nan" not in txt:
        txt += ".0"
    return txt + ("f" if real == "float" else "")


def _c_array(values: np.ndarray, real: str) -> str:
    vals = [_c_num(x, real) for x in np.asarray(values, dtype=float).ravel()]
    lines = [", ".join(vals[i : i + 4]) for i in range(0, len(vals), 4)]
    return "{\n  " + ",\n  ".join(lines) + "\n}"


#: Version of the embedded API (NAME.h): state and parameter layout, functions, status codes. Part of the
#: layout hash, so a header of another version does not compile with NAME.c.
API_VERSION = 2

#: Position range of the default plausibility bounds and of the reference parameters [m].
_POSITION_RANGE = 1.0e4

#: Default plausibility bounds of the measurement, per group of x_m: (components, unit, range, jump, rate):
#: x_m[i] in [-range, range], and |x_m[i] - x_acc[i]| <= (jump + rate * dt) * ticks since x_acc was accepted.
#: jump allows for sensor noise and quantisation in one tick; rate is the fastest plausible change
#: (100 m/s, 20 rad/s, 100 m/s^2 = 10 g, 500 rad/s^2). Yaw is not wrapped by the plant model (heading
#: "tangent" turns without end), hence its range; its change is taken modulo 2 pi.
MEASUREMENT_BOUNDS: tuple[tuple[tuple[int, ...], str, float, float, float], ...] = (
    ((0, 1, 2), "m", _POSITION_RANGE, 0.1, 100.0),
    ((3, 4), "rad", math.pi, 0.05, 20.0),
    ((5,), "rad", 1.0e4, 0.05, 20.0),
    ((6, 7, 8), "m/s", 100.0, 0.5, 100.0),
    ((9, 10, 11), "rad/s", 20.0, 0.5, 500.0),
)


def measurement_bounds(dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Default ``(x_min, x_max, dx_max)`` of ``NAME_params`` for tick length ``dt`` (:data:`MEASUREMENT_BOUNDS`)."""
    lo, hi, dx = np.zeros(12), np.zeros(12), np.zeros(12)
    for idx, _unit, rng, jump, rate in MEASUREMENT_BOUNDS:
        for i in idx:
            lo[i], hi[i], dx[i] = -rng, rng, jump + rate * dt
    return lo, hi, dx


def parameter_ranges(lp: SampledDataLoop) -> tuple[np.ndarray, np.ndarray]:
    """Valid range ``[lo, hi]`` of every runtime parameter (``NAME_params_check``; compile-time).

    Gains in [1e-6, 0.5/dt] 1/s (positive: the error dynamics are stable; below the tick rate);
    positions, centres, sizes, the figure-eight's vertical amplitude and headings within ±1e4 (m, rad;
    radius and size ≥ 0); period in [10 dt, 1e6] s; climb rate within ±100 m/s; probing amplitudes
    within ±m·g (thrust, N) and ±5 N·m (torques). A parameter the formulation fixes
    (``RuntimeParameters.fixed``: the augmented critic's gains and reference) has the range [default,
    default]. Every default lies inside (checked at generation).
    """
    rp = lp.parameters
    dt = lp.scenario.dt
    mg = lp.closed_loop.model.params.mass * lp.closed_loop.model.params.gravity  # type: ignore[union-attr]
    lo, hi = np.zeros(rp.size), np.zeros(rp.size)
    for i, (n, g) in enumerate(zip(rp.names, rp.groups, strict=True)):
        if g == "gain":
            lo[i], hi[i] = 1e-6, 0.5 / dt
        elif n == "period":
            lo[i], hi[i] = 10 * dt, 1e6
        elif n == "climb_rate":
            lo[i], hi[i] = -100.0, 100.0
        elif n in ("radius", "size"):
            lo[i], hi[i] = 0.0, _POSITION_RANGE
        elif n == "probe_thrust":
            lo[i], hi[i] = -mg, mg
        elif g == "probing":
            lo[i], hi[i] = -5.0, 5.0
        else:  # positions, centres, vertical amplitude, heading
            lo[i], hi[i] = -_POSITION_RANGE, _POSITION_RANGE
    fixed = np.array([n in rp.fixed for n in rp.names], dtype=bool)
    lo, hi = np.where(fixed, rp.defaults, lo), np.where(fixed, rp.defaults, hi)
    bad = [n for n, a, b, d in zip(rp.names, lo, hi, rp.defaults, strict=True) if not a <= d <= b]
    if bad:
        raise ParameterError(f"the scenario's runtime parameters {bad} lie outside their valid ranges")
    return lo, hi


#: The controller's dynamic state in NAME_state: (field, size macro, initial-value constant, input of
#: controller_tick that is its value, output that is its next value, learned). Every check and commit
#: of NAME_step loops over these blocks, so a new state block (e.g. an estimator's) follows the
#: same rules: add it here and in api.h.in.
_STATE_BLOCKS: tuple[tuple[str, str, str, str, str, bool], ...] = (
    ("xc", "NXC", "XC0", "xc", "xc_next", False),
    ("gamma", "NW", "GAMMA0", "Gamma", "Gamma_next", True),
)


def _state_code(lp: SampledDataLoop, name: str, real: str) -> dict[str, str]:
    """The parts of NAME.c generated from :data:`_STATE_BLOCKS`."""
    up = name.upper()
    tick = lp.controller_tick
    expect_in = ["x_m", "t_ref", "t_probe", "xc", "Gamma", "q"]
    expect_out = ["U", "xc_next", "Gamma_next", "H_hat", "sigma"]
    if tick.name_in() != expect_in or tick.name_out() != expect_out:  # the template's fixed arg/res slots
        raise RuntimeError(f"controller_tick is {tick.name_in()} -> {tick.name_out()}; api.c.in expects "
                           f"{expect_in} -> {expect_out}")
    z0 = lp.initial_state()
    init = {"XC0": z0[12:14], "GAMMA0": z0[14:]}
    learn = "!params->freeze_learning"
    keys = ("constants", "reset", "next_decl", "args", "res", "finite", "project", "commit")
    out: dict[str, str] = {k: "" for k in keys}
    for field_, size, const, inp, nxt, learned in _STATE_BLOCKS:
        n = f"{up}_{size}"
        loop = f"for (i = 0; i < {n}; ++i) "
        out["constants"] += f"static const {name}_real {name}_{const}[{n}] = {_c_array(init[const], real)};\n"
        out["reset"] += f"  {loop}s->{field_}[i] = {name}_{const}[i];\n"
        out["next_decl"] += f"  {name}_real {field_}_next[{n}];\n"
        out["args"] += f"  arg[{tick.index_in(inp)}] = state->{field_};\n"
        out["res"] += f"  res[{tick.index_out(nxt)}] = {field_}_next;\n"
        if learned:  # the squared norm: finite iff every entry is (and its square does not overflow)
            out["finite"] += f" ||\n      ({learn} && !({name}_sumsq({field_}_next, {n}, &g2) <= {up}_BIG))"
            out["project"] += (
                f"  if ({learn} && g2 > {up}_WEIGHT_BOUND * {up}_WEIGHT_BOUND) {{  /* projection onto the ball */\n"
                f"    const {name}_real scale = {up}_WEIGHT_BOUND / {'sqrtf' if real == 'float' else 'sqrt'}(g2);\n"
                f"    {loop}{field_}_next[i] *= scale;\n  }}\n"
            )
        else:
            out["finite"] += f" ||\n      !{name}_finite({field_}_next, {n})"
        commit = f"{loop}state->{field_}[i] = {field_}_next[i];\n"
        out["commit"] += f"  if ({learn}) {{\n    {commit}  }}\n" if learned else f"  {commit}"
    return {f"state_{k}": v for k, v in out.items()}


def _layout_hash(lp: SampledDataLoop, real: str) -> int:
    """CRC-32 of what the layout of NAME_state/NAME_params and the API depend on."""
    import zlib

    rp = lp.parameters
    desc = ";".join(
        [f"api{API_VERSION}", real, "NX12", "NU4", "NXC2", f"NW{lp.L}", f"NP{rp.size}", *rp.names,
         *(f"{f}:{n}" for f, n, *_ in _STATE_BLOCKS), "u_last", "x_acc", "since_acc", "tick", "ref_tick",
         "ref_wraps", "probe_tick", "diag(h_hat,sigma,gamma_norm,last_status,rejected_index,n_rejected,since)",
         "params(layout,q,saturate,u_min,u_max,x_min,x_max,dx_max,freeze_learning)"]
    )  # fmt: skip
    return zlib.crc32(desc.encode())


def _substitutions(lp: SampledDataLoop, name: str, real: str, work: dict[str, int]) -> dict[str, str]:
    from . import __version__

    sc = lp.scenario
    rp = lp.parameters
    up = name.upper()
    z0 = lp.initial_state()
    m = lp.closed_loop.model.params.mass * lp.closed_loop.model.params.gravity
    q_lo, q_hi = parameter_ranges(lp)
    pidx = "\n".join(
        f"#define {up}_P_{n.upper():<14} {i:>2}  /* {g:<9} [{u}] default {d:.6g}, valid [{a:.6g}, {b:.6g}] */"
        for i, (n, u, g, d, a, b) in enumerate(zip(rp.names, rp.units, rp.groups, rp.defaults, q_lo, q_hi,
                                                   strict=True))
    )  # fmt: skip
    ref = rp.reference
    status = "\n".join(f"#define {up}_{k:<12} {c}  /* {d} */" for k, c, d in _STATUS)
    x_min, x_max, dx_max = measurement_bounds(sc.dt)
    layout = _layout_hash(lp, real)
    return {
        "version": __version__,
        "casadi": ca.__version__,
        "scenario": _comment_safe(sc.name),
        "reference_kind": _comment_safe(ref.kind),
        "name": name,
        "NAME": up,
        "real": real,
        "L": str(lp.L),
        "NP": str(rp.size),
        "api_version": str(API_VERSION),
        "layout_hash": f"0x{layout:08X}u",
        "dt_real": _c_num(sc.dt, real),
        "dt_us": str(round(sc.dt * 1e6)),
        "rate_hz": f"{1.0 / sc.dt:.6g}",
        "duration": _c_num(sc.duration, "double"),
        "margin_real": _c_num(sc.singularity_margin, real),
        # the loop's controller_step projects onto this ball; None: no projection (the test never holds)
        "weight_bound_real": _c_num(lp.weight_bound, real) if lp.weight_bound is not None else (
            "FLT_MAX" if real == "float" else "DBL_MAX"),
        "att_limit": _c_num(math.pi / 2 - sc.singularity_margin, real),
        "pi_real": _c_num(math.pi, real),
        "two_pi_real": _c_num(2 * math.pi, real),
        "big": "FLT_MAX" if real == "float" else "DBL_MAX",
        "floor": "floorf" if real == "float" else "floor",
        "sqrt": "sqrtf" if real == "float" else "sqrt",
        "probe_end": str(lp.probing_end_ticks),
        "periodic": "1" if ref.period is not None else "0",
        "period_idx": f"{up}_P_{ref.period.upper()}" if ref.period else "0",
        "climb": "1" if ref.climb is not None else "0",
        "climb_idx": f"{up}_P_{ref.climb.upper()}" if ref.climb else "0",
        "cz_idx": f"{up}_P_CENTER_Z" if ref.climb else "0",
        "param_index": pidx,
        "status_codes": status,
        "status_strings": "".join(f'    case {up}_{k}: return "{k}";\n' for k, _, _ in _STATUS),
        "sz_arg": str(max(work["sz_arg"], 1)),
        "sz_res": str(max(work["sz_res"], 1)),
        "sz_iw": str(max(work["sz_iw"], 1)),
        "sz_w": str(max(work["sz_w"], 1)),
        "x0": _c_array(z0[0:12], real),
        "q0": _c_array(rp.defaults, real),
        "q_lo": _c_array(q_lo, real),
        "q_hi": _c_array(q_hi, real),
        "u_min": _c_array([0.0, -5.0, -5.0, -5.0], real),
        "u_max": _c_array([3.0 * m, 5.0, 5.0, 5.0], real),
        "x_min": _c_array(x_min, real),
        "x_max": _c_array(x_max, real),
        "dx_max": _c_array(dx_max, real),
        "ctype": real,
        **_state_code(lp, name, real),
    }


_MAKEFILE = Template(
    """\
# Generated by symheli $version (CasADi $casadi), scenario: $scenario
#   make lib       libNAME.a only (the firmware target; cross-compiles:
#                  make CC=arm-none-eabi-gcc AR=arm-none-eabi-ar CFLAGS="-O2 -mcpu=cortex-m4 ..." lib)
#   make shared    libNAME.so (the only -fPIC build)
#   make example   example_main (hosted); make run flies the scenario, CSV on stdout
#   make           all three (hosted)
# CFLAGS/CPPFLAGS/LDFLAGS are yours; the warning flags below are always added.
NAME    = $name
ifeq ($$(origin CC),default)
CC      = gcc
endif
ifeq ($$(origin AR),default)
AR      = ar
endif
CFLAGS ?= -O2
# warnings for every file; -Wno-unused-parameter for CasADi's output only
# (its functions share the signature f(arg, res, iw, w, mem) and leave unused ones)
WARN    = $warn
WARN_GEN = -Wno-unused-parameter
WARN_API = $strict
LDLIBS  = -lm
OBJ     = $$(NAME)_casadi.o $$(NAME).o
PICOBJ  = $$(NAME)_casadi.pic.o $$(NAME).pic.o

all: lib shared example
lib: lib$$(NAME).a
shared: lib$$(NAME).so
example: example_main

$$(NAME)_casadi.o: $$(NAME)_casadi.c $$(NAME)_casadi.h
\t$$(CC) $$(CPPFLAGS) $$(CFLAGS) $$(WARN) $$(WARN_GEN) -c $$< -o $$@
$$(NAME).o: $$(NAME).c $$(NAME).h $$(NAME)_casadi.h
\t$$(CC) $$(CPPFLAGS) $$(CFLAGS) $$(WARN) $$(WARN_API) -c $$< -o $$@
$$(NAME)_casadi.pic.o: $$(NAME)_casadi.c $$(NAME)_casadi.h
\t$$(CC) $$(CPPFLAGS) $$(CFLAGS) $$(WARN) $$(WARN_GEN) -fPIC -c $$< -o $$@
$$(NAME).pic.o: $$(NAME).c $$(NAME).h $$(NAME)_casadi.h
\t$$(CC) $$(CPPFLAGS) $$(CFLAGS) $$(WARN) $$(WARN_API) -fPIC -c $$< -o $$@

lib$$(NAME).a: $$(OBJ)
\trm -f $$@
\t$$(AR) rcs $$@ $$^

lib$$(NAME).so: $$(PICOBJ)
\t$$(CC) $$(LDFLAGS) -shared -o $$@ $$^ $$(LDLIBS)

example_main.o: example_main.c $$(NAME).h
\t$$(CC) $$(CPPFLAGS) $$(CFLAGS) $$(WARN) $$(WARN_API) -c $$< -o $$@

example_main: example_main.o lib$$(NAME).a
\t$$(CC) $$(LDFLAGS) -o $$@ example_main.o lib$$(NAME).a $$(LDLIBS)

run: example_main
\t./example_main

clean:
\trm -f $$(OBJ) $$(PICOBJ) example_main.o lib$$(NAME).a lib$$(NAME).so example_main

.PHONY: all lib shared example run clean
"""
)


def _makefile(name: str, scenario_name: str, real: str) -> str:
    from . import __version__

    warn = [*CFLAGS[:1], *CFLAGS[2:], *(FLOAT_FLAGS if real == "float" else ())]  # no -O2: that is CFLAGS'
    return _MAKEFILE.substitute(
        version=__version__,
        casadi=ca.__version__,
        scenario=_comment_safe(scenario_name),
        name=validate_name(name),
        warn=" ".join(warn),
        strict=" ".join(STRICT_FLAGS),
    )


# ------------------------------------------------------------- ctypes interface
_INT = ctypes.c_longlong  # casadi_int (CasADi's default, long long int)


class GeneratedFunction:
    """Call one generated function of a compiled library through ``ctypes``.

    Works for ``casadi_real`` = double or float (``casadi.external`` only
    handles double). Inputs are dense arrays of the declared shapes (cast to
    ``casadi_real``); outputs come back as dense float64 arrays.

    Parameters
    ----------
    library : str or Path
        The shared library (``lib<name>.so``).
    name : str
        The generated function (C symbol).
    real : {"double", "float"}
        ``casadi_real`` the library was generated with; checked against the
        library's ``<name>_casadi_real_size()`` when that symbol exists.
    """

    def __init__(self, library: str | Path, name: str, *, real: Real = "double") -> None:
        if real not in ("double", "float"):
            raise ParameterError(f"real must be 'double' or 'float'; got {real!r}")
        path = Path(library).resolve()
        try:
            self._lib = ctypes.CDLL(str(path))
        except OSError as exc:
            raise OutputError(f"cannot load library {str(path)!r}: {exc}") from None
        self.name = name
        self.real = real
        self._dtype = np.float64 if real == "double" else np.float32
        creal = ctypes.c_double if real == "double" else ctypes.c_float
        base = path.stem[3:] if path.stem.startswith("lib") else path.stem
        size_fn = getattr(self._lib, f"{base}_casadi_real_size", None)
        if size_fn is not None:
            size_fn.restype = ctypes.c_int
            if size_fn() != ctypes.sizeof(creal):
                raise ParameterError(f"{str(path)!r} was generated with sizeof(casadi_real) = {size_fn()}, not {real}")
        try:
            self._fn = getattr(self._lib, name)
        except AttributeError:
            raise ParameterError(f"library {str(path)!r} has no function {name!r}") from None
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]

        def sym(suffix: str, restype: Any, argtypes: list[Any]) -> Any:
            f = getattr(self._lib, f"{name}_{suffix}")
            f.restype, f.argtypes = restype, argtypes
            return f

        n_in = sym("n_in", _INT, [])()
        n_out = sym("n_out", _INT, [])()
        name_in = sym("name_in", ctypes.c_char_p, [_INT])
        name_out = sym("name_out", ctypes.c_char_p, [_INT])
        sp_in = sym("sparsity_in", ctypes.POINTER(_INT), [_INT])
        sp_out = sym("sparsity_out", ctypes.POINTER(_INT), [_INT])
        self.name_in = [name_in(i).decode() for i in range(n_in)]
        self.name_out = [name_out(i).decode() for i in range(n_out)]
        self._sp_in = [_decode_sparsity(sp_in(i)) for i in range(n_in)]
        self._sp_out = [_decode_sparsity(sp_out(i)) for i in range(n_out)]
        sizes = [_INT() for _ in range(4)]
        if sym("work", ctypes.c_int, [ctypes.POINTER(_INT)] * 4)(*[ctypes.byref(s) for s in sizes]):
            raise ParameterError(f"{name}_work failed")
        self.work = {k: int(s.value) for k, s in zip(("sz_arg", "sz_res", "sz_iw", "sz_w"), sizes, strict=True)}
        self._arg = (ctypes.c_void_p * max(self.work["sz_arg"], 1))()
        self._res = (ctypes.c_void_p * max(self.work["sz_res"], 1))()
        self._iw = np.zeros(max(self.work["sz_iw"], 1), dtype=np.int64)
        self._w = np.zeros(max(self.work["sz_w"], 1), dtype=self._dtype)
        self._release = sym("release", None, [ctypes.c_int])
        self._decref = sym("decref", None, [])
        sym("incref", None, [])()
        self._mem = sym("checkout", ctypes.c_int, [])()

    @property
    def shapes_in(self) -> list[tuple[int, int]]:
        """Shapes of the inputs."""
        return [s[0] for s in self._sp_in]

    @property
    def shapes_out(self) -> list[tuple[int, int]]:
        """Shapes of the outputs."""
        return [s[0] for s in self._sp_out]

    def __call__(self, *args: Any) -> list[np.ndarray]:
        """Evaluate; returns one dense float64 array per output (shape as declared)."""
        if len(args) != len(self._sp_in):
            raise ParameterError(f"{self.name} takes {len(self._sp_in)} inputs {self.name_in}; got {len(args)}")
        keep = []
        for i, (a, (shape, rows, cols)) in enumerate(zip(args, self._sp_in, strict=True)):
            dense = np.asarray(a, dtype=float)
            if dense.size != shape[0] * shape[1]:
                raise ParameterError(
                    f"{self.name} input {self.name_in[i]!r} has {dense.size} entries; expected shape {shape}"
                )
            dense = dense.reshape(shape, order="F")
            nz = np.ascontiguousarray(dense[rows, cols], dtype=self._dtype)
            keep.append(nz)
            self._arg[i] = nz.ctypes.data
        outs = []
        for j, (_shape, _rows, _cols) in enumerate(self._sp_out):
            buf = np.zeros(len(_rows), dtype=self._dtype)
            outs.append(buf)
            self._res[j] = buf.ctypes.data
        flag = self._fn(self._arg, self._res, self._iw.ctypes.data, self._w.ctypes.data, self._mem)
        if flag:
            raise RuntimeError(f"{self.name} returned error flag {flag}")
        result = []
        for buf, (shape, rows, cols) in zip(outs, self._sp_out, strict=True):
            dense = np.zeros(shape)
            dense[rows, cols] = buf
            result.append(dense)
        return result

    def __del__(self) -> None:
        try:
            self._release(self._mem)
            self._decref()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


def _decode_sparsity(sp: Any) -> tuple[tuple[int, int], np.ndarray, np.ndarray]:
    """CasADi's compressed column sparsity (``{nrow, ncol, 1}`` when dense)."""
    nrow, ncol = int(sp[0]), int(sp[1])
    if int(sp[2]) == 1:  # dense: colind[0] is 0 for any explicit pattern
        cols, rows = np.meshgrid(np.arange(ncol), np.arange(nrow), indexing="ij")
        return (nrow, ncol), rows.ravel(), cols.ravel()
    colind = [int(sp[2 + c]) for c in range(ncol + 1)]
    rows = np.array([int(sp[3 + ncol + k]) for k in range(colind[-1])], dtype=int)
    cols = np.repeat(np.arange(ncol), np.diff(colind))
    return (nrow, ncol), rows, cols


# ----------------------------------------------------------------------- CLI
