"""Benchmark: vehicle-steps per second of batched rollouts.

Claim supported: the batched RK4 rollout (float32, dt = 1 ms, ten-second
random manoeuvres) runs at the throughput written to the JSON, for batches
of 1, 100, 1000 and 10000, with its compile time; the same run measures a
``jax.vmap`` of the single-vehicle rollout as a baseline (ratio), and the
batch sharded over all host devices (one per core). Sharded, the same
manoeuvres are also run as a :class:`evjax.maneuvers.RandomBatch`
(``maneuvers.random_source``: the rollout builds the signals from each
member's random numbers, as ``evjax simulate --batch`` runs them), against
the stored batch in the same run (``generated_over_stored``).

The rollouts compile with ``evjax.COMPILER_OPTIONS``, as evjax's entry
points do; at N = 100 and 1000 the sharded run is repeated with XLA's
default options as a baseline (``compiler_options_speedup``).

Run:  python -m benchmarks.bench_simulate [--quick] [--out DIR] [--devices K]

``--devices K`` exposes K host devices to XLA (default: the number of
cores) so that the sharded run can use every core; it must be set before
JAX starts, which is why this script sets XLA_FLAGS itself.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import sys
import time


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, for CI")
    ap.add_argument("--out", default="benchmarks/results", help="output folder")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1, help="host devices")
    ap.add_argument("--duration", type=float, default=10.0, help="manoeuvre length [s]")
    ap.add_argument("--sizes", default=None, help="comma-separated batch sizes")
    ap.add_argument(
        "--x64", action="store_true", help="float64 (default float32); writes bench_simulate_f64.json"
    )
    ap.add_argument(
        "--max-input-gb", type=float, default=4.0,
        help="largest input-signal array of one call [GB]; bigger batches run as several calls",
    )
    ap.add_argument(
        "--one-kernel-loops", action="store_true",
        help="compile each loop as one kernel (evjax.parallel.one_kernel_loops); file name gets _one_kernel",
    )
    return ap.parse_args()


def main():
    args = _parse()
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.devices}"
    )
    if args.one_kernel_loops:
        from evjax.parallel import one_kernel_loops

        if not one_kernel_loops():
            raise SystemExit("--one-kernel-loops: XLA_FLAGS already sets other backend options")
    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    import evjax
    from evjax import maneuvers
    from evjax.simulator import _batch, _rollout, initial_state

    sizes = (
        [int(s) for s in args.sizes.split(",")]
        if args.sizes
        else ([1, 100, 1000] if args.quick else [1, 100, 1000, 10000])
    )
    duration = 1.0 if args.quick else args.duration
    dt = 1e-3
    steps = int(round(duration / dt))
    params = evjax.default_params()
    # One output sample a second: the benchmark measures simulation, not the
    # cost of writing whole trajectories to memory.
    config = evjax.SimConfig(integrator="rk4", drive="lag", output_stride=1000)

    def summary(result):
        final, traj = result
        # The whole final state: with only some of its fields kept, XLA drops
        # the work that feeds only the others (the positions X, Y and their
        # sines and cosines of the heading, about a tenth of a step).
        return final.vehicle, jnp.max(jnp.abs(traj.ay), axis=-1)

    # Parameters are arguments, as in evjax.simulate_batch: closed over as
    # constants, XLA folds them into broadcast constant arrays, which it then
    # streams from memory every step (measured: half the speed).
    # evjax's own entry points compile with evjax.COMPILER_OPTIONS; so do these.
    jit = functools.partial(jax.jit, compiler_options=evjax.COMPILER_OPTIONS)
    # Random manoeuvres never follow their path: simulate_batch reads that
    # before tracing and compiles the rollout without the path-following
    # driver (follows_path=False); so do these.
    batched_p = jit(lambda p, ms: summary(_batch(p, ms, config, None, follows_path=False)))
    vmapped_p = jit(
        lambda p, ms: jax.vmap(
            lambda m: summary(_rollout(p, m, initial_state(p, m), config, follows_path=False))
        )(ms)
    )
    batched = lambda ms: batched_p(params, ms)  # noqa: E731
    vmapped = lambda ms: vmapped_p(params, ms)  # noqa: E731
    devices = jax.devices()
    mesh = Mesh(devices, ("batch",))

    batch_sharding = NamedSharding(mesh, PartitionSpec("batch"))

    def timed(fn, chunks, make, repeats=2, shard=False):
        """(compile_s, best run_s) of ``fn`` over the batch, one call per chunk.

        ``chunks`` is a list of (offset, size); each chunk's manoeuvres are
        drawn (``make``) outside the timed region. compile_s is the first
        call's excess over the best time of the same chunk.
        """
        first, best_total = None, float("inf")
        for rep in range(repeats + 1):
            total = 0.0
            for k, (off, size) in enumerate(chunks):
                ms = make(off, size)
                if shard:
                    ms = jax.block_until_ready(jax.device_put(ms, batch_sharding))
                t0 = time.perf_counter()
                jax.block_until_ready(fn(ms))
                dt_call = time.perf_counter() - t0
                if rep == 0 and k == 0:
                    first = dt_call
                total += dt_call
            if rep > 0:
                best_total = min(best_total, total)
        return first - best_total / len(chunks), best_total

    rows = []
    itemsize = 8 if args.x64 else 4
    for n in sizes:
        key = jax.random.PRNGKey(n)
        # Input signals: 17 numbers per step (evjax.runner.INPUT_FLOATS_PER_STEP).
        per_member = 17 * steps * itemsize
        chunk = max(1, min(n, int(args.max_input_gb * 1e9 // per_member)))
        if len(devices) > 1:
            chunk = max(len(devices), chunk - chunk % len(devices))
        chunks = [(off, min(chunk, n - off)) for off in range(0, n, chunk)]

        def make(off, size, key=key):
            ms = maneuvers.random_batch(key, size, duration=duration, dt=dt, offset=off)
            return jax.block_until_ready(ms)

        row = dict(batch=n, steps=steps, calls=len(chunks))
        compile_s, run_s = timed(batched, chunks, make)
        row.update(compile_s=compile_s, run_s=run_s, steps_per_s=n * steps / run_s)
        if n >= len(devices) and all(size % len(devices) == 0 for _, size in chunks) and len(devices) > 1:
            # Each device runs its own share (shard_map), as evjax.simulate_batch
            # does for a sharded batch.
            sharded_fn = jax.shard_map(
                lambda p, m: summary(_batch(p, m, config, None, follows_path=False)),
                mesh=mesh,
                in_specs=(PartitionSpec(), PartitionSpec("batch")),
                out_specs=PartitionSpec("batch"),
                check_vma=False,
            )
            sharded_p = jit(sharded_fn)
            c, r = timed(lambda m, f=sharded_p: f(params, m), chunks, make, shard=True)
            row.update(sharded_compile_s=c, sharded_run_s=r, sharded_steps_per_s=n * steps / r)

            def make_source(off, size, key=key):
                src = maneuvers.random_source(key, size, duration=duration, dt=dt, offset=off)
                return jax.block_until_ready(src)

            c, rg = timed(lambda m, f=sharded_p: f(params, m), chunks, make_source, shard=True)
            row.update(sharded_generated_compile_s=c, sharded_generated_run_s=rg,
                       sharded_generated_steps_per_s=n * steps / rg, generated_over_stored=r / rg)
            if n in (100, 1000):
                # Baseline: the same sharded run with XLA's default options.
                plain_p = jax.jit(sharded_fn)
                _, r0 = timed(lambda m, f=plain_p: f(params, m), chunks, make, shard=True)
                row.update(sharded_default_options_steps_per_s=n * steps / r0,
                           compiler_options_speedup=r0 / r)
        if n <= 1000:
            c, r = timed(vmapped, chunks, make)
            row.update(vmap_run_s=r, vmap_steps_per_s=n * steps / r, speedup_vs_vmap=r / run_s)
        rows.append(row)
        print(json.dumps(row), flush=True)

    result = dict(
        benchmark="bench_simulate",
        integrator="rk4",
        dtype="float64" if args.x64 else "float32",
        dt=dt,
        duration_s=duration,
        devices=len(devices),
        one_kernel_loops=args.one_kernel_loops,
        cpu_count=os.cpu_count(),
        jax=jax.__version__,
        python=sys.version.split()[0],
        machine=platform.machine(),
        rows=rows,
    )
    os.makedirs(args.out, exist_ok=True)
    name = "bench_simulate" + ("_f64" if args.x64 else "") + ("_one_kernel" if args.one_kernel_loops else "")
    path = os.path.join(args.out, name + ".json")
    with open(path, "w") as f:
        json.dump(result, f, indent=2)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
