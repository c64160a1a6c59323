"""The robust losses of a fit: rho(r) and the IRLS weight psi(r) / r.

For a normalised residual r (dimensionless: model minus log over the
signal's scale) and a scale c in the same units,

    l2:      rho(r) = r^2 / 2
    huber:   rho(r) = r^2 / 2 for |r| <= c,  c (|r| - c / 2) beyond
    cauchy:  rho(r) = c^2 / 2 log(1 + (r / c)^2)

(Huber, "Robust Statistics", 1981; the Cauchy or Lorentzian loss). The
fit (:mod:`identification.fit`) minimises their sum; the Gauss-Newton
uncertainty (:mod:`identification.uncertainty`) weighs each residual's
row by psi(r) / r = rho'(r) / r, the weight of iteratively reweighted
least squares at the optimum.
"""

from __future__ import annotations

import jax.numpy as jnp


def robust_rho(kind: str, c: float, r):
    """rho(r) of the loss ``kind`` (``"l2"``, ``"huber"``, ``"cauchy"``), elementwise."""
    if kind == "l2":
        return 0.5 * r * r
    if kind == "huber":
        a = jnp.abs(r)
        return jnp.where(a <= c, 0.5 * r * r, c * (a - 0.5 * c))
    return 0.5 * c * c * jnp.log1p((r / c) ** 2)


def robust_weight(kind: str, c: float, r):
    """IRLS weight psi(r) / r of the loss ``kind``, elementwise (1 for l2).

    The inner ``where`` keeps Huber's c / |r| from dividing by 0 at r = 0.
    """
    if kind == "l2":
        return jnp.ones_like(r)
    if kind == "huber":
        a = jnp.abs(r)
        return jnp.where(a <= c, 1.0, c / jnp.where(a <= c, 1.0, a))
    return 1.0 / (1.0 + (r / c) ** 2)
