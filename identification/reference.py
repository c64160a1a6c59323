"""Reference logs: simulated manoeuvres, measured with sensor noise, in the log format.

A fit can only be judged against a known truth, so this module simulates
a manoeuvre with a chosen truth (by default the Magic Formula tire, the
richer model, MODEL.md section 5; Dugoff for recovery tests; any drive,
the 'dtc' drive included), measures it with the production-car sensors of
:mod:`evjax.estimation.sensors` (noise, bias, quantisation at 100 Hz) and returns a
:class:`~evjax.estimation.log.Log`. ``vx`` and ``vy`` are added as an INS
would give them (the truth plus white noise, :data:`INS_NOISE`), or left
out.

:func:`excitation_maneuver` is a manoeuvre made for identification: a
multi-sine steer whose amplitude grows towards (or past) the friction
limit, a speed that swings about its mean under the PI controller, and
per-wheel torque pulses that drive and brake single wheels into large
slip. With constant friction (a fitted mu is one number per log).

The example log shipped in ``identification/data/`` is made by
:func:`write_example_log` (``python experiments/make_example_log.py``); its
truth is :data:`EXAMPLE_TRUTH`.

Frames and signs: MODEL.md section 1 (ISO 8855 body frame at the CG;
wheels FL, FR, RL, RR). Units SI.
"""

from __future__ import annotations

import os

import numpy as np

from evjax.estimation.log import LOG_COLUMNS, Log, log_from_columns
from evjax.params import DEFAULT_VEHICLE

#: RMS noise of the INS velocities vx, vy added to reference logs [m/s]
#: (assumed: a GNSS-aided INS such as the one of the bundled real log
#: resolves body velocities to about 0.02 m/s).
INS_NOISE = 0.02

#: Path of the example log shipped with the package.
EXAMPLE_LOG_PATH = os.path.join(os.path.dirname(__file__), "data", "example_log.csv")

#: The truth behind the example log: a Magic Formula tire with these
#: stiffnesses (per tire, (front, rear)) and friction, the default vehicle
#: otherwise; manoeuvre :func:`excitation_maneuver` with the arguments
#: under ``maneuver``; sensor noise from PRNG key ``seed``.
EXAMPLE_TRUTH = dict(
    tire="magic",
    cx=(45000.0, 41000.0),
    cy=(60000.0, 70000.0),
    mu=0.8,
    maneuver=dict(speed=20.0, duration=8.0, level=1.1, torque_level=0.9, seed=3),
    seed=7,
)

_G = DEFAULT_VEHICLE["g"]  # gravity [m/s^2]


def excitation_maneuver(*, speed: float = 20.0, duration: float = 8.0, mu: float = 0.9, level: float = 1.1,
                        torque_level: float = 0.9, seed: int = 0, dt: float = 1e-3, dtype=None):
    """An identification manoeuvre at constant friction.

    With t the time grid, w(t) a raised-cosine fade-in over the first
    0.5 s and e(t) = 0.35 + 0.65 t / duration a growing envelope:

    - steer: A w e s(t) / max|w e s|, s a sum of three sines (0.25, 0.6 and
      1.1 Hz, weights 1, 0.7, 0.4, phases from ``seed``): the steer peaks
      at A once, late in the manoeuvre,
      A = ``linear_steer(level mu g, speed)`` (the linear bicycle model's
      angle for a lateral acceleration of ``level`` times the friction
      limit), at most 0.5 rad: ``level`` > 1 drives the tires past it.
    - speed: v_ref = speed (1 + 0.12 sin(2 pi 0.15 t)), held by the PI
      controller (speed_control = 1), v0 = speed.
    - torque: on top of the controller's, each wheel gets one driving and
      one braking raised-cosine pulse of 0.4 s and peak
      ``torque_level`` mu Fz_static R (Fz_static the wheel's static load of
      the default vehicle): ``torque_level`` near 1 spins and locks single
      wheels, which is what makes cx and mu identifiable.
    - mu = ``mu`` on every wheel, no brakes, no slope, no path.

    Args:
      speed: mean speed [m/s].
      duration: length [s].
      mu: road friction [-] (constant).
      level: peak steer as a fraction of the friction limit [-].
      torque_level: peak pulse torque as a fraction of the static
        friction torque of each wheel [-].
      seed: numpy seed of the steer phases.
      dt: time step [s].
      dtype: floating dtype; default JAX's default float.

    Returns:
      An :class:`evjax.Maneuver`.
    """
    from evjax import make_maneuver
    from evjax.maneuvers import linear_steer

    n = int(round(duration / dt))
    if n < 2:
        raise ValueError(f"duration: {duration!r} s is shorter than two steps of {dt!r} s")
    t = np.arange(n) * dt
    rng = np.random.default_rng(seed)
    fade = 0.5 * (1.0 - np.cos(np.pi * np.clip(t / 0.5, 0.0, 1.0)))
    envelope = 0.35 + 0.65 * t / duration
    freqs = np.array([0.25, 0.6, 1.1])
    weights = np.array([1.0, 0.7, 0.4])
    phases = rng.uniform(0.0, 2.0 * np.pi, 3)
    shape = fade * envelope * np.sum(weights * np.sin(2.0 * np.pi * freqs * t[:, None] + phases), axis=1)
    amplitude = min(linear_steer(level * mu * _G, speed), 0.5)
    steer = amplitude * shape / np.max(np.abs(shape))
    v_ref = speed * (1.0 + 0.12 * np.sin(2.0 * np.pi * 0.15 * t))
    # Static loads of the default vehicle (MODEL.md section 2) [N].
    m, lf, lr, radius = (DEFAULT_VEHICLE[k] for k in ("m", "lf", "lr", "radius"))
    fz = np.array([lr, lr, lf, lf]) * m * _G / (2.0 * (lf + lr))
    peak = torque_level * mu * fz * radius
    width = 0.4
    torque = np.zeros((n, 4))
    for i in range(4):
        for sign, frac in ((1.0, 0.15 + 0.17 * i), (-1.0, 0.5 + 0.12 * i)):
            x = (t - frac * duration) / width
            bump = np.where((x > 0.0) & (x < 1.0), np.sin(np.pi * x) ** 2, 0.0)
            torque[:, i] += sign * peak[i] * bump
    return make_maneuver(n, dt, steer=steer, torque=torque, mu=mu, v_ref=v_ref, speed_control=1.0, v0=speed,
                         dtype=dtype)


def truth_params(tire: str = "magic", *, cx=None, cy=None, dtype=None, **vehicle):
    """Default parameters with the given tire model and stiffnesses.

    Args:
      tire: ``"magic"`` or ``"dugoff"``.
      cx, cy: (front, rear) stiffnesses per tire [N, N/rad]; default the
        preset's.
      dtype: floating dtype.
      **vehicle: overrides of :class:`evjax.VehicleParams` fields.
    """
    import jax.numpy as jnp

    from evjax import default_params

    p = default_params(tire, dtype=dtype)
    dt = p.vehicle.m.dtype
    t = p.tire
    if cx is not None:
        t = t._replace(cx=jnp.asarray(cx, dt))
    if cy is not None:
        t = t._replace(cy=jnp.asarray(cy, dt))
    v = p.vehicle._replace(**{k: jnp.asarray(x, dt) for k, x in vehicle.items()})
    return p._replace(tire=t, vehicle=v)


def reference_log(maneuver, key, *, params=None, sensor_params=None, sensor_config=None, drive: str = "lag",
                  velocities: bool = True, ins_noise: float = INS_NOISE, source: str = "reference"):
    """Simulate a manoeuvre, measure it and return it as a log, with the truth.

    Args:
      maneuver: an :class:`evjax.Maneuver` (its ``dt`` must divide the
        sensor period, 10 ms by default).
      key: JAX PRNG key of the noise (sensors from ``key``, the INS from
        ``fold_in(key, 1000)``).
      params: the truth; default ``evjax.default_params("magic")``.
      sensor_params: default :func:`evjax.estimation.sensors.default_sensor_params`.
      sensor_config: default :class:`evjax.estimation.sensors.SensorConfig` (100 Hz).
      drive: the truth's drive fidelity (``"lag"``, ``"ideal"``, ``"dtc"``).
      velocities: add INS vx, vy columns.
      ins_noise: their RMS noise [m/s].
      source: the log's source text.

    Returns:
      ``(log, truth)``: the :class:`~evjax.estimation.log.Log` and the true
      :class:`evjax.Trajectory` on the log's time grid.
    """
    import jax

    from evjax.estimation import simulate_and_measure
    from evjax.estimation.sensors import SensorConfig

    if sensor_config is None:
        sensor_config = SensorConfig()
    truth, meas = simulate_and_measure(maneuver, key, truth_params=params, sensor_params=sensor_params,
                                       sensor_config=sensor_config, drive=drive)
    vx = vy = None
    if velocities:
        k = jax.random.fold_in(key, 1000)
        noise = np.asarray(jax.random.normal(k, (2,) + truth.vx.shape, truth.vx.dtype), np.float64)
        vx = np.asarray(truth.vx, np.float64) + ins_noise * noise[0]
        vy = np.asarray(truth.vy, np.float64) + ins_noise * noise[1]
    cols = {k: np.asarray(v, np.float64) for k, v in meas.replace(vx=vx, vy=vy).columns().items()}
    log = log_from_columns(cols, source=source, require_wheels=meas.wheel_speed is not None)
    return log, truth


def example_log(*, dtype=None) -> tuple[Log, object]:
    """The example log of :data:`EXAMPLE_TRUTH`, simulated afresh: ``(log, truth)``."""
    import jax

    spec = EXAMPLE_TRUTH
    man = excitation_maneuver(mu=spec["mu"], dtype=dtype, **spec["maneuver"])
    params = truth_params(spec["tire"], cx=spec["cx"], cy=spec["cy"], dtype=dtype)
    return reference_log(man, jax.random.PRNGKey(spec["seed"]), params=params, source="example log")


def write_example_log(path: str = EXAMPLE_LOG_PATH) -> str:
    """Simulate the example log and write it (CSV, float32 precision: 9 digits)."""
    log, _ = example_log()
    cols = log.columns()
    units = dict(LOG_COLUMNS)
    header = ",".join(f"{c} [{units[c]}]" for c in cols)
    table = np.stack([np.asarray(v, np.float64) for v in cols.values()], axis=1)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    # 7 significant digits: float32's resolution and a third less file.
    np.savetxt(path, table, fmt="%.7g", delimiter=",", header=header, comments="")
    return path
