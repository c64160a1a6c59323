"""The paper's estimator: velocity observers, slips, loads and tire forces.

MODEL.md section 8 (paper eqs. 16-24). Inputs are :class:`~evjax.estimation.log.Log`
(steer, yaw rate, ax, ay, wheel speeds, drive torques, optional GNSS
speed); the output is :class:`Estimates` on the same time grid. The whole
estimator is one ``lax.scan`` over :func:`observer_step`, jitted at the
API (:func:`estimate`), vmappable over manoeuvres and differentiable with
respect to :class:`ObserverGains`.

Frames and signs (MODEL.md section 1): ISO 8855 body frame at the CG (x
forward, y left; yaw rate r > 0 turning left); wheels (FL, FR, RL, RR) at
x_i = (lF, lF, -lR, -lR), y_i = (bF/2, -bF/2, bR/2, -bR/2); the front
wheels steer by delta, the rear ones not. Units SI.

Longitudinal velocity (eqs. 16-18, with the r vy term MODEL.md keeps):

    dvx_hat/dt = ax + r vy_hat + sum_i K_i (vx_i - vx_hat)

Each wheel's speed measurement vx_i inverts the contact-point kinematics
of MODEL.md section 4 at the estimated vy_hat,

    vx_i = (u_i - (vy_hat + x_i r) sin delta_i) / cos delta_i + y_i r,

with u_i the wheel's rolling speed: R omega_i, corrected for the slip that
the wheel's own force needs (next paragraph). At zero slip angle this is
MODEL.md's R omega_i cos(delta_i) + y_i r; with a slip angle it stays
exact where the paper's form is off by the lateral velocity times
sin(delta).

All four wheels are driven, so none is known to roll freely. Each wheel's
force is known from its spin equation, Fx_i = (T_i - Jw domega_i/dt) / R
(T_i measured, domega/dt from the wheel speed through a first-order filter
tau_wheel), and in the tire's linear range (Dugoff, MODEL.md section 5:
Fx = Cx lambda / (1 + lambda)) it needs the slip lambda_i = s / (1 - s),
s = Fx_i / Cx, which is removed from R omega_i (``slip_correction``). The
gain schedule then trusts a wheel by the product of four smooth factors in
[0, 1]:

    K_i = k_vx w_res w_acc w_force w_ax
    w_res   = exp(-(e_i / (v_gate + v_gate_rel |vx_hat|))^2),  e_i = vx_i - vx_hat
    w_acc   = exp(-((a_i - a_ref) / a_gate)^2)
    w_force = exp(-(Fx_i / (f_gate Fz_i))^2)
    w_ax    = 1 / (1 + (ax / ax_gate)^2)

w_res drops a wheel whose speed disagrees with the estimate (a spinning
or locked wheel); its relative width lets the observer converge from a
wrong start. w_acc compares the wheel's filtered acceleration a_i = R
domega_i/dt with the body's, a_ref = ax + r vy_hat through the same
filter: a wheel spinning up or locking accelerates far faster than the
car, whatever vx_hat is. w_force drops a wheel that transmits a large
share of its load (near the friction limit the slip correction fails).
w_ax lowers every gain in hard acceleration or braking, when all four
wheels slip at once: then sum K_i -> 0 and vx_hat integrates the measured
ax (dead reckoning), which is exact up to the accelerometer's bias.

Lateral velocity (eqs. 19-20) in the convergent form of MODEL.md
section 8, with k_vy > 0:

    dvy_hat/dt = ay - vx_hat r + k (ay_hat - ay),
    k = k_vy + (1 - k_vy) exp(-(vx_hat / v_lat)^2)

(k = k_vy above a few m/s; k -> 1 at standstill, where the kinematic term
would integrate only the accelerometer's bias).

ay_hat = sum_i Fyb_i / m from the Dugoff model at the estimated slips.
With e = vy - vy_hat the error obeys de/dt = -k |d ay_hat / d vy| e
(d ay_hat / d vy < 0), so it converges for any k > 0; MODEL.md's printed
form ``K_vy (ay - ay_hat)`` is this one with K_vy = -k.

Discretisation: each step of length dt_k = t_{k+1} - t_k holds the
measurements y_k (zero-order hold) and advances (vx_hat, vy_hat) by
linearly implicit Euler in their own correction terms,

    vx+ = vx + dt f_vx / (1 + dt sum K_i),
    vy+ = vy + dt f_vy / (1 + dt max(-k d ay_hat / d vy, 0)),

exact for the linear error dynamics' decay and stable for any dt: the
lateral error dynamics reach 4 Cy / (m eps_v) = 270 1/s near standstill,
where explicit Euler at 10 ms would diverge.

Slips, loads and forces (eqs. 21-24): the model of MODEL.md sections 4
and 5 evaluated at (vx_hat, vy_hat) and the measured r, delta, omega_i,
with the loads of :func:`evjax.loads.wheel_loads` from the measured ax, ay
behind the model's load-transfer lag tau_lt. The tire model is the one
``params.tire``'s type selects (Dugoff for the paper's estimator) with the
assumed friction ``gains.mu``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evjax._jit import jit
from evjax._math import arctan, lag_weight, safe_atan2, safe_norm, sincos
from evjax.body import tire_resultant
from evjax.estimation.log import Log, validate_log
from evjax.loads import wheel_loads
from evjax.params import Params, validate_params
from evjax.tire import per_wheel
from evjax.vehicle import tire_state
from evjax.wheel import steer_angles, wheel_positions


class ObserverGains(NamedTuple):
    """Gains and gain-schedule parameters of the observer (all array leaves).

    Attributes:
      k_vx: largest gain per wheel, for a wheel trusted fully [1/s].
      v_gate: residual width at standstill [m/s].
      v_gate_rel: residual width per unit speed [-].
      a_gate: width of the wheel-acceleration mismatch [m/s^2].
      ax_gate: body acceleration at which every gain halves [m/s^2].
      f_gate: width of the transmitted force over the load, Fx / Fz [-].
      tau_wheel: time constant of the wheel-acceleration filter [s].
      k_vy: lateral gain, > 0 (the convergent form; MODEL.md's K_vy is
        -k_vy) [-].
      v_lat: speed below which the lateral gain blends to 1 [m/s].
      k_gnss: share of the GNSS speed innovation applied at each fix [-].
      mu: road friction the tire model assumes [-].
    """

    k_vx: jax.Array
    v_gate: jax.Array
    v_gate_rel: jax.Array
    a_gate: jax.Array
    ax_gate: jax.Array
    f_gate: jax.Array
    tau_wheel: jax.Array
    k_vy: jax.Array
    v_lat: jax.Array
    k_gnss: jax.Array
    mu: jax.Array


#: Default gains and why (SI units).
DEFAULT_GAINS = dict(
    # Four trusted wheels give a rate 4 k_vx = 8 1/s: a 20 % initial error
    # falls below 1 % in well under 1 s (the residual gate slows the start),
    # an accelerometer bias b leaves b / (4 k_vx) = 6 mm/s at 0.05 m/s^2,
    # and the wheel-speed noise (0.015 m/s RMS per wheel at 100 Hz) is
    # filtered to about 2 mm/s. k_vx = 1 doubles the bias error, 4 halves it
    # again but lets a partly trusted slipping wheel pull harder.
    k_vx=2.0,
    # Residual width 0.5 m/s + 25 % of the speed: wider than a 20 % start
    # error (so the observer converges from it), far narrower than a
    # spinning wheel (tens of m/s).
    v_gate=0.5,
    v_gate_rel=0.25,
    # A free wheel follows the body's acceleration to within the filtered
    # noise (about 0.5 m/s^2 RMS with the default sensors); a wheel spinning
    # up on mu = 0.3 under full torque accelerates at about 150 m/s^2.
    a_gate=2.0,
    # Above about 3 m/s^2 (0.3 g) the slip of every wheel grows past the
    # torque-based correction's accuracy: trust the accelerometer more.
    ax_gate=3.0,
    # Dugoff stays linear up to Fx = mu Fz / 2 (sigma = 1): 0.45 on dry
    # asphalt, 0.15 on mu = 0.3; 0.4 halves the trust at 0.33 Fz.
    f_gate=0.4,
    # 0.1 s: the noise of a differentiated 100 Hz wheel speed drops by 4.6,
    # the wheel-spin transient (0.1 to 0.5 s) passes.
    tau_wheel=0.1,
    # Lateral error rate k_vy |d ay_hat / d vy| = k_vy 4 Cy / (m vx):
    # 1.3 1/s at 20 m/s with k_vy = 0.2. Below 1 the kinematic integral of
    # ay - vx r carries the fast transients (where the tire model is least
    # right) and the model corrects the drift; the accelerometer bias b
    # costs (1 - k_vy) b / (k_vy |d ay_hat / d vy|), 3 cm/s for 0.05 m/s^2
    # at 20 m/s. 0.2 is a linear-range choice: experiments/tune_observer.py
    # finds that tuning on random manoeuvres near the friction limit pushes
    # k_vy to about 0.04 (less vy error there, where the Dugoff model at
    # its assumed mu is wrong) but triples the vy error on the paper
    # manoeuvre, where the model is right and the bias then drifts in.
    k_vy=0.2,
    # Near standstill the kinematic term integrates mostly accelerometer
    # bias, and the balance f_vy = 0 would force the model's force sum to
    # ay (1 - 1 / k_vy), -4 times the (biased) measurement. The gain
    # therefore blends to 1 (the model alone) below about 2 m/s, where the
    # model's own lateral dynamics are fast (4 Cy / (m vx) = 66 1/s).
    v_lat=2.0,
    # Half of each 10 Hz GNSS innovation: a 0.2 s time constant.
    k_gnss=0.5,
    # Dry asphalt (MODEL.md section 2).
    mu=0.9,
)


def default_gains(*, dtype=None) -> ObserverGains:
    """The observer gains of :data:`DEFAULT_GAINS`.

    Args:
      dtype: floating dtype of the leaves; default JAX's default float.
    """
    if dtype is None:
        dtype = jnp.asarray(0.0).dtype
    return ObserverGains(**{k: jnp.asarray(v, dtype) for k, v in DEFAULT_GAINS.items()})


@dataclasses.dataclass(frozen=True)
class ObserverConfig:
    """Static choices of the observer (hashable).

    Attributes:
      slip_correction: remove from each wheel speed the slip its
        torque-derived force needs (module docstring); default True.
      checkpoint: wrap the scan body in ``jax.checkpoint`` (less memory for
        gradients of long logs, at about twice the backward cost).
    """

    slip_correction: bool = True
    checkpoint: bool = False


class ObserverState(NamedTuple):
    """The observer's memory between samples.

    Attributes:
      vx, vy: velocity estimates [m/s].
      omega_prev: (4,) previous wheel-speed sample [rad/s].
      wheel_acc: (4,) filtered wheel acceleration R domega/dt [m/s^2].
      ref_acc: body acceleration ax + r vy_hat through the same filter
        [m/s^2].
      ax_lt, ay_lt: measured accelerations behind the load-transfer lag
        tau_lt [m/s^2].
    """

    vx: jax.Array
    vy: jax.Array
    omega_prev: jax.Array
    wheel_acc: jax.Array
    ref_acc: jax.Array
    ax_lt: jax.Array
    ay_lt: jax.Array


class Estimates(NamedTuple):
    """Estimated signals; every field has a leading time axis (T,) or (T, 4).

    Attributes:
      time: t_k [s].
      vx, vy: body velocity at the CG [m/s] (the estimate at t_k, from the
        measurements before t_k).
      yaw_rate: yaw rate used [rad/s] (measured for the observer, filtered
        for the EKF).
      sideslip: CG sideslip angle beta = atan2(vy, vx) [rad].
      slip_ratio: (T, 4) slip ratios lambda_i (eq. 21) [-].
      slip_angle: (T, 4) slip angles alpha_i (eq. 22) [rad].
      Fx, Fy: (T, 4) tire forces in the wheel frames from the tire model
        (eqs. 23, 24) [N].
      Fz: (T, 4) vertical loads from the measured accelerations [N].
      Fx_wheel: (T, 4) longitudinal force from each wheel's spin equation,
        (T_i - Jw domega_i/dt) / R [N] (None without torques): the
        torque-based alternative to eq. 23 that in-wheel motors offer.
      ay_model: lateral acceleration of the tire model, sum Fyb / m [m/s^2].
      gain: (T, 4) wheel gains K_i [1/s] (None where not applicable).
    """

    time: jax.Array
    vx: jax.Array
    vy: jax.Array
    yaw_rate: jax.Array
    sideslip: jax.Array
    slip_ratio: jax.Array
    slip_angle: jax.Array
    Fx: jax.Array
    Fy: jax.Array
    Fz: jax.Array
    Fx_wheel: jax.Array | None
    ay_model: jax.Array
    gain: jax.Array | None


class ModelOutput(NamedTuple):
    """The tire model of MODEL.md sections 4-5 at one estimated state.

    Attributes:
      slip, tan_alpha, fx, fy: (4,) slips and wheel-frame forces.
      fx_body, fy_body: sums of the body-frame tire forces [N].
      yaw_moment: sum_i (x_i Fyb_i - y_i Fxb_i) [N m].
    """

    slip: jax.Array
    tan_alpha: jax.Array
    fx: jax.Array
    fy: jax.Array
    fx_body: jax.Array
    fy_body: jax.Array
    yaw_moment: jax.Array


def tire_model(params: Params, mu, vx, vy, yaw_rate, steer, omega, fz) -> ModelOutput:
    """Slips and tire forces at an estimated state (paper eqs. 21-24), by
    :func:`evjax.vehicle.tire_state`, and their body-frame resultant.

    Args:
      params: vehicle and tire parameters (the tire's type picks the model).
      mu: assumed road friction [-] (scalar or (4,)).
      vx, vy, yaw_rate: estimated body velocities [m/s, m/s, rad/s].
      steer: front road-wheel angle [rad].
      omega: (4,) measured wheel speeds [rad/s], or None: free rolling
        (lambda = 0), for logs without wheel speeds.
      fz: (4,) vertical loads [N].

    Returns:
      :class:`ModelOutput`.
    """
    with jax.named_scope("observer_tire_model"):
        v = params.vehicle
        sin_steer, cos_steer = sincos(steer)
        tires = tire_state(v, per_wheel(params.tire), vx, vy, yaw_rate, cos_steer, sin_steer, omega, fz, mu)
        body = tire_resultant(v, tires.fx, tires.fy, cos_steer, sin_steer)
        return ModelOutput(
            slip=tires.slip,
            tan_alpha=tires.tan_alpha,
            fx=tires.fx,
            fy=tires.fy,
            fx_body=body.fx,
            fy_body=body.fy,
            yaw_moment=body.mz,
        )


def observer_step(params: Params, gains: ObserverGains, config: ObserverConfig, state: ObserverState, inputs):
    """Advance the observer by one sample.

    Args:
      params: vehicle and tire parameters.
      gains: the observer gains.
      config: static choices.
      state: the observer's state at t_k.
      inputs: ``(y, dt, vx_given)``: the measurements at t_k (a
        :class:`~evjax.estimation.log.Log` of scalars and (4,) arrays),
        the step to t_{k+1} [s], and the known vx at t_k or None.

    Returns:
      (state at t_{k+1}, :class:`Estimates` sample at t_k).
    """
    y, dt, vx_given = inputs
    v = params.vehicle
    with jax.named_scope("observer"):
        w_lt = lag_weight(v.tau_lt, dt)
        ax_lt = state.ax_lt + w_lt * (y.ax - state.ax_lt)
        ay_lt = state.ay_lt + w_lt * (y.ay - state.ay_lt)
        fz = wheel_loads(v, ax_lt, ay_lt)
        r = y.yaw_rate
        vy = state.vy
        vx = state.vx if vx_given is None else vx_given
        if y.gnss_speed is not None and vx_given is None:
            vx = vx + gains.k_gnss * y.gnss_valid * (y.gnss_speed - safe_norm(vx, vy))
        cos_d, sin_d = steer_angles(y.steer)
        xw, yw = wheel_positions(v)

        # Longitudinal observer (eqs. 16-18) and its gain schedule.
        if y.wheel_speed is not None:
            omega = y.wheel_speed
            w_acc_f = lag_weight(gains.tau_wheel, dt)
            raw_acc = v.radius * (omega - state.omega_prev) / dt
            wheel_acc = state.wheel_acc + w_acc_f * (raw_acc - state.wheel_acc)
            ref_acc = state.ref_acc + w_acc_f * (y.ax + r * vy - state.ref_acc)
            r_omega = v.radius * omega
            if y.torque is not None:
                fx_wheel = (y.torque - v.jw * wheel_acc / v.radius) / v.radius
            else:
                fx_wheel = None
            if config.slip_correction and fx_wheel is not None:
                # Invert Fx = Cx lambda / (1 + lambda) and the slip's
                # definition lambda = (R omega - u) / max(|R omega|, |u|, eps_v).
                cx = per_wheel(params.tire).cx
                s = jnp.clip(fx_wheel / cx, -0.3, 0.3)
                lam = s / (1.0 - s)
                u_drive = r_omega - lam * jnp.maximum(jnp.abs(r_omega), v.eps_v)
                u = jnp.where(lam >= 0, u_drive, r_omega * (1.0 - s))
            else:
                u = r_omega
            vx_wheel = (u - (vy + xw * r) * sin_d) / cos_d + yw * r
            err = vx_wheel - vx
            width = gains.v_gate + gains.v_gate_rel * jnp.abs(vx)
            trust = jnp.exp(-((err / width) ** 2))
            trust = trust * jnp.exp(-(((wheel_acc - ref_acc) / gains.a_gate) ** 2))
            if fx_wheel is not None:
                fz_floor = jnp.maximum(fz, 0.05 * v.m * v.g / 4.0)
                trust = trust * jnp.exp(-((fx_wheel / (gains.f_gate * fz_floor)) ** 2))
            trust = trust / (1.0 + (ax_lt / gains.ax_gate) ** 2)
            gain = gains.k_vx * trust
            f_vx = y.ax + r * vy + jnp.sum(gain * err)
            vx_next = vx + dt * f_vx / (1.0 + dt * jnp.sum(gain))
        else:
            omega, wheel_acc, ref_acc, fx_wheel, gain = None, state.wheel_acc, state.ref_acc, None, None
            vx_next = vx + dt * (y.ax + r * vy)

        # Lateral observer (eqs. 19-20), convergent sign.
        def ay_of(vy_):
            return tire_model(params, gains.mu, vx, vy_, r, y.steer, omega, fz).fy_body / v.m

        ay_hat, day_dvy = jax.jvp(ay_of, (vy,), (jnp.ones_like(vy),))
        low = jnp.exp(-((vx / gains.v_lat) ** 2))
        k_lat = gains.k_vy + (1.0 - gains.k_vy) * low
        f_vy = y.ay - vx * r + k_lat * (ay_hat - y.ay)
        vy_next = vy + dt * f_vy / (1.0 + dt * jnp.maximum(-k_lat * day_dvy, 0.0))

        model = tire_model(params, gains.mu, vx, vy, r, y.steer, omega, fz)
        out = Estimates(
            time=y.time,
            vx=vx,
            vy=vy,
            yaw_rate=r,
            sideslip=safe_atan2(vy, vx),
            slip_ratio=model.slip,
            slip_angle=arctan(model.tan_alpha),
            Fx=model.fx,
            Fy=model.fy,
            Fz=fz,
            Fx_wheel=fx_wheel,
            ay_model=ay_hat,
            gain=gain,
        )
        new = ObserverState(
            vx=vx_next,
            vy=vy_next,
            omega_prev=state.omega_prev if omega is None else omega,
            wheel_acc=wheel_acc,
            ref_acc=ref_acc,
            ax_lt=ax_lt,
            ay_lt=ay_lt,
        )
        return new, out


def step_lengths(time):
    """dt_k = t_{k+1} - t_k, the last one repeated: (T,) [s]."""
    d = jnp.diff(time)
    return jnp.concatenate([d, d[-1:]])


def initial_observer_state(params: Params, meas: Log, *, vx0=None, vy0=None) -> ObserverState:
    """The observer's state before the first sample.

    Args:
      params: parameters.
      meas: the measurements (only their first sample is read).
      vx0: initial vx_hat [m/s]; default the mean of R omega_i at t_0
        (0 without wheel speeds).
      vy0: initial vy_hat [m/s]; default 0.

    Returns:
      :class:`ObserverState`; filters start at the first sample's values.
    """
    dtype = jnp.result_type(meas.ax)
    v = params.vehicle
    if meas.wheel_speed is not None:
        omega0 = meas.wheel_speed[0]
        default_vx = jnp.mean(v.radius * omega0)
    else:
        omega0 = jnp.zeros((4,), dtype)
        default_vx = jnp.zeros((), dtype)
    vx = default_vx if vx0 is None else jnp.asarray(vx0, dtype)
    vy = jnp.zeros((), dtype) if vy0 is None else jnp.asarray(vy0, dtype)
    a0 = meas.ax[0]
    return ObserverState(
        vx=vx,
        vy=vy,
        omega_prev=omega0,
        wheel_acc=jnp.broadcast_to(a0, (4,)),
        ref_acc=a0,
        ax_lt=meas.ax[0],
        ay_lt=meas.ay[0],
    )


def _estimate(params, gains, meas, vx, state0, config):
    body = functools.partial(observer_step, params, gains, config)
    if config.checkpoint:
        body = jax.checkpoint(body)
    xs = (meas, step_lengths(meas.time), vx)
    return jax.lax.scan(body, state0, xs)


_estimate_jit = jit(_estimate, static_argnames=("config",))


def save_gains(path, gains: ObserverGains, *, meta: dict | None = None) -> str:
    """Write observer gains to a JSON file that :func:`load_gains` reads back exactly.

    Each gain is stored as a Python float (``repr`` of a float64 is
    round-trip exact, so float32 and float64 gains read back bit-equal in
    their dtype), with the dtype name, under ``"gains"``; ``meta`` (any
    JSON-serialisable dict: how the gains were obtained) under ``"meta"``.

    Returns:
      The path written.
    """
    import json
    import os

    _check_gains(gains)
    values = {name: np.asarray(v).tolist() for name, v in zip(ObserverGains._fields, gains, strict=True)}
    dtype = str(np.asarray(gains.k_vx).dtype)
    doc = dict(format="evjax-observer-gains", version=1, dtype=dtype, gains=values, meta=meta or {})
    path = os.fspath(path)
    with open(path, "w") as fh:
        json.dump(doc, fh, indent=2)
    return path


def load_gains(path, *, dtype=None) -> ObserverGains:
    """Read gains written by :func:`save_gains`.

    Args:
      path: the JSON file.
      dtype: floating dtype of the leaves; default the dtype stored in the
        file.

    Raises:
      ValueError: naming the file and the problem (not a gains file, a
        missing or unknown gain, a non-finite or out-of-range value).
    """
    import json
    import os

    path = os.fspath(path)
    with open(path) as fh:
        try:
            doc = json.load(fh)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not a JSON file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != "evjax-observer-gains":
        raise ValueError(f"{path}: not an evjax observer-gains file (no format 'evjax-observer-gains')")
    values = doc.get("gains", {})
    missing = [f for f in ObserverGains._fields if f not in values]
    unknown = [f for f in values if f not in ObserverGains._fields]
    if missing or unknown:
        raise ValueError(f"{path}: gains missing {missing}, unknown {unknown}")
    dtype = np.dtype(doc.get("dtype", "float32") if dtype is None else dtype)
    gains = ObserverGains(**{f: jnp.asarray(np.asarray(values[f], dtype)) for f in ObserverGains._fields})
    try:
        _check_gains(gains)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return gains


def _check_gains(gains):
    if not isinstance(gains, ObserverGains):
        raise TypeError(f"gains: expected ObserverGains, got {type(gains).__name__}")
    leaves = list(gains)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return
    for name, value in zip(ObserverGains._fields, leaves, strict=True):
        value = np.asarray(value)
        if not np.all(np.isfinite(value)):
            raise ValueError(f"gains.{name}: must be finite, got {value.tolist()}")
        positive = name in ("v_gate", "a_gate", "ax_gate", "f_gate", "tau_wheel", "v_lat")
        if positive and np.any(value <= 0):
            raise ValueError(f"gains.{name}: must be > 0, got {value.tolist()}")
        if not positive and name != "k_vy" and np.any(value < 0):
            raise ValueError(f"gains.{name}: must be >= 0, got {value.tolist()}")


def estimate(
    params: Params,
    gains: ObserverGains,
    meas: Log,
    *,
    config: ObserverConfig = ObserverConfig(),
    vx=None,
    vx0=None,
    vy0=None,
    return_state: bool = False,
):
    """Run the observer over a measurement log (one jitted ``lax.scan``).

    Differentiable with respect to ``gains`` (and ``params``, ``vx0``,
    ``vy0``); vmappable over ``meas`` (a batch of logs of one length) and
    over ``gains``. Gradients stay finite at standstill.

    Args:
      params: vehicle and tire parameters of the observer's model (the
        paper's: ``evjax.default_params("dugoff")``).
      gains: :class:`ObserverGains` (:func:`default_gains`).
      meas: :class:`~evjax.estimation.log.Log`, (T,) and (T, 4).
      config: static choices.
      vx: known longitudinal speed (T,) [m/s] (e.g. from a log's INS), in
        place of the longitudinal observer; needed when ``meas`` has no
        wheel speeds.
      vx0, vy0: initial estimates [m/s] (see :func:`initial_observer_state`).
      return_state: also return the final :class:`ObserverState`.

    Returns:
      :class:`Estimates` on the measurement grid (and the final state).

    Raises:
      ValueError, TypeError: malformed measurements, parameters or gains
        (checked before tracing when concrete), or no way to estimate vx.
    """
    validate_params(params)
    validate_log(meas)
    meas = meas.arrays()
    _check_gains(gains)
    if not isinstance(config, ObserverConfig):
        raise TypeError(f"config: expected ObserverConfig, got {type(config).__name__}")
    if meas.wheel_speed is None and vx is None:
        raise ValueError("meas.wheel_speed: None; the longitudinal observer needs wheel speeds, or pass vx")
    if vx is not None:
        vx = jnp.asarray(vx, jnp.result_type(meas.ax))
        if vx.shape != meas.time.shape:
            raise ValueError(f"vx: expected shape {meas.time.shape}, got {vx.shape}")
        if vx0 is None:
            vx0 = vx[0]
    state0 = initial_observer_state(params, meas, vx0=vx0, vy0=vy0)
    final, est = _estimate_jit(params, gains, meas, vx, state0, config)
    return (est, final) if return_state else est


# ----------------------------------------------------------------------------
# Errors against a simulated truth


def _wheel_truth(truth, name):
    return {
        "slip_ratio": truth.slip_ratio,
        "slip_angle": truth.slip_angle,
        "Fx": truth.Fx,
        "Fy": truth.Fy,
        "Fz": truth.Fz,
        "Fx_wheel": truth.Fx,
    }[name]


#: Signals of :func:`estimation_errors`: (name, unit).
ERROR_SIGNALS = (
    ("vx", "m/s"),
    ("vy", "m/s"),
    ("sideslip", "rad"),
    ("slip_ratio", "-"),
    ("slip_angle", "rad"),
    ("Fx", "N"),
    ("Fx_wheel", "N"),
    ("Fy", "N"),
    ("Fz", "N"),
)


#: Signals that are defined through the slips, so meaningless near standstill.
_SLIP_SIGNALS = ("sideslip", "slip_ratio", "slip_angle", "Fx", "Fy")


def estimation_errors(truth, est: Estimates, *, start: float = 0.0, min_speed: float = 1.0) -> dict:
    """RMSE and maximum absolute error of each estimated signal.

    Args:
      truth: a :class:`~evjax.Trajectory` on the estimates' time grid
        (:func:`evjax.estimation.sensors.truth_on_grid`).
      est: :class:`Estimates`.
      start: ignore samples before this time [s] (a warm-up).
      min_speed: the slip-defined signals (sideslip, slip ratios and
        angles, the slip-based forces Fx, Fy) are compared only where the
        true speed sqrt(vx^2 + vy^2) is at least this [m/s]: below it the
        slips are ratios of noise (the slip denominators' floor is
        eps_v = 0.5 m/s).

    Returns:
      ``{signal: dict(rmse=..., max=..., unit=..., per_wheel=[...])}``
      (``per_wheel`` for the (T, 4) signals: the RMSE of each wheel),
      signals of :data:`ERROR_SIGNALS` that ``est`` has.
    """
    time = np.asarray(est.time)
    speed = np.hypot(np.asarray(truth.vx, np.float64), np.asarray(truth.vy, np.float64))
    out = {}
    for name, unit in ERROR_SIGNALS:
        e_val = getattr(est, name)
        if e_val is None:
            continue
        keep = time >= start
        if name in _SLIP_SIGNALS:
            keep = keep & (speed >= min_speed)
        if not keep.any():
            continue
        if name == "sideslip":
            t_val = np.arctan2(np.asarray(truth.vy), np.asarray(truth.vx))
        elif name in ("vx", "vy"):
            t_val = np.asarray(getattr(truth, name))
        else:
            t_val = np.asarray(_wheel_truth(truth, name))
        err = (np.asarray(e_val, np.float64) - np.asarray(t_val, np.float64))[keep]
        row = dict(rmse=float(np.sqrt(np.mean(err**2))), max=float(np.max(np.abs(err))), unit=unit)
        if err.ndim == 2:
            row["per_wheel"] = [float(x) for x in np.sqrt(np.mean(err**2, axis=0))]
        out[name] = row
    return out


def format_errors(tables: dict[str, dict]) -> list[str]:
    """Lines of a table of :func:`estimation_errors` results, one column pair per estimator.

    Args:
      tables: ``{estimator name: estimation_errors(...)}``.
    """
    names = list(tables)
    head = f"{'signal':<12}{'unit':<6}" + "".join(f"{n + ' RMSE':>16}{n + ' max':>16}" for n in names)
    lines = [head, "-" * len(head)]
    signals = [s for s, _ in ERROR_SIGNALS if any(s in t for t in tables.values())]
    for s in signals:
        unit = next(t[s]["unit"] for t in tables.values() if s in t)
        cells = ""
        for n in names:
            row = tables[n].get(s)
            cells += f"{row['rmse']:>16.4g}{row['max']:>16.4g}" if row else f"{'-':>16}{'-':>16}"
        lines.append(f"{s:<12}{unit:<6}{cells}")
    return lines
