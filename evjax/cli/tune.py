"""``evjax tune``: the observer's gains by gradient descent on random manoeuvres."""


from __future__ import annotations

from evjax.cli.common import UsageError, load_vehicle, params_record, pick, print_wrote, road_note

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


def run_tune(config, out_dir: str, *, init_path: str | None = None, params_path: str | None = None,
             log=print) -> dict:
    """Tune the observer's gains (:func:`identification.tuning.run`) for the car of
    ``params_path`` (default the default car); write its three files, the car in tune.json."""

    from evjax.estimation.observer import load_gains
    from identification import tuning

    init = None
    if init_path is not None:
        try:
            init = load_gains(init_path)
        except (OSError, ValueError) as exc:
            raise UsageError(f"--init: {exc}") from None
        try:
            tuning.check_gains(init, config.free)
        except ValueError as exc:
            raise UsageError(f"--init: {exc}") from None
    car = load_vehicle(params_path)
    params = car.params
    note = road_note(params_path, car.road)
    if note:
        log(note)
    meta = dict(vehicle=params_record(params_path, params, car.road))
    return tuning.run(config, out_dir, init=init, params=params, meta=meta, log=log)


def cmd_tune(args) -> int:
    kwargs = pick(args, "manoeuvres", "steps", "duration", "seed", "paper_duration", learning_rate="lr")
    if args.free is not None:
        kwargs["free"] = args.free
    result = run_tune(tune_config(**kwargs), args.out, init_path=args.init, params_path=args.params)
    print_wrote(result["files"], args.out)
    return 0
