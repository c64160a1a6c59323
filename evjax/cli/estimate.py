"""``evjax estimate``: the observer and the EKF on a simulated manoeuvre, or on a log."""


from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from evjax.cli.common import (
    UsageError,
    all_finite,
    build_maneuver,
    car_line,
    check_maneuver,
    gains_dict,
    load_vehicle,
    num_steps,
    params_record,
    print_wrote,
    read_log_arg,
    road_note,
    write_run_json,
)

# ----------------------------------------------------------------------------
# Running the estimator (shared by 'estimate' and 'demo')


@dataclasses.dataclass(frozen=True)
class EstimateSettings:
    """What to estimate, as given on the command line (SI units).

    ``log`` set: run on that log file (``"mbds"``: the bundled real log)
    over ``[start, start + duration]``; otherwise simulate ``maneuver``
    for ``duration`` and measure it with noise ``noise`` (seed ``seed``).
    """

    maneuver: str = "paper"
    seed: int = 0
    noise: float = 1.0
    duration: float | None = None
    gains: str | None = None
    ekf: bool = True
    log: str | None = None
    start: float = 0.0
    filtered: bool = False
    params: str | None = None  # the vehicle file; None: the default car (a log's reader's car)
    mu: float | None = None  # the friction the observer assumes; None: see _observer_mu


#: Time step of the simulated truth in ``estimate`` [s] (the sensors sample every 10th step).
ESTIMATE_DT = 1e-3


def _load_gains_arg(path: str | None):
    """The observer gains of ``--gains`` (default gains when None), in JAX's default float."""
    import jax.numpy as jnp

    from evjax.estimation.observer import default_gains, load_gains

    if path is None:
        return default_gains()
    if not os.path.isfile(path):
        raise UsageError(f"--gains: {path}: no such file")
    try:
        return load_gains(path, dtype=jnp.asarray(0.0).dtype)
    except (ValueError, TypeError, OSError, UnicodeDecodeError) as exc:
        text = str(exc)
        raise UsageError(f"--gains: {text if text.startswith(path) else f'{path}: {text}'}") from None


def _observer_mu(s: EstimateSettings, road: dict, gains, reader_mu: float | None, *, on_log: bool):
    """The friction the observer assumes, and where it comes from, in this order:
    ``--mu``; on a log, the vehicle file's ``[road]`` mu (the road the car was
    fitted on); the ``--gains`` file's mu; on a log, its reader's (the bundled
    real log's :data:`~evjax.estimation.mbds.MBDS_ASSUMED_MU`); the default gains'."""
    if s.mu is not None:
        return s.mu, "--mu"
    if on_log and "mu" in road:
        return road["mu"], f"{s.params} [road]"
    if s.gains is not None:
        return float(gains.mu), f"gains {s.gains}"
    if on_log and reader_mu is not None:
        return reader_mu, "the bundled log's assumed friction"
    return float(gains.mu), "default gains"


def _log_report(log, lines, finite: bool) -> None:
    """Log ``lines`` indented, then a line saying so where the estimates are not ``finite``."""
    for line in lines:
        log("  " + line)
    if not finite:
        log("  NON-FINITE estimates")


def _finish(s, out_dir, files, kind, meta, t0, res, table, *, device=True, **extra) -> dict:
    """Write errors.json (``kind``, the settings, ``meta``, the wall time) and return the run's dict:
    the errors, the files, the wall time, the settings, ``extra`` and the error table."""
    meta = dict(meta, wall_s=time.perf_counter() - t0)
    files.append(write_run_json(os.path.join(out_dir, "errors.json"), files, kind, s, meta, device=device))
    wall_s = time.perf_counter() - t0
    return dict(errors=res["errors"], files=files, wall_s=wall_s, settings=s, **extra, table=table)


def run_estimate(s: EstimateSettings, out_dir: str, *, title: str | None = None, log=print) -> dict:
    """Run the estimators on a simulated manoeuvre or a log; write npz, JSON, plots.

    Every argument and file is checked before anything is compiled (a bad
    one raises :class:`UsageError` naming the option).

    Returns:
      ``dict(errors=..., files=[...], wall_s=..., settings=...,
      estimates=..., table=[lines])`` (and ``truth``, ``meas`` for a
      simulation, ``data`` for a log).
    """
    if s.log is not None:
        return _estimate_log(s, out_dir, title=title, log=log)
    return _estimate_simulated(s, out_dir, title=title, log=log)


def _estimate_simulated(s: EstimateSettings, out_dir: str, *, title=None, log=print) -> dict:
    import jax
    import jax.numpy as jnp

    from evjax.estimation import run_estimators, save_estimates, simulate_and_measure
    from evjax.estimation.observer import format_errors
    from evjax.estimation.plots import plot_estimates
    from evjax.estimation.sensors import SensorConfig, default_sensor_params
    from evjax.vehicle_file import tire_model_name, with_tire_model

    check_maneuver(s.maneuver)
    if s.duration is not None:
        num_steps(s.duration, ESTIMATE_DT)
    # The estimators' model is the car (Dugoff unless its file says otherwise);
    # the truth is the same car with the Magic Formula tire.
    car = load_vehicle(s.params)
    params = car.params
    gains = _load_gains_arg(s.gains)
    mu, mu_from = _observer_mu(s, car.road, gains, None, on_log=False)
    gains = gains._replace(mu=jnp.asarray(mu, gains.mu.dtype))
    truth_params = with_tire_model(params, "magic")
    man = build_maneuver(s.maneuver, dt=ESTIMATE_DT, duration=s.duration, seed=s.seed)
    sensors = SensorConfig()
    stride = round(sensors.dt / ESTIMATE_DT)
    if man.num_steps % stride or man.num_steps < 2 * stride:
        raise UsageError(
            f"--duration: {man.duration:g} s must be a whole number (>= 2) of the sensors' "
            f"{sensors.dt:g} s periods"
        )

    t0 = time.perf_counter()
    truth, meas = simulate_and_measure(
        man,
        jax.random.PRNGKey(s.seed),
        truth_params=truth_params,
        sensor_params=default_sensor_params().scale_noise(s.noise),
        sensor_config=sensors,
    )
    res = run_estimators(truth, meas, params=params, gains=gains, with_ekf=s.ekf)
    jax.block_until_ready((res["observer"], res["ekf"]))
    est_s = time.perf_counter() - t0
    estimates = {"observer": res["observer"]}
    if s.ekf:
        estimates["EKF"] = res["ekf"]

    os.makedirs(out_dir, exist_ok=True)
    files = [
        save_estimates(
            os.path.join(out_dir, "estimates.npz"),
            observer=res["observer"],
            ekf=res["ekf"],
            truth=truth,
            meas=meas,
        )
    ]
    files += plot_estimates(out_dir, estimates=estimates, truth=truth, meas=meas, title=title or s.maneuver)
    table = format_errors(res["errors"])
    finite = all_finite(res["observer"], res["ekf"])
    skipped = int(np.asarray(res["ekf_info"].status).sum()) if s.ekf else None
    log(
        f"{s.maneuver}: {man.duration:g} s, {car_line(s.params, params)}; truth: that car with the Magic "
        f"Formula tire (lag drive), sensors: defaults x {s.noise:g}, "
        f"seed {s.seed}; estimators: {tire_model_name(params.tire)} model, mu = {mu:g} ({mu_from}), gains "
        f"{'from ' + s.gains if s.gains else 'default'}; simulated and estimated in {est_s:.2f} s "
        f"(including compilation)"
    )
    note = road_note(s.params, car.road)
    skips = [f"EKF corrections skipped: {skipped}"] if skipped else []
    _log_report(log, ([note] if note else []) + table + skips, finite)
    meta = dict(
        duration=man.duration,
        samples=int(meas.time.shape[0]),
        truth="magic formula tire, lag drive",
        vehicle=params_record(s.params, params, car.road),
        errors=res["errors"],
        gains=gains_dict(gains),
        mu_source=mu_from,
        ekf_skipped_corrections=skipped,
        finite=bool(finite),
    )
    return _finish(
        s, out_dir, files, "simulated", meta, t0, res, table, estimates=estimates, truth=truth, meas=meas
    )


def _estimate_log(s: EstimateSettings, out_dir: str, *, title=None, log=print) -> dict:
    import jax
    import jax.numpy as jnp

    from evjax.estimation import log_references, run_on_log, save_estimates
    from evjax.estimation.observer import format_errors
    from evjax.estimation.plots import plot_sideslip

    gains = _load_gains_arg(s.gains)
    data, params, reader_mu = read_log_arg(s.log, start=s.start, duration=s.duration, filtered=s.filtered)
    notes = data.notes
    road = {}
    if s.params is not None:  # the user's car instead of the reader's
        car = load_vehicle(s.params)
        params, road = car.params, car.road
        notes = tuple(n for n in notes if not n.startswith(("car:", "tire:"))) + (car_line(s.params, params),)
    mu, mu_from = _observer_mu(s, road, gains, reader_mu, on_log=True)
    gains = gains._replace(mu=jnp.asarray(mu, gains.mu.dtype))
    reference = log_references(data)
    duration = float(data.time[-1] - data.time[0])
    name = os.path.basename(data.source)

    t0 = time.perf_counter()
    res = run_on_log(data, params, gains=gains, baseline=s.ekf)
    jax.block_until_ready((res["observer"], res["baseline"]))
    est_s = time.perf_counter() - t0
    obs, base, base_name = res["observer"], res["baseline"], res["baseline_name"]

    os.makedirs(out_dir, exist_ok=True)
    groups = dict(observer=obs, meas=data, ref=reference)
    if base is not None:
        groups["ekf" if base_name == "EKF" else "lkf"] = base
    files = [save_estimates(os.path.join(out_dir, "estimates.npz"), **groups)]
    beta = {"observer": obs.sideslip}
    if base is not None:
        beta[base_name] = base["sideslip"]
    if "sideslip" in reference:
        files += plot_sideslip(
            out_dir, data.time, reference["sideslip"], beta, title=title or f"{name}: sideslip"
        )
    table = format_errors(res["errors"])
    finite = all_finite(obs, base)
    used_mu = float(res["gains"].mu)
    log(
        f"log {name}: {duration:g} s from t = {float(data.time[0]):g} s, "
        f"{int(data.time.shape[0])} samples; "
        f"observer gains {'from ' + s.gains if s.gains else 'default'}, "
        f"mu = {used_mu:g} ({mu_from}); estimated in {est_s:.2f} s (including compilation)"
    )
    sideslip = [
        f"{name} sideslip: RMSE {np.rad2deg(e['sideslip']['rmse']):.3f} deg, "
        f"max {np.rad2deg(e['sideslip']['max']):.3f} deg"
        for name, e in res["errors"].items()
        if "sideslip" in e
    ]
    _log_report(log, [*notes, *table, *sideslip], finite)
    meta = dict(
        log=name,
        duration=duration,
        samples=int(data.time.shape[0]),
        notes=list(notes),
        vehicle=params_record(s.params, params, road),
        mu_source=mu_from,
        errors=res["errors"],
        baseline=base_name,
        gains=gains_dict(res["gains"]),
        linear_kf_noise=None
        if res["lkf_noise"] is None
        else {k: np.asarray(v).tolist() for k, v in res["lkf_noise"]._asdict().items()},
        finite=bool(finite),
    )
    estimates = dict(observer=obs, baseline=base)
    return _finish(
        s, out_dir, files, "log", meta, t0, res, table, device=False, estimates=estimates, data=data
    )


def cmd_estimate(args) -> int:
    if args.log is not None:
        if args.maneuver is not None:
            raise UsageError("--log: give a log or a --maneuver to simulate, not both")
        for option, value in (("--seed", args.seed), ("--noise", args.noise)):
            if value is not None:
                raise UsageError(f"{option}: only for a simulated manoeuvre, not with --log")
        name = "log_" + (args.log if args.log == "mbds" else os.path.splitext(os.path.basename(args.log))[0])
    else:
        for option, value in (("--start", args.start), ("--filtered", args.filtered or None)):
            if value is not None:
                raise UsageError(f"{option}: only with --log")
        name = args.maneuver or "paper"
    s = EstimateSettings(
        maneuver=args.maneuver or "paper",
        seed=0 if args.seed is None else args.seed,
        noise=1.0 if args.noise is None else args.noise,
        duration=args.duration,
        gains=args.gains,
        ekf=args.ekf,
        log=args.log,
        start=0.0 if args.start is None else args.start,
        filtered=args.filtered,
        params=args.params,
        mu=args.mu,
    )
    out_dir = args.out or os.path.join("evjax_out", "estimate", name)
    result = run_estimate(s, out_dir)
    print_wrote(result["files"], out_dir)
    return 0
