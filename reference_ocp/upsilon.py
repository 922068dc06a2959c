"""The set Υ of initial states of the helicopter's optimality gap: draw its samples.

Υ is a scenario's ``[sweep]`` table (:class:`~symheli.scenario.SweepSettings`): times along the
reference and per-group bounds of the perturbation δ of the plant state. ``symheli sweep`` and the
Υ states of ``symheli report`` (:func:`reference_ocp.gap.compute_gap`) both draw from it with
:func:`sample_upsilon`, so the same seed gives the same states in both.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.stats import qmc

from symheli.closed_loop import closed_loop_for
from symheli.scenario import Scenario, SweepSettings

from .true_plant import trim_states, true_trim

__all__ = ["sample_upsilon"]


def sample_upsilon(
    scenario: Scenario, settings: SweepSettings, samples: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw K samples of Υ: returns (t (K,), δ (K, 12), xa (K, 14)).

    The unit-cube design has 12 dimensions (δ) plus one for the time when Υ
    has more than one; sample k depends only on (sampler, seed, k) for Sobol'
    and uniform, on (seed, K) for the Latin hypercube. The state is
    xa = (x_ref(t) + δ, ζ(t), ζ̇(t)) — the thrust extension is the reference's at
    t — or, with a ``[plant]`` table, the same around the true plant's trim.
    """
    times = settings.sample_times(scenario.duration)
    d = 12 + (1 if len(times) > 1 else 0)
    if settings.sampler == "sobol":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # balance properties need K = 2^m; any K is valid
            U = qmc.Sobol(d, scramble=True, seed=seed).random(samples)
    elif settings.sampler == "lhs":
        U = qmc.LatinHypercube(d, seed=seed).random(samples)
    else:
        U = np.random.default_rng(seed).random((samples, d))
    delta = settings.bounds * (2.0 * U[:, :12] - 1.0)
    ti = np.minimum((U[:, 12] * len(times)).astype(int), len(times) - 1) if d == 13 else np.zeros(samples, int)
    t = np.array([times[i] for i in ti], dtype=float)
    cl = closed_loop_for(scenario)
    ctl = cl.controller
    if scenario.plant is None:
        ref = {tt: (ctl.state_on_reference(tt), ctl.initial_extension(tt)) for tt in set(t.tolist())}
    else:  # around the true plant's trim (the state its ground truth is measured from, reference_ocp/true_plant.py)
        trim = true_trim(cl)
        ref = {tt: (xs[:12], xs[12:]) for tt in set(t.tolist()) for xs in trim_states(cl, trim, np.array([tt]))}
    xa = np.array([np.concatenate([ref[tk][0] + dk, ref[tk][1]]) for tk, dk in zip(t, delta, strict=True)])
    return t, delta, xa
