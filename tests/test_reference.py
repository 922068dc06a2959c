"""Tests of symheli.reference against independent truth.

Oracles: derivatives of the built-in shapes written by hand in numpy, central
finite differences for user expressions, and scipy's rotations for the
attitude required by differential flatness.
"""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from symheli.errors import ParameterError, SingularAttitudeError
from symheli.reference import (
    REFERENCE_OUTPUTS,
    Reference,
    circle,
    custom,
    figure_eight,
    helix,
    hover,
    parse_expression,
)

G = 9.81
TIMES = np.linspace(0.0, 37.0, 53)
RHO_KEYS = REFERENCE_OUTPUTS[:5]


def _cos_shift(amp: float, w: float, t: np.ndarray, k: int) -> np.ndarray:
    """k-th derivative of amp·cos(w t): amp wᵏ cos(w t + kπ/2)."""
    return amp * w**k * np.cos(w * t + k * math.pi / 2)


def _sin_shift(amp: float, w: float, t: np.ndarray, k: int) -> np.ndarray:
    """k-th derivative of amp·sin(w t): amp wᵏ sin(w t + kπ/2)."""
    return amp * w**k * np.sin(w * t + k * math.pi / 2)


def _helix_truth(r: float, T: float, c: float, ctr, heading: str) -> dict[str, np.ndarray]:
    w = 2 * math.pi / T
    out = {}
    for k, key in enumerate(RHO_KEYS):
        x = _cos_shift(r, w, TIMES, k) + (ctr[0] if k == 0 else 0.0)
        y = _sin_shift(r, w, TIMES, k) + (ctr[1] if k == 0 else 0.0)
        z = {0: ctr[2] - c * TIMES, 1: -c + 0 * TIMES}.get(k, 0 * TIMES)
        out[key] = np.column_stack([x, y, z])
    if heading == "tangent":
        out["psi_d"], out["psi_d_dot"] = w * TIMES + math.pi / 2, w + 0 * TIMES
    else:
        out["psi_d"], out["psi_d_dot"] = 0 * TIMES, 0 * TIMES
    out["psi_d_ddot"] = 0 * TIMES
    return out


def _assert_matches(ev: dict, truth: dict) -> None:
    for key in REFERENCE_OUTPUTS:
        scale = max(1.0, float(np.abs(truth[key]).max()))
        np.testing.assert_allclose(ev[key], truth[key], rtol=0, atol=1e-12 * scale, err_msg=key)


# ------------------------------------------------------------------ derivatives
@pytest.mark.parametrize("heading", ["tangent", "fixed"])
def test_helix_derivatives_match_hand_written(heading: str) -> None:
    ctr = (1.0, -2.0, -12.0)
    ref = helix(radius=4.0, period=13.0, climb_rate=0.7, center=ctr, heading=heading)
    _assert_matches(ref.evaluate(TIMES), _helix_truth(4.0, 13.0, 0.7, ctr, heading))


def test_circle_is_level_helix() -> None:
    ref = circle(radius=3.0, period=9.0, center=(0.0, 0.0, -5.0))
    _assert_matches(ref.evaluate(TIMES), _helix_truth(3.0, 9.0, 0.0, (0.0, 0.0, -5.0), "tangent"))
    assert ref.spec["kind"] == "circle" and "climb_rate" not in ref.spec


def test_figure_eight_derivatives_match_hand_written() -> None:
    a, T, vz, ctr, h = 6.0, 30.0, 0.5, (2.0, 1.0, -10.0), 0.4
    ref = figure_eight(size=a, period=T, center=ctr, vertical=vz, heading=h)
    w = 2 * math.pi / T
    truth = {}
    for k, key in enumerate(RHO_KEYS):
        base = np.array(ctr) if k == 0 else np.zeros(3)
        truth[key] = base + np.column_stack(
            [_sin_shift(a, w, TIMES, k), _sin_shift(a / 2, 2 * w, TIMES, k), _sin_shift(vz, 2 * w, TIMES, k)]
        )
    truth["psi_d"], truth["psi_d_dot"], truth["psi_d_ddot"] = h + 0 * TIMES, 0 * TIMES, 0 * TIMES
    _assert_matches(ref.evaluate(TIMES), truth)


def test_hover_is_constant() -> None:
    ev = hover(position=(1.0, 2.0, -3.0), heading=0.5).evaluate(TIMES)
    np.testing.assert_array_equal(ev["rho_d"], np.tile([1.0, 2.0, -3.0], (len(TIMES), 1)))
    np.testing.assert_array_equal(ev["psi_d"], 0.5)
    for key in (*RHO_KEYS[1:], "psi_d_dot", "psi_d_ddot"):
        np.testing.assert_array_equal(ev[key], 0.0)


def test_custom_derivatives_match_finite_differences() -> None:
    ref = custom(["3*cos(0.2*t) + 0.1*t**2", "exp(-0.1*t)*sin(t)", "-10 - tanh(0.3*t - 1)"], "0.2*t + 0.1*sin(1.5*t)")
    t = np.linspace(0.5, 12.0, 24)
    h = 1e-4
    ev, ep, em = ref.evaluate(t), ref.evaluate(t + h), ref.evaluate(t - h)
    # value equals the numpy expression
    np.testing.assert_allclose(ev["rho_d"][:, 1], np.exp(-0.1 * t) * np.sin(t), atol=1e-14)
    chains = [list(RHO_KEYS), ["psi_d", "psi_d_dot", "psi_d_ddot"]]
    for chain in chains:
        for lo, hi in itertools.pairwise(chain):
            fd = (ep[lo] - em[lo]) / (2 * h)
            np.testing.assert_allclose(ev[hi], fd, rtol=0, atol=2e-7, err_msg=f"d/dt {lo} vs {hi}")


def test_custom_accepts_callables() -> None:
    ref = custom(lambda t: ca.vertcat(t, 2 * t, -(t**2)), lambda t: 0.1 * t)
    ev = ref.evaluate(np.array([2.0]))
    np.testing.assert_allclose(ev["rho_d_ddot"][0], [0.0, 0.0, -2.0])
    np.testing.assert_allclose(ev["psi_d_dot"], [0.1])


def test_reference_function_is_named() -> None:
    f = helix().function
    assert f.name() == "reference"
    assert f.name_out() == list(REFERENCE_OUTPUTS)


def test_reference_shape_errors() -> None:
    with pytest.raises(ParameterError, match="rho"):
        Reference("bad", lambda t: ca.vertcat(t, t), lambda t: t)
    with pytest.raises(ParameterError, match="psi"):
        Reference("bad", lambda t: ca.vertcat(t, t, t), lambda t: ca.vertcat(t, t))
    with pytest.raises(ParameterError, match="three expressions"):
        custom(["t", "t"])
    with pytest.raises(ParameterError, match="heading"):
        helix(heading="sideways")
    with pytest.raises(ParameterError, match="radius"):
        circle(radius=-1.0)


# ------------------------------------------------------------------ parser
def test_parse_expression_evaluates_like_numpy() -> None:
    t = ca.SX.sym("t")
    expr = parse_expression("2*cos(0.5*t) - sqrt(abs(t))**3 / (1 + t**2) + pi*e + atan2(t, 2)", t)
    f = ca.Function("f", [t], [expr])
    for tv in (-1.7, 0.0, 2.3):
        truth = 2 * np.cos(0.5 * tv) - np.sqrt(abs(tv)) ** 3 / (1 + tv**2) + np.pi * np.e + np.arctan2(tv, 2)
        assert float(f(tv)) == pytest.approx(truth, rel=1e-14, abs=1e-14)
    assert float(ca.Function("g", [t], [parse_expression("-+3", t)])(0)) == -3.0


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("__import__('os').system('true')", "__import__"),
        ("t.real", "Attribute"),
        ("().__class__", "Attribute"),
        ("os.system('true')", "Attribute"),
        ("x + 1", "'x'"),
        ("open('f')", "'open'"),
        ("eval('1')", "'eval'"),
        ("sin(t, x=1)", "Call"),
        ("lambda t: t", "Lambda"),
        ("[t for t in (1, 2)]", "ListComp"),
        ("1 if t else 2", "IfExp"),
        ("True", "True"),
        ("'text'", "text"),
        ("t +", "cannot parse"),
    ],
)
def test_parse_expression_refuses_unsafe_input(text: str, named: str) -> None:
    t = ca.SX.sym("t")
    with pytest.raises(ParameterError) as info:
        parse_expression(text, t, name="rho[2]")
    msg = str(info.value)
    assert named in msg
    assert msg.startswith("rho[2]")


def test_parse_expression_refuses_non_string() -> None:
    with pytest.raises(ParameterError, match="string"):
        parse_expression(3.0, ca.SX.sym("t"))  # type: ignore[arg-type]


def test_custom_names_the_bad_component() -> None:
    with pytest.raises(ParameterError, match=r"rho\[1\].*'foo'"):
        custom(["t", "foo(t)", "0"])
    with pytest.raises(ParameterError, match=r"psi.*'y'"):
        custom(["t", "0", "0"], "y*t")


# ------------------------------------------------------------------ flatness
def _thrust_axis(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """R e3 for ZYX Euler angles, with scipy (independent of symheli.rotations)."""
    rot = Rotation.from_euler("ZYX", np.column_stack([psi, theta, phi]))
    return rot.apply([0.0, 0.0, 1.0])


@pytest.mark.parametrize(
    "ref",
    [
        helix(radius=5.0, period=12.0, climb_rate=0.5),
        figure_eight(size=6.0, period=15.0, vertical=0.8, heading=0.7),
        custom(["2*sin(0.7*t)", "t - 0.3*t**2 / (1 + t)", "-10 + 2*sin(0.4*t)"], "0.5*sin(0.3*t)"),
    ],
    ids=["helix", "figure_eight", "custom"],
)
def test_flat_attitude_realises_the_acceleration(ref: Reference) -> None:
    """ρ̈_d = ḡe3 − (ζ/m) R(φ_d, θ_d, ψ_d) e3 with the returned angles and thrust."""
    t = np.linspace(0.0, 20.0, 41)
    att, ev = ref.flat_attitude(t, G), ref.evaluate(t)
    acc = G * np.array([0.0, 0.0, 1.0]) - att["thrust_per_mass"][:, None] * _thrust_axis(
        att["phi"], att["theta"], ev["psi_d"]
    )
    np.testing.assert_allclose(acc, ev["rho_d_ddot"], atol=1e-12)
    np.testing.assert_allclose(att["thrust_per_mass"], np.linalg.norm(G * np.eye(3)[2] - ev["rho_d_ddot"], axis=1))


def test_flat_attitude_closed_forms() -> None:
    """Level turn: bank = atan(r ω²/ḡ); a tangent heading turns it into pure roll (right wing down)."""
    r, T = 5.0, 8.0
    w = 2 * math.pi / T
    bank = math.atan(r * w**2 / G)
    t = np.linspace(0.0, 2 * T, 33)
    att = helix(radius=r, period=T, climb_rate=0.3, heading="tangent").flat_attitude(t, G)
    np.testing.assert_allclose(att["phi"], bank, atol=1e-13)
    np.testing.assert_allclose(att["theta"], 0.0, atol=1e-13)
    np.testing.assert_allclose(att["thrust_per_mass"], math.hypot(G, r * w**2), rtol=1e-14)
    # fixed heading north, at t = 0 the centre is to the south: nose up (pitch back) by the bank angle
    att0 = circle(radius=r, period=T, heading="fixed").flat_attitude(np.array([0.0]), G)
    assert att0["theta"][0] == pytest.approx(bank, abs=1e-13)
    assert att0["phi"][0] == pytest.approx(0.0, abs=1e-13)


# ------------------------------------------------------------------ feasibility
def test_fast_small_circle_is_refused_with_time_and_angle() -> None:
    r, T = 1.0, 0.4  # centripetal 247 m/s^2: tilt atan(25.2) = 1.531 rad > pi/2 - 0.05
    ref = circle(radius=r, period=T, heading="fixed")
    expected = math.atan(r * (2 * math.pi / T) ** 2 / G)
    with pytest.raises(SingularAttitudeError) as info:
        ref.check_feasible(0.0, 5.0, G, margin=0.05)
    msg = str(info.value)
    assert "pitch theta" in msg and f"{expected:.4g} rad" in msg
    assert "t = 0 s" in msg and "circle" in msg


def test_first_violation_is_reported_even_if_roll() -> None:
    """A roll-only violation at a later time names the roll angle and that time."""
    T = 0.4
    ref = circle(radius=1.0, period=T, heading="tangent")  # pure roll, from t = 0
    with pytest.raises(SingularAttitudeError, match=r"roll phi = 1\.531 rad.*t = 0 s"):
        ref.check_feasible(0.0, 2.0, G)
    # fine at first, then the downward acceleration g·e^(t−4) reaches g at t = 4 s
    late = custom(["0", "0", f"-10 + {G!r}*exp(t - 4)"])
    t_grid = np.linspace(0.0, 6.0, 2001)
    t_bad = t_grid[t_grid >= 4.0][0]
    with pytest.raises(SingularAttitudeError) as info:
        late.check_feasible(0.0, 6.0, G, n_grid=2001)
    assert f"t = {t_bad:.4g} s" in str(info.value)
    late.check_feasible(0.0, 3.9, G)


def test_downward_acceleration_beyond_gravity_is_refused() -> None:
    ref = custom(["0", "0", "-10 + 6*t**2"])  # z̈ = 12 m/s^2 down > g: thrust would have to pull down
    with pytest.raises(SingularAttitudeError, match=r"pitch theta = 3\.142 rad.*t = 0 s"):
        ref.check_feasible(0.0, 1.0, G)


def test_gentle_references_are_feasible() -> None:
    for ref in (hover(), circle(), helix(), figure_eight()):
        ref.check_feasible(0.0, 60.0, G)
    # a larger margin refuses what a small one accepts
    ref = circle(radius=5.0, period=4.0, heading="fixed")  # tilt atan(5 (pi/2)^2 / g) = 0.90 rad
    ref.check_feasible(0.0, 4.0, G, margin=0.5)
    tilt = math.atan(5.0 * (2 * math.pi / 4.0) ** 2 / G)
    with pytest.raises(SingularAttitudeError) as info:
        ref.check_feasible(0.0, 4.0, G, margin=0.7)
    assert f"pitch theta = {tilt:.4g} rad" in str(info.value)
