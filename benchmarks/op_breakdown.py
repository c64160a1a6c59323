"""Benchmark aid: where a compiled step's element operations go, by part of the model.

Claim supported: the compiled forward step and the gradient's steps
execute the element operations per vehicle-step printed (and written to
the JSON) in each part of the model. The parts are the named scopes of
:func:`evjax.vehicle.vehicle_derivative` (loads, contact velocities,
slips, tire, drive, wheel, body_dynamics, kinematics, spin_rate), the wheel-momentum
correction (``conserve``) and the integrator's stage combination
(``integrator``); ``other`` is the rest of the step (inputs, speed
controller, stores). Counted on XLA's optimised HLO as
``benchmarks/bench_machine.py`` counts it (every arithmetic, compare,
select and transcendental as one, weighted by its elements per vehicle),
so what XLA's fusion recomputes is counted as often as it runs. Above the
one-kernel rule the batch runs as tiles, and the counts are per vehicle
of a tile (the JSON's ``tile``); loops that hold loops (over tiles or
chunks of steps) are left out.

Two programs, on one device, float32, RK4 and the 'lag' drive:
- ``forward``: bench_compare.py's rollout (N x duration, whole final state), with
  the static arguments simulate_batch gives it (no brake model: the random
  manoeuvres have no brake torque);
- ``gradient``: the trajectory loss of bench_gradients.py and its
  reverse-mode gradient with respect to five tire parameters (one step per
  checkpoint segment, the default). Its backward step is split further
  into the step's recomputation (``rematted_computation`` in XLA's names)
  and its transpose.

Run:  python -m benchmarks.op_breakdown [--batch N] [--duration S] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

PARTS = ("loads", "contact", "slips", "tire", "drive", "wheel", "body_dynamics", "kinematics", "spin_rate",
         "conserve", "integrator")


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1000, help="manoeuvres (the per-vehicle unit of the counts)")
    ap.add_argument("--duration", type=float, default=0.2,
                    help="manoeuvre length [s] (the counts do not depend on it)")
    ap.add_argument("--out", default="benchmarks/results", help="output folder")
    return ap.parse_args()


def _bench_machine():
    from benchmarks import bench_machine

    return bench_machine


def main():
    args = _parse()
    import jax
    import jax.numpy as jnp

    import evjax
    from evjax import maneuvers, simulator

    bm = _bench_machine()
    params = evjax.default_params()
    ms = maneuvers.random_batch(jax.random.PRNGKey(0), args.batch, duration=args.duration)

    config = evjax.SimConfig(integrator="rk4", drive="lag", output_stride=1)
    statics = bm.rollout_statics(simulator, ms)  # as simulate_batch runs them (no brake model)

    def forward(p, m):
        final, traj = simulator._batch(p, m, config, None, False, False, **statics)
        return final.vehicle, jnp.max(jnp.abs(traj.ay), axis=-1)

    def loss(theta, m):
        p = params._replace(tire=params.tire._replace(cx=theta[0:2], cy=theta[2:4]))
        m = dataclasses.replace(m, mu=m.mu * theta[4])
        tr = simulator._batch(p, m, evjax.SimConfig(output_stride=1), None, follows_path=False)[1]
        return jnp.mean(tr.yaw_rate**2) + 0.01 * jnp.mean(tr.ay**2) + 1e-4 * jnp.mean(tr.wheel_speed**2)

    theta = jnp.concatenate([params.tire.cx, params.tire.cy, jnp.ones(1)])
    width = bm.step_width(simulator, config, ms.num_steps, args.batch)  # the loss's config tiles alike
    results = dict(batch=args.batch, tile=width, parts=list(PARTS) + ["other"], jax=jax.__version__)
    for name, fn, first in (("forward", forward, params), ("gradient", jax.grad(loss), theta)):
        hlo = jax.jit(fn).lower(first, ms).compile(compiler_options=dict(evjax.COMPILER_OPTIONS)).as_text()
        by_part = bm.loop_ops_by_part(hlo, width, PARTS)
        remat = bm.loop_ops_by_part(hlo, width, ("rematted_computation",))
        # The step loops (innermost: an outer loop over tiles or chunks of
        # steps works on whole chunks), largest first (the gradient: backward
        # step, then its forward pass).
        comps = bm._computations(hlo)
        loops = sorted(by_part, key=lambda b: -sum(by_part[b].values()))
        loops = [b for b in loops if sum(by_part[b].values()) >= 100 and not bm.holds_loop(comps, b)]
        results[name] = []
        for b in loops:
            total = sum(by_part[b].values())
            row = dict(loop=b, total=total, recomputed=remat[b].get("rematted_computation", 0.0),
                       by_part={p: by_part[b].get(p, 0.0) for p in results["parts"]})
            results[name].append(row)
            print(f"{name}, loop {b}: {total:.0f} element ops per vehicle-step"
                  + (f" ({row['recomputed']:.0f} recomputing the step)" if row["recomputed"] else ""))
            for p in results["parts"]:
                print(f"  {p:13s} {row['by_part'][p]:7.0f}  {100 * row['by_part'][p] / total:5.1f} %")
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "op_breakdown.json")
    with open(path, "w") as f:
        json.dump(results, f, indent=1)
    print("wrote", path)


if __name__ == "__main__":
    main()
