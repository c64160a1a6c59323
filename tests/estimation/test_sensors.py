"""Tests of :mod:`evjax.estimation.sensors`: the error model of each channel, sampling, keys.

References are the definitions themselves on a synthetic trajectory whose
signals are known in closed form: the noise's sample mean and standard
deviation against the configured ones (with chi-square / normal bounds for
the sample size), the bias, the quantisation grid, the zero-order hold of a
slower channel, and the decimation from the simulation grid. One short
simulated run checks the real :class:`evjax.Trajectory` input and vmap.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax import maneuvers
from evjax.estimation import sensors
from evjax.estimation.log import Log, validate_log
from evjax.estimation.sensors import (
    Channel,
    SensorConfig,
    default_sensor_params,
    measure,
    truth_on_grid,
)

T_SIM, DT_SIM = 4000, 1e-3  # 4 s at 1 ms


def _synthetic(dtype=jnp.float32):
    """A trajectory of smooth known signals on the 1 ms grid (only the fields measure reads)."""
    t = np.arange(T_SIM) * DT_SIM
    s = np.sin(2 * np.pi * 0.5 * t)
    wheels = np.stack([60.0 + 5 * s, 61.0 + 5 * s, 62.0 - 5 * s, 63.0 + 0 * s], axis=-1)
    fields = {f: np.zeros((T_SIM, 4) if f in evjax.trajectory.PER_WHEEL_FIELDS else (T_SIM,))
              for f in evjax.TRAJECTORY_FIELDS}
    fields.update(time=t, steer=0.02 * s, yaw_rate=0.1 * s, ax=1.5 * s, ay=-3.0 * s, vx=20.0 + s,
                  vy=0.3 * s, wheel_speed=wheels, torque=np.stack([100.0 * s] * 4, axis=-1))
    return evjax.Trajectory(**{k: jnp.asarray(v, dtype) for k, v in fields.items()})


def _silent(params):
    """Every channel without noise, bias or quantisation."""
    return type(params)(*(Channel(c.noise * 0, c.bias * 0, c.quantum * 0) for c in params))


@pytest.fixture(scope="module")
def traj():
    return _synthetic()


def test_noise_free_decimates_the_truth(traj):
    """No errors: the measurement is the truth at every 10th simulation sample."""
    m = measure(jax.random.PRNGKey(0), traj, _silent(default_sensor_params()))
    assert m.time.shape == (T_SIM // 10,)
    np.testing.assert_allclose(m.time, traj.time[::10], atol=1e-6)
    for name in ("steer", "yaw_rate", "ax", "ay", "wheel_speed", "torque"):
        np.testing.assert_array_equal(getattr(m, name), getattr(traj, name)[::10], err_msg=name)
    assert m.gnss_speed is None and m.gnss_valid is None
    grid = truth_on_grid(traj)
    np.testing.assert_array_equal(grid.vx, traj.vx[::10])


@pytest.mark.parametrize("name", ["yaw_rate", "ay", "wheel_speed"])
def test_noise_and_bias_statistics(traj, name):
    """Error = bias + N(0, sigma^2): the sample mean and std match.

    With n samples the sample mean has standard error sigma / sqrt(n) and
    the sample std a relative standard error 1 / sqrt(2 n); the bounds are
    five standard errors (a false alarm less than once in a million runs).
    """
    p = _silent(default_sensor_params())
    sigma, bias = {"yaw_rate": (0.01, 0.003), "ay": (0.2, -0.05), "wheel_speed": (0.3, 0.1)}[name]
    ch = Channel(*(jnp.asarray(x, jnp.float32) for x in (sigma, bias, 0.0)))
    p = p._replace(**{name: ch})
    m = measure(jax.random.PRNGKey(3), traj, p)
    err = np.asarray(getattr(m, name), np.float64) - np.asarray(getattr(traj, name)[::10], np.float64)
    n = err.size
    assert abs(err.mean() - bias) < 5 * sigma / np.sqrt(n)
    assert abs(err.std() / sigma - 1) < 5 / np.sqrt(2 * n)
    if err.ndim == 2:  # per-wheel channels draw independent noise per wheel
        c = np.corrcoef(err.T - bias)
        assert np.max(np.abs(c - np.eye(4))) < 5 / np.sqrt(err.shape[0])


def test_quantisation(traj):
    """Values lie on the grid q Z and within q / 2 of the truth (no noise)."""
    q = 0.25
    p = _silent(default_sensor_params())
    p = p._replace(ax=Channel(*(jnp.asarray(x, jnp.float32) for x in (0.0, 0.0, q))))
    m = measure(jax.random.PRNGKey(0), traj, p)
    ax = np.asarray(m.ax, np.float64)
    np.testing.assert_allclose(ax / q, np.round(ax / q), atol=1e-5)
    assert np.max(np.abs(ax - np.asarray(traj.ax[::10]))) <= q / 2 + 1e-6
    assert len(np.unique(ax)) > 5  # it is quantised, not flattened


def test_slow_channel_is_held(traj):
    """A 10 Hz channel on the 100 Hz grid: constant over blocks of 10, the truth at block starts."""
    cfg = SensorConfig(rates=(("ay", 10.0), ("gnss_speed", 5.0)), gnss=True)
    m = measure(jax.random.PRNGKey(0), traj, _silent(default_sensor_params()), config=cfg)
    ay = np.asarray(m.ay).reshape(-1, 10)
    np.testing.assert_array_equal(ay, np.repeat(ay[:, :1], 10, axis=1))
    np.testing.assert_array_equal(ay[:, 0], np.asarray(traj.ay)[::100])
    # GNSS at 5 Hz: a fix every 20 samples, the CG's ground speed.
    valid = np.asarray(m.gnss_valid)
    np.testing.assert_array_equal(np.nonzero(valid)[0], np.arange(0, 400, 20))
    speed = np.hypot(np.asarray(traj.vx, np.float64), np.asarray(traj.vy, np.float64))[::200]
    np.testing.assert_allclose(np.asarray(m.gnss_speed)[::20], speed, rtol=1e-6)


def test_noise_is_held_with_the_sample(traj):
    """Noise is drawn per channel sample, so a held sample keeps its noise."""
    cfg = SensorConfig(rates=(("yaw_rate", 20.0),))
    m = measure(jax.random.PRNGKey(1), traj, default_sensor_params(), config=cfg)
    r = np.asarray(m.yaw_rate).reshape(-1, 5)
    np.testing.assert_array_equal(r, np.repeat(r[:, :1], 5, axis=1))


def test_keys(traj):
    """Same key, same measurements; another key, other noise; GNSS leaves the other channels alone."""
    p = default_sensor_params()
    a = measure(jax.random.PRNGKey(5), traj, p)
    b = measure(jax.random.PRNGKey(5), traj, p)
    c = measure(jax.random.PRNGKey(6), traj, p)
    d = measure(jax.random.PRNGKey(5), traj, p, config=SensorConfig(gnss=True))
    np.testing.assert_array_equal(a.ay, b.ay)
    assert not np.allclose(a.ay, c.ay)
    for name in ("steer", "yaw_rate", "ax", "ay", "wheel_speed", "torque"):
        np.testing.assert_array_equal(getattr(a, name), getattr(d, name))


def test_noise_is_jax_random_normal_per_channel():
    """Channel j's noise is ``jax.random.normal(fold_in(key, j), shape)``:
    sensors._noise (one hash per channel, evjax._prng) against jax.random
    (the reference), jitted, float32, to
    2 ulp (erfinv compiled in another program). evjax._prng's own tests
    cover float64 and the keys it hands back to jax.random."""
    shapes = [(400,), (400,), (400, 4), (7,), (1,)]
    ours = jax.jit(lambda k: sensors._noise(k, shapes, jnp.float32))
    ref = jax.jit(lambda k: [jax.random.normal(jax.random.fold_in(k, j), shape, jnp.float32)
                             for j, shape in enumerate(shapes)])
    key = jax.random.PRNGKey(11)
    for a, b, shape in zip(ours(key), ref(key), shapes, strict=True):
        assert a.shape == shape and a.dtype == jnp.float32
        np.testing.assert_array_max_ulp(np.asarray(a), np.asarray(b), maxulp=2)


def test_default_noise_scale(traj):
    """scale_noise multiplies every noise and nothing else."""
    p = default_sensor_params()
    q = p.scale_noise(10.0)
    for a, b in zip(p, q, strict=True):
        np.testing.assert_allclose(b.noise, 10 * a.noise, rtol=1e-6)
        np.testing.assert_array_equal(b.bias, a.bias)
        np.testing.assert_array_equal(b.quantum, a.quantum)


def test_simulated_trajectory_vmap_and_dtype():
    """On a real rollout: float32 kept; vmap over keys equals a loop."""
    traj = evjax.simulate(evjax.default_params(), maneuvers.build("paper", duration=0.5))
    assert traj.vx.dtype == jnp.float32
    p = default_sensor_params()
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    batched = jax.vmap(lambda k: measure(k, traj, p, dt_sim=1e-3))(keys)
    for i in range(3):
        single = measure(keys[i], traj, p)
        for name in ("ay", "wheel_speed"):
            np.testing.assert_array_equal(getattr(batched, name)[i], getattr(single, name))
    assert batched.ay.dtype == jnp.float32 and batched.ay.shape == (3, 50)
    # The measured wheel speeds are the rolling wheels (20 m/s / R) to within the noise.
    assert abs(float(np.mean(batched.wheel_speed)) - 20.0 / 0.294) < 0.1


def test_bad_configuration_raises(traj):
    with pytest.raises(ValueError, match="config.rates"):
        SensorConfig(rates=(("ay", 30.0),))  # 1/30 s is not a multiple of 10 ms
    with pytest.raises(ValueError, match="config.rates"):
        SensorConfig(rates=(("speedometer", 10.0),))
    with pytest.raises(ValueError, match="config.dt"):
        SensorConfig(dt=-1.0)
    with pytest.raises(ValueError, match="config.dt"):
        measure(jax.random.PRNGKey(0), traj, default_sensor_params(), config=SensorConfig(dt=0.0015))
    with pytest.raises(TypeError, match="sensor_params"):
        measure(jax.random.PRNGKey(0), traj, {"ay": 1.0})


def test_validate_log_names_the_field(traj):
    m = measure(jax.random.PRNGKey(0), traj, default_sensor_params())
    validate_log(m)
    with pytest.raises(ValueError, match="meas.ay"):
        validate_log(m.replace(ay=m.ay.at[7].set(jnp.nan)))
    with pytest.raises(ValueError, match="meas.wheel_speed"):
        validate_log(m.replace(wheel_speed=m.wheel_speed[:, :3]))
    with pytest.raises(ValueError, match="meas.time"):
        validate_log(m.replace(time=m.time[::-1]))
    with pytest.raises(TypeError, match="meas"):
        validate_log({f: getattr(m, f) for f in ("time", "steer", "yaw_rate", "ax", "ay")})
    assert isinstance(m, Log)
