"""``evjax simulate`` (one manoeuvre, a batch of random ones, or a sweep or Monte Carlo set of the
car's parameters) and ``evjax maneuvers``."""


from __future__ import annotations

import dataclasses
import math
import os
import shutil
import time

import numpy as np

from evjax.cli.common import (
    DEFAULT_BATCH_DURATION,
    DEFAULT_BATCH_STRIDE,
    DEFAULT_MEMORY_BUDGET_GIB,
    UsageError,
    build_maneuver,
    car_line,
    check_maneuver,
    check_stride,
    load_params,
    load_vehicle,
    mb,
    num_steps,
    params_record,
    pick,
    print_progress,
    print_wrote,
    progress_line,
    road_note,
    write_run_json,
)

# ----------------------------------------------------------------------------
# Running simulations (shared by 'simulate' and 'demo')


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """What to simulate, as given on the command line (SI units)."""

    maneuver: str | None  # a registered name, or a manoeuvre file (.toml); None with inputs
    inputs: str | None = None  # an inputs file to replay (evjax.maneuvers.inputs)
    interpolation: str | None = None  # with inputs: "linear" or "previous"
    tire: str | None = None  # the tire model; None: the --params file's, else dugoff
    params: str | None = None  # the vehicle file; None: the default car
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
    sweep: list[str] | None = None  # --sweep NAME=LO:HI:N or NAME=V1,V2,... (evjax.sweep)
    monte_carlo: int | None = None  # --monte-carlo N
    vary: list[str] | None = None  # --vary NAME=SD, NAME=P% or NAME=LO:HI


def _params_and_config(s: RunSettings, stride: int):
    """The car of ``s`` (its vehicle file or the default, with ``s.tire``'s model where
    given), and the SimConfig of ``s`` at output stride ``stride``; the drive's own
    checks (e.g. the DTC's sampling period against ``--dt``) made here, before any
    output folder exists."""
    from evjax.powertrain.drives import DRIVES
    from evjax.simulator import SimConfig

    params = load_params(s.params, tire=s.tire)
    config = SimConfig(integrator=s.integrator, drive=s.drive, output_stride=stride)
    try:
        DRIVES[s.drive].check(params, config, s.dt)
    except ValueError as exc:
        raise UsageError(f"--drive {s.drive}: {exc}") from None
    return params, config


def _chunk_size(s: RunSettings, n: int, steps: int, samples: int, itemsize: int, devices: int,
                keep_traj: bool) -> int:
    """Members per chunk of a batch or a sweep: ``--chunk`` rounded up to a multiple of
    the device count (so a chunk splits evenly over them), else as many as
    ``--memory-budget`` allows (:func:`evjax.runner.plan_chunk`)."""
    from evjax import runner

    try:
        chunk = s.chunk and math.ceil(min(s.chunk, n) / devices) * devices
        return chunk or runner.plan_chunk(n, steps, samples, itemsize=itemsize,
                                          memory_budget=int(s.memory_budget * 2**30), devices=devices,
                                          trajectories=keep_traj)
    except ValueError as exc:
        raise UsageError(f"--memory-budget: {exc}") from None


def is_maneuver_file(name: str | None) -> bool:
    """Whether a ``--maneuver`` value names a manoeuvre file (it ends in ``.toml``)."""
    return name is not None and name.lower().endswith(".toml")


@dataclasses.dataclass(frozen=True)
class Prepared:
    """A single run's manoeuvre, built and checked before any output is written.

    Attributes:
      maneuver: the :class:`~evjax.Maneuver`.
      label: what the summary lines and plot titles call it.
      lines: extra summary lines (how an inputs file was read).
      record: what ``run.json`` records of its source (files as absolute paths).
    """

    maneuver: object
    label: str
    lines: tuple[str, ...] = ()
    record: dict = dataclasses.field(default_factory=dict)


def _inputs_lines(info, s: RunSettings) -> tuple[str, ...]:
    rate = f"{info.rows} rows at {1.0 / info.period:.6g} Hz (period {info.period:.6g} s)"
    if info.interpolation is None:
        grid = f"used as they are at dt {s.dt:g} s (no interpolation)"
    else:
        how = "linear interpolation" if info.interpolation == "linear" else "zero-order hold (previous)"
        grid = f"resampled onto dt {s.dt:g} s by {how}"
    v0 = float(info.maneuver.v0)
    source = {
        "v0 column": "the v0 column",
        "vx column": "the first vx sample",
        "v_ref": "the first v_ref sample",
        "default": "no v0, vx or v_ref column: 0",
    }[info.v0_source]
    lines = (f"  inputs: {rate}, {grid}; v0 {v0:g} m/s from {source}",)
    return lines + tuple(f"  inputs: {note}" for note in info.notes)


def prepare_maneuver(s: RunSettings) -> Prepared:
    """The manoeuvre of ``s``: a registered one by name, a manoeuvre file, or
    an inputs file; every error a UsageError naming the option (raised before
    any output folder is made)."""
    from evjax.maneuvers.file import ManeuverFileError, build_spec, read_maneuver_spec
    from evjax.maneuvers.inputs import InputError, read_inputs_file

    if s.inputs is not None:
        try:
            info = read_inputs_file(s.inputs, dt=s.dt, interpolation=s.interpolation or "linear")
        except (InputError, FileNotFoundError) as exc:
            raise UsageError(f"--inputs: {exc}") from None
        record = dict(
            file=os.path.abspath(s.inputs),
            rows=info.rows,
            period=info.period,
            rate_hz=1.0 / info.period,
            interpolation=info.interpolation or "none (the rows are the steps)",
            v0=float(info.maneuver.v0),
            v0_source=info.v0_source,
            ignored=list(info.ignored),
            notes=list(info.notes),
        )
        return Prepared(info.maneuver, f"inputs {s.inputs}", _inputs_lines(info, s), dict(inputs=record))
    if is_maneuver_file(s.maneuver):
        if s.duration is not None:
            num_steps(s.duration, s.dt)
        try:
            spec = read_maneuver_spec(s.maneuver)
            man = build_spec(spec, dt=s.dt, duration=s.duration, source=s.maneuver)
        except (ManeuverFileError, FileNotFoundError) as exc:
            raise UsageError(f"--maneuver: {exc}") from None
        record = dict(file=os.path.abspath(s.maneuver), maneuver=spec.name, args=spec.args)
        return Prepared(man, f"{spec.name} ({s.maneuver})", (), dict(maneuver_file=record))
    check_maneuver(s.maneuver)
    if s.duration is not None:
        num_steps(s.duration, s.dt)
    return Prepared(build_maneuver(s.maneuver, dt=s.dt, duration=s.duration, seed=s.seed), s.maneuver)


def simulate_one(
    s: RunSettings, out_dir: str, *, title: str | None = None, log=print, prepared: Prepared | None = None
) -> dict:
    """Simulate one manoeuvre; write npz, CSV, plots and run.json to ``out_dir``.

    Args:
      s: the settings.
      out_dir: the output folder (made here, after every check).
      title: the plots' title; default the manoeuvre's label.
      log: where the summary lines go.
      prepared: the manoeuvre, from :func:`prepare_maneuver` (default: made
        from ``s`` here).

    Returns:
      ``dict(trajectory=Trajectory, files=[...], wall_s=..., sim_s=...,
      settings=...)``.
    """
    import jax

    from evjax.io import save_csv, save_npz
    from evjax.plotting import plot_trajectory
    from evjax.powertrain.drives import DRIVES
    from evjax.simulator import simulate
    from evjax.trajectory import TRAJECTORY_FIELDS

    prepared = prepared or prepare_maneuver(s)
    man = prepared.maneuver
    steps = man.num_steps
    stride = s.stride or 1
    check_stride(stride, steps)
    params, config = _params_and_config(s, stride)

    t0 = time.perf_counter()
    traj = jax.block_until_ready(simulate(params, man, config, motor_outputs=DRIVES[s.drive].motor_rate))
    motor = traj.motor
    sim_s = time.perf_counter() - t0

    os.makedirs(out_dir, exist_ok=True)
    files = [save_npz(os.path.join(out_dir, "trajectory.npz"), traj)]
    if motor is not None:
        # Per motor at the vehicle rate (evjax.powertrain.dtc.MotorTrajectory): (T, 4) each.
        path = os.path.join(out_dir, "motor.npz")
        arrays = {f: np.asarray(getattr(motor, f)) for f in motor._fields}
        np.savez(path, time=np.asarray(traj.time), **arrays)
        files.append(path)
    files.append(save_csv(os.path.join(out_dir, "trajectory.csv"), traj))
    files += plot_trajectory(traj, out_dir, title=title or prepared.label)
    wall_s = time.perf_counter() - t0

    a = {f: np.asarray(getattr(traj, f)) for f in ("ay", "vx", "vy", "slip_ratio", "slip_angle")}
    finite = all(np.isfinite(np.asarray(getattr(traj, f))).all() for f in TRAJECTORY_FIELDS)
    log(
        f"{prepared.label}: {man.duration:g} s, {steps} steps of {s.dt:g} s, {car_line(s.params, params)}, "
        f"{s.drive} drive, "
        f"{s.integrator}; simulated in {sim_s:.2f} s (including compilation)"
    )
    for line in prepared.lines:
        log(line)
    log(
        f"  peak |ay| {np.abs(a['ay']).max():.2f} m/s^2, "
        f"max |slip ratio| {np.abs(a['slip_ratio']).max():.3f}, "
        f"max |slip angle| {np.abs(a['slip_angle']).max():.3f} rad, "
        f"final speed {math.hypot(a['vx'][-1], a['vy'][-1]):.2f} m/s"
        + ("" if finite else "; NON-FINITE values")
    )
    meta = dict(
        num_steps=steps,
        output_stride=stride,
        samples=int(traj.time.shape[0]),
        duration=man.duration,
        dtype=str(traj.time.dtype),
        finite=bool(finite),
        sim_s=sim_s,
        wall_s=wall_s,
        vehicle=params_record(s.params, params),
        **prepared.record,
    )
    files.append(write_run_json(os.path.join(out_dir, "run.json"), files, "single", s, meta))
    return dict(trajectory=traj, files=files, wall_s=wall_s, sim_s=sim_s, settings=s)


def simulate_many(
    s: RunSettings,
    out_dir: str,
    *,
    title: str | None = None,
    log=print,
    progress=print_progress,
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
    from evjax.plotting import plot_batch_paths, plot_batch_summary

    t_start = time.perf_counter()
    check_maneuver(s.maneuver)
    if s.maneuver != "random":
        raise UsageError(
            f"--batch: needs --maneuver random (got {s.maneuver!r}, which is deterministic: "
            "a batch of it would be N identical runs)"
        )
    n = s.batch
    duration = s.duration if s.duration is not None else DEFAULT_BATCH_DURATION
    steps = num_steps(duration, s.dt)
    if s.stride is not None:
        stride = s.stride
        check_stride(stride, steps)
    else:
        stride = math.gcd(steps, DEFAULT_BATCH_STRIDE)
    devices = batch_multiple()
    params, config = _params_and_config(s, stride)
    itemsize = np.dtype(params.vehicle.m.dtype).itemsize
    samples = steps // stride
    keep_traj = not s.summary_only
    chunk = _chunk_size(s, n, steps, samples, itemsize, devices, keep_traj)
    n_chunks = math.ceil(n / chunk)
    log(
        f"random batch: {n} manoeuvres x {duration:g} s ({steps} steps of {s.dt:g} s), seed {s.seed}, "
        f"{car_line(s.params, params)}, {s.drive} drive, {s.integrator}; "
        f"{n_chunks} chunk(s) of {chunk} on {devices} device(s)"
    )
    log(
        f"  memory: output {mb(trajectory_nbytes(n, samples, itemsize))} on disk"
        + (" (not kept: --summary-only)" if not keep_traj else "")
        + f" ({samples} samples per run, stride {stride} = {stride * s.dt * 1e3:g} ms); per chunk about "
        f"{mb(chunk * runner.bytes_per_maneuver(steps, samples, itemsize, trajectories=keep_traj))}"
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
            progress_line(done, total, elapsed, times, chunk, steps)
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
    files.append(write_summary_csv(os.path.join(out_dir, "summary.csv"), summary))
    files += plot_batch_summary(summary, out_dir, title=title or f"{n} random manoeuvres")
    if keep_traj:
        files += plot_batch_paths(first, out_dir, title=title or f"{n} random manoeuvres")
    wall_s = time.perf_counter() - t_start
    for line in format_batch_summary(summary, rate=rate, steady_rate=steady, sim_s=sim_s):
        log("  " + line)
    meta = dict(
        batch=n, duration=duration, num_steps=steps, output_stride=stride, samples=samples,
        chunk=chunk, chunks=n_chunks, dtype=str(np.dtype(params.vehicle.m.dtype)), summary_only=not keep_traj,
        sim_s=sim_s, wall_s=wall_s, chunk_s=chunk_times, vehicle_steps=total_steps,
        steps_per_s=rate, steady_steps_per_s=steady, stats=batch_stats(summary),
        vehicle=params_record(s.params, params),
    )
    files.append(write_run_json(os.path.join(out_dir, "run.json"), files, "batch", s, meta))
    return dict(
        summary=summary, files=files, wall_s=wall_s, sim_s=sim_s, steps_per_s=rate, steady_steps_per_s=steady,
        settings=s,
    )


def simulate_sweep(
    s: RunSettings,
    out_dir: str,
    *,
    title: str | None = None,
    log=print,
    progress=print_progress,
) -> dict:
    """Simulate one manoeuvre over a grid of parameter values (``s.sweep``) or over
    ``s.monte_carlo`` parameter sets drawn from ``s.vary`` (:mod:`evjax.sweep`).

    Everything is parsed and checked first (the names, the values, every
    member's physical range, the chunking), before the output folder is
    created or anything compiles. Every member runs the same manoeuvre
    (for ``random``, the one of ``--seed``), its friction replaced or
    scaled by ``mu`` / ``mu_scale`` where given. The default stride is the
    batch's (every 10th step where it divides the steps): a sweep keeps
    one trajectory per member.

    Writes ``summary.csv`` (one row per member: its parameter values, then
    its statistics), ``trajectory.npz`` (leading axis: the member) unless
    ``s.summary_only``, one plot (:func:`evjax.plotting.plot_sweep`) and
    ``run.json``.

    Returns:
      ``dict(sets=ParameterSets, summary=..., files=[...], wall_s=..., sim_s=..., settings=...)``.
    """
    from evjax import sweep
    from evjax.parallel import batch_multiple
    from evjax.plotting import plot_sweep

    t_start = time.perf_counter()
    mc = s.monte_carlo is not None
    option = "--vary" if mc else "--sweep"
    parse = sweep.parse_vary if mc else sweep.parse_sweep
    texts = s.vary if mc else s.sweep
    specs = []
    for text in texts:
        try:
            specs.append(parse(text))
        except sweep.SweepError as exc:
            raise UsageError(f"{option} {text}: {exc}") from None
    man = prepare_maneuver(s).maneuver  # a name, a manoeuvre file or an inputs file
    steps = man.num_steps
    if s.stride is not None:
        stride = s.stride
        check_stride(stride, steps)
    else:
        stride = math.gcd(steps, DEFAULT_BATCH_STRIDE)
    params, config = _params_and_config(s, stride)
    try:
        if mc:
            sets = sweep.monte_carlo_sets(params, specs, s.monte_carlo, s.seed, maneuver=man)
        else:
            sets = sweep.grid_sets(params, specs, maneuver=man)
    except sweep.SweepError as exc:
        raise UsageError(f"{option} {exc.spec}: {exc}" if exc.spec else f"{option}: {exc}") from None
    n = sets.size
    devices = batch_multiple()
    itemsize = np.dtype(params.vehicle.m.dtype).itemsize
    samples = steps // stride
    keep_traj = not s.summary_only
    chunk = _chunk_size(s, n, steps, samples, itemsize, devices, keep_traj)
    n_chunks = math.ceil(n / chunk)
    if mc:
        what = f"Monte Carlo: {n} draws of {', '.join(x.text for x in specs)}, seed {s.seed}"
    else:
        grid = " x ".join(f"{len(x.values)} {x.name}" for x in specs)
        what = f"sweep: {n} members ({grid})"
    log(
        f"{what}; {s.maneuver} {man.duration:g} s ({steps} steps of {s.dt:g} s), "
        f"{car_line(s.params, params)}, {s.drive} drive, {s.integrator}; "
        f"{n_chunks} chunk(s) of {chunk} on {devices} device(s)"
    )

    os.makedirs(out_dir, exist_ok=True)
    res = sweep.run_sweep(
        params,
        man,
        sets,
        config,
        chunk=chunk,
        trajectory=keep_traj,
        progress=lambda done, total, elapsed, times: progress(
            progress_line(done, total, elapsed, times, chunk, steps)
        ),
    )
    summary = res.summary
    files = []
    if keep_traj:
        path = os.path.join(out_dir, "trajectory.npz")
        np.savez(path, **res.trajectory)
        files.append(path)
    files.append(
        write_summary_csv(
            os.path.join(out_dir, "summary.csv"), summary, parameters=(sets.names, sets.units, sets.values)
        )
    )
    files += plot_sweep(
        sets.names, sets.units, sets.values, summary, out_dir, shape=sets.shape, title=title or s.maneuver
    )
    wall_s = time.perf_counter() - t_start
    rate = n * steps / res.sim_s
    for key, label, unit in (
        ("peak_abs_ay", "peak |ay|", "m/s^2"),
        ("max_abs_slip_angle", "max |slip angle|", "rad"),
        ("max_abs_slip_ratio", "max |slip ratio|", ""),
        ("final_speed", "final speed", "m/s"),
    ):
        x = summary[key][np.isfinite(summary[key])]
        span = f"{x.min():.4g} to {x.max():.4g}" if len(x) else "none finite"
        log(f"  {label + ':':<18} {span}{' ' + unit if unit and len(x) else ''}")
    bad = int(n - summary["finite"].sum())
    log(
        f"  non-finite runs: {bad}; reached the friction limit: {int(summary['reached_limit'].sum())}/{n}; "
        f"{rate:.3g} vehicle-steps/s ({res.sim_s:.1f} s, including compilation)"
    )
    record = dict(
        members=n,
        parameters=[dict(name=t.name, unit=t.unit) for t in sets.targets],
        values=sets.values.tolist(),
    )
    if mc:
        record |= dict(
            seed=s.seed,
            distributions=[dict(name=x.name, kind=x.kind, a=x.a, b=x.b, spec=x.text) for x in specs],
        )
    else:
        record |= dict(shape=list(sets.shape), grid={x.name: list(x.values) for x in specs})
    meta = dict(
        record,
        specs=[x.text for x in specs],
        duration=man.duration,
        num_steps=steps,
        output_stride=stride,
        samples=samples,
        chunk=chunk,
        chunks=n_chunks,
        dtype=str(np.dtype(params.vehicle.m.dtype)),
        summary_only=not keep_traj,
        sim_s=res.sim_s,
        wall_s=wall_s,
        chunk_s=res.chunk_s,
        steps_per_s=rate,
        stats=batch_stats(summary),
        vehicle=params_record(s.params, params),
    )
    kind = "monte_carlo" if mc else "sweep"
    files.append(write_run_json(os.path.join(out_dir, "run.json"), files, kind, s, meta))
    return dict(sets=sets, summary=summary, files=files, wall_s=wall_s, sim_s=res.sim_s, settings=s)


def write_summary_csv(path: str, summary: dict, *, parameters=None) -> str:
    """Write ``summary.csv``: one row per run, ``run``, then where given each
    parameter's value, then the statistics, each header with its unit.

    Args:
      path: the file.
      summary: ``{statistic: (B,) array}`` (:data:`evjax.summary.SUMMARY_FIELDS`).
      parameters: ``(names, units, values)`` with values (B, S), or None.
        Values are written with 9 significant digits, so float32 values read
        back exactly.
    """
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
    names, punits, values = parameters if parameters is not None else ((), (), np.zeros((0,)))
    values = np.asarray(values, float).reshape(len(summary["final_speed"]), len(names))
    table = np.column_stack(
        [np.arange(len(summary["final_speed"])), values] + [summary[c].astype(float) for c in cols]
    )
    header = ",".join(
        ["run"]
        + [f"{c} [{u}]" for c, u in zip(names, punits, strict=True)]
        + [f"{c} [{u}]" for c, u in zip(cols, units, strict=True)]
    )
    fmt = ["%d"] + ["%.9g"] * len(names) + ["%.6g"] * 5 + ["%d", "%d"]
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt=fmt)
    return path


def _pct(x: np.ndarray, qs=(5, 50, 95)) -> dict[str, float]:
    x = x[np.isfinite(x)]
    if not len(x):
        return {f"p{q}": float("nan") for q in qs} | {"max": float("nan")}
    return {f"p{q}": float(np.percentile(x, q)) for q in qs} | {"min": float(x.min()), "max": float(x.max())}


def batch_stats(summary: dict) -> dict:
    """Percentiles of the statistics of a batch (run.json's ``stats``)."""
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

    st = batch_stats(summary)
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


def cmd_simulate(args) -> int:
    # Each field of RunSettings is the option of its name.
    s = RunSettings(**pick(args, *(f.name for f in dataclasses.fields(RunSettings))))
    check_modes(s)
    sweeps = s.sweep is not None or s.monte_carlo is not None
    if s.batch is None and not sweeps and (args.summary_only or args.chunk is not None):
        raise UsageError("--summary-only, --chunk: only with --batch, --sweep or --monte-carlo")
    if s.inputs is None and s.interpolation is not None:
        raise UsageError("--interpolation: only with --inputs")
    if s.inputs is not None:
        if s.batch is not None:
            raise UsageError("--batch: not with --inputs (an inputs file is one run)")
        if s.duration is not None:
            raise UsageError("--duration: not with --inputs (the file's rows set the duration)")
        s = dataclasses.replace(s, interpolation=s.interpolation or "linear")
    if s.batch is not None and is_maneuver_file(s.maneuver):
        raise UsageError("--batch: needs --maneuver random, not a manoeuvre file")
    # Every input is read and checked before the output folder is made.
    prepared = prepare_maneuver(s) if s.batch is None and not sweeps else None
    if s.params is not None:
        note = road_note(s.params, load_vehicle(s.params).road)
        if note:
            print(note)
    source = s.inputs or s.maneuver
    name = os.path.splitext(os.path.basename(source))[0] if s.inputs or is_maneuver_file(source) else source
    suffix = "_sweep" if s.sweep is not None else "_mc" if s.monte_carlo is not None else ""
    out_dir = args.out or os.path.join("evjax_out", name + suffix)
    if sweeps:
        result = simulate_sweep(s, out_dir)
    elif s.batch is not None:
        result = simulate_many(s, out_dir)
    else:
        result = simulate_one(s, out_dir, prepared=prepared)
    print_wrote(result["files"], out_dir)
    return 0


def check_modes(s: RunSettings) -> None:
    """Refuse options that do not go together: one of --batch, --sweep and
    --monte-carlo; --vary only, and always, with --monte-carlo."""
    if s.sweep is not None and s.monte_carlo is not None:
        raise UsageError("--sweep, --monte-carlo: give one of them (a grid, or random draws)")
    if s.batch is not None and (s.sweep is not None or s.monte_carlo is not None):
        raise UsageError(
            "--batch: not with --sweep or --monte-carlo (a batch varies the manoeuvre; they vary the car)"
        )
    if s.vary is not None and s.monte_carlo is None:
        raise UsageError("--vary: only with --monte-carlo N (for a grid use --sweep)")
    if s.monte_carlo is not None and s.vary is None:
        raise UsageError("--monte-carlo: needs at least one --vary NAME=SD, NAME=P% or NAME=LO:HI")


def cmd_maneuvers(args) -> int:
    from evjax import maneuvers

    items = maneuvers.list_maneuvers()
    width = max(len(name) for name, _ in items)
    for name, description in items:
        print(f"{name:<{width}}  {description}")
    return 0
