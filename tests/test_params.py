"""Tests of :mod:`symheli.params`: defaults, derived matrices and validation.

Every refused parameter must raise a :class:`ValueError` subclass whose
message names the offending field.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from symheli.errors import ParameterError, ShapeError
from symheli.params import X_CELL_60, HeliParams

# Gavrilets, Mettler & Feron (2001), Table 1: X-Cell 60.
GAVRILETS_MASS = 8.2
GAVRILETS_INERTIA = np.diag([0.18, 0.34, 0.28])


def test_defaults_are_the_x_cell_60_set():
    p = HeliParams()
    assert p.mass == GAVRILETS_MASS
    np.testing.assert_array_equal(p.J, GAVRILETS_INERTIA)
    assert p.gravity == 9.81
    assert p == X_CELL_60


def test_derived_quantities():
    p = HeliParams(mass=2.0, gravity=9.0, p=(1.0, 2.0, 3.0))
    np.testing.assert_array_equal(p.P, np.diag([1.0, 2.0, 3.0]))
    assert p.hover_thrust == 18.0
    assert p.J.shape == (3, 3)


def test_frozen_and_hashable():
    p = HeliParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.mass = 1.0  # type: ignore[misc]
    assert hash(p) == hash(HeliParams())


def test_keyword_only():
    with pytest.raises(TypeError):
        HeliParams(8.2)  # type: ignore[misc]


def test_numpy_inputs_are_normalised_to_floats():
    J = np.array([[0.2, 0.01, 0.0], [0.01, 0.3, 0.0], [0.0, 0.0, 0.25]])
    p = HeliParams(mass=np.float64(3.0), inertia=J, p=np.array([1, 2, 3]))
    assert isinstance(p.mass, float)
    assert all(isinstance(x, float) for row in p.inertia for x in row)
    assert p.p == (1.0, 2.0, 3.0)
    np.testing.assert_array_equal(p.J, J)


def test_to_dict_round_trip():
    p = HeliParams(mass=5.0, Q_M=0.0, Q_T=-0.1, p=(2.0, 2.0, 1.0))
    d = p.to_dict()
    assert HeliParams(**d) == p
    json.dumps(d)  # JSON-serialisable


@pytest.mark.parametrize(
    ("kwargs", "exc", "name"),
    [
        ({"mass": 0.0}, ParameterError, "mass"),
        ({"mass": -1.0}, ParameterError, "mass"),
        ({"mass": math.nan}, ParameterError, "mass"),
        ({"mass": math.inf}, ParameterError, "mass"),
        ({"mass": True}, ParameterError, "mass"),
        ({"mass": "8.2"}, ParameterError, "mass"),
        ({"gravity": 0.0}, ParameterError, "gravity"),
        ({"gravity": -9.81}, ParameterError, "gravity"),
        ({"Q_M": math.nan}, ParameterError, "Q_M"),
        ({"Q_T": math.inf}, ParameterError, "Q_T"),
        ({"inertia": ((0.2, 0.1, 0.0), (0.0, 0.3, 0.0), (0.0, 0.0, 0.3))}, ParameterError, "inertia"),
        ({"inertia": ((1.0, 2.0, 0.0), (2.0, 1.0, 0.0), (0.0, 0.0, 1.0))}, ParameterError, "inertia"),
        ({"inertia": ((0.2, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.3))}, ParameterError, "inertia"),
        ({"inertia": ((-0.2, 0.0, 0.0), (0.0, -0.3, 0.0), (0.0, 0.0, -0.3))}, ParameterError, "inertia"),
        ({"inertia": ((0.2, 0.0, 0.0), (0.0, math.nan, 0.0), (0.0, 0.0, 0.3))}, ParameterError, "inertia"),
        ({"inertia": ((0.2, 0.0), (0.0, 0.3))}, ShapeError, "inertia"),
        ({"inertia": (0.2, 0.3, 0.3)}, ShapeError, "inertia"),
        ({"inertia": "diag"}, ShapeError, "inertia"),
        ({"p": (1.0, 0.0, 1.0)}, ParameterError, "p22"),
        ({"p": (-1.0, 1.0, 1.0)}, ParameterError, "p11"),
        ({"p": (1.0, 1.0, -2.0)}, ParameterError, "p33"),
        ({"p": (1.0, 1.0, math.nan)}, ParameterError, "p"),
        ({"p": (1.0, 1.0)}, ShapeError, "p"),
        ({"p": (1.0, 1.0, 1.0, 1.0)}, ShapeError, "p"),
    ],
)
def test_bad_parameter_is_refused_with_its_name(kwargs, exc, name):
    with pytest.raises(exc, match=name):
        HeliParams(**kwargs)


def test_errors_are_value_errors():
    assert issubclass(ParameterError, ValueError)
    assert issubclass(ShapeError, ValueError)


def test_indefinite_inertia_reports_smallest_eigenvalue():
    J = np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # eigenvalues -1, 1, 3
    with pytest.raises(ParameterError, match=r"inertia must be positive definite.*-1"):
        HeliParams(inertia=J)


def test_unknown_keyword_is_refused():
    with pytest.raises(TypeError):
        HeliParams(Ixx=0.1)  # type: ignore[call-arg]
