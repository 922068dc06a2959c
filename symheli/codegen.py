"""C code generation of the controller: portable C99, exact and verified.

:func:`generate` writes, for one scenario, C99 source and header of every
named Function of the model, the error system, the SOLA critic, the tracking
laws, the closed loop and the sampled-data controller (CasADi's
``CodeGenerator``), plus

* ``Makefile`` — builds ``lib<name>.a``, ``lib<name>.so`` and ``example_main``
  with ``-std=c99 -O2 -Wall -Wextra -Werror`` (and ``-Wno-unused-parameter``,
  see :data:`SUPPRESSED_WARNINGS`);
* ``example_main.c`` — flies the scenario in pure C with ``controller_step``
  and ``plant_step`` and prints the trajectory as CSV;
* ``manifest.json`` — the Functions, their input/output names and sizes,
  work sizes and instruction counts, the scenario and the tool versions.

With ``build=True`` (default) the library and ``example_main`` are compiled
right away with the strict flags, so a generation that succeeds is one whose
code compiles warning-free. ``real="float"`` generates ``casadi_real = float``.

The generated code allocates nothing: every function takes caller-provided
pointer arrays ``arg``/``res`` and work arrays ``iw``/``w`` whose sizes come
from ``<fn>_work`` (or the ``<fn>_SZ_*`` macros of the header). See
docs/codegen.md for the calling conventions and the verification.

:class:`GeneratedFunction` calls a generated function of a compiled library
through ``ctypes`` for either ``casadi_real`` (``casadi.external`` assumes
``double`` and would misread a float library).
"""

from __future__ import annotations

import argparse
import ctypes
import os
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
from .io import OutputError, check_writable, write_json, write_text
from .scenario import Scenario, load_scenario

__all__ = [
    "CFLAGS",
    "SUPPRESSED_WARNINGS",
    "CodegenResult",
    "GeneratedFunction",
    "codegen_functions",
    "generate",
    "register_cli",
]

Real = Literal["double", "float"]

#: Flags every generated file is compiled with (Makefile and ``build=True``).
CFLAGS: tuple[str, ...] = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror")

#: Warnings switched off, and why. CasADi gives every generated function the
#: same signature ``f(arg, res, iw, w, mem)`` (and ``f_release(mem)``), and
#: functions that need no integer/real work or memory leave those parameters
#: unused; ``-Wextra`` reports each one. It is the only warning class the
#: generated code triggers (double and float), and it cannot be fixed without
#: editing CasADi's output.
SUPPRESSED_WARNINGS: tuple[str, ...] = ("-Wno-unused-parameter",)

_DEFAULT_NAME = "symheli_heli"


# --------------------------------------------------------------------- Functions
@dataclass(frozen=True)
class _Entry:
    fun: ca.Function
    group: str
    description: str


def codegen_functions(loop: SampledDataLoop) -> dict[str, _Entry]:
    """The Functions that :func:`generate` emits, by C name, with group and description."""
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
        (loop.functions["plant_step"], "sampled-data", "one RK4 step of heli_rhs with U and tau_d held"),
    ]
    return {f.name(): _Entry(f, g, d) for f, g, d in rows}


def _io(fun: ca.Function, out: bool) -> list[dict[str, Any]]:
    n = fun.n_out() if out else fun.n_in()
    res = []
    for i in range(n):
        sp = fun.sparsity_out(i) if out else fun.sparsity_in(i)
        res.append(
            {
                "name": fun.name_out(i) if out else fun.name_in(i),
                "shape": [sp.size1(), sp.size2()],
                "nnz": sp.nnz(),
            }
        )
    return res


def _function_info(name: str, e: _Entry) -> dict[str, Any]:
    f = e.fun
    return {
        "name": name,
        "group": e.group,
        "description": e.description,
        "inputs": _io(f, False),
        "outputs": _io(f, True),
        "n_instructions": f.n_instructions(),
        "work": {"sz_arg": f.sz_arg(), "sz_res": f.sz_res(), "sz_iw": f.sz_iw(), "sz_w": f.sz_w()},
    }


# ------------------------------------------------------------------------ result
@dataclass(frozen=True)
class CodegenResult:
    """What :func:`generate` wrote.

    Attributes
    ----------
    out_dir : Path
        The output folder.
    name : str
        Base name: ``<name>.c``, ``<name>.h``, ``lib<name>.a``, ``lib<name>.so``.
    real : {"double", "float"}
        ``casadi_real`` of the generated code.
    manifest : dict
        Contents of ``manifest.json``.
    files : tuple of Path
        Files written (sources, Makefile, manifest and, if built, binaries).
    built : bool
        True if the library and ``example_main`` were compiled.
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
        """The generated C file."""
        return self.out_dir / f"{self.name}.c"

    @property
    def header(self) -> Path:
        """The generated header."""
        return self.out_dir / f"{self.name}.h"

    @property
    def shared_library(self) -> Path:
        """``lib<name>.so`` (exists once built, by ``build=True`` or ``make``)."""
        return self.out_dir / f"lib{self.name}.so"

    @property
    def example(self) -> Path:
        """The ``example_main`` executable (once built)."""
        return self.out_dir / "example_main"

    @property
    def function_names(self) -> list[str]:
        """Names (C symbols) of the generated Functions."""
        return [f["name"] for f in self.manifest["functions"]]

    def load(self, fun: str) -> ca.Function | GeneratedFunction:
        """Load a generated Function from the shared library.

        ``casadi.external`` for double code; a :class:`GeneratedFunction`
        (ctypes) for float code, which ``casadi.external`` cannot call.
        """
        if fun not in self.function_names:
            raise ParameterError(f"no generated Function named {fun!r}; available: {self.function_names}")
        if not self.shared_library.exists():
            raise OutputError(f"{str(self.shared_library)!r} does not exist; build first (make, or build=True)")
        if self.real == "double":
            return ca.external(fun, str(self.shared_library))
        return GeneratedFunction(self.shared_library, fun, real=self.real)


# ---------------------------------------------------------------------- generate
def generate(
    out_dir: str | Path,
    scenario: Scenario | str | Path | None = None,
    *,
    real: Real = "double",
    name: str = _DEFAULT_NAME,
    build: bool = True,
    cc: str | None = None,
    loop: SampledDataLoop | None = None,
) -> CodegenResult:
    """Generate the controller's C code (and, by default, build it) into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Output folder, created if needed. Existing files of the same names are
        replaced (each atomically); other files are left alone.
    scenario : Scenario, str or Path, optional
        Scenario (or shipped name / TOML path); default ``"helix"``. It fixes
        the parameters, gains, reference, critic settings and the tick ``dt``.
    real : {"double", "float"}
        ``casadi_real`` of the generated code (CodeGenerator option).
    name : str
        Base name of the C file, header and libraries (a C identifier).
    build : bool
        Compile ``lib<name>.so``, ``lib<name>.a`` and ``example_main`` now
        with :data:`CFLAGS` + :data:`SUPPRESSED_WARNINGS`.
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
        If ``out_dir`` cannot be created or written.
    CompilerUnavailableError
        If ``build`` and the compiler is missing or fails on the code.
    ParameterError
        On a bad ``real`` or ``name``.
    """
    if real not in ("double", "float"):
        raise ParameterError(f"real must be 'double' or 'float'; got {real!r}")
    if not isinstance(name, str) or not name.isidentifier() or not name.isascii():
        raise ParameterError(f"name must be a C identifier; got {name!r}")
    compiler = _resolve_compiler(cc) if build else None
    out = check_writable(out_dir)
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    lp = loop if loop is not None else SampledDataLoop(scenario)
    entries = codegen_functions(lp)

    cg = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": real})
    for e in entries.values():
        cg.add(e.fun)
    written: list[Path] = []
    with tempfile.TemporaryDirectory(dir=out, prefix=".codegen-") as tmp:
        cg.generate(tmp + os.sep)
        for fname in (f"{name}.c", f"{name}.h"):
            written.append(write_text(out / fname, (Path(tmp) / fname).read_text()))
    written.append(write_text(out / "example_main.c", _example_main(lp, name, real)))
    written.append(write_text(out / "Makefile", _makefile(name, scenario.name)))

    from . import __version__

    manifest: dict[str, Any] = {
        "generator": f"symheli {__version__}",
        "casadi_version": ca.__version__,
        "real": real,
        "name": name,
        "files": {
            "source": f"{name}.c",
            "header": f"{name}.h",
            "example": "example_main.c",
            "makefile": "Makefile",
            "static_library": f"lib{name}.a",
            "shared_library": f"lib{name}.so",
        },
        "cflags": [*CFLAGS, *SUPPRESSED_WARNINGS],
        "scenario": scenario.to_dict(),
        "dt": scenario.dt,
        "n_weights": lp.L,
        "initial_state": {
            "x": lp.initial_state()[0:12],
            "xc": lp.initial_state()[12:14],
            "Gamma": lp.initial_state()[14:],
        },
        "functions": [_function_info(k, e) for k, e in entries.items()],
    }
    built = False
    for path in written:
        _chmod_public(path)
    if build:
        assert compiler is not None
        written += _build(out, name, compiler)
        built = True
        manifest["built_with"] = compiler
    written.append(write_json(out / "manifest.json", manifest))
    _chmod_public(written[-1])
    return CodegenResult(
        out_dir=out,
        name=name,
        real=real,
        manifest=manifest,
        files=tuple(written),
        built=built,
        compiler=compiler,
    )


def _chmod_public(path: Path) -> None:
    """Give a written file the usual permissions (io.write_text creates 0600 temp files)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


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


def _build(out: Path, name: str, compiler: str) -> list[Path]:
    """Compile as the Makefile does (without needing make)."""
    flags = [*CFLAGS, *SUPPRESSED_WARNINGS]
    obj, so, ex = f"{name}.o", f"lib{name}.so", "example_main"
    _run([compiler, *flags, "-fPIC", "-c", f"{name}.c", "-o", obj], out, f"{name}.c")
    _run([compiler, "-shared", "-o", so, obj, "-lm"], out, so)
    _run([compiler, *flags, "-c", "example_main.c", "-o", "example_main.o"], out, "example_main.c")
    _run([compiler, "-o", ex, "example_main.o", obj, "-lm"], out, ex)
    files = [out / obj, out / so, out / "example_main.o", out / ex]
    ar = shutil.which("ar")
    if ar:
        (out / f"lib{name}.a").unlink(missing_ok=True)
        _run([ar, "rcs", f"lib{name}.a", obj], out, f"lib{name}.a")
        files.append(out / f"lib{name}.a")
    return files


# --------------------------------------------------------------------- templates
def _c_array(values: np.ndarray) -> str:
    vals = [f"{float(x):.17g}" for x in np.asarray(values, dtype=float).ravel()]
    lines, line = [], []
    for val in vals:
        line.append(val)
        if len(line) == 4:
            lines.append(", ".join(line))
            line = []
    if line:
        lines.append(", ".join(line))
    return "{\n  " + ",\n  ".join(lines) + "\n}"


_MAKEFILE = Template(
    """\
# Generated by symheli $version (CasADi $casadi) for scenario "$scenario".
#   make          builds lib$$(NAME).a, lib$$(NAME).so and example_main
#   make run      flies the scenario in C; CSV (t, x0..x11, U0..U3) on stdout
#   make CC=clang CFLAGS="..."   to override
NAME   = $name
ifeq ($$(origin CC),default)
CC     = gcc
endif
AR    ?= ar
# CasADi gives every generated function the signature f(arg, res, iw, w, mem);
# functions without work arrays or memory leave those parameters unused, which
# -Wextra reports. It is the only warning the generated code triggers.
WNO    = $wno
CFLAGS = $cflags $$(WNO)
LDLIBS = -lm

all: lib$$(NAME).a lib$$(NAME).so example_main

$$(NAME).o: $$(NAME).c $$(NAME).h
\t$$(CC) $$(CFLAGS) -fPIC -c $$< -o $$@

lib$$(NAME).a: $$(NAME).o
\trm -f $$@
\t$$(AR) rcs $$@ $$^

lib$$(NAME).so: $$(NAME).o
\t$$(CC) -shared -o $$@ $$^ $$(LDLIBS)

example_main.o: example_main.c $$(NAME).h
\t$$(CC) $$(CFLAGS) -c $$< -o $$@

example_main: example_main.o lib$$(NAME).a
\t$$(CC) -o $$@ example_main.o lib$$(NAME).a $$(LDLIBS)

run: example_main
\t./example_main

clean:
\trm -f $$(NAME).o example_main.o lib$$(NAME).a lib$$(NAME).so example_main

.PHONY: all run clean
"""
)


def _makefile(name: str, scenario_name: str) -> str:
    from . import __version__

    return _MAKEFILE.substitute(
        version=__version__,
        casadi=ca.__version__,
        scenario=scenario_name,
        name=name,
        wno=" ".join(SUPPRESSED_WARNINGS),
        cflags=" ".join(CFLAGS),
    )


_EXAMPLE_MAIN = Template(
    r"""/* example_main.c -- generated by symheli $version (CasADi $casadi).
 *
 * Flies scenario "$scenario" in pure C as a sampled-data loop with tick
 * DT = $dt s. At tick k (t_k = k DT):
 *   controller_step(x_m = x_k, t_k, xc_k, Gamma_k) -> (U_k, xc_{k+1}, Gamma_{k+1})
 *   plant_step(x_k, U_k, tau_d = 0)                 -> x_{k+1}
 * (U held over the tick; no disturbance, no sensor noise.)
 *
 * Usage: example_main [duration_s [stride]]
 * Prints CSV on stdout: t, x0..x11, U0..U3, one row per `stride` ticks and the
 * last tick, with %.17g (every digit of a double).
 *
 * No dynamic allocation: the work arrays are static, sized by the
 * <fn>_SZ_* macros of the generated header, and checked against <fn>_work().
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "$name.h"

#define NX 12
#define NXC 2
#define NG $L
#define NU 4
#define NTAU 6

#define MAX2(a, b) ((a) > (b) ? (a) : (b))
#define SZ_ARG MAX2(controller_step_SZ_ARG, plant_step_SZ_ARG)
#define SZ_RES MAX2(controller_step_SZ_RES, plant_step_SZ_RES)
#define SZ_IW MAX2(controller_step_SZ_IW, plant_step_SZ_IW)
#define SZ_W MAX2(controller_step_SZ_W, plant_step_SZ_W)

static const double DT = $dt;
static const double DURATION = $duration;
static const double X0[NX] = $x0;
static const double XC0[NXC] = $xc0;
static const double GAMMA0[NG] = $gamma0;

static const casadi_real* arg[SZ_ARG];
static casadi_real* res[SZ_RES];
static casadi_int iw[MAX2(SZ_IW, 1)];
static casadi_real w[MAX2(SZ_W, 1)];

static int work_fits(const char* fn, int (*work)(casadi_int*, casadi_int*, casadi_int*, casadi_int*)) {
  casadi_int n_arg, n_res, n_iw, n_w;
  if (work(&n_arg, &n_res, &n_iw, &n_w)) return 0;
  if (n_arg > SZ_ARG || n_res > SZ_RES || n_iw > MAX2(SZ_IW, 1) || n_w > MAX2(SZ_W, 1)) {
    fprintf(stderr, "example_main: work arrays too small for %s\n", fn);
    return 0;
  }
  return 1;
}

static void print_row(double t, const casadi_real* x, const casadi_real* u) {
  int i;
  printf("%.17g", t);
  for (i = 0; i < NX; ++i) printf(",%.17g", (double)x[i]);
  for (i = 0; i < NU; ++i) printf(",%.17g", (double)u[i]);
  printf("\n");
}

int main(int argc, char** argv) {
  double duration = DURATION;
  long stride = 1, n, k;
  int i, mem_c, mem_p, status = 0;
  casadi_real x[NX], x_next[NX], xc[NXC], xc_next[NXC], G[NG], G_next[NG], U[NU];
  casadi_real tau_d[NTAU] = {0, 0, 0, 0, 0, 0};
  casadi_real t_k;

  if (argc > 1) {
    char* end;
    duration = strtod(argv[1], &end);
    if (*end != '\0' || !(duration > 0)) {
      fprintf(stderr, "example_main: duration must be a positive number of seconds; got '%s'\n", argv[1]);
      return 2;
    }
  }
  if (argc > 2) {
    char* end;
    stride = strtol(argv[2], &end, 10);
    if (*end != '\0' || stride < 1) {
      fprintf(stderr, "example_main: stride must be a positive integer; got '%s'\n", argv[2]);
      return 2;
    }
  }
  n = lround(duration / DT);
  if (!work_fits("controller_step", controller_step_work) || !work_fits("plant_step", plant_step_work)) return 1;

  for (i = 0; i < NX; ++i) x[i] = (casadi_real)X0[i];
  for (i = 0; i < NXC; ++i) xc[i] = (casadi_real)XC0[i];
  for (i = 0; i < NG; ++i) G[i] = (casadi_real)GAMMA0[i];

  controller_step_incref();
  plant_step_incref();
  mem_c = controller_step_checkout();
  mem_p = plant_step_checkout();

  printf("t");
  for (i = 0; i < NX; ++i) printf(",x%d", i);
  for (i = 0; i < NU; ++i) printf(",U%d", i);
  printf("\n");

  for (k = 0;; ++k) {
    double t = DT * (double)k;
    t_k = (casadi_real)t;
    /* controller tick: inputs (x_m, t, xc, Gamma), outputs (U, xc_next, Gamma_next) */
    arg[0] = x;
    arg[1] = &t_k;
    arg[2] = xc;
    arg[3] = G;
    res[0] = U;
    res[1] = xc_next;
    res[2] = G_next;
    if (controller_step(arg, res, iw, w, mem_c)) {
      fprintf(stderr, "example_main: controller_step failed at t=%g\n", t);
      status = 1;
      break;
    }
    if (k % stride == 0 || k == n) print_row(t, x, U);
    if (k == n) break;
    /* plant: RK4 over one tick with U and tau_d held */
    arg[0] = x;
    arg[1] = U;
    arg[2] = tau_d;
    res[0] = x_next;
    if (plant_step(arg, res, iw, w, mem_p)) {
      fprintf(stderr, "example_main: plant_step failed at t=%g\n", t);
      status = 1;
      break;
    }
    memcpy(x, x_next, sizeof x);
    memcpy(xc, xc_next, sizeof xc);
    memcpy(G, G_next, sizeof G);
    for (i = 0; i < NX; ++i) {
      if (!isfinite(x[i])) {
        fprintf(stderr, "example_main: non-finite state at t=%.6g; stopped\n", t + DT);
        status = 1;
        break;
      }
    }
    if (status) break;
  }

  controller_step_release(mem_c);
  plant_step_release(mem_p);
  controller_step_decref();
  plant_step_decref();
  return status;
}
"""
)


def _example_main(lp: SampledDataLoop, name: str, real: str) -> str:
    from . import __version__

    z0 = lp.initial_state()
    return _EXAMPLE_MAIN.substitute(
        version=__version__,
        casadi=ca.__version__,
        scenario=lp.scenario.name,
        name=name,
        L=lp.L,
        dt=f"{lp.scenario.dt:.17g}",
        duration=f"{lp.scenario.duration:.17g}",
        x0=_c_array(z0[0:12]),
        xc0=_c_array(z0[12:14]),
        gamma0=_c_array(z0[14:]),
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
def register_cli(subparsers: Any, name: str = "codegen") -> argparse.ArgumentParser:
    """Add the ``codegen`` subcommand to an ``argparse`` subparsers object.

    ``symheli codegen --out DIR [--scenario FILE|NAME] [--float] [--no-build] [--cc CC]``
    """
    p = subparsers.add_parser(
        name,
        help="generate (and build) the controller's C code",
        description="Write C99 code of the model, critic, tracking laws, closed loop and the "
        "sampled-data controller_step, with a Makefile, example_main.c and manifest.json; "
        "then build the libraries and example_main with strict warnings.",
    )
    p.add_argument("--out", required=True, help="output directory (created if needed)")
    p.add_argument("--scenario", default=None, help="shipped scenario name or TOML file (default: helix)")
    p.add_argument("--float", dest="use_float", action="store_true", help="generate casadi_real = float")
    p.add_argument("--name", default=_DEFAULT_NAME, help=f"base name of the C files (default {_DEFAULT_NAME})")
    p.add_argument("--no-build", action="store_true", help="only write the sources (no compiler needed)")
    p.add_argument("--cc", default=None, help="C compiler for the build (default $CC, else gcc)")
    p.set_defaults(func=_cmd_codegen)
    return p


def _cmd_codegen(args: argparse.Namespace) -> int:
    res = generate(
        args.out,
        args.scenario,
        real="float" if args.use_float else "double",
        name=args.name,
        build=not args.no_build,
        cc=args.cc,
    )
    sc = res.manifest["scenario"]["name"]
    built = f"built lib{res.name}.a, lib{res.name}.so, example_main" if res.built else "not built (make)"
    print(
        f"{sc}: {len(res.function_names)} Functions ({res.real}) written to {res.out_dir}/; {built}; "
        f"fly it: {res.out_dir}/example_main > trajectory.csv"
    )
    return 0
