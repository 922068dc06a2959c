"""The sampled critic (critic.weight_update = "sampled", update_period N).

Oracle: a numpy RK4 of ``closed_loop_rhs`` written here, plus the Euler increment N·h·Γ̂̇ of
``critic_update`` on the due steps — the simulation's step, the stored trajectory and the
firmware controller tick must all be that.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from symheli.closed_loop import ClosedLoop
from symheli.controller_step import controller_step_function
from symheli.scenario import load_scenario
from symheli.simulation import simulate

PERIOD = 3


@pytest.fixture(scope="module")
def sampled() -> ClosedLoop:
    sc = load_scenario("hover")
    sc = sc.replace(duration=0.2, critic=dataclasses.replace(sc.critic, weight_update="sampled", update_period=PERIOD))
    return ClosedLoop(sc)


def _rk4_held(cl: ClosedLoop, s: np.ndarray, t: float, w: np.ndarray, h: float) -> np.ndarray:
    f = cl.functions["closed_loop_rhs"]

    def rhs(x: np.ndarray, tt: float) -> np.ndarray:
        return np.array(f(x, tt, w)).ravel()

    k1 = rhs(s, t)
    k2 = rhs(s + h / 2 * k1, t + h / 2)
    k3 = rhs(s + h / 2 * k2, t + h / 2)
    k4 = rhs(s + h * k3, t + h)
    return s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_weights_are_held_in_the_stages_and_stepped_by_euler_on_due_steps(sampled: ClosedLoop) -> None:
    cl = sampled
    L, h = cl.L, cl.scenario.dt
    rng = np.random.default_rng(0)
    s = cl.initial_state()
    s[14 : 14 + L] = 0.01 * rng.normal(size=L)
    w = cl.held_inputs(1)[0]
    sdot = np.array(cl.functions["closed_loop_rhs"](s, 0.0, w)).ravel()
    assert np.all(sdot[14 : 14 + L] == 0)  # Γ̂ held over the RK4 stages
    step = cl.simulator(backend="vm").step
    Gdot = np.array(cl.functions["critic_update"](s, 0.0, w)).ravel()
    assert np.abs(Gdot).max() > 0
    for k in range(2 * PERIOD):
        t = k * h
        got = np.array(step(s, t, w)).ravel()
        want = _rk4_held(cl, s, t, w, h)
        if k % PERIOD == 0:
            want[14 : 14 + L] += PERIOD * h * np.array(cl.functions["critic_update"](s, t, w)).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)


def test_simulated_weights_change_only_every_period(sampled: ClosedLoop) -> None:
    res = simulate(sampled.scenario)
    assert res.success
    dW = np.abs(np.diff(res.weights, axis=0)).max(axis=1)
    k = np.arange(dW.size)
    assert np.all(dW[k % PERIOD != 0] == 0)
    assert np.all(dW[k % PERIOD == 0] > 0)


def test_firmware_tick_updates_the_weights_as_the_simulation(sampled: ClosedLoop) -> None:
    """controller_step of a sampled critic: Γ̂_next = Γ̂ + N·h·Γ̂̇ on due ticks, Γ̂ otherwise (noise-free)."""
    cl = sampled
    L, h = cl.L, cl.scenario.dt
    ctrl = controller_step_function(cl, h)
    s = cl.initial_state()
    s[14 : 14 + L] = 0.02 * np.random.default_rng(1).normal(size=L)
    w = np.zeros(18)
    for k in range(PERIOD + 1):
        t = k * h
        _, _, G_next = ctrl(s[0:12], t, s[12:14], s[14 : 14 + L])
        want = s[14 : 14 + L].copy()
        if k % PERIOD == 0:
            want += PERIOD * h * np.array(cl.functions["critic_update"](s, t, w)).ravel()
        np.testing.assert_allclose(np.array(G_next).ravel(), want, rtol=1e-12, atol=1e-15)
