"""Tests of symheli.basis against numpy formulas written out independently."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from symheli.basis import (
    PAPER_BASIS_FUNCTIONS,
    paper_basis,
    polynomial_basis,
    quadratic_basis,
    quadratic_matrix,
    quadratic_weights,
)
from symheli.errors import ShapeError


def _eval(expr: ca.SX, x: ca.SX, pt: np.ndarray) -> np.ndarray:
    return np.array(ca.Function("e", [x], [expr])(pt)).reshape(-1)


@pytest.mark.parametrize("n", [1, 2, 6])
def test_paper_basis_is_elementwise_in_blocks(n: int) -> None:
    x = ca.SX.sym("x", n)
    pt = np.random.default_rng(n).uniform(-2, 2, n)
    expected = np.concatenate([pt, pt**2, pt**3, np.sin(pt), np.sin(2 * pt), np.tanh(pt), np.tanh(2 * pt)])
    phi = paper_basis(x)
    assert phi.shape == (7 * n, 1)
    assert len(PAPER_BASIS_FUNCTIONS) == 7
    np.testing.assert_allclose(_eval(phi, x, pt), expected, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(_eval(phi, x, np.zeros(n)), np.zeros(7 * n))


def test_quadratic_basis_monomials() -> None:
    x = ca.SX.sym("x", 3)
    pt = np.array([0.3, -1.2, 2.0])
    a, b, c = pt
    expected = [a * a, a * b, a * c, b * b, b * c, c * c]
    np.testing.assert_allclose(_eval(quadratic_basis(x), x, pt), expected, rtol=1e-15)


@pytest.mark.parametrize(("n", "lo", "hi"), [(2, 1, 3), (3, 2, 4), (4, 1, 1)])
def test_polynomial_basis_count_and_degree(n: int, lo: int, hi: int) -> None:
    x = ca.SX.sym("x", n)
    phi = polynomial_basis(x, hi, lo)
    count = sum(math.comb(n + d - 1, d) for d in range(lo, hi + 1))
    assert phi.numel() == count
    # homogeneity: Φ(s x) has entries s^deg Φ(x) with deg in [lo, hi]
    pt = np.random.default_rng(0).uniform(0.5, 1.5, n)
    ratio = _eval(phi, x, 2.0 * pt) / _eval(phi, x, pt)
    degs = np.log2(ratio)
    np.testing.assert_allclose(degs, np.round(degs), atol=1e-12)
    assert degs.min() == pytest.approx(lo) and degs.max() == pytest.approx(hi)


def test_quadratic_weights_represent_the_form() -> None:
    rng = np.random.default_rng(3)
    n = 4
    P = rng.normal(size=(n, n))
    x = ca.SX.sym("x", n)
    Gamma = quadratic_weights(P)
    for _ in range(5):
        pt = rng.normal(size=n)
        assert float(Gamma @ _eval(quadratic_basis(x), x, pt)) == pytest.approx(pt @ P @ pt, rel=1e-13)
    Ps = 0.5 * (P + P.T)
    np.testing.assert_allclose(quadratic_matrix(Gamma, n), Ps, rtol=1e-14, atol=1e-14)


def test_basis_errors_name_the_argument() -> None:
    x = ca.SX.sym("x", 2)
    with pytest.raises(ShapeError, match="max_degree"):
        polynomial_basis(x, 0, 1)
    with pytest.raises(ShapeError, match="min_degree"):
        polynomial_basis(x, 2, 0)
    with pytest.raises(ShapeError, match="x must be"):
        paper_basis(ca.SX.sym("X", 2, 2))
    with pytest.raises(ShapeError, match="Gamma has the wrong length"):
        quadratic_matrix(np.ones(4), 2)
    with pytest.raises(ShapeError, match="P must be a square"):
        quadratic_weights(np.ones((2, 3)))
