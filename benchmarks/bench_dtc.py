"""Benchmark: the 'dtc' drive's motor-steps per second, and its cost against 'lag'.

Claim supported: with drive='dtc' the simulator steps every motor
at Ts = 25 us inside each 1 ms vehicle step (40 DTC samples x 4 motors per
vehicle step); the JSON gives, measured in one run on one machine,

* motor-steps per second (one motor advanced by one DTC sample) of the
  batched vehicle rollout (``simulate_batch``'s layout) for 100 and 1000
  vehicles with four motors each, float32, random manoeuvres; and of the
  motor kernel alone on the same (4, B) layout (no vehicle, no driver), to
  show how much of the step the motors take;
* the wall time of one 10 s manoeuvre (the paper's) with drive='dtc' and
  with drive='lag', and their ratio, each after compilation (best of
  repeats), with the compile times.

Run:  python -m benchmarks.bench_dtc [--quick] [--out DIR]

``--quick`` (CI) shortens the batch runs to 0.1 s and the manoeuvre to 2 s.
Output: ``DIR/bench_dtc.json`` (default benchmarks/results, git-ignored).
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
    ap.add_argument("--quick", action="store_true", help="short runs, for CI")
    ap.add_argument("--out", default="benchmarks/results", help="output folder")
    ap.add_argument("--sizes", default="100,1000", help="comma-separated batch sizes")
    ap.add_argument("--repeats", type=int, default=2, help="timed repeats after the compiling call")
    return ap.parse_args()


def _timed(fn, *args, repeats=2):
    """(compile-and-first-run minus best run, best run) [s]."""
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return first - best, best


def main():
    args = _parse()
    import jax
    import jax.numpy as jnp

    import evjax
    from evjax import maneuvers
    from evjax.powertrain.dtc import dtc_interval, initial_motor_state, num_samples
    from evjax.powertrain.pmsm import flux_reference
    from evjax.simulator import _batch, _follows_path, _rollout, initial_state

    # Compiled with evjax.COMPILER_OPTIONS, as evjax's own entry points are.
    jit = functools.partial(jax.jit, compiler_options=evjax.COMPILER_OPTIONS)

    dt = 1e-3
    ts = evjax.SimConfig().dtc_ts
    per_step = num_samples(dt, ts)
    batch_duration = 0.1 if args.quick else 1.0
    man_duration = 2.0 if args.quick else 10.0
    sizes = [int(s) for s in args.sizes.split(",")]
    params = evjax.default_params()
    dtc = evjax.SimConfig(drive="dtc", output_stride=100)

    def summary(result):
        final, traj = result
        return final.vehicle.vx, final.vehicle.omega, jnp.max(jnp.abs(traj.torque), axis=(-2, -1))

    # Parameters are arguments (closed-over constants are streamed from memory every step).
    # Random manoeuvres never follow their path (simulate_batch finds that
    # before tracing and leaves the path-following driver out; so does this).
    batched = jit(lambda p, ms: summary(_batch(p, ms, dtc, None, follows_path=False)))

    @jit
    def motors_only(p, omega, torque):
        """The four motors of each vehicle at held speed and request, no vehicle: (4, B)."""
        motor = p.motor
        gear = p.drive.gear
        state = initial_motor_state(motor, omega.shape)
        ref = evjax.powertrain.envelope.clamp_torque(p.drive, torque, omega) / gear
        omega_el = motor.p * gear * omega
        psi_ref = flux_reference(motor, ref, omega_el)

        def body(st, _):
            st, out, _ = dtc_interval(motor, st, ref, psi_ref, omega_el, ts=ts, n=per_step)
            return st, out.torque

        steps = int(round(batch_duration / dt))
        st, torques = jax.lax.scan(body, state, None, length=steps)
        return st.psi_alpha, jnp.mean(torques, axis=0)

    rows = []
    for n in sizes:
        ms = maneuvers.random_batch(jax.random.PRNGKey(n), n, duration=batch_duration, dt=dt)
        jax.block_until_ready(ms)
        steps = ms.num_steps
        motor_steps = n * 4 * steps * per_step
        compile_s, run_s = _timed(batched, params, ms, repeats=args.repeats)
        row = dict(
            vehicles=n, motors=4 * n, vehicle_steps=steps, samples_per_step=per_step, motor_steps=motor_steps,
            compile_s=compile_s, run_s=run_s, motor_steps_per_s=motor_steps / run_s,
            vehicle_steps_per_s=n * steps / run_s,
        )
        key = jax.random.PRNGKey(1000 + n)
        omega = jax.random.uniform(key, (4, n), minval=1.0, maxval=130.0)
        torque = jax.random.uniform(jax.random.fold_in(key, 1), (4, n), minval=-1000.0, maxval=1000.0)
        c, r = _timed(motors_only, params, omega, torque, repeats=args.repeats)
        row.update(
            motors_only_compile_s=c, motors_only_run_s=r, motors_only_motor_steps_per_s=motor_steps / r
        )
        rows.append(row)
        print(json.dumps(row), flush=True)

    # One 10 s manoeuvre, single vehicle, every step kept (as evjax.simulate).
    man = maneuvers.build("paper", duration=man_duration)
    cost = dict(maneuver="paper", duration_s=man_duration, steps=man.num_steps)
    follows = _follows_path(man)  # as evjax.simulate decides it
    for drive in ("lag", "dtc"):
        config = evjax.SimConfig(drive=drive)
        fn = jit(lambda p, m, config=config, follows=follows:
                 _rollout(p, m, initial_state(p, m), config, follows_path=follows)[1].vx)
        c, r = _timed(fn, params, man, repeats=args.repeats)
        cost[f"{drive}_compile_s"], cost[f"{drive}_run_s"] = c, r
    cost["dtc_over_lag"] = cost["dtc_run_s"] / cost["lag_run_s"]
    cost["dtc_motor_steps_per_s"] = 4 * man.num_steps * per_step / cost["dtc_run_s"]
    print(json.dumps(cost), flush=True)

    result = dict(
        benchmark="bench_dtc",
        dtype="float32",
        dt=dt,
        ts=ts,
        batch_duration_s=batch_duration,
        quick=args.quick,
        batch=rows,
        maneuver=cost,
        device=str(jax.devices()[0]),
        backend=jax.default_backend(),
        cpu_count=os.cpu_count(),
        cpu_affinity=sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        jax=jax.__version__,
        python=sys.version.split()[0],
        machine=platform.machine(),
    )
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "bench_dtc.json")
    with open(path, "w") as f:
        json.dump(result, f, indent=2)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
