"""Tests of :mod:`evjax.estimation.observer`: the paper's estimator on an honest truth.

The truth is simulated with the Magic Formula tire and measured with the
default sensor errors (noise, bias, quantisation, 100 Hz); the observer
uses the paper's Dugoff model, so no test is a model estimating itself.
References: the linearised error dynamics of the lateral observer
(its rate from ``jax.jvp`` of the model and from the linear tire formula),
the dead-reckoning error bound b t of an accelerometer bias b, trivial
estimators that each RMSE bound must beat, and central finite differences
in float64 for the gradients with respect to the gains.

All manoeuvres are 10 s, simulated once per process
(``_estimation_cases.suite``) and estimated in one vmapped observer.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax import default_params
from evjax.estimation.observer import (
    ObserverConfig,
    _estimate_jit,
    default_gains,
    estimate,
    estimation_errors,
    tire_model,
)
from evjax.estimation.sensors import DEFAULT_ERRORS
from tests._estimation_cases import GRID, case, suite, suite_measurements


@pytest.fixture(scope="module")
def params():
    return default_params("dugoff")


@pytest.fixture(scope="module")
def runs(params):
    """Truth, measurements and observer estimates of every case, at 1x and 10x the default noise."""
    names, truth = suite()
    gains = default_gains()
    run = jax.jit(jax.vmap(lambda m: estimate(params, gains, m)))
    out = {"names": names, "truth": truth}
    for scale in (1.0, 10.0):
        meas = suite_measurements(scale)
        out[scale] = (meas, run(meas))
    return out


def _get(runs, name, scale=1.0):
    names = runs["names"]
    meas, est = runs[scale]
    return case(runs["truth"], names, name), case(meas, names, name), case(est, names, name)


# --------------------------------------------------------------------------
# Convergence from a wrong start


@pytest.mark.parametrize("factor", [0.8, 1.2])
def test_vx_converges_within_2s_from_20_percent_error(runs, params, factor):
    """Paper manoeuvre, vx_hat(0) = 0.8 or 1.2 times the true 20 m/s.

    Converged means |vx_hat - vx| < 0.05 m/s (0.25 %, seven times the
    observer's steady RMSE of 7 mm/s) at every sample from t = 2 s to the
    end (10 s). Measured: below 0.05 m/s from 0.6 s on. The residual gate's
    relative width (25 % of the speed) is what lets the wheels in: with
    v_gate_rel = 0.05 the error is still above 1 m/s at 2 s (checked
    below; measured 3.9 m/s), as the wheels look like spinning ones.
    """
    truth, meas, _ = _get(runs, "paper")
    vx0 = factor * float(truth.vx[0])
    est = estimate(params, default_gains(), meas, vx0=vx0)
    err = np.abs(np.asarray(est.vx) - np.asarray(truth.vx))
    t = np.asarray(est.time)
    assert err[0] == pytest.approx(4.0, rel=1e-3)
    assert np.max(err[t >= 2.0]) < 0.05, f"max error after 2 s: {np.max(err[t >= 2.0]):.3g} m/s"
    assert np.max(err[(t >= 0.05) & (t < 0.15)]) > 0.5  # it really started 4 m/s off
    narrow = estimate(params, default_gains()._replace(v_gate_rel=jnp.asarray(0.05)), meas, vx0=vx0)
    assert np.abs(np.asarray(narrow.vx) - np.asarray(truth.vx))[t.searchsorted(2.0)] > 1.0


def test_lateral_error_follows_linearised_dynamics(runs, params):
    """Straight at 20 m/s from vy_hat(0) = 0.5 m/s (true vy = 0).

    With e = vy - vy_hat and an exact model, de/dt = -k_vy |d ay_hat/d vy| e
    (MODEL.md section 8). The rate's reference: |d ay_hat/d vy| by
    ``jax.jvp`` of the observer's tire model at the operating point, and by
    the linear tire, sum(Cy) / (m vx) = 6.65 1/s; with the default
    k_vy = 0.2 the error should decay at 1.33 1/s (implicit Euler at
    10 ms: ln(1 + 0.0133) / 0.01 = 1.32 1/s). The measured rate is the
    log-linear fit of |e| while it falls from 0.5 to 0.05 m/s, within 10 %.
    With the sign as printed in the paper (K_vy > 0 in K_vy (ay - ay_hat),
    here k_vy = -0.2) the error grows instead.
    """
    truth, meas, _ = _get(runs, "straight20")
    v = params.vehicle
    vx = float(truth.vx[0])
    fz = evjax.loads.wheel_loads(v, jnp.asarray(0.0), jnp.asarray(0.0))
    omega = jnp.full((4,), vx / float(v.radius))
    ay_of = lambda vy: tire_model(params, 0.9, vx, vy, 0.0, 0.0, omega, fz).fy_body / v.m  # noqa: E731
    _, slope = jax.jvp(ay_of, (jnp.asarray(0.0),), (jnp.asarray(1.0),))
    linear = -float(jnp.sum(params.tire.cy) * 2) / (float(v.m) * vx)
    assert float(slope) == pytest.approx(linear, rel=1e-3)
    k_vy = float(default_gains().k_vy)
    rate_pred = np.log1p(GRID * k_vy * abs(linear)) / GRID

    est = estimate(params, default_gains(), meas, vy0=0.5)
    e = np.abs(np.asarray(est.vy) - np.asarray(truth.vy))
    t = np.asarray(est.time)
    sel = (e > 0.05) & (t < 3.0)
    rate = -np.polyfit(t[sel], np.log(e[sel]), 1)[0]
    assert rate == pytest.approx(rate_pred, rel=0.1)
    assert np.max(e[t > 4.0]) < 0.02  # and it settles at the noise level

    wrong = estimate(params, default_gains()._replace(k_vy=jnp.asarray(-k_vy)), meas, vy0=0.5)
    e_wrong = np.abs(np.asarray(wrong.vy) - np.asarray(truth.vy))
    assert e_wrong[t.searchsorted(1.5)] > 2.0 * e_wrong[0]


# --------------------------------------------------------------------------
# RMSE bounds

# (case, signal, bound). Measured observer RMSE over sensor seeds 0-3 in
# brackets; the leading error terms (default sensors, k_vx = 2, k_vy = 0.2,
# 20 m/s):
#  vx: the accelerometer bias b = 0.05 m/s^2 against the loop gain
#      sum K = 8 1/s leaves b / 8 = 6 mm/s; wheel-speed noise 2 mm/s;
#      the linear slip correction's error on the Magic Formula tire where
#      the wheels transmit more (regen braking at 0.4 g, the ramp of
#      constant_radius, random's torque vectoring).
#  vy: the biases through the lateral loop, (1 - k_vy) (b_ay - vx b_r) /
#      (k_vy |d ay_hat / d vy|) = 0.8 (0.05 - 0.035) / 1.33 = 9 mm/s on the
#      paper manoeuvre, plus Dugoff against the Magic Formula in a turn
#      (the step steer's steady 4 m/s^2, the lane change's 7.7 m/s^2
#      peak, the circle's approach to 0.9 g).
#  slip_angle: about the vy error over vx.  Fy: Cy times that, 52 N per
#      mrad.  slip_ratio: wheel-speed noise R sigma_w / vx = 0.74e-3 plus
#      the vx error over vx.  Fx_wheel: the torque noise sigma_T / R =
#      5 / 0.294 = 17 N, white, with the filtered Jw domega/dt noise.
#  Fz: the measured accelerations' noise and bias through the load
#      transfer, m h / L and m h / b per m/s^2 (310 N, 520 N).
# Each bound is about twice the measured worst seed. Every bound is also
# anchored on the best trivial estimator (``_trivial_rmse``): the observer's
# RMSE must be below TRIVIAL_RATIO times its RMSE, so that passing means
# estimating. The worst measured ratio is 0.30 (double_lane_change vx);
# the paper manoeuvre's slip ratio (observer 0.85e-3, a constant per wheel
# 0.48e-3) and its Fx_wheel (17.4 N, 17.3 N) are below the sensor noise
# and so are judged on manoeuvres that load the wheels instead.
# Some bounds guard a term of the observer (docs/estimation.md, "What the
# tests guard"): the r vy term of the vx observer (without it split-mu
# braking's vx error goes from 0.94 to 24.9 m/s, sine with dwell's vy
# from 0.35 to 1.23 m/s), the load transfer in the observer's Fz (without
# it Fz is the static load, the trivial constant, and the lane change's Fy
# error goes from 88 to 282 N), the drive torque in the wheels' spin
# equation (without it Fx_wheel of regen braking goes from 48 to 1249 N).
TRIVIAL_RATIO = 0.5
BOUNDS = [
    ("paper", "vx", 0.015),  # [0.0070, 0.0078]
    ("paper", "vy", 0.02),  # [0.0064, 0.0105]
    ("paper", "slip_angle", 1e-3),  # [0.36e-3, 0.55e-3]
    ("paper", "Fy", 40.0),  # [19, 24] N
    ("paper", "Fz", 45.0),  # [20.8, 22.2] N
    ("step_steer", "vx", 0.02),  # [0.0087, 0.0096]
    ("step_steer", "vy", 0.04),  # [0.019, 0.023]
    ("step_steer", "slip_angle", 2e-3),  # [0.86e-3, 1.04e-3]
    ("sine_with_dwell", "vy", 0.7),  # [0.350, 0.375]; without r vy: 1.23
    ("double_lane_change", "vx", 0.03),  # [0.016, 0.017]
    ("double_lane_change", "vy", 0.04),  # [0.017, 0.019]
    ("double_lane_change", "slip_angle", 2.5e-3),  # [1.0e-3, 1.1e-3]
    ("double_lane_change", "Fy", 170.0),  # [88.6, 91.3] N; without load transfer: 282 N
    ("double_lane_change", "Fz", 50.0),  # [23.8, 25.6] N
    ("constant_radius", "vx", 0.12),  # [0.062, 0.064]
    ("constant_radius", "vy", 0.08),  # [0.038, 0.042]
    ("constant_radius", "slip_ratio", 7.5e-3),  # [3.74e-3, 3.85e-3]
    ("constant_radius", "Fy", 200.0),  # [103, 107] N; without load transfer: 521 N
    ("full_acceleration", "slip_ratio", 0.01),  # [4.4e-3, 5.2e-3]
    ("full_acceleration", "Fx", 330.0),  # [167, 172] N; without the torque in Fx_wheel: 1178 N
    ("full_acceleration", "Fx_wheel", 165.0),  # [82.6, 82.9] N
    ("regen_braking", "vx", 0.1),  # [0.043, 0.050]
    ("regen_braking", "Fx_wheel", 75.0),  # [48.0, 48.4] N
    ("split_mu_braking", "vx", 2.0),  # [0.934, 0.949]; without r vy: 24.9
    ("random", "vx", 0.05),  # [0.023, 0.025]
    ("random", "vy", 0.03),  # [0.011, 0.014]
    ("random", "slip_ratio", 3.5e-3),  # [1.62e-3, 1.69e-3]
    ("random", "Fx_wheel", 80.0),  # [39.3, 39.8] N
]

#: Signals compared only above 1 m/s (as estimation_errors' default min_speed).
_ABOVE_1MS = ("slip_ratio", "slip_angle", "Fx", "Fy")


def _trivial_rmse(truth, meas, signal, radius):
    """RMSE of the best estimator that does not estimate, on the samples
    :func:`estimation_errors` compares: for vx the better of the mean wheel
    speed R omega and the truth's own mean; for vy and the per-wheel signals
    the truth's mean (per wheel), the best constant."""
    speed = np.hypot(np.asarray(truth.vx, np.float64), np.asarray(truth.vy, np.float64))
    value = np.asarray(truth.Fx if signal == "Fx_wheel" else getattr(truth, signal), np.float64)
    if signal in _ABOVE_1MS:
        value = value[speed >= 1.0]
    best = np.sqrt(np.mean((value - value.mean(axis=0)) ** 2))
    if signal == "vx":
        wheels = radius * np.mean(np.asarray(meas.wheel_speed, np.float64), axis=1)
        best = min(best, np.sqrt(np.mean((wheels - value) ** 2)))
    return float(best)


def test_random_case_stays_within_the_tire_range_it_was_measured_in(runs):
    """The "random" case (seed 0) is a manoeuvre that does not spin out:
    its bounds above were measured on it (sideslip below 1 degree, vx above
    10 m/s). About a third of random manoeuvres do spin out (8 of seeds 0
    to 23 over 10 s on the Magic Formula tire), so a change to
    the generator can turn seed 0 into one; this check then names that as
    the cause, rather than the observer's RMSE bounds failing."""
    truth, _, _ = _get(runs, "random")
    vx, vy = np.asarray(truth.vx), np.asarray(truth.vy)
    beta = np.degrees(np.abs(np.arctan2(vy, np.abs(vx))))
    assert beta.max() < 5.0 and vx.min() > 5.0, (
        f"random seed 0 now slides (max sideslip {beta.max():.1f} deg, min vx {vx.min():.1f} m/s): "
        "pick a seed that does not and re-measure its bounds")


@pytest.mark.parametrize("name, signal, bound", BOUNDS, ids=[f"{b[0]}-{b[1]}" for b in BOUNDS])
def test_rmse_bounds(runs, params, name, signal, bound):
    truth, meas, est = _get(runs, name)
    err = estimation_errors(truth, est)[signal]["rmse"]
    assert err < bound, f"{name} {signal}: RMSE {err:.4g} >= bound {bound:g}"
    trivial = _trivial_rmse(truth, meas, signal, float(params.vehicle.radius))
    assert err < TRIVIAL_RATIO * trivial, (
        f"{name} {signal}: RMSE {err:.4g} not below {TRIVIAL_RATIO} x the trivial estimator's {trivial:.4g}")


def test_tire_model_against_model_md(params):
    """The observer's slips, forces and body-frame resultant (paper eqs. 21-24)
    at one hard-cornering state, against MODEL.md sections 3-5 written out
    per wheel in numpy (float64): contact velocities, slip ratio and angle,
    the loads of eq. 13, the Dugoff forces, each wheel's forces turned by
    its steer angle and summed, and their yaw moment.

    State: 15 m/s, vy 0.8 m/s, r 0.4 rad/s, 0.3 rad of steer (cos 0.955,
    so the steer projection of the front lateral forces is 4.5 % of them,
    about 300 N here), slips from -6 % to +4 %, ax -2 and ay 5 m/s^2. The
    tolerance, 1e-4 relative (float32), is far below any dropped term.
    """
    v = params.vehicle
    lf, lr, bf, br = (float(getattr(v, k)) for k in ("lf", "lr", "bf", "br"))
    m, g, h, radius, eps_v = (float(getattr(v, k)) for k in ("m", "g", "h", "radius", "eps_v"))
    vx, vy, r, delta, mu, ax, ay = 15.0, 0.8, 0.4, 0.3, 0.9, -2.0, 5.0
    x = np.array([lf, lf, -lr, -lr])
    y = np.array([bf / 2, -bf / 2, br / 2, -br / 2])
    d = np.array([delta, delta, 0.0, 0.0])
    vxi, vyi = vx - y * r, vy + x * r
    u = vxi * np.cos(d) + vyi * np.sin(d)
    omega = u * np.array([1.04, 0.97, 1.02, 0.94]) / radius
    lam = (radius * omega - u) / np.maximum(np.maximum(np.abs(radius * omega), np.abs(u)), eps_v)
    tan_alpha = np.tan(d - np.arctan2(vyi, vxi))
    length = lf + lr
    fz_f, fz_r = m * (lr * g - h * ax) / length, m * (lf * g + h * ax) / length
    fz = np.array([fz_f * (0.5 - h * ay / (bf * g)), fz_f * (0.5 + h * ay / (bf * g)),
                   fz_r * (0.5 - h * ay / (br * g)), fz_r * (0.5 + h * ay / (br * g))])
    cx = np.repeat(np.asarray(params.tire.cx, np.float64), 2)
    cy = np.repeat(np.asarray(params.tire.cy, np.float64), 2)
    sx, sy = cx * lam, cy * tan_alpha
    sigma = mu * fz * (1 + lam) / (2 * np.hypot(sx, sy))
    f = np.where(sigma < 1, sigma * (2 - sigma), 1.0)
    fx, fy = sx * f / (1 + lam), sy * f / (1 + lam)
    fxb, fyb = fx * np.cos(d) - fy * np.sin(d), fx * np.sin(d) + fy * np.cos(d)
    mz = np.sum(x * fyb - y * fxb)

    fz_model = evjax.loads.wheel_loads(v, jnp.asarray(ax), jnp.asarray(ay))
    np.testing.assert_allclose(fz_model, fz, rtol=1e-5, err_msg="Fz (eq. 13)")
    out = tire_model(params, mu, vx, vy, r, delta,
                     jnp.asarray(omega, jnp.float32), jnp.asarray(fz, jnp.float32))
    np.testing.assert_allclose(out.slip, lam, rtol=1e-4, atol=1e-6, err_msg="slip ratio (eq. 21)")
    np.testing.assert_allclose(out.tan_alpha, tan_alpha, rtol=1e-4, atol=1e-6, err_msg="slip angle (eq. 22)")
    np.testing.assert_allclose(out.fx, fx, rtol=1e-4, atol=0.5, err_msg="Fx (eq. 23)")
    np.testing.assert_allclose(out.fy, fy, rtol=1e-4, atol=0.5, err_msg="Fy (eq. 24)")
    assert float(out.fy_body) == pytest.approx(np.sum(fyb), rel=1e-4)
    assert float(out.fx_body) == pytest.approx(np.sum(fxb), rel=1e-4, abs=1.0)
    assert float(out.yaw_moment) == pytest.approx(mz, rel=1e-4, abs=1.0)


# --------------------------------------------------------------------------
# Spinning wheels


def test_spinning_wheels_drop_out_and_vx_is_dead_reckoned(runs, params):
    """Full acceleration on mu = 0.3: all four wheels spin (up to the speed
    limiter's 1.1 n_max / G = 154 rad/s, 45 m/s at the rim).

    Every gain falls near zero once the wheels spin up (below 1 % of k_vx
    after 50 ms), so vx_hat integrates the measured ax. Its error is then
    the integrated accelerometer bias and noise: |e(t)| <= 1.5 b t + 0.05
    m/s with b = 0.05 m/s^2, the default bias (the measured error follows
    b t within 20 %). A mean of the wheel speeds would be tens of m/s off.
    """
    truth, meas, est = _get(runs, "spin_mu03")
    t = np.asarray(est.time)
    gain = np.asarray(est.gain)
    k_vx = float(default_gains().k_vx)
    assert np.max(gain[t >= 0.05]) < 0.01 * k_vx
    radius = float(params.vehicle.radius)
    late = t > 1.0
    assert np.min(radius * np.asarray(truth.wheel_speed)[late] - np.asarray(truth.vx)[late, None]) > 15.0
    err = np.asarray(est.vx) - np.asarray(truth.vx)
    b = DEFAULT_ERRORS["ax"][1]
    assert np.all(np.abs(err) <= 1.5 * b * t + 0.05)
    assert err[-1] == pytest.approx(b * t[-1], rel=0.2)


def test_one_spinning_wheel_loses_its_gain_only(runs, params):
    """400 N m on every wheel from 10 m/s, the front-left on mu = 0.3.

    The front-left spins (up to the speed limiter's 45 m/s at the rim) and
    its gain stays near zero while it spins (below 1 % of k_vx after 0.2 s); the three gripping wheels keep a
    fifth of k_vx or more (their 1360 N of drive force and the 3.3 m/s^2
    of acceleration halve the trust twice), so vx is tracked by them:
    RMSE below 0.05 m/s while it spins, against 2 m/s for the mean wheel speed.
    """
    truth, meas, est = _get(runs, "one_wheel_ice")
    t = np.asarray(est.time)
    radius = float(params.vehicle.radius)
    # While the front-left spins more than 12 m/s (40 %) faster than the car.
    # Once the speed limiter holds it at 43 m/s at the rim, the car catches
    # up and the residual gate (0.5 m/s + 25 % of vx) lets it back in by
    # degrees (2 % of k_vx at 9 m/s of excess), as a wheel that grips again.
    excess = radius * np.asarray(truth.wheel_speed)[:, 0] - np.asarray(truth.vx)
    spinning = (t >= 0.2) & (excess > 12.0)
    assert spinning.sum() > 500
    gain = np.asarray(est.gain)[spinning]
    k_vx = float(default_gains().k_vx)
    assert np.max(gain[:, 0]) < 0.01 * k_vx
    assert np.min(np.mean(np.asarray(est.gain)[t >= 0.2, 1:], axis=1)) > 0.2 * k_vx
    assert np.max(excess) > 20.0
    # vx RMSE while it spins below 0.05 m/s (measured 0.043); over the whole
    # run, with the re-trust phase, below 0.25 m/s (measured 0.11; the error
    # reaches 0.22 m/s, 0.6 % of the speed, at 9 s).
    e = np.asarray(est.vx) - np.asarray(truth.vx)
    assert np.sqrt(np.mean(e[spinning] ** 2)) < 0.05
    assert estimation_errors(truth, est)["vx"]["rmse"] < 0.25
    naive = np.mean(float(params.vehicle.radius) * np.asarray(meas.wheel_speed), axis=1)
    assert np.sqrt(np.mean((naive - np.asarray(truth.vx)) ** 2)) > 1.0


# --------------------------------------------------------------------------
# Robustness: every manoeuvre, 10x noise, standstill


@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_finite_for_every_manoeuvre_and_noise(runs, scale):
    """Every case (all registered manoeuvres, the spins, standstill), noise 1x and 10x."""
    meas, est = runs[scale]
    for field, value in est._asdict().items():
        if value is None:
            continue
        bad = ~np.isfinite(np.asarray(value))
        if bad.any():
            i = np.argwhere(bad)[0]
            pytest.fail(f"{runs['names'][i[0]]}: Estimates.{field} not finite at {tuple(i[1:])}")
    # Still useful at 10x noise on the paper manoeuvre: vx within 5 cm/s RMS.
    truth, _, e = _get(runs, "paper", scale)
    assert estimation_errors(truth, e)["vx"]["rmse"] < (0.015 if scale == 1.0 else 0.05)


def test_standstill(runs):
    """Parked car: the estimates stay at rest, and so does the model's lateral force.

    The speeds stay within 2 cm/s of 0 (the accelerometer bias, 0.05 m/s^2,
    against the wheel gains: b / (4 k_vx) = 6 mm/s). The model's lateral
    acceleration has a mean below 0.01 m/s^2 (its RMS, 0.09 m/s^2, is the
    gyro noise seen through slip angles over the 0.5 m/s floor). Without
    the low-speed blend of the lateral gain (v_lat -> 0) the balance
    f_vy = 0 of the lateral observer holds its mean at (1 - 1 / k_vy) times
    the measured mean ay, -4 x 0.05 m/s^2 of bias: checked within 20 %.
    Per-wheel slip angles at rest are ratios of sensor noise over the
    0.5 m/s floor and are not judged.
    """
    truth, meas, est = _get(runs, "standstill")
    assert np.max(np.abs(np.asarray(est.vx))) < 0.02
    assert np.max(np.abs(np.asarray(est.vy))) < 0.02
    assert abs(float(np.mean(est.ay_model))) < 0.01
    assert np.sqrt(np.mean(np.asarray(est.ay_model) ** 2)) < 0.15
    no_blend = estimate(
        default_params(), default_gains()._replace(v_lat=jnp.asarray(1e-3, jnp.float32)), meas
    )
    k_vy = float(default_gains().k_vy)
    predicted = (1.0 - 1.0 / k_vy) * float(np.mean(meas.ay))
    assert float(np.mean(no_blend.ay_model)) == pytest.approx(predicted, rel=0.2)


def test_gradients_finite_at_standstill(runs, params, x64):
    """d loss / d gains at standstill, float64: every component finite."""
    _, meas, _ = _get(runs, "standstill")
    meas = jax.tree_util.tree_map(lambda a: jnp.asarray(a[:200], jnp.float64), meas)
    p = default_params("dugoff")
    g = default_gains()

    def loss(g):
        e = estimate(p, g, meas)
        return jnp.mean(e.vx**2 + e.vy**2) + 1e-6 * jnp.mean(e.Fx**2 + e.Fy**2)

    grads = jax.grad(loss)(g)
    for name, value in grads._asdict().items():
        assert np.all(np.isfinite(np.asarray(value))), name


# --------------------------------------------------------------------------
# Gradients with respect to the gains against finite differences


def test_gradients_match_finite_differences(runs, x64):
    """d loss / d gains by reverse mode against central differences, float64.

    Loss: mean squared vx and 10 x vy error over the first 3 s of the paper
    manoeuvre, started 2 m/s and 0.2 m/s off, with a 10 Hz GNSS speed so
    that k_gnss acts. Step h = 1e-5 |g| (1e-3 |g| for the gates, whose
    effect is small): the difference's truncation error is O(h^2), its
    round-off 1e-16 / h relative. Measured relative errors: 1e-10 to 4e-7;
    the bound 1e-5 is far below a wrong derivative (a sign or a factor).
    """
    names, truth = suite()
    tr = case(truth, names, "paper")
    n = int(round(3.0 / GRID))
    tr = jax.tree_util.tree_map(lambda a: jnp.asarray(a[:n], jnp.float64), tr)
    from evjax.estimation.sensors import SensorConfig, default_sensor_params, measure

    meas = measure(
        jax.random.PRNGKey(0), tr, default_sensor_params(dtype=jnp.float64), config=SensorConfig(gnss=True)
    )
    p = default_params("dugoff")
    g0 = default_gains()
    assert g0.k_vx.dtype == jnp.float64

    def loss(g):
        e = estimate(p, g, meas, vx0=tr.vx[0] - 2.0, vy0=0.2)
        return jnp.mean((e.vx - tr.vx) ** 2) + 10.0 * jnp.mean((e.vy - tr.vy) ** 2)

    value, grads = jax.value_and_grad(loss)(g0)
    assert np.isfinite(float(value))
    loss_jit = jax.jit(loss)
    for name in g0._fields:
        x = getattr(g0, name)
        h = 1e-5 * abs(float(x))
        fd = (
            float(loss_jit(g0._replace(**{name: x + h}))) - float(loss_jit(g0._replace(**{name: x - h})))
        ) / (2 * h)
        ad = float(getattr(grads, name))
        assert np.isfinite(ad), name
        assert abs(ad - fd) <= 1e-5 * abs(fd) + 1e-12, f"{name}: grad {ad:.10g}, FD {fd:.10g}"
        if name != "v_lat":  # acts below a few m/s only: see the next test
            assert abs(fd) > 1e-9, f"{name}: the loss does not depend on it; the check would be empty"


def test_gradients_match_finite_differences_near_standstill(runs, x64):
    """The same check on regen braking's last 2 m/s and the stop (5.9 s to 7.9 s, float64).

    Here the low-speed blend (v_lat) acts, the slips' floors are reached
    and the car comes to rest. Loss: mean squared vx and 10 x vy error;
    same steps and bound as above. Gains without effect on this window
    (GNSS is off) must have a zero gradient both ways.
    """
    names, truth = suite()
    tr = case(truth, names, "regen_braking")
    t = np.asarray(tr.time)
    sel = (t >= 5.9) & (t < 7.9)
    tr = jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a)[sel], jnp.float64), tr)
    assert float(tr.vx[0]) > 2.0 and float(tr.vx[-1]) < 0.01
    from evjax.estimation.sensors import default_sensor_params, measure

    meas = measure(jax.random.PRNGKey(1), tr, default_sensor_params(dtype=jnp.float64), dt_sim=GRID)
    p = default_params("dugoff")
    g0 = default_gains()

    def loss(g):
        e = estimate(p, g, meas, vx0=tr.vx[0] + 0.3, vy0=0.05)
        return jnp.mean((e.vx - tr.vx) ** 2) + 10.0 * jnp.mean((e.vy - tr.vy) ** 2)

    grads = jax.grad(loss)(g0)
    loss_jit = jax.jit(loss)
    for name in g0._fields:
        x = getattr(g0, name)
        h = 1e-5 * abs(float(x))
        fd = (
            float(loss_jit(g0._replace(**{name: x + h}))) - float(loss_jit(g0._replace(**{name: x - h})))
        ) / (2 * h)
        ad = float(getattr(grads, name))
        assert abs(ad - fd) <= 1e-5 * abs(fd) + 1e-12, f"{name}: grad {ad:.10g}, FD {fd:.10g}"
    assert abs(float(grads.v_lat)) > 1e-9


# --------------------------------------------------------------------------
# Transformations, dtype, errors


def test_vmap_equals_loop_and_no_retrace(runs, params):
    names = runs["names"]
    meas, est = runs[1.0]
    for name in ("paper", "regen_braking"):
        m = case(meas, names, name)
        single = estimate(params, default_gains(), m)
        batched = case(est, names, name)
        for field in ("vx", "vy", "Fy", "gain"):
            np.testing.assert_allclose(
                getattr(batched, field),
                getattr(single, field),
                rtol=2e-5,
                atol=1e-5 * float(np.max(np.abs(getattr(single, field))) + 1e-3),
                err_msg=f"{name} {field}",
            )
    before = _estimate_jit._cache_size()
    m = case(meas, names, "paper")
    other = default_gains()._replace(k_vx=jnp.asarray(3.0, jnp.float32), mu=jnp.asarray(0.7, jnp.float32))
    a = estimate(params, other, m)
    assert _estimate_jit._cache_size() == before
    assert a.vx.dtype == jnp.float32 and a.Fy.dtype == jnp.float32
    assert not np.allclose(a.Fy, estimate(params, default_gains(), m).Fy)


def test_checkpoint_gives_the_same_estimates(runs, params):
    names = runs["names"]
    m = jax.tree_util.tree_map(lambda a: a[:100], case(runs[1.0][0], names, "paper"))
    a = estimate(params, default_gains(), m)
    b = estimate(params, default_gains(), m, config=ObserverConfig(checkpoint=True))
    np.testing.assert_array_equal(a.vx, b.vx)


def test_bad_inputs_raise(runs, params):
    m = case(runs[1.0][0], runs["names"], "paper")
    with pytest.raises(ValueError, match="meas.yaw_rate"):
        estimate(params, default_gains(), m.replace(yaw_rate=m.yaw_rate.at[3].set(jnp.nan)))
    with pytest.raises(ValueError, match="gains.a_gate"):
        estimate(params, default_gains()._replace(a_gate=jnp.asarray(0.0)), m)
    with pytest.raises(ValueError, match="meas.wheel_speed"):
        estimate(params, default_gains(), m.replace(wheel_speed=None, torque=None))
    with pytest.raises(ValueError, match="vx"):
        estimate(params, default_gains(), m, vx=m.time[:10])
    with pytest.raises(TypeError, match="gains"):
        estimate(params, dict(default_gains()._asdict()), m)
