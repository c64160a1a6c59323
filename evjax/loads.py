"""Vertical tire loads with longitudinal and lateral load transfer.

MODEL.md section 4 (paper eq. 13, corrected). Body frame ISO 8855; ax > 0
accelerating moves load to the rear, ay > 0 (turning left) moves load to
the right wheels (FR, RR). Wheels ordered (FL, FR, RL, RR).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from evjax._math import clip
from evjax.params import VehicleParams


def wheel_loads(vehicle: VehicleParams, ax, ay):
    """Static loads plus load transfer, per wheel [N], shape (4,).

        Fz_front = m (lR g - h ax) / L,   Fz_rear = m (lF g + h ax) / L
        Fz1 = Fz_front (1/2 - h ay / (bF g)),  Fz2 = Fz_front (1/2 + h ay / (bF g))
        Fz3 = Fz_rear  (1/2 - h ay / (bR g)),  Fz4 = Fz_rear  (1/2 + h ay / (bR g))

    Lift-off: MODEL.md clamps each load at 0. Clamping a load alone would
    let the four sum to more than m g once a wheel lifts, so the code clamps
    the *shares* instead: the front share of m g and each axle's left share
    lie in [0, 1]. Within the range where no wheel lifts this is the formula
    above; beyond it the lifted wheel carries 0 and its partner the whole
    axle load, and the loads always sum to m g.

    Args:
      vehicle: vehicle parameters.
      ax, ay: body accelerations driving the transfer [m/s^2] (the lagged
        ones in the simulator).
    """
    with jax.named_scope("loads"):
        m, g, h = vehicle.m, vehicle.g, vehicle.h
        wheelbase = vehicle.lf + vehicle.lr
        weight = m * g
        front_share = clip((vehicle.lr * g - h * ax) / (wheelbase * g), 0.0, 1.0)
        fz_front = weight * front_share
        fz_rear = weight - fz_front
        left_front = clip(0.5 - h * ay / (vehicle.bf * g), 0.0, 1.0)
        left_rear = clip(0.5 - h * ay / (vehicle.br * g), 0.0, 1.0)
        return jnp.stack([
            fz_front * left_front,
            fz_front * (1.0 - left_front),
            fz_rear * left_rear,
            fz_rear * (1.0 - left_rear),
        ])
