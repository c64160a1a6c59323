"""Benchmark: two (or more) checkouts of evjax in one process, timed alternately.

Claim supported: a change to the rollout is faster (or not) than the code
before it, by the ratio printed. On a machine whose speed drifts from
minute to minute (the 2-core benchmark machine varies by 10 to 25 % from
run to run), separate runs of bench_simulate.py cannot resolve changes of
that size; here each checkout's sharded batched rollout (RK4, 'lag' drive,
random manoeuvres, the final state and the peak |ay| kept, as
bench_simulate.py measures) is compiled in turn, and then the compiled
programs run one after the other for ``--rounds`` rounds, so that every
checkout sees the same drift. It also prints the largest difference of the
final speeds and wheel speeds from the first checkout's.

Run:  python experiments/bench_compare.py OLD_TREE NEW_TREE [--batch N]
          [--duration S] [--rounds R] [--devices K] [--x64]

A tree is a folder holding an ``evjax`` package (e.g. a ``git worktree``
of another commit); ``TREE@option=value,...`` adds XLA compiler options
to that tree's compile (on top of its ``evjax.COMPILER_OPTIONS``).
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs="+", help="folders holding an evjax package, TREE[@opt=value,...]")
    ap.add_argument("--batch", type=int, default=2000, help="manoeuvres per call")
    ap.add_argument("--duration", type=float, default=4.0, help="manoeuvre length [s]")
    ap.add_argument("--rounds", type=int, default=5, help="timed runs of each tree")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1, help="host devices")
    ap.add_argument("--x64", action="store_true", help="float64")
    return ap.parse_args()


def _option(value: str):
    if value in ("true", "false"):
        return value == "true"
    return int(value) if value.isdigit() else value


def _load(tree: str):
    """Import the evjax package under ``tree``, replacing any evjax imported before."""
    for name in [m for m in sys.modules if m == "evjax" or m.startswith("evjax.")]:
        del sys.modules[name]
    sys.path.insert(0, os.path.abspath(tree))
    try:
        import evjax
        from evjax import maneuvers, parallel, simulator
    finally:
        sys.path.pop(0)
    if not evjax.__file__.startswith(os.path.abspath(tree)):
        raise SystemExit(f"{tree}: no evjax package there (imported {evjax.__file__})")
    return evjax, maneuvers, parallel, simulator


def main():
    args = _parse()
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.devices}"
    )
    import jax
    import jax.numpy as jnp
    import numpy as np

    if args.x64:
        jax.config.update("jax_enable_x64", True)

    runs = []
    for spec in args.trees:
        tree, _, opts = spec.partition("@")
        extra = {k: _option(v) for k, v in (kv.split("=", 1) for kv in opts.split(","))} if opts else {}
        evjax, maneuvers, parallel, simulator = _load(tree)
        params = evjax.default_params()
        config = evjax.SimConfig(integrator="rk4", drive="lag", output_stride=1000)
        ms = maneuvers.random_batch(
            jax.random.PRNGKey(0), args.batch, duration=args.duration, sharding=parallel.batch_sharding()
        )
        mesh = simulator._batch_mesh(ms)
        if mesh is None:
            rollout = functools.partial(
                simulator._batch, config=config, params_axis=None, motor_outputs=False, follows_path=False
            )
        else:
            rollout = simulator._batch_sharded_jit(*mesh, config, None, False, False)

        def summary(p, m, rollout=rollout):
            final, traj = rollout(p, m)
            return final.vehicle.vx, final.vehicle.omega, jnp.max(jnp.abs(traj.ay), axis=-1)

        options = {**getattr(sys.modules["evjax._jit"], "COMPILER_OPTIONS", {}), **extra}
        t0 = time.perf_counter()
        compiled = jax.jit(summary).lower(params, ms).compile(compiler_options=options)
        compile_s = time.perf_counter() - t0
        out = jax.block_until_ready(compiled(params, ms))
        runs.append(dict(spec=spec, compiled=compiled, params=params, ms=ms, out=out, compile_s=compile_s))
        runs[-1]["t"] = []

    for _ in range(args.rounds):
        for r in runs:
            t0 = time.perf_counter()
            jax.block_until_ready(r["compiled"](r["params"], r["ms"]))
            r["t"].append(time.perf_counter() - t0)

    steps = args.batch * int(round(args.duration / 1e-3))
    base = runs[0]
    print(f"N = {args.batch} x {args.duration:g} s, {args.devices} devices, "
          f"{'float64' if args.x64 else 'float32'}, {args.rounds} rounds; M vehicle-steps/s")
    for r in runs:
        t = np.array(r["t"])
        dvx = float(jnp.max(jnp.abs(r["out"][0] - base["out"][0])))
        dw = float(jnp.max(jnp.abs(r["out"][1] - base["out"][1])))
        print(f"{r['spec']}: compile {r['compile_s']:.1f} s, best {steps / t.min() / 1e6:.2f}, "
              f"median {steps / np.median(t) / 1e6:.2f}, speed ratio to the first "
              f"{np.median(base['t']) / np.median(t):.3f} (median), {min(base['t']) / t.min():.3f} (best); "
              f"max |d vx| {dvx:.1e} m/s, max |d omega| {dw:.1e} rad/s")


if __name__ == "__main__":
    main()
