"""Batches larger than memory: chunked, streamed to disk, summarised on the fly.

:func:`run_batch` splits N manoeuvres into chunks sized to a memory budget,
runs each chunk with :func:`evjax.simulate_batch` (sharded over every
visible device, :mod:`evjax.parallel`), and

* computes per-run summary statistics on the fly, inside the rollout's
  scan (:mod:`evjax.summary`: peak |ay| and |ax| and extreme slips over
  every step, final speed, friction-limit and finiteness flags), so a user
  who needs only those never stores a trajectory at all; and, optionally,
* streams each chunk's trajectory into one ``.npy`` file per field
  (:func:`numpy.lib.format.open_memmap`), written while the next chunk is
  being simulated, so the host holds at most two chunks at any time;
  :func:`pack_npz` turns the folder into one ``.npz`` without loading it.

Manoeuvres come from a function ``make(offset, size)`` returning a batched
:class:`~evjax.maneuvers.signals.Maneuver` of ``size`` members starting at member
``offset`` (e.g. ``functools.partial(maneuvers.random_batch, key,
duration=10.0)`` with its ``offset`` keyword), so member i does not
depend on the chunking; or a :class:`~evjax.maneuvers.RandomBatch`
(``maneuvers.random_source``, what ``evjax simulate --batch`` uses), whose
signals the rollout builds from the members' random numbers: no signals
are drawn, checked or stored, and a chunk of 1280 ten-second manoeuvres
took 0.92 s instead of 1.76 s (``benchmarks/bench_runner.py``, README).

Memory model (bytes per manoeuvre, ``itemsize`` 4 for float32): the input
signals, 17 numbers per step, twice (the manoeuvre and the rollout's
time-major copy); the trajectory, 42 numbers per kept sample, three times
(the scan's output, its batch-major copy, the host copy); with
``trajectories=False`` no trajectory is made. A chunk is the largest
multiple of the device count whose footprint fits the budget. A
:class:`~evjax.maneuvers.RandomBatch` holds no signals (about 60 random
numbers per manoeuvre, and one chunk of steps of signals per tile of the
rollout), so for it the model is an upper bound: chunks keep the size a
stored batch would have, which keeps the progress reports as frequent.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
import zipfile
from collections.abc import Callable

import numpy as np

from evjax.maneuvers.signals import Maneuver
from evjax.params import Params
from evjax.simulator import SimConfig, simulate_batch
from evjax.summary import SUMMARY_FIELDS, summary_statistics  # noqa: F401 (evjax.runner's API)
from evjax.trajectory import PER_WHEEL_FIELDS, TRAJECTORY_FIELDS

#: Input signals per step of a manoeuvre (steer, torque x4, brake x4, mu x4,
#: slope, v_ref, speed_control, path_follow).
INPUT_FLOATS_PER_STEP = 17

#: Numbers per kept trajectory sample (scalar fields plus four per per-wheel field).
TRAJECTORY_FLOATS_PER_SAMPLE = len(TRAJECTORY_FIELDS) - len(PER_WHEEL_FIELDS) + 4 * len(PER_WHEEL_FIELDS)


def bytes_per_maneuver(steps: int, samples: int, itemsize: int, *, trajectories: bool = True) -> int:
    """Memory one manoeuvre of a chunk needs (the model in the module docstring) [bytes]."""
    inputs = 2 * steps * INPUT_FLOATS_PER_STEP
    outputs = 3 * samples * TRAJECTORY_FLOATS_PER_SAMPLE if trajectories else 0
    return (inputs + outputs) * int(itemsize)


def plan_chunk(n: int, steps: int, samples: int, *, itemsize: int, memory_budget: int, devices: int = 1,
               trajectories: bool = True, max_chunk: int | None = None) -> int:
    """Manoeuvres per chunk: the most that fit ``memory_budget``, a multiple of ``devices``.

    Raises:
      ValueError: when not even one manoeuvre per device fits the budget,
        naming what it would need.
    """
    if not (isinstance(memory_budget, int | float) and memory_budget > 0):
        raise ValueError(f"memory_budget: must be a positive number of bytes, got {memory_budget!r}")
    per = bytes_per_maneuver(steps, samples, itemsize, trajectories=trajectories)
    fit = int(memory_budget // per)
    if fit < devices:
        raise ValueError(
            f"memory_budget: {memory_budget / 2**20:.1f} MiB holds {fit} manoeuvre(s) of {steps} steps "
            f"({per / 2**20:.2f} MiB each), fewer than the {devices} device(s); raise it to at least "
            f"{devices * per / 2**20:.1f} MiB"
        )
    chunk = min(fit, max_chunk or fit, math.ceil(n / devices) * devices)
    return max(devices, chunk // devices * devices)


@dataclasses.dataclass
class BatchResult:
    """What :func:`run_batch` returns.

    Attributes:
      summary: ``{name: (N,) numpy array}`` of the statistics of
        :mod:`evjax.summary` (peaks over every step, final speed at the end).
      folder: the folder of per-field ``.npy`` files, or None.
      n, chunk, chunks, steps, samples: sizes.
      chunk_s: wall time of each chunk [s] (the first includes compilation).
      sim_s: total wall time [s].
    """

    summary: dict
    folder: str | None
    n: int
    chunk: int
    chunks: int
    steps: int
    samples: int
    chunk_s: list
    sim_s: float

    @property
    def steps_per_s(self) -> float:
        return self.n * self.steps / self.sim_s

    @property
    def steady_steps_per_s(self) -> float | None:
        """Throughput after the first chunk (which alone pays for compilation)."""
        if len(self.chunk_s) < 2:
            return None
        return (len(self.chunk_s) - 1) * self.chunk * self.steps / sum(self.chunk_s[1:])


_DEFAULT_CONFIG = SimConfig()


def run_batch(
    params: Params,
    make: Callable[[int, int], Maneuver],
    n: int,
    *,
    config: SimConfig = _DEFAULT_CONFIG,
    memory_budget: float = 2 * 2**30,
    folder: str | None = None,
    chunk: int | None = None,
    progress: Callable[[int, int, float, list], None] | None = None,
) -> BatchResult:
    """Simulate ``n`` manoeuvres in memory-sized chunks; summarise, and stream to disk.

    Args:
      params: shared parameters.
      make: ``make(offset, size)`` -> batched Maneuver (or RandomBatch)
        of members ``offset .. offset + size - 1``; every call must give
        the same number of steps. The last chunk is made at full size and trimmed,
        so every chunk has one shape and the rollout compiles once.
      n: number of manoeuvres.
      config: static simulator configuration (``output_stride`` sets the
        samples kept).
      memory_budget: bytes a chunk may use (:func:`plan_chunk`).
      folder: where to stream the trajectories (one ``<field>.npy`` per
        field, shape (n, samples, ...)); None keeps only the summary.
      chunk: manoeuvres per chunk, overriding the budget (rounded up to a
        multiple of the device count).
      progress: called after each chunk as ``progress(done, n, elapsed,
        chunk_s)``.

    Returns:
      A :class:`BatchResult`.
    """
    from evjax.parallel import batch_multiple, shard_batch

    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n: must be an int >= 1, got {n!r}")
    devices = batch_multiple()
    probe = make(0, 1)
    steps = probe.num_steps
    if steps % config.output_stride:
        raise ValueError(f"config.output_stride: {config.output_stride} does not divide the {steps} steps")
    samples = steps // config.output_stride
    itemsize = np.dtype(params.vehicle.m.dtype).itemsize
    if chunk is None:
        chunk = plan_chunk(n, steps, samples, itemsize=itemsize, memory_budget=memory_budget,
                           devices=devices, trajectories=folder is not None)
    else:
        if not (isinstance(chunk, int) and chunk >= 1):
            raise ValueError(f"chunk: must be an int >= 1, got {chunk!r}")
        chunk = math.ceil(min(chunk, n) / devices) * devices
    n_chunks = math.ceil(n / chunk)

    files = None
    if folder is not None:
        os.makedirs(folder, exist_ok=True)
        files = {}
        for f in TRAJECTORY_FIELDS:
            shape = (n, samples, 4) if f in PER_WHEEL_FIELDS else (n, samples)
            files[f] = np.lib.format.open_memmap(os.path.join(folder, f + ".npy"), mode="w+",
                                                 dtype=probe.v0.dtype, shape=shape)

    parts = {k: [] for k in SUMMARY_FIELDS}
    chunk_s: list[float] = []
    t0 = time.perf_counter()

    def launch(c):
        man = make(c * chunk, chunk)
        if man.num_steps != steps:
            raise ValueError(f"make: chunk {c} has {man.num_steps} steps, the first had {steps}")
        # Without files the statistics alone: no trajectory is made.
        return simulate_batch(params, shard_batch(man), config, summary=True, trajectory=files is not None)

    pending = launch(0)  # compiles the rollout: the first chunk's time includes it
    tc = t0
    done = 0
    for c in range(n_chunks):
        traj = pending
        summ = traj.summary
        # Dispatch the next chunk before copying this one out: the device
        # computes while the host writes.
        pending = launch(c + 1) if c + 1 < n_chunks else None
        keep = min(chunk, n - done)
        for k in SUMMARY_FIELDS:
            parts[k].append(np.asarray(summ[k])[:keep])
        if files is not None:
            for f in TRAJECTORY_FIELDS:
                files[f][done:done + keep] = np.asarray(getattr(traj, f))[:keep]
        del traj, summ
        done += keep
        now = time.perf_counter()
        chunk_s.append(now - tc)
        tc = now
        if progress is not None:
            progress(done, n, now - t0, chunk_s)
    if files is not None:
        for m in files.values():
            m.flush()
        del files
    summary = {k: np.concatenate(v) for k, v in parts.items()}
    return BatchResult(summary=summary, folder=folder, n=n, chunk=chunk, chunks=n_chunks, steps=steps,
                       samples=samples, chunk_s=chunk_s, sim_s=time.perf_counter() - t0)


def load_folder(folder: str, *, mmap: bool = True) -> dict:
    """The trajectory fields :func:`run_batch` streamed to ``folder`` (memory-mapped by default)."""
    return {f: np.load(os.path.join(folder, f + ".npy"), mmap_mode="r" if mmap else None)
            for f in TRAJECTORY_FIELDS}


def pack_npz(folder: str, path: str) -> str:
    """Pack the per-field ``.npy`` files of ``folder`` into one uncompressed ``.npz``.

    The files are copied into the zip archive in blocks, never loaded, so
    this works for trajectories larger than memory; ``numpy.load`` reads
    the result like any ``.npz`` (keys: the field names).
    """
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for f in TRAJECTORY_FIELDS:
            zf.write(os.path.join(folder, f + ".npy"), arcname=f + ".npy")
    return path
