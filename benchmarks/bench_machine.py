"""Benchmark: the machine's limit for fused element-wise work, and how near the rollout's step comes.

Claim supported: on the machine it runs on, the batched forward rollout
(RK4, 'lag' drive, float32, sharded over every host device) executes its
compiled element-wise operations at the rate written to the JSON, as a
fraction of what the same machine does on plain fused element-wise loops,
measured in the same run. This turns the project's forward target (20 M
vehicle-steps/s on 2 cores, estimated on a machine that did 70 to 90
GFLOP/s of fused element-wise float32 work) into a statement about this
machine.

Three measurements, each the median of ``--rounds`` runs:
- ``chain``: a fused loop over an array sharded over all devices, each
  element going through one long dependent chain of multiply-adds
  (latency-bound: one vector instruction waits for the one before);
- ``independent``: the same with four independent chains per element
  (throughput-bound: what the cores' vector units do at best);
- ``rollout``: ``benchmarks/bench_compare.py``'s timed program (N x
  duration, whole final state kept), its M vehicle-steps/s, and the element
  operations per vehicle-step of its compiled step (XLA's optimised HLO:
  every arithmetic, compare and select, and each transcendental counted as
  one, in the step loop's body and the fusions and conditionals it calls,
  weighted by its elements per vehicle).

The random manoeuvres have no brake torque, so the rollout is compiled
without the brake model, as ``simulate_batch`` compiles it for them
(``evjax.simulator._uses_brakes``); ``--with-brakes`` compiles it in, as
for manoeuvres that brake.

Run:  python -m benchmarks.bench_machine [--batch 2000] [--duration 2] [--rounds 5]
          [--with-brakes] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import time

# Elementwise opcodes counted as one operation each (XLA HLO names).
_COUNTED = {
    "add", "subtract", "multiply", "divide", "maximum", "minimum", "select", "compare", "abs", "negate",
    "tanh", "sqrt", "rsqrt", "exponential", "exponential-minus-one", "log", "log-plus-one", "clamp",
    "round-nearest-even", "round-nearest-afz", "floor", "ceil", "and", "or", "not", "xor", "sign", "power",
    "atan2", "sine", "cosine", "remainder", "is-finite",
}


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=2000, help="manoeuvres of the rollout")
    ap.add_argument("--duration", type=float, default=2.0, help="manoeuvre length [s]")
    ap.add_argument("--rounds", type=int, default=5, help="timed runs of each program")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1, help="host devices")
    ap.add_argument("--with-brakes", action="store_true",
                    help="compile the brake model in (as for manoeuvres that brake; the random ones do not)")
    ap.add_argument("--out", default="benchmarks/results", help="output folder")
    return ap.parse_args()


def _computations(hlo: str) -> dict[str, list[str]]:
    comps, cur = {}, None
    for line in hlo.splitlines():
        m = re.match(r"^(?:ENTRY )?%([\w.\-]+) ", line)
        if m and line.rstrip().endswith("{"):
            cur = m.group(1)
            comps[cur] = []
        elif cur and line.startswith("  "):
            comps[cur].append(line)
    return comps


def holds_loop(comps: dict[str, list[str]], name: str, seen=()) -> bool:
    """Whether computation ``name`` (of :func:`_computations`' map) holds a
    loop: in its body, or in a computation it calls (the one-kernel call of
    evjax._jit.one_kernel holds its loop that way)."""
    for line in comps.get(name, []):
        if " while(" in line:
            return True
        for called in re.findall(r"(?:calls|to_apply)=%([\w.\-]+)", line):
            if called not in seen and holds_loop(comps, called, seen + (called,)):
                return True
    return False


def step_width(simulator, config, steps: int, per_device: int) -> int:
    """The minor dimension of the step's arrays: a batch above the one-kernel
    rule runs as tiles (``simulator._kernel``, ``simulator._tiling``), and
    the counts are then per vehicle of a tile."""
    kernel = simulator._kernel(config, steps, per_device)
    return simulator._tiling(per_device, kernel=kernel)[1]


def forward_program(batch: int, duration: float, brakes: bool | None = None):
    """The timed forward program: ``batch`` random manoeuvres of ``duration``
    seconds sharded over every device (RK4, 'lag' drive; the final state and
    the peak |ay| kept, one sample a second where the duration is whole).
    ``brakes`` None compiles the brake model in where ``simulate_batch``
    would (:func:`rollout_statics`: random manoeuvres have no brake
    torque), True always (as for manoeuvres that brake).

    Returns:
      (program, params, manoeuvres, the step's width per device,
      :func:`step_width`); ``program(params, manoeuvres)`` is to be jitted.
    """
    import jax
    import jax.numpy as jnp

    import evjax
    from evjax import maneuvers, parallel, simulator

    sharding = parallel.batch_sharding()
    params = evjax.default_params()
    stride = 1000 if duration >= 1 and float(duration).is_integer() else 1
    config = evjax.SimConfig(integrator="rk4", drive="lag", output_stride=stride)
    ms = maneuvers.random_batch(jax.random.PRNGKey(0), batch, duration=duration, sharding=sharding)
    mesh = simulator._batch_mesh(ms)
    statics = rollout_statics(simulator, ms, brakes)
    if mesh is None:
        def rollout(p, m):
            return simulator._batch(p, m, config, None, False, False, **statics)
    else:
        rollout = simulator._batch_sharded_jit(*mesh, config, None, False, False, **statics)

    def program(p, m):
        final, traj = rollout(p, m)
        return final.vehicle, jnp.max(jnp.abs(traj.ay), axis=-1)

    per_device = batch // (jax.device_count() if mesh is not None else 1)
    return program, params, ms, step_width(simulator, config, ms.num_steps, per_device)


def rollout_statics(simulator, maneuvers, brakes: bool | None = None) -> dict:
    """The keyword arguments beyond ``follows_path`` that ``simulate_batch``
    passes the batched rollout for ``maneuvers`` (``brakes``, from
    ``simulator._uses_brakes``), or ``brakes`` where it is given; empty for
    a tree without ``simulator._uses_brakes``, whose rollout always holds
    the brake model."""
    if not hasattr(simulator, "_uses_brakes"):
        return {}
    return {"brakes": simulator._uses_brakes(maneuvers) if brakes is None else brakes}


def step_loop(hlo: str, batch_per_device: int, by_opcode: bool = False) -> dict[str, float]:
    """The step's counts (:func:`loop_ops_by_part`, one key ``"other"``, or
    by opcode): those of the innermost loop (a body holding no loop,
    :func:`holds_loop`; an outer loop over chunks of time steps or over
    tiles works on whole chunks) with the most operations; empty if none."""
    comps = _computations(hlo)
    counts = loop_ops_by_part(hlo, batch_per_device, by_opcode=by_opcode)
    inner = [c for b, c in counts.items() if not holds_loop(comps, b)]
    return max(inner, key=lambda c: sum(c.values()), default={})


def step_ops(hlo: str, batch_per_device: int) -> float:
    """Element operations per vehicle-step of the step (:func:`step_loop`)."""
    return sum(step_loop(hlo, batch_per_device).values())


def loop_ops(hlo: str, batch_per_device: int) -> dict[str, float]:
    """Element operations per vehicle of every while-loop body of an
    optimised HLO module, counting the fusions and the conditionals' last
    branch (the one ``evjax._math.materialize`` takes) it calls, but not
    nested loops; only operations whose minor dimension is the per-device
    batch (per-vehicle work), divided by it."""
    return {b: sum(c.values()) for b, c in loop_ops_by_part(hlo, batch_per_device).items()}


def op_part(line: str, parts=()) -> str:
    """The part an HLO instruction belongs to: the innermost of ``parts``
    among the named scopes of its ``op_name`` (``jax.named_scope``; the
    scopes survive fusion and differentiation), else ``"other"``. JAX's own
    path segments (``while``, ``body``, ``cond``, ``checkpoint``, ...) are
    in ``op_name`` too, so a part must not share their names."""
    m = re.search(r'op_name="([^"]*)"', line)
    scopes = re.split(r"[/()]", m.group(1)) if m else []
    return next((p for p in reversed(scopes) if p in parts), "other")


def loop_ops_by_part(
    hlo: str, batch_per_device: int, parts=(), by_opcode: bool = False
) -> dict[str, dict[str, float]]:
    """:func:`loop_ops` of every loop body, split by :func:`op_part`
    (one key, ``"other"``, when ``parts`` is empty), or by HLO opcode
    (``by_opcode``)."""
    comps = _computations(hlo)
    inst = re.compile(r"\s*(?:ROOT )?%[\w.\-]+ = \w+\[([^\]]*)\]\S* ([\w\-]+)\(")

    def count(name, out, seen=()):
        for line in comps.get(name, []):
            m = inst.match(line)
            if m:
                dims = [int(d) for d in m.group(1).split(",") if d]
                if m.group(2) in _COUNTED and dims and dims[-1] == batch_per_device:
                    n = 1
                    for d in dims:
                        n *= d
                    key = m.group(2) if by_opcode else op_part(line, parts)
                    out[key] = out.get(key, 0.0) + n / batch_per_device
            if " while(" in line:
                continue  # a nested loop is counted as a loop of its own
            for called in re.findall(r"calls=%([\w.\-]+)", line):
                if called not in seen:
                    count(called, out, seen + (called,))
            branches = re.search(r"branch_computations=\{([^}]*)\}", line)
            if branches:
                count(re.findall(r"%([\w.\-]+)", branches.group(1))[-1], out, seen)
        return out

    bodies = set()
    for lines in comps.values():
        for line in lines:
            bodies.update(re.findall(r"body=%([\w.\-]+)", line))
    return {b: count(b, {}) for b in sorted(bodies)}


def main():
    args = _parse()
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.devices}"
    )
    import jax
    import jax.numpy as jnp
    import numpy as np

    import evjax
    from evjax import parallel

    def timed(fn, *a):
        jax.block_until_ready(fn(*a))
        ts = []
        for _ in range(args.rounds):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*a))
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts)), float(np.min(ts))

    sharding = parallel.batch_sharding()
    n_elem = 20000 * jax.device_count()
    x = jnp.linspace(0.1, 0.9, n_elem, dtype=jnp.float32)
    x = jax.device_put(x, sharding) if sharding is not None else x
    results = dict(machine=platform.processor() or platform.machine(), cpus=os.cpu_count(),
                   devices=jax.device_count(), jax=jax.__version__)
    reps, total_terms = 50, 400
    for label, chains in (("chain", 1), ("independent", 4)):
        terms = total_terms // chains

        def poly(x, chains=chains, terms=terms):
            def body(i, y):
                ps = [y + 0.01 * j for j in range(chains)]
                for _ in range(terms):
                    ps = [p * y + 0.5 for p in ps]
                return sum(ps) * 1e-3 + x
            return jax.lax.fori_loop(0, reps, body, x)

        med, best = timed(jax.jit(poly), x)
        ops = n_elem * reps * (2 * terms * chains + 2 * chains + 1)
        results[label] = dict(chains=chains, gops_median=ops / med / 1e9, gops_best=ops / best / 1e9)
        print(f"{label}: {chains} chain(s) per element, {ops / med / 1e9:.1f} G element-ops/s (median), "
              f"{ops / best / 1e9:.1f} (best)", flush=True)

    brakes = True if args.with_brakes else None
    program, params, ms, width = forward_program(args.batch, args.duration, brakes)
    compiled = jax.jit(program).lower(params, ms).compile(compiler_options=dict(evjax.COMPILER_OPTIONS))
    ops = step_ops(compiled.as_text(), width)
    if ops <= 0:
        raise SystemExit(f"bench_machine: found no element operations of width {width} in the compiled step")
    med, best = timed(compiled, params, ms)
    steps = args.batch * int(round(args.duration / 1e-3))
    rate = steps / med
    results["rollout"] = dict(
        batch=args.batch, duration_s=args.duration, brake_model=bool(args.with_brakes),
        vehicle_steps_per_s_median=rate,
        vehicle_steps_per_s_best=steps / best, ops_per_vehicle_step=ops,
        gops_median=ops * rate / 1e9,
    )
    peak = results["independent"]["gops_median"]
    results["rollout"]["fraction_of_independent"] = ops * rate / 1e9 / peak
    results["rollout"]["vehicle_steps_per_s_at_independent_rate"] = peak * 1e9 / ops
    print(f"rollout N = {args.batch} x {args.duration:g} s: {rate / 1e6:.2f} M vehicle-steps/s (median), "
          f"{steps / best / 1e6:.2f} (best); {ops:.0f} element ops per vehicle-step compiled -> "
          f"{ops * rate / 1e9:.1f} G element-ops/s, {100 * ops * rate / 1e9 / peak:.0f} % of the independent "
          f"chains' rate; at that rate the step would run {peak * 1e9 / ops / 1e6:.1f} M vehicle-steps/s",
          flush=True)
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "bench_machine.json")
    with open(path, "w") as f:
        json.dump(results, f, indent=1)
    print("wrote", path)


if __name__ == "__main__":
    main()
