"""Benchmark: the cost of gradients of long rollouts, against the forward pass (issue 7).

Claim supported: for a batch of N ten-second manoeuvres at dt = 1 ms (RK4,
float32, 'lag' drive, Dugoff), the JSON gives, measured in one run on one
machine,

* the forward rollout's time (vehicle-steps per second);
* reverse-mode ``jax.grad`` of a trajectory loss (mean squared yaw rate,
  lateral acceleration and wheel speeds) with respect to the tire
  parameters (cx, cy per axle and mu: 5 numbers), without and with
  ``SimConfig(checkpoint=K)`` for several segment lengths K, each as time,
  ratio to the forward time, compile time and XLA's temporary-buffer size
  (``compiled.memory_analysis()``, the peak working memory of the program);
* forward-mode ``jax.jacfwd`` over the same 5 parameters.

Run:  python experiments/bench_gradients.py [--quick] [--batch N] [--duration S] [--out DIR]

It sets one XLA host device (the gradient of a single batch runs on one
device; sharding splits the batch, not the gradient's work). Output:
DIR/bench_gradients.json (default experiments/results).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 10, 1 s")
    ap.add_argument("--batch", type=int, default=100)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--checkpoints", default="0,1,10,100,1000", help="segment lengths K (0: off)")
    ap.add_argument("--out", default=os.path.join("experiments", "results"))
    return ap.parse_args()


def main():
    args = _parse()
    import jax
    import jax.numpy as jnp

    import evjax
    from evjax import maneuvers

    n, duration = (10, 1.0) if args.quick else (args.batch, args.duration)
    dt = 1e-3
    steps = int(round(duration / dt))
    params = evjax.default_params()
    ms = maneuvers.random_batch(jax.random.PRNGKey(0), n, duration=duration, dt=dt)
    theta0 = jnp.concatenate([params.tire.cx, params.tire.cy, jnp.ones(1)])

    def loss_fn(config):
        def loss(theta, ms):
            tire = params.tire._replace(cx=theta[0:2], cy=theta[2:4])
            p = params._replace(tire=tire)
            m = dataclasses.replace(ms, mu=ms.mu * theta[4])
            tr = evjax.simulator._batch(p, m, config, None)[1]
            return (jnp.mean(tr.yaw_rate**2) + 0.01 * jnp.mean(tr.ay**2)
                    + 1e-4 * jnp.mean(tr.wheel_speed**2))
        return loss

    def measure(fn, *a, repeats=2):
        t0 = time.perf_counter()
        lowered = jax.jit(fn).lower(*a)
        compiled = lowered.compile()
        compile_s = time.perf_counter() - t0
        mem = compiled.memory_analysis()
        temp = getattr(mem, "temp_size_in_bytes", None) if mem is not None else None
        jax.block_until_ready(compiled(*a))
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*a))
            best = min(best, time.perf_counter() - t0)
        return dict(run_s=best, compile_s=compile_s, temp_bytes=temp, steps_per_s=n * steps / best)

    rows = []
    base = evjax.SimConfig(output_stride=1)
    fwd = measure(loss_fn(base), theta0, ms)
    fwd.update(kind="forward", checkpoint=0)
    rows.append(fwd)
    print(json.dumps(fwd), flush=True)
    for k in [int(x) for x in args.checkpoints.split(",")]:
        if k and steps % k:
            continue
        cfg = evjax.SimConfig(output_stride=1, checkpoint=k)
        row = measure(jax.grad(loss_fn(cfg)), theta0, ms)
        row.update(kind="grad", checkpoint=k, over_forward=row["run_s"] / fwd["run_s"])
        rows.append(row)
        print(json.dumps(row), flush=True)
    row = measure(jax.jacfwd(loss_fn(base)), theta0, ms)
    row.update(kind="jacfwd", checkpoint=0, over_forward=row["run_s"] / fwd["run_s"])
    rows.append(row)
    print(json.dumps(row), flush=True)

    result = dict(
        benchmark="bench_gradients", batch=n, steps=steps, dt=dt, params=5, dtype="float32",
        jax=jax.__version__, python=sys.version.split()[0], machine=platform.machine(),
        cpu_count=os.cpu_count(), rows=rows,
    )
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "bench_gradients.json")
    with open(path, "w") as fh:
        json.dump(result, fh, indent=2)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
