"""``evjax tune``: the observer's gains by gradient descent on random manoeuvres, or on a log."""


from __future__ import annotations

import json
import os

import numpy as np

from evjax.cli.common import (
    UsageError,
    load_vehicle,
    params_record,
    pick,
    print_progress,
    print_wrote,
    read_log_arg,
    road_note,
)

#: TuneConfig fields named in its ValueErrors -> the options that set them.
_TUNE_OPTIONS = dict(
    manoeuvres="--manoeuvres",
    steps="--steps",
    duration="--duration",
    seed="--seed",
    free="--free",
    learning_rate="--lr",
    paper_duration="--paper-duration",
)


def tune_config(**kwargs):
    """An :class:`identification.tuning.TuneConfig`; its ValueErrors as UsageErrors naming the option."""
    from identification.tuning import TuneConfig

    try:
        return TuneConfig(**kwargs)
    except ValueError as exc:
        field, _, rest = str(exc).partition(":")
        raise UsageError(f"{_TUNE_OPTIONS.get(field, field)}:{rest}") from None


def _load_init(init_path: str | None, free):
    """The start gains of ``--init`` (None: default), checked for tuning ``free``."""
    from evjax.estimation.observer import load_gains
    from identification import tuning

    if init_path is None:
        return None
    try:
        init = load_gains(init_path)
    except (OSError, ValueError) as exc:
        raise UsageError(f"--init: {exc}") from None
    try:
        tuning.check_gains(init, free)
    except ValueError as exc:
        raise UsageError(f"--init: {exc}") from None
    return init


#: Options of the simulated tuning that a log's tuning has no use for.
SIMULATION_ONLY = ("manoeuvres", "seed", "lr", "paper_duration", "one_kernel_loops")


def run_tune_log(args, out_dir: str, *, log=print, progress=print_progress) -> dict:
    """Tune the observer's gains to the reference of ``--log``
    (:func:`identification.log_tuning.tune_on_log`) for the car of ``--params``
    (default the log's reader's car); write gains.json, tune.json and sideslip.png."""
    import jax.numpy as jnp

    from evjax.estimation import run_on_log
    from evjax.estimation.observer import default_gains, save_gains
    from evjax.estimation.plots import plot_sideslip
    from evjax.vehicle_file import params_to_dict
    from identification.log_tuning import LATERAL_FREE, tune_on_log
    from identification.tuning import DEFAULT_FREE, gain_properties

    for name in SIMULATION_ONLY:
        if getattr(args, name, None) is not None:
            option = "--" + name.replace("_", "-")
            raise UsageError(f"{option}: only for tuning on simulated manoeuvres, not with --log")
    data, params, reader_mu = read_log_arg(args.log, start=args.start or 0.0, duration=args.duration)
    road, mu_from = {}, "the default gains"
    if args.params is not None:
        car = load_vehicle(args.params)
        params, road = car.params, car.road
    free = args.free or ",".join(LATERAL_FREE if data.wheel_speed is None else DEFAULT_FREE)
    try:
        gain_properties(free)
    except ValueError as exc:
        raise UsageError(f"--{exc}") from None
    init = _load_init(args.init, free)
    gains = init if init is not None else default_gains()
    if "mu" in road:
        gains, mu_from = gains._replace(mu=jnp.asarray(road["mu"], gains.mu.dtype)), f"{args.params} [road]"
    elif init is not None:
        mu_from = f"--init {args.init}"
    elif reader_mu is not None:
        gains = gains._replace(mu=jnp.asarray(reader_mu, gains.mu.dtype))
        mu_from = "the bundled log's assumed"
    name = os.path.basename(data.source)
    log(f"tune on log {name}: {data.duration:g} s from t = {float(data.time[0]):g} s, "
        f"{data.num_samples} samples; free {free}; mu = {float(gains.mu):g} ({mu_from}); "
        f"L-BFGS, at most {args.steps} iterations")
    try:
        result = tune_on_log(data, params, gains=gains, free=free, steps=args.steps, progress=progress)
    except ValueError as exc:
        raise UsageError(f"--log: {exc}") from None
    unit, k = ("deg", np.rad2deg(1.0)) if result.signal == "sideslip" else ("m/s", 1.0)
    log(f"  {result.signal} RMSE on this window: {k * result.rmse_before:.4g} -> {k * result.rmse_after:.4g} "
        f"{unit} in {result.iterations} iterations ({result.reason}; {result.wall_s:.1f} s including "
        "compilation)")
    for g in result.free:
        before, after = float(getattr(result.start_gains, g)), float(getattr(result.gains, g))
        log(f"  {g:<12} {before:>10.4g} -> {after:.4g}")

    os.makedirs(out_dir, exist_ok=True)
    meta = dict(obtained_by="evjax tune --log (identification.log_tuning.tune_on_log)", log=data.source,
                window=[float(data.time[0]), float(data.time[-1])], mu_source=mu_from,
                vehicle=params_record(args.params, params, road) if args.params else
                dict(file=None, values=params_to_dict(params)), result=result.to_json())
    files = [save_gains(os.path.join(out_dir, "gains.json"), result.gains, meta=meta)]
    path = os.path.join(out_dir, "tune.json")
    with open(path, "w") as fh:
        json.dump(dict(kind="log") | meta, fh, indent=2, default=str)
    files.append(path)
    if result.signal == "sideslip":
        from evjax.estimation import log_references

        before = run_on_log(data, params, gains=result.start_gains, baseline=False)["observer"].sideslip
        after = run_on_log(data, params, gains=result.gains, baseline=False)["observer"].sideslip
        files += plot_sideslip(out_dir, data.time, log_references(data)["sideslip"],
                               {"start gains": before, "tuned gains": after}, title=f"{name}: sideslip")
    return dict(result=result, files=files)


def run_tune(config, out_dir: str, *, init_path: str | None = None, params_path: str | None = None,
             log=print) -> dict:
    """Tune the observer's gains (:func:`identification.tuning.run`) for the car of
    ``params_path`` (default the default car); write its three files, the car in tune.json."""

    from identification import tuning

    init = _load_init(init_path, config.free)
    car = load_vehicle(params_path)
    params = car.params
    note = road_note(params_path, car.road)
    if note:
        log(note)
    meta = dict(vehicle=params_record(params_path, params, car.road))
    return tuning.run(config, out_dir, init=init, params=params, meta=meta, log=log)


def cmd_tune(args) -> int:
    if args.log is not None:
        result = run_tune_log(args, args.out)
        print_wrote(result["files"], args.out)
        return 0
    if args.start is not None:
        raise UsageError("--start: only with --log")
    kwargs = pick(args, "manoeuvres", "steps", "duration", "seed", "paper_duration", learning_rate="lr")
    kwargs = {k: v for k, v in kwargs.items() if v is not None}  # None: TuneConfig's default
    if args.free is not None:
        kwargs["free"] = args.free
    result = run_tune(tune_config(**kwargs), args.out, init_path=args.init, params_path=args.params)
    print_wrote(result["files"], args.out)
    return 0
