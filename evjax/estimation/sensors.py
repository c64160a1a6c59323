"""Sensors: what a production car measures, from a simulated trajectory.

A :class:`~evjax.estimation.log.Log` holds the signals the estimator reads (MODEL.md
section 8): front road-wheel steer angle, yaw rate, body accelerations
ax, ay at the CG, the four wheel speeds, the four drive torques (known
from the motor currents) and, optionally, a GNSS ground speed at a low
rate. Every signal has a leading time axis on one output grid of period
``SensorConfig.dt``; per-wheel signals are (T, 4), wheels (FL, FR, RL,
RR).

Each channel is the true signal sampled at the channel's own rate and held
(zero-order hold) on the output grid, plus a constant bias, plus white
Gaussian noise drawn once per channel sample from a PRNG key, then
quantised to the channel's resolution:

    y_k = q round((x(t_j) + b + sigma n_j) / q),  t_j = the latest channel
          sample time <= t_k,  n_j ~ N(0, 1) i.i.d.

(q = 0 skips the quantisation.) The output grid is a decimation of the
simulation grid (every ``dt / dt_sim``-th sample), so simulate with
``SimConfig(output_stride=...)`` or any finer step: the ratio must be an
integer, as must every channel period over ``dt``.

Frames and signs: MODEL.md section 1 (ISO 8855 body frame at the CG; steer
> 0 turns left; yaw rate > 0 turning left; ax > 0 accelerating; ay > 0 to
the left; wheel speed > 0 rolling forward; torque at the wheel, > 0
driving). Units SI. The steering sensor of a real car reads the steering
wheel; here it reads the road-wheel angle (the steering ratio is taken as
known and exact).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evjax import _prng
from evjax._jit import jit
from evjax.estimation.log import Log


class Channel(NamedTuple):
    """Error model of one sensor channel (all leaves arrays).

    Attributes:
      noise: standard deviation of the white noise per channel sample
        (the channel's unit).
      bias: constant offset (the channel's unit); (4,) allowed for a
        per-wheel channel.
      quantum: resolution q of the output; 0 for none.
    """

    noise: jax.Array
    bias: jax.Array
    quantum: jax.Array


class SensorParams(NamedTuple):
    """Error models of every channel (a pytree of arrays).

    Attributes:
      steer, yaw_rate, ax, ay, wheel_speed, torque, gnss_speed: a
        :class:`Channel` each, in rad, rad/s, m/s^2, m/s^2, rad/s, N m and
        m/s.
    """

    steer: Channel
    yaw_rate: Channel
    ax: Channel
    ay: Channel
    wheel_speed: Channel
    torque: Channel
    gnss_speed: Channel

    def scale_noise(self, factor) -> SensorParams:
        """The same sensors with every noise standard deviation times ``factor``."""
        return SensorParams(*(c._replace(noise=c.noise * factor) for c in self))


_DEG = math.pi / 180.0

#: Default channel errors ``(noise, bias, quantum)`` and why (SI units):
DEFAULT_ERRORS = dict(
    # Steering-angle sensor: 0.1 deg steps at the steering wheel (the usual
    # CAN resolution) over a steering ratio of about 15 give 1.2e-4 rad at
    # the road wheel; noise of the same order; the offset is calibrated at
    # the end of the line, so no bias.
    steer=(1e-4, 0.0, 0.1 * _DEG / 15.0),
    # ESC yaw-rate gyro: about 0.1 deg/s RMS noise with its internal
    # low-pass, a residual offset of 0.1 deg/s after standstill offset
    # compensation, 0.01 deg/s resolution on the bus.
    yaw_rate=(0.1 * _DEG, 0.1 * _DEG, 0.01 * _DEG),
    # ESC accelerometers behind their internal ~15 Hz low-pass: 0.1 m/s^2
    # RMS on a normal road (the bundled race-track log, unfiltered at
    # 100 Hz, shows about 1 m/s^2: ten times this), a residual offset of
    # 0.05 m/s^2 (mounting and calibration), 0.01 m/s^2 resolution.
    ax=(0.1, 0.05, 0.01),
    ay=(0.1, 0.05, 0.01),
    # ABS wheel-speed sensors: 0.0625 km/h per bit on the bus, 0.059 rad/s
    # at R = 0.294 m; tooth-spacing jitter of about 0.05 rad/s RMS; no
    # bias (a wrong rolling radius is a scale error, not modelled here).
    wheel_speed=(0.05, 0.0, 0.0625 / 3.6 / 0.294),
    # Drive torque estimated by the inverter from the phase currents: about
    # 1 % of the 160 N m rated motor torque, times the gear G = 3, i.e.
    # 5 N m at the wheel; 0.1 N m motor-side resolution (0.3 at the wheel).
    torque=(5.0, 0.0, 0.3),
    # GNSS ground speed (consumer receiver): 0.05 m/s RMS, 0.01 m/s steps.
    gnss_speed=(0.05, 0.0, 0.01),
)


def default_sensor_params(*, dtype=None) -> SensorParams:
    """The production-car sensors of :data:`DEFAULT_ERRORS`.

    Args:
      dtype: floating dtype of the leaves; default JAX's default float.
    """
    if dtype is None:
        dtype = jnp.asarray(0.0).dtype
    return SensorParams(**{
        name: Channel(*(jnp.asarray(v, dtype) for v in values)) for name, values in DEFAULT_ERRORS.items()
    })


CHANNELS = SensorParams._fields


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """Static sampling configuration (hashable).

    Attributes:
      dt: period of the output grid [s] (default 0.01: 100 Hz, the rate at
        which a production car's chassis signals come over CAN).
      rates: sample rate of each channel [Hz], a tuple of (channel, rate)
        pairs; channels not listed run at 1 / dt. Each period must be an
        integer multiple of ``dt``. Default: GNSS at 10 Hz (a consumer
        receiver), the rest at 100 Hz.
      gnss: whether the car has a GNSS speed (default False: the paper's
        estimator uses the chassis sensors only).
    """

    dt: float = 0.01
    rates: tuple = (("gnss_speed", 10.0),)
    gnss: bool = False

    def __post_init__(self):
        if not (isinstance(self.dt, (int, float)) and self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"config.dt: must be a positive finite number, got {self.dt!r}")
        for item in self.rates:
            if not (isinstance(item, tuple) and len(item) == 2 and item[0] in CHANNELS):
                raise ValueError(f"config.rates: expected (channel, Hz) pairs with channels in {CHANNELS}, "
                                 f"got {item!r}")
            self.hold(item[0])

    def rate(self, channel: str) -> float:
        """Sample rate of ``channel`` [Hz]."""
        return dict(self.rates).get(channel, 1.0 / self.dt)

    def hold(self, channel: str) -> int:
        """Output samples per channel sample (the zero-order-hold length)."""
        rate = self.rate(channel)
        if not rate > 0:
            raise ValueError(f"config.rates[{channel!r}]: must be > 0, got {rate!r}")
        ratio = 1.0 / (rate * self.dt)
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-6 * ratio:
            raise ValueError(
                f"config.rates[{channel!r}]: the period 1/{rate:g} s is not an integer multiple of "
                f"config.dt = {self.dt:g} s"
            )
        return n


def _held_indices(n_out: int, stride: int, hold: int):
    """Simulation-grid index of the channel sample held at each output sample."""
    k = np.arange(n_out)
    return (k // hold) * hold * stride, (k // hold) * hold


def _channel(x, idx_sim, idx_out, noise, ch: Channel):
    """Sample, hold, add bias and noise, quantise (see the module docstring)."""
    y = x[idx_sim] + ch.bias + ch.noise * noise[idx_out]
    q = ch.quantum
    has_q = q > 0
    q_safe = jnp.where(has_q, q, 1.0)
    return jnp.where(has_q, jnp.round(y / q_safe) * q_safe, y)


def _stride(config: SensorConfig, dt_sim: float) -> int:
    ratio = config.dt / dt_sim
    n = round(ratio)
    # 1e-4 relative: a float32 time axis reads dt to about 1e-5 s at 100 s.
    if n < 1 or abs(ratio - n) > 1e-4 * ratio:
        raise ValueError(
            f"config.dt: {config.dt:g} s is not an integer multiple of the trajectory's step {dt_sim:g} s"
        )
    return n


def measure(key, traj, sensor_params: SensorParams, *, config: SensorConfig = SensorConfig(),
            dt_sim: float | None = None) -> Log:
    """Turn a simulated trajectory into production-car measurements.

    The output grid is t_k = traj.time[0] + k config.dt, k = 0..T_out - 1,
    with T_out = floor(T / stride), stride = config.dt / dt_sim. Truth is
    read from ``traj`` (:class:`evjax.Trajectory`): ``steer``,
    ``yaw_rate``, ``ax``, ``ay``, ``wheel_speed``, ``torque`` and the GNSS
    speed ``hypot(vx, vy)`` at the CG. Channel j of the noise comes from
    ``jax.random.fold_in(key, j)``, so enabling GNSS does not change the
    other channels' noise.

    Pure and traceable: it can be vmapped over keys and trajectories
    (pass ``dt_sim`` when ``traj.time`` is traced).

    Args:
      key: a JAX PRNG key.
      traj: a single-run trajectory, fields (T,) and (T, 4).
      sensor_params: the channels' errors (:func:`default_sensor_params`).
      config: static sampling configuration.
      dt_sim: the trajectory's time step [s]; default from ``traj.time``.

    Returns:
      :class:`~evjax.estimation.log.Log` (GNSS fields None unless ``config.gnss``).

    Raises:
      ValueError: rates that do not divide, a trajectory shorter than one
        output period, or a trajectory step that cannot be read.
      TypeError: if ``sensor_params`` is not a :class:`SensorParams`.
    """
    if not isinstance(sensor_params, SensorParams):
        raise TypeError(f"sensor_params: expected SensorParams, got {type(sensor_params).__name__}")
    if not isinstance(config, SensorConfig):
        raise TypeError(f"config: expected SensorConfig, got {type(config).__name__}")
    n_sim = traj.time.shape[0]
    if dt_sim is None:
        if isinstance(traj.time, jax.core.Tracer):
            raise ValueError("dt_sim: required when traj.time is traced (inside jit or vmap)")
        if n_sim < 2:
            raise ValueError("traj.time: need at least two samples to read the time step; pass dt_sim")
        dt_sim = float(traj.time[1] - traj.time[0])
    stride = _stride(config, dt_sim)
    if n_sim // stride < 1:
        raise ValueError(f"traj: {n_sim} samples are shorter than one output period of {config.dt:g} s")
    return _measure_jit(key, traj, sensor_params, config, stride)


def _measure(key, traj, sensor_params, config, stride):
    n_out = traj.time.shape[0] // stride
    dtype = traj.vx.dtype
    channels = [("steer", traj.steer), ("yaw_rate", traj.yaw_rate), ("ax", traj.ax), ("ay", traj.ay),
                ("wheel_speed", traj.wheel_speed), ("torque", traj.torque)]
    if config.gnss:
        channels.append(("gnss_speed", jnp.sqrt(traj.vx**2 + traj.vy**2)))
    noises = _noise(key, [(n_out,) + x.shape[1:] for _, x in channels], dtype)
    out = dict(time=traj.time[np.arange(n_out) * stride])
    for (name, x), noise in zip(channels, noises, strict=True):
        idx_sim, idx_out = _held_indices(n_out, stride, config.hold(name))
        out[name] = _channel(x, idx_sim, idx_out, noise, getattr(sensor_params, name))
    if config.gnss:
        hold = config.hold("gnss_speed")
        out["gnss_valid"] = jnp.asarray(np.arange(n_out) % hold == 0, dtype)
    return Log(**out)


def _noise(key, shapes, dtype) -> list:
    """Standard normal noise of each channel j, shape ``shapes[j]``:
    ``jax.random.normal(jax.random.fold_in(key, j), shapes[j], dtype)``.

    For threefry keys by :mod:`evjax._prng`'s hash, written out in
    ``jax.numpy``: the same random bits as ``jax.random``, whose hash XLA's
    CPU backend compiles as a loop of its own per call. ``measure`` of a
    1 s trajectory (7 channels) compiled in 0.86 s against 1.39 s, and
    vmapped over 6 trajectories in 0.91 s against 2.78 s (float32), the
    noise equal bit for bit. Other keys, floats other than float32 and
    float64, or channels of 2**32 elements or more, go through
    ``jax.random``.
    """
    sizes = [math.prod(shape) for shape in shapes]
    raw = _prng.threefry_data(key)
    if raw is None or not _prng.float_supported(dtype) or max(sizes) >= 2**32:
        return [jax.random.normal(jax.random.fold_in(key, j), shape, dtype) for j, shape in enumerate(shapes)]
    k1, k2 = _prng.subkeys(raw[0], raw[1], len(shapes))
    out = []
    for j, (shape, size) in enumerate(zip(shapes, sizes, strict=True)):
        w1, w2 = _prng.threefry(k1[j], k2[j], 0, jax.lax.iota(jnp.uint32, size))
        out.append(_prng.normal(w1, w2, dtype).reshape(shape))
    return out


_measure_jit = jit(_measure, static_argnames=("config", "stride"))


def truth_on_grid(traj, *, config: SensorConfig = SensorConfig(), dt_sim: float | None = None):
    """The trajectory decimated to the measurement grid of :func:`measure`.

    Returns a trajectory of the same type whose samples are at the
    measurement times (for comparing estimates with the truth).
    """
    if dt_sim is None:
        dt_sim = float(traj.time[1] - traj.time[0])
    stride = _stride(config, dt_sim)
    n_out = traj.time.shape[0] // stride
    idx = np.arange(n_out) * stride
    return jax.tree_util.tree_map(lambda a: a[idx], traj)
