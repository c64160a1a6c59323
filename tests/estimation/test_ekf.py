"""Tests of :mod:`evjax.estimation.ekf`: the EKF baseline and the linear single-track KF.

References: the EKF's Jacobians against central finite differences of its
model (float64); its errors on the paper manoeuvre, simulated with the
Magic Formula tire (the EKF's model is Dugoff), and its covariance's
honesty there (errors within 3 sigma); the linear KF's steady-state
covariance against scipy's discrete algebraic Riccati solution, and its
normalised estimation error squared (NEES) on data drawn from the filter's
own linear model, whose mean must be the state dimension, 2.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from evjax import default_params
from evjax.estimation.ekf import (
    LinearKFNoise,
    _f,
    _h,
    default_ekf_noise,
    ekf,
    linear_kf,
)
from evjax.estimation.log import Log
from evjax.estimation.observer import estimation_errors
from evjax.loads import wheel_loads
from tests._estimation_cases import case, suite, suite_measurements


@pytest.fixture(scope="module")
def runs():
    names, truth = suite()
    params = default_params("dugoff")
    noise = default_ekf_noise()
    run = jax.jit(jax.vmap(lambda m: ekf(params, noise, m)))
    out = {"names": names, "truth": truth}
    for scale in (1.0, 10.0):
        meas = suite_measurements(scale)
        out[scale] = (meas, *run(meas))
    return out


def _get(runs, name, scale=1.0):
    names = runs["names"]
    meas, est, info = runs[scale]
    return (
        case(runs["truth"], names, name),
        case(meas, names, name),
        case(est, names, name),
        case(info, names, name),
    )


def test_paper_errors_and_covariance(runs):
    """Paper manoeuvre: RMSE bounds, a valid covariance, errors within 3 sigma.

    Bounds twice the worst of sensor seeds 0-3 (vx [0.0128, 0.0141] m/s,
    vy [0.0136, 0.0146] m/s); the yaw rate within the gyro's noise and
    bias (0.0017 rad/s each: 0.0025 together), bound 0.004. The covariance
    stays symmetric positive definite, no correction is skipped, and at
    least 95 % of the samples' errors lie within 3 sigma (a covariance
    that is not overconfident; measured: all of them).
    """
    truth, _, est, info = _get(runs, "paper")
    err = estimation_errors(truth, est)
    assert err["vx"]["rmse"] < 0.03
    assert err["vy"]["rmse"] < 0.03
    r_err = np.asarray(est.yaw_rate) - np.asarray(truth.yaw_rate)
    assert np.sqrt(np.mean(r_err**2)) < 0.004
    cov = np.asarray(info.cov, np.float64)
    np.testing.assert_allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-9)
    assert np.min(np.linalg.eigvalsh(cov)) > 0
    assert int(np.sum(info.status)) == 0
    e = np.stack([np.asarray(est.vx - truth.vx), np.asarray(est.vy - truth.vy), r_err], axis=1)
    sigma = np.sqrt(cov[:, [0, 1, 2], [0, 1, 2]])
    assert np.all(np.mean(np.abs(e) < 3 * sigma, axis=0) >= 0.95)


@pytest.mark.parametrize("factor", [0.8, 1.2])
def test_converges_from_20_percent_error(runs, factor):
    """From vx(0) = 0.8 or 1.2 of the truth with p0 = 4 m/s on vx: within 0.05 m/s after 2 s."""
    truth, meas, _, _ = _get(runs, "paper")
    noise = default_ekf_noise()._replace(p0=jnp.asarray([4.0, 0.5, 0.05], jnp.float32))
    est, _ = ekf(default_params(), noise, meas, vx0=factor * float(truth.vx[0]))
    err = np.abs(np.asarray(est.vx) - np.asarray(truth.vx))
    t = np.asarray(est.time)
    assert np.max(err[t >= 2.0]) < 0.05


@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_finite_for_every_manoeuvre_and_noise(runs, scale):
    """Every case at noise 1x and 10x: finite estimates and covariances (skips may be flagged)."""
    _, est, info = runs[scale]
    for field, value in list(est._asdict().items()) + [("cov", info.cov)]:
        if value is None:
            continue
        bad = ~np.isfinite(np.asarray(value))
        if bad.any():
            i = np.argwhere(bad)[0]
            pytest.fail(f"{runs['names'][i[0]]}: {field} not finite at {tuple(i[1:])}")


def test_jacobians_match_finite_differences(x64):
    """df/dx and dh/dx from jax.jacfwd against central differences (h = 1e-6 of the scale).

    At a cornering, driving state with slip (vx 20 m/s, vy 0.3 m/s, r 0.2
    rad/s, wheels 1 % fast, steer 0.05 rad) and one with a wheel in full
    slide (front-left 30 % fast), where Dugoff switches branch.
    """
    p = default_params("dugoff")
    mu = jnp.asarray(0.9)
    fz = wheel_loads(p.vehicle, jnp.asarray(1.0), jnp.asarray(4.0))
    for slip in ([1.01] * 4, [1.3, 1.01, 1.01, 1.01]):
        omega = jnp.asarray(slip) * 20.0 / p.vehicle.radius
        y = Log(time=0.0, steer=jnp.asarray(0.05), yaw_rate=0.2, ax=1.0, ay=4.0, wheel_speed=omega)
        x = jnp.asarray([20.0, 0.3, 0.2])
        for fun in (functools.partial(_f, p, mu, y, fz), functools.partial(_h, p, mu, y, fz, True)):
            jac = np.asarray(jax.jacfwd(fun)(x))
            fd = np.zeros_like(jac)
            for j in range(3):
                h = 1e-6 * max(abs(float(x[j])), 0.1)
                dx = jnp.zeros(3).at[j].set(h)
                fd[:, j] = (np.asarray(fun(x + dx)) - np.asarray(fun(x - dx))) / (2 * h)
            np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-8 * np.max(np.abs(fd)))


# --------------------------------------------------------------------------
# Linear single-track KF

_CAR = dict(m=982.0, jz=1605.0, lf=1.33, lr=1.07, cf=7.0e4, cr=1.2e5)


def _matrices(v, dt):
    m, jz, lf, lr, cf, cr = (_CAR[k] for k in ("m", "jz", "lf", "lr", "cf", "cr"))
    a1, a2, a3 = cf + cr, lf * cf - lr * cr, lf**2 * cf + lr**2 * cr
    A = np.array(
        [[1 - dt * a1 / (m * v), -dt * (1 + a2 / (m * v**2))], [-dt * a2 / jz, 1 - dt * a3 / (jz * v)]]
    )
    B = dt * np.array([cf / (m * v), lf * cf / jz])
    C = np.array([[-a1 / m, -a2 / (m * v)], [0.0, 1.0]])
    D = np.array([cf / m, 0.0])
    return A, B, C, D


def _params():
    p = default_params("dugoff")
    v = p.vehicle._replace(**{k: jnp.asarray(_CAR[k]) for k in ("m", "jz", "lf", "lr")})
    return p._replace(vehicle=v, tire=p.tire._replace(cy=jnp.asarray([_CAR["cf"] / 2, _CAR["cr"] / 2])))


def _meas(n, dt, steer, ay, r):
    t = jnp.arange(n) * dt
    z = jnp.zeros(n)
    return Log(time=t, steer=jnp.asarray(steer), yaw_rate=jnp.asarray(r), ax=z, ay=jnp.asarray(ay))


def test_linear_kf_reaches_the_riccati_covariance(x64):
    """Constant speed 25 m/s: the posterior covariance converges to the DARE solution.

    scipy.linalg.solve_discrete_are gives the steady prior covariance P-
    of A, C, Q = B q^2 B^T, R; the posterior is P- - P- C^T (C P- C^T + R)^-1 C P-.
    """
    n, dt, v = 3000, 0.01, 25.0
    noise = LinearKFNoise(
        q_steer=jnp.asarray(0.05), r_ay=jnp.asarray(0.5), r_yaw=jnp.asarray(0.01), p0=jnp.asarray([1.0, 1.0])
    )
    _, _, P = linear_kf(_params(), noise, _meas(n, dt, np.zeros(n), np.zeros(n), np.zeros(n)), np.full(n, v))
    A, B, C, _ = _matrices(v, dt)
    Q = np.outer(B, B) * 0.05**2 + 1e-30 * np.eye(2)
    R = np.diag([0.5**2, 0.01**2])
    prior = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)
    post = prior - prior @ C.T @ np.linalg.solve(C @ prior @ C.T + R, C @ prior)
    np.testing.assert_allclose(np.asarray(P[-1]), post, rtol=1e-6)


def test_linear_kf_nees_on_its_own_model(x64):
    """Data drawn from the filter's model (varying speed): mean NEES = 2.

    x_k = A(v_{k-1}) x_{k-1} + B(v_{k-1}) (delta_{k-1} + w), w ~ N(0, q^2);
    y_k = C(v_k) x_k + D delta_k + noise (the ordering of the source's
    script). Over 5000 samples after a 1 s warm-up the mean of
    e^T P^-1 e (chi-square with 2 degrees of freedom per sample) must be
    2 within 0.3: its standard error with the filter's correlation time
    (about 20 samples) is about 0.13.
    """
    rng = np.random.default_rng(0)
    n, dt = 5100, 0.01
    t = np.arange(n) * dt
    v = 20.0 + 8.0 * np.sin(2 * np.pi * t / 20.0)
    steer = 0.03 * np.sin(2 * np.pi * 0.4 * t) + 0.02 * np.sin(2 * np.pi * 1.3 * t)
    q, r_ay, r_yaw = 0.02, 0.4, 0.005
    x = np.zeros((n, 2))
    y = np.zeros((n, 2))
    for k in range(1, n):
        A, B, _, _ = _matrices(v[k - 1], dt)
        x[k] = A @ x[k - 1] + B * (steer[k - 1] + q * rng.standard_normal())
        _, _, C, D = _matrices(v[k], dt)
        y[k] = C @ x[k] + D * steer[k] + np.array([r_ay, r_yaw]) * rng.standard_normal(2)
    noise = LinearKFNoise(
        q_steer=jnp.asarray(q), r_ay=jnp.asarray(r_ay), r_yaw=jnp.asarray(r_yaw), p0=jnp.asarray([1e-6, 1e-6])
    )
    beta, r, P = linear_kf(_params(), noise, _meas(n, dt, steer, y[:, 0], y[:, 1]), v)
    e = np.stack([np.asarray(beta), np.asarray(r)], axis=1) - x
    nees = np.einsum("ki,kij,kj->k", e, np.linalg.inv(np.asarray(P)), e)[100:]
    assert nees.mean() == pytest.approx(2.0, abs=0.3)
    # And the estimate is informative: far better than zero.
    assert np.sqrt(np.mean(e[:, 0] ** 2)) < 0.5 * np.sqrt(np.mean(x[:, 0] ** 2))


def test_bad_inputs_raise(runs):
    _, meas, _, _ = _get(runs, "paper")
    with pytest.raises(ValueError, match="meas.wheel_speed"):
        ekf(default_params(), default_ekf_noise(), meas.replace(wheel_speed=None, torque=None))
    with pytest.raises(TypeError, match="noise"):
        ekf(default_params(), (1.0,), meas)
    noise = LinearKFNoise(*(jnp.asarray(x) for x in (0.01, 0.5, 0.01, [1.0, 1.0])))
    with pytest.raises(ValueError, match="vx"):
        linear_kf(default_params(), noise, meas, np.zeros(meas.time.shape))
