"""Kalman-filter baselines: an EKF on the observer's model, a linear single-track KF.

Frames and signs as in :mod:`evjax.estimation.observer` (MODEL.md section 1: ISO 8855
body frame at the CG, yaw rate > 0 turning left, wheels FL, FR, RL, RR).

Extended Kalman filter (:func:`ekf`), the baseline the paper cites. State
x = (vx, vy, r); inputs the measured steer delta, wheel speeds omega_i and
(through the load transfer, MODEL.md section 4) the measured ax, ay; the
model is the observer's (MODEL.md sections 3-5 with the Dugoff tire at the
assumed friction):

    dvx/dt = (sum Fxb_i - F_res(vx)) / m + r vy
    dvy/dt = sum Fyb_i / m - r vx
    dr/dt  = sum (x_i Fyb_i - y_i Fxb_i) / Jz

with measurements z = (r, ax, ay) [+ GNSS speed sqrt(vx^2 + vy^2) at the
samples that bring a fix]:

    h(x) = (r, (sum Fxb_i - F_res) / m, sum Fyb_i / m [, |v|]).

Each sample k first corrects with z_k (Joseph form) and outputs the
posterior at t_k, then predicts to t_{k+1} by linearly implicit Euler,
x+ = x + dt (I - dt A)^-1 f(x), Phi = (I - dt A)^-1, P+ = Phi P Phi^T +
Q dt, with A = df/dx from ``jax.jacfwd``; the implicit form stays stable
where the tire model is stiff (4 Cy / (m eps_v) = 270 1/s near standstill).
A correction that would leave the state or covariance non-finite, or the
covariance without a positive diagonal, is skipped and flagged in
``status``: the filter keeps running.

Linear single-track Kalman filter (:func:`linear_kf`): the method of the
study that published the bundled real log (Leanza, Reina, Blanco-Claraco,
Sensors 21(16):5409, 2021; their ``BetaStanfordLinear.m``): states
(beta, r) of the linear bicycle model with axle cornering stiffnesses Cf,
Cr at the known speed vx, input delta, measurements (ay, r):

    beta+ = (1 - dt (Cf + Cr) / (m vx)) beta
            - dt (1 + (lF Cf - lR Cr) / (m vx^2)) r + dt Cf / (m vx) delta
    r+    = -dt (lF Cf - lR Cr) / Jz beta
            + (1 - dt (lF^2 Cf + lR^2 Cr) / (Jz vx)) r + dt lF Cf / Jz delta
    ay    = -(Cf + Cr) / m beta - (lF Cf - lR Cr) / (m vx) r + Cf / m delta

with the process noise entering through the steer input (Q = B q^2 B^T).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evjax._jit import jit
from evjax._math import arctan, lag_weight, safe_atan2, safe_norm
from evjax.body import resistive_force
from evjax.estimation.log import Log, validate_log
from evjax.estimation.observer import Estimates, step_lengths, tire_model
from evjax.loads import wheel_loads
from evjax.params import Params, validate_params


class EKFNoise(NamedTuple):
    """Noise model and assumed friction of the EKF (all array leaves).

    Attributes:
      q: (3,) standard deviations of white process noise on (dvx/dt,
        dvy/dt, dr/dt) [m/s^2, m/s^2, rad/s^2] per sqrt(s): Q = diag(q^2).
      r_yaw: yaw-rate measurement noise [rad/s].
      r_ax, r_ay: acceleration measurement noise [m/s^2]; sensor noise
        plus the tire model's error.
      r_gnss: GNSS speed noise [m/s].
      p0: (3,) initial standard deviations of (vx, vy, r) [m/s, m/s, rad/s].
      mu: road friction the tire model assumes [-].
    """

    q: jax.Array
    r_yaw: jax.Array
    r_ax: jax.Array
    r_ay: jax.Array
    r_gnss: jax.Array
    p0: jax.Array
    mu: jax.Array


#: Default EKF noise and why (SI units).
DEFAULT_EKF_NOISE = dict(
    # Process noise: what the model misses, as accelerations. Longitudinal
    # 0.3 m/s^2 (the resistance and the slip of four driven wheels),
    # lateral 0.5 m/s^2 (Dugoff against the real tire, the assumed mu),
    # yaw 0.3 rad/s^2 (the yaw moment of the same force errors over a
    # 1.2 m lever arm and Jz / m = 1.7 m^2).
    q=(0.3, 0.5, 0.3),
    # The default sensors' noise (evjax.estimation.sensors.DEFAULT_ERRORS) with the
    # bias added in quadrature for the gyro; the accelerations carry the
    # tire model's error too: 0.3 m/s^2 (about 5 % of a 6 m/s^2 turn).
    r_yaw=0.0025,
    r_ax=0.3,
    r_ay=0.3,
    r_gnss=0.05,
    # Initial uncertainty: 1 m/s of vx (the default start, the mean wheel
    # speed, is within a few percent unless a wheel spins), 0.5 m/s of side
    # speed, 0.05 rad/s of yaw rate. A larger p0 on vx makes the first
    # correction leap: the measured ax reacts to vx through the tire's
    # saturating slip curve, which the linearisation extrapolates badly.
    p0=(1.0, 0.5, 0.05),
    mu=0.9,
)


def default_ekf_noise(*, dtype=None) -> EKFNoise:
    """The EKF noise of :data:`DEFAULT_EKF_NOISE`."""
    if dtype is None:
        dtype = jnp.asarray(0.0).dtype
    return EKFNoise(**{k: jnp.asarray(v, dtype) for k, v in DEFAULT_EKF_NOISE.items()})


class EKFState(NamedTuple):
    """EKF memory: mean ``x`` = (vx, vy, r), covariance ``P`` (3, 3), load lag filters."""

    x: jax.Array
    P: jax.Array
    ax_lt: jax.Array
    ay_lt: jax.Array


class EKFInfo(NamedTuple):
    """Filter diagnostics per sample.

    Attributes:
      cov: (T, 3, 3) posterior covariance of (vx, vy, r).
      innovation: (T, 3) z - h(x_prior) for (r, ax, ay).
      status: (T,) 0 where the correction was applied, 1 where it was
        skipped (non-finite or lost positive definiteness).
    """

    cov: jax.Array
    innovation: jax.Array
    status: jax.Array


def _model(params, mu, x, y, fz):
    v = params.vehicle
    vx, vy, r = x[0], x[1], x[2]
    mod = tire_model(params, mu, vx, vy, r, y.steer, y.wheel_speed, fz)
    ax = (mod.fx_body - resistive_force(v, vx, 0.0)) / v.m
    ay = mod.fy_body / v.m
    return mod, ax, ay


def _f(params, mu, y, fz, x):
    mod, ax, ay = _model(params, mu, x, y, fz)
    dr = mod.yaw_moment / params.vehicle.jz
    return jnp.stack([ax + x[2] * x[1], ay - x[2] * x[0], dr])


def _h(params, mu, y, fz, with_gnss, x):
    _, ax, ay = _model(params, mu, x, y, fz)
    rows = [x[2], ax, ay]
    if with_gnss:
        rows.append(safe_norm(x[0], x[1]))
    return jnp.stack(rows)


def ekf_step(params: Params, noise: EKFNoise, state: EKFState, inputs):
    """Correct with the sample at t_k, output the posterior, predict to t_{k+1}.

    Args:
      params: vehicle and tire parameters.
      noise: :class:`EKFNoise`.
      state: prior at t_k.
      inputs: ``(y, dt)``: the measurements at t_k and the step [s].

    Returns:
      (prior at t_{k+1}, (:class:`Estimates` sample, (P, innovation, status))).
    """
    y, dt = inputs
    v = params.vehicle
    with jax.named_scope("ekf"):
        w_lt = lag_weight(v.tau_lt, dt)
        ax_lt = state.ax_lt + w_lt * (y.ax - state.ax_lt)
        ay_lt = state.ay_lt + w_lt * (y.ay - state.ay_lt)
        fz = wheel_loads(v, ax_lt, ay_lt)
        with_gnss = y.gnss_speed is not None
        h = functools.partial(_h, params, noise.mu, y, fz, with_gnss)
        x, P = state.x, state.P
        z = [y.yaw_rate, y.ax, y.ay]
        r_diag = [noise.r_yaw**2, noise.r_ax**2, noise.r_ay**2]
        hx = h(x)
        H = jax.jacfwd(h)(x)
        innov = jnp.stack(z + ([y.gnss_speed] if with_gnss else [])) - hx
        if with_gnss:
            # A row without a fix: zero Jacobian and innovation, so it adds nothing.
            valid = y.gnss_valid
            H = H.at[3].multiply(valid)
            innov = innov.at[3].multiply(valid)
            r_diag.append(noise.r_gnss**2)
        Rm = jnp.diag(jnp.stack(r_diag))
        S = H @ P @ H.T + Rm
        K = jnp.linalg.solve(S, H @ P).T
        x_new = x + K @ innov
        ikh = jnp.eye(3, dtype=P.dtype) - K @ H
        P_new = ikh @ P @ ikh.T + K @ Rm @ K.T
        P_new = 0.5 * (P_new + P_new.T)
        ok = jnp.all(jnp.isfinite(x_new)) & jnp.all(jnp.isfinite(P_new)) & jnp.all(jnp.diag(P_new) > 0)
        x = jnp.where(ok, x_new, x)
        P = jnp.where(ok, P_new, P)

        mod = tire_model(params, noise.mu, x[0], x[1], x[2], y.steer, y.wheel_speed, fz)
        est = Estimates(
            time=y.time, vx=x[0], vy=x[1], yaw_rate=x[2], sideslip=safe_atan2(x[1], x[0]),
            slip_ratio=mod.slip, slip_angle=arctan(mod.tan_alpha), Fx=mod.fx, Fy=mod.fy, Fz=fz,
            Fx_wheel=None, ay_model=mod.fy_body / v.m, gain=None,
        )

        f = functools.partial(_f, params, noise.mu, y, fz)
        A = jax.jacfwd(f)(x)
        eye = jnp.eye(3, dtype=P.dtype)
        phi = jnp.linalg.inv(eye - dt * A)
        x_next = x + dt * phi @ f(x)
        P_next = phi @ P @ phi.T + jnp.diag(noise.q**2) * dt
        P_next = 0.5 * (P_next + P_next.T)
        status = jnp.where(ok, 0, 1).astype(jnp.int32)
        return EKFState(x=x_next, P=P_next, ax_lt=ax_lt, ay_lt=ay_lt), (est, (P, innov[:3], status))


def _ekf(params, noise, meas, state0):
    body = functools.partial(ekf_step, params, noise)
    _, (est, (cov, innov, status)) = jax.lax.scan(body, state0, (meas, step_lengths(meas.time)))
    return est, EKFInfo(cov=cov, innovation=innov, status=status)


_ekf_jit = jit(_ekf)


def ekf(params: Params, noise: EKFNoise, meas: Log, *, vx0=None, vy0=None, r0=None):
    """Run the EKF over a measurement log (one jitted ``lax.scan``).

    Args:
      params: the model's parameters (the observer's: Dugoff tire).
      noise: :class:`EKFNoise` (:func:`default_ekf_noise`).
      meas: :class:`~evjax.estimation.log.Log` with wheel speeds.
      vx0, vy0, r0: initial mean [m/s, m/s, rad/s]; defaults: the mean of
        R omega_i at t_0, 0, and the first yaw-rate sample.

    Returns:
      (:class:`~evjax.estimation.observer.Estimates`, :class:`EKFInfo`); ``Fx_wheel``
      and ``gain`` are None.
    """
    validate_params(params)
    validate_log(meas)
    meas = meas.arrays()
    if not isinstance(noise, EKFNoise):
        raise TypeError(f"noise: expected EKFNoise, got {type(noise).__name__}")
    if meas.wheel_speed is None:
        raise ValueError("meas.wheel_speed: the EKF's tire model needs the wheel speeds")
    dtype = jnp.result_type(meas.ax)
    vx0 = jnp.mean(params.vehicle.radius * meas.wheel_speed[0]) if vx0 is None else vx0
    vy0 = 0.0 if vy0 is None else vy0
    r0 = meas.yaw_rate[0] if r0 is None else r0
    x0 = jnp.stack([jnp.asarray(a, dtype) for a in (vx0, vy0, r0)])
    P0 = jnp.diag(jnp.asarray(noise.p0, dtype) ** 2)
    state0 = EKFState(x=x0, P=P0, ax_lt=meas.ax[0], ay_lt=meas.ay[0])
    return _ekf_jit(params, noise, meas, state0)


# ----------------------------------------------------------------------------
# Linear single-track Kalman filter (the bundled log's reference method)


class LinearKFNoise(NamedTuple):
    """Noise of :func:`linear_kf` (array leaves).

    Attributes:
      q_steer: process noise, as a steer-input standard deviation [rad].
      r_ay: lateral acceleration measurement noise [m/s^2].
      r_yaw: yaw-rate measurement noise [rad/s].
      p0: initial standard deviation of (beta, r) [rad, rad/s].
    """

    q_steer: jax.Array
    r_ay: jax.Array
    r_yaw: jax.Array
    p0: jax.Array


def _linear_kf(cf, cr, m, jz, lf, lr, noise, steer, yaw_rate, ay, vx, dt):
    a1 = cf + cr
    a2 = lf * cf - lr * cr
    a3 = lf**2 * cf + lr**2 * cr

    def step(carry, k_in):
        x, P = carry
        d_prev, v_prev, d, v, z, h = k_in
        Ad = jnp.array([[1 - h * a1 / (m * v_prev), -h * (1 + a2 / (m * v_prev**2))],
                        [-h * a2 / jz, 1 - h * a3 / (jz * v_prev)]])
        Bd = h * jnp.array([cf / (m * v_prev), lf * cf / jz])
        Qd = jnp.outer(Bd, Bd) * noise.q_steer**2
        Cd = jnp.array([[-a1 / m, -a2 / (m * v)], [0.0, 1.0]])
        Dd = jnp.array([cf / m, 0.0])
        Rd = jnp.diag(jnp.stack([noise.r_ay**2, noise.r_yaw**2]))
        xp = Ad @ x + Bd * d_prev
        Pp = Ad @ P @ Ad.T + Qd
        S = Cd @ Pp @ Cd.T + Rd
        K = jnp.linalg.solve(S, Cd @ Pp).T
        x = xp + K @ (z - Cd @ xp - Dd * d)
        P = (jnp.eye(2, dtype=P.dtype) - K @ Cd) @ Pp
        return (x, P), (x, P)

    dtype = jnp.result_type(ay)
    x0 = jnp.zeros(2, dtype)
    P0 = jnp.diag(noise.p0**2).astype(dtype)
    z = jnp.stack([ay, yaw_rate], axis=-1)
    xs = (steer[:-1], vx[:-1], steer[1:], vx[1:], z[1:], dt[:-1])
    _, (x, P) = jax.lax.scan(step, (x0, P0), xs)
    return jnp.concatenate([x0[None], x]), jnp.concatenate([P0[None], P])


_linear_kf_jit = jit(_linear_kf)


def linear_kf(params: Params, noise: LinearKFNoise, meas: Log, vx):
    """Linear single-track Kalman filter for sideslip (module docstring).

    Axle cornering stiffnesses are twice the per-tire ``params.tire.cy``;
    mass, yaw inertia and axle distances from ``params.vehicle``.

    Args:
      params: parameters (only m, Jz, lF, lR and the tire's cy are used).
      noise: :class:`LinearKFNoise`.
      meas: measurements (steer, yaw rate, ay; the rest is unused).
      vx: known longitudinal speed (T,) [m/s], > 0.

    Returns:
      ``(beta, r, P)``: sideslip [rad] and yaw rate [rad/s], (T,), and the
      covariance (T, 2, 2); sample 0 is the initial state (0, 0).
    """
    validate_log(meas)
    meas = meas.arrays()
    vx = jnp.asarray(vx, jnp.result_type(meas.ay))
    if vx.shape != meas.time.shape:
        raise ValueError(f"vx: expected shape {meas.time.shape}, got {vx.shape}")
    if not isinstance(vx, jax.core.Tracer) and np.any(np.asarray(vx) <= 0):
        raise ValueError("vx: the linear single-track model needs vx > 0")
    v, t = params.vehicle, params.tire
    x, P = _linear_kf_jit(2.0 * t.cy[0], 2.0 * t.cy[1], v.m, v.jz, v.lf, v.lr, noise, meas.steer,
                          meas.yaw_rate, meas.ay, vx, step_lengths(meas.time))
    return x[:, 0], x[:, 1], P
