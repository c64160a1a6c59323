"""The ``evjax`` command line: simulate manoeuvres, list them, run the demo.

Commands::

    evjax simulate --maneuver NAME [--batch N] [--seed S] [--tire dugoff|magic]
                   [--drive ideal|lag|dtc] [--integrator rk4|euler] [--duration S]
                   [--dt S] [--out DIR] [--stride K] [--chunk N]
    evjax maneuvers
    evjax demo [--out DIR] [--quick]

A single run writes ``trajectory.npz`` (every :class:`~evjax.Trajectory`
field, full precision), ``trajectory.csv`` (one row per sample, units in
the header), PNG plots and ``run.json`` (the settings and timings). A batch
(``--batch N``, random manoeuvres only) runs in chunks of ``--chunk``
manoeuvres with :func:`evjax.simulate_batch`, printing progress to stderr,
and writes ``trajectory.npz`` with a leading batch axis, ``summary.csv``
(one row of statistics per run), histograms and ``run.json``.

Units are SI throughout, frames as in MODEL.md section 1 (ISO 8855 body
frame; wheels FL, FR, RL, RR). The CLI runs in JAX's default float32 and
never changes JAX's global configuration.

Bad arguments print one line ``evjax <command>: error: <option>: <problem>``
to stderr and return exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable

import numpy as np

#: Default number of manoeuvres per ``simulate_batch`` call. 250 manoeuvres
#: of 10 s at 1 ms take ~1.5-2 s on two CPU cores (after compilation) and
#: 170 MB of float32 input signals (17 per step): a progress line every few
#: seconds at bounded memory.
DEFAULT_CHUNK = 250
#: Default output stride of a batch: every 10th step (10 ms at dt = 1 ms)
#: keeps 1000 runs of 10 s at 168 MB of float32 instead of 1.7 GB.
DEFAULT_BATCH_STRIDE = 10
#: Default duration of a random batch [s].
DEFAULT_BATCH_DURATION = 10.0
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


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="evjax", description="Differentiable JAX simulator of a four-in-wheel-motor EV.")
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
        default=DEFAULT_CHUNK,
        metavar="N",
        help=f"manoeuvres per simulate_batch call (default {DEFAULT_CHUNK}); "
        "with --seed and --batch it fixes which random manoeuvres are drawn",
    )
    sim.set_defaults(func=_cmd_simulate)

    man = sub.add_parser("maneuvers", help="list the manoeuvres")
    man.set_defaults(func=_cmd_maneuvers)

    demo = sub.add_parser("demo", help="the paper manoeuvre and a batch of 1000 random manoeuvres")
    demo.add_argument(
        "--out",
        metavar="DIR",
        default=os.path.join("evjax_out", "demo"),
        help="output folder (default evjax_out/demo)",
    )
    demo.add_argument("--quick", action="store_true", help="small version for tests: 20 manoeuvres of 2 s")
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
    try:
        return args.func(args)
    except UsageError as exc:
        print(f"evjax {args.command}: error: {exc}", file=sys.stderr)
        return 2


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
    chunk: int = DEFAULT_CHUNK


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
        np.savez(path, time=np.asarray(traj.time), **{f: np.asarray(getattr(motor, f)) for f in motor._fields})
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

    from evjax import maneuvers
    from evjax.io import save_npz, trajectory_nbytes
    from evjax.parallel import batch_multiple, shard_batch
    from evjax.params import default_params
    from evjax.plotting import batch_summary, plot_batch_summary
    from evjax.simulator import TRAJECTORY_FIELDS, SimConfig, simulate_batch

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
    # A chunk is a multiple of the device count, so it splits evenly over them.
    devices = batch_multiple()
    chunk = math.ceil(min(s.chunk, n) / devices) * devices
    n_chunks = math.ceil(n / chunk)
    params = default_params(s.tire)
    config = SimConfig(integrator=s.integrator, drive=s.drive, output_stride=stride)
    itemsize = np.dtype(params.vehicle.m.dtype).itemsize
    samples = steps // stride
    log(
        f"random batch: {n} manoeuvres x {duration:g} s ({steps} steps of {s.dt:g} s), seed {s.seed}, "
        f"{s.tire} tire, {s.drive} drive, {s.integrator}; {n_chunks} chunk(s) of {chunk} on {devices} device(s)"
    )
    log(
        f"  memory: output {_mb(trajectory_nbytes(n, samples, itemsize))} "
        f"({samples} samples per run, stride {stride} = {stride * s.dt * 1e3:g} ms); per chunk "
        f"{_mb(chunk * steps * _INPUT_FLOATS_PER_STEP * itemsize)} of input signals and "
        f"{_mb(trajectory_nbytes(chunk, samples, itemsize))} of output"
    )

    key = jax.random.PRNGKey(s.seed)
    parts: dict[str, list[np.ndarray]] = {f: [] for f in TRAJECTORY_FIELDS}
    chunk_times: list[float] = []
    t0 = time.perf_counter()
    done = 0
    for c in range(n_chunks):
        tc = time.perf_counter()
        try:
            man = maneuvers.random_batch(key, chunk, duration=duration, dt=s.dt, offset=c * chunk)
        except ValueError as exc:
            raise UsageError(f"--maneuver random: {exc}") from None
        if man.num_steps != steps:  # the generator's own rounding of duration / dt
            steps, samples = man.num_steps, man.num_steps // stride
            _check_stride(stride, steps)
        traj = jax.block_until_ready(simulate_batch(params, shard_batch(man), config))
        keep = min(chunk, n - done)
        for f in TRAJECTORY_FIELDS:
            parts[f].append(np.asarray(getattr(traj, f))[:keep])
        done += keep
        chunk_times.append(time.perf_counter() - tc)
        progress(_progress_line(done, n, time.perf_counter() - t0, chunk_times, chunk, steps))
    sim_s = time.perf_counter() - t0
    arrays = {f: np.concatenate(v, axis=0) for f, v in parts.items()}
    del parts

    summary = batch_summary(arrays)
    total_steps = n * steps
    rate = total_steps / sim_s
    steady = (len(chunk_times) - 1) * chunk * steps / sum(chunk_times[1:]) if len(chunk_times) > 1 else None

    os.makedirs(out_dir, exist_ok=True)
    files = [save_npz(os.path.join(out_dir, "trajectory.npz"), arrays)]
    files.append(_write_summary_csv(os.path.join(out_dir, "summary.csv"), summary))
    files += plot_batch_summary(arrays, out_dir, title=title or f"{n} random manoeuvres")
    wall_s = time.perf_counter() - t0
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
        dtype=str(arrays["time"].dtype),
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
    )
    out_dir = args.out or os.path.join("evjax_out", args.maneuver)
    result = run_batch(s, out_dir) if s.batch is not None else run_single(s, out_dir)
    print(f"wrote {len(result['files'])} files to {os.path.abspath(out_dir)}")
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


#: The demo's stages, run in order: ``(name, function(ctx) -> dict)``.
#: Later stages (estimation, fitting) are appended here.
DEMO_STAGES: list[tuple[str, Callable[[DemoContext], dict]]] = [
    ("paper", _stage_paper),
    ("random_batch", _stage_random_batch),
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
