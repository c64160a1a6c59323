"""End-to-end estimation runs: simulate the truth, measure it, estimate, compare.

The glue shared by ``evjax estimate``, the demo and the experiments. The
truth is simulated with the Magic Formula tire (MODEL.md section 5: the
richer tire) and measured with noise (:mod:`evjax.sensors`), while the
observer and the EKF use the paper's Dugoff model, so the errors are not
those of a model estimating itself. Frames and signs: MODEL.md section 1.
"""

from __future__ import annotations

from evjax.ekf import EKFNoise, default_ekf_noise, ekf
from evjax.maneuver import Maneuver
from evjax.observer import ObserverGains, default_gains, estimate, estimation_errors
from evjax.params import Params, default_params
from evjax.sensors import SensorConfig, SensorParams, default_sensor_params, measure
from evjax.simulator import SimConfig, simulate


def simulate_and_measure(maneuver: Maneuver, key, *, truth_params: Params | None = None,
                         sensor_params: SensorParams | None = None,
                         sensor_config: SensorConfig = SensorConfig(), drive: str = "lag"):
    """Simulate a manoeuvre and measure it.

    The rollout keeps one sample per measurement period (``output_stride
    = sensor_config.dt / maneuver.dt``), so the truth returned is on the
    measurement grid.

    Args:
      maneuver: the manoeuvre (its ``dt`` must divide ``sensor_config.dt``).
      key: PRNG key of the sensor noise.
      truth_params: parameters of the truth; default
        ``default_params("magic")``.
      sensor_params: default :func:`~evjax.sensors.default_sensor_params`.
      sensor_config: sampling configuration.
      drive: the simulator's drive fidelity.

    Returns:
      ``(truth, meas)``: a :class:`~evjax.Trajectory` and
      :class:`~evjax.sensors.Measurements` on one grid.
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
      gains: observer gains; default :func:`~evjax.observer.default_gains`.
      noise: EKF noise; default :func:`~evjax.ekf.default_ekf_noise`.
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
