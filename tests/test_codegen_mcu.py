"""The float helix controller bare-metal on an emulated Cortex-M4F (QEMU mps2-an386), with injected faults.

Truth: the double Python sampled-data loop (:func:`symheli.controller_step.simulate_sampled`) flown
without disturbances; its plant states are the recording the firmware flies (float32-rounded) and its
commands the reference. A rejected tick must be indistinguishable from the documented hold, the same
flight with a NaN in that tick (the weights 1000 ticks later equal), and the hold must matter (those
weights differ from the clean flight's). Skips only without arm-none-eabi-gcc/newlib or qemu-system-arm
(``.ci/run`` installs them best effort).
"""

from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest

from benchmarks.mcu import build_image, missing_tools, run
from benchmarks.mcu_flight import Fault, parse_flight, write_program
from symheli.codegen import generate, measurement_bounds
from symheli.controller_step import SampledDataLoop, simulate_sampled
from symheli.scenario import load_scenario

pytestmark = pytest.mark.skipif(missing_tools() is not None, reason=str(missing_tools()))

SECONDS = 10.0
K0 = 5000  # the faulty tick (t = 5 s); weights compared 1000 ticks later
DOUBLE_LIBM = {"sin", "cos", "tan", "atan2", "exp", "tanh", "sqrt", "pow", "fabs", "log", "sincos", "floor"}


@pytest.fixture(scope="module")
def loop():
    return SampledDataLoop(load_scenario("helix"))


@pytest.fixture(scope="module")
def helf(tmp_path_factory, loop):
    return generate(tmp_path_factory.mktemp("helf"), loop.scenario, name="helf", real="float", build=False, loop=loop)


@pytest.fixture(scope="module")
def recording(loop):
    return simulate_sampled(loop.scenario, SECONDS, disturbances=False, loop=loop)


def _outliers(magnitudes, x_k0, dt):
    """Every channel at magnitude × its plausible range (sign alternating), and a jump of 10 dx_max."""
    lo, hi, dx = measurement_bounds(dt)
    out = []
    for i in range(12):
        for j, m in enumerate(magnitudes):
            out.append(Fault("value", i, (-1) ** (i + j) * m * max(abs(lo[i]), abs(hi[i]))))
    rate = [Fault("value", i, float(x_k0[i] + 10 * dx[i])) for i in range(12)]
    return out, rate


def _fly(tmp, helf, recording, loop, magnitudes):
    x_k0 = recording.x[K0]
    outliers, rate = _outliers(magnitudes, x_k0, loop.scenario.dt)
    rp = loop.parameters
    faults = [
        Fault("none"),
        Fault("value", 0, math.nan),  # the documented hold: the reference
        *(Fault("value", i, v, n_after=0) for i in range(12) for v in (math.nan, math.inf, -math.inf)),
        *outliers,
        *rate,
        Fault("null_state", n_after=0),
        Fault("null_x", n_after=0),
        Fault("null_params", n_after=0),
        Fault("null_u", n_after=0),
        *(Fault("param", rp.index(n), v, n_after=0) for n, v in
          (("pole1", -1.0), ("k_z", -8.0), ("k_v", 0.0), ("radius", 1e30), ("period", math.nan))),
        Fault("tick_back", n_after=0),
        Fault("uninit", n_after=0),
    ]  # fmt: skip
    main = write_program(helf, tmp, recording.x, faults, k0=K0)
    elf = build_image(helf, main, tmp)
    return elf, parse_flight(run(elf, timeout=900), faults)


@pytest.fixture(scope="module")
def flight(tmp_path_factory, helf, recording, loop):
    return _fly(tmp_path_factory.mktemp("fw"), helf, recording, loop, magnitudes=(10.0, 1e6))


def _rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_recorded_flight_matches_the_double_python_run(flight, recording):
    _, out = flight
    assert np.all(out.status == 0)
    U = recording.U[: len(out.U)]
    rel = np.linalg.norm(out.U - U, axis=1) / np.linalg.norm(U, axis=1)
    # measured 4.2e-5 (the float controller on float32-rounded states against the double controller)
    print(f"max |dU|/|U| = {rel.max():.3g}; step {out.step_instructions:.0f} instructions, core "
          f"{out.core_instructions:.0f}, stack {out.stack_bytes} B")
    assert rel.max() < 5e-4, rel.max()


def test_single_tick_outlier_is_the_documented_hold(flight, loop):
    """Every channel at 10x and 1e6x its plausible range, and a jump of 10 dx_max: non-OK, and the weights
    1000 ticks later equal those of the same flight with a NaN in that tick."""
    _, out = flight
    none, nan_ref = out.faults[0], out.faults[1]
    assert none.status == 0 and nan_ref.status == 1 and nan_ref.not_ok_after == 0
    # the hold matters: one held update moves the weights measurably (else equality proves nothing)
    print(f"held tick vs clean flight, weights 1000 ticks later: {_rel(nan_ref.weights, none.weights):.3g} relative")
    assert _rel(nan_ref.weights, none.weights) > 1e-5
    checked = 0
    for r in out.faults:
        if r.fault.kind != "value" or r.fault.n_after == 0 or r is nan_ref:
            continue
        assert r.status != 0, r.fault
        assert r.controller_unchanged and r.rejected_index == r.fault.index, r
        assert r.not_ok_after == 0, r.fault
        assert _rel(r.weights, nan_ref.weights) <= 1e-6, r.fault
        checked += 1
    assert checked == 12 * 2 + 12
    # the magnitudes are refused as implausible (ERR_RANGE), the jumps inside the range by the rate check
    statuses = [r.status for r in out.faults if r.fault.kind == "value" and r.fault.n_after and r is not nan_ref]
    assert statuses[:24] == [5] * 24 and statuses[24:] == [6] * 12


def test_non_finite_measurements(flight):
    _, out = flight
    for r in out.faults:
        if r.fault.kind == "value" and r.fault.n_after == 0:
            assert r.status == 1 and r.controller_unchanged and r.rejected_index == r.fault.index, r


def test_argument_faults_change_nothing(flight):
    """NULL (each argument), bad parameters, a backwards tick, an uninitialised state: the status, and the
    whole state (clocks included) unchanged."""
    _, out = flight
    expect = {"null_state": 8, "null_x": 8, "null_params": 8, "null_u": 8, "param": 7, "tick_back": 10, "uninit": 9}
    seen = set()
    for r in out.faults:
        if r.fault.kind in expect:
            assert r.status == expect[r.fault.kind] and r.state_unchanged, r
            if r.fault.kind == "param":
                assert r.rejected_index == r.fault.index, r
            seen.add(r.fault.kind)
    assert seen == set(expect)


def test_image_has_no_double_code_and_step_fits_the_budget(flight):
    elf, out = flight
    nm = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    names = {ln.split()[-1] for ln in nm.splitlines()}
    assert "helf_step" in names and "sinf" in names and "memcpy" in names
    assert not [n for n in names if n.startswith("__aeabi_d")], "soft-double helpers linked"
    assert not (names & DOUBLE_LIBM), names & DOUBLE_LIBM
    # instruction counts are exact under -icount (not a timing); the budget for the helix step
    assert out.step_instructions <= 15000, out.step_instructions
    assert out.core_instructions < out.step_instructions
    assert 0 < out.stack_bytes < 4096


@pytest.mark.slow
def test_single_tick_outliers_every_magnitude(tmp_path, helf, recording, loop):
    """The full grid: every channel, 10x, 100x, ..., 1e6x the plausible range, both signs."""
    mags = tuple(10.0**k for k in range(1, 7))
    _, out = _fly(tmp_path, helf, recording, loop, magnitudes=mags + tuple(-m for m in mags))
    nan_ref = out.faults[1]
    n = 0
    for r in out.faults:
        if r.fault.kind == "value" and r.fault.n_after and r is not nan_ref:
            assert r.status != 0 and r.controller_unchanged and r.not_ok_after == 0, r.fault
            assert _rel(r.weights, nan_ref.weights) <= 1e-6, r.fault
            n += 1
    assert n == 12 * 12 + 12
