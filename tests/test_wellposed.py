"""Tests of reference_ocp.wellposed: the PBH stabilisability check (DESIGN item 8).

The flagship ill-posed case is the helicopter's isolated error system (10) at
hover: ė = f_e(e) + g u_e with e = V − V_d ∈ R⁶, u_e ∈ R⁴. Its linearisation has
A = 0 (f_e is quadratic in e: gyroscopic ω×v and ω×𝒥ω terms) and
B = g = M⁻¹[−e3 0; 0 P] of rank 4, so the lateral body-velocity errors e_vx, e_vy
cannot be moved by u_e and the cost (11) with Q(e) > 0 diverges.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import symheli
from reference_ocp import InfiniteHorizonOCP, check_stabilizable, require_stabilizable, solve_infinite_horizon
from symheli.errors import IllPosedProblemError, ShapeError

E_NAMES = ["e_vx", "e_vy", "e_vz", "e_wx", "e_wy", "e_wz"]


def _error_system() -> symheli.ControlAffine:
    """6-state error system with the helicopter's g and a drift that vanishes to first order."""
    model = symheli.HelicopterModel()
    e = ca.vertcat(*[ca.SX.sym(s) for s in E_NAMES])
    ev, ew = e[:3], e[3:]
    J = ca.DM(np.diag([0.18, 0.34, 0.28]))
    f = ca.vertcat(-ca.cross(ew, ev), -ca.solve(J, ca.cross(ew, J @ ew)))
    return symheli.ControlAffine(e, f, model.g, ca.sumsqr(e), np.eye(4), name="error_system")


def test_helicopter_error_system_directions_are_lateral_velocities():
    g = symheli.HelicopterModel().g
    assert np.linalg.matrix_rank(g) == 4
    res = check_stabilizable(np.zeros((6, 6)), g, names=E_NAMES)
    assert not res.stabilizable and not res
    assert res.labels == ("e_vx", "e_vy")
    assert np.allclose(res.directions, np.eye(6)[:2])
    assert np.allclose(res.eigenvalues, 0.0)
    assert "e_vx" in res.describe() and "e_vy" in res.describe()


def test_ill_posed_infinite_horizon_problem_is_refused_naming_directions():
    system = _error_system()
    A, B, _ = system.linearize()
    assert np.allclose(A, 0.0) and np.allclose(B, symheli.HelicopterModel().g)
    with pytest.raises(IllPosedProblemError, match=r"ill posed.*\[e_vx; e_vy\]"):
        solve_infinite_horizon(system, np.ones(6))
    with pytest.raises(IllPosedProblemError, match="e_vx"):
        InfiniteHorizonOCP(system)


def test_stabilizable_cases():
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(5, 5)), rng.normal(size=(5, 2))
    assert check_stabilizable(A, B).stabilizable
    # uncontrollable but stable mode: stabilisable, still listed as uncontrollable
    res = check_stabilizable(np.diag([-1.0, 2.0]), np.array([[0.0], [1.0]]))
    assert res.stabilizable and np.allclose(res.uncontrollable_eigenvalues, [-1.0])


def test_unstable_and_oscillatory_uncontrollable_modes_are_named():
    res = check_stabilizable(np.diag([1.0, -1.0]), np.array([[0.0], [1.0]]), names=["a", "b"])
    assert res.labels == ("a",) and np.allclose(res.eigenvalues, [1.0])
    rot = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    res = check_stabilizable(rot, np.array([[0.0], [0.0], [1.0]]), names=["p", "q", "r"])
    assert set(res.labels) == {"p", "q"} and np.allclose(np.sort(res.eigenvalues.imag), [-1.0, 1.0])
    # a mixed direction is written as a combination: x0 − x1 is not driven by u
    A = np.zeros((2, 2))
    B = np.array([[1.0], [1.0]])
    res = check_stabilizable(A, B)
    assert len(res.labels) == 1 and "x0" in res.labels[0] and "x1" in res.labels[0]
    w = res.directions[0]
    assert abs(w @ B[:, 0]) < 1e-12
    with pytest.raises(IllPosedProblemError, match="x0"):
        require_stabilizable(A, B)


def test_shapes_refused():
    with pytest.raises(ShapeError, match="square"):
        check_stabilizable(np.zeros((2, 3)), np.zeros((2, 1)))
    with pytest.raises(ShapeError, match="rows"):
        check_stabilizable(np.zeros((2, 2)), np.zeros((3, 1)))
    with pytest.raises(ShapeError, match="names"):
        check_stabilizable(np.zeros((2, 2)), np.zeros((2, 1)), names=["a"])
