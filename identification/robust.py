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


def robust_residual(kind: str, c: float, r):
    """The residual whose square is 2 rho(r): r sqrt(2 rho(r) / r^2), elementwise.

    So 1/2 sum of its squares is the robust loss sum rho(r), exactly, and a
    least-squares solver (Levenberg-Marquardt, :mod:`identification.least_squares`)
    minimises the robust loss itself. Its sign is r's, and it is r where rho
    is quadratic (l2; huber for |r| <= c). With u = (r / c)^2:

        huber (|r| > c):  r sqrt(2 c |r| - c^2) / |r|
        cauchy:           r sqrt(log(1 + u) / u)

    (Triggs et al., "Bundle adjustment: a modern synthesis", 2000, sec. 3.3).
    The double ``where`` keeps the derivative finite at r = 0 (the factor
    there is 1, from its series 1 - u / 4 for cauchy).
    """
    if kind == "l2":
        return r
    a = jnp.abs(r)
    if kind == "huber":
        big = a > c
        a_safe = jnp.where(big, a, 2.0 * c)
        return jnp.where(big, r * jnp.sqrt(2.0 * c * a_safe - c * c) / a_safe, r)
    u = (r / c) ** 2
    ok = u > 1e-6
    u_safe = jnp.where(ok, u, 1.0)
    return r * jnp.where(ok, jnp.sqrt(jnp.log1p(u_safe) / u_safe), 1.0 - 0.25 * u)
