"""The driver: a PI speed controller and a pure-pursuit path follower.

MODEL.md section 7. Both are discrete controllers sampled once per vehicle
step (zero-order hold over the step). Earth frame X, Y and heading psi as
in MODEL.md section 1; steering angles are road-wheel angles, > 0 left.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from evjax._math import arctan, safe_div, sincos
from evjax.params import DriverParams, VehicleParams


class DriverState(NamedTuple):
    """Memory of the driver.

    Attributes:
      speed_int: integral of the speed error v_ref - vx [m].
      path_s: progress along the reference path (arc length) [m].
    """

    speed_int: jax.Array
    path_s: jax.Array


def speed_control_torque(vehicle: VehicleParams, driver: DriverParams, speed_int, v_ref, vx, dt):
    """PI speed control: total wheel torque and the new integral.

        a_cmd = clip(kp (v_ref - vx) + ki I, a_min, a_max)
        T_total = (m + 4 Jw / R^2) R a_cmd

    The integral I stops growing while a_cmd is saturated in the direction
    of the error (conditional integration, against wind-up).

    Args:
      vehicle, driver: parameters.
      speed_int: integral of the speed error [m].
      v_ref: reference speed [m/s].
      vx: longitudinal speed [m/s].
      dt: sample period [s].

    Returns:
      (total torque at the wheels [N m], new integral [m]).
    """
    err = v_ref - vx
    a_raw = driver.kp * err + driver.ki * speed_int
    a_cmd = jnp.clip(a_raw, driver.a_min, driver.a_max)
    winding = ((a_raw >= driver.a_max) & (err > 0)) | ((a_raw <= driver.a_min) & (err < 0))
    new_int = jnp.where(winding, speed_int, speed_int + err * dt)
    m_eff = vehicle.m + 4.0 * vehicle.jw / vehicle.radius**2
    return m_eff * vehicle.radius * a_cmd, new_int


def _path_point(path_x, path_y, ds, s):
    """Point and unit tangent of a polyline at arc length ``s``.

    The polyline's points ``(path_x, path_y)``, each (..., P), are spaced
    ``ds`` apart; ``s`` and ``ds`` have the leading shape (...). Beyond
    either end the end segment is extended as a straight line.
    """
    n = path_x.shape[-1]
    q = s / ds
    i = jnp.clip(jnp.floor(q).astype(jnp.int32), 0, n - 2)
    frac = q - i
    take = lambda a, j: jnp.take_along_axis(a, j[..., None], axis=-1)[..., 0]  # noqa: E731
    x0, y0 = take(path_x, i), take(path_y, i)
    sx, sy = take(path_x, i + 1) - x0, take(path_y, i + 1) - y0
    norm = jnp.maximum(jnp.sqrt(sx * sx + sy * sy), 1e-9)
    return x0 + frac * sx, y0 + frac * sy, sx / norm, sy / norm


def pure_pursuit(vehicle: VehicleParams, driver: DriverParams, path_s, path_x, path_y, path_ds, x, y, psi):
    """Pure-pursuit steering towards the path point one look-ahead ahead.

    The progress s along the path is advanced by projecting the CG onto the
    local tangent (one Gauss-Newton step a sample, exact for straight
    segments). With the goal point G = path(s + b) expressed from the rear
    axle in the body frame as (dx, dy) and l_d^2 = dx^2 + dy^2:

        kappa = 2 dy / l_d^2,   delta = atan(L kappa)

    (Coulter, "Implementation of the pure pursuit path tracking algorithm",
    CMU-RI-TR-92-01, 1992), clipped to +- max_steer.

    Args:
      vehicle, driver: parameters (b = driver.lookahead, L = lF + lR).
      path_s: current progress [m].
      path_x, path_y: (P,) path points [m] (earth frame), spaced ``path_ds``
        along the path; (B, P) with a batch (B,) of the other arguments.
      path_ds: spacing [m].
      x, y, psi: CG position [m] and heading [rad].

    Returns:
      (steer angle [rad], new progress [m]).
    """
    px, py, tx, ty = _path_point(path_x, path_y, path_ds, path_s)
    new_s = path_s + (x - px) * tx + (y - py) * ty
    gx, gy, _, _ = _path_point(path_x, path_y, path_ds, new_s + driver.lookahead)
    s, c = sincos(psi)
    ex = gx - (x - vehicle.lr * c)  # goal relative to the rear axle
    ey = gy - (y - vehicle.lr * s)
    dx = c * ex + s * ey
    dy = -s * ex + c * ey
    kappa = safe_div(2.0 * dy, dx * dx + dy * dy)
    steer = arctan((vehicle.lf + vehicle.lr) * kappa)
    return jnp.clip(steer, -driver.max_steer, driver.max_steer), new_s
