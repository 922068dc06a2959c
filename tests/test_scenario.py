"""Tests of symheli.scenario: defaults, shipped files, round trips, refusals that name the key."""

from __future__ import annotations

import dataclasses
import math

import pytest

from symheli.errors import ScenarioError
from symheli.params import HeliParams
from symheli.scenario import (
    CriticSettings,
    DisturbanceSettings,
    ReferenceSpec,
    Scenario,
    available_scenarios,
    load_scenario,
)
from symheli.tracking import TrackingGains


def test_defaults_are_valid_and_documented_values() -> None:
    sc = Scenario()
    assert sc.name == "helix" and sc.duration == 30.0 and sc.dt == 0.001 and sc.seed == 0
    assert sc.n_steps == 30000
    assert sc.reference.kind == "helix" and sc.critic.enabled and sc.critic.basis == "paper"
    assert not sc.disturbance.active
    assert len(sc.initial_offset) == 12
    assert sc.singularity_margin == 0.05


def test_shipped_scenarios_load() -> None:
    names = available_scenarios()
    assert {"helix", "hover", "figure_eight", "small"} <= set(names)
    for name in names:
        sc = load_scenario(name)
        assert sc.name == name
        assert 0 < sc.dt <= 0.05
    assert load_scenario() == load_scenario("helix")
    helix = load_scenario("helix")
    assert helix.disturbance.active and helix.disturbance.force_bound == 0.5
    assert load_scenario("small").n_steps == 2000


@pytest.mark.parametrize("name", ["helix", "hover", "figure_eight", "small"])
def test_dict_round_trip(name: str) -> None:
    sc = load_scenario(name)
    assert Scenario.from_dict(sc.to_dict()) == sc


def test_custom_reference_round_trip() -> None:
    sc = Scenario.from_dict(
        {
            "name": "c",
            "duration": 2.0,
            "reference": {"kind": "custom", "rho": ["cos(0.2*t)", "sin(0.2*t)", "-10"], "psi": "0.1*t"},
        }
    )
    assert Scenario.from_dict(sc.to_dict()) == sc
    assert sc.reference.build().spec["rho"] == ["cos(0.2*t)", "sin(0.2*t)", "-10"]


def test_toml_file(tmp_path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(
        'name = "mine"\nduration = 2.5\ndt = 0.005\nseed = 3\n'
        "initial_offset = [0.1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]\n"
        '[reference]\nkind = "circle"\nradius = 3.0\nperiod = 15.0\n'
        "[gains]\nposition_poles = [1.0, 2.0, 3.0]\n"
        "[critic]\nenabled = false\nQ = [1, 1, 1, 2, 2, 2]\n"
        "[disturbance]\nforce_bound = 0.1\n"
        "[params]\nmass = 9.0\n"
    )
    sc = load_scenario(path)
    assert sc == Scenario.from_toml(str(path))
    assert sc.name == "mine" and sc.n_steps == 500 and sc.seed == 3
    assert sc.reference == ReferenceSpec("circle", {"radius": 3.0, "period": 15.0})
    assert sc.gains == TrackingGains(position_poles=(1.0, 2.0, 3.0))
    assert sc.critic == CriticSettings(enabled=False, Q=(1, 1, 1, 2, 2, 2))
    assert sc.disturbance == DisturbanceSettings(force_bound=0.1)
    assert sc.params == HeliParams(mass=9.0)


def test_replace_validates_again() -> None:
    sc = Scenario()
    assert sc.replace(duration=5.0).n_steps == 5000
    with pytest.raises(ScenarioError, match="dt"):
        sc.replace(dt=0.5)


def test_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        Scenario().duration = 3.0  # type: ignore[misc]


BAD = [
    # (settings, words the message must contain)
    ({"durration": 3.0}, ["unknown key 'durration'", "duration"]),
    ({"duration": "ten"}, ["duration", "real number", "'ten'"]),
    ({"duration": -1.0}, ["duration", "positive", "-1.0"]),
    ({"duration": 0.0}, ["duration", "positive"]),
    ({"dt": 0.1}, ["dt", "0.1"]),
    ({"duration": 1.0, "dt": 2.0}, ["dt"]),
    ({"seed": -1}, ["seed", "-1"]),
    ({"seed": True}, ["seed"]),
    ({"seed": 1.5}, ["seed", "1.5"]),
    ({"name": ""}, ["name"]),
    ({"name": "a/b"}, ["name"]),
    ({"initial_offset": [0.0, 0.0]}, ["initial_offset", "expected 12, got 2"]),
    ({"initial_offset": "zero"}, ["initial_offset"]),
    ({"singularity_margin": 2.0}, ["singularity_margin"]),
    ({"critic": {"alpha3": 1.0}}, ["critic", "unknown key 'alpha3'"]),
    ({"critic": {"enabled": "yes"}}, ["critic.enabled", "'yes'"]),
    ({"critic": {"alpha1": -2.0}}, ["critic.alpha1", "positive"]),
    ({"critic": {"Q": [1.0, 2.0]}}, ["critic.Q", "expected 6, got 2"]),
    ({"critic": {"Q": [0, 0, 0, 0, 0, 0]}}, ["critic", "Q"]),
    ({"critic": {"B_e": [1.0, 1.0, 1.0, 0.0]}}, ["critic.B_e[3]", "positive"]),
    ({"critic": {"basis": "sextic"}}, ["critic.basis", "'sextic'"]),
    ({"critic": 3}, ["critic must be a table"]),
    ({"params": {"mass": -1.0}}, ["params.mass", "positive"]),
    ({"params": {"inertia": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}}, ["params.inertia", "positive definite"]),
    ({"params": {"rotor": 1}}, ["params", "unknown key 'rotor'"]),
    ({"gains": {"position_poles": [1.0, -1.0, 2.0]}}, ["gains.position_poles[1]", "positive"]),
    ({"gains": {"kinematic": "fast"}}, ["gains.kinematic", "'fast'"]),
    ({"disturbance": {"force_bound": -0.1}}, ["disturbance.force_bound", "non-negative"]),
    ({"disturbance": {"wind": 1.0}}, ["disturbance", "unknown key 'wind'"]),
    ({"reference": {"kind": "spiral"}}, ["reference.kind", "'spiral'"]),
    ({"reference": 5}, ["reference must be a table"]),
    ({"reference": {"kind": "helix", "radius_x": 3.0}}, ["reference (helix)", "radius_x"]),
    ({"reference": {"kind": "helix", "_kind": "x"}}, ["reference (helix)", "unknown key '_kind'"]),
    ({"reference": {"kind": "helix", "radius": "big"}}, ["reference (helix)", "radius", "'big'"]),
    ({"reference": {"kind": "custom", "rho": ["__import__('os')", "0", "0"]}}, ["rho[0]", "__import__"]),
    ({"reference": {"kind": "custom", "rho": ["t.real", "0", "0"]}}, ["rho[0]", "Attribute"]),
    ({"reference": {"kind": "circle", "radius": 1.0, "period": 0.4}}, ["reference", "roll phi", "t = 0 s"]),
    ({"reference": {"kind": "custom", "rho": ["0", "0", "-10 + 6*t**2"]}}, ["reference", "pitch theta"]),
]


@pytest.mark.parametrize(("settings", "words"), BAD, ids=[str(b[0])[:40] for b in BAD])
def test_bad_settings_are_refused_naming_the_key(settings: dict, words: list[str]) -> None:
    with pytest.raises(ScenarioError) as info:
        Scenario.from_dict(settings)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_singular_reference_is_refused_only_within_the_duration() -> None:
    # z̈ = g e^(t−4) reaches g at t = 4 s: fine for 3 s of flight, refused for 5 s
    ref = {"kind": "custom", "rho": ["0", "0", "-10 + 9.81*exp(t - 4)"]}
    Scenario.from_dict({"duration": 3.0, "reference": ref, "params": {"gravity": 9.81}})
    with pytest.raises(ScenarioError, match=r"zero thrust.*t = 4 s"):
        Scenario.from_dict({"duration": 5.0, "reference": ref})


def test_margin_applies_to_references() -> None:
    ref = {"kind": "circle", "radius": 5.0, "period": 4.0, "heading": "fixed"}  # tilt 0.90 rad
    Scenario.from_dict({"reference": ref, "singularity_margin": 0.5, "duration": 4.0})
    with pytest.raises(ScenarioError, match="pitch theta"):
        Scenario.from_dict({"reference": ref, "singularity_margin": 0.7, "duration": 4.0})
    assert math.atan(5.0 * (2 * math.pi / 4.0) ** 2 / 9.81) == pytest.approx(0.899, abs=1e-3)


def test_python_construction_checks_types() -> None:
    with pytest.raises(ScenarioError, match="critic must be a CriticSettings"):
        Scenario(critic={"enabled": False})  # type: ignore[arg-type]
    with pytest.raises(ScenarioError, match=r"reference\.kind"):
        ReferenceSpec("spiral")


def test_files_are_refused_with_their_path(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("duration = 3.0\nspeed = 2\n")
    with pytest.raises(ScenarioError, match=r"bad\.toml.*unknown key 'speed'"):
        load_scenario(bad)
    broken = tmp_path / "broken.toml"
    broken.write_text("duration = = 3\n")
    with pytest.raises(ScenarioError, match=r"broken\.toml.*not valid TOML"):
        load_scenario(broken)
    with pytest.raises(ScenarioError, match=r"cannot read.*missing\.toml"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(ScenarioError, match=r"unknown scenario 'nonesuch'.*helix"):
        load_scenario("nonesuch")
    with pytest.raises(ScenarioError, match="table"):
        Scenario.from_dict([1, 2])  # type: ignore[arg-type]
