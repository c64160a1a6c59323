"""End-to-end estimation runs: simulate the truth, measure it, estimate, compare.

The glue shared by ``evjax estimate``, the demo and the experiments. The
truth is simulated with the Magic Formula tire (MODEL.md section 5: the
richer tire) and measured with noise (:mod:`evjax.estimation.sensors`), while the
observer and the EKF use the paper's Dugoff model, so the errors are not
those of a model estimating itself. Frames and signs: MODEL.md section 1.

Logs: :func:`run_on_log` takes a :class:`~evjax.estimation.log.Log` from any
reader (:func:`evjax.estimation.log.read_log`, :func:`evjax.estimation.mbds.read_mbds_log`) and
compares the observer and a Kalman-filter baseline with the log's measured
references (:func:`reference_errors`). :func:`save_estimates` writes the
signals of a run to one ``.npz``.
"""

from __future__ import annotations

import os

import jax.numpy as jnp
import numpy as np

from evjax.estimation.ekf import EKFNoise, LinearKFNoise, default_ekf_noise, ekf, linear_kf
from evjax.estimation.log import SIGNAL_FIELDS, Log, validate_log
from evjax.estimation.observer import ERROR_SIGNALS, ObserverGains, default_gains, estimate, estimation_errors
from evjax.estimation.sensors import SensorConfig, SensorParams, default_sensor_params, measure
from evjax.maneuvers.signals import Maneuver
from evjax.params import Params, default_params
from evjax.simulator import SimConfig, simulate


def simulate_and_measure(maneuver: Maneuver, key, *, truth_params: Params | None = None,
                         sensor_params: SensorParams | None = None,
                         sensor_config: SensorConfig = SensorConfig(), drive: str = "lag"):  # noqa: B008 (frozen)
    """Simulate a manoeuvre and measure it.

    The rollout keeps one sample per measurement period (``output_stride
    = sensor_config.dt / maneuver.dt``), so the truth returned is on the
    measurement grid.

    Args:
      maneuver: the manoeuvre (its ``dt`` must divide ``sensor_config.dt``).
      key: PRNG key of the sensor noise.
      truth_params: parameters of the truth; default
        ``default_params("magic")``.
      sensor_params: default :func:`~evjax.estimation.sensors.default_sensor_params`.
      sensor_config: sampling configuration.
      drive: the simulator's drive fidelity.

    Returns:
      ``(truth, meas)``: a :class:`~evjax.Trajectory` and
      :class:`~evjax.estimation.log.Log` on one grid.
    """
    if truth_params is None:
        truth_params = default_params("magic")
    if sensor_params is None:
        sensor_params = default_sensor_params()
    ratio = sensor_config.dt / maneuver.dt
    stride = round(ratio)
    if stride < 1 or abs(ratio - stride) > 1e-6 * ratio or maneuver.num_steps % stride:
        raise ValueError(
            f"maneuver.dt: {maneuver.dt:g} s must divide the sensor period {sensor_config.dt:g} s "
            f"and the {maneuver.num_steps} steps must be a multiple of {stride}"
        )
    traj = simulate(truth_params, maneuver, SimConfig(drive=drive, output_stride=stride))
    # The rollout is already on the measurement grid: stride 1 in measure().
    meas = measure(key, traj, sensor_params, config=sensor_config, dt_sim=sensor_config.dt)
    return traj, meas


def run_estimators(truth, meas, *, params: Params | None = None, gains: ObserverGains | None = None,
                   noise: EKFNoise | None = None, with_ekf: bool = True, start: float = 0.0,
                   vx0=None, vy0=None) -> dict:
    """Run the observer (and the EKF) on measurements and compare with the truth.

    Args:
      truth: the trajectory on the measurement grid, or None (no errors).
      meas: the measurements.
      params: the estimators' model; default ``default_params("dugoff")``.
      gains: observer gains; default :func:`~evjax.estimation.observer.default_gains`.
      noise: EKF noise; default :func:`~evjax.estimation.ekf.default_ekf_noise`.
      with_ekf: also run the EKF.
      start: warm-up excluded from the errors [s].
      vx0, vy0: initial estimates (both estimators) [m/s].

    Returns:
      ``dict(observer=Estimates, ekf=Estimates or None, ekf_info=...,
      errors={"observer": ..., "EKF": ...})`` (errors only with a truth).
    """
    params = default_params("dugoff") if params is None else params
    gains = default_gains() if gains is None else gains
    noise = default_ekf_noise() if noise is None else noise
    obs = estimate(params, gains, meas, vx0=vx0, vy0=vy0)
    out = dict(observer=obs, ekf=None, ekf_info=None, errors={})
    if with_ekf:
        out["ekf"], out["ekf_info"] = ekf(params, noise, meas, vx0=vx0, vy0=vy0)
    if truth is not None:
        out["errors"]["observer"] = estimation_errors(truth, obs, start=start)
        if with_ekf:
            out["errors"]["EKF"] = estimation_errors(truth, out["ekf"], start=start)
    return out


# ----------------------------------------------------------------------------
# Logs and their reference signals


def linear_kf_noise_from_log(meas: Log, *, cutoff_hz: float = 12.5, steer_factor: float = 1000.0,
                             p0: float = 100.0) -> LinearKFNoise:
    """Noise of :func:`~evjax.estimation.ekf.linear_kf` tuned as the log's source tuned theirs.

    The study that published the bundled log (``BetaStanfordLinear.m``)
    takes each measurement's noise as the standard deviation of its
    content above 12.5 Hz (a high-pass at 0.25 of the 50 Hz Nyquist
    frequency), the process noise as ``steer_factor`` = 1000 times that of
    the steer angle (entering through the steer input), and P0 = 1e4 I
    (``p0`` = 100). The high-pass here is an ideal one (FFT mask).

    Args:
      meas: the log's measurements (steer, yaw rate, ay are read).
      cutoff_hz: high-pass cut-off [Hz].
      steer_factor: process noise over the steer's measurement noise [-].
      p0: initial standard deviation of beta and r [rad, rad/s].
    """
    t = np.asarray(meas.time, np.float64)
    dt = float(np.mean(np.diff(t)))

    def high_std(x):
        x = np.asarray(x, np.float64)
        spec = np.fft.rfft(x - x.mean())
        spec[np.fft.rfftfreq(len(x), dt) < cutoff_hz] = 0.0
        return float(np.std(np.fft.irfft(spec, len(x))))

    dtype = jnp.result_type(meas.ay)
    s_ay, s_r, s_d = high_std(meas.ay), high_std(meas.yaw_rate), high_std(meas.steer)
    # Floors keep the filter defined on a noise-free log.
    return LinearKFNoise(q_steer=jnp.asarray(max(steer_factor * s_d, 1e-6), dtype),
                         r_ay=jnp.asarray(max(s_ay, 1e-3), dtype), r_yaw=jnp.asarray(max(s_r, 1e-5), dtype),
                         p0=jnp.asarray([p0, p0], dtype))


def reference_errors(reference: dict, estimates: dict, *, time=None, start: float = 0.0,
                     min_speed: float = 1.0) -> dict:
    """RMSE and maximum absolute error of estimated signals against measured references.

    Args:
      reference: ``{signal: (T,)}`` measured values (``vx``, ``vy``,
        ``sideslip``, ...; units of :data:`~evjax.estimation.observer.ERROR_SIGNALS`).
      estimates: ``{signal: (T,)}`` estimates on the same grid; signals
        without a reference are skipped.
      time: (T,) [s], needed with ``start``.
      start: ignore samples before ``time[0] + start`` [s].
      min_speed: where the reference has ``vx`` (and ``vy``), the sideslip
        is compared only where that speed is at least this [m/s].

    Returns:
      ``{signal: dict(rmse=..., max=..., unit=..., samples=...)}`` (the
      layout of :func:`~evjax.estimation.observer.estimation_errors`).
    """
    units = dict(ERROR_SIGNALS)
    out = {}
    for name, est in estimates.items():
        if name not in reference or est is None:
            continue
        ref = np.asarray(reference[name], np.float64)
        err = np.asarray(est, np.float64) - ref
        keep = np.ones(err.shape[0], bool)
        if start and time is not None:
            t = np.asarray(time, np.float64)
            keep &= t >= t[0] + start
        if name == "sideslip" and "vx" in reference:
            speed = np.hypot(np.asarray(reference["vx"], np.float64),
                             np.asarray(reference.get("vy", 0.0 * ref), np.float64))
            keep &= speed >= min_speed
        if not keep.any():
            continue
        e = err[keep]
        out[name] = dict(rmse=float(np.sqrt(np.mean(e**2))), max=float(np.max(np.abs(e))),
                         unit=units.get(name, "-"), samples=int(keep.sum()))
    return out


#: Name of the baseline in the tables: the EKF on logs with wheel speeds, else the linear KF.
LINEAR_KF = "linear KF"


def log_references(log: Log) -> dict:
    """The log's measured references of estimated signals, ``{name: (T,)}``.

    ``vx`` and ``vy`` where the log has them, and ``sideslip``: the extra
    column of that name where there is one (e.g. an INS's own sideslip),
    else atan2(vy, vx) where the log has both velocities.
    """
    ref = {name: np.asarray(getattr(log, name), np.float64) for name in ("vx", "vy")
           if getattr(log, name) is not None}
    if "sideslip" in log.extra:
        ref["sideslip"] = np.asarray(log.extra["sideslip"], np.float64)
    elif "vx" in ref and "vy" in ref:
        ref["sideslip"] = np.arctan2(ref["vy"], ref["vx"])
    return ref


def known_speed(log: Log):
    """The known vx of a log for the estimators: its ``vx`` where it has no
    wheel speeds (the lateral observer runs at it), else None (the
    longitudinal observer estimates vx, and a logged vx is a reference)."""
    return log.vx if log.wheel_speed is None else None


def run_on_log(log: Log, params: Params, *, mu: float | None = None, gains: ObserverGains | None = None,
               baseline: bool = True, lkf_noise: LinearKFNoise | None = None,
               ekf_noise: EKFNoise | None = None, start: float = 0.0) -> dict:
    """Run the observer and a Kalman-filter baseline on a log, compare with its references.

    The observer is :func:`~evjax.estimation.observer.estimate`, at the
    log's vx where it has no wheel speeds (:func:`known_speed`: the lateral
    observer only). The baseline on the same measurements is the EKF where
    the log has wheel speeds, else the linear single-track KF
    (:func:`~evjax.estimation.ekf.linear_kf`, at the known vx, floored at 1
    m/s; its noise by default :func:`linear_kf_noise_from_log`). The
    references are :func:`log_references`.

    Args:
      log: a :class:`~evjax.estimation.log.Log`, cast to the dtype of ``params``.
      params: the estimators' model of the logged car.
      mu: the friction the observer assumes (its gains' ``mu``), or None.
      gains: observer gains; default :func:`~evjax.estimation.observer.default_gains`
        with ``mu`` where given.
      baseline: also run the baseline.
      lkf_noise, ekf_noise: the baselines' noise (defaults above and
        :func:`~evjax.estimation.ekf.default_ekf_noise`).
      start: warm-up excluded from the errors [s].

    Returns:
      ``dict(observer=Estimates, baseline={signal: (T,)} or None,
      baseline_name=..., errors={"observer": ..., name: ...}, gains=...,
      lkf_noise=...)``.
    """
    validate_log(log, name="log")
    reference = log_references(log)
    meas = log.arrays(jnp.result_type(params.vehicle.m))
    vx_known = known_speed(meas)
    if gains is None:
        gains = default_gains()
        if mu is not None:
            gains = gains._replace(mu=jnp.asarray(mu, gains.mu.dtype))
    obs = estimate(params, gains, meas, vx=vx_known)
    out = dict(observer=obs, baseline=None, baseline_name=None, errors={}, gains=gains, lkf_noise=None)
    # A known vx is an input, not an estimate: not compared.
    fields = ("vy", "sideslip") if vx_known is not None else ("vx", "vy", "sideslip")
    time = meas.time
    out["errors"]["observer"] = reference_errors(reference, {f: getattr(obs, f) for f in fields},
                                                 time=time, start=start)
    if baseline:
        if vx_known is None:
            est, _ = ekf(params, default_ekf_noise() if ekf_noise is None else ekf_noise, meas)
            out["baseline"] = {f: getattr(est, f) for f in fields + ("yaw_rate",)}
            out["baseline_name"] = "EKF"
        else:
            noise = linear_kf_noise_from_log(meas) if lkf_noise is None else lkf_noise
            vx = jnp.maximum(vx_known, 1.0)
            beta, r, _ = linear_kf(params, noise, meas, vx)
            out["baseline"] = dict(sideslip=beta, yaw_rate=r, vy=vx * jnp.tan(beta))
            out["baseline_name"], out["lkf_noise"] = LINEAR_KF, noise
        if out["baseline"] is not None:
            out["errors"][out["baseline_name"]] = reference_errors(reference, out["baseline"], time=time,
                                                                   start=start)
    return out


# ----------------------------------------------------------------------------
# Writing estimates


def save_estimates(path, **groups) -> str:
    """Write groups of signals to one ``.npz``, keys ``<group>_<field>``.

    Args:
      path: the file (``.npz`` is appended if missing).
      groups: ``name=`` (a name without underscores: ``observer``, ``ekf``,
        ``lkf``, ``truth``, ``meas``, ``ref``) a NamedTuple (``Estimates``,
        ``Trajectory``, ``Log``), a dict of arrays, or None
        (skipped); fields that are None are skipped.

    Returns:
      The path written. :func:`load_estimates` reads it back.
    """
    arrays = {}
    for group, value in groups.items():
        if "_" in group:
            raise ValueError(f"groups: name {group!r} has an underscore (it separates group and field)")
        if value is None:
            continue
        if isinstance(value, Log):  # its signals
            items = [(f, getattr(value, f)) for f in SIGNAL_FIELDS]
        else:
            items = value._asdict().items() if hasattr(value, "_asdict") else dict(value).items()
        for field, a in items:
            if a is not None:
                arrays[f"{group}_{field}"] = np.asarray(a)
    path = os.fspath(path)
    if not path.endswith(".npz"):
        path += ".npz"
    np.savez(path, **arrays)
    return path


def load_estimates(path) -> dict[str, dict[str, np.ndarray]]:
    """``{group: {field: array}}`` from a file written by :func:`save_estimates`."""
    with np.load(os.fspath(path), allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    out: dict[str, dict[str, np.ndarray]] = {}
    for key, a in arrays.items():
        group, _, field = key.partition("_")
        out.setdefault(group, {})[field] = a
    return out
