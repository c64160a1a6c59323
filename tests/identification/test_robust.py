"""Tests of :mod:`identification.robust`: the robust losses rho(r) and their IRLS weights psi(r) / r.

References, typed here in float64 NumPy from their definitions (Huber,
"Robust Statistics", 1981; the Cauchy or Lorentzian loss):

    l2:      rho(r) = r^2 / 2,                               psi(r) = r
    huber:   rho(r) = r^2 / 2 (|r| <= c), c (|r| - c / 2),   psi(r) = clip(r, -c, c)
    cauchy:  rho(r) = c^2 / 2 log(1 + (r / c)^2),            psi(r) = r / (1 + (r / c)^2)

and the weight of iteratively reweighted least squares, psi(r) / r, checked
against a central difference of the library's own rho divided by r, so
that the weights the uncertainty uses are those of the loss the fit
minimises.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from identification.robust import robust_rho, robust_weight

C = 1.5
R = np.concatenate([np.linspace(-20.0, 20.0, 401), [-C, C, 1e-9, -1e-9, 0.0]])


def _rho(kind, c, r):
    if kind == "l2":
        return 0.5 * r**2
    if kind == "huber":
        return np.where(np.abs(r) <= c, 0.5 * r**2, c * (np.abs(r) - 0.5 * c))
    return 0.5 * c**2 * np.log1p((r / c) ** 2)


def _psi(kind, c, r):
    if kind == "l2":
        return r
    if kind == "huber":
        return np.clip(r, -c, c)
    return r / (1.0 + (r / c) ** 2)


@pytest.mark.parametrize("kind", ["l2", "huber", "cauchy"])
def test_rho_and_weight_are_the_definitions(x64, kind):
    rho = np.asarray(robust_rho(kind, C, jnp.asarray(R)))
    weight = np.asarray(robust_weight(kind, C, jnp.asarray(R)))
    np.testing.assert_allclose(rho, _rho(kind, C, R), rtol=1e-14, atol=1e-300)
    nonzero = R != 0.0
    np.testing.assert_allclose(weight[nonzero], _psi(kind, C, R[nonzero]) / R[nonzero], rtol=1e-12)
    assert weight[~nonzero] == pytest.approx(1.0)  # the limit psi(r) / r at r = 0
    assert np.all(np.isfinite(rho)) and np.all(np.isfinite(weight))


@pytest.mark.parametrize("kind", ["l2", "huber", "cauchy"])
def test_weight_is_the_derivative_of_rho_over_r(x64, kind):
    """psi = d rho / d r by central differences of robust_rho (away from Huber's kink at |r| = c)."""
    r = R[(np.abs(R) > 1e-3) & (np.abs(np.abs(R) - C) > 1e-3)]
    h = 1e-6
    rho = lambda x: np.asarray(robust_rho(kind, C, jnp.asarray(x)))  # noqa: E731
    psi = (rho(r + h) - rho(r - h)) / (2 * h)
    np.testing.assert_allclose(np.asarray(robust_weight(kind, C, jnp.asarray(r))), psi / r, rtol=1e-7)


def test_huber_weight_has_a_finite_gradient_at_zero(x64):
    """The inner ``where`` keeps c / |r| from dividing by zero: d weight / d r at 0 is finite (0)."""
    g = jax.grad(lambda r: robust_weight("huber", C, r))(0.0)
    assert np.isfinite(float(g)) and float(g) == 0.0
