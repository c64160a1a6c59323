"""Tests of evjax.maneuvers: each manoeuvre against its specification and physics.

Expectations come from the standards' definitions (signal shapes, timing,
amplitudes), the linear bicycle model, and physical bounds (friction,
power, energy), never from earlier outputs of the code. Rollouts are
compiled once per manoeuvre shape, so the simulated trajectories are
cached at module scope and shared by the tests.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax import maneuvers as mv

G = 9.81
NAMES = [
    "paper", "step_steer", "sine_with_dwell", "double_lane_change", "constant_radius",
    "full_acceleration", "regen_braking", "split_mu_braking", "mu_step", "random",
]


@pytest.fixture(scope="module")
def params():
    return evjax.default_params()


@pytest.fixture(scope="module")
def sim(params):
    """sim(name, **options) -> (maneuver, trajectory as numpy), cached."""
    cache = {}

    def run(name, **options):
        key = (name, tuple(sorted(options.items())))
        if key not in cache:
            m = mv.build(name) if not options else mv.MANEUVERS[name][0](**options)
            tr = evjax.simulate(params, m)
            cache[key] = (m, jax.tree_util.tree_map(np.asarray, tr))
        return cache[key]

    return run


def _linear_steer(params, ay, v):
    """delta = ay L (1 + K v^2) / v^2 from the parameters (independent of the module)."""
    p, cy = params.vehicle, float(params.tire.cy[0])
    m, lf, lr = float(p.m), float(p.lf), float(p.lr)
    wheelbase = lf + lr
    k = m * (lr - lf) / (2.0 * cy * wheelbase**2)
    return ay * wheelbase * (1.0 + k * v**2) / v**2


def _window(tr, t0, t1):
    return (tr.time >= t0) & (tr.time < t1)


# ----------------------------------------------------------------------------
# Every manoeuvre
# ----------------------------------------------------------------------------


def test_registry_lists_every_manoeuvre():
    listed = mv.list_maneuvers()
    assert [name for name, _ in listed] == NAMES
    for name, desc in listed:
        assert isinstance(desc, str) and desc and "\n" not in desc
        assert mv.MANEUVERS[name][1] == desc


@pytest.mark.parametrize("name", NAMES)
def test_builds_validates_and_simulates_finite(name, sim, params):
    m, tr = sim(name)
    evjax.validate_maneuver(m, batched=False)
    assert m.dt == 1e-3
    assert np.allclose(np.asarray(m.time()), np.arange(m.num_steps) * 1e-3)
    for field, value in tr._asdict().items():
        assert np.all(np.isfinite(value)), f"{name}: {field} has NaN/inf"
    # Friction bound: |a| m <= sum_i mu_i Fz_i + resistance (MODEL.md sections 3, 5).
    v = params.vehicle
    res = 0.5 * float(v.rho * v.area * v.cd) * tr.vx**2 / float(v.m) + float(v.crr) * G
    grip = np.sum(tr.mu * tr.Fz, axis=-1) / float(v.m)
    a = np.hypot(tr.ax, tr.ay)
    assert np.all(a <= 1.01 * grip + res + 1e-3), f"{name}: max excess {np.max(a - grip - res):.3f} m/s^2"


def test_build_unknown_name_lists_valid_names():
    with pytest.raises(ValueError, match="'nope'") as err:
        mv.build("nope")
    for name in NAMES:
        assert name in str(err.value)


def test_build_duration_and_dt_options():
    m = mv.build("step_steer", duration=1.5, dt=2e-3)
    assert m.num_steps == 750 and m.dt == 2e-3
    with pytest.raises(ValueError, match="duration"):
        mv.build("paper", duration=-1.0)
    with pytest.raises(ValueError, match="dt"):
        mv.build("paper", dt=0.0)


@pytest.mark.parametrize("name", NAMES)
def test_dtype_follows_option(name, x64):
    m64 = mv.build(name, duration=0.5, dtype=jnp.float64)
    m32 = mv.build(name, duration=0.5, dtype=jnp.float32)
    for leaf in jax.tree_util.tree_leaves(m64):
        assert leaf.dtype == jnp.float64
    for leaf in jax.tree_util.tree_leaves(m32):
        assert leaf.dtype == jnp.float32


def test_stack_matches_individual_manoeuvres():
    parts = [mv.paper(duration=1.0), mv.step_steer(duration=1.0), mv.regen_braking(duration=1.0)]
    batch = mv.stack(parts)
    evjax.validate_maneuver(batch, batched=True)
    assert batch.dt == 1e-3 and batch.steer.shape == (3, 1000) and batch.torque.shape == (3, 1000, 4)
    for i, part in enumerate(parts):
        for a, b in zip(jax.tree_util.tree_leaves(part), jax.tree_util.tree_leaves(batch), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[i])


def test_stack_rejects_mismatched_manoeuvres():
    with pytest.raises(ValueError, match="steer"):
        mv.stack([mv.paper(duration=1.0), mv.paper(duration=2.0)])
    with pytest.raises(ValueError, match="dt"):
        mv.stack([mv.paper(duration=1.0), mv.paper(duration=1.0, dt=2e-3)])
    with pytest.raises(ValueError, match="path"):
        mv.stack([mv.paper(duration=1.0), mv.double_lane_change(duration=1.0)])
    with pytest.raises(ValueError, match="at least one"):
        mv.stack([])


# ----------------------------------------------------------------------------
# Deterministic manoeuvres, against their specifications
# ----------------------------------------------------------------------------


def test_paper_speed_held_and_left_then_right_pulse(sim):
    m, tr = sim("paper")
    assert m.duration == pytest.approx(10.0)
    assert np.all(np.abs(tr.vx - 20.0) < 0.5)
    steer = np.asarray(m.steer)
    t = tr.time
    k_max, k_min = int(np.argmax(steer)), int(np.argmin(steer))
    assert steer[k_max] == pytest.approx(0.03, rel=1e-3)
    assert steer[k_min] == pytest.approx(-0.03, rel=1e-3)
    assert t[k_max] < t[k_min]  # left first
    # Two separate bumps, each of one sign, with zero steer before and between.
    assert np.all(steer[t < 1.0] == 0.0) and np.all(steer[(t > 4.0) & (t < 5.0)] == 0.0)
    assert np.all(steer[t < 4.0] >= 0.0) and np.all(steer[t > 4.0] <= 0.0)
    # The car follows: yaw left in the first pulse, right in the second.
    assert tr.yaw_rate[k_max] > 0.05 and tr.yaw_rate[k_min] < -0.05


def test_step_steer_reaches_iso_7401_lateral_acceleration(sim, params):
    m, tr = sim("step_steer")
    v = 80.0 / 3.6
    amp = _linear_steer(params, 4.0, v)
    assert amp == pytest.approx(0.028, abs=1e-3)
    steer = np.asarray(m.steer)
    assert np.all(steer[tr.time < 0.5] == 0.0)
    assert steer[tr.time >= 0.65 + 1e-9] == pytest.approx(amp, rel=1e-5)
    assert np.all(np.diff(steer) >= 0.0)
    steady = _window(tr, m.duration - 1.0, m.duration)
    assert np.mean(tr.ay[steady]) == pytest.approx(4.0, rel=0.15)
    assert np.all(np.abs(tr.vx - v) < 0.5)


def test_sine_with_dwell_signal_follows_fmvss_126(sim, params):
    m, tr = sim("sine_with_dwell")
    f, t0 = 0.7, 0.5
    amp = 5.0 * _linear_steer(params, 0.3 * G, 80.0 / 3.6)
    assert amp == pytest.approx(0.1, rel=0.1)
    steer, t = np.asarray(m.steer), tr.time
    tau = t - t0
    assert np.max(steer) == pytest.approx(amp, rel=1e-4)
    assert t[np.argmax(steer)] == pytest.approx(t0 + 0.25 / f, abs=2e-3)
    dwell = (tau > 0.75 / f + 1e-3) & (tau < 0.75 / f + 0.5 - 1e-3)
    assert np.sum(dwell) > 490 and np.allclose(steer[dwell], -amp)
    assert np.all(steer[tau < 0] == 0.0) and np.all(steer[tau > 1.0 / f + 0.5] == 0.0)
    # Coasting: no drive, and a passive car cannot gain kinetic energy.
    assert np.all(np.asarray(m.speed_control) == 0.0) and np.all(np.asarray(m.torque) == 0.0)
    p = params.vehicle
    energy = (
        0.5 * float(p.m) * (tr.vx**2 + tr.vy**2) + 0.5 * float(p.jz) * tr.yaw_rate**2
        + 0.5 * float(p.jw) * np.sum(tr.wheel_speed**2, axis=-1)
    )
    assert np.all(np.diff(energy) <= 1.0)  # J per step; float32 round-off ~0.03 J


def test_double_lane_change_path_geometry():
    ds, v, duration = 0.5, 60.0 / 3.6, 8.0
    m = mv.double_lane_change()
    path = np.asarray(m.path, dtype=np.float64)
    assert float(m.path_ds) == ds
    assert np.allclose(path[0], 0.0)
    spacing = np.hypot(*np.diff(path, axis=0).T)
    assert np.allclose(spacing, ds, rtol=1e-3)
    assert spacing.sum() >= v * duration + 5.0  # covers the drive and the look-ahead
    # ISO 3888-1 sections: 15 m straight, 30 m change to 3.5 m, 25 m hold, 25 m back.
    x, y = path.T
    assert np.all(np.abs(y[x <= 15.0]) < 1e-6)
    assert np.allclose(y[(x >= 45.0) & (x <= 70.0)], 3.5, atol=1e-6)
    assert np.all(np.abs(y[x >= 95.0]) < 1e-6)
    # Peak curvature of a raised cosine: A pi^2 / (2 l^2).
    heading = np.unwrap(np.arctan2(np.diff(y), np.diff(x)))
    kappa = np.diff(heading) / ds
    first = (x[1:-1] > 14.0) & (x[1:-1] < 46.0)
    second = (x[1:-1] > 69.0) & (x[1:-1] < 96.0)
    assert np.max(np.abs(kappa[first])) == pytest.approx(3.5 * np.pi**2 / (2 * 30.0**2), rel=0.03)
    assert np.max(np.abs(kappa[second])) == pytest.approx(3.5 * np.pi**2 / (2 * 25.0**2), rel=0.03)
    # The default 60 km/h stays within dry friction; the standard's 80 km/h would not.
    assert v**2 * np.max(np.abs(kappa)) < 0.9 * G < (80.0 / 3.6) ** 2 * np.max(np.abs(kappa))
    assert np.all(np.asarray(m.path_follow) == 1.0) and np.all(np.asarray(m.steer) == 0.0)
    assert np.all(np.asarray(m.speed_control) == 1.0) and float(m.v0) == pytest.approx(v)


def test_double_lane_change_driver_follows_path_below_the_limit(sim):
    # At 50 km/h the centre line asks for at most 5.3 m/s^2: within dry friction.
    v = 50.0 / 3.6
    m, tr = sim("double_lane_change", speed=v)
    y_ref = mv.lane_change_profile(tr.X)
    assert np.max(np.abs(tr.Y - y_ref)) < 0.5
    hold = (tr.X > 50.0) & (tr.X < 68.0)
    assert np.sum(hold) > 100 and np.all(np.abs(tr.Y[hold] - 3.5) < 0.3)
    assert abs(tr.Y[-1]) < 0.3 and tr.X[-1] > 100.0
    assert np.all(np.abs(tr.vx - v) < 1.0)


def test_constant_radius_stays_on_the_circle(sim, params):
    m, tr = sim("constant_radius")
    radius = 40.0
    path = np.asarray(m.path, dtype=np.float64)
    assert np.allclose(np.hypot(path[:, 0], path[:, 1] - radius), radius, atol=1e-3)
    assert np.allclose(np.hypot(*np.diff(path, axis=0).T), float(m.path_ds), rtol=1e-3)
    driven = np.sum(np.hypot(tr.vx, tr.vy)) * m.dt
    assert (path.shape[0] - 1) * float(m.path_ds) > driven + float(params.driver.lookahead)
    assert driven > 2 * np.pi * radius  # more than one lap
    v_ref = np.asarray(m.v_ref)
    assert v_ref[0] == pytest.approx(5.0)
    assert v_ref[-1] == pytest.approx(math.sqrt(0.9 * G * radius), rel=1e-3)
    assert np.all(np.diff(v_ref) > 0)
    # Quasi-steady below 0.6 g: on the circle, and ay = v^2 / R, r = v / R.
    rad_dev = np.hypot(tr.X, tr.Y - radius) - radius
    linear = (tr.time > 3.0) & (tr.ay < 0.6 * G)
    assert np.sum(linear) > 15000
    assert np.max(np.abs(rad_dev[linear])) < 0.5
    np.testing.assert_allclose(tr.ay[linear], tr.vx[linear] ** 2 / radius, rtol=0.05)
    np.testing.assert_allclose(tr.yaw_rate[linear], tr.vx[linear] / radius, rtol=0.05)
    assert np.max(tr.ay) > 0.7 * G  # the ramp takes the car towards its limit


def test_full_acceleration_from_rest(sim, params):
    m, tr = sim("full_acceleration")
    assert float(m.v0) == 0.0 and tr.vx[0] == 0.0
    d, v = params.drive, params.vehicle
    t_max = float(d.gear * d.tm_max)
    assert t_max == pytest.approx(1155.0)
    assert np.all(np.abs(tr.torque) <= t_max * (1 + 1e-5))
    assert np.all(np.abs(tr.torque * tr.wheel_speed) <= float(d.p_max) * 1.01)
    # The speed limiter: no driving torque from 1.1 n_max (wheel speed 1.1 n_max / G).
    w_top = float(d.n_max / d.gear)
    assert np.all(tr.torque[tr.wheel_speed >= 1.1 * w_top] <= 1e-3)
    assert np.max(tr.wheel_speed) < 1.1 * w_top + 0.5
    after = tr.time > 0.1
    assert np.all(np.diff(tr.vx[after]) >= 0.0)
    # Traction limit: ax <= mu g, so 0-100 km/h takes at least 27.8 / (0.9 g) = 3.15 s.
    t100 = tr.time[np.argmax(tr.vx >= 100 / 3.6)]
    assert 100 / 3.6 / (0.9 * G) <= t100 < 5.0
    # Energy: 0.5 m v^2 <= 4 P_max t.
    v_end = tr.vx[-1]
    assert 30.0 < v_end <= math.sqrt(2 * 4 * float(d.p_max) * m.duration / float(v.m))


def test_regen_braking_ends_at_rest_without_oscillation(sim, params):
    m, tr = sim("regen_braking")
    t_stop = 0.5 + 25.0 / 4.0
    brake = np.asarray(m.brake)
    assert np.all(brake[tr.time < t_stop] == 0.0) and np.allclose(brake[tr.time > t_stop + 0.3], 300.0)
    # Regenerative: negative motor torque decelerating at the reference's 4 m/s^2.
    ramp = _window(tr, 2.0, 6.5)
    assert np.all(tr.torque[ramp] < 0.0)
    assert np.mean(tr.ax[ramp]) == pytest.approx(-4.0, abs=0.3)
    last = tr.time >= m.duration - 1.0
    assert np.max(np.abs(tr.vx[last])) < 0.05
    assert np.max(np.abs(tr.wheel_speed[last])) * float(params.vehicle.radius) < 0.05
    assert np.std(tr.vx[last]) < 0.01
    assert np.min(tr.vx) > -0.1  # no roll-back


def test_split_mu_braking_yaws_to_high_mu_and_locks_low_mu(sim):
    m, tr = sim("split_mu_braking")
    np.testing.assert_array_equal(np.asarray(m.mu)[0], np.asarray([0.9, 0.2, 0.9, 0.2], np.float32))
    assert np.all(np.asarray(m.steer) == 0.0) and np.max(np.asarray(m.brake)) == pytest.approx(1500.0)
    locked = tr.slip_ratio < -0.95
    first = np.where(locked.any(axis=0), np.argmax(locked, axis=0), tr.time.size)
    assert max(first[1], first[3]) < tr.time.size  # both right (low-mu) wheels lock
    assert first[1] < first[0] and first[3] < first[2]  # before their high-mu neighbours
    braking = _window(tr, 0.7, 1.5)
    assert np.all(tr.yaw_rate[braking] > 0.0)  # towards the high-mu side (left)
    assert tr.psi[tr.time >= 1.5][0] > 0.1


def test_mu_step_lateral_acceleration_drops(sim, params):
    m, tr = sim("mu_step")
    mu = np.asarray(m.mu)
    assert np.all(mu[tr.time < 4.0] == np.float32(0.9)) and np.all(mu[tr.time >= 4.0] == np.float32(0.3))
    assert float(m.steer[0]) == pytest.approx(_linear_steer(params, 4.0, 20.0), rel=1e-5)
    before = np.mean(tr.ay[_window(tr, 3.0, 4.0)])
    assert before == pytest.approx(4.0, rel=0.15)
    after = tr.ay[_window(tr, 5.0, 8.0)]
    assert np.all(after <= 0.3 * G * 1.02)  # the wet road carries at most 0.3 g
    assert np.mean(after) < 0.8 * before
    assert np.all(np.abs(tr.vx - 20.0) < 0.5)


# ----------------------------------------------------------------------------
# Random manoeuvres
# ----------------------------------------------------------------------------


N_RANDOM = 64  # one compiled builder for every random test; the first 8 are simulated


@pytest.fixture(scope="module")
def batch():
    return mv.random_batch(jax.random.PRNGKey(0), N_RANDOM, duration=2.0)


def test_random_batch_shapes_and_validity(batch):
    evjax.validate_maneuver(batch, batched=True)
    n = N_RANDOM
    assert batch.dt == 1e-3
    assert batch.steer.shape == (n, 2000) and batch.torque.shape == (n, 2000, 4)
    assert batch.mu.shape == (n, 2000, 4) and batch.path.shape[0] == n and batch.v0.shape == (n,)


def test_random_batch_is_deterministic_and_varied(batch):
    again = mv.random_batch(jax.random.PRNGKey(0), N_RANDOM, duration=2.0)
    for a, b in zip(jax.tree_util.tree_leaves(batch), jax.tree_util.tree_leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = mv.random_batch(jax.random.PRNGKey(1), N_RANDOM, duration=2.0)
    assert not np.allclose(np.asarray(other.steer), np.asarray(batch.steer))
    for name in ("steer", "v_ref", "torque", "mu"):
        x = np.asarray(getattr(batch, name)).reshape(N_RANDOM, -1)
        dist = np.abs(x[:, None] - x[None]).max(axis=-1)
        assert np.all(dist[~np.eye(N_RANDOM, dtype=bool)] > 1e-3), name  # every pair differs
    assert np.std(np.asarray(batch.v0)) > 3.0


def test_random_batch_equals_jitted_single_builds(batch):
    keys = [jax.random.fold_in(jax.random.PRNGKey(0), i) for i in range(N_RANDOM)]
    jitted = jax.jit(mv.random_maneuver, static_argnames=("duration", "dt", "dtype"))
    for i in (0, 37):
        single = jitted(keys[i], duration=2.0)
        assert single.dt == batch.dt
        for a, b in zip(jax.tree_util.tree_leaves(single), jax.tree_util.tree_leaves(batch), strict=True):
            b = np.asarray(b)[i]
            np.testing.assert_allclose(np.asarray(a), b, rtol=1e-5, atol=1e-6 * max(1.0, np.abs(b).max()))


@pytest.mark.parametrize("dtype_name, mu_range", [("float32", None), ("float64", (0.35, 0.8))])
def test_random_draws_equal_jax_random_uniform(request, dtype_name, mu_range):
    """The random manoeuvres' numbers, drawn in three hashes per manoeuvre
    (maneuvers._draw_uniforms_threefry), against one ``jax.random.uniform``
    per part from the part's key (maneuvers._draw_uniforms_reference, the
    reference), over 200 keys, jitted and vmapped as the
    builders run them; mu_range traced or not. Parts in [0, 1) are equal
    bit for bit; the scaled ones to 1 ulp, as XLA may contract the scaling
    into a fused multiply-add in one program and not in the other."""
    dtype = _dtype(request, dtype_name)
    lo, hi = mv._check_mu_range(mu_range)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(3), i))(jnp.arange(200))

    results = {}
    for path in ("fast", "reference"):
        fn = jax.jit(jax.vmap(lambda k, b, path=path: _draw_with(path, k, b, dtype), in_axes=(0, None)))
        results[path] = fn(keys, None if mu_range is None else jnp.asarray(mu_range, dtype))
    fast, ref = results["fast"], results["reference"]
    assert fast.keys() == ref.keys() == {p[0] for p in mv._uniform_parts(6, lo, hi)}
    for name, _, shape, low, high in mv._uniform_parts(6, lo, hi):
        a, b = np.asarray(fast[name]), np.asarray(ref[name])
        assert a.dtype == b.dtype == dtype and a.shape == b.shape == (200, *shape), name
        if (low, high) == (0.0, 1.0):
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            np.testing.assert_array_max_ulp(a, b, maxulp=1)
        assert np.all((a >= np.asarray(low, dtype)) & (a <= np.asarray(high, dtype))), name


def _draw_with(path, key, bounds, dtype):
    parts = mv._uniform_parts(6, *mv._check_mu_range(bounds))
    if path == "fast":
        return mv._draw_uniforms_threefry(key, parts, dtype)
    return mv._draw_uniforms_reference(key, parts, dtype)


def test_random_signals_within_their_ranges(batch, params):
    duration = 2.0
    b = jax.tree_util.tree_map(np.asarray, batch)
    t = np.arange(b.steer.shape[-1]) * b.dt
    assert np.all((b.v0 >= 5.0) & (b.v0 <= 30.0))
    np.testing.assert_allclose(b.v_ref[:, 0], b.v0, rtol=1e-6)
    assert np.all((b.v_ref >= 3.0 - 1e-5) & (b.v_ref <= 35.0 + 1e-5))
    # Knots 6 m/s apart at most, every 2 s, raised-cosine joins: |dv/dt| <= pi/2 * 6/2.
    assert np.max(np.abs(np.diff(b.v_ref, axis=-1))) / b.dt <= np.pi / 2 * 3.0 * 1.01
    assert np.all(np.abs(b.torque) <= 200.0 + 1e-3) and np.max(np.abs(b.torque)) > 100.0
    assert np.all(np.abs(b.steer) <= 0.5 + 1e-6) and np.max(np.abs(b.steer)) > 0.1
    assert np.all(b.steer[:, 0] == 0.0) and np.all(b.torque[:, 0] == 0.0)  # start straight, unforced
    # Smooth: |d steer/dt| <= 0.5 (pi / 0.5 + 2 pi) + 4.7 / 3 rad/s (fade, sines, speed).
    assert np.max(np.abs(np.diff(b.steer, axis=-1))) / b.dt <= 0.5 * (np.pi / 0.5 + 2 * np.pi) + 4.72 / 3.0
    assert np.all(b.speed_control == 1.0) and np.all(b.path_follow == 0.0) and np.all(b.brake == 0.0)
    # Friction: per wheel one dry value then one lower wet value, the step in [0.2, 0.8] T.
    assert np.all((b.mu >= 0.2 - 1e-6) & (b.mu <= 1.1 + 1e-6))
    change = np.any(b.mu[:, 1:] != b.mu[:, :-1], axis=-1)  # (n, T-1)
    assert np.all(change.sum(axis=-1) <= 1)
    step = t[1:][np.argmax(change, axis=-1)]
    assert np.all((step >= 0.2 * duration - b.dt) & (step <= 0.8 * duration + b.dt))
    assert np.all(b.mu[:, -1] <= b.mu[:, 0] + 1e-7)
    assert np.std(b.mu[:, 0, 0]) > 0.15  # varied friction across manoeuvres
    assert np.any(np.ptp(b.mu[:, 0], axis=-1) > 0.1)  # some split friction
    # Some manoeuvres ask for more lateral acceleration than the road gives, some far less.
    p, cy = params.vehicle, float(params.tire.cy[0])
    wheelbase = float(p.lf + p.lr)
    k = float(p.m * (p.lr - p.lf)) / (2 * cy * wheelbase**2)
    ay_demand = np.abs(b.steer) * b.v_ref**2 / (wheelbase * (1 + k * b.v_ref**2))
    ratio = np.max(ay_demand / (np.min(b.mu, axis=-1) * G), axis=-1)
    assert np.sum(ratio > 1.0) >= 5 and np.sum(ratio < 0.5) >= 5


def test_random_batch_simulates_finite(batch, params):
    small = jax.tree_util.tree_map(lambda a: a[:8], batch)
    tr = evjax.simulate_batch(params, small)
    assert tr.vx.shape == (8, 2000) and tr.Fx.shape == (8, 2000, 4)
    for field, value in tr._asdict().items():
        assert np.all(np.isfinite(np.asarray(value))), field
    # The PI controller tracks the random reference roughly (within the road's limits).
    assert np.mean(np.abs(np.asarray(tr.vx) - np.asarray(small.v_ref))) < 2.0


def test_random_seeded_through_build():
    a, b = mv.build("random", duration=2.0), mv.build("random", duration=2.0)
    c = mv.build("random", duration=2.0, seed=1)
    np.testing.assert_array_equal(np.asarray(a.steer), np.asarray(b.steer))
    assert not np.allclose(np.asarray(a.v_ref), np.asarray(c.v_ref))
    with pytest.raises(ValueError, match="n"):
        mv.random_batch(jax.random.PRNGKey(0), 0)


def test_random_batch_members_do_not_depend_on_batch_size(batch):
    small = mv.random_batch(jax.random.PRNGKey(0), 3, duration=2.0)
    for a, b in zip(jax.tree_util.tree_leaves(small), jax.tree_util.tree_leaves(batch), strict=True):
        # Equal up to float32 rounding (the two batch sizes compile differently).
        np.testing.assert_allclose(np.asarray(a), np.asarray(b)[:3], rtol=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------
# The random signals' building blocks, against NumPy in float64
# ----------------------------------------------------------------------------


def _dtype(request, name):
    """``name``'s dtype, float64 enabled for the test where it is asked for
    (the ``x64`` fixture only enables it; it does not say which one)."""
    if name == "float64":
        request.getfixturevalue("x64")
    return jnp.dtype(name)


@pytest.mark.parametrize("dtype_name", ["float32", "float64"])
@pytest.mark.parametrize("n", [1, 127, 1000, 2500])
def test_sine_tables_equal_direct_sines(request, dtype_name, n):
    dtype = _dtype(request, dtype_name)
    x64 = dtype == jnp.float64
    rng = np.random.default_rng(n)
    freq, phase = rng.uniform(0.05, 1.0, (2, 4)), rng.uniform(0.0, 2 * np.pi, (2, 4))
    dt = 1e-3
    tables = mv._sine_tables(jnp.asarray(freq, dtype), jnp.asarray(phase, dtype), n, dt, dtype)
    got = np.asarray(mv._sines(tables, n))
    want = np.sin(2 * np.pi * freq * (np.arange(n) * dt)[:, None, None] + phase)
    assert got.shape == (n, 2, 4) and got.dtype == dtype
    # float32: the phases are rounded to float32 first (an ulp of 2 pi is 5e-7).
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 if x64 else 2e-6)


def test_knot_blend_like_the_formula():
    n_knots, n, dt = 6, 10000, 1e-3
    i, b = mv._knot_blend(n_knots, n, dt)
    # MODEL: knots every 2 s joined by raised cosines, i = floor(t / 2 s).
    t = np.arange(n) * dt
    np.testing.assert_array_equal(i, np.minimum(np.floor(t / 2.0).astype(int), n_knots - 2))
    np.testing.assert_allclose(b, 0.5 * (1.0 - np.cos(np.pi * (t / 2.0 - i))), atol=1e-12)
    assert b[0] == 0.0 and np.all(b[::2000] < 1e-9)  # on the knots
    # A ten-minute manoeuvre: two (n,) arrays, not a (knots, n) matrix.
    i, b = mv._knot_blend(301, 600000, 1e-3)
    assert i.shape == b.shape == (600000,) and i.max() == 299


# ----------------------------------------------------------------------------
# Random batches as their random numbers (RandomBatch), against float64 NumPy
# ----------------------------------------------------------------------------


def _numpy_random_signals(numbers, steps, dt):
    """random_maneuver's signals by its docstring's formulas, in float64
    NumPy, from the drawn numbers (batch-major): the sinusoids evaluated
    directly, no angle addition, no host tables."""
    d = {k: np.asarray(v, np.float64) for k, v in numbers.items()}
    t = np.arange(steps) * dt  # (T,)
    n_knots = d["knots"].shape[1]
    i = np.minimum(np.floor(t / 2.0).astype(int), n_knots - 2)
    blend = 0.5 * (1.0 - np.cos(np.pi * (t / 2.0 - i)))
    v_ref = d["knots"][:, i] + blend * (d["knots"][:, i + 1] - d["knots"][:, i])  # (B, T)
    fade = 0.5 * (1.0 - np.cos(np.pi * np.clip(t / 0.5, 0.0, 1.0)))
    phase = 2 * np.pi * d["steer_freq"][:, :, None] * t + d["steer_phase"][:, :, None]  # (B, 3, T)
    w = d["steer_weight"][:, :, None]
    shape = fade * np.sum(w * np.sin(phase), axis=1) / np.sum(w, axis=1)
    steer = shape * np.minimum(mv.linear_steer(d["ay_peak"][:, None], v_ref), 0.5)
    tq = np.sin(2 * np.pi * d["tq_freq"][..., None] * t + d["tq_phase"][..., None])  # (B, 2, 4, T)
    tw = d["tq_w"][:, :, None]
    torque = d["tq_amp"][:, :, None] * fade * (tw * tq[:, 0] + (1 - tw) * tq[:, 1])  # (B, 4, T)
    mu = np.where(t < d["t_step"][:, None, None], d["mu_dry"][:, :, None], d["mu_wet"][:, :, None])
    return dict(steer=steer, torque=np.swapaxes(torque, 1, 2), mu=np.swapaxes(mu, 1, 2), v_ref=v_ref, t=t)


@pytest.mark.parametrize("dtype_name, duration", [("float32", 10.0), ("float64", 2.0)])
def test_random_source_signals_equal_the_formulas_and_random_batch(request, dtype_name, duration):
    """A RandomBatch's signals, built in one chunk (materialize) and chunk by
    chunk as the rollout builds them, against the formulas in float64 and
    against random_batch (the same random numbers, other sine tables)."""
    dtype = _dtype(request, dtype_name)
    x64 = dtype == jnp.float64
    key, n, dt = jax.random.PRNGKey(11), 5, 1e-3
    src = mv.random_source(key, n, duration=duration, dtype=dtype, offset=3)
    steps = src.num_steps
    assert steps == round(duration / dt) and src.v0.shape == (n,) and src.v0.dtype == dtype
    ref = _numpy_random_signals(src.numbers, steps, dt)
    # float32: phases up to 2 pi f t = 63 rad are rounded to an ulp of 4e-6.
    tol = dict(steer=1e-12, torque=1e-9, v_ref=1e-12) if x64 else dict(steer=1e-5, torque=2e-3, v_ref=2e-5)
    away = np.abs(ref["t"][None, :] - np.asarray(src.numbers["t_step"], np.float64)[:, None]) > 2 * dt

    def check(got, k0=0):
        for f, atol in tol.items():
            want = ref[f][:, k0:k0 + got[f].shape[1]]
            np.testing.assert_allclose(np.asarray(got[f], np.float64), want, rtol=0, atol=atol, err_msg=f)
        span = slice(k0, k0 + got["mu"].shape[1])
        keep = away[:, span]  # the step's own sample may round either way
        np.testing.assert_array_equal(np.asarray(got["mu"])[keep], ref["mu"][:, span][keep])

    m = src.materialize()
    evjax.validate_maneuver(m, batched=True)
    assert m.steer.shape == (n, steps) and m.torque.shape == (n, steps, 4) and m.steer.dtype == dtype
    check(dict(steer=m.steer, torque=m.torque, mu=m.mu, v_ref=m.v_ref))
    assert np.all(np.asarray(m.brake) == 0) and np.all(np.asarray(m.speed_control) == 1)
    np.testing.assert_array_equal(np.asarray(m.v0), np.asarray(src.v0))
    # Chunks of 250 steps, batch-last, starting anywhere.
    numbers = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), src.numbers)
    tables = src.sine_tables(numbers, 250, dtype)
    chunk = jax.jit(lambda k0: src.chunk_signals(numbers, k0, 250, tables, dtype))
    for k0 in (0, 250, steps - 250):
        sig = chunk(k0)
        assert sig["steer"].shape == (250, n) and sig["torque"].shape == (250, 4, n)
        np.testing.assert_allclose(np.asarray(sig["time"]), ref["t"][k0:k0 + 250], rtol=1e-6)
        check({f: np.moveaxis(np.asarray(sig[f]), -1, 0) for f in ("steer", "torque", "mu", "v_ref")}, k0)
    # The same manoeuvres as random_batch: same key, same offset.
    batch = mv.random_batch(key, n, duration=duration, dtype=dtype, offset=3)
    for f, atol in tol.items():
        np.testing.assert_allclose(np.asarray(getattr(m, f)), np.asarray(getattr(batch, f)), rtol=0,
                                   atol=atol, err_msg=f)
    np.testing.assert_array_equal(np.asarray(m.v0), np.asarray(batch.v0))


def test_random_source_rejects_bad_settings():
    key = jax.random.PRNGKey(0)
    for kwargs, field in [(dict(n=0), "n"), (dict(n=2.5), "n"), (dict(offset=-1), "offset"),
                          (dict(duration=-1.0), "duration"), (dict(dt=0.0), "dt"),
                          (dict(mu_range=(0.5, 0.2)), "mu_range"), (dict(mu_range=(np.nan, 1)), "mu_range")]:
        args = dict(n=2, duration=0.1) | kwargs
        with pytest.raises(ValueError, match=field):
            mv.random_source(key, args.pop("n"), **args)


# ----------------------------------------------------------------------------
# Validation of large manoeuvres where they lie
# ----------------------------------------------------------------------------


def _first_steps(batch):
    """The first 4 members' first 20 steps."""
    return jax.tree_util.tree_map(lambda a: a[:4, :20] if a.ndim > 1 and a.shape[1] == 2000 else a[:4], batch)


@pytest.fixture
def device_checks(monkeypatch):
    """Every manoeuvre of JAX arrays checked on the device, the calls counted."""
    from evjax import maneuver as maneuver_module

    calls = []
    flags = maneuver_module._invalid_flags

    def counted(fields):
        calls.append(1)
        return flags(fields)

    monkeypatch.setattr(maneuver_module, "DEVICE_CHECK_SIZE", 0)
    monkeypatch.setattr(maneuver_module, "_invalid_flags", counted)
    return calls


@pytest.mark.parametrize(
    "field, index, value, message",
    [
        ("torque", (2, 7, 3), np.nan, r"maneuver.torque: NaN or inf at index \(2, 7, 3\)"),
        ("steer", (1, 0), np.inf, r"maneuver.steer: NaN or inf at index \(1, 0\)"),
        ("brake", (0, 5, 1), -1.0, r"maneuver.brake: must be >= 0, got .* at index \(0, 5, 1\)"),
        ("speed_control", (3, 9), 1.5,
         r"maneuver.speed_control: must be in \[0, 1\], got .* at index \(3, 9\)"),
        ("path_ds", (2,), 0.0, r"maneuver.path_ds: must be > 0"),
    ],
)
def test_device_checks_find_what_the_host_checks_find(batch, device_checks, field, index, value, message):
    small = _first_steps(batch)
    evjax.validate_maneuver(small, batched=True)  # valid: the device checks pass it
    assert len(device_checks) == 1
    bad = dataclasses.replace(small, **{field: getattr(small, field).at[index].set(value)})
    with pytest.raises(ValueError, match=message):
        evjax.validate_maneuver(bad, batched=True)
    assert len(device_checks) == 2


def test_device_checks_pass_huge_finite_values(batch, device_checks):
    # Their sum overflows to inf: the device check defers to the host, which
    # finds nothing wrong.
    small = _first_steps(batch)
    huge = dataclasses.replace(small, torque=jnp.full_like(small.torque, 3e38))
    evjax.validate_maneuver(huge, batched=True)
    assert len(device_checks) == 1
