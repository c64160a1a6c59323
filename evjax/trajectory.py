"""The simulator's output type: one :class:`Trajectory` whatever the flags.

Frames and signs: MODEL.md section 1 (ISO 8855 body frame at the CG, earth
frame X, Y, psi; wheels FL, FR, RL, RR).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax

if TYPE_CHECKING:
    from evjax.powertrain.dtc import MotorSamples, MotorTrajectory


class Trajectory(NamedTuple):
    """A simulated trajectory; every field has a leading time axis.

    Per-wheel fields are (T, 4) with wheels (FL, FR, RL, RR); a batch adds a
    leading axis. Values are at the start of each step, t_k = k dt. Every
    simulation returns this type whatever its flags: the optional fields
    are None unless a flag asks for them, and the signals are None only
    where :func:`simulate_batch` keeps the summary alone.

    Attributes:
      time: t [s].
      X, Y: CG position in the earth frame [m].
      psi: heading [rad].
      vx, vy: body-frame CG velocity [m/s].
      yaw_rate: r [rad/s].
      ax, ay: body-frame accelerations at the CG [m/s^2].
      wheel_speed: wheel angular speeds omega [rad/s].
      slip_ratio: slip ratios lambda [-].
      slip_angle: slip angles alpha [rad].
      Fx, Fy: tire forces in the wheel frames [N].
      Fz: vertical loads [N].
      torque: drive torque at the wheels [N m].
      mu: road friction under each wheel [-].
      steer: front road-wheel angle applied [rad].
      motor: with ``motor_outputs`` (drive 'dtc'), the vehicle-rate motor
        outputs, a :class:`~evjax.powertrain.dtc.MotorTrajectory` of (T, 4)
        fields; else None.
      motor_samples: from :func:`motor_window` (and :func:`step` with
        ``motor_samples``), every DTC sample,
        :class:`~evjax.powertrain.dtc.MotorSamples` at the motor rate
        (leading axis the samples, dt / Ts per step); else None.
      summary: with ``summary`` (:func:`simulate_batch`), the per-run
        statistics of :mod:`evjax.summary`, a dict of (B,) arrays; else None.
    """

    time: jax.Array | None = None
    X: jax.Array | None = None
    Y: jax.Array | None = None
    psi: jax.Array | None = None
    vx: jax.Array | None = None
    vy: jax.Array | None = None
    yaw_rate: jax.Array | None = None
    ax: jax.Array | None = None
    ay: jax.Array | None = None
    wheel_speed: jax.Array | None = None
    slip_ratio: jax.Array | None = None
    slip_angle: jax.Array | None = None
    Fx: jax.Array | None = None
    Fy: jax.Array | None = None
    Fz: jax.Array | None = None
    torque: jax.Array | None = None
    mu: jax.Array | None = None
    steer: jax.Array | None = None
    motor: MotorTrajectory | None = None
    motor_samples: MotorSamples | None = None
    summary: dict | None = None


#: The simulated signals of a :class:`Trajectory` (its optional outputs apart).
TRAJECTORY_FIELDS = Trajectory._fields[:-3]
PER_WHEEL_FIELDS = ("wheel_speed", "slip_ratio", "slip_angle", "Fx", "Fy", "Fz", "torque", "mu")
