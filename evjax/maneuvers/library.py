"""The standard manoeuvres: ISO and FMVSS tests and the source paper's, by builder.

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

import math

import numpy as np

from evjax.maneuvers.signals import Maneuver, make_maneuver
from evjax.params import DEFAULT_DRIVE, DEFAULT_VEHICLE
from evjax.tire import DEFAULT_CY

# Default vehicle (MODEL.md section 2, evjax.params.DEFAULT_VEHICLE) used to
# size open-loop inputs. Kept as plain floats: builders do not take parameters.
_M = DEFAULT_VEHICLE["m"]  # mass [kg]
_LF, _LR = DEFAULT_VEHICLE["lf"], DEFAULT_VEHICLE["lr"]  # CG to front / rear axle [m]
_L = _LF + _LR  # wheelbase [m]
_CY = DEFAULT_CY  # cornering stiffness per tire [N/rad]
G = DEFAULT_VEHICLE["g"]  # gravity [m/s^2]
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


def num_steps(duration: float, dt: float) -> int:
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
    return np.arange(num_steps(duration, dt)) * float(dt)


def _hann_bump(t, start, width):
    """sin^2 bump: 0 outside [start, start + width], peak 1 at the centre."""
    x = (t - start) / width
    # Exactly 0 outside (sin(pi)^2 is 1.5e-32, not 0, in floating point).
    return np.where((x > 0.0) & (x < 1.0), np.sin(np.pi * x) ** 2, 0.0)


def _smooth_ramp(t, start, rise):
    """Smooth 0 -> 1 ramp (raised cosine) over [start, start + rise]."""
    x = np.clip((t - start) / rise, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * x))


def uniform_path(x, y, ds):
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
        amplitude = 5.0 * linear_steer(0.3 * G, speed)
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
    path = uniform_path(x, y, path_ds)
    return make_maneuver(
        t.size, dt, v_ref=speed, speed_control=1.0, path_follow=1.0, path=path, path_ds=path_ds,
        v0=speed, dtype=dtype,
    )


def constant_radius(*, radius=40.0, v_start=5.0, ay_end=0.9 * G, path_ds=0.5,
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
