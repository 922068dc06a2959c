"""Command-line interface: ``symheli <command> [options]``.

Commands: ``simulate`` (fly a scenario), ``codegen`` (C code of the
controller), ``ocp`` (reference optimal-control problem), ``report`` (the
optimality-gap report, the main job), ``scenarios`` (list shipped scenarios).

Every command validates its arguments first; on bad input it prints one line
(``symheli <command>: error: …``) to stderr and exits with status 2, without a
traceback. Failures while working (file-system errors such as no space or a
read-only disk, memory exhaustion) also print one line and exit with status 1.
Ctrl-C stops any command promptly with status 130; the previous output is left
as it was (see docs/reliability.md). ``SYMHELI_DEBUG=1`` shows tracebacks.

Commands are registered in one place, :data:`_EXTRA_COMMANDS` (name →
``register(subparsers, name)``, which adds a sub-parser with
``set_defaults(func=…)``); :func:`main` runs every command inside the one
error and interrupt handler, so a new command gets both for free.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from . import __version__
from .limits import MAX_SAMPLES

__all__ = ["main"]

_COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _integer_at_least(lo: int, what: str) -> Callable[[str], int]:
    """An argparse type: an integer ≥ ``lo``, refused as "expected <what>, got …"."""

    def parse(text: str) -> int:
        try:
            val = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if val < lo:
            raise argparse.ArgumentTypeError(f"expected {what}, got {val}")
        return val

    return parse


def _integer_in(lo: int, hi: int, what: str) -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi], refused as "expected <what>, got …"."""
    base = _integer_at_least(lo, what)

    def parse(text: str) -> int:
        val = base(text)
        if val > hi:
            raise argparse.ArgumentTypeError(f"expected {what}, got {val} (the documented limit is {hi})")
        return val

    return parse


_positive_int = _integer_at_least(1, "a positive integer")
_nonneg_int = _integer_at_least(0, "a non-negative integer")


def _nonneg_float(text: str) -> float:
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not val >= 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text}")
    return val


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from .scenario import available_scenarios

    for name in available_scenarios():
        print(name)
    return 0


def _out_dir(args: argparse.Namespace, default: Path) -> Path:
    """``--out`` if given (never empty: refused by :func:`main`), else ``default``."""
    return Path(args.out) if args.out is not None else default


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .io import check_output_target, output_directory
    from .limits import check_memory
    from .plotting import save_simulation_figures
    from .scenario import load_scenario
    from .simulation import simulate

    sc = load_scenario(args.scenario)
    out = _out_dir(args, Path("runs") / sc.name)
    check_memory(sc, ocp=False)
    check_output_target(out, what="--out", command="simulate")
    res = simulate(sc, critic=False if args.no_critic else None)
    with output_directory(out, what="--out", command="simulate") as tmp:
        res.save(tmp / f"simulation.{args.format}")
        if not args.no_plots:
            save_simulation_figures(res, tmp)
    pe = res.position_error
    print(
        f"{sc.name}: {res.status} ({res.message}); {len(res.t) - 1} steps in {res.wall_time:.3g} s; "
        f"final position error {pe[-1]:.3g} m, heading error {res.heading_error[-1]:.3g} rad, "
        f"cost {res.cost[-1]:.6g}; wrote {out}/"
    )
    return 0 if res.success else 1


def _progress(k: int, total: int, message: str) -> None:
    from .interrupt import check_interrupt

    check_interrupt()  # stop at the next sample if CasADi swallowed a Ctrl-C
    width = 30
    filled = round(width * k / total)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {k}/{total} {message:<40}")
    if k == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _cmd_report(args: argparse.Namespace) -> int:
    import time

    from .io import check_output_target
    from .limits import check_memory
    from .report import write_report
    from .scenario import load_scenario

    sc = load_scenario(args.scenario)
    default_dir = "default" if args.scenario is None else sc.name
    out = _out_dir(args, Path("reports") / default_dir)
    check_memory(sc, samples=args.samples)
    check_output_target(out, what="--out", command="report")
    t0 = time.perf_counter()
    if not args.quiet:
        sys.stderr.write(f"{sc.name}: flying the scenario, then {args.samples or sc.report.samples} reference solves\n")
        sys.stderr.flush()
    path = write_report(
        sc, out, samples=args.samples, seed=args.seed, progress=None if args.quiet else _progress
    )
    print(f"{sc.name}: report written to {path}/report.md in {time.perf_counter() - t0:.1f} s")
    return 0


def _cmd_ocp(args: argparse.Namespace) -> int:

    import numpy as np

    from reference_ocp.helicopter import HelicopterOCP

    from .io import check_output_target, dumps_json, output_directory, write_json
    from .limits import check_memory
    from .plotting import plt, save_figure
    from .scenario import load_scenario
    from .simulation import simulate

    sc = load_scenario(args.scenario)
    if args.time > sc.duration:
        raise UsageError(
            f"--time must be within the scenario's duration [0, {sc.duration:g}] s; got {args.time:g}"
        )
    out = _out_dir(args, Path("runs") / f"{sc.name}_ocp")
    check_memory(sc, samples=1)
    check_output_target(out, what="--out", command="ocp")
    if args.time > 0:
        steps = max(1, round(args.time / sc.dt))
        sim = simulate(sc.replace(duration=steps * sc.dt))
        if len(sim.t) - 1 < steps:  # the flight stopped early: there is no state at --time
            raise UsageError(
                f"--time {args.time:g} s is past the end of the flight, which stopped at t = {sim.t[-1]:g} s "
                f"({sim.status}: {sim.message}); choose --time <= {sim.t[-1]:g}"
            )
        xa0 = np.concatenate([sim.x[-1], sim.xc[-1]])
        t0 = float(sim.t[-1])
    ocp = HelicopterOCP(sc)
    if args.time <= 0:
        xa0, t0 = ocp.closed_loop.initial_state()[:14], 0.0
    res = ocp.solve(xa0, t0, estimate_error=True)
    tt = np.linspace(t0, t0 + ocp.horizon, 1001)
    with output_directory(out, what="--out", command="ocp") as tmp:
        data = {
            "scenario": sc.to_dict(),
            "t0": t0,
            "xa0": xa0,
            "success": bool(res.success),
            "status": str(res.status),
            "message": str(res.message),
            "iterations": int(res.iterations),
            "value": float(res.value) if res.success else None,
            "u0": np.asarray(res.u0),
            "e0": res.e0,
            "horizon_error": res.horizon_error.as_dict() if res.horizon_error else None,
            "mesh_error": res.mesh_error.as_dict() if res.mesh_error else None,
            "tolerance_met": res.get("tolerance_met"),
            "tolerance": res.get("tolerance"),
            "solve_time": float(res.solve_time),
            "build_time": float(res.build_time),
        }
        write_json(tmp / "ocp.json", data)
        if res.success:
            e = ocp.tracking_error(res, tt)
            u = np.atleast_2d(res.control(tt)).T
            xa = np.atleast_2d(res.state(tt)).T
            np.savez_compressed(tmp / "trajectory.npz", t=tt, xa=xa, u_e=u, e=e, meta=dumps_json({"t0": t0}))
            fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
            axes[0].plot(tt, e)
            axes[0].set_ylabel("e = V − V_d")
            axes[0].legend(["e_vx", "e_vy", "e_vz", "e_wx", "e_wy", "e_wz"], fontsize=7)
            axes[1].plot(tt, u)
            axes[1].set_ylabel("u_e*(t)")
            axes[1].legend(["thrust", "w1", "w2", "w3"], fontsize=7)
            axes[1].set_xlabel("t [s]")
            for ax in axes:
                ax.grid(True, alpha=0.3)
            save_figure(fig, tmp / "ocp.png")
    err = data["horizon_error"], data["mesh_error"]

    def _est(e: dict | None) -> str:
        return f"{e['value']:.2g}" if e and e.get("value") is not None and np.isfinite(e["value"]) else "not available"

    if res.success:
        print(
            f"{sc.name} OCP from t={t0:g} s: {res.status}, W* = {res.value:.10g}, u_e*(t0) = "
            f"{np.array2string(np.asarray(res.u0), precision=6)}, {res.iterations} iterations; "
            f"error estimates: horizon {_est(err[0])}, mesh {_est(err[1])}; wrote {out}/"
        )
    else:
        print(f"{sc.name} OCP from t={t0:g} s: failed, {res.status} ({res.message}); wrote {out}/")
    return 0 if res.success else 1


class UsageError(ValueError):
    """A bad command-line value."""


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="symheli",
        description="Symbolic SOLA adaptive-critic tracking control of a helicopter UAV "
        "(simulation, C code generation, reference OCPs, optimality-gap reports).",
    )
    p.add_argument("--version", action="version", version=f"symheli {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    s = sub.add_parser("scenarios", help="list the shipped scenarios")
    s.set_defaults(func=_cmd_scenarios)

    s = sub.add_parser("simulate", help="fly a scenario's closed loop and write data and plots")
    s.add_argument("--scenario", default=None, help="shipped scenario name or TOML file (default: helix)")
    s.add_argument("--out", default=None, help="output directory (default: runs/<scenario>)")
    s.add_argument("--format", choices=("npz", "json"), default="npz", help="data file format")
    s.add_argument("--no-plots", action="store_true", help="skip the figures")
    s.add_argument("--no-critic", action="store_true", help="feedforward only (û_e ≡ 0)")
    s.set_defaults(func=_cmd_simulate)

    s = sub.add_parser("report", help="the optimality-gap report (main job)")
    s.add_argument("--scenario", default=None, help="shipped scenario name or TOML file (default: helix)")
    s.add_argument(
        "--out", default=None, help="output directory (default: reports/default, git-ignored, or reports/<scenario>)"
    )
    s.add_argument(
        "--samples",
        type=_integer_in(1, MAX_SAMPLES, f"an integer in [1, {MAX_SAMPLES}]"),
        default=None,
        help=f"number K of sample times (1 … {MAX_SAMPLES})",
    )
    s.add_argument("--seed", type=_nonneg_int, default=None, help="seed of noise and disturbances")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_report)

    s = sub.add_parser("ocp", help="solve the helicopter reference OCP (11) from a scenario state")
    s.add_argument("--scenario", default=None, help="shipped scenario name or TOML file (default: helix)")
    s.add_argument("--time", type=_nonneg_float, default=0.0, help="solve from the state at this time [s]")
    s.add_argument("--out", default=None, help="output directory (default: runs/<scenario>_ocp)")
    s.set_defaults(func=_cmd_ocp)

    for name, register in _EXTRA_COMMANDS.items():
        register(sub, name)
    return p


def _register_codegen(sub: argparse._SubParsersAction, name: str) -> None:
    from .codegen import register_cli

    register_cli(sub, name)


def _register_sweep(sub: argparse._SubParsersAction, name: str) -> None:
    from .sweep_cli import register_cli

    register_cli(sub, name)


_EXTRA_COMMANDS: dict[str, Callable] = {"codegen": _register_codegen, "sweep": _register_sweep}


def _usage_errors() -> tuple[type[BaseException], ...]:
    """Bad input: one line, exit 2."""
    from .compiled import CacheError, CompilerUnavailableError
    from .errors import IllPosedProblemError, ParameterError, ScenarioError, ShapeError, SingularAttitudeError
    from .io import OutputError
    from .limits import MemoryLimitError

    return (
        ScenarioError,
        ParameterError,
        ShapeError,
        SingularAttitudeError,
        IllPosedProblemError,
        OutputError,
        CompilerUnavailableError,
        CacheError,
        MemoryLimitError,
        UsageError,
    )


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _os_error_line(exc: OSError) -> str:
    """One line for a file-system error, naming the file and the reason (ENOSPC, EROFS, …)."""
    reason = exc.strerror or _first_line(exc)
    name = exc.filename if exc.filename is not None else None
    if name is not None:
        extra = f" -> {exc.filename2!r}" if exc.filename2 is not None else ""
        return f"{reason}: {str(name)!r}{extra}"
    return reason


def _run(args: argparse.Namespace) -> int:
    """Run one command inside the one error and interrupt handler; return the exit status."""
    import os
    import warnings

    from .interrupt import check_interrupt, handling_interrupts, interrupt_requested

    def fail(message: str, code: int) -> int:
        sys.stderr.write(f"symheli {args.command}: error: {' '.join(message.split())}\n")
        return code

    def one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
        sys.stderr.write(f"symheli {args.command}: warning: {' '.join(str(message).split())}\n")

    def interrupted() -> int:
        message = getattr(args, "interrupt_message", None) or "interrupted; previous output left unchanged"
        sys.stderr.write(f"\nsymheli {args.command}: {message}\n")
        return 130

    with handling_interrupts(), warnings.catch_warnings():
        warnings.showwarning = one_line_warning
        try:
            rc = int(args.func(args))
            check_interrupt()  # an interrupt CasADi swallowed at the very end
            return rc
        except KeyboardInterrupt:
            return interrupted()
        except BaseException as exc:
            if interrupt_requested():  # e.g. CasADi turned the Ctrl-C into a RuntimeError: still an interrupt
                return interrupted()
            if isinstance(exc, _usage_errors()):
                return fail(_first_line(exc), 2)
            if isinstance(exc, (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)):
                return fail(_os_error_line(exc), 2)
            if isinstance(exc, OSError):  # ENOSPC, EROFS, ENAMETOOLONG, EBUSY, … while working
                return fail(_os_error_line(exc), 1)
            if isinstance(exc, MemoryError):
                return fail("out of memory; reduce the problem size (see docs/reliability.md for the limits)", 1)
            if isinstance(exc, RecursionError):
                return fail("an expression is nested too deeply", 2)
            if not isinstance(exc, Exception) or os.environ.get("SYMHELI_DEBUG"):
                raise  # SystemExit, GeneratorExit; or tracebacks asked for
            return fail(f"{type(exc).__name__}: {_first_line(exc)} (set SYMHELI_DEBUG=1 for the traceback)", 1)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``symheli`` console script."""
    try:
        parser = _parser()
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    except KeyboardInterrupt:  # Ctrl-C while starting up
        return 130
    if args.command is None:
        parser.print_help()
        return 0
    if getattr(args, "out", None) == "":
        sys.stderr.write(f"symheli {args.command}: error: --out must not be empty; got ''\n")
        return 2
    return _run(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
