"""Gradient-safe elementwise math for the singular points of the model.

Every function here is safe by construction with the double-``where``
pattern: the argument of the dangerous operation is replaced by a harmless
value *before* the operation wherever the result is going to be discarded,
so that neither the value nor the gradient of the discarded branch can be
inf or NaN (a NaN in a discarded branch still poisons reverse-mode
gradients, because ``0 * nan = nan``).

All functions are dtype-polymorphic and elementwise (scalars or arrays).
"""

from __future__ import annotations

import jax.numpy as jnp

# Below this magnitude a quantity counts as zero for the safe functions.
# 1e-12 is far below any physical value of the model (slips ~1e-4, speeds
# ~1e-3 m/s) and far above float32's smallest normal number (1.2e-38), so
# squares of it do not underflow to zero in either precision.
_TINY = 1e-12


def safe_div(num, den, *, fallback=0.0):
    """``num / den`` where ``den != 0``, else ``fallback``; finite gradients.

    Args:
      num: numerator.
      den: denominator.
      fallback: value returned where ``den == 0`` (default 0).
    """
    ok = den != 0
    den_safe = jnp.where(ok, den, 1.0)
    return jnp.where(ok, num / den_safe, fallback)


def safe_norm(x, y):
    """``sqrt(x^2 + y^2)`` with a zero (not NaN) gradient at the origin."""
    sq = x * x + y * y
    ok = sq > _TINY * _TINY
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def safe_atan2(y, x):
    """``atan2(y, x)``, 0 with a zero gradient at ``(0, 0)``."""
    ok = (x * x + y * y) > _TINY * _TINY
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


def phi1(x):
    """``(1 - exp(-x)) / x``, equal to 1 at ``x = 0``; for ``x >= 0``.

    The first exponential-integrator function (Hochbruck & Ostermann,
    "Exponential integrators", Acta Numerica 19, 2010), written for a decay
    rate ``x = k h >= 0``. A 3-term Taylor series replaces the quotient
    below 1e-3, where the quotient would cancel catastrophically in float32
    (the series' error there is below x^3/24 < 1e-10).
    """
    small = x < 1e-3
    xs = jnp.where(small, 1.0, x)
    return jnp.where(small, 1.0 - x / 2.0 + x * x / 6.0, -jnp.expm1(-xs) / xs)


def wheelwise(a, like):
    """Shape a per-wheel array to broadcast against ``(4,) + like.shape``.

    Model functions treat per-wheel quantities as arrays with the wheel axis
    *first*, followed by any batch axes of the scalar quantities (``like``).
    For one vehicle that is just (4,); for the batched rollout it is (4, B),
    which keeps the batch as the fast (minor) axis: XLA's CPU code then
    vectorises over the batch rather than over four wheels, about twice as
    fast as the (B, 4) layout that ``vmap`` would give.

    Args:
      a: array whose leading axis is the wheel axis (4,), optionally
        followed by the batch axes already.
      like: a per-vehicle (scalar-per-instance) array.
    """
    a = jnp.asarray(a)
    missing = 1 + jnp.ndim(like) - a.ndim
    if missing <= 0:
        return a
    return a.reshape(a.shape + (1,) * missing)
