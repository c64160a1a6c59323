"""Torque-level in-wheel drives: the envelope, 'ideal' and 'lag'.

MODEL.md section 6. Torques are at the wheel (motor torque times the gear
ratio G), positive driving the car forward; omega is the wheel speed
[rad/s]. Regenerative braking is negative torque under the same envelope.
"""

from __future__ import annotations

import jax.numpy as jnp

from evjax.params import DriveParams

# Below this wheel speed [rad/s] the power limit P_max / |omega| is not
# evaluated (it would exceed the torque limit by orders of magnitude there);
# it keeps the quotient finite at standstill.
_OMEGA_FLOOR = 1e-3


def torque_limit(drive: DriveParams, omega):
    """Largest wheel torque magnitude the drive can give at ``omega`` [N m].

        T_lim = min(G Tm_max, P_max / |omega|)
    """
    return jnp.minimum(drive.gear * drive.tm_max, drive.p_max / jnp.maximum(jnp.abs(omega), _OMEGA_FLOOR))


def clamp_torque(drive: DriveParams, torque_request, omega):
    """A wheel torque request clamped to the torque-speed envelope [N m].

    |T| <= G Tm_max and |T omega| <= P_max (MODEL.md section 6); this is the
    'ideal' drive's torque.
    """
    limit = torque_limit(drive, omega)
    return jnp.clip(torque_request, -limit, limit)


def lag_torque_rate(drive: DriveParams, torque, torque_request, omega):
    """d T / dt of the 'lag' drive [N m / s]: a first-order lag tau_m.

        dT/dt = (clamp(T_ref, omega) - T) / tau_m
    """
    return (clamp_torque(drive, torque_request, omega) - torque) / drive.tau_m


DRIVES = ("ideal", "lag")
