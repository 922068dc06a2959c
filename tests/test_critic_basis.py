"""The offline projected fixed point of benchmarks/critic_basis.py, against the Riccati solution.

On the shipped (small) projection box the projected Hamiltonian of the quadratic basis vanishes at
the weights of the CARE solution of the linearisation up to the box's nonlinearity (independent
oracle: scipy's CARE); Newton, started there, must converge and stay within that.
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_quadratic_projected_fixed_point_is_the_riccati_solution() -> None:
    import casadi as ca

    from benchmarks.critic_basis import _basis, projected_fixed_point
    from symheli.basis import quadratic_matrix
    from symheli.closed_loop import closed_loop_for
    from symheli.scenario import load_scenario

    cl = closed_loop_for(load_scenario("hover_augmented"))
    P, _ = cl.error_coordinates.riccati(0.0)
    fp = projected_fixed_point(cl, _basis(cl.error_coordinates.system.x, 2, 2, False))
    Ph = quadratic_matrix(fp["weights"], 14)
    assert fp["L"] == 105 and fp["points"] == 210
    assert fp["newton_relative_steps"][-1] < 1e-7  # converged
    assert np.linalg.norm(Ph - P) / np.linalg.norm(P) < 1e-3
    # the even quartic basis contains the quadratic one first: Φ(z) for a known z, in closed form
    z = np.array([0.1 * (i + 1) for i in range(14)])
    W = ca.Function("W", [cl.error_coordinates.system.x], [_basis(cl.error_coordinates.system.x, 2, 4, True)])
    phi = np.array(W(z)).ravel()
    assert phi.size == 105 + 2380
    assert phi[0] == pytest.approx(z[0] ** 2) and phi[105] == pytest.approx(z[0] ** 4)
    assert phi[-1] == pytest.approx(z[13] ** 4)


def test_frozen_rollout_of_the_riccati_quadratic_is_the_lqr_rollout() -> None:
    """û_e = −½B_e⁻¹g_zᵀ∇(zᵀPz) = −Kz: the rollout cost equals HelicopterOCP.rollout(policy="linear", gain=K)."""
    import json
    from pathlib import Path

    from benchmarks.critic_basis import _basis, frozen_rollout
    from reference_ocp.helicopter import HelicopterOCP
    from symheli.basis import quadratic_weights
    from symheli.closed_loop import closed_loop_for
    from symheli.scenario import load_scenario

    cl = closed_loop_for(load_scenario("hover_augmented"))
    P, K = cl.error_coordinates.riccati(0.0)
    data = Path(__file__).resolve().parents[1] / "reports" / "hover_augmented" / "data.json"
    s1 = json.loads(data.read_text())["samples"][1]
    xa0 = np.array(s1["state"])
    J = frozen_rollout(cl, _basis(cl.error_coordinates.system.x, 2, 2, False), quadratic_weights(P))(
        xa0, s1["t"], 5.0
    )
    ref = HelicopterOCP(cl.scenario, closed_loop=cl).rollout(xa0, s1["t"], policy="linear", gain=K, horizon=5.0)
    assert J == pytest.approx(ref.value, rel=1e-10)
    assert J > s1["W_star"] * 0.5  # a real cost, of the size of the optimum
