"""``evjax fit``: tire and vehicle parameters fitted to logs."""


from __future__ import annotations

import dataclasses
import os

import numpy as np

from evjax.cli.common import (
    UsageError,
    load_vehicle,
    params_record,
    pick,
    print_progress,
    print_wrote,
    write_json,
)


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """What ``evjax fit`` fits, as given on the command line (SI units)."""

    logs: tuple[str, ...]
    free: str = "cx,cy,mu"
    segment: float = 1.0
    optimizer: str = "lm"
    steps: int = 100
    loss: str = "l2"
    lateral: bool = False
    mu: float | None = None  # None: the --params file's [road] mu, else DEFAULT_MU
    mask_missing: bool = False
    start: float | None = None
    duration: float | None = None
    uncertainty: bool = True
    params: str | None = None  # the vehicle file; None: the default car (the logged car for 'mbds')
    tire: str | None = None  # the fit's tire model; None: the car's (the file's, else Dugoff)


#: The road friction of the logs where neither ``--mu`` nor the vehicle file's ``[road]`` gives one.
DEFAULT_MU = 0.9


def _without_source(message: str, *sources) -> str:
    """``message`` without a leading ``"SOURCE: "`` (the reader's own naming of
    the file), so that the command names the file once."""
    for source in sources:
        if source and message.startswith(f"{source}: "):
            return message[len(source) + 2:]
    return message


def _read_fit_logs(s: FitSettings):
    """The logs of ``s`` (and the base parameters: the logged car's for 'mbds')."""
    from evjax.estimation.log import LogError, read_log
    from evjax.estimation.mbds import mbds_params, read_mbds_log
    from evjax.params import default_params
    from evjax.vehicle_file import with_tire_model
    from identification.reference import EXAMPLE_LOG_PATH

    logs, params = [], None
    for name in s.logs:
        path = None
        try:
            if name == "mbds":
                if not s.lateral:
                    raise UsageError(
                        "LOG mbds: the bundled real log has no wheel speeds or torques; add --lateral"
                    )
                logs.append(read_mbds_log())
                params = mbds_params()
                continue
            path = EXAMPLE_LOG_PATH if name == "example" else name
            logs.append(read_log(path, mask_missing=s.mask_missing, require_wheels=not s.lateral))
        except (LogError, FileNotFoundError) as exc:
            raise UsageError(f"LOG {name}: {_without_source(str(exc), name, path)}") from None
    out = []
    for log in logs:
        k0 = 0 if s.start is None else int(round(s.start / log.dt))
        k1 = None if s.duration is None else k0 + int(round(s.duration / log.dt))
        if k0 >= log.num_samples - 1:
            raise UsageError(f"--start: {s.start:g} s is past the end of {log.source} ({log.duration:g} s)")
        out.append(log.slice(k0, k1) if (k0 or k1 is not None) else log)
    car = None
    if s.params is not None:  # the user's car, whatever the logs
        car = load_vehicle(s.params)
        params = car.params
    params = params if params is not None else default_params("dugoff")
    if s.tire is not None:
        params = with_tire_model(params, s.tire)
    return out, params, car


def run_fit(s: FitSettings, out_dir: str, *, log=print, progress=print_progress) -> dict:
    """Fit ``s.free`` to the logs; print the table; write fit.json and plots to ``out_dir``.

    Returns:
      ``dict(result=FitResult, files=[...], errors=..., settings=...)``.
    """
    from identification.excitation import excitation, excitation_lines
    from identification.fit import (
        FitConfig,
        check_free_for_tire,
        fit,
        plot_fit,
        prediction_errors,
        tire_model_of,
    )

    try:
        config = FitConfig(**pick(s, "free", "segment", "optimizer", "steps", "loss", lateral_only="lateral"))
    except ValueError as exc:
        msg = str(exc)
        option = "--free" if msg.startswith("free") else "--segment" if "segment" in msg else "--steps"
        raise UsageError(f"{option}: {msg}") from None
    if s.tire is not None:  # a name of the other model is refused before any log is read
        try:
            check_free_for_tire(config.free, s.tire)
        except ValueError as exc:
            raise UsageError(f"--free: {exc} (--tire {s.tire})") from None
    logs, params, car = _read_fit_logs(s)
    tire = tire_model_of(params)
    try:
        check_free_for_tire(config.free, tire)
    except ValueError as exc:
        where = f"{s.params} [tire] model" if s.params is not None else "the default car"
        raise UsageError(f"--free: {exc} ({where}; --tire magic fits the Magic Formula)") from None
    road = car.road if car is not None else {}
    if s.mu is not None:
        mu, mu_from = s.mu, "--mu"
    elif "mu" in road:
        mu, mu_from = road["mu"], f"{s.params} [road]"
    else:
        mu, mu_from = DEFAULT_MU, "default"
    samples = sum(g.num_samples for g in logs)
    log(
        f"fit: {len(logs)} log(s), {samples} samples at {logs[0].dt:g} s; free {', '.join(config.free)}; "
        f"{'lateral-only' if s.lateral else 'full'} model, {tire} tire, segments of {s.segment:g} s, "
        f"{s.optimizer}, "
        f"{s.loss} loss, at most {s.steps} iterations; road mu {mu:g} ({mu_from}"
        + (", the start" if "mu" in config.free else ", held") + ")"
    )
    try:
        result = fit(logs, params, mu=mu, config=config, uncertainty=s.uncertainty, progress=progress)
    except ValueError as exc:
        raise UsageError(f"LOG: {exc}") from None
    for line in result.table():
        log("  " + line)
    log(
        f"  loss {result.loss_start:.6g} -> {result.loss_final:.6g} in {result.iterations} iterations "
        f"({result.reason}; {result.wall_s:.1f} s including compilation)"
    )
    for note in result.problem.notes:
        log(f"  note: {note}")
    for w in result.uncertainty.warnings if result.uncertainty is not None else ():
        log(f"  warning: {w}")
    before = prediction_errors(logs, params, mu=mu, config=config)
    after = prediction_errors(logs, result.params, mu=result.mu, config=config)
    for sig, rms in after["rms"].items():
        log(f"  RMS error {sig}: start {before['rms'][sig]:.4g}, fitted {rms:.4g}")
    excited = excitation(result.problem, result.values, result.q, result.mu)
    for line in excitation_lines(excited):
        log(f"  excitation: {line}")
    os.makedirs(out_dir, exist_ok=True)
    meta = dict(
        result.to_json(), settings=dataclasses.asdict(s), rms_start=before["rms"], rms_fitted=after["rms"],
        tire=tire, excitation=excited,
    )
    meta["vehicle"] = params_record(s.params, params, road)
    meta["mu"], meta["mu_source"] = float(result.mu), mu_from
    files = plot_fit(result, out_dir)
    preset = car.preset if car is not None else "mbds" if s.logs == ("mbds",) else "default"
    files.append(_write_fitted_params(os.path.join(out_dir, "params.toml"), s, result, preset, mu_from))
    files.append(write_json(os.path.join(out_dir, "fit.json"), meta, files))
    return dict(result=result, files=files, errors=dict(start=before, fitted=after), settings=s)


def _write_fitted_params(path: str, s: FitSettings, result, preset: str, mu_from: str) -> str:
    """The car with the fitted values in place (a vehicle file of ``preset``), each
    fitted value's start and standard error in its comment; the road friction, fitted
    or held, in its ``[road]`` table, so that ``estimate --params`` assumes it."""
    from evjax.vehicle_file import write_vehicle_file
    from identification.fit import PARAMETERS

    se = dict(zip(result.uncertainty.names, result.uncertainty.se, strict=True)) if result.uncertainty else {}
    comments: dict[str, list[str]] = {}
    header = [f"evjax fit of {', '.join(s.logs)}: the input car ({s.params or 'the default car'}) "
              "with the fitted values in place"]
    for name, value, start in zip(result.names, result.values, result.start, strict=True):
        spec = PARAMETERS[name]
        text = f"{name} fitted {value:.6g}" + (f" +- {se[name]:.3g} (1 SE)" if name in se else "") + \
            f", start {start:.6g}"
        key = "road.mu" if spec.group == "road" else f"{spec.group}.{spec.field}"
        comments.setdefault(key, []).append(text)
    if "mu" not in result.names:
        comments["road.mu"] = [f"held at {result.mu:.6g} ({mu_from}), not fitted"]
    return write_vehicle_file(path, result.params, comments={k: "; ".join(v) for k, v in comments.items()},
                              header=tuple(header), preset=preset,
                              road={"mu": np.asarray(result.mu, result.params.vehicle.m.dtype)})


def cmd_fit(args) -> int:
    names = ("free", "segment", "optimizer", "steps", "loss", "lateral", "mu", "mask_missing", "start",
             "duration", "params", "tire")
    s = FitSettings(logs=tuple(args.logs), **pick(args, *names))
    result = run_fit(s, args.out)
    print_wrote(result["files"], args.out)
    return 0
