"""Tests of ``simulate``: the critic-on loop, UUB under disturbances, failures, backends, save/load.

Bounds used here (measured on the shipped ``helix`` scenario at dt = 4 ms,
seeds 0–5; see docs/controller.md, "Measured tracking"):

* critic on, no disturbance/noise: ‖δ1‖ < 2e-4 m over the last 10 s of 60 s;
* critic on, shipped disturbances (‖τ_d1‖ ≤ 0.5 N, ‖τ_d2‖ ≤ 0.02 N·m) and
  sensor noise, seed 0: sup ‖δ1‖ over the last half (15–30 s) < 3 cm
  (measured 1.97 cm; seeds 1–5: 0.49–0.69 cm), heading error < 2.5e-3 rad
  (measured ≤ 1.23e-3 rad).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from symheli.closed_loop import OUTPUT_NAMES
from symheli.scenario import DisturbanceSettings, load_scenario
from symheli.simulation import SimulationResult, simulate

UUB_POSITION = 0.03  # m, sup of the true position error over the last half, helix seed 0
UUB_HEADING = 2.5e-3  # rad


def _quiet(name: str = "helix", **changes):
    return load_scenario(name).replace(disturbance=DisturbanceSettings(), **changes)


def _lengths_consistent(res: SimulationResult) -> None:
    N = len(res.t)
    for k, a in res.arrays().items():
        assert len(a) == N, k
    assert res.weights.shape[1] == 42


# ------------------------------------------------------------------ critic on
def test_critic_on_tracking_converges_and_weights_stay_bounded() -> None:
    res = simulate(_quiet(duration=60.0, dt=0.004))
    assert res.success, res.message
    _lengths_consistent(res)
    pe = res.position_error
    i30 = np.searchsorted(res.t, 30.0)
    assert pe[res.t >= 50.0].max() < 2e-4
    assert pe[-1] < pe[i30] / 5  # still decreasing: the probing has decayed (τ = 10 s)
    assert res.heading_error[res.t >= 50.0].max() < 1e-4
    assert np.isfinite(res.weights).all() and np.abs(res.weights).max() < 1.0
    assert np.abs(res.u_e).max() > 0.1  # the critic and its probing did act
    # the cost (11) accumulates and levels off
    assert np.all(np.diff(res.cost) >= 0)
    assert res.cost[-1] - res.cost[i30] < 0.05 * res.cost[-1]


def test_critic_on_with_disturbance_and_noise_is_uub() -> None:
    sc = load_scenario("helix").replace(dt=0.004)
    assert sc.disturbance.force_bound > 0 and sc.disturbance.noise_position > 0
    res = simulate(sc)
    assert res.success, res.message
    T = sc.duration
    pe, he = res.position_error, res.heading_error
    for lo, hi in ((T / 2, 3 * T / 4), (3 * T / 4, T)):  # bounded on both quarters: not growing
        win = (res.t >= lo) & (res.t <= hi)
        assert pe[win].max() < UUB_POSITION
        assert he[win].max() < UUB_HEADING
    assert pe[res.t >= T / 2].max() > 1e-3  # the disturbance does show: bounded, not zero
    assert np.abs(res.weights).max() < 1.0
    # the controller measured x + ξ: delta1 differs from the true error by at most the noise bound
    meas = np.linalg.norm(res.delta1 - (res.rho_d - res.x[:, 0:3]), axis=1)
    assert meas.max() <= math.sqrt(3) * sc.disturbance.noise_position + 1e-12
    assert meas.max() > 0


def test_disturbed_runs_are_seeded() -> None:
    sc = load_scenario("small")
    a, b = simulate(sc), simulate(sc)
    for k in ("x", "weights", "cost", "e"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    c = simulate(sc.replace(seed=1))
    assert not np.array_equal(a.x, c.x)


# ------------------------------------------------------------------ failures
def test_singularity_stops_the_run_and_keeps_the_prefix() -> None:
    off = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 100.0, 0.0)  # violent initial rates
    sc = _quiet(duration=5.0, dt=0.004, initial_offset=off)
    res = simulate(sc)
    assert not res.success
    assert res.status == "singular"
    assert "theta" in res.message and "t=" in res.message
    _lengths_consistent(res)
    assert 1 <= len(res.t) < sc.n_steps + 1
    assert np.isfinite(res.x).all()
    limit = math.pi / 2 - sc.singularity_margin
    assert np.abs(res.x[:, 4]).max() < limit  # the kept prefix is before the violation
    np.testing.assert_allclose(res.t, sc.dt * np.arange(len(res.t)))


def test_nonfinite_state_stops_the_run() -> None:
    off = (0.0,) * 9 + (1e200, 0.0, 0.0)  # ω×𝒥ω overflows in the first step
    res = simulate(_quiet(duration=2.0, dt=0.004, initial_offset=off))
    assert not res.success and res.status == "nonfinite"
    assert "non-finite state at t=0.004" in res.message
    assert len(res.t) == 1 and np.isfinite(res.x).all()  # only x(0) was computed
    _lengths_consistent(res)


def test_prefix_of_a_failed_run_equals_the_same_steps_of_a_shorter_run() -> None:
    """A 1 km offset diverges at t ≈ 1.4 s; what is kept across several chunks is the true trajectory."""
    off = (1000.0, 1000.0, 1000.0) + (0.0,) * 9
    sc = _quiet(duration=5.0, dt=0.004, initial_offset=off)
    failed = simulate(sc, chunk=100)
    assert not failed.success and len(failed.t) > 300
    ok = simulate(sc.replace(duration=1.0), chunk=100)
    assert ok.success
    n = len(ok.t)
    np.testing.assert_array_equal(failed.x[:n], ok.x)
    np.testing.assert_array_equal(failed.weights[:n], ok.weights)


# ------------------------------------------------------------------ backends, chunks
def test_vm_and_compiled_backends_agree() -> None:
    sc = load_scenario("small").replace(duration=1.0)
    a = simulate(sc, backend="compiled")
    b = simulate(sc, backend="vm")
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-10, atol=1e-14)


def test_chunking_does_not_change_the_result() -> None:
    sc = load_scenario("small").replace(duration=1.0)
    a, b = simulate(sc), simulate(sc, chunk=137)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-13, atol=1e-13)


def test_simulate_accepts_a_name_and_overrides_the_critic() -> None:
    res = simulate("small", critic=False)
    assert res.scenario.name == "small" and not res.scenario.critic.enabled
    np.testing.assert_array_equal(res.u_e, 0.0)
    np.testing.assert_array_equal(res.weights, 0.0)


# ------------------------------------------------------------------ save / load
@pytest.fixture(scope="module")
def small_result() -> SimulationResult:
    return simulate(load_scenario("small").replace(duration=0.5))


@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_save_load_round_trip(small_result: SimulationResult, tmp_path, suffix: str) -> None:
    path = small_result.save(tmp_path / f"run{suffix}")
    assert path.exists() and path.stat().st_size > 0
    assert [p.name for p in tmp_path.iterdir()] == [f"run{suffix}"]  # no temporary left behind
    back = SimulationResult.load(path)
    assert back.scenario == small_result.scenario
    assert (back.success, back.status, back.message) == (
        small_result.success,
        small_result.status,
        small_result.message,
    )
    for k, a in small_result.arrays().items():
        np.testing.assert_array_equal(np.asarray(getattr(back, k)).reshape(a.shape), a, err_msg=k)
    assert set(OUTPUT_NAMES) <= set(back.arrays())


def test_failed_result_round_trips(tmp_path) -> None:
    off = (0.0,) * 9 + (100.0, 100.0, 0.0)
    res = simulate(_quiet(duration=1.0, dt=0.004, initial_offset=off))
    back = SimulationResult.load(res.save(tmp_path / "failed.npz"))
    assert not back.success and back.status == "singular" and back.message == res.message
    np.testing.assert_array_equal(back.x, res.x)


def test_save_refuses_unknown_suffix(small_result: SimulationResult, tmp_path) -> None:
    with pytest.raises(ValueError, match=r"\.npz or \.json"):
        small_result.save(tmp_path / "run.csv")


@pytest.mark.parametrize("N", [5, 16, 18, 21, 23])
def test_map_over_trajectory_equals_the_pointwise_evaluation(N: int) -> None:
    """Whole chunks, a power-of-two tail map and a short trajectory all give the pointwise values."""
    import casadi as ca

    from symheli.integrators import map_over_trajectory

    x = ca.SX.sym("x", 3)
    t = ca.SX.sym("t")
    f = ca.Function("f_map_test", [x, t], [ca.sin(x) * t, ca.sumsqr(x) + t])
    X = np.random.default_rng(N).normal(size=(N, 3))
    T = np.linspace(0, 1, N)
    a, b = map_over_trajectory(f, [X, T], chunk=8, backend="vm")
    for i in range(N):
        r = f(X[i], T[i])
        np.testing.assert_array_equal(a[i], np.array(r[0]).ravel())
        assert b[i] == float(r[1])
