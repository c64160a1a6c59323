"""Tests of :mod:`evjax.powertrain.drives`: the drives in the vehicle, 'dtc' (multi-rate) against 'lag'.

The reference for the 'lag' drive is its first-order response to a
constant request, T (1 - e^{-t / tau_m}). The reference for the 'dtc'
drive's vehicle-level behaviour is the 'lag' drive: both drives clamp the
request to the same envelope; the DTC holds the mean torque at the
request (within 0.2 %, tests/powertrain/test_dtc.py) and answers a step in
1 to 2 ms, the lag in tau_m = 2 ms; its torque ripple (tens of N m at kHz
rates) is filtered by the wheel and body inertias. So vx, vy and the yaw
rate must agree closely, and the ripple must show in the wheel speeds,
consistently with the step-mean torques the integrator was given.

Compilation dominates: the 10 s runs share two compiled rollouts (one per
drive) through module-scoped fixtures; the other tests use 20-100 steps.
The motor-rate window (evjax.simulator.motor_window) is tested in
tests/test_simulator.py, ``evjax simulate --drive dtc`` in
tests/cli/test_simulate.py.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax import SimConfig, default_params, make_maneuver, maneuvers, simulate
from evjax.powertrain.dtc import MotorTrajectory
from evjax.powertrain.envelope import clamp_torque

DTC, LAG = SimConfig(drive="dtc"), SimConfig(drive="lag")


# --------------------------------------------------------------------------
# The 'lag' drive


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_lag_drive_torque_is_the_first_order_response(x64, dt):
    """A constant request T (inside the envelope) from rest at 20 m/s: the
    'lag' drive's torque is T (1 - e^{-t / tau_m}) at every sample, also at
    dt = 10 ms = 5 tau_m, where classical RK4 on the lag multiplies the gap
    by R(-5) = 13.7 a step and goes NaN."""
    p = default_params()
    request = 200.0
    tr = simulate(p, make_maneuver(round(1.0 / dt), dt, torque=request, v0=20.0), SimConfig(drive="lag"))
    t = np.asarray(tr.time)
    want = request * (1.0 - np.exp(-t / float(p.drive.tau_m)))
    np.testing.assert_allclose(np.asarray(tr.torque), np.broadcast_to(want[:, None], (t.size, 4)),
                               rtol=1e-12, atol=1e-9)
    assert np.all(np.isfinite(np.asarray(tr.vx))) and float(tr.vx[-1]) > 20.0


# --------------------------------------------------------------------------
# The 'dtc' drive against 'lag'


@pytest.fixture(scope="module")
def runs():
    """The paper manoeuvre and a full acceleration (10 s each), with both drives."""
    p = default_params()
    out = {}
    for name in ("paper", "full_acceleration"):
        man = maneuvers.build(name)
        lag = evjax.simulate(p, man, LAG)
        dtc = evjax.simulate(p, man, DTC, motor_outputs=True)
        motor = dtc.motor
        out[name] = jax.tree_util.tree_map(np.asarray, (lag, dtc, motor))
    return p, out


# Tolerances. Paper manoeuvre (20 m/s under the PI speed controller, steer
# pulses of 3.7 m/s^2): a mean-torque difference delta per wheel changes
# the speed by at most 4 delta / (R m) per second before the PI controller
# takes it back; with delta = 0.2 % of the ~25 N m request that is 4e-4 m/s
# per second, and the lateral dynamics see only that speed difference. So
# vx within 0.01 m/s, vy within 1e-3 m/s and the yaw rate within 1e-3 rad/s
# (0.05 %, 0.5 % and 0.5 % of their ranges) leave a margin of more than 10
# on the measured 1e-4 m/s, 1e-5 m/s and 1e-5 rad/s. Full acceleration
# (wheels spinning at the start, then the 80 kW power limit): the speed
# is set by the mean drive torque and tire forces; 0.2 % of the torque
# gives at most 0.05 m/s over 10 s, the tolerance; measured 0.01 m/s.
# (From 6 s on the speed limiter fades the torque above 4000 rpm: the
# 'dtc' drive can hold the envelope up to about 5000 rpm.)
TOLERANCES = {
    "paper": dict(vx=0.01, vy=1e-3, yaw_rate=1e-3),
    "full_acceleration": dict(vx=0.05, vy=1e-6, yaw_rate=1e-6),
}


@pytest.mark.parametrize("name", ["paper", "full_acceleration"])
def test_dtc_agrees_with_lag(runs, name):
    _, out = runs
    lag, dtc, _ = out[name]
    for field, tol in TOLERANCES[name].items():
        diff = np.abs(getattr(dtc, field) - getattr(lag, field)).max()
        assert diff < tol, f"{name}: max |{field} dtc - lag| = {diff:.3g} >= {tol}"
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(dtc))
    # The manoeuvres did something: 20 m/s with |r| up to 0.18 rad/s; 0 to about 40 m/s.
    assert np.abs(lag.yaw_rate).max() > 0.1 if name == "paper" else lag.vx[-1] > 30.0


def test_torque_ripple_is_visible_in_the_wheel_speeds(runs):
    """Straight at 20 m/s (0.2-0.9 s of the paper manoeuvre): the wheel
    speeds' second differences are far larger with 'dtc' than with 'lag',
    and match what the step-mean torques imply, Jw d^2 omega = dt d(T)
    (the tire's reaction within a step is small: its rate times dt is 0.13)."""
    p, out = runs
    lag, dtc, motor = out["paper"]
    window = slice(200, 900)
    jw, gear = float(p.vehicle.jw), float(p.drive.gear)
    jitter = lambda w: np.std(np.diff(w[window], n=2, axis=0), axis=0)  # noqa: E731
    j_dtc, j_lag = jitter(dtc.wheel_speed), jitter(lag.wheel_speed)
    assert np.all(j_dtc > 10.0 * j_lag), (j_dtc, j_lag)
    implied = 1e-3 * np.std(np.diff(gear * motor.torque[window], axis=0)[:-1], axis=0) / jw
    np.testing.assert_allclose(j_dtc, implied, rtol=0.5)
    # The applied wheel torque is G times the motor's step mean.
    np.testing.assert_allclose(dtc.torque, gear * motor.torque, rtol=1e-6, atol=1e-6)


def test_motor_outputs_at_the_vehicle_rate(runs):
    p, out = runs
    _, dtc, motor = out["full_acceleration"]
    assert isinstance(motor, MotorTrajectory)
    for f in MotorTrajectory._fields:
        assert getattr(motor, f).shape == dtc.wheel_speed.shape, f
    gear = float(p.drive.gear)
    # The reference is the request clamped to the envelope of the other drives, at the motor.
    ref = np.asarray(clamp_torque(p.drive, 1155.0, jnp.asarray(dtc.wheel_speed))) / gear
    np.testing.assert_allclose(motor.torque_ref, ref, rtol=1e-5)
    np.testing.assert_allclose(motor.switching_frequency, motor.switchings / (3 * 1e-3), rtol=1e-6)
    late = slice(2000, None)  # after the launch transient
    assert abs(np.mean(motor.torque[late]) / np.mean(motor.torque_ref[late]) - 1.0) < 0.005
    assert np.all(motor.torque_min <= motor.torque + 1e-3) and np.all(motor.torque <= motor.torque_max + 1e-3)
    assert 1e3 < np.median(motor.switching_frequency[late]) < 2e4
    assert np.all(np.abs(motor.flux[late] - motor.flux_ref[late]) < 0.02)
    # Phase currents sum to zero; d/q currents and phase currents agree in amplitude.
    np.testing.assert_allclose(motor.i_a + motor.i_b + motor.i_c, 0.0, atol=1e-2)
    amp_dq = np.hypot(motor.i_d, motor.i_q)
    amp_abc = np.sqrt((motor.i_a**2 + motor.i_b**2 + motor.i_c**2) * 2.0 / 3.0)
    np.testing.assert_allclose(amp_abc, amp_dq, rtol=1e-4, atol=1e-2)
    assert np.all((motor.vector >= 0) & (motor.vector <= 7))
    # Power: at 80 kW per wheel of envelope the DC bus gives the mechanical
    # power plus the copper losses (the inverter is lossless).
    omega_m = gear * dtc.wheel_speed[late]
    mech = motor.torque[late] * omega_m
    np.testing.assert_allclose(
        np.mean(motor.dc_power[late]), np.mean(mech + motor.copper_loss[late]), rtol=0.01
    )
    # On the power limit (wheel speeds from P_max / (G Tm_max) = 69 rad/s
    # to the top motor speed's 140 rad/s) each motor delivers about 80 kW.
    w = dtc.wheel_speed[late]
    on_power_limit = (w > 80.0) & (w < 135.0)
    assert on_power_limit.sum() > 4000
    assert 70e3 < np.mean(mech[on_power_limit]) < 80.5e3
    # Past the top motor speed the speed limiter has taken the torque down.
    assert np.max(dtc.wheel_speed) > float(p.drive.n_max / p.drive.gear)
    assert np.max(dtc.wheel_speed) < 1.1 * float(p.drive.n_max / p.drive.gear) + 0.5


# --------------------------------------------------------------------------
# Batch, gradient, errors


def test_batch_equals_loop(x64):
    """In float64: in float32 the batched and the single run round differently
    and a hysteresis comparator may flip one sample earlier, which moves the
    wheel speed by about dt dT / Jw = 1e-3 rad/s (seen at a standing start)."""
    p = default_params()
    ms = [maneuvers.random_maneuver(jax.random.PRNGKey(i), duration=0.03) for i in range(2)]
    ms = [dataclasses.replace(m, v0=jnp.asarray(v, m.v0.dtype)) for m, v in zip(ms, (0.0, 15.0), strict=True)]
    traj = evjax.simulate_batch(p, maneuvers.stack(ms), DTC, motor_outputs=True)
    motor = traj.motor
    for i, m in enumerate(ms):
        t1 = evjax.simulate(p, m, DTC, motor_outputs=True)
        m1 = t1.motor
        for f in ("vx", "wheel_speed", "torque"):
            np.testing.assert_allclose(getattr(traj, f)[i], getattr(t1, f), rtol=1e-4, atol=1e-4, err_msg=f)
        for f in ("torque", "flux", "i_q"):
            np.testing.assert_allclose(getattr(motor, f)[i], getattr(m1, f), rtol=1e-4, atol=2e-2, err_msg=f)


def test_gradient_through_dtc_rollout_is_finite():
    """Not a meaningful sensitivity (AD does not see switching instants move;
    fit with 'ideal' or 'lag'), but finite."""
    p = default_params()

    def loss(mass, torque):
        q = p._replace(vehicle=p.vehicle._replace(m=mass))
        man = make_maneuver(20, 1e-3, torque=torque, v0=10.0)
        tr = evjax.simulate(q, man, DTC)
        return jnp.sum(tr.vx) + jnp.sum(tr.wheel_speed)

    g = jax.grad(loss, argnums=(0, 1))(p.vehicle.m, jnp.asarray(200.0))
    assert all(np.isfinite(np.asarray(x)).all() for x in g)
    # The mass enters the body dynamics smoothly: a real, negative sensitivity
    # (a heavier car, less speed gained under the same torque).
    assert float(g[0]) < 0
    # The torque request reaches the motor only through the comparators'
    # decisions, which AD differentiates as constants: its gradient is
    # exactly zero although more torque means more speed. This is why the
    # 'dtc' gradients are not meaningful.
    assert float(g[1]) == 0.0


def test_config_and_parameter_errors():
    p = default_params()
    with pytest.raises(ValueError, match="config.dtc_ts"):
        evjax.simulate(p, make_maneuver(5, 1.01e-3), DTC)
    with pytest.raises(ValueError, match="config.dtc_ts"):
        SimConfig(drive="dtc", dtc_ts=-1.0)
    with pytest.raises(ValueError, match="params.motor"):
        evjax.simulate(p._replace(motor=None), make_maneuver(5, 1e-3), DTC)
    with pytest.raises(ValueError, match="motor_outputs"):
        evjax.simulate(p, make_maneuver(5, 1e-3), LAG, motor_outputs=True)
    # The other drives run without motor parameters and ignore them.
    a = evjax.simulate(p._replace(motor=None), make_maneuver(5, 1e-3, torque=100.0), LAG)
    b = evjax.simulate(p, make_maneuver(5, 1e-3, torque=100.0), LAG)
    np.testing.assert_array_equal(a.vx, b.vx)
    assert hash(SimConfig(drive="dtc", dtc_ts=12.5e-6)) != hash(DTC)
