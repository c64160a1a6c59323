"""Benchmark: the cost of gradients of long rollouts, against the forward pass.

Claim supported: for a batch of N ten-second manoeuvres at dt = 1 ms (RK4,
float32, 'lag' drive, Dugoff), the JSON gives, measured in one run on one
machine, the time of each of these as a ratio to the forward rollout of
the same loss, with compile time and XLA's temporary-buffer size
(``compiled.memory_analysis()``, the peak working memory of the program):

* reverse-mode ``jax.grad`` of a trajectory loss (mean squared yaw rate,
  lateral acceleration and wheel speeds) with respect to the tire
  parameters (cx, cy per axle and mu: 5 numbers), for
  ``SimConfig(checkpoint=K)`` with K = 0 (every step's residuals stored),
  1 (the default: one step per segment) and longer segments;
* forward mode: one ``jax.jvp`` (one direction), ``jax.jacfwd`` over the 5
  parameters (a vmap of JVPs), and :func:`evjax.gradients.value_and_grad`
  with ``mode="forward"`` (5 JVPs, in groups of ``FORWARD_BATCH``);
* :func:`evjax.gradients.value_and_grad` with ``mode="auto"`` for 1 and for
  5 parameters, which picks forward and reverse mode respectively;
* ``--long S``: the gradient of one S-second rollout (default 600 s, a
  10-minute log at 1 kHz) with checkpoint 1 (run) and 0 (compiled only:
  its memory is reported, it is not run).

Every program is compiled first; then they run in ``--rounds`` rounds
(default 3), each program once per round, in turn, so that every ratio
sees the same drift of the machine's speed (the 2-core benchmark machine
varies by 10 to 30 % from minute to minute). ``run_s`` is the median of
the rounds, ``best_s`` the fastest, and ``over_forward`` the ratio of
medians. The long rollout's forward pass and gradient alternate likewise.

Run:  python -m benchmarks.bench_gradients [--quick] [--batch N] [--duration S] [--long S]
          [--rounds R] [--one-kernel-loops] [--out DIR]

``--one-kernel-loops`` runs everything with each loop compiled as one
kernel (:func:`evjax.parallel.one_kernel_loops`), output
DIR/bench_gradients_one_kernel.json.

It sets one XLA host device (the gradient of a single batch runs on one
device; sharding splits the batch, not the gradient's work). Output:
DIR/bench_gradients.json (default benchmarks/results).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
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
    ap.add_argument("--checkpoints", default="0,1,10,100", help="segment lengths K (0: off)")
    ap.add_argument("--long", type=float, default=600.0, help="long single rollout [s] (0: skip)")
    ap.add_argument("--rounds", type=int, default=3, help="timing rounds (programs alternate within one)")
    ap.add_argument("--out", default=os.path.join("benchmarks", "results"))
    ap.add_argument(
        "--one-kernel-loops", action="store_true",
        help="compile each loop as one kernel (evjax.parallel.one_kernel_loops); "
        "writes bench_gradients_one_kernel.json",
    )
    return ap.parse_args()


def main():
    args = _parse()
    if args.one_kernel_loops:
        from evjax.parallel import one_kernel_loops

        if not one_kernel_loops():
            raise SystemExit("--one-kernel-loops: XLA_FLAGS already sets other backend options")
    import jax
    import jax.numpy as jnp
    import numpy as np

    import evjax
    from evjax import gradients, maneuvers

    # Compiled with evjax.COMPILER_OPTIONS, as evjax's own entry points are.
    jit = functools.partial(jax.jit, compiler_options=evjax.COMPILER_OPTIONS)

    n, duration = (10, 1.0) if args.quick else (args.batch, args.duration)
    if args.quick:
        args.long = min(args.long, 10.0)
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
            tr = evjax.simulator._batch(p, m, config, None, follows_path=False)[1]  # random: no path
            return (jnp.mean(tr.yaw_rate**2) + 0.01 * jnp.mean(tr.ay**2)
                    + 1e-4 * jnp.mean(tr.wheel_speed**2))
        return loss

    def measure(fn, *a, run=True, batch=n, nsteps=steps):
        """Compile ``fn(*a)``; the row, timed later by :func:`time_in_turn`."""
        t0 = time.perf_counter()
        compiled = jit(fn).lower(*a).compile()
        compile_s = time.perf_counter() - t0
        mem = compiled.memory_analysis()
        temp = getattr(mem, "temp_size_in_bytes", None) if mem is not None else None
        return dict(compile_s=compile_s, temp_bytes=temp, _run=(compiled, a) if run else None,
                    _steps=batch * nsteps)

    def time_in_turn(group, rounds):
        """Run the group's programs once each per round, in turn; the first is the reference."""
        live = [r for r in group if r["_run"] is not None]
        for r in live:  # warm-up (first-call allocations)
            jax.block_until_ready(r["_run"][0](*r["_run"][1]))
        times = [[] for _ in live]
        for _ in range(rounds):
            for r, t in zip(live, times, strict=True):
                compiled, a = r["_run"]
                t0 = time.perf_counter()
                jax.block_until_ready(compiled(*a))
                t.append(time.perf_counter() - t0)
        for r, t in zip(live, times, strict=True):
            r.update(run_s=float(np.median(t)), best_s=float(np.min(t)),
                     steps_per_s=r["_steps"] / float(np.median(t)))
        for r in group:
            del r["_run"], r["_steps"]
            r.setdefault("run_s", None)
            if r is not group[0] and r["run_s"] is not None:
                r["over_forward"] = r["run_s"] / group[0]["run_s"]
            print(json.dumps(r), flush=True)

    rows = []

    def record(row, **info):
        row.update(info)
        rows.append(row)

    base = evjax.SimConfig(output_stride=1)
    record(measure(loss_fn(base), theta0, ms), kind="forward", checkpoint=base.checkpoint)
    for k in [int(x) for x in args.checkpoints.split(",")]:
        if k and steps % k:
            continue
        cfg = evjax.SimConfig(output_stride=1, checkpoint=k)
        record(measure(jax.grad(loss_fn(cfg)), theta0, ms), kind="grad", checkpoint=k)
    one_dir = jnp.zeros_like(theta0).at[4].set(1.0)
    jvp1 = lambda th, m: jax.jvp(lambda t: loss_fn(base)(t, m), (th,), (one_dir,))  # noqa: E731
    record(measure(jvp1, theta0, ms), kind="jvp (1 direction)", checkpoint=base.checkpoint)
    record(measure(jax.jacfwd(loss_fn(base)), theta0, ms), kind="jacfwd (vmap, 5 params)",
           checkpoint=base.checkpoint)
    fwd5 = gradients.value_and_grad(loss_fn(base), mode="forward")
    record(measure(fwd5, theta0, ms), kind="value_and_grad forward (5 JVPs)", checkpoint=base.checkpoint)
    auto5 = gradients.value_and_grad(loss_fn(base))
    record(measure(auto5, theta0, ms), kind="value_and_grad auto, 5 params (reverse)",
           checkpoint=base.checkpoint)

    def loss_mu(scale, ms):  # one free parameter: the friction scale
        return loss_fn(base)(theta0.at[4].set(scale), ms)

    scale0 = jnp.asarray(1.0, jnp.float32)
    for mode in ("auto", "reverse"):
        vg = gradients.value_and_grad(loss_mu, mode=mode)
        picked = gradients.choose_mode(1, mode)
        record(measure(vg, scale0, ms), kind=f"value_and_grad {mode}, 1 param ({picked})",
               checkpoint=base.checkpoint)
    time_in_turn(rows, args.rounds)

    if args.long > 0:
        long_steps = int(round(args.long / dt))
        m1 = maneuvers.random_batch(jax.random.PRNGKey(1), 1, duration=args.long, dt=dt)
        fwd_long = measure(loss_fn(base), theta0, m1, batch=1, nsteps=long_steps)
        fwd_long.update(kind=f"long forward ({args.long:g} s, 1 vehicle)", checkpoint=base.checkpoint)
        row = measure(jax.grad(loss_fn(base)), theta0, m1, batch=1, nsteps=long_steps)
        row.update(kind=f"long grad ({args.long:g} s, 1 vehicle)", checkpoint=base.checkpoint)
        cfg0 = evjax.SimConfig(output_stride=1, checkpoint=0)
        row0 = measure(jax.grad(loss_fn(cfg0)), theta0, m1, run=False, batch=1, nsteps=long_steps)
        row0.update(kind=f"long grad ({args.long:g} s, 1 vehicle), not run", checkpoint=0)
        long_rows = [fwd_long, row, row0]
        time_in_turn(long_rows, 1)
        rows.extend(long_rows)

    result = dict(
        benchmark="bench_gradients", batch=n, steps=steps, dt=dt, params=5, dtype="float32",
        rounds=args.rounds, one_kernel_loops=args.one_kernel_loops,
        jax=jax.__version__, python=sys.version.split()[0], machine=platform.machine(),
        cpu_count=os.cpu_count(), rows=rows,
    )
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "bench_gradients_one_kernel.json" if args.one_kernel_loops
                        else "bench_gradients.json")
    with open(path, "w") as fh:
        json.dump(result, fh, indent=2)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
