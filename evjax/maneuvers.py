"""A library of standard manoeuvres, and random ones for training and fitting.

Every builder returns an :class:`evjax.Maneuver` (built with
:func:`evjax.make_maneuver`) on the grid t_k = k dt, k = 0..T-1, with
T = round(duration / dt). Options are keyword-only; ``dt`` [s] defaults to
1e-3 (the simulator's default step), ``dtype=None`` gives JAX's default
float. Deterministic manoeuvres are built with numpy (they are inputs, not
traced); :func:`random_maneuver` is pure ``jax.numpy`` with static shapes so
that it can be jitted and vmapped over PRNG keys.

Conventions (MODEL.md sections 1 and 7): SI units; ISO 8855 frames (x
forward, y left, yaw rate > 0 turning left); road-wheel steer angle > 0
turns left; wheel order (FL, FR, RL, RR); torques at the wheel, > 0
driving; the car starts at the origin heading along +X at ``v0``.

Open-loop steer amplitudes are set from the linear bicycle model with the
default parameters (MODEL.md section 2):

    delta = ay L (1 + K v^2) / v^2,   K = m (lR - lF) / (2 Cy L^2)

(K = 7.5e-4 s^2/m^2: the car understeers), so they scale with the stated
lateral acceleration rather than being magic numbers.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from evjax import _prng
from evjax._jit import jit
from evjax._math import materialize, sincos
from evjax.maneuver import SIGNALS, Maneuver, make_maneuver
from evjax.params import DEFAULT_DRIVE, DEFAULT_VEHICLE
from evjax.tire import DEFAULT_CY

# Default vehicle (MODEL.md section 2, evjax.params.DEFAULT_VEHICLE) used to
# size open-loop inputs. Kept as plain floats: builders do not take parameters.
_M = DEFAULT_VEHICLE["m"]  # mass [kg]
_LF, _LR = DEFAULT_VEHICLE["lf"], DEFAULT_VEHICLE["lr"]  # CG to front / rear axle [m]
_L = _LF + _LR  # wheelbase [m]
_CY = DEFAULT_CY  # cornering stiffness per tire [N/rad]
_G = DEFAULT_VEHICLE["g"]  # gravity [m/s^2]
_K_US = _M * (_LR - _LF) / (2.0 * _CY * _L**2)  # understeer gradient [s^2/m^2]
# G Tm_max: the drive's torque limit at the wheel [N m]
_WHEEL_TORQUE_MAX = DEFAULT_DRIVE["gear"] * DEFAULT_DRIVE["tm_max"]
_KMH = 1.0 / 3.6  # km/h -> m/s


def linear_steer(ay, speed):
    """Road-wheel angle giving a steady lateral acceleration (linear bicycle model).

        delta = ay L (1 + K v^2) / v^2,  K = m (lR - lF) / (2 Cy L^2)

    with the default vehicle of MODEL.md section 2. Works on floats, numpy
    and jax arrays.

    Args:
      ay: steady-state lateral acceleration [m/s^2], > 0 for a left turn.
      speed: forward speed v [m/s], > 0.

    Returns:
      The road-wheel steer angle [rad].
    """
    return ay * _L * (1.0 + _K_US * speed**2) / speed**2


def _num_steps(duration: float, dt: float) -> int:
    if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt: must be a positive finite float, got {dt!r}")
    if not (isinstance(duration, (int, float)) and duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration: must be a positive finite number, got {duration!r}")
    n = int(round(duration / dt))
    if n < 1:
        raise ValueError(f"duration: {duration!r} is shorter than one step dt={dt!r}")
    return n


def _grid(duration: float, dt: float) -> np.ndarray:
    """t_k = k dt, k = 0..T-1 [s] (float64 numpy)."""
    return np.arange(_num_steps(duration, dt)) * float(dt)


def _hann_bump(t, start, width):
    """sin^2 bump: 0 outside [start, start + width], peak 1 at the centre."""
    x = (t - start) / width
    # Exactly 0 outside (sin(pi)^2 is 1.5e-32, not 0, in floating point).
    return np.where((x > 0.0) & (x < 1.0), np.sin(np.pi * x) ** 2, 0.0)


def _smooth_ramp(t, start, rise):
    """Smooth 0 -> 1 ramp (raised cosine) over [start, start + rise]."""
    x = np.clip((t - start) / rise, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * x))


def _uniform_path(x, y, ds):
    """Resample a dense polyline (x, y) at uniform arc-length spacing ``ds``.

    Returns (P, 2) points, P >= 2, covering the whole polyline.
    """
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    grid = np.arange(0.0, s[-1] + 1e-12, ds)
    if grid.size < 2:
        raise ValueError(f"path_ds: {ds!r} is longer than the path ({s[-1]:.3g} m)")
    return np.stack([np.interp(grid, s, x), np.interp(grid, s, y)], axis=-1)


# ----------------------------------------------------------------------------
# Deterministic manoeuvres
# ----------------------------------------------------------------------------


def paper(*, speed=20.0, amplitude=0.03, pulse_width=3.0, left_start=1.0, right_start=5.0,
          duration=10.0, dt=1e-3, dtype=None) -> Maneuver:
    """The source paper's test: constant speed, a left then a right steer pulse.

    The car runs at ``speed`` held by the PI speed controller
    (speed_control = 1, v_ref = v0 = speed) while the front road wheels are
    steered by a smooth left pulse then a smooth right pulse, each a sin^2
    (Hann) bump:

        delta(t) = A sin^2(pi (t - t1) / w)  on [t1, t1 + w],
                 - A sin^2(pi (t - t2) / w)  on [t2, t2 + w],  0 elsewhere.

    Args:
      speed: speed [m/s]; default 20, as in the paper.
      amplitude: peak road-wheel angle A [rad]; default 0.03 (the paper's
        about 0.03 rad; about 3.7 m/s^2 of lateral acceleration at 20 m/s).
      pulse_width: duration w of each pulse [s]; default 3 (slow enough for
        the car to settle into quasi-steady cornering).
      left_start, right_start: start times t1, t2 of the left and right
        pulses [s]; defaults 1 and 5 (a straight run-in, then 1 s straight
        between the pulses).
      duration: length [s]; default 10, the paper's test.
      dt: time step [s].
      dtype: floating dtype of the signals.
    """
    t = _grid(duration, dt)
    steer = amplitude * (_hann_bump(t, left_start, pulse_width) - _hann_bump(t, right_start, pulse_width))
    return make_maneuver(t.size, dt, steer=steer, v_ref=speed, speed_control=1.0, v0=speed, dtype=dtype)


def step_steer(*, speed=80.0 * _KMH, ay=4.0, amplitude=None, start=0.5, rise=0.15,
               duration=5.0, dt=1e-3, dtype=None) -> Maneuver:
    """ISO 7401 step steer (lateral transient response, step input).

    At 80 km/h, speed held by the PI speed controller, the road-wheel angle
    ramps linearly from 0 to ``amplitude`` in ``rise`` seconds starting at
    ``start`` and is then held. ISO 7401's step input is a rapid steer to
    an angle giving a steady-state lateral acceleration of 4 m/s^2 at
    80 km/h (the defaults here).

    Args:
      speed: test speed [m/s]; default 80 km/h (ISO 7401's standard speed).
      ay: target steady lateral acceleration [m/s^2] used to size the
        amplitude; default 4 (ISO 7401).
      amplitude: road-wheel angle [rad]; default ``linear_steer(ay, speed)``,
        about 0.028 rad (linear bicycle model, default vehicle).
      start: time the ramp starts [s]; default 0.5 (straight run-in).
      rise: ramp time [s]; default 0.15 (a rapid input, faster than the
        car's yaw response of about 0.3 s, yet finite, as a driver's or a
        steering robot's is).
      duration: length [s]; default 5 (the yaw rate settles in about 1 s).
      dt: time step [s].
      dtype: floating dtype of the signals.
    """
    if amplitude is None:
        amplitude = linear_steer(ay, speed)
    t = _grid(duration, dt)
    steer = amplitude * np.clip((t - start) / rise, 0.0, 1.0)
    return make_maneuver(t.size, dt, steer=steer, v_ref=speed, speed_control=1.0, v0=speed, dtype=dtype)


def sine_with_dwell(*, speed=80.0 * _KMH, amplitude=None, frequency=0.7, dwell=0.5, start=0.5,
                    duration=5.0, dt=1e-3, dtype=None) -> Maneuver:
    """FMVSS 126 sine with dwell (electronic stability control test).

    The car coasts from 80 km/h (no torque, no speed control); the steer is
    one 0.7 Hz sine period with a 500 ms dwell at its second (negative)
    peak, starting at t0 = ``start``; with tau = t - t0 and f the frequency:

        delta = A sin(2 pi f tau)            0 <= tau < 3 / (4 f)
              = -A                           3 / (4 f) <= tau < 3 / (4 f) + dwell
              = A sin(2 pi f (tau - dwell))  up to tau = 1 / f + dwell, then 0.

    FMVSS 126 scales the steering-wheel angle that gives 0.3 g in a slowly
    increasing steer test by factors up to 6.5; here the amplitude is a
    road-wheel angle, 5 x the linear-model steady-state angle for 0.3 g at
    the test speed (5 x 0.0206 = 0.103 rad), a severe but not extreme
    step of the standard's amplitude sequence.

    Args:
      speed: initial speed [m/s]; default 80 km/h (FMVSS 126).
      amplitude: road-wheel amplitude A [rad], > 0 turns left first;
        default ``5 * linear_steer(0.3 g, speed)``, about 0.10 rad.
      frequency: sine frequency f [Hz]; default 0.7 (FMVSS 126).
      dwell: dwell at the negative peak [s]; default 0.5 (FMVSS 126).
      start: start of the steer [s]; default 0.5.
      duration: length [s]; default 5 (the standard judges the yaw rate
        1.0 s and 1.75 s after the steer ends, at about 2.4 s here).
      dt: time step [s].
      dtype: floating dtype of the signals.
    """
    if amplitude is None:
        amplitude = 5.0 * linear_steer(0.3 * _G, speed)
    t = _grid(duration, dt)
    tau = t - start
    quarter3 = 0.75 / frequency
    end = 1.0 / frequency + dwell
    sine1 = np.sin(2 * np.pi * frequency * tau)
    sine2 = np.sin(2 * np.pi * frequency * (tau - dwell))
    steer = np.select(
        [tau < 0, tau < quarter3, tau < quarter3 + dwell, tau < end], [0.0, sine1, -1.0, sine2], default=0.0
    )
    return make_maneuver(t.size, dt, steer=amplitude * steer, v0=speed, dtype=dtype)


def lane_change_profile(x, *, offset=3.5, entry=15.0, change=30.0, hold=25.0, change_back=25.0):
    """Lateral offset y(x) of the double-lane-change reference path [m].

    Straight for ``entry`` metres, a raised-cosine change to ``offset`` over
    ``change`` metres, held for ``hold`` metres, a raised-cosine change back
    over ``change_back`` metres, straight beyond (ISO 3888-1's section
    lengths).
    """
    x = np.asarray(x, dtype=float)
    x1 = entry + change
    x2 = x1 + hold
    up = 0.5 * (1.0 - np.cos(np.pi * np.clip((x - entry) / change, 0.0, 1.0)))
    down = 0.5 * (1.0 - np.cos(np.pi * np.clip((x - x2) / change_back, 0.0, 1.0)))
    return offset * (up - down)


def double_lane_change(*, speed=60.0 * _KMH, offset=3.5, entry=15.0, change=30.0, hold=25.0,
                       change_back=25.0, path_ds=0.5, duration=8.0, dt=1e-3, dtype=None) -> Maneuver:
    """ISO 3888-1 double lane change, driven by the pure-pursuit driver.

    The reference path is the lane centre line y(x) of
    :func:`lane_change_profile` (straight 15 m, raised-cosine change over
    30 m to +3.5 m, hold 25 m, change back over 25 m, straight beyond: the
    section lengths of ISO 3888-1), resampled to points at uniform arc
    length ``path_ds``. Steering is the pure-pursuit driver only
    (path_follow = 1, open-loop steer 0), speed is held by the PI speed
    controller (v0 = v_ref = speed). The path covers ``speed * duration``
    plus 50 m, so the driver never runs off its end.

    Speed: ISO 3888-1 drives at 80 km/h, but judges the car by cones whose
    lanes are wider than the car, so a real driver cuts the corners. The
    driver model follows the centre line instead: a raised cosine of height
    A over length l has a peak curvature A pi^2 / (2 l^2), so following it
    at 80 km/h asks for 9.5 m/s^2 (first change) and 13.6 m/s^2 (second),
    more than dry friction gives (0.9 g = 8.8 m/s^2), and the default car
    spins out in the second change. The default is therefore 60 km/h (5.3
    and 7.7 m/s^2: a hard but feasible manoeuvre); pass
    ``speed=80 / 3.6`` for the standard's speed as a limit test. At
    50 km/h the car follows the centre line within about 0.35 m.

    Args:
      speed: test speed [m/s]; default 60 km/h (see above; ISO 3888-1's
        own is 80 km/h).
      offset: lateral offset of the middle lane [m]; default 3.5.
      entry, change, hold, change_back: section lengths [m]; defaults 15,
        30, 25, 25 (ISO 3888-1).
      path_ds: spacing of the path points [m]; default 0.5 (a tenth of the
        5 m look-ahead).
      duration: length [s]; default 8 (about 180 m at 80 km/h: the
        manoeuvre and 80 m of straight after it).
      dt: time step [s].
      dtype: floating dtype of the signals.
    """
    t = _grid(duration, dt)
    length = max(speed * duration, entry + change + hold + change_back) + 50.0
    x = np.linspace(0.0, length, int(np.ceil(length / 0.01)) + 1)
    y = lane_change_profile(x, offset=offset, entry=entry, change=change, hold=hold, change_back=change_back)
    path = _uniform_path(x, y, path_ds)
    return make_maneuver(
        t.size, dt, v_ref=speed, speed_control=1.0, path_follow=1.0, path=path, path_ds=path_ds,
        v0=speed, dtype=dtype,
    )


def constant_radius(*, radius=40.0, v_start=5.0, ay_end=0.9 * _G, path_ds=0.5,
                    duration=30.0, dt=1e-3, dtype=None) -> Maneuver:
    """ISO 4138 constant-radius steady-state circular test.

    The pure-pursuit driver follows a circle of ``radius`` (left turn; the
    car starts at the origin heading +X, the centre is at (0, R)) while
    the PI speed controller follows a slow linear speed ramp from
    ``v_start`` to the speed sqrt(ay_end R) at which the steady lateral
    acceleration reaches ``ay_end`` (ISO 4138's constant-radius method
    with a slow continuous speed increase, so that the car stays
    quasi-steady). The path covers the distance driven (several laps if
    needed).

    The pure-pursuit driver has no integral action, so the car runs a
    little outside the circle, more so as the tires slip: about 0.2 m at
    0.35 g and 0.5 m at 0.65 g with the defaults; near the end (about
    0.75 g) it drifts out as it reaches the friction limit.

    Args:
      radius: circle radius R [m]; default 40 (a small proving-ground
        circle: 0.9 g is reached at 18.8 m/s, well inside the drive's
        power limit).
      v_start: initial and first reference speed [m/s]; default 5 (about
        0.06 g at 40 m: near the kinematic limit).
      ay_end: lateral acceleration reached at the end of the ramp [m/s^2];
        default 0.9 g, the dry friction limit, so the test spans the
        linear range and the approach to the limit.
      path_ds: spacing of the path points [m]; default 0.5.
      duration: length [s]; default 30 (a ramp of about 0.46 m/s^2,
        slow enough to be quasi-steady).
      dt: time step [s].
      dtype: floating dtype of the signals.
    """
    t = _grid(duration, dt)
    v_end = math.sqrt(ay_end * radius)
    v_ref = v_start + (v_end - v_start) * t / duration
    length = max(v_start, v_end) * duration + 50.0
    s = np.arange(0.0, length + path_ds, path_ds)
    path = np.stack([radius * np.sin(s / radius), radius * (1.0 - np.cos(s / radius))], axis=-1)
    return make_maneuver(
        t.size, dt, v_ref=v_ref, speed_control=1.0, path_follow=1.0, path=path, path_ds=path_ds,
        v0=v_start, dtype=dtype,
    )


def full_acceleration(*, torque=_WHEEL_TORQUE_MAX, duration=10.0, dt=1e-3, dtype=None) -> Maneuver:
    """Full-power acceleration from rest (wide-open throttle), straight ahead.

    The car starts at rest (v0 = 0) and every wheel asks for ``torque``
    from t = 0; the drive envelope (MODEL.md section 6) limits it to
    G Tm_max = 1155 N m and to P_max / omega (80 kW per wheel) at speed.
    There is no traction control: at 1155 N m per wheel the request exceeds
    the tire limit and the wheels spin until the power limit brings their
    torque down.

    Args:
      torque: wheel torque request on each wheel [N m]; default 1155, the
        default drive's G Tm_max (a larger request is clamped to the same).
      duration: length [s]; default 10 (0-100 km/h and beyond).
      dt: time step [s].
      dtype: floating dtype of the signals.
    """
    t = _grid(duration, dt)
    return make_maneuver(t.size, dt, torque=torque, v0=0.0, dtype=dtype)


def regen_braking(*, speed=25.0, decel=4.0, hold=0.5, brake=300.0, brake_rise=0.3,
                  duration=10.0, dt=1e-3, dtype=None) -> Maneuver:
    """Regenerative braking to standstill, then a friction-brake hold.

    From ``speed``, the PI speed controller follows v_ref held for ``hold``
    seconds then ramping down at ``decel`` to 0 (the motors brake
    regeneratively: negative torque). Once v_ref has reached 0 (at
    t_stop = hold + speed / decel) the friction brakes rise smoothly
    (raised cosine) to ``brake`` on every wheel over ``brake_rise`` seconds
    while the speed controller's weight fades out over the same interval
    (regeneration blends out at standstill, as in production cars), and
    the brakes hold the car.

    Why the hand-over: on the ramp the PI integral carries the ramp's
    deceleration (ki I = -decel, I = -8 m with the defaults, ki = 0.5);
    left on after v_ref reaches 0 it keeps asking for about -300 N m per
    wheel, as much as the brakes hold, and the car creeps backwards at
    about 0.2 m/s for tens of seconds while the slow PI pole (0.29 1/s)
    unwinds.

    Args:
      speed: initial speed [m/s]; default 25 (90 km/h).
      decel: deceleration of the reference [m/s^2]; default 4 (firm
        regenerative braking, about 0.4 g, within the motors' torque).
      hold: time at constant speed before braking [s]; default 0.5.
      brake: friction brake torque on each wheel once stopped [N m];
        default 300 (holds the car on a 10 % grade with margin).
      brake_rise: time for the brake torque to rise [s]; default 0.3.
      duration: length [s]; default 10 (t_stop = 6.75 s, then 3 s at rest).
      dt: time step [s].
      dtype: floating dtype of the signals.
    """
    t = _grid(duration, dt)
    v_ref = np.clip(speed - decel * (t - hold), 0.0, speed)
    t_stop = hold + speed / decel
    handover = _smooth_ramp(t, t_stop, brake_rise)
    return make_maneuver(
        t.size, dt, brake=brake * handover, v_ref=v_ref, speed_control=1.0 - handover, v0=speed,
        dtype=dtype,
    )


def split_mu_braking(*, speed=25.0, mu_left=0.9, mu_right=0.2, brake=1500.0, start=0.5, rise=0.5,
                     duration=3.0, dt=1e-3, dtype=None) -> Maneuver:
    """Straight-line braking on split friction (no ABS, no steering correction).

    From ``speed``, left wheels on ``mu_left``, right wheels on
    ``mu_right``; equal friction brake torque on all four wheels rises
    linearly to ``brake`` over ``rise`` seconds from ``start``; steer 0, no
    drive torque. The unequal braking forces yaw the car towards the
    high-friction side (left, yaw rate > 0); without ABS the low-friction
    wheels lock.

    Args:
      speed: initial speed [m/s]; default 25 (90 km/h).
      mu_left, mu_right: friction under the left and right wheels [-];
        defaults 0.9 (dry asphalt) and 0.2 (wet ice / snow).
      brake: final brake torque per wheel [N m]; default 1500, above the
        lock-up torque on either side (mu Fz R is at most about 1.4 kN m on
        the loaded dry front wheel).
      start: start of the brake ramp [s]; default 0.5.
      rise: ramp time [s]; default 0.5.
      duration: length [s]; default 3 (the car is still moving: about
        5.4 m/s^2 average deceleration from 25 m/s).
      dt: time step [s].
      dtype: floating dtype of the signals.
    """
    t = _grid(duration, dt)
    brakes = brake * np.clip((t - start) / rise, 0.0, 1.0)
    mu = np.array([mu_left, mu_right, mu_left, mu_right])
    return make_maneuver(t.size, dt, brake=brakes, mu=mu, v0=speed, dtype=dtype)


def mu_step(*, speed=20.0, ay=4.0, mu_dry=0.9, mu_wet=0.3, step_time=4.0,
            duration=8.0, dt=1e-3, dtype=None) -> Maneuver:
    """Dry to wet: steady cornering with friction stepping down on all wheels.

    Constant speed held by the PI speed controller, a constant road-wheel
    angle ``linear_steer(ay, speed)`` (about 0.033 rad for 4 m/s^2 at
    20 m/s), friction ``mu_dry`` on all wheels until ``step_time`` and
    ``mu_wet`` after. With the defaults the wet road (0.3 g = 2.9 m/s^2)
    cannot carry the 4 m/s^2 of the turn: the car slides outward and its
    lateral acceleration drops.

    Args:
      speed: speed [m/s]; default 20.
      ay: lateral acceleration the steer is sized for [m/s^2]; default 4
        (well inside the dry limit, beyond the wet one).
      mu_dry, mu_wet: friction before and after the step [-]; defaults 0.9
        (dry asphalt) and 0.3 (wet, worn surface).
      step_time: time of the step [s]; default 4 (the turn has settled).
      duration: length [s]; default 8.
      dt: time step [s].
      dtype: floating dtype of the signals.
    """
    t = _grid(duration, dt)
    mu = np.where(t < step_time, mu_dry, mu_wet)
    steer = linear_steer(ay, speed)
    return make_maneuver(
        t.size, dt, steer=steer, mu=mu, v_ref=speed, speed_control=1.0, v0=speed, dtype=dtype,
    )


# ----------------------------------------------------------------------------
# Random manoeuvres
# ----------------------------------------------------------------------------

# Ranges of the random manoeuvres (see random_maneuver's docstring).
_V_RANGE = (3.0, 35.0)  # reference speed [m/s]
_V0_RANGE = (5.0, 30.0)  # initial speed [m/s]
_MU_RANGE = (0.2, 1.1)  # friction [-]
_FREQ_RANGE = (0.05, 1.0)  # steer and torque frequencies [Hz]
# Largest lateral acceleration asked for, as a fraction of the dry friction
# limit mu g of the manoeuvre's lowest-friction wheel [-]: from gentle to the
# limit, without asking for more than the road gives before the wet step.
_AY_FRACTION = (0.1, 1.0)
_TORQUE_OFFSET = 200.0  # largest per-wheel torque offset [N m]
_STEER_MAX = 0.5  # largest open-loop steer amplitude [rad] (below the 0.6 rad lock)
_KNOT_SPACING = 2.0  # spacing of the v_ref knots [s]
_KNOT_STEP = 6.0  # largest v_ref change between knots [m/s]
_RAMP_IN = 0.5  # inputs fade in over this time [s]
_N_SINES = 3  # sinusoids in the steer


def _default_dtype(dtype):
    return jnp.asarray(0.0).dtype if dtype is None else jnp.dtype(dtype)


def _check_mu_range(mu_range):
    """``mu_range`` as a (lo, hi) pair of floats, 0 < lo <= hi; None gives the default.

    Traced bounds (inside :func:`random_batch`'s jit) pass unchecked.
    """
    if mu_range is None:
        return _MU_RANGE
    if isinstance(mu_range, jax.core.Tracer) or any(isinstance(x, jax.core.Tracer) for x in mu_range):
        return mu_range[0], mu_range[1]
    try:
        lo, hi = (float(x) for x in mu_range)
    except (TypeError, ValueError):
        raise ValueError(f"mu_range: expected a pair (lo, hi) of numbers, got {mu_range!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
        raise ValueError(f"mu_range: need finite 0 < lo <= hi, got {mu_range!r}")
    return (lo, hi)


def random_maneuver(key, *, duration=10.0, dt=1e-3, dtype=None, mu_range=None) -> Maneuver:
    """A random smooth manoeuvre from a PRNG key (jittable, vmappable).

    Pure ``jax.numpy`` with shapes fixed by the static ``duration`` and
    ``dt``, so ``jax.vmap(lambda k: random_maneuver(k, duration=d))`` over
    keys gives a batch. With t the time grid and w(t) a raised-cosine fade
    in over the first 0.5 s (the car starts straight and unforced):

    - v0 ~ U[5, 30] m/s.
    - v_ref: knots every 2 s, the first at v0, each next one a step
      U[-6, 6] m/s from the previous, clipped to [3, 35] m/s, joined by
      raised cosines (peak slope 4.7 m/s^2: within the PI controller's
      limits); speed_control = 1.
    - steer: w(t) s(t) min(delta_ay(t), 0.5 rad), s = sum_j w_j sin(2 pi
      f_j t + phi_j) / sum_j w_j over 3 sinusoids with frequencies
      U[0.05, 1] Hz, phases U[0, 2 pi), weights U[0.2, 1] (so |s| <= 1);
      delta_ay(t) = ``linear_steer(ay_peak, v_ref(t))`` with ay_peak ~
      U[0.1, 1] min_i(mu_dry_i) g the largest lateral acceleration asked
      for: up to the dry friction limit, so that many manoeuvres reach it
      (more so after the wet step) without most of them spinning out. |steer| <= 0.5 rad and
      |d steer / dt| <= 0.5 (pi / 0.5 + 2 pi) + 1.6 = 6.3 rad/s (the last
      term from the speed changes).
    - torque: per-wheel offsets (torque vectoring) added to the speed
      controller's torque, w(t) A_i s_i(t), A_i ~ U[0, 200] N m, s_i a
      weighted sum of 2 sinusoids (U[0.05, 1] Hz) with |s_i| <= 1.
    - mu: a base friction U[lo, hi] plus per-wheel U[-0.15, 0.15],
      clipped to [lo, hi]; at a random time U[0.2, 0.8] duration it
      steps down (dry to wet) to lo + (mu - lo) U[0, 1] per wheel. So
      every wheel's friction stays in ``mu_range`` = [lo, hi] (default
      [0.2, 1.1]).
    - no brakes, no slope, no path following.

    Args:
      key: a JAX PRNG key.
      duration: length [s] (static); default 10.
      dt: time step [s] (static); default 1e-3.
      dtype: floating dtype of the signals (static); default JAX's default
        float.
      mu_range: (lo, hi) bounds of the friction, 0 < lo <= hi (floats, or
        traced values); default (0.2, 1.1). The random bits are
        ``jax.random.uniform``'s (:func:`_draw_uniforms` hashes them with
        Threefry-2x32 written out, three hashes per manoeuvre; tested equal),
        and the sinusoids are evaluated by angle addition
        (:func:`_sine_tables`).

    Returns:
      A :class:`~evjax.maneuver.Maneuver`.
    """
    dtype = _default_dtype(dtype)
    n = _num_steps(duration, dt)
    return _random_signals(_random_draws(key, duration, n, dt, dtype, mu_range), n, dt, dtype)


# Block length of the sinusoids' angle addition [steps] (:func:`_random_draws`).
_SINE_BLOCK = 128


def _sine_tables(freq, phase, n: int, dt: float, dtype):
    """Tables for sin(2 pi f k dt + phase), k = 0 .. n - 1, by angle addition.

    With k = a B + j (B = :data:`_SINE_BLOCK`), theta_a = 2 pi f a B dt +
    phase and theta_j = 2 pi f j dt:

        sin(theta_a + theta_j) = sin(theta_a) cos(theta_j) + cos(theta_a) sin(theta_j)

    Returns ``(sin theta_a, cos theta_a, sin theta_j, cos theta_j)``, shaped
    (n / B rounded up, *F) and (B, *F); :func:`_sines` combines them.
    """
    blocks = -(-n // _SINE_BLOCK)
    w = (2.0 * np.pi * dt) * freq
    a = jnp.arange(blocks, dtype=dtype).reshape((blocks,) + (1,) * w.ndim) * _SINE_BLOCK
    j = jnp.arange(_SINE_BLOCK, dtype=dtype).reshape((_SINE_BLOCK,) + (1,) * w.ndim)
    theta_a, theta_j = w * a + phase, w * j
    return jnp.sin(theta_a), jnp.cos(theta_a), jnp.sin(theta_j), jnp.cos(theta_j)


def _sines(tables, n: int):
    """The (n, *F) sinusoids of :func:`_sine_tables`' tables."""
    sa, ca, sj, cj = tables
    out = sa[:, None] * cj[None] + ca[:, None] * sj[None]
    return out.reshape((-1,) + sa.shape[1:])[:n]


def _random_draws(key, duration: float, n: int, dt: float, dtype, mu_range) -> dict:
    """The random numbers of :func:`random_maneuver`, and its sine tables.

    Kept apart from :func:`_random_signals` so that :func:`random_batch`
    can compile the two separately: compiled together, XLA fused the draws
    (threefry) and the sines into the loop over every step and wheel and
    evaluated them there again for each element. With the stages apart,
    the sinusoids by angle addition and v_ref's knot indices and blends
    from the host, a batch of 1270 ten-second manoeuvres (sharded over 2
    CPU devices, float32) took 0.56 to 0.62 s to draw instead of 1.29 s
    (bests of 3 to 6), against about 2 s to simulate it; writing the 864 MB
    of signals is most of what is left.
    """
    d = _random_numbers(key, duration, dtype, mu_range)
    d["steer_tables"] = _sine_tables(d.pop("steer_freq"), d.pop("steer_phase"), n, dt, dtype)
    d["tq_tables"] = _sine_tables(d.pop("tq_freq"), d.pop("tq_phase"), n, dt, dtype)
    return d


def _random_numbers(key, duration: float, dtype, mu_range) -> dict:
    """Every random number of :func:`random_maneuver` (its sinusoids'
    frequencies [Hz] and phases [rad] among them): about 60 per manoeuvre,
    from which :func:`_random_draws` and :class:`RandomBatch` build the
    signals. All are uniform draws, the parts of :func:`_uniform_parts`."""
    mu_lo, mu_hi = _check_mu_range(mu_range)
    n_knots = int(math.ceil(duration / _KNOT_SPACING)) + 1
    z = _draw_uniforms(key, _uniform_parts(n_knots, mu_lo, mu_hi), dtype)
    d = {}
    d["v0"] = v0 = z["v0"]
    # Speed reference: clipped random walk on knots.
    walk = jnp.concatenate([jnp.zeros((1,), dtype), jnp.cumsum(z["knot_steps"])])
    d["knots"] = jnp.clip(v0 + walk, *_V_RANGE)
    # Steer: sum of sinusoids, weights normalised when the signals are built.
    for name in ("steer_freq", "steer_phase", "steer_weight"):
        d[name] = z[name]
    # Per-wheel torque offsets: 2 sinusoids each.
    for name in ("tq_amp", "tq_freq", "tq_phase", "tq_w"):
        d[name] = z[name]
    # Friction: per-wheel dry values, stepping down at a random time.
    d["mu_dry"] = mu_dry = jnp.clip(z["mu_base"] + z["mu_wheel"], mu_lo, mu_hi)
    d["t_step"] = z["t_step"] * duration
    d["mu_wet"] = mu_lo + (mu_dry - mu_lo) * z["mu_drop"]
    d["ay_peak"] = z["ay_fraction"] * jnp.min(mu_dry) * _G
    return d


def _uniform_parts(n_knots: int, mu_lo, mu_hi) -> tuple:
    """The uniform draws of :func:`_random_numbers`: (name, key path, shape,
    low, high). The key path says which key draws the part: (j,) is
    ``jax.random.split(key, 12)[j]``, (j, i) is
    ``jax.random.split(split(key, 12)[j])[i]``."""
    two_pi = 2.0 * np.pi
    return (
        ("v0", (0,), (), *_V0_RANGE),
        ("knot_steps", (1,), (n_knots - 1,), -_KNOT_STEP, _KNOT_STEP),
        ("steer_freq", (2,), (_N_SINES,), *_FREQ_RANGE),
        ("steer_phase", (3,), (_N_SINES,), 0.0, two_pi),
        ("steer_weight", (4,), (_N_SINES,), 0.2, 1.0),
        ("ay_fraction", (5,), (), *_AY_FRACTION),
        ("tq_amp", (6,), (4,), 0.0, _TORQUE_OFFSET),
        ("tq_freq", (7,), (2, 4), *_FREQ_RANGE),
        ("tq_phase", (8,), (2, 4), 0.0, two_pi),
        ("tq_w", (9,), (4,), 0.0, 1.0),
        ("mu_base", (10, 0), (), mu_lo, mu_hi),
        ("mu_wheel", (10, 1), (4,), -0.15, 0.15),
        ("t_step", (11, 0), (), 0.2, 0.8),
        ("mu_drop", (11, 1), (4,), 0.0, 1.0),
    )


def _draw_uniforms(key, parts, dtype) -> dict:
    """``{name: jax.random.uniform(k, shape, dtype, low, high)}`` over
    ``parts`` (see :func:`_uniform_parts`), k the part's key path from ``key``.

    For threefry keys (JAX's default) in its partitionable layout (JAX's
    default since 0.5), :func:`_threefry_uniforms` draws them in three
    hashes, one per level of keys; other keys go through ``jax.random``,
    one call per part (:func:`_draw_uniforms_reference`, how earlier
    versions drew). The random bits are the same; the floats too, but where
    XLA contracts the scaling (u (high - low) + low) into a fused
    multiply-add in one program and not in the other: then by 1 ulp. XLA's
    CPU backend compiles each call of the hash as a loop of its own, and
    drawn part by part (17 hashes) the numbers of 8 manoeuvres took 2.35 s
    to compile; in three hashes, 0.79 s.
    """
    raw = _prng.threefry_data(key)
    if raw is not None and _prng.float_supported(dtype):
        return _draw_uniforms_threefry(raw, parts, dtype)
    return _draw_uniforms_reference(key, parts, dtype)


def _draw_uniforms_reference(key, parts, dtype) -> dict:
    """:func:`_draw_uniforms` by ``jax.random``, one call per part and key."""
    level1 = jax.random.split(key, 12)
    level2 = {}
    out = {}
    for name, path, shape, lo, hi in parts:
        k = level1[path[0]]
        if len(path) == 2:
            if path[0] not in level2:
                level2[path[0]] = jax.random.split(k)
            k = level2[path[0]][path[1]]
        out[name] = jax.random.uniform(k, shape, dtype, minval=lo, maxval=hi)
    return out


def _draw_uniforms_threefry(raw, parts, dtype) -> dict:
    """:func:`_draw_uniforms` for a threefry key's data ``raw`` (uint32 (2,))."""
    layout = tuple((name, path, shape) for name, path, shape, _, _ in parts)
    sizes = [math.prod(shape) for _, _, shape in layout]

    def bound(column):
        return jnp.concatenate([jnp.broadcast_to(jnp.asarray(p[column], dtype), (size,))
                                for p, size in zip(parts, sizes, strict=True)])

    x = _threefry_uniforms(raw, bound(3), bound(4), layout=layout, dtype=jnp.dtype(dtype))
    out, start = {}, 0
    for (name, _, shape), size in zip(layout, sizes, strict=True):
        out[name] = x[start:start + size].reshape(shape)
        start += size
    return out


@functools.partial(jax.jit, static_argnames=("layout", "dtype"))
def _threefry_uniforms(raw, lo, hi, *, layout, dtype):
    """The draws of :func:`_draw_uniforms_threefry`, flat, in ``layout``'s
    order, each element in [lo, hi) of its own: three hashes
    (:mod:`evjax._prng`), one per level of keys. Jitted (inlined where
    the caller is jitted), so that called eagerly the scaling is compiled
    as ``jax.random.uniform``'s is."""
    # Level 1: the 12 keys of split(key, 12); level 2: the two-way splits of keys 10 and 11.
    a1, a2 = _prng.subkeys(raw[0], raw[1], 12)
    second = sorted({path[0] for _, path, _ in layout if len(path) == 2})
    pairs = [2] * len(second)
    b1, b2 = _prng.threefry(_prng.spread(a1, second, pairs), _prng.spread(a2, second, pairs),
                            0, _prng.counters(pairs))
    keys1, keys2 = jnp.concatenate([a1, b1]), jnp.concatenate([a2, b2])
    slot = {(j,): j for j in range(12)}
    slot |= {(j, i): 12 + 2 * second.index(j) + i for j in second for i in range(2)}
    # Level 3: every part's elements, with their part's key and their index in the part.
    slots = [slot[path] for _, path, _ in layout]
    sizes = [math.prod(shape) for _, _, shape in layout]
    w1, w2 = _prng.threefry(_prng.spread(keys1, slots, sizes), _prng.spread(keys2, slots, sizes),
                            0, _prng.counters(sizes))
    return _prng.uniform(w1, w2, lo, hi, dtype)


@functools.lru_cache(maxsize=16)
def _knot_blend(n_knots: int, n: int, dt: float):
    """(i, b): at step k, v_ref lies between knots i = floor(t_k / 2 s) and
    i + 1, with the raised-cosine blend b = (1 - cos(pi frac)) / 2 of the
    way from one to the other. Both (n,), computed once on the host (the
    grid is static), so the signals stage does no per-step index arithmetic
    or cosine for them."""
    t = np.arange(n) * dt
    q = t / _KNOT_SPACING
    i = np.clip(np.floor(q).astype(np.int32), 0, n_knots - 2)
    blend = 0.5 * (1.0 - np.cos(np.pi * np.clip(q - i, 0.0, 1.0)))
    i.flags.writeable = blend.flags.writeable = False
    return i, blend


def _cos(x):
    """cos x in vectorisable arithmetic (:func:`evjax._math.sincos`): XLA's
    CPU backend calls the C library once per element of ``jnp.cos``, which
    made these per-step cosines most of the cost of the steer signal."""
    return sincos(x)[1]


def _random_signals(d: dict, n: int, dt: float, dtype) -> Maneuver:
    """The manoeuvre :func:`random_maneuver` builds from its draws ``d``."""
    t = jnp.arange(n, dtype=dtype) * jnp.asarray(dt, dtype)
    # v_ref: the knots joined by raised cosines, with the knot index and
    # the blend of every step fixed on the host (the grid is static).
    knots = d["knots"]
    i, blend = _knot_blend(knots.shape[-1], n, dt)
    lo, hi = knots[i], knots[i + 1]
    v_ref = lo + jnp.asarray(blend, dtype) * (hi - lo)

    fade = 0.5 * (1.0 - _cos(np.pi * jnp.clip(t / _RAMP_IN, 0.0, 1.0)))

    # Normalised by the sum of the weights, not by the realised peak, so that
    # |shape| <= 1 and |d shape / dt| <= pi / 0.5 s + 2 pi f_max hold a priori.
    # The sinusoids one at a time: stacked on a minor axis of 3 and summed
    # over it, they vectorised poorly.
    weight, tables = d["steer_weight"], d["steer_tables"]
    wave = sum(weight[j] * _sines(tuple(a[:, j] for a in tables), n) for j in range(_N_SINES))
    shape = fade * wave / jnp.sum(weight)

    # Per-wheel torque offsets: |offset| <= amplitude.
    tables, tq_w = d["tq_tables"], d["tq_w"]
    first, second = (_sines(tuple(a[:, i] for a in tables), n) for i in range(2))  # (T, 4) each
    torque = d["tq_amp"] * fade[:, None] * (tq_w * first + (1.0 - tq_w) * second)

    mu = jnp.where(t[:, None] < d["t_step"], d["mu_dry"], d["mu_wet"])
    steer = shape * jnp.minimum(linear_steer(d["ay_peak"], v_ref), _STEER_MAX)

    return make_maneuver(
        n, dt, steer=steer, torque=torque, mu=mu, v_ref=v_ref, speed_control=1.0, v0=d["v0"], dtype=dtype,
    )


def _draws_impl(key, n, duration, steps, dt, dtype, offset, mu_range):
    # mu_range: None (the default bounds, as Python constants folded into
    # the compiled builder) or a traced (2,) array, so that every other
    # range shares one compiled builder.
    # Member i uses fold_in(key, offset + i): it does not depend on n, so the
    # first members of a larger batch equal a smaller batch from the same key,
    # and a batch can be drawn in chunks (offset = start of the chunk).
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(offset + jnp.arange(n))
    return jax.vmap(lambda k: _random_draws(k, duration, steps, dt, dtype, mu_range))(keys)


def _signals_impl(draws, steps, dt, dtype):
    return jax.vmap(lambda d: _random_signals(d, steps, dt, dtype))(draws)


_DRAW_STATIC = ("n", "duration", "steps", "dt", "dtype")
_SIGNAL_STATIC = ("steps", "dt", "dtype")


@functools.lru_cache(maxsize=8)
def _random_batch_jits(sharding):
    """The two compiled stages of :func:`random_batch` (draws, then signals;
    see :func:`_random_draws`), each placing member i on its device of
    ``sharding`` (None: default placement)."""
    out = {} if sharding is None else dict(out_shardings=sharding)
    return (jit(_draws_impl, static_argnames=_DRAW_STATIC, **out),
            jit(_signals_impl, static_argnames=_SIGNAL_STATIC, **out))


def random_batch(key, n, *, duration=10.0, dt=1e-3, dtype=None, offset=0, mu_range=None,
                 sharding=None) -> Maneuver:
    """A batch of ``n`` random manoeuvres; member i from ``jax.random.fold_in(key, offset + i)``.

    Args:
      key: a JAX PRNG key.
      n: batch size B (>= 1).
      duration: length [s]; default 10.
      dt: time step [s]; default 1e-3.
      dtype: floating dtype; default JAX's default float.
      offset: index of the first member (for drawing a batch in chunks).
      mu_range: (lo, hi) friction bounds of :func:`random_maneuver`;
        default (0.2, 1.1).
      sharding: a ``jax.sharding.Sharding`` of the batch axis (e.g.
        :func:`evjax.parallel.batch_sharding`): each device then draws its
        own members in place. n must split evenly over it.

    Returns:
      A :class:`~evjax.maneuver.Maneuver` with a leading axis B on every
      leaf (for :func:`evjax.simulate_batch`).
    """
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n: must be an int >= 1, got {n!r}")
    _num_steps(duration, dt)
    if not (isinstance(offset, (int, np.integer)) and offset >= 0):
        raise ValueError(f"offset: must be an int >= 0, got {offset!r}")
    if mu_range is not None:
        mu_range = jnp.asarray(_check_mu_range(mu_range), _default_dtype(dtype))
    draw, signals = _random_batch_jits(sharding)
    steps, dtype = _num_steps(duration, dt), _default_dtype(dtype)
    draws = draw(key, int(n), float(duration), steps, float(dt), dtype, int(offset), mu_range)
    return signals(draws, steps, float(dt), dtype)


# ----------------------------------------------------------------------------
# Random batches generated inside the rollout
# ----------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RandomBatch:
    """A batch of :func:`random_maneuver` manoeuvres held as their random numbers.

    :func:`evjax.simulate_batch` accepts it in place of a
    :class:`~evjax.maneuver.Maneuver` and builds the signals inside the
    rollout, one chunk of steps at a time (:meth:`chunk_signals`), so a
    batch never holds its 17 numbers per step and manoeuvre (864 MB for
    1270 ten-second manoeuvres in float32) and is not drawn, written and
    read back before it is simulated. Build it with :func:`random_source`;
    :meth:`materialize` gives the same manoeuvres as a
    :class:`~evjax.maneuver.Maneuver`.

    The signals are those of :func:`random_batch` from the same key and
    offset: the same random numbers, the same formulas, except that the
    sinusoids are evaluated by angle addition from each chunk's first step
    (sin(theta_0 + w j) with theta_0 = w k0 + phi) instead of from blocks
    of 128 steps. They agree to float32 rounding: over 5 two-second
    manoeuvres steer within 6e-8 rad and torque within 1e-4 N m of
    random_batch's, friction and v_ref equal; tests/test_maneuvers.py holds
    both to float64 evaluations of the formulas (1e-5 rad, 2e-3 N m).
    Brake, slope and path following are zero and the speed controller's
    weight is one, as in :func:`random_maneuver`: the rollout takes them as
    constants.

    Attributes:
      numbers: the random numbers of :func:`_random_numbers`, each with a
        leading batch axis B (v0 (B,), knots (B, K), ...).
      num_steps: steps T of every manoeuvre (static).
      dt: time step [s] (static).
    """

    numbers: dict
    num_steps: int = dataclasses.field(metadata=dict(static=True))
    dt: float = dataclasses.field(metadata=dict(static=True))

    @property
    def v0(self):
        """(B,) initial speeds [m/s]."""
        return self.numbers["v0"]

    @property
    def duration(self) -> float:
        """T dt [s]."""
        return self.num_steps * self.dt

    def sine_tables(self, numbers, length: int, dtype):
        """sin(w j) and cos(w j), j = 0 .. length - 1, of every sinusoid:
        steer (length, 3, B), torque (length, 2, 4, B), w = 2 pi f dt.
        ``numbers`` batch-last, as in :meth:`chunk_signals`. They do not
        depend on the chunk, so a rollout computes them once."""
        j = jnp.arange(length, dtype=dtype)
        out = []
        for f in ("steer_freq", "tq_freq"):
            theta = (2.0 * np.pi * self.dt) * numbers[f] * j.reshape((length,) + (1,) * numbers[f].ndim)
            # Polynomial sin and cos (evjax._math.sincos), not the C library's
            # per element (a call per element on XLA's CPU backend).
            out += list(sincos(theta))
        return tuple(out)

    def chunk_signals(self, numbers, k0, length: int, tables, dtype) -> dict:
        """The signals of steps k0 .. k0 + length - 1, batch-last.

        Args:
          numbers: :attr:`numbers` (or some of its members) with the batch
            axis moved last: v0 (B,), knots (K, B), steer_freq (3, B), ...
          k0: first step (int, may be traced).
          length: steps (static); k0 + length <= T.
          tables: :meth:`sine_tables` for ``length``.
          dtype: floating dtype.

        Returns:
          ``dict(time=(length,), steer=(length, B), torque=(length, 4, B),
          mu=(length, 4, B), v_ref=(length, B))``; brake, slope and path
          following are zero, speed control one.
        """
        d = numbers
        t = (k0 + jnp.arange(length)).astype(dtype) * jnp.asarray(self.dt, dtype)
        # v_ref: as _random_signals, the knot indices and blends from the host.
        knots = d["knots"]
        i, blend = _knot_blend(knots.shape[0], self.num_steps, self.dt)
        i = jax.lax.dynamic_slice_in_dim(jnp.asarray(i), k0, length)
        blend = jax.lax.dynamic_slice_in_dim(jnp.asarray(blend, dtype), k0, length)
        lo, hi = jnp.take(knots, i, axis=0), jnp.take(knots, i + 1, axis=0)  # (length, B)
        v_ref = lo + blend[:, None] * (hi - lo)
        fade = 0.5 * (1.0 - _cos(np.pi * jnp.clip(t / _RAMP_IN, 0.0, 1.0)))

        def sines(f, p, s_j, c_j):  # sin(theta_0 + w j), theta_0 = w k0 + phi
            theta0 = (2.0 * np.pi * self.dt) * d[f] * jnp.asarray(k0, dtype) + d[p]
            # Stored: fused into the products, they would be evaluated again
            # for every step of the chunk (a C library call per element).
            s0, c0 = materialize((jnp.sin(theta0), jnp.cos(theta0)))
            return s0 * c_j + c0 * s_j

        s_steer, c_steer, s_tq, c_tq = tables
        wave_j = sines("steer_freq", "steer_phase", s_steer, c_steer)  # (length, 3, B)
        weight = d["steer_weight"]
        wave = sum(weight[j] * wave_j[:, j] for j in range(_N_SINES))
        shape = fade[:, None] * wave / jnp.sum(weight, axis=0)
        steer = shape * jnp.minimum(linear_steer(d["ay_peak"], v_ref), _STEER_MAX)

        tq = sines("tq_freq", "tq_phase", s_tq, c_tq)  # (length, 2, 4, B)
        tq_w = d["tq_w"]
        torque = d["tq_amp"] * fade[:, None, None] * (tq_w * tq[:, 0] + (1.0 - tq_w) * tq[:, 1])
        mu = jnp.where(t[:, None, None] < d["t_step"], d["mu_dry"], d["mu_wet"])
        return dict(time=t, steer=steer, torque=torque, mu=mu, v_ref=v_ref)

    def materialize(self) -> Maneuver:
        """The batch as a :class:`~evjax.maneuver.Maneuver` (leading axis B):
        the signals :meth:`chunk_signals` gives, built in one chunk."""
        return _materialize_jit(self)


def _materialize(source: RandomBatch) -> Maneuver:
    dtype = source.v0.dtype
    numbers = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), source.numbers)
    n = source.num_steps
    sig = source.chunk_signals(numbers, 0, n, source.sine_tables(numbers, n, dtype), dtype)
    first = lambda a: jnp.moveaxis(a, -1, 0)  # noqa: E731  (T, ..., B) -> (B, T, ...)
    build = lambda steer, torque, mu, v_ref, v0: make_maneuver(  # noqa: E731
        n, source.dt, steer=steer, torque=torque, mu=mu, v_ref=v_ref, speed_control=1.0, v0=v0, dtype=dtype
    )
    return jax.vmap(build)(first(sig["steer"]), first(sig["torque"]), first(sig["mu"]),
                           first(sig["v_ref"]), source.v0)


_materialize_jit = jit(_materialize)


def _numbers_impl(key, n, duration, dtype, offset, mu_range):
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(offset + jnp.arange(n))
    return jax.vmap(lambda k: _random_numbers(k, duration, dtype, mu_range))(keys)


@functools.lru_cache(maxsize=8)
def _numbers_jit(sharding):
    out = {} if sharding is None else dict(out_shardings=sharding)
    return jit(_numbers_impl, static_argnames=("n", "duration", "dtype"), **out)


def random_source(key, n, *, duration=10.0, dt=1e-3, dtype=None, offset=0, mu_range=None,
                  sharding=None) -> RandomBatch:
    """The manoeuvres of :func:`random_batch`, as a :class:`RandomBatch`.

    Only the random numbers are drawn (about 60 per manoeuvre); the
    rollout builds the signals as it goes. Member i comes from
    ``jax.random.fold_in(key, offset + i)``, as in :func:`random_batch`,
    whose arguments these are.
    """
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n: must be an int >= 1, got {n!r}")
    steps = _num_steps(duration, dt)
    if not (isinstance(offset, (int, np.integer)) and offset >= 0):
        raise ValueError(f"offset: must be an int >= 0, got {offset!r}")
    dtype = _default_dtype(dtype)
    if mu_range is not None:
        mu_range = jnp.asarray(_check_mu_range(mu_range), dtype)
    numbers = _numbers_jit(sharding)(key, int(n), float(duration), dtype, int(offset), mu_range)
    return RandomBatch(numbers=numbers, num_steps=steps, dt=float(dt))


# ----------------------------------------------------------------------------
# Batching and the registry
# ----------------------------------------------------------------------------


def stack(maneuvers: Sequence[Maneuver]) -> Maneuver:
    """Stack same-shape manoeuvres into a batch (a new leading axis).

    Args:
      maneuvers: a non-empty sequence of unbatched manoeuvres with the same
        ``dt``, number of steps and path length.

    Returns:
      A :class:`~evjax.maneuver.Maneuver` with a leading axis of
      ``len(maneuvers)``.

    Raises:
      ValueError: empty sequence, or naming the field whose shape or dt
        differs.
      TypeError: if an element is not a Maneuver.
    """
    maneuvers = list(maneuvers)
    if not maneuvers:
        raise ValueError("maneuvers: need at least one manoeuvre to stack")
    for j, m in enumerate(maneuvers):
        if not isinstance(m, Maneuver):
            raise TypeError(f"maneuvers[{j}]: expected evjax.Maneuver, got {type(m).__name__}")
    first = maneuvers[0]
    for j, m in enumerate(maneuvers[1:], start=1):
        if m.dt != first.dt:
            raise ValueError(f"maneuvers[{j}].dt: {m.dt!r} differs from maneuvers[0].dt={first.dt!r}")
        for name in SIGNALS + ("path", "path_ds", "v0"):
            a, b = jnp.shape(getattr(m, name)), jnp.shape(getattr(first, name))
            if a != b:
                raise ValueError(f"maneuvers[{j}].{name}: shape {a} differs from maneuvers[0]'s {b}")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *maneuvers)


_random_jit = jit(random_maneuver, static_argnames=("duration", "dt", "dtype"))


def _random_seeded(*, seed=0, duration=10.0, dt=1e-3, dtype=None) -> Maneuver:
    """:func:`random_maneuver` from ``jax.random.PRNGKey(seed)`` (jitted: one dispatch)."""
    _num_steps(duration, dt)
    return _random_jit(jax.random.PRNGKey(seed), duration=float(duration), dt=float(dt),
                       dtype=_default_dtype(dtype))


MANEUVERS: dict[str, tuple[Callable[..., Maneuver], str]] = {
    "paper": (paper, "source paper: 20 m/s, left then right 0.03 rad steer pulse, 10 s"),
    "step_steer": (step_steer, "ISO 7401 step steer at 80 km/h to 4 m/s^2"),
    "sine_with_dwell": (sine_with_dwell, "FMVSS 126 sine with dwell, 0.7 Hz, 80 km/h coasting"),
    "double_lane_change": (
        double_lane_change,
        "ISO 3888-1 double lane change at 60 km/h, pure-pursuit driver",
    ),
    "constant_radius": (constant_radius, "ISO 4138 constant radius 40 m, speed ramp to 0.9 g"),
    "full_acceleration": (full_acceleration, "full torque from rest, straight, 10 s"),
    "regen_braking": (regen_braking, "regenerative braking 25 m/s to rest at 4 m/s^2, brake hold"),
    "split_mu_braking": (split_mu_braking, "straight braking on split mu 0.9 / 0.2, no ABS"),
    "mu_step": (mu_step, "cornering at 20 m/s, 4 m/s^2, mu 0.9 -> 0.3 at 4 s"),
    "random": (_random_seeded, "random smooth steer, speed, torque vectoring, friction (seeded)"),
}


def list_maneuvers() -> list[tuple[str, str]]:
    """The registered manoeuvres as (name, one-line description) pairs."""
    return [(name, desc) for name, (_, desc) in MANEUVERS.items()]


def build(name: str, *, dt=1e-3, duration=None, seed=0, dtype=None) -> Maneuver:
    """Build a registered manoeuvre by name.

    Args:
      name: a key of :data:`MANEUVERS` (see :func:`list_maneuvers`).
      dt: time step [s]; default 1e-3.
      duration: length [s]; default the manoeuvre's own.
      seed: PRNG seed, used by ``"random"`` only.
      dtype: floating dtype; default JAX's default float.

    Raises:
      ValueError: unknown name (the message lists the valid names).
    """
    if name not in MANEUVERS:
        raise ValueError(f"unknown manoeuvre {name!r}; valid names: {', '.join(MANEUVERS)}")
    builder = MANEUVERS[name][0]
    kwargs = dict(dt=dt, dtype=dtype)
    if duration is not None:
        kwargs["duration"] = duration
    if name == "random":
        kwargs["seed"] = seed
    return builder(**kwargs)
