"""The in-wheel drives' torque-speed envelope and the 'lag' drive's rate (MODEL.md section 6).

Torques are at the wheel (motor torque times the gear
ratio G), positive driving the car forward; omega is the wheel speed
[rad/s]. Regenerative braking is negative torque under the same envelope.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from evjax._math import clip, maximum, minimum

if TYPE_CHECKING:
    from evjax.params import DriveParams

# Below this wheel speed [rad/s] the power limit P_max / |omega| is not
# evaluated (it would exceed the torque limit by orders of magnitude there);
# it keeps the quotient finite at standstill.
_OMEGA_FLOOR = 1e-3


def torque_limit(drive: DriveParams, omega):
    """Largest wheel torque magnitude the drive can give at ``omega`` [N m].

        T_lim = min(G Tm_max, P_max / |omega|)
    """
    return minimum(drive.p_max / maximum(jnp.abs(omega), _OMEGA_FLOOR), drive.gear * drive.tm_max)


# The speed limiter's fade band: driving torque goes from the full envelope
# at n_max to zero at (1 + _FADE) n_max.
_FADE = 0.1


def speed_fade(drive: DriveParams, omega):
    """Fraction of the envelope left for driving torque at wheel speed ``omega`` [-].

        f = clip(((1 + 0.1) n_max / G - |omega|) / (0.1 n_max / G), 0, 1)

    1 up to the top motor speed n_max, 0 from 1.1 n_max (the speed limiter;
    :class:`~evjax.params.DriveParams`). Piecewise linear, so its gradient
    is finite everywhere.
    """
    w_top = drive.n_max / drive.gear
    return clip(((1.0 + _FADE) * w_top - jnp.abs(omega)) / (_FADE * w_top), 0.0, 1.0)


def clamp_torque(drive: DriveParams, torque_request, omega):
    """A wheel torque request clamped to the torque-speed envelope [N m].

    |T| <= G Tm_max and |T omega| <= P_max (MODEL.md section 6), and the
    driving torque (T omega > 0) faded to zero above the top motor speed
    (:func:`speed_fade`); this is the 'ideal' drive's torque.
    """
    limit = torque_limit(drive, omega)
    faded = limit * speed_fade(drive, omega)
    forward = omega >= 0.0
    upper = jnp.where(forward, faded, limit)
    lower = jnp.where(forward, -limit, -faded)
    return clip(torque_request, lower, upper)


def lag_torque_rate(drive: DriveParams, torque, torque_request, omega):
    """d T / dt of the 'lag' drive [N m / s]: a first-order lag tau_m.

        dT/dt = (clamp(T_ref, omega) - T) / tau_m

    The simulator's step clamps once, at the step start's omega, and holds
    the clamped reference over the step (:class:`evjax.powertrain.drives.LagDrive`);
    this function clamps at the ``omega`` it is given.
    """
    return (clamp_torque(drive, torque_request, omega) - torque) / drive.tau_m

