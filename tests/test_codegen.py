"""C code generation round trip (symheli.codegen, symheli.controller_step).

Every generated Function is compiled with ``-std=c99 -O2 -Wall -Wextra
-Werror`` (and ``-Wdouble-promotion`` for float; ``make`` for double,
``build=True`` for float), loaded back
(``casadi.external`` for double, ctypes for float, which ``casadi.external``
cannot call) and compared with the symbolic Function on random inputs; the C
``example_main`` is compared with the Python sampled-data loop.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import zlib

import casadi as ca
import numpy as np
import pytest

from symheli.cli.codegen import register as register_cli
from symheli.codegen import CFLAGS, GeneratedFunction, codegen_functions, generate
from symheli.compiled import CompilerUnavailableError
from symheli.controller_step import SampledDataLoop, simulate_sampled
from symheli.errors import ParameterError
from symheli.io import OutputError
from symheli.scenario import available_scenarios, load_scenario
from symheli.simulation import simulate

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

SCENARIO = "hover"  # no disturbance, no sensor noise; critic learning with probing
N_SAMPLES = 200
RTOL = {"double": 1e-13, "float": 1e-5}


@pytest.fixture(scope="module")
def loop() -> SampledDataLoop:
    return SampledDataLoop(load_scenario(SCENARIO))


@pytest.fixture(scope="module")
def gen_double(tmp_path_factory, loop):
    """Double code, sources only, then built by its own Makefile (tests make too)."""
    out = tmp_path_factory.mktemp("codegen_double")
    res = generate(out, loop.scenario, build=False, loop=loop)
    proc = subprocess.run(["make", "-j2"], cwd=out, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "warning" not in proc.stderr.lower(), proc.stderr
    return res, proc


@pytest.fixture(scope="module")
def gen_float(tmp_path_factory, loop):
    """Float code, built by generate(build=True)."""
    out = tmp_path_factory.mktemp("codegen_float")
    return generate(out, loop.scenario, real="float", build=True, loop=loop)


# ---------------------------------------------------------------- random inputs
def _plant_states(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack(
        [
            rng.uniform(-10, 10, (n, 3)),  # position [m]
            rng.uniform(-0.6, 0.6, (n, 3)),  # roll, pitch, yaw [rad]
            rng.uniform(-3, 3, (n, 3)),  # body velocity [m/s]
            rng.uniform(-1, 1, (n, 3)),  # body rates [rad/s]
        ]
    )


def _sample(rng: np.random.Generator, name: str, size: int, n: int) -> np.ndarray:
    """Random inputs in the flight envelope, by input name (every input must be known)."""
    if name in ("x", "x_m") and size == 12:
        return _plant_states(rng, n)
    if name == "X":
        return _plant_states(rng, n)[:, :6]
    if name == "V":
        return _plant_states(rng, n)[:, 6:]
    if name == "x" and size == 6:  # the error e of the critic / error system
        return rng.uniform(-1, 1, (n, 6))
    if name == "p":  # (X, V_d)
        return np.column_stack([_plant_states(rng, n)[:, :6], rng.uniform(-2, 2, (n, 6))])
    if name == "Gamma":
        return rng.uniform(-1, 1, (n, size))
    if name in ("t", "t_ref", "t_probe"):
        return rng.uniform(0, 20, (n, 1))
    if name == "q":  # runtime parameters: the scenario's values ±20 %
        return Q0[None, :] * rng.uniform(0.8, 1.2, (n, size))
    if name == "xc":  # thrust ζ around hover (80 N), ζ̇
        return np.column_stack([rng.uniform(60, 100, n), rng.uniform(-5, 5, n)])
    if name == "U":
        return np.column_stack([rng.uniform(60, 100, n), rng.uniform(-2, 2, (n, 3))])
    if name == "tau_d":
        return rng.uniform(-1, 1, (n, 6))
    if name == "s":
        return np.column_stack(
            [_plant_states(rng, n), _sample(rng, "xc", 2, n), rng.uniform(-1, 1, (n, size - 15)), rng.uniform(0, 10, n)]
        )
    if name == "w":
        return np.column_stack([rng.uniform(-1, 1, (n, 6)), rng.uniform(-0.01, 0.01, (n, 12))])
    raise KeyError(f"no sampler for input {name!r} of size {size}")


def _inputs(fun: ca.Function, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [_sample(rng, fun.name_in(i), fun.size1_in(i), N_SAMPLES) for i in range(fun.n_in())]


def _eval_many(fun: ca.Function, ins: list[np.ndarray]) -> list[np.ndarray]:
    """Outputs for every sample, each of shape (N, rows, cols)."""
    if fun.n_in() == 0:
        out = fun.call([])
        return [np.broadcast_to(np.array(o), (N_SAMPLES, *o.shape)) for o in out]
    out = fun.map(N_SAMPLES).call([ca.DM(a.T) for a in ins])
    res = []
    for j, o in enumerate(out):
        r, c = fun.size_out(j)
        res.append(np.array(o).reshape(r, N_SAMPLES, c).transpose(1, 0, 2))
    return res


def _normwise_error(got: np.ndarray, ref: np.ndarray, scale: np.ndarray | None = None) -> float:
    """max over samples of ‖got − ref‖∞ / ‖scale‖∞, scale = |ref| by default (0 when equal)."""
    diff = np.abs(got - ref).reshape(len(ref), -1).max(axis=1)
    scale = np.abs(ref) if scale is None else scale
    sc = scale.reshape(len(ref), -1).max(axis=1)
    return float(np.max(np.where(diff == 0, 0.0, diff / np.maximum(sc, 1e-300))))


def _sensitivity_scale(fun: ca.Function, ins: list[np.ndarray]) -> list[np.ndarray]:
    """|out| + |∂out/∂in|·|in| per sample: the size of the output's rounding sensitivity.

    Rounding the inputs alone to float (relative 6e-8) moves an output by up to
    eps·|J||x|; where the output is a cancelling sum (Γ̂ᵀΦ, Ĥ, Γ̂̇) this exceeds
    eps·|out| by orders of magnitude, so the float check is relative to this scale.
    """
    if fun.n_in() == 0:
        return [np.abs(r) for r in _eval_many(fun, ins)]
    sx = fun.sx_in()
    z = ca.vertcat(*[ca.vec(a) for a in sx])
    outs = fun.call(sx)
    jac = ca.Function("sensitivity", sx, [ca.jacobian(ca.vec(o), z) for o in outs])
    zs = np.column_stack(ins)
    res = []
    for j, J in enumerate(_eval_many(jac, ins)):
        r, c = fun.size_out(j)
        mag = np.einsum("nij,nj->ni", np.abs(J), np.abs(zs)).reshape(N_SAMPLES, c, r).transpose(0, 2, 1)
        res.append(mag)
    return [m + np.abs(o) for m, o in zip(res, _eval_many(fun, ins), strict=True)]


_LOOP = SampledDataLoop(load_scenario(SCENARIO))
NAMES = list(codegen_functions(_LOOP))
Q0 = _LOOP.parameters.defaults


# ----------------------------------------------------------------------- tests
def test_every_required_function_is_generated(loop):
    names = set(NAMES)
    required = {
        "heli_f", "heli_g", "heli_rhs", "heli_error_f",
        "heli_sola_phi", "heli_sola_grad_phi", "heli_sola_H_hat", "heli_sola_u_hat",
        "heli_sola_beta_hat", "heli_sola_sigma", "heli_sola_Gamma_dot",
        "kinematic_controller", "feedforward", "closed_loop_rhs", "controller_step", "controller_tick",
        "plant_step",
    }  # fmt: skip
    assert required <= names


def test_manifest(gen_double, loop):
    res, _ = gen_double
    data = json.loads((res.out_dir / "manifest.json").read_text())
    assert data["casadi_version"] == ca.__version__
    assert data["real"] == "double"
    assert data["scenario"] == loop.scenario.to_dict()
    entries = codegen_functions(loop)
    assert [f["name"] for f in data["functions"]] == list(entries)
    for info in data["functions"]:
        f = entries[info["name"]].fun
        assert [i["name"] for i in info["inputs"]] == f.name_in()
        assert [o["name"] for o in info["outputs"]] == f.name_out()
        assert [tuple(i["shape"]) for i in info["inputs"]] == [f.size_in(k) for k in range(f.n_in())]
        assert [tuple(o["shape"]) for o in info["outputs"]] == [f.size_out(k) for k in range(f.n_out())]
        assert info["n_instructions"] == f.n_instructions()
        assert info["symbol"] == f"{res.name}_{info['name']}"
        # work sizes are those the compiled <symbol>_work reports
        assert info["work"] == GeneratedFunction(res.shared_library, info["symbol"]).work, info["name"]
        for io in info["inputs"] + info["outputs"]:
            assert len(io["layout"]) == io["shape"][0] * io["shape"][1], (info["name"], io["name"])
            assert all(row["unit"] for row in io["layout"])
    assert data["cflags"][: len(CFLAGS)] == list(CFLAGS)
    assert [r["name"] for r in data["parameters"]] == list(loop.parameters.names)
    np.testing.assert_array_equal([r["default"] for r in data["parameters"]], loop.parameters.defaults)
    np.testing.assert_array_equal(
        np.concatenate([data["initial_state"][k] for k in ("x", "xc", "Gamma")]), loop.initial_state()
    )


def test_make_builds_libraries_and_example(gen_double):
    res, proc = gen_double
    for f in (f"lib{res.name}.a", f"lib{res.name}.so", "example_main"):
        assert (res.out_dir / f).is_file(), f
    assert "-Werror" in proc.stdout and "-std=c99" in proc.stdout
    # the generated code allocates nothing
    src = res.source.read_text()
    assert "malloc" not in src and "calloc" not in src


@pytest.mark.parametrize("name", NAMES)
def test_round_trip_double(gen_double, loop, name):
    res, _ = gen_double
    fun = codegen_functions(loop)[name].fun
    ext = res.load(name)
    assert ext.name_in() == fun.name_in()
    assert ext.name_out() == fun.name_out()
    ins = _inputs(fun, seed=zlib.crc32(name.encode()))
    for j, (got, ref) in enumerate(zip(_eval_many(ext, ins), _eval_many(fun, ins), strict=True)):
        err = _normwise_error(got, ref)
        assert err <= RTOL["double"], f"{name}.{fun.name_out(j)}: relative error {err:.3g}"


@pytest.mark.parametrize("name", NAMES)
def test_round_trip_float(gen_float, loop, name):
    fun = codegen_functions(loop)[name].fun
    gf = gen_float.load(name)
    assert isinstance(gf, GeneratedFunction)
    assert gf.name_in == fun.name_in() and gf.name_out == fun.name_out()
    # the reference sees the inputs the float code sees (rounded to float)
    ins = [a.astype(np.float32).astype(float) for a in _inputs(fun, seed=1 + zlib.crc32(name.encode()))]
    refs = _eval_many(fun, ins)
    got = [np.empty_like(r) for r in refs]
    for k in range(N_SAMPLES):
        for j, o in enumerate(gf(*[a[k] for a in ins])):
            got[j][k] = o
    scales = _sensitivity_scale(fun, ins)
    for j, (g, r, sc) in enumerate(zip(got, refs, scales, strict=True)):
        err = _normwise_error(g, r, sc)
        assert err <= RTOL["float"], f"{name}.{fun.name_out(j)}: relative error {err:.3g} (float)"


def test_ctypes_double_matches_external_bitwise(gen_double, loop):
    res, _ = gen_double
    for name in ("controller_step", "heli_sola_grad_phi", "heli_g"):
        fun = codegen_functions(loop)[name].fun
        gf = GeneratedFunction(res.shared_library, res.symbol(name))
        ext = res.load(name)
        ins = [a[0] for a in _inputs(fun, seed=7)]
        for a, b in zip(gf(*ins), ext.call([ca.DM(x) for x in ins]), strict=True):
            np.testing.assert_array_equal(a, np.array(b))


def test_ctypes_refuses_wrong_real(gen_double):
    res, _ = gen_double
    with pytest.raises(ParameterError, match="casadi_real"):
        GeneratedFunction(res.shared_library, res.symbol("heli_f"), real="float")


def _run_example(res, duration: float) -> np.ndarray:
    n = round(duration / res.manifest["dt"])
    proc = subprocess.run([str(res.example), f"{duration:g}", str(n)], capture_output=True, text=True, check=True)
    lines = proc.stdout.strip().splitlines()
    assert lines[0].split(",")[:2] == ["t", "x0"] and len(lines[0].split(",")) == 17
    return np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])


def test_example_main_reproduces_python_sampled_loop(gen_double, loop):
    res, _ = gen_double
    rows = _run_example(res, 10.0)
    assert rows[-1, 0] == pytest.approx(10.0)
    py = simulate_sampled(loop.scenario, 10.0, disturbances=False, loop=loop)
    assert py.success
    np.testing.assert_allclose(rows[0, 1:13], py.x[0], rtol=0, atol=0)
    np.testing.assert_allclose(rows[-1, 1:13], py.x[-1], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rows[-1, 13:17], py.U[-1], rtol=1e-9, atol=1e-9)
    # it did fly: from a 1.6 m offset back onto the hover point
    assert np.linalg.norm(py.x[-1, :3] - [0, 0, -10]) < 0.05


def test_float_example_main_stays_close(gen_float, loop):
    rows = _run_example(gen_float, 10.0)
    py = simulate_sampled(loop.scenario, 10.0, disturbances=False, loop=loop)
    err = np.abs(rows[-1, 1:13] - py.x[-1]).max()
    assert err < 5e-4, err  # measured 1.5e-5 (docs/codegen.md)


def test_sampled_loop_converges_to_continuous_loop_at_first_order(loop):
    """Without the critic (smooth laws), sampled-data − continuous loop = O(dt): halving dt halves the gap.

    (With the critic on, the gap is ~1e-2 and does not shrink cleanly with dt:
    the Σ switch (25) is discontinuous; see docs/codegen.md.)
    """
    import dataclasses

    base = loop.scenario.replace(duration=1.0)
    base = base.replace(critic=dataclasses.replace(base.critic, enabled=False))
    gaps = []
    for dt in (0.002, 0.001):
        sc = base.replace(dt=dt)
        lp = SampledDataLoop(sc)
        cont = simulate(sc, backend="vm", closed_loop=lp.closed_loop)
        samp = simulate_sampled(sc, disturbances=False, backend="vm", loop=lp)
        gaps.append(np.abs(cont.x - samp.x).max())
    assert gaps[1] < 2e-3
    assert 1.8 < gaps[0] / gaps[1] < 2.2, gaps


def test_controller_step_is_rk4_with_measurement_held(loop):
    """U is the closed loop's U; (xc, Γ̂) is RK4 of the closed loop's rates with x held (numpy oracle)."""
    cl = loop.closed_loop
    L, dt = cl.L, loop.scenario.dt
    rng = np.random.default_rng(3)
    x = cl.initial_state()[:12] + rng.uniform(-0.05, 0.05, 12)
    xc = cl.initial_state()[12:14] + np.array([0.5, 2.0])
    G = rng.uniform(-0.5, 0.5, L)
    t = 0.37
    w0 = np.zeros(18)

    def rates(xc_, G_, t_):
        sdot = np.array(cl.functions["closed_loop_rhs"](np.concatenate([x, xc_, G_, [0.0]]), t_, w0)).ravel()
        return sdot[12:14], sdot[14 : 14 + L]

    a1, b1 = rates(xc, G, t)
    a2, b2 = rates(xc + dt / 2 * a1, G + dt / 2 * b1, t + dt / 2)
    a3, b3 = rates(xc + dt / 2 * a2, G + dt / 2 * b2, t + dt / 2)
    a4, b4 = rates(xc + dt * a3, G + dt * b3, t + dt)
    xc_ref = xc + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    G_ref = G + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
    U_ref = np.array(cl.functions["closed_loop_outputs"](np.concatenate([x, xc, G, [0.0]]), t, w0)[4]).ravel()

    U, xc_n, G_n = (np.array(v).ravel() for v in loop.functions["controller_step"](x, t, xc, G))
    np.testing.assert_allclose(U, U_ref, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(xc_n, xc_ref, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(G_n, G_ref, rtol=1e-13, atol=1e-13)
    assert np.abs(G_n - G).max() > 0  # the critic did learn in this tick


def test_unwritable_directory(tmp_path, loop):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(OutputError) as exc:
        generate(blocker / "out", loop.scenario, build=False, loop=loop)
    msg = str(exc.value)
    assert "\n" not in msg and str(blocker / "out") in msg


def test_missing_compiler(tmp_path, loop, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent")
    with pytest.raises(CompilerUnavailableError) as exc:
        generate(tmp_path / "out", loop.scenario, loop=loop)
    msg = str(exc.value)
    assert "\n" not in msg and "/nonexistent" in msg
    assert not (tmp_path / "out").exists()  # refused before writing anything
    with pytest.raises(CompilerUnavailableError, match="/no/such/cc"):
        generate(tmp_path / "out", loop.scenario, cc="/no/such/cc", loop=loop)


def test_bad_arguments_refused(tmp_path, loop):
    with pytest.raises(ParameterError, match="real"):
        generate(tmp_path, loop.scenario, real="half", build=False, loop=loop)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="name"):
        generate(tmp_path, loop.scenario, name="my-lib", build=False, loop=loop)
    with pytest.raises(TypeError):
        generate(tmp_path, loop.scenario, optimise=True)  # type: ignore[call-arg]


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="symheli")
    register_cli(parser.add_subparsers(dest="command"), "codegen")
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_no_build(tmp_path, capsys):
    assert _cli(["codegen", "--out", str(tmp_path / "c"), "--scenario", SCENARIO, "--no-build", "--float"]) == 0
    line = capsys.readouterr().out
    assert line.count("\n") == 1 and "float" in line
    assert "typedef float symheli_heli_casadi_real;" in (tmp_path / "c" / "symheli_heli_casadi.h").read_text()
    assert "typedef float symheli_heli_real;" in (tmp_path / "c" / "symheli_heli.h").read_text()
    assert "make -C" in line and "example_main >" not in line  # nothing built, no path to a binary


def test_controller_tick_is_controller_step_at_the_defaults(loop):
    """controller_tick(x, t, t, xc, Γ̂, q0) = controller_step(x, t, xc, Γ̂); other q = regenerated scenario."""
    import dataclasses

    rng = np.random.default_rng(5)
    z0 = loop.initial_state()
    x, xc, G = z0[:12] + rng.uniform(-0.05, 0.05, 12), z0[12:14], rng.uniform(-0.5, 0.5, loop.L)
    for t in (0.0, 0.41, 13.7):
        a = loop.functions["controller_step"](x, t, xc, G)
        b = loop.controller_tick(x, t, t, xc, G, loop.parameters.defaults)[:3]  # then H_hat, sigma
        for u, w in zip(a, b, strict=True):
            np.testing.assert_allclose(np.array(w), np.array(u), rtol=1e-14, atol=1e-14)
    sc = loop.scenario
    new = sc.replace(gains=dataclasses.replace(sc.gains, kinematic=1.7, position_poles=(1.1, 1.4, 2.2)))
    other = SampledDataLoop(new)
    q = loop.parameters.defaults.copy()
    q[loop.parameters.index("k_v")] = 1.7
    q[[loop.parameters.index(f"pole{i}") for i in (1, 2, 3)]] = (1.1, 1.4, 2.2)
    a = other.functions["controller_step"](x, 0.41, xc, G)
    b = loop.controller_tick(x, 0.41, 0.41, xc, G, q)[:3]
    for u, w in zip(a, b, strict=True):
        np.testing.assert_allclose(np.array(w), np.array(u), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("scenario", [n for n in available_scenarios() if load_scenario(n).robust is None])
def test_runtime_parameters_are_regeneration_for_every_shipped_scenario(scenario):
    # (the [robust] scenarios are refused by the code generator, tests/test_integral_action.py)
    """controller_tick(q) = controller_step of the scenario regenerated with q, every parameter perturbed."""
    lp = SampledDataLoop(load_scenario(scenario))
    rp = lp.parameters
    rng = np.random.default_rng(zlib.crc32(scenario.encode()))
    q = rp.defaults * rng.uniform(0.9, 1.1, rp.size) + np.where(rp.defaults == 0, 0.1, 0.0)
    # the augmented critic's model is built from the gains and reference: those stay compile-time
    q = np.where([n in rp.fixed for n in rp.names], rp.defaults, q)
    assert bool(rp.fixed) == (load_scenario(scenario).critic.formulation == "augmented")
    other = SampledDataLoop(rp.scenario_with(lp.scenario, q))
    np.testing.assert_allclose(other.parameters.defaults, q, rtol=1e-15, atol=0)
    z0 = lp.initial_state()
    for k, t in enumerate((0.0, 0.37, 11.3)):
        x = z0[:12] + rng.uniform(-0.05, 0.05, 12)
        xc, G = z0[12:14] + np.array([1.0, 0.5]), rng.uniform(-0.5, 0.5, lp.L)
        a = other.functions["controller_step"](x, t, xc, G)
        b = lp.controller_tick(x, t, t, xc, G, q)[:3]
        for u, w in zip(a, b, strict=True):
            np.testing.assert_allclose(np.array(w), np.array(u), rtol=1e-11, atol=1e-11, err_msg=f"t={t}")
        if k == 1:  # and the parameters matter
            c = lp.controller_tick(x, t, t, xc, G, rp.defaults)[0]
            assert np.abs(np.array(c) - np.array(b[0])).max() > 1e-6


def test_cli_bad_name_is_one_line(tmp_path, capsys):
    from symheli import cli

    assert cli.main(["codegen", "--out", str(tmp_path / "x"), "--no-build", "--name", "a b*/"]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--name" in err and "a b*/" in err
    assert not (tmp_path / "x").exists()


def test_cli_errors_are_one_line(tmp_path, capsys):
    from symheli import cli

    blocker = tmp_path / "f"
    blocker.write_text("")
    with pytest.raises(OutputError):  # the command itself raises; the dispatcher makes it one line
        _cli(["codegen", "--out", str(blocker / "x"), "--no-build"])
    assert cli.main(["codegen", "--out", str(blocker / "x"), "--no-build"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(blocker / "x") in err


@pytest.mark.slow
def test_round_trip_double_of_the_cubic_hover_critic(tmp_path):
    """The shipped hover_augmented (L = 665, velocity-cubic basis, Taylor projection, sampled critic):
    every generated Function, compiled with the Makefile's flags, equals its symbolic Function.

    Slow: gcc needs minutes and ~1 GB for the tuning law's straight-line code."""
    lp = SampledDataLoop(load_scenario("hover_augmented"))
    res = generate(tmp_path / "cubic", lp.scenario, name="cubic", loop=lp)
    q0 = lp.parameters.defaults

    def sample(rng: np.random.Generator, name: str, size: int) -> np.ndarray:
        if name == "x" and size == 14:  # the error coordinates z of the augmented critic
            return rng.uniform(-0.3, 0.3, (N_SAMPLES, 14))
        if name == "p" and size == 1:  # its parameter: the time
            return rng.uniform(0, 20, (N_SAMPLES, 1))
        if name == "q":
            return q0[None, :] * rng.uniform(0.8, 1.2, (N_SAMPLES, size))
        return _sample(rng, name, size, N_SAMPLES)

    for name, spec in codegen_functions(lp).items():
        fun = spec.fun
        ext = res.load(name)
        rng = np.random.default_rng(zlib.crc32(name.encode()))
        ins = [sample(rng, fun.name_in(i), fun.size1_in(i)) for i in range(fun.n_in())]
        for j, (got, ref) in enumerate(zip(_eval_many(ext, ins), _eval_many(fun, ins), strict=True)):
            err = _normwise_error(got, ref)
            assert err <= RTOL["double"], f"{name}.{fun.name_out(j)}: relative error {err:.3g}"
