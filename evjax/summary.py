"""Per-run summary statistics of batched rollouts, from a trajectory or on the fly.

Two ways to the same statistics (:data:`SUMMARY_FIELDS`):

* :func:`summary_statistics` reduces a stored trajectory (leading axes
  (B, T)); its peaks are over the *kept* samples (every
  ``config.output_stride``-th step).
* :func:`fold_init`, :func:`fold_step` and :func:`fold_finish` carry running
  peaks through the rollout's scan (:func:`evjax.simulator.simulate_batch`
  with ``summary=True``), so that no trajectory is stored; their peaks are
  over *every* step, whatever the output stride, and the final speed is that
  of the final state (t = T dt) rather than of the last kept sample.

Units: accelerations m/s^2, slip ratio [-], slip angle rad, speed m/s.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from evjax.trajectory import TRAJECTORY_FIELDS

#: Friction-limit thresholds of the summary statistics and of
#: :func:`evjax.plotting.batch_summary`: a run "reaches the friction limit"
#: when any wheel's |slip ratio| exceeds 0.2 [-] or its |slip angle|
#: exceeds 0.1 rad at any sample. Both lie well inside the
#: sliding region of the default Dugoff tyre (MODEL.md section 5): it starts
#: to saturate at sigma = 1, i.e. Cx |lambda| = mu Fz (1 + lambda) / 2, about
#: |lambda| = 0.05 for Cx = 37407 N, Fz = 3.8 kN, mu = 0.9; at |lambda| = 0.2
#: it transmits ~86 % of mu Fz, and Cy tan(0.1 rad) = 5.2 kN exceeds mu Fz.
SLIP_RATIO_LIMIT = 0.2
SLIP_ANGLE_LIMIT = 0.1

SUMMARY_FIELDS = (
    "peak_abs_ay", "peak_abs_ax", "max_abs_slip_ratio", "max_abs_slip_angle", "final_speed",
    "reached_limit", "finite",
)


def _finish(peak_ay, peak_ax, slip_ratio, slip_angle, speed, finite) -> dict:
    """The statistics dict; a non-finite run's statistics are NaN."""
    finite = finite & jnp.isfinite(peak_ay + peak_ax + slip_ratio + slip_angle + speed)
    nan = jnp.nan

    def keep(x):
        return jnp.where(finite, x, nan)

    out = dict(
        peak_abs_ay=keep(peak_ay),
        peak_abs_ax=keep(peak_ax),
        max_abs_slip_ratio=keep(slip_ratio),
        max_abs_slip_angle=keep(slip_angle),
        final_speed=keep(speed),
    )
    out["reached_limit"] = finite & ((slip_ratio > SLIP_RATIO_LIMIT) | (slip_angle > SLIP_ANGLE_LIMIT))
    out["finite"] = finite
    return out


def summary_statistics(traj) -> dict:
    """Per-run statistics of a batched trajectory, in ``jnp`` (runs on the device).

    Args:
      traj: a :class:`~evjax.trajectory.Trajectory` with leading axes (B, T).

    Returns:
      ``{name: (B,) array}`` for :data:`SUMMARY_FIELDS`: max_t |ay|,
      max_t |ax| [m/s^2]; max over t and wheels of |slip ratio| [-] and
      |slip angle| [rad]; sqrt(vx^2 + vy^2) at the last sample [m/s];
      ``reached_limit`` (any wheel past :mod:`evjax.plotting`'s
      ``SLIP_RATIO_LIMIT`` or ``SLIP_ANGLE_LIMIT``) and ``finite`` (every value of the run
      finite), as bools. A non-finite run's statistics are NaN.
    """
    b = traj.time.shape[0]
    finite = jnp.ones((b,), bool)
    for name in TRAJECTORY_FIELDS:
        finite &= jnp.all(jnp.isfinite(getattr(traj, name).reshape(b, -1)), axis=1)

    def peak(x):
        return jnp.max(jnp.abs(x.reshape(b, -1)), axis=1)

    speed = jnp.hypot(traj.vx[:, -1], traj.vy[:, -1])
    return _finish(peak(traj.ay), peak(traj.ax), peak(traj.slip_ratio), peak(traj.slip_angle), speed, finite)


class SummaryFold(NamedTuple):
    """The running statistics a rollout carries (per vehicle: scalars or (B,)).

    Attributes:
      peak_ay, peak_ax: max |ay|, max |ax| so far [m/s^2].
      slip_ratio, slip_angle: max over the wheels of |slip ratio| [-] and
        |slip angle| [rad] so far (the simulator folds |tan(alpha)| instead
        and takes the arctangent at the end: it is monotonic, so the same
        peak without an arctangent every step).
      finite: every sample so far finite (bool).
    """

    peak_ay: jax.Array
    peak_ax: jax.Array
    slip_ratio: jax.Array
    slip_angle: jax.Array
    finite: jax.Array


def fold_init(like) -> SummaryFold:
    """Empty running statistics for vehicles shaped like ``like`` (e.g. vx)."""
    zero = jnp.zeros_like(like)
    return SummaryFold(zero, zero, zero, zero, jnp.ones(jnp.shape(like), bool))


def fold_step(acc: SummaryFold, out) -> SummaryFold:
    """``acc`` updated with one step's sample ``out`` (a
    :class:`~evjax.trajectory.Trajectory` of per-vehicle (B,) and per-wheel
    (4, B) arrays).

    The maxima propagate NaN (``jnp.maximum``), and the sum of the state's
    fields and the tire forces is checked for finiteness, so that ``finite``
    is false once any of them was NaN or infinite (or their sum overflowed).
    The loads, the friction and the steer are not summed: the loads are
    clipped shares of m g, and the others are inputs, checked before the
    rollout (:func:`evjax.validate_maneuver`).
    """
    wheels = lambda x: jnp.max(jnp.abs(x), axis=0)  # noqa: E731
    total = out.X + out.Y + out.psi + out.vx + out.vy + out.yaw_rate
    for x in (out.wheel_speed, out.torque, out.Fx, out.Fy):
        total = total + jnp.sum(x, axis=0)
    return SummaryFold(
        peak_ay=jnp.maximum(acc.peak_ay, jnp.abs(out.ay)),
        peak_ax=jnp.maximum(acc.peak_ax, jnp.abs(out.ax)),
        slip_ratio=jnp.maximum(acc.slip_ratio, wheels(out.slip_ratio)),
        slip_angle=jnp.maximum(acc.slip_angle, wheels(out.slip_angle)),
        finite=acc.finite & jnp.isfinite(total),
    )


def fold_finish(acc: SummaryFold, final_vx, final_vy) -> dict:
    """The statistics of :data:`SUMMARY_FIELDS` from the running ones and
    the final state's velocities, as :func:`summary_statistics` gives them
    (peaks over every step; final speed at t = T dt)."""
    speed = jnp.hypot(final_vx, final_vy)
    return _finish(acc.peak_ay, acc.peak_ax, acc.slip_ratio, acc.slip_angle, speed, acc.finite)
