"""Report samples of the helicopter problem: consecutive warm samples with the error estimates.

Truths: a fresh adaptive solve of the same state (``warm_start=False``: the scenario's mesh,
the feedforward guess) — a second method the carried mesh must agree with to within the two
estimates —, and the controller's own (numeric) reference state for the tail guess.
"""

from __future__ import annotations

import numpy as np
import pytest

from reference_ocp import CollocationOptions
from reference_ocp.adaptive import LQR_TAIL_SAFETY, LQR_TAIL_STATUS, ToleranceOptions, starting_problem
from reference_ocp.helicopter import LQR_TAIL_RADIUS, TAIL_GUESS_RADIUS, HelicopterOCP
from symheli.scenario import load_scenario

OPTS = CollocationOptions(degree=3, intervals=40, horizon=8.0, grading=5.0, tol=1e-10)
NEARBY = np.r_[0.01, np.zeros(13)]


@pytest.fixture(scope="module")
def ocp() -> HelicopterOCP:
    return HelicopterOCP(load_scenario("small"), OPTS)


def test_tail_guess_is_the_reference_near_it_and_the_rollout_far(ocp):
    t0 = 2.0
    xr = ocp.reference_state(t0)
    x_fn, u_fn = ocp.tail_guess(xr + 1e-6, t0)
    ts = t0 + np.array([0.0, 0.7, 3.1, 8.0])
    expect = np.stack([ocp.reference_state(t) for t in ts], axis=1)
    np.testing.assert_allclose(x_fn(ts), expect, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(u_fn(ts), np.zeros((4, ts.size)))
    far = xr + 10 * TAIL_GUESS_RADIUS * np.r_[1.0, np.zeros(13)]
    fx, _ = ocp.tail_guess(far, t0)
    ff, _ = ocp.feedforward_guess(far, t0)
    np.testing.assert_array_equal(fx(ts), ff(ts))


def test_consecutive_samples_carry_the_mesh_and_agree_with_a_fresh_solve(ocp):
    xa0 = ocp.closed_loop.initial_state()[:14].copy()
    tols = {"tol": 1e-8, "u_tol": 1e-6}  # tighter than the small scenario's [report]: this mesh must refine
    topts = ocp.tolerance_options(**tols)
    first = ocp.solve(xa0, 0.0, estimate_error=True, **tols)
    assert first.success and first.tolerance_met, first.message
    assert any(s["action"] != "met" for s in first.refinements)  # this mesh needs refining
    carried = starting_problem(ocp.ocp, topts)
    assert carried is not ocp.ocp and carried.intervals == first.intervals // 2
    prev = first
    for k in (1, 2):
        x = xa0 + k * NEARBY
        carried = starting_problem(ocp.ocp, topts)  # the mesh the previous solve (fresh or not) ended on
        res = ocp.solve(x, 0.0, estimate_error=True, guess=prev, **tols)  # as the report passes the previous sample
        assert res.success and res.tolerance_met, res.message
        assert res.refinements[0]["intervals"] == 2 * carried.intervals
        assert res.base["_owner"] is carried and res.base.warm_started
        fresh = ocp.solve(x, 0.0, estimate_error=True, warm_start=False, **tols)
        assert fresh.tolerance_met and fresh.refinements[0]["intervals"] == 2 * OPTS.intervals
        assert len(res.refinements) <= len(fresh.refinements)  # never more steps than a fresh start
        assert abs(res.value - fresh.value) <= res.value_error + fresh.value_error
        assert np.max(np.abs(res.u0 - fresh.u0)) <= res.u0_error + fresh.u0_error
        # the estimates themselves are those of the same mesh solved afresh (same order of magnitude)
        assert res.horizon_error.u0 == pytest.approx(fresh.horizon_error.u0, rel=0.5)
        prev = res


def test_transferred_multipliers_on_the_helicopter(ocp):
    """The bisected mesh warm-started from the coarse solution's mapped multipliers: IPOPT's own
    multipliers there (second method) agree, and the solve needs no more iterations."""
    xa0 = ocp.closed_loop.initial_state()[:14].copy()
    coarse = ocp.ocp.solve(xa0, 0.0, guess=ocp.feedforward_guess(xa0, 0.0))
    fine_ocp = ocp.ocp.refined()
    own = fine_ocp.solve(xa0, 0.0, guess=coarse, warm_start=False)
    g = fine_ocp.transferred_guess(coarse)
    err = np.max(np.abs(g["_lam_g"] - own["_lam_g"])) / np.max(np.abs(own["_lam_g"]))
    assert err < 1e-3, err  # measured 4e-6 on the default 100-interval mesh
    warm = fine_ocp.solve(xa0, 0.0, guess=g, warm_start=False)
    assert warm.warm_started and warm.iterations <= own.iterations
    assert abs(warm.value - own.value) <= 1e-12 * abs(own.value)


@pytest.mark.parametrize("scale", [1e-6, 1e-5, LQR_TAIL_RADIUS])
def test_lqr_tail_model_matches_the_tail_solve(ocp, scale):
    """Second method: the tail OCP solved from x(T) = xa_ref(T) + δ. The model's value and costate
    agree to ~1e-4 relative at the radius (measured 8e-5 / 9.5e-5 on the default helix, falling
    like ‖δ‖) plus the tail solve's own floor (~1e-13 in value), well inside LQR_TAIL_SAFETY."""
    T = ocp.horizon
    fine = ocp.ocp.refined()
    rng = np.random.default_rng(int(1 / scale))
    direction = rng.standard_normal(14)
    direction[12:] = 0.0
    direction /= np.max(np.abs(direction))
    xT = ocp.reference_state(T) + scale * direction
    V, g = ocp.lqr_tail_model(xT, T)
    tail = fine.solve(xT, T, guess=ocp.tail_guess(xT, T), warm_start=False)
    assert tail.success
    lam = np.asarray(tail.value_gradient)
    assert abs(V - tail.value) <= 2e-4 * tail.value + 1e-12, (V, tail.value)
    assert np.linalg.norm(g - lam) <= 2e-4 * np.linalg.norm(lam), (g, lam)
    assert LQR_TAIL_SAFETY * V >= tail.value - 1e-12  # the bound the estimate uses holds


def test_lqr_tail_model_declines_outside_its_radius_and_on_a_time_varying_reference(ocp):
    T = ocp.horizon
    xT = ocp.reference_state(T) + 2 * LQR_TAIL_RADIUS * np.r_[1.0, np.zeros(13)]
    assert ocp.lqr_tail_model(xT, T) is None
    # the figure-eight reference turns at a varying rate: its linearisation is not time-invariant
    fig = HelicopterOCP(load_scenario("figure_eight"), OPTS.replace(intervals=4, expand="interval"))
    assert fig.lqr_tail_model(fig.reference_state(T), T) is None
    V0, g0 = ocp.lqr_tail_model(ocp.reference_state(T), T)  # on the reference: no tail
    assert abs(V0) < 1e-30 and np.max(np.abs(g0)) < 1e-14


def test_report_sample_uses_the_model_only_where_it_certifies(ocp):
    """With the default options the helicopter's estimate takes the model's bound where x(T) is
    within its radius (a 20 s horizon; after 8 s the thrust state is still 1.7e-3 off and the
    tail is solved); the explicit 'tail' method solves the tail; both meet the tolerance and
    agree on the value exactly."""
    short = ocp.solve(ocp.closed_loop.initial_state()[:14].copy(), 0.0, estimate_error=True, warm_start=False)
    assert short.tolerance_met and short.refinements[-1]["horizon_estimate"] == "tail solve"
    ocp = HelicopterOCP(load_scenario("small"), OPTS.replace(horizon=20.0, intervals=60))
    xa0 = ocp.closed_loop.initial_state()[:14].copy() + 5 * NEARBY
    model = ocp.solve(xa0, 0.0, estimate_error=True, warm_start=False)
    solved = ocp.solve(xa0, 0.0, estimate_error=True, warm_start=False,
                       adaptive=ToleranceOptions(tol=ocp.scenario.report.tol, u_tol=ocp.scenario.report.u_tol))
    assert model.tolerance_met and solved.tolerance_met
    assert model.refinements[-1]["horizon_estimate"] == "tail model"
    assert solved.refinements[-1]["horizon_estimate"] == "tail solve"
    assert model.horizon_error.status == LQR_TAIL_STATUS
    assert model.value == solved.value  # the estimate path does not touch the reported solve
    # the model's bound is the tail solve's to within its safety factor (and the solve's floor)
    assert model.horizon_error.value <= LQR_TAIL_SAFETY * solved.horizon_error.value + 1e-12
    assert solved.horizon_error.u0 <= 1.01 * model.horizon_error.u0 <= 2 * LQR_TAIL_SAFETY * solved.horizon_error.u0
