"""The ``evjax`` command line: simulate manoeuvres, list them, run the demo.

Commands::

    evjax simulate --maneuver NAME [--batch N] [--seed S] [--tire dugoff|magic]
                   [--drive ideal|lag|dtc] [--integrator rk4|euler] [--duration S]
                   [--dt S] [--out DIR] [--stride K] [--chunk N]
    evjax maneuvers
    evjax estimate [--maneuver NAME] [--seed S] [--noise F] [--duration S]
                   [--gains FILE] [--no-ekf] [--out DIR]
    evjax estimate --log FILE|mbds [--start S] [--duration S] [--filtered]
                   [--gains FILE] [--no-ekf] [--out DIR]
    evjax tune [--manoeuvres N] [--steps K] [--duration S] [--seed S]
               [--free k_vx,k_vy,...] [--lr X] [--init FILE] [--paper-duration S] [--out DIR]
    evjax demo [--out DIR] [--quick]

Every command also takes ``evjax --compile-cache DIR|off COMMAND ...``.

``tune`` tunes the observer's gains with Adam on the estimation error of
vx and vy over random manoeuvres (:mod:`identification.tuning`), printing
a progress line per step to stderr and before/after RMSE tables (the
validation set, the paper manoeuvre, friction outside the training range)
to stdout, and writes ``gains.json`` (for ``estimate --gains``),
``tune.json`` (history and tables) and ``loss.png``.

A single run writes ``trajectory.npz`` (every :class:`~evjax.Trajectory`
field, full precision), ``trajectory.csv`` (one row per sample, units in
the header), PNG plots and ``run.json`` (the settings and timings). A batch
(``--batch N``, random manoeuvres only) runs in chunks of ``--chunk``
manoeuvres with :func:`evjax.simulate_batch`, printing progress to stderr,
and writes ``trajectory.npz`` with a leading batch axis, ``summary.csv``
(one row of statistics per run), histograms and ``run.json``.

``estimate`` simulates a manoeuvre (truth: Magic Formula tire, measured by
the default sensors of :mod:`evjax.sensors`, noise times ``--noise``),
runs the observer (gains from ``--gains``, a file of
:func:`evjax.observer.save_gains`) and the EKF, and writes
``estimates.npz`` (keys ``observer_*``, ``ekf_*``, ``truth_*``,
``meas_*``: :func:`evjax.estimation.save_estimates`), ``errors.json``
(RMSE and maximum error per signal, the settings) and the paper's figures
3-9 as PNG; it prints the error table. With ``--log`` it runs on a log
instead (today the bundled real log's layout; ``mbds`` names the bundled
one): the lateral observer at the log's vx and the linear single-track KF,
against the log's measured sideslip (``ref_*`` keys, ``lkf_*`` for the
KF, ``sideslip.png``).

Units are SI throughout, frames as in MODEL.md section 1 (ISO 8855 body
frame; wheels FL, FR, RL, RR). The CLI runs in JAX's default float32 and
never changes JAX's numerics. It keeps compiled programs in a persistent
cache folder (:func:`compile_cache_dir`: ``~/.cache/evjax/xla`` unless
``evjax --compile-cache DIR|off`` or ``EVJAX_COMPILE_CACHE`` says
otherwise), so that a later run skips their compilation.

Bad arguments print one line ``evjax <command>: error: <option>: <problem>``
to stderr and return exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import sys
import time
import warnings
from collections.abc import Callable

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


class _Parser(argparse.ArgumentParser):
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


_POS_FLOAT = _number(float, positive=True)
_POS_INT = _number(int, positive=True)
_INT = _number(int, positive=False)


def _nonneg_float(text: str) -> float:
    value = _number(float, positive=False)(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


_nonneg_float.__name__ = "float"


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="evjax", description="Differentiable JAX simulator of a four-in-wheel-motor EV.")
    parser.add_argument(
        "--compile-cache",
        metavar="DIR",
        help="folder of the persistent compile cache, or 'off' (default: $EVJAX_COMPILE_CACHE, "
        "else ~/.cache/evjax/xla; JAX's own JAX_COMPILATION_CACHE_DIR wins). Later runs of the same "
        "programs skip their compilation",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    sim = sub.add_parser("simulate", help="simulate one manoeuvre, or a batch of random ones")
    sim.add_argument(
        "--maneuver", required=True, metavar="NAME", help="manoeuvre name (see 'evjax maneuvers')"
    )
    sim.add_argument(
        "--batch", type=_POS_INT, metavar="N", help="run N random manoeuvres (needs --maneuver random)"
    )
    sim.add_argument("--seed", type=_INT, default=0, metavar="S", help="random seed (default 0)")
    sim.add_argument(
        "--tire", choices=("dugoff", "magic"), default="dugoff", help="tire model (default dugoff)"
    )
    sim.add_argument(
        "--drive", choices=("ideal", "lag", "dtc"), default="lag",
        help="drive model (default lag; dtc: PMSMs under Direct Torque Control at 25 us, "
        "and a single run also writes motor.npz)",
    )
    sim.add_argument("--integrator", choices=("rk4", "euler"), default="rk4", help="integrator (default rk4)")
    sim.add_argument(
        "--duration",
        type=_POS_FLOAT,
        metavar="S",
        help="duration [s] (default: the manoeuvre's own; 10 s for a batch)",
    )
    sim.add_argument("--dt", type=_POS_FLOAT, default=1e-3, metavar="S", help="time step [s] (default 0.001)")
    sim.add_argument("--out", metavar="DIR", help="output folder (default evjax_out/<maneuver>)")
    sim.add_argument(
        "--stride",
        type=_POS_INT,
        metavar="K",
        help=f"keep every K-th sample (default 1; {DEFAULT_BATCH_STRIDE} for a batch)",
    )
    sim.add_argument(
        "--chunk",
        type=_POS_INT,
        default=None,
        metavar="N",
        help="manoeuvres per simulate_batch call (default: as many as --memory-budget allows; "
        "member i of a --seed is the same whatever the chunking)",
    )
    sim.add_argument(
        "--memory-budget",
        type=_POS_FLOAT,
        default=DEFAULT_MEMORY_BUDGET_GIB,
        metavar="GIB",
        help=f"memory one chunk may use [GiB] (default {DEFAULT_MEMORY_BUDGET_GIB:g}); trajectories "
        "stream to disk chunk by chunk, so the batch itself may exceed memory",
    )
    sim.add_argument(
        "--summary-only",
        action="store_true",
        help="batch: keep only per-run statistics (summary.csv), no trajectory.npz",
    )
    _add_one_kernel_option(sim, auto=True)
    sim.set_defaults(func=_cmd_simulate)

    man = sub.add_parser("maneuvers", help="list the manoeuvres")
    man.set_defaults(func=_cmd_maneuvers)

    est = sub.add_parser(
        "estimate", help="run the observer and the EKF on a simulated manoeuvre, or on a log (--log)"
    )
    est.add_argument(
        "--maneuver", metavar="NAME", help="manoeuvre to simulate (default paper; see 'evjax maneuvers')"
    )
    est.add_argument(
        "--log", metavar="FILE",
        help="estimate on a log instead of a simulation: an .npz of the bundled real log's layout, "
        "or 'mbds' for the bundled log (lateral observer at the log's vx, linear KF baseline)",
    )
    est.add_argument(
        "--seed", type=_INT, metavar="S", help="sensor-noise seed (and the random manoeuvre's; default 0)"
    )
    est.add_argument("--noise", type=_nonneg_float, metavar="F", help="sensor noise times F (default 1)")
    est.add_argument(
        "--duration", type=_POS_FLOAT, metavar="S",
        help="duration [s] (default: the manoeuvre's own, or the log from --start to its end)",
    )
    est.add_argument("--start", type=_nonneg_float, metavar="S", help="with --log: skip the first S seconds")
    est.add_argument(
        "--filtered", action="store_true", help="with --log: the logger's filtered ax, ay and yaw rate"
    )
    est.add_argument("--gains", metavar="FILE", help="observer gains (JSON of evjax.observer.save_gains)")
    est.add_argument(
        "--no-ekf", dest="ekf", action="store_false",
        help="skip the Kalman-filter baseline (the EKF; the linear KF on a log)",
    )
    est.add_argument(
        "--out", metavar="DIR", help="output folder (default evjax_out/estimate/<maneuver or log>)"
    )
    est.set_defaults(func=_cmd_estimate)

    tune = sub.add_parser("tune", help="tune the observer's gains by gradient descent on random manoeuvres")
    tune.add_argument(
        "--manoeuvres", type=_POS_INT, default=32, metavar="N",
        help="random manoeuvres, split 3:1 into training and validation (default 32, at least 2)",
    )
    tune.add_argument(
        "--steps", type=_POS_INT, default=100, metavar="K", help="largest number of Adam steps (default 100)"
    )
    tune.add_argument(
        "--duration", type=_POS_FLOAT, default=4.0, metavar="S",
        help="length of each manoeuvre [s] (default 4)",
    )
    tune.add_argument(
        "--seed", type=_INT, default=0, metavar="S", help="seed of manoeuvres and noise (default 0)"
    )
    tune.add_argument(
        "--free", metavar="NAMES",
        help="comma-separated gains to tune "
        "(default k_vx,v_gate,v_gate_rel,a_gate,ax_gate,f_gate,tau_wheel,k_vy)",
    )
    tune.add_argument(
        "--lr", type=_POS_FLOAT, default=0.05, metavar="X", help="peak learning rate (default 0.05)"
    )
    tune.add_argument(
        "--init", metavar="FILE", help="start from these gains (JSON of evjax.observer.save_gains)"
    )
    tune.add_argument(
        "--paper-duration", type=_nonneg_float, default=10.0, metavar="S",
        help="length of the paper manoeuvre in the tables [s] (default 10; 0 to leave it out)",
    )
    tune.add_argument(
        "--out", metavar="DIR", default=os.path.join("evjax_out", "tune"),
        help="output folder (default evjax_out/tune)",
    )
    _add_one_kernel_option(tune)
    tune.set_defaults(func=_cmd_tune)

    fit = sub.add_parser("fit", help="fit tire and vehicle parameters to logs by gradient descent")
    fit.add_argument(
        "logs", nargs="+", metavar="LOG",
        help="log files (.csv, .npz, .mat; format in the README), or 'example' / 'mbds' for the bundled "
        "example log / real log (mbds: lateral-only, the logged car's parameters)",
    )
    fit.add_argument(
        "--free", default="cx,cy,mu", metavar="NAMES",
        help="comma-separated free parameters: cx, cy (both axles), cx_front, cx_rear, cy_front, cy_rear, "
        "mu, jz, h, eps_r (default cx,cy,mu)",
    )
    fit.add_argument("--segment", type=_POS_FLOAT, default=1.0, metavar="S",
                     help="multiple-shooting segment length [s] (default 1)")
    fit.add_argument("--optimizer", choices=("lbfgs", "adam"), default="lbfgs",
                     help="optimiser (default lbfgs)")
    fit.add_argument("--steps", type=_POS_INT, default=100, metavar="K", help="most iterations (default 100)")
    fit.add_argument("--loss", choices=("l2", "huber", "cauchy"), default="l2", help="loss (default l2)")
    fit.add_argument("--lateral", action="store_true",
                     help="lateral-only fit: vx follows the log (for logs without wheel speeds or torques)")
    fit.add_argument("--mu", type=_POS_FLOAT, default=0.9, metavar="X",
                     help="road friction of the logs, the start when mu is free (default 0.9)")
    fit.add_argument("--mask-missing", action="store_true",
                     help="leave missing values and time gaps out of the fit instead of refusing the log")
    fit.add_argument("--start", type=_nonneg_float, metavar="S", help="skip the first S seconds of each log")
    fit.add_argument("--duration", type=_POS_FLOAT, metavar="S", help="use S seconds of each log")
    fit.add_argument("--out", metavar="DIR", default=os.path.join("evjax_out", "fit"),
                     help="output folder (default evjax_out/fit)")
    _add_one_kernel_option(fit)
    fit.set_defaults(func=_cmd_fit)

    demo = sub.add_parser(
        "demo",
        help="the paper manoeuvre, a batch of 1000 random manoeuvres, the estimator on the paper manoeuvre",
    )
    demo.add_argument(
        "--out",
        metavar="DIR",
        default=os.path.join("evjax_out", "demo"),
        help="output folder (default evjax_out/demo)",
    )
    demo.add_argument("--quick", action="store_true", help="small version for tests: 2 s runs, a batch of 20")
    demo.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 2 bad arguments)."""
    # One XLA host device per core, before JAX's first computation: batches
    # are sharded over them (evjax.parallel); a single run uses one.
    from evjax.parallel import use_all_cores

    use_all_cores()
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2), already printed
        return exc.code if isinstance(exc.code, int) else 2
    if _one_kernel_wanted(args):
        # Each rollout loop compiled as one kernel: faster runs, slower
        # compiles (evjax.parallel.one_kernel_loops). Called in-process
        # after JAX has started (tests), it cannot act: the command then
        # runs as before, without the warning.
        from evjax.parallel import one_kernel_loops

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            one_kernel_loops()
    _use_compile_cache(compile_cache_dir(args.compile_cache))
    try:
        return args.func(args)
    except UsageError as exc:
        print(f"evjax {args.command}: error: {exc}", file=sys.stderr)
        return 2


def _add_one_kernel_option(parser, auto: bool = False) -> None:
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


def _one_kernel_wanted(args) -> bool:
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


def _use_compile_cache(folder: str | None) -> str | None:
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


# ----------------------------------------------------------------------------
# Running simulations (shared by 'simulate' and 'demo')


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """What to simulate, as given on the command line (SI units)."""

    maneuver: str
    tire: str = "dugoff"
    drive: str = "lag"
    integrator: str = "rk4"
    dt: float = 1e-3
    duration: float | None = None
    seed: int = 0
    stride: int | None = None
    batch: int | None = None
    chunk: int | None = None
    memory_budget: float = DEFAULT_MEMORY_BUDGET_GIB
    summary_only: bool = False


def _maneuver_names() -> list[str]:
    from evjax import maneuvers

    return [name for name, _ in maneuvers.list_maneuvers()]


def _check_maneuver(name: str) -> None:
    names = _maneuver_names()
    if name not in names:
        raise UsageError(f"--maneuver: unknown manoeuvre {name!r}; expected one of {', '.join(names)}")


def _num_steps(duration: float, dt: float) -> int:
    steps = round(duration / dt)
    if steps < 1:
        raise UsageError(f"--duration: {duration:g} s is shorter than one --dt step of {dt:g} s")
    return steps


def _check_stride(stride: int, steps: int) -> None:
    if steps % stride:
        raise UsageError(f"--stride: {stride} does not divide the manoeuvre's {steps} steps (duration / dt)")


def _mb(nbytes: int) -> str:
    return f"{nbytes / 2**20:.1f} MiB"


def run_single(s: RunSettings, out_dir: str, *, title: str | None = None, log=print) -> dict:
    """Simulate one manoeuvre; write npz, CSV, plots and run.json to ``out_dir``.

    Returns:
      ``dict(trajectory=Trajectory, files=[...], wall_s=..., sim_s=...,
      settings=...)``.
    """
    import jax

    from evjax import maneuvers
    from evjax.io import save_csv, save_npz
    from evjax.params import default_params
    from evjax.plotting import plot_trajectory
    from evjax.simulator import SimConfig, simulate

    _check_maneuver(s.maneuver)
    if s.duration is not None:
        _num_steps(s.duration, s.dt)
    try:
        man = maneuvers.build(s.maneuver, dt=s.dt, duration=s.duration, seed=s.seed)
    except ValueError as exc:
        raise UsageError(f"--maneuver {s.maneuver}: {exc}") from None
    steps = man.num_steps
    stride = s.stride or 1
    _check_stride(stride, steps)
    params = default_params(s.tire)
    config = SimConfig(integrator=s.integrator, drive=s.drive, output_stride=stride)

    t0 = time.perf_counter()
    motor = None
    if s.drive == "dtc":
        traj, motor = jax.block_until_ready(simulate(params, man, config, motor_outputs=True))
    else:
        traj = jax.block_until_ready(simulate(params, man, config))
    sim_s = time.perf_counter() - t0

    os.makedirs(out_dir, exist_ok=True)
    files = [save_npz(os.path.join(out_dir, "trajectory.npz"), traj)]
    if motor is not None:
        # Per motor at the vehicle rate (evjax.motor.MotorTrajectory): (T, 4) each.
        path = os.path.join(out_dir, "motor.npz")
        arrays = {f: np.asarray(getattr(motor, f)) for f in motor._fields}
        np.savez(path, time=np.asarray(traj.time), **arrays)
        files.append(path)
    files.append(save_csv(os.path.join(out_dir, "trajectory.csv"), traj))
    files += plot_trajectory(traj, out_dir, title=title or s.maneuver)
    wall_s = time.perf_counter() - t0

    a = {f: np.asarray(getattr(traj, f)) for f in ("ay", "vx", "vy", "slip_ratio", "slip_angle")}
    finite = all(np.isfinite(np.asarray(x)).all() for x in traj)
    log(
        f"{s.maneuver}: {man.duration:g} s, {steps} steps of {s.dt:g} s, {s.tire} tire, {s.drive} drive, "
        f"{s.integrator}; simulated in {sim_s:.2f} s (including compilation)"
    )
    log(
        f"  peak |ay| {np.abs(a['ay']).max():.2f} m/s^2, "
        f"max |slip ratio| {np.abs(a['slip_ratio']).max():.3f}, "
        f"max |slip angle| {np.abs(a['slip_angle']).max():.3f} rad, "
        f"final speed {math.hypot(a['vx'][-1], a['vy'][-1]):.2f} m/s"
        + ("" if finite else "; NON-FINITE values")
    )
    meta = dict(
        kind="single",
        settings=dataclasses.asdict(s),
        num_steps=steps,
        output_stride=stride,
        samples=int(traj.time.shape[0]),
        duration=man.duration,
        dtype=str(traj.time.dtype),
        finite=bool(finite),
        sim_s=sim_s,
        wall_s=wall_s,
        jax_version=jax.__version__,
        device=str(jax.devices()[0]),
    )
    files.append(_write_json(os.path.join(out_dir, "run.json"), meta, files))
    return dict(trajectory=traj, files=files, wall_s=wall_s, sim_s=sim_s, settings=s)


def _write_json(path: str, meta: dict, files: list[str]) -> str:
    meta = dict(meta, files=[os.path.basename(f) for f in files])
    with open(path, "w") as fh:
        json.dump(meta, fh, indent=2, default=str)
    return path


def _progress_line(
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


def run_batch(
    s: RunSettings,
    out_dir: str,
    *,
    title: str | None = None,
    log=print,
    progress=lambda line: print(line, file=sys.stderr, flush=True),
) -> dict:
    """Simulate ``s.batch`` random manoeuvres in chunks; write npz, summary, plots.

    Chunk ``c`` holds members ``c * chunk ...`` of ``random_batch(key(seed),
    ...)`` (member i always comes from ``fold_in(key(seed), i)``, so the
    batch does not depend on the chunk size, and ``--batch 4`` gives the
    first four of ``--batch 1000``); the last chunk is drawn at full size
    and trimmed, so every chunk has one shape and the rollout compiles once.

    Returns:
      ``dict(summary=..., files=[...], wall_s=..., sim_s=...,
      steps_per_s=..., steady_steps_per_s=..., settings=...)``.
    """
    import jax

    from evjax import maneuvers, runner
    from evjax.io import trajectory_nbytes
    from evjax.parallel import batch_multiple, batch_sharding
    from evjax.params import default_params
    from evjax.plotting import plot_batch_paths, plot_batch_summary
    from evjax.simulator import SimConfig

    t_start = time.perf_counter()
    if s.maneuver != "random":
        _check_maneuver(s.maneuver)
        raise UsageError(
            f"--batch: needs --maneuver random (got {s.maneuver!r}, which is deterministic: "
            "a batch of it would be N identical runs)"
        )
    _check_maneuver(s.maneuver)
    n = s.batch
    duration = s.duration if s.duration is not None else DEFAULT_BATCH_DURATION
    steps = _num_steps(duration, s.dt)
    if s.stride is not None:
        stride = s.stride
        _check_stride(stride, steps)
    else:
        stride = math.gcd(steps, DEFAULT_BATCH_STRIDE)
    devices = batch_multiple()
    params = default_params(s.tire)
    config = SimConfig(integrator=s.integrator, drive=s.drive, output_stride=stride)
    itemsize = np.dtype(params.vehicle.m.dtype).itemsize
    samples = steps // stride
    keep_traj = not s.summary_only
    try:
        # A chunk is a multiple of the device count, so it splits evenly over them.
        chunk = s.chunk and math.ceil(min(s.chunk, n) / devices) * devices
        chunk = chunk or runner.plan_chunk(
            n,
            steps,
            samples,
            itemsize=itemsize,
            memory_budget=int(s.memory_budget * 2**30),
            devices=devices,
            trajectories=keep_traj,
        )
    except ValueError as exc:
        raise UsageError(f"--memory-budget: {exc}") from None
    n_chunks = math.ceil(n / chunk)
    log(
        f"random batch: {n} manoeuvres x {duration:g} s ({steps} steps of {s.dt:g} s), seed {s.seed}, "
        f"{s.tire} tire, {s.drive} drive, {s.integrator}; "
        f"{n_chunks} chunk(s) of {chunk} on {devices} device(s)"
    )
    log(
        f"  memory: output {_mb(trajectory_nbytes(n, samples, itemsize))} on disk"
        + (" (not kept: --summary-only)" if not keep_traj else "")
        + f" ({samples} samples per run, stride {stride} = {stride * s.dt * 1e3:g} ms); per chunk about "
        f"{_mb(chunk * runner.bytes_per_maneuver(steps, samples, itemsize, trajectories=keep_traj))}"
    )

    key = jax.random.PRNGKey(s.seed)

    # Only the random numbers are drawn (maneuvers.random_source), each
    # device its own share in place; the rollout builds the signals from
    # them: drawing and checking stored signals would cost half as much
    # as simulating them (docs/benchmarks.md).
    sharding = batch_sharding()

    def make(offset, size):
        try:
            return maneuvers.random_source(
                key,
                size,
                duration=duration,
                dt=s.dt,
                offset=offset,
                sharding=sharding if size % devices == 0 else None,
            )
        except ValueError as exc:
            raise UsageError(f"--maneuver random: {exc}") from None

    os.makedirs(out_dir, exist_ok=True)
    folder = os.path.join(out_dir, "trajectory") if keep_traj else None
    res = runner.run_batch(
        params,
        make,
        n,
        config=config,
        chunk=chunk,
        folder=folder,
        progress=lambda done, total, elapsed, times: progress(
            _progress_line(done, total, elapsed, times, chunk, steps)
        ),
    )
    sim_s, chunk_times, steps, samples = res.sim_s, res.chunk_s, res.steps, res.samples
    summary = res.summary
    total_steps = n * steps
    rate = total_steps / sim_s
    steady = res.steady_steps_per_s

    files = []
    if keep_traj:
        files.append(runner.pack_npz(folder, os.path.join(out_dir, "trajectory.npz")))
        arrays = runner.load_folder(folder)
        first = {f: np.asarray(a[: min(n, 50)]) for f, a in arrays.items()}  # the paths plot
        del arrays
        shutil.rmtree(folder)
    files.append(_write_summary_csv(os.path.join(out_dir, "summary.csv"), summary))
    files += plot_batch_summary(summary, out_dir, title=title or f"{n} random manoeuvres")
    if keep_traj:
        files += plot_batch_paths(first, out_dir, title=title or f"{n} random manoeuvres")
    wall_s = time.perf_counter() - t_start
    for line in format_batch_summary(summary, rate=rate, steady_rate=steady, sim_s=sim_s):
        log("  " + line)
    meta = dict(
        kind="batch",
        settings=dataclasses.asdict(s),
        batch=n,
        duration=duration,
        num_steps=steps,
        output_stride=stride,
        samples=samples,
        chunk=chunk,
        chunks=n_chunks,
        dtype=str(np.dtype(params.vehicle.m.dtype)),
        summary_only=not keep_traj,
        sim_s=sim_s,
        wall_s=wall_s,
        chunk_s=chunk_times,
        vehicle_steps=total_steps,
        steps_per_s=rate,
        steady_steps_per_s=steady,
        stats=_stats(summary),
        jax_version=jax.__version__,
        device=str(jax.devices()[0]),
    )
    files.append(_write_json(os.path.join(out_dir, "run.json"), meta, files))
    return dict(
        summary=summary,
        files=files,
        wall_s=wall_s,
        sim_s=sim_s,
        steps_per_s=rate,
        steady_steps_per_s=steady,
        settings=s,
    )


def _write_summary_csv(path: str, summary: dict) -> str:
    cols = (
        "peak_abs_ay",
        "peak_abs_ax",
        "max_abs_slip_ratio",
        "max_abs_slip_angle",
        "final_speed",
        "reached_limit",
        "finite",
    )
    units = ("m/s^2", "m/s^2", "-", "rad", "m/s", "bool", "bool")
    table = np.column_stack(
        [np.arange(len(summary["final_speed"]))] + [summary[c].astype(float) for c in cols]
    )
    header = "run," + ",".join(f"{c} [{u}]" for c, u in zip(cols, units, strict=True))
    np.savetxt(
        path, table, delimiter=",", header=header, comments="", fmt=["%d"] + ["%.6g"] * 5 + ["%d", "%d"]
    )
    return path


def _pct(x: np.ndarray, qs=(5, 50, 95)) -> dict[str, float]:
    x = x[np.isfinite(x)]
    if not len(x):
        return {f"p{q}": float("nan") for q in qs} | {"max": float("nan")}
    return {f"p{q}": float(np.percentile(x, q)) for q in qs} | {"min": float(x.min()), "max": float(x.max())}


def _stats(summary: dict) -> dict:
    n = len(summary["final_speed"])
    return dict(
        runs=n,
        non_finite=int(n - summary["finite"].sum()),
        reached_limit_fraction=float(summary["reached_limit"].mean()) if n else float("nan"),
        peak_abs_ay=_pct(summary["peak_abs_ay"]),
        max_abs_slip_ratio=_pct(summary["max_abs_slip_ratio"]),
        max_abs_slip_angle=_pct(summary["max_abs_slip_angle"]),
        final_speed=_pct(summary["final_speed"]),
    )


def format_batch_summary(summary: dict, *, rate=None, steady_rate=None, sim_s=None) -> list[str]:
    """Human-readable lines of a :func:`~evjax.plotting.batch_summary`."""
    from evjax.plotting import SLIP_ANGLE_LIMIT, SLIP_RATIO_LIMIT

    st = _stats(summary)
    fmt = lambda d, u: "  ".join(f"{k} {v:.3g}" for k, v in d.items()) + (f" {u}" if u else "")  # noqa: E731
    lines = [
        f"peak |ay|:          {fmt(st['peak_abs_ay'], 'm/s^2')}",
        f"max |slip ratio|:   {fmt(st['max_abs_slip_ratio'], '')}",
        f"max |slip angle|:   {fmt(st['max_abs_slip_angle'], 'rad')}",
        f"final speed:        {fmt(st['final_speed'], 'm/s')}",
        f"reached the friction limit (any wheel |slip ratio| > {SLIP_RATIO_LIMIT:g} or |slip angle| > "
        f"{SLIP_ANGLE_LIMIT:g} rad): {100 * st['reached_limit_fraction']:.1f} % "
        f"({int(summary['reached_limit'].sum())}/{st['runs']})",
        f"non-finite runs: {st['non_finite']}",
    ]
    if rate is not None:
        line = f"throughput: {rate:.3g} vehicle-steps/s overall ({sim_s:.1f} s, including compilation)"
        if steady_rate is not None:
            line += f", {steady_rate:.3g} vehicle-steps/s after the first chunk"
        lines.append(line)
    return lines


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


#: Time step of the simulated truth in ``estimate`` [s] (the sensors sample every 10th step).
ESTIMATE_DT = 1e-3


def _load_gains_arg(path: str | None):
    """The observer gains of ``--gains`` (default gains when None), in JAX's default float."""
    import jax.numpy as jnp

    from evjax.observer import default_gains, load_gains

    if path is None:
        return default_gains()
    if not os.path.isfile(path):
        raise UsageError(f"--gains: {path}: no such file")
    try:
        return load_gains(path, dtype=jnp.asarray(0.0).dtype)
    except (ValueError, TypeError, OSError, UnicodeDecodeError) as exc:
        text = str(exc)
        raise UsageError(f"--gains: {text if text.startswith(path) else f'{path}: {text}'}") from None


def _read_mbds(path: str, s: EstimateSettings):
    from evjax.logs import read_mbds_log

    return read_mbds_log(path, start=s.start, duration=s.duration, filtered=s.filtered)


#: Log readers by file extension: ``reader(path, settings) -> evjax.logs.LogData``.
#: Only the bundled real log's layout for now; a reader of another format
#: returns the same LogData, and the rest of 'estimate --log' is unchanged.
LOG_READERS: dict[str, Callable] = {".npz": _read_mbds}


def _read_log_arg(s: EstimateSettings):
    """The log of ``--log`` as LogData; errors name the option, the file and the problem."""
    from evjax.logs import MBDS_COLUMNS, MBDS_SIDESLIP_PATH

    path = MBDS_SIDESLIP_PATH if s.log == "mbds" else s.log
    if not os.path.isfile(path):
        raise UsageError(f"--log: {path}: no such file ('mbds' names the bundled real log)")
    ext = os.path.splitext(path)[1].lower()
    if ext not in LOG_READERS:
        raise UsageError(
            f"--log: {path}: unsupported log format {ext or '(no extension)'!r}; readable: "
            f"{', '.join(LOG_READERS)} of the bundled real log's layout (columns {', '.join(MBDS_COLUMNS)})"
        )
    try:
        return LOG_READERS[ext](path, s)
    except ValueError as exc:
        text = str(exc)
        option = next((o for o in ("duration", "start") if text.startswith(o + ":")), None)
        if option:
            raise UsageError(f"--{option}: {text.split(':', 1)[1].strip()} (log {path})") from None
        raise UsageError(f"--log: {text}") from None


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


def _finite(*trees) -> bool:
    import jax

    leaves = [x for t in trees if t is not None for x in jax.tree_util.tree_leaves(t)]
    return all(np.isfinite(np.asarray(x)).all() for x in leaves)


def _gains_dict(gains) -> dict:
    return {k: float(np.asarray(v)) for k, v in gains._asdict().items()}


def _estimate_simulated(s: EstimateSettings, out_dir: str, *, title=None, log=print) -> dict:
    import jax

    from evjax import maneuvers
    from evjax.estimation import run_estimators, save_estimates, simulate_and_measure
    from evjax.estimation_plots import plot_estimates
    from evjax.observer import format_errors
    from evjax.sensors import SensorConfig, default_sensor_params

    _check_maneuver(s.maneuver)
    if s.duration is not None:
        _num_steps(s.duration, ESTIMATE_DT)
    gains = _load_gains_arg(s.gains)
    try:
        man = maneuvers.build(s.maneuver, dt=ESTIMATE_DT, duration=s.duration, seed=s.seed)
    except ValueError as exc:
        raise UsageError(f"--maneuver {s.maneuver}: {exc}") from None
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
        sensor_params=default_sensor_params().scale_noise(s.noise),
        sensor_config=sensors,
    )
    res = run_estimators(truth, meas, gains=gains, with_ekf=s.ekf)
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
    finite = _finite(res["observer"], res["ekf"])
    skipped = int(np.asarray(res["ekf_info"].status).sum()) if s.ekf else None
    log(
        f"{s.maneuver}: {man.duration:g} s, truth Magic Formula tire (lag drive), "
        f"sensors: defaults x {s.noise:g}, "
        f"seed {s.seed}; estimators: Dugoff model, mu = {float(gains.mu):g}, gains "
        f"{'from ' + s.gains if s.gains else 'default'}; simulated and estimated in {est_s:.2f} s "
        f"(including compilation)"
    )
    for line in table:
        log("  " + line)
    if skipped:
        log(f"  EKF corrections skipped: {skipped}")
    if not finite:
        log("  NON-FINITE estimates")
    meta = dict(
        kind="simulated",
        settings=dataclasses.asdict(s),
        duration=man.duration,
        samples=int(meas.time.shape[0]),
        truth="magic formula tire, lag drive",
        errors=res["errors"],
        gains=_gains_dict(gains),
        ekf_skipped_corrections=skipped,
        finite=bool(finite),
        wall_s=time.perf_counter() - t0,
        jax_version=jax.__version__,
        device=str(jax.devices()[0]),
    )
    files.append(_write_json(os.path.join(out_dir, "errors.json"), meta, files))
    return dict(
        errors=res["errors"],
        files=files,
        wall_s=time.perf_counter() - t0,
        settings=s,
        estimates=estimates,
        truth=truth,
        meas=meas,
        table=table,
    )


def _estimate_log(s: EstimateSettings, out_dir: str, *, title=None, log=print) -> dict:
    import jax

    from evjax.estimation import run_on_log, save_estimates
    from evjax.estimation_plots import plot_sideslip
    from evjax.observer import format_errors

    gains = _load_gains_arg(s.gains) if s.gains else None  # None: the log's own mu
    data = _read_log_arg(s)

    t0 = time.perf_counter()
    res = run_on_log(data, gains=gains, baseline=s.ekf)
    jax.block_until_ready((res["observer"], res["baseline"]))
    est_s = time.perf_counter() - t0
    obs, base, base_name = res["observer"], res["baseline"], res["baseline_name"]

    os.makedirs(out_dir, exist_ok=True)
    groups = dict(observer=obs, meas=data.meas, ref=data.reference)
    if base is not None:
        groups["ekf" if base_name == "EKF" else "lkf"] = base
    files = [save_estimates(os.path.join(out_dir, "estimates.npz"), **groups)]
    beta = {"observer": obs.sideslip}
    if base is not None:
        beta[base_name] = base["sideslip"]
    if "sideslip" in data.reference:
        files += plot_sideslip(
            out_dir, data.meas.time, data.reference["sideslip"], beta, title=title or f"{data.name}: sideslip"
        )
    table = format_errors(res["errors"])
    finite = _finite(obs, base)
    used_mu = float(res["gains"].mu)
    log(
        f"log {data.name}: {data.duration:g} s from t = {float(data.meas.time[0]):g} s, "
        f"{int(data.meas.time.shape[0])} samples; "
        f"observer gains {'from ' + s.gains if s.gains else 'default'}, "
        f"mu = {used_mu:g}; estimated in {est_s:.2f} s (including compilation)"
    )
    for note in data.notes:
        log("  " + note)
    for line in table:
        log("  " + line)
    for name, errs in res["errors"].items():
        if "sideslip" in errs:
            e = errs["sideslip"]
            rmse, worst = np.rad2deg(e["rmse"]), np.rad2deg(e["max"])
            log(f"  {name} sideslip: RMSE {rmse:.3f} deg, max {worst:.3f} deg")
    if not finite:
        log("  NON-FINITE estimates")
    meta = dict(
        kind="log",
        settings=dataclasses.asdict(s),
        log=data.name,
        duration=data.duration,
        samples=int(data.meas.time.shape[0]),
        notes=list(data.notes),
        errors=res["errors"],
        baseline=base_name,
        gains=_gains_dict(res["gains"]),
        linear_kf_noise=None
        if res["lkf_noise"] is None
        else {k: np.asarray(v).tolist() for k, v in res["lkf_noise"]._asdict().items()},
        finite=bool(finite),
        wall_s=time.perf_counter() - t0,
        jax_version=jax.__version__,
    )
    files.append(_write_json(os.path.join(out_dir, "errors.json"), meta, files))
    return dict(
        errors=res["errors"],
        files=files,
        wall_s=time.perf_counter() - t0,
        settings=s,
        estimates=dict(observer=obs, baseline=base),
        data=data,
        table=table,
    )


# ----------------------------------------------------------------------------
# Commands


def _cmd_simulate(args) -> int:
    s = RunSettings(
        maneuver=args.maneuver,
        tire=args.tire,
        drive=args.drive,
        integrator=args.integrator,
        dt=args.dt,
        duration=args.duration,
        seed=args.seed,
        stride=args.stride,
        batch=args.batch,
        chunk=args.chunk,
        memory_budget=args.memory_budget,
        summary_only=args.summary_only,
    )
    if s.batch is None and (args.summary_only or args.chunk is not None):
        raise UsageError("--summary-only, --chunk: only with --batch")
    out_dir = args.out or os.path.join("evjax_out", args.maneuver)
    result = run_batch(s, out_dir) if s.batch is not None else run_single(s, out_dir)
    print(f"wrote {len(result['files'])} files to {os.path.abspath(out_dir)}")
    return 0


def _cmd_estimate(args) -> int:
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
    )
    out_dir = args.out or os.path.join("evjax_out", "estimate", name)
    result = run_estimate(s, out_dir)
    print(f"wrote {len(result['files'])} files to {os.path.abspath(out_dir)}")
    return 0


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


def run_tune(config, out_dir: str, *, init_path: str | None = None, log=print) -> dict:
    """Tune the observer's gains (:func:`identification.tuning.run`); write its three files."""
    from evjax.observer import load_gains
    from identification import tuning

    init = None
    if init_path is not None:
        try:
            init = load_gains(init_path)
        except (OSError, ValueError) as exc:
            raise UsageError(f"--init: {exc}") from None
        try:
            tuning.to_unconstrained(init, config.free)
        except ValueError as exc:
            raise UsageError(f"--init: {exc}") from None
    return tuning.run(config, out_dir, init=init, log=log)


def _cmd_tune(args) -> int:
    kwargs = dict(
        manoeuvres=args.manoeuvres,
        steps=args.steps,
        duration=args.duration,
        seed=args.seed,
        learning_rate=args.lr,
        paper_duration=args.paper_duration,
    )
    if args.free is not None:
        kwargs["free"] = args.free
    result = run_tune(tune_config(**kwargs), args.out, init_path=args.init)
    print(f"wrote {len(result['files'])} files to {os.path.abspath(args.out)}")
    return 0


def _cmd_maneuvers(args) -> int:
    from evjax import maneuvers

    items = maneuvers.list_maneuvers()
    width = max(len(name) for name, _ in items)
    for name, description in items:
        print(f"{name:<{width}}  {description}")
    return 0


@dataclasses.dataclass
class DemoContext:
    """State shared by the demo's stages.

    Attributes:
      out_dir: the demo's output folder; each stage writes to
        ``out_dir/<stage name>``.
      quick: the small version (for tests).
      results: each finished stage's returned dict, by stage name (a later
        stage, e.g. an estimator, can use ``results["paper"]["trajectory"]``).
    """

    out_dir: str
    quick: bool
    results: dict = dataclasses.field(default_factory=dict)

    def stage_dir(self, name: str) -> str:
        return os.path.join(self.out_dir, name)


def _stage_paper(ctx: DemoContext) -> dict:
    """The paper's manoeuvre on the default vehicle: npz, CSV, plots."""
    s = RunSettings(maneuver="paper", duration=2.0 if ctx.quick else None)
    return run_single(s, ctx.stage_dir("paper"), title="paper manoeuvre")


def _stage_random_batch(ctx: DemoContext) -> dict:
    """A batch of random manoeuvres (1000 x 10 s; 20 x 2 s with --quick)."""
    n, duration = (20, 2.0) if ctx.quick else (1000, DEFAULT_BATCH_DURATION)
    s = RunSettings(maneuver="random", batch=n, duration=duration, seed=0)
    return run_batch(s, ctx.stage_dir("random_batch"))


def _stage_estimation(ctx: DemoContext) -> dict:
    """The paper manoeuvre (Magic Formula truth, noisy sensors) estimated by the observer and the EKF."""
    s = EstimateSettings(maneuver="paper", duration=2.0 if ctx.quick else None)
    return run_estimate(s, ctx.stage_dir("estimation"), title="paper manoeuvre")


def _stage_tune(ctx: DemoContext) -> dict:
    """A short tuning run of the observer's gains (16 manoeuvres x 3 s, 40 steps; --quick: 4 x 1 s)."""
    if ctx.quick:
        config = tune_config(
            manoeuvres=4,
            duration=1.0,
            steps=3,
            paper_duration=1.0,
            start=0.2,
            robustness_manoeuvres=1,
            eval_every=0,
        )
    else:
        config = tune_config(manoeuvres=16, duration=3.0, steps=40, eval_every=5)
    return run_tune(config, ctx.stage_dir("tune"))


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """What ``evjax fit`` fits, as given on the command line (SI units)."""

    logs: tuple[str, ...]
    free: str = "cx,cy,mu"
    segment: float = 1.0
    optimizer: str = "lbfgs"
    steps: int = 100
    loss: str = "l2"
    lateral: bool = False
    mu: float = 0.9
    mask_missing: bool = False
    start: float | None = None
    duration: float | None = None
    uncertainty: bool = True


def _without_source(message: str, *sources) -> str:
    """``message`` without a leading ``"SOURCE: "`` (the reader's own naming of
    the file), so that the command names the file once."""
    for source in sources:
        if source and message.startswith(f"{source}: "):
            return message[len(source) + 2:]
    return message


def _read_fit_logs(s: FitSettings):
    """The logs of ``s`` (and the base parameters: the logged car's for 'mbds')."""
    from evjax.logs import mbds_params
    from evjax.params import default_params
    from identification.logs import LogError, mbds_log, read_log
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
                logs.append(mbds_log())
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
    return out, params if params is not None else default_params("dugoff")


def run_fit(
    s: FitSettings, out_dir: str, *, log=print, progress=lambda line: print(line, file=sys.stderr, flush=True)
) -> dict:
    """Fit ``s.free`` to the logs; print the table; write fit.json and plots to ``out_dir``.

    Returns:
      ``dict(result=FitResult, files=[...], errors=..., settings=...)``.
    """
    from identification.fit import FitConfig, fit, plot_fit, prediction_errors

    try:
        config = FitConfig(
            free=s.free,
            segment=s.segment,
            lateral_only=s.lateral,
            optimizer=s.optimizer,
            steps=s.steps,
            loss=s.loss,
        )
    except ValueError as exc:
        msg = str(exc)
        option = "--free" if msg.startswith("free") else "--segment" if "segment" in msg else "--steps"
        raise UsageError(f"{option}: {msg}") from None
    logs, params = _read_fit_logs(s)
    samples = sum(g.num_samples for g in logs)
    log(
        f"fit: {len(logs)} log(s), {samples} samples at {logs[0].dt:g} s; free {', '.join(config.free)}; "
        f"{'lateral-only' if s.lateral else 'full'} model, segments of {s.segment:g} s, {s.optimizer}, "
        f"{s.loss} loss, at most {s.steps} iterations"
    )
    try:
        result = fit(logs, params, mu=s.mu, config=config, uncertainty=s.uncertainty, progress=progress)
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
    before = prediction_errors(logs, params, mu=s.mu, config=config)
    after = prediction_errors(logs, result.params, mu=result.mu, config=config)
    for sig, rms in after["rms"].items():
        log(f"  RMS error {sig}: start {before['rms'][sig]:.4g}, fitted {rms:.4g}")
    os.makedirs(out_dir, exist_ok=True)
    meta = dict(
        result.to_json(), settings=dataclasses.asdict(s), rms_start=before["rms"], rms_fitted=after["rms"]
    )
    files = plot_fit(result, out_dir)
    files.append(_write_json(os.path.join(out_dir, "fit.json"), meta, files))
    return dict(result=result, files=files, errors=dict(start=before, fitted=after), settings=s)


def _cmd_fit(args) -> int:
    s = FitSettings(
        logs=tuple(args.logs),
        free=args.free,
        segment=args.segment,
        optimizer=args.optimizer,
        steps=args.steps,
        loss=args.loss,
        lateral=args.lateral,
        mu=args.mu,
        mask_missing=args.mask_missing,
        start=args.start,
        duration=args.duration,
    )
    result = run_fit(s, args.out)
    print(f"wrote {len(result['files'])} files to {os.path.abspath(args.out)}")
    return 0


def _stage_fit(ctx: DemoContext) -> dict:
    """Fit cx, cy, mu of a Dugoff model to the example log (Magic Formula truth); --quick: 2 s, 3 steps."""
    if ctx.quick:
        # Compilation dominates: Adam (one gradient in the loop, L-BFGS's
        # line search adds a second) and no standard errors (a Jacobian).
        s = FitSettings(
            logs=("example",), duration=2.0, segment=0.5, steps=3, optimizer="adam", uncertainty=False
        )
    else:
        # Huber: Dugoff cannot follow the Magic Formula truth in wheel spin,
        # and with l2 those residuals dominate the fit (README, Fitting).
        s = FitSettings(logs=("example",), steps=60, loss="huber")
    return run_fit(s, ctx.stage_dir("fit"))


#: The demo's stages, run in order: ``(name, function(ctx) -> dict)``.
#: Later stages (fitting, tuning) are appended here.
DEMO_STAGES: list[tuple[str, Callable[[DemoContext], dict]]] = [
    ("paper", _stage_paper),
    ("random_batch", _stage_random_batch),
    ("estimation", _stage_estimation),
    ("tune", _stage_tune),
    ("fit", _stage_fit),
]


def _cmd_demo(args) -> int:
    ctx = DemoContext(out_dir=args.out, quick=args.quick)
    t0 = time.perf_counter()
    for i, (name, stage) in enumerate(DEMO_STAGES, 1):
        print(f"[{i}/{len(DEMO_STAGES)}] {name}: {(stage.__doc__ or '').strip().splitlines()[0]}")
        ts = time.perf_counter()
        ctx.results[name] = stage(ctx)
        print(
            f"[{i}/{len(DEMO_STAGES)}] {name}: done in {time.perf_counter() - ts:.1f} s, "
            f"outputs in {os.path.abspath(ctx.stage_dir(name))}"
        )
    print(
        f"demo finished in {time.perf_counter() - t0:.1f} s; "
        f"outputs written to {os.path.abspath(ctx.out_dir)}"
    )
    return 0
