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

    cl = closed_loop_for(load_scenario("hover_augmented_quadratic"))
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

    cl = closed_loop_for(load_scenario("hover_augmented_quadratic"))
    P, K = cl.error_coordinates.riccati(0.0)
    data = Path(__file__).resolve().parents[1] / "reports" / "hover_augmented_quadratic" / "data.json"
    s1 = json.loads(data.read_text())["samples"][1]
    xa0 = np.array(s1["state"])
    J = frozen_rollout(cl, _basis(cl.error_coordinates.system.x, 2, 2, False), quadratic_weights(P))(
        xa0, s1["t"], 5.0
    )
    ref = HelicopterOCP(cl.scenario, closed_loop=cl).rollout(xa0, s1["t"], policy="linear", gain=K, horizon=5.0)
    assert J == pytest.approx(ref.value, rel=1e-10)
    assert J > s1["W_star"] * 0.5  # a real cost, of the size of the optimum


def test_general_projection_equals_the_shipped_quadratic_projection(monkeypatch) -> None:
    """The dense general form of ΠĤ (any basis) reduces to the shipped b + ΨΓ − w(P̂CP̂) for the quadratic basis."""
    import casadi as ca

    import symheli.critic as critic
    from benchmarks.critic_basis import _basis, general_projection
    from symheli.basis import quadratic_weights
    from symheli.closed_loop import closed_loop_for, projection_points
    from symheli.scenario import load_scenario

    monkeypatch.setattr(critic, "PROJECTION_DROP_TOLERANCE", 0.0)  # the shipped form drops tiny entries of Ψ
    cl = closed_loop_for(load_scenario("hover_augmented_quadratic"))
    sz = cl.error_coordinates.system
    phi = _basis(sz.x, 2, 2, False)
    pts = projection_points(210, cl.scenario.critic.extrapolation_scale)
    G = ca.SX.sym("G", 105)
    shipped = ca.Function("s", [G], [critic._projection_term(sz, phi, G, pts, None)])
    general = general_projection(cl, phi, pts)
    P, _ = cl.error_coordinates.riccati(0.0)
    rng = np.random.default_rng(0)
    for Gv in (quadratic_weights(P) * (1 + 0.1 * rng.normal(size=105)), rng.normal(size=105)):
        a, b = np.array(general(Gv)).ravel(), np.array(shipped(Gv)).ravel()
        assert np.max(np.abs(a - b)) < 1e-10 * np.max(np.abs(b))


def test_velocity_coordinates_and_their_riccati_quadratic() -> None:
    """y(z) holds V − V_d of the closed loop (controller expressions at xa = Ψ⁻¹(z)); yᵀP_y y = zᵀPz to first order."""
    import casadi as ca

    from benchmarks.critic_basis import velocity_coordinates, velocity_riccati
    from symheli.closed_loop import closed_loop_for
    from symheli.scenario import load_scenario

    cl = closed_loop_for(load_scenario("hover_augmented_quadratic"))
    ec = cl.error_coordinates
    z = ca.SX.sym("z", 14)
    Y = ca.Function("Y", [z], [velocity_coordinates(cl, z)])
    zk = np.random.default_rng(1).normal(size=14) * 0.1
    xa = np.array(ec.functions["error_coordinates_inverse"](zk, 0.0)).ravel()
    xs = ca.SX.sym("xa", 14)
    Vd = ca.Function("Vd", [xs], [cl.controller.expressions(xs[0:12], xs[12:14], 0.0)["V_d"]])
    yk = np.array(Y(zk)).ravel()
    np.testing.assert_allclose(yk[6:12], xa[6:12] - np.array(Vd(xa)).ravel(), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(yk[[0, 1, 2, 3, 4, 5, 12, 13]], zk[[0, 1, 2, 3, 4, 5, 12, 13]])
    P, _ = ec.riccati(0.0)
    Py = velocity_riccati(cl)
    for s in (1e-4, 1e-5):
        zs = s * zk
        ys = np.array(Y(zs)).ravel()
        assert abs(ys @ Py @ ys - zs @ P @ zs) < 20 * s * abs(zs @ P @ zs)  # the difference is O(|z|³)


def test_cubic_basis_in_velocity_coordinates_represents_hover_sample_1() -> None:
    """The projected fixed point of all monomials of degree 2–3 in y is within 10 % of the collocation W* at
    hover sample 1 (t = 2.5 s), where every quadratic critic on z is at ≈ 0.56–0.58 (docs/critic.md)."""
    import json
    from pathlib import Path

    from benchmarks.critic_basis import projected_fixed_point, velocity_coordinates, velocity_riccati
    from symheli.basis import polynomial_basis, quadratic_weights
    from symheli.closed_loop import closed_loop_for
    from symheli.scenario import load_scenario

    cl = closed_loop_for(load_scenario("hover_augmented_quadratic"))
    ec = cl.error_coordinates
    y = velocity_coordinates(cl, ec.system.x)
    phi = polynomial_basis(y, 3, 2)
    init = np.concatenate([quadratic_weights(velocity_riccati(cl)), np.zeros(phi.numel() - 105)])
    fp = projected_fixed_point(cl, phi, init=init)
    assert fp["L"] == 665 and fp["newton_relative_steps"][-1] < 1e-6
    data = Path(__file__).resolve().parents[1] / "reports" / "hover_augmented_quadratic" / "data.json"
    s1 = json.loads(data.read_text())["samples"][1]
    z1 = np.array(ec.functions["error_coordinates"](np.array(s1["state"]), s1["t"])).ravel()
    ratio = float(np.array(fp["W"](z1)).ravel() @ fp["weights"]) / s1["W_star"]
    assert abs(ratio - 1) < 0.1
    P, _ = ec.riccati(0.0)
    assert z1 @ P @ z1 / s1["W_star"] < 0.7  # the quadratic on z is not (the comparison the test is about)
