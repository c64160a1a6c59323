"""Benchmark: where a batch-runner chunk's time goes.

Claim supported: of one chunk of ``evjax simulate --batch`` (random
ten-second manoeuvres, sharded over every core), the rollout is the share
written to the JSON, and the runner's throughput is that fraction of the
rollout's alone. In one process, for one chunk of ``--chunk`` manoeuvres,
each part is timed ``--rounds`` times, the parts alternated:

* ``draw``: :func:`evjax.maneuvers.random_batch` (sharded);
* ``check``: :func:`evjax.validate_maneuver` of the drawn batch;
* ``rollout_summary``: :func:`evjax.simulate_batch` with ``summary=True,
  trajectory=False`` (the statistics folded in the scan; what
  ``--summary-only`` runs);
* ``rollout_trajectory``: the same rollout keeping the trajectory at the
  CLI's batch stride (10 steps), with the statistics taken from it
  afterwards (:func:`evjax.summary.summary_statistics`), the baseline;
* ``draw_numbers``: :func:`evjax.maneuvers.random_source` (sharded): the
  same manoeuvres as their random numbers only;
* ``rollout_generated``: ``rollout_summary`` of that
  :class:`~evjax.maneuvers.RandomBatch`, the signals built inside the
  rollout (what the CLI runs);
* ``runner``: :func:`evjax.runner.run_batch` of ``--chunks`` chunks
  (summary only), its throughput after the first chunk, with stored
  manoeuvres (``random_batch``, the baseline) and generated ones
  (``random_source``), the two runs alternated ``--rounds`` times.

Run:  python -m benchmarks.bench_runner [--chunk N] [--chunks K] [--duration S]
          [--rounds R] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chunk", type=int, default=1280, help="manoeuvres per chunk")
    ap.add_argument("--chunks", type=int, default=4, help="chunks of the run_batch measurement")
    ap.add_argument("--duration", type=float, default=10.0, help="manoeuvre length [s]")
    ap.add_argument("--rounds", type=int, default=3, help="timed runs of each part")
    ap.add_argument("--out", default="benchmarks/results", help="output folder")
    return ap.parse_args()


def main():
    args = _parse()
    from evjax import parallel

    devices = parallel.use_all_cores()
    import jax
    import numpy as np

    import evjax
    from evjax import maneuvers, runner, summary

    params = evjax.default_params()
    key = jax.random.PRNGKey(0)
    sharding = parallel.batch_sharding()
    steps = int(round(args.duration / 1e-3))
    n = args.chunk

    def draw(offset=0):
        return maneuvers.random_batch(key, n, duration=args.duration, offset=offset, sharding=sharding)

    def draw_numbers(offset=0):
        return maneuvers.random_source(key, n, duration=args.duration, offset=offset, sharding=sharding)

    man = jax.block_until_ready(draw())
    source = jax.block_until_ready(draw_numbers())
    stats_jit = jax.jit(summary.summary_statistics)
    parts = {
        "draw": lambda: draw(n),
        "check": lambda: evjax.validate_maneuver(man, batched=True),
        "rollout_summary": lambda: evjax.simulate_batch(
            params, man, evjax.SimConfig(output_stride=10), summary=True, trajectory=False
        ),
        "rollout_trajectory": lambda: stats_jit(
            evjax.simulate_batch(params, man, evjax.SimConfig(output_stride=10))
        ),
        "draw_numbers": lambda: draw_numbers(n),
        "rollout_generated": lambda: evjax.simulate_batch(
            params, source, evjax.SimConfig(output_stride=10), summary=True, trajectory=False
        ),
    }
    t0 = time.perf_counter()
    for fn in parts.values():
        jax.block_until_ready(fn())
    warm_s = time.perf_counter() - t0
    times = {k: [] for k in parts}
    for _ in range(args.rounds):
        for k, fn in parts.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            times[k].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}

    def maker(build):  # as the CLI's: sharded where the size splits over the devices
        def make(offset, size):
            shard = sharding if size % devices == 0 else None
            return build(key, size, duration=args.duration, offset=offset, sharding=shard)

        return make

    config = evjax.SimConfig(output_stride=10)
    steady = {"stored": [], "generated": []}
    for _ in range(args.rounds):
        for name, build in (("stored", maneuvers.random_batch), ("generated", maneuvers.random_source)):
            res = runner.run_batch(params, maker(build), n * args.chunks, config=config, chunk=n)
            steady[name].append(res.steady_steps_per_s / 1e6)
    runner_msteps = {k: float(np.median(v)) for k, v in steady.items()}
    rate = lambda s: n * steps / s / 1e6  # noqa: E731
    out = dict(
        machine=platform.processor() or platform.machine(), cpus=os.cpu_count(), devices=devices,
        chunk=n, duration_s=args.duration, rounds=args.rounds, warmup_s=warm_s,
        median_s=med, best_s={k: float(min(v)) for k, v in times.items()},
        rollout_summary_msteps=rate(med["rollout_summary"]),
        rollout_trajectory_msteps=rate(med["rollout_trajectory"]),
        summary_over_trajectory_speedup=med["rollout_trajectory"] / med["rollout_summary"],
        chunk_parts_s=med["draw"] + med["check"] + med["rollout_summary"],
        chunk_generated_s=med["draw_numbers"] + med["rollout_generated"],
        rollout_generated_msteps=rate(med["rollout_generated"]),
        runner_steady_msteps=runner_msteps["stored"],
        runner_over_rollout=runner_msteps["stored"] / rate(med["rollout_summary"]),
        runner_generated_steady_msteps=runner_msteps["generated"],
        runner_generated_over_stored=runner_msteps["generated"] / runner_msteps["stored"],
        runner_steady_msteps_runs=steady,
    )
    print(f"chunk of {n} x {args.duration:g} s on {devices} device(s), medians of {args.rounds}:")
    for k in parts:
        print(f"  {k:20s} {med[k]:.3f} s")
    print(f"  rollout, summary only:      {out['rollout_summary_msteps']:.2f} M vehicle-steps/s")
    print(f"  rollout, trajectory + stats: {out['rollout_trajectory_msteps']:.2f} M vehicle-steps/s "
          f"(summary only {out['summary_over_trajectory_speedup']:.2f} times as fast)")
    print(f"  rollout, generated signals: {out['rollout_generated_msteps']:.2f} M vehicle-steps/s; chunk "
          f"{out['chunk_generated_s']:.3f} s (numbers + rollout) against {out['chunk_parts_s']:.3f} s "
          "(draw + check + rollout)")
    print(f"  run_batch, {args.chunks} chunks, after the first, medians of {args.rounds}: stored "
          f"{out['runner_steady_msteps']:.2f} M vehicle-steps/s ({out['runner_over_rollout']:.2f} of the "
          f"rollout alone), generated {out['runner_generated_steady_msteps']:.2f} M "
          f"({out['runner_generated_over_stored']:.2f} times as fast)")
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "bench_runner.json")
    with open(path, "w") as f:
        json.dump(out, f, indent=2)
    print("wrote", path)


if __name__ == "__main__":
    main()
