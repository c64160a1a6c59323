"""Tests of :mod:`evjax.maneuvers.library`: each manoeuvre against its specification and physics.

Expectations come from the standards' definitions (signal shapes, timing,
amplitudes), the linear bicycle model, and physical bounds (friction,
power, energy), never from earlier outputs of the code. Rollouts are
compiled once per manoeuvre shape, so the simulated trajectories are
cached at module scope and shared by the tests.
"""

import math

import jax
import numpy as np
import pytest

import evjax
from evjax import maneuvers as mv
from tests.maneuvers._cases import NAMES

G = 9.81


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


@pytest.mark.parametrize("name", NAMES)
def test_builds_validates_and_simulates_finite(name, sim, params):
    m, tr = sim(name)
    evjax.validate_maneuver(m, batched=False)
    assert m.dt == 1e-3
    assert np.allclose(np.asarray(m.time()), np.arange(m.num_steps) * 1e-3)
    for field, value in tr._asdict().items():
        if value is None:  # an optional output not asked for (motor, summary)
            continue
        assert np.all(np.isfinite(value)), f"{name}: {field} has NaN/inf"
    # Friction bound: |a| m <= sum_i mu_i Fz_i + resistance (MODEL.md sections 3, 5).
    v = params.vehicle
    res = 0.5 * float(v.rho * v.area * v.cd) * tr.vx**2 / float(v.m) + float(v.crr) * G
    grip = np.sum(tr.mu * tr.Fz, axis=-1) / float(v.m)
    a = np.hypot(tr.ax, tr.ay)
    assert np.all(a <= 1.01 * grip + res + 1e-3), f"{name}: max excess {np.max(a - grip - res):.3f} m/s^2"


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
