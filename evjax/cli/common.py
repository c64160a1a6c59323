"""What the commands share: argument types, defaults, the compile cache, one-kernel loops, outputs."""


from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys

import numpy as np

#: Default number of manoeuvres per ``simulate_batch`` call. 250 manoeuvres
#: of 10 s at 1 ms take ~1.5-2 s on two CPU cores (after compilation) and
#: 170 MB of float32 input signals (17 per step): a progress line every few
#: seconds at bounded memory.
DEFAULT_CHUNK = 250
#: Default memory budget of one batch chunk [GiB] (evjax.runner.plan_chunk).
DEFAULT_MEMORY_BUDGET_GIB = 2.0
#: Default output stride of a batch: every 10th step (10 ms at dt = 1 ms)
#: keeps 1000 runs of 10 s at 168 MB of float32 instead of 1.7 GB.
DEFAULT_BATCH_STRIDE = 10
#: Default duration of a random batch [s].
DEFAULT_BATCH_DURATION = 10.0
#: ``evjax simulate --batch`` compiles its rollout loops as one kernel
#: (evjax.parallel.one_kernel_loops) by itself from this many vehicle-steps
#: (batch x duration / dt), unless told ``--no-one-kernel-loops``: the runs
#: get faster and the compilation slower. Measured on the 2-core benchmark
#: machine, ``--summary-only``, ten-second manoeuvres, two runs each:
#: 10000 (1e8 vehicle-steps) ran 19.5 and 20.5 s without, 20.0 and 21.0 s
#: with (8.0 to 8.4 against 9.6 to 10.2 M vehicle-steps/s after the first
#: chunk); 30000 (3e8) 46.8 s without, 41.1 s with.
AUTO_ONE_KERNEL_STEPS = 2e8
#: Environment variable naming the folder of the command line's persistent
#: compile cache (:func:`compile_cache_dir`); ``off`` turns the cache off.
COMPILE_CACHE_ENV = "EVJAX_COMPILE_CACHE"
#: The cache's size bound [bytes]: past it JAX deletes the least recently
#: used entries (one ``evjax demo`` wrote 264 entries, 4.9 MB).
COMPILE_CACHE_MAX_BYTES = 2**30
#: Programs that compile faster than this [s] are not cached (JAX's
#: ``jax_persistent_cache_min_compile_time_secs``, 1 s by default): every
#: program is, since a run compiles many small ones (the demo's tuning
#: stage 52, most under a second).
COMPILE_CACHE_MIN_COMPILE_S = 0.0
_OFF = ("off", "0", "no", "false", "none", "")
#: Floats per time step of a :class:`~evjax.Maneuver`'s signals: steer,
#: slope, v_ref, speed_control, path_follow (1 each) + torque, brake, mu (4 each).
_INPUT_FLOATS_PER_STEP = 17


class UsageError(Exception):
    """A bad command-line value; the message starts with the option's name."""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump), exit status 2."""

    def error(self, message):  # noqa: D102
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _number(kind, *, positive: bool):
    name = "an integer" if kind is int else "a number"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {name}, got {text!r}") from None
        if kind is float and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        if positive and not value > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in some messages
    return parse


POS_FLOAT = _number(float, positive=True)
POS_INT = _number(int, positive=True)
INT = _number(int, positive=False)


def nonneg_float(text: str) -> float:
    value = _number(float, positive=False)(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


nonneg_float.__name__ = "float"


def add_one_kernel_option(parser, auto: bool = False) -> None:
    extra = (
        f"; default: on for batches of at least {AUTO_ONE_KERNEL_STEPS:.0e} vehicle-steps "
        "(batch x duration / dt)" if auto else "; default off"
    )
    parser.add_argument(
        "--one-kernel-loops",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="compile each rollout loop as one XLA kernel: faster long runs and gradients, "
        "slower compilation (pays for long jobs only; README, 'One-kernel loops')" + extra,
    )


def _accelerator_possible() -> bool:
    """Whether JAX may start on something other than the CPU: ``JAX_PLATFORMS``
    names another platform, or a PJRT plugin (CUDA, ROCm, TPU) is installed
    in the ``jax_plugins`` namespace. Read without starting JAX."""
    platforms = os.environ.get("JAX_PLATFORMS", "").lower()
    if platforms:
        return any(p.strip() not in ("cpu", "") for p in platforms.split(","))
    import importlib.util
    import pkgutil

    spec = importlib.util.find_spec("jax_plugins")
    return spec is not None and any(True for _ in pkgutil.iter_modules(spec.submodule_search_locations))


def one_kernel_wanted(args) -> bool:
    """--one-kernel-loops as given, else for ``simulate --batch`` whether the
    batch has at least :data:`AUTO_ONE_KERNEL_STEPS` vehicle-steps."""
    choice = getattr(args, "one_kernel_loops", None)
    if choice is not None:
        return bool(choice)
    if getattr(args, "command", None) != "simulate" or not getattr(args, "batch", None):
        return False
    if _accelerator_possible():  # measured on CPUs only; an accelerator keeps XLA's defaults
        return False
    duration = args.duration if args.duration is not None else DEFAULT_BATCH_DURATION
    wanted = args.batch * duration / args.dt >= AUTO_ONE_KERNEL_STEPS
    if wanted:
        print(
            f"evjax simulate: one-kernel loops on for {args.batch * duration / args.dt:.1e} vehicle-steps "
            "(--no-one-kernel-loops turns them off)",
            file=sys.stderr,
        )
    return wanted


def compile_cache_dir(option: str | None = None, environ=None) -> str | None:
    """The folder of the command line's persistent compile cache, or None for none.

    Compiling is most of a short job's time (the demo spends about two
    thirds of its run compiling), and the same programs compile again in
    every run. JAX can keep compiled programs in a folder
    (``jax_compilation_cache_dir``) keyed by the program, the compiler
    options and ``XLA_FLAGS``, so a changed program or flag compiles anew
    and a cached one gives the same executable. The command line uses one,
    in this order:

    - ``option`` (``evjax --compile-cache DIR``), else the environment
      variable :data:`COMPILE_CACHE_ENV`: a folder, or ``off``;
    - else ``$XDG_CACHE_HOME/evjax/xla`` (``~/.cache/evjax/xla``).

    None also where ``option`` or the variable says ``off`` (or 0, no,
    false, none, empty).

    Args:
      option: the ``--compile-cache`` value, or None if not given.
      environ: the environment (default ``os.environ``).
    """
    environ = os.environ if environ is None else environ
    choice = option if option is not None else environ.get(COMPILE_CACHE_ENV)
    if choice is None:
        base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        return os.path.join(base, "evjax", "xla")
    if choice.strip().lower() in _OFF:
        return None
    return os.path.abspath(os.path.expanduser(choice))


def use_compile_cache(folder: str | None) -> str | None:
    """Point JAX's persistent compile cache at ``folder``; the folder used, or None.

    Leaves JAX alone where its cache is already configured (its own
    ``JAX_COMPILATION_CACHE_DIR``, or a program that set
    ``jax_compilation_cache_dir`` before calling :func:`main`). A folder
    that cannot be created or written turns the cache off, with a line on
    stderr; the command runs as it would without one.
    """
    import jax

    if folder is None or jax.config.jax_compilation_cache_dir:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
        if not os.access(folder, os.W_OK | os.X_OK):
            raise PermissionError("not writable")
    except OSError as exc:
        print(f"evjax: compile cache off: cannot use {folder!r} ({exc})", file=sys.stderr)
        return None
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", COMPILE_CACHE_MIN_COMPILE_S)
    try:  # JAX's size bound (least recently used entries deleted) locks the folder with filelock
        import filelock  # noqa: F401
    except ImportError:  # pragma: no cover - a dependency of evjax; without it the folder is unbounded
        pass
    else:
        jax.config.update("jax_compilation_cache_max_size", COMPILE_CACHE_MAX_BYTES)
    return folder


def _maneuver_names() -> list[str]:
    from evjax import maneuvers

    return [name for name, _ in maneuvers.list_maneuvers()]


def check_maneuver(name: str) -> None:
    names = _maneuver_names()
    if name not in names:
        raise UsageError(f"--maneuver: unknown manoeuvre {name!r}; expected one of {', '.join(names)}")


def num_steps(duration: float, dt: float) -> int:
    steps = round(duration / dt)
    if steps < 1:
        raise UsageError(f"--duration: {duration:g} s is shorter than one --dt step of {dt:g} s")
    return steps


def check_stride(stride: int, steps: int) -> None:
    if steps % stride:
        raise UsageError(f"--stride: {stride} does not divide the manoeuvre's {steps} steps (duration / dt)")


def mb(nbytes: int) -> str:
    return f"{nbytes / 2**20:.1f} MiB"


def write_json(path: str, meta: dict, files: list[str]) -> str:
    meta = dict(meta, files=[os.path.basename(f) for f in files])
    with open(path, "w") as fh:
        json.dump(meta, fh, indent=2, default=str)
    return path


def write_run_json(
    path: str, files: list[str], kind: str, settings, fields: dict, *, device: bool = True
) -> str:
    """Write ``path`` (:func:`write_json`): ``kind``, the ``settings`` dataclass, ``fields``,
    the JAX version and, where ``device``, JAX's first device."""
    import jax

    meta = dict(kind=kind, settings=dataclasses.asdict(settings), **fields, jax_version=jax.__version__)
    if device:
        meta["device"] = str(jax.devices()[0])
    return write_json(path, meta, files)


def load_vehicle(path: str | None, *, tire: str | None = None, default=None):
    """The vehicle file of ``--params FILE`` (:func:`evjax.vehicle_file.load_vehicle_file`:
    the car, its ``[road]`` table, its preset), its tire turned into the model ``tire``
    where given; without a file, ``default()`` (the default car) turned likewise, no
    road and preset ``default``. Errors as UsageErrors naming ``--params``."""
    from evjax.params import default_params
    from evjax.vehicle_file import VehicleFile, VehicleFileError, load_vehicle_file, with_tire_model

    if path is None:
        params = default() if default is not None else default_params("dugoff")
        car = VehicleFile(params=params, road={}, preset="default")
    else:
        try:
            car = load_vehicle_file(path)
        except (VehicleFileError, FileNotFoundError) as exc:
            raise UsageError(f"--params: {exc}") from None
    return car if tire is None else car._replace(params=with_tire_model(car.params, tire))


def load_params(path: str | None, *, tire: str | None = None, default=None):
    """The car of ``--params FILE`` (:func:`load_vehicle`'s ``params``)."""
    return load_vehicle(path, tire=tire, default=default).params


def road_note(path: str | None, road: dict) -> str | None:
    """The line a command that simulates its own road prints where the vehicle
    file has a ``[road]`` friction, which it does not use; else None."""
    if "mu" not in road:
        return None
    return (f"note: {path} [road] mu = {road['mu']:g} is the road of the logs the car was fitted on "
            "(estimate and fit use it); a simulated manoeuvre sets its own road")


def read_log_arg(name: str, *, start: float = 0.0, duration: float | None = None, filtered: bool = False):
    """The log of ``--log NAME`` (any file of the log format, lateral-only logs
    included; ``mbds``: the bundled real log) over ``[start, start + duration]``,
    with its car and the friction to assume (the bundled log's:
    :func:`~evjax.estimation.mbds.mbds_params`, :data:`~evjax.estimation.mbds.MBDS_ASSUMED_MU`;
    else the default car and None). Errors name the option, the file and the problem."""
    from evjax.estimation.log import LogError, read_log
    from evjax.estimation.mbds import MBDS_ASSUMED_MU, MBDS_SIDESLIP_PATH, mbds_params, read_mbds_log
    from evjax.params import default_params

    path = MBDS_SIDESLIP_PATH if name == "mbds" else name
    if not os.path.isfile(path):
        raise UsageError(f"--log: {path}: no such file ('mbds' names the bundled real log)")
    bundled = os.path.abspath(path) == os.path.abspath(MBDS_SIDESLIP_PATH)
    try:
        if bundled:
            log = read_mbds_log(path, start=start, duration=duration, filtered=filtered)
            return log, mbds_params(), MBDS_ASSUMED_MU
        if filtered:
            raise UsageError("--filtered: only with the bundled real log (--log mbds)")
        log = read_log(path, require_wheels=False).window(start, duration)
        return log, default_params("dugoff"), None
    except LogError as exc:
        raise UsageError(f"--log: {exc}") from None
    except ValueError as exc:
        text = str(exc)
        option = next((o for o in ("duration", "start") if text.startswith(o + ":")), None)
        if option:
            raise UsageError(f"--{option}: {text.split(':', 1)[1].strip()} (log {path})") from None
        raise UsageError(f"--log: {text}") from None


def car_line(path: str | None, params) -> str:
    """``"<file or default car>, <model> tire"`` for a command's summary line."""
    from evjax.vehicle_file import tire_model_name

    return f"{'car ' + path if path else 'default car'}, {tire_model_name(params.tire)} tire"


def params_record(path: str | None, params, road: dict | None = None) -> dict:
    """What ``run.json`` records of the car a command ran: the file (None: the
    bundled default), every value used, and the file's ``[road]`` table where it has one."""
    from evjax.vehicle_file import params_to_dict

    record = dict(file=None if path is None else os.path.abspath(path), values=params_to_dict(params))
    return record | ({"road": dict(road)} if road else {})


def pick(obj, *names: str, **renamed: str) -> dict:
    """``{name: obj.name}`` for each of ``names``, and ``{key: obj.attr}`` for each ``key="attr"``."""
    return {name: getattr(obj, name) for name in names} | {k: getattr(obj, a) for k, a in renamed.items()}


def build_maneuver(name: str, *, dt: float, duration: float | None, seed: int):
    """:func:`evjax.maneuvers.build`; its ValueErrors as UsageErrors naming ``--maneuver``."""
    from evjax import maneuvers

    try:
        return maneuvers.build(name, dt=dt, duration=duration, seed=seed)
    except ValueError as exc:
        raise UsageError(f"--maneuver {name}: {exc}") from None


def print_wrote(files: list[str], out_dir: str) -> None:
    """A command's last line: how many files it wrote, and where."""
    print(f"wrote {len(files)} files to {os.path.abspath(out_dir)}")


def print_progress(line: str) -> None:
    """A progress line on stderr, flushed."""
    print(line, file=sys.stderr, flush=True)


def progress_line(
    done: int, total: int, elapsed: float, chunk_times: list[float], chunk: int, steps: int
) -> str:
    """One progress line; ``chunk`` manoeuvres of ``steps`` steps per chunk."""
    # ETA and throughput from the chunks after the first, which alone pays
    # for compilation; with one chunk done, from that chunk.
    steady = chunk_times[1:] or chunk_times
    per_chunk = sum(steady) / len(steady)
    eta = per_chunk * math.ceil((total - done) / chunk)
    rate = chunk * steps / per_chunk
    return (
        f"evjax: {done}/{total} manoeuvres, elapsed {elapsed:.1f} s, ETA {eta:.1f} s, "
        f"{rate:.3g} vehicle-steps/s"
        + (" (first chunk, includes compilation)" if len(chunk_times) == 1 else "")
    )


def all_finite(*trees) -> bool:
    import jax

    leaves = [x for t in trees if t is not None for x in jax.tree_util.tree_leaves(t)]
    return all(np.isfinite(np.asarray(x)).all() for x in leaves)


def gains_dict(gains) -> dict:
    return {k: float(np.asarray(v)) for k, v in gains._asdict().items()}
