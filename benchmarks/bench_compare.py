"""Benchmark: two (or more) checkouts of evjax in one process, timed alternately.

Claim supported: a change to the rollout is faster (or not) than the code
before it, by the ratio printed. On a machine whose speed drifts from
minute to minute (the 2-core benchmark machine varies by 10 to 25 % from
run to run), separate runs of bench_simulate.py cannot resolve changes of
that size; here each checkout's sharded batched rollout (RK4, 'lag' drive,
random manoeuvres, the final state and the peak |ay| kept, as
bench_simulate.py measures) is compiled in turn, and then the compiled
programs run one after the other for ``--rounds`` rounds, so that every
checkout sees the same drift (every other round in reverse order, so
that a drift within a round favours none of them). It also prints the
largest difference of each checkout's outputs (final speeds, wheel
speeds, peak |ay|; or the loss and its gradient) from the first
checkout's.

Run:  python -m benchmarks.bench_compare OLD_TREE NEW_TREE [--batch N]
          [--duration S] [--rounds R] [--devices K] [--x64] [--grad] [--jvp]
          [--closed-params] [--generated] [--with-brakes]

The rollout gets the static arguments ``simulate_batch`` would give it
(``bench_machine.rollout_statics``): for the random manoeuvres, which have
no brake torque, a tree with ``simulator._uses_brakes`` compiles without
the brake model; ``--with-brakes`` compiles it in.

``--generated`` runs the manoeuvres as a ``maneuvers.RandomBatch``
(``random_source``: the signals built inside the rollout, as ``evjax
simulate --batch`` runs them; trees that have ``random_source``).

``--closed-params`` makes the timed function close over the parameters
(as a user's ``jax.jit(lambda m: simulate(params, m))`` does), so that
they reach XLA as constants.

``--grad`` times, instead, the trajectory loss of bench_gradients.py (every
step kept, the default checkpointing) and its reverse-mode gradient with
respect to five tire parameters, on one device, and prints each tree's
gradient time over its forward time. ``--jvp`` adds a forward-mode
``jax.jvp`` of the same loss in one direction (the friction scale, as
bench_gradients.py's "jvp (1 direction)").

A tree is a folder holding an ``evjax`` package (e.g. a ``git worktree``
of another commit); ``TREE@option=value,...`` adds XLA compiler options
to that tree's compile (on top of its ``evjax.COMPILER_OPTIONS``).
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import sys
import time

from benchmarks import bench_machine


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs="+", help="folders holding an evjax package, TREE[@opt=value,...]")
    ap.add_argument("--batch", type=int, default=2000, help="manoeuvres per call")
    ap.add_argument("--duration", type=float, default=4.0, help="manoeuvre length [s]")
    ap.add_argument("--rounds", type=int, default=5, help="timed runs of each tree")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1, help="host devices")
    ap.add_argument("--x64", action="store_true", help="float64")
    ap.add_argument("--grad", action="store_true", help="the loss of bench_gradients.py and its gradient")
    ap.add_argument("--jvp", action="store_true", help="with --grad: also one forward-mode JVP of that loss")
    ap.add_argument(
        "--generated", action="store_true",
        help="the rollout builds the random signals itself (maneuvers.random_source)",
    )
    ap.add_argument(
        "--with-brakes", action="store_true",
        help="compile the brake model in, as for manoeuvres that brake (simulate_batch leaves it out of "
             "the random ones, which have no brake torque; a tree without simulator._uses_brakes "
             "always holds it)",
    )
    ap.add_argument(
        "--closed-params", action="store_true",
        help="the rollout closes over the parameters (XLA sees them as constants) instead of taking them",
    )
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


def _grad_programs(evjax, simulator, params, ms, jvp=False):
    """(loss, d loss / d theta) of bench_gradients.py's trajectory loss, and
    with ``jvp`` its JVP in the friction scale's direction."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    config = evjax.SimConfig(output_stride=1)

    def loss(theta, ms):
        p = params._replace(tire=params.tire._replace(cx=theta[0:2], cy=theta[2:4]))
        m = dataclasses.replace(ms, mu=ms.mu * theta[4])
        tr = simulator._batch(p, m, config, None, follows_path=False)[1]
        return jnp.mean(tr.yaw_rate**2) + 0.01 * jnp.mean(tr.ay**2) + 1e-4 * jnp.mean(tr.wheel_speed**2)

    theta = jnp.concatenate([params.tire.cx, params.tire.cy, jnp.ones(1)])
    programs = [("forward", loss, theta), ("grad", jax.grad(loss), theta)]
    if jvp:
        direction = jnp.zeros_like(theta).at[4].set(1.0)
        programs.append(("jvp", lambda th, m: jax.jvp(lambda t: loss(t, m), (th,), (direction,)), theta))
    return programs


def main():
    args = _parse()
    if args.jvp and not args.grad:
        raise SystemExit("--jvp: only with --grad")
    if args.grad:
        args.devices = 1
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
        options = {**getattr(sys.modules["evjax._jit"], "COMPILER_OPTIONS", {}), **extra}
        if args.grad:
            ms = maneuvers.random_batch(jax.random.PRNGKey(0), args.batch, duration=args.duration)
            programs = _grad_programs(evjax, simulator, params, ms, jvp=args.jvp)
        else:
            stride = math.gcd(int(round(args.duration / 1e-3)), 1000)  # 1000 for whole seconds
            config = evjax.SimConfig(integrator="rk4", drive="lag", output_stride=stride)
            draw = maneuvers.random_source if args.generated else maneuvers.random_batch
            sharding = parallel.batch_sharding()
            ms = draw(jax.random.PRNGKey(0), args.batch, duration=args.duration, sharding=sharding)
            mesh = simulator._batch_mesh(ms)
            statics = bench_machine.rollout_statics(simulator, ms, True if args.with_brakes else None)
            if mesh is None:
                rollout = functools.partial(
                    simulator._batch, config=config, params_axis=None, motor_outputs=False,
                    follows_path=False, **statics,
                )
            else:
                rollout = simulator._batch_sharded_jit(*mesh, config, None, False, False, **statics)

            def summary(p, m, rollout=rollout, params=params):
                final, traj = rollout(params if args.closed_params else p, m)
                # The whole final state: with only some of its fields kept, XLA drops
                # the work that feeds only the others (the positions X, Y and their
                # sines and cosines of the heading, about a tenth of a step).
                return final.vehicle, jnp.max(jnp.abs(traj.ay), axis=-1)

            programs = [("rollout", summary, params)]
        for kind, fn, first in programs:
            t0 = time.perf_counter()
            compiled = jax.jit(fn).lower(first, ms).compile(compiler_options=options)
            compile_s = time.perf_counter() - t0
            out = jax.block_until_ready(compiled(first, ms))
            runs.append(dict(spec=spec, kind=kind, compiled=compiled, first=first, ms=ms, out=out))
            runs[-1].update(compile_s=compile_s, t=[])

    # Every other round runs the programs in reverse order (A B C, C B A, ...).
    for i in range(args.rounds):
        for r in runs if i % 2 == 0 else runs[::-1]:
            t0 = time.perf_counter()
            jax.block_until_ready(r["compiled"](r["first"], r["ms"]))
            r["t"].append(time.perf_counter() - t0)

    steps = args.batch * int(round(args.duration / 1e-3))
    print(f"N = {args.batch} x {args.duration:g} s, {args.devices} devices, "
          + ("signals built in the rollout, " if args.generated else "")
          + f"{'float64' if args.x64 else 'float32'}, {args.rounds} rounds; M vehicle-steps/s")
    leaves = jax.tree_util.tree_leaves
    for r in runs:
        base = next(b for b in runs if b["kind"] == r["kind"])
        t = np.array(r["t"])
        pairs = zip(leaves(r["out"]), leaves(base["out"]), strict=True)
        diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in pairs)
        line = (f"{r['spec']} {r['kind']}: compile {r['compile_s']:.1f} s, best {steps / t.min() / 1e6:.2f}, "
                f"median {steps / np.median(t) / 1e6:.2f}, speed ratio to the first "
                f"{np.median(base['t']) / np.median(t):.3f} (median), {min(base['t']) / t.min():.3f} (best); "
                f"max |difference| of the outputs from the first {diff:.1e}")
        if r["kind"] in ("grad", "jvp"):
            fwd = next(f for f in runs if f["spec"] == r["spec"] and f["kind"] == "forward")
            line += f"; {r['kind']} / forward {np.median(t) / np.median(fwd['t']):.2f} (medians)"
        print(line)

if __name__ == "__main__":
    main()
