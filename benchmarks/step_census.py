"""Diagnostic: what the compiled forward step is made of, and an XLA option timed against the default.

Claim supported: for the batched forward rollout that
``benchmarks/bench_machine.py`` times (RK4, 'lag' drive, float32, sharded
over every host device), the JSON lists
- ``opcodes``: the element operations per vehicle-step of the compiled step
  loop by HLO opcode (counted as ``bench_machine.py`` counts them, so the
  total is its ``ops_per_vehicle_step``);
- ``ir_calls``: every function the step's LLVM kernels call (XLA's
  ``*ir-with-opt.ll`` dumps of the program), by callee: LLVM intrinsics
  with their vector width in the name (``llvm.maximum.v8f32`` is 8 lanes
  of AVX2), and ``external``, the calls into a library (a scalar libm call
  such as ``tanhf`` inside a loop would keep the loop from being
  vectorised);
- ``vector_ops``: the floating-point instructions of those kernels by
  vector width (``<8 x float>``, ``<4 x float>``, scalar ``float``), counted
  in the IR text (static counts, not executions: a scalar tail of 4 lanes
  appears once per kernel, as the vector body does);
- with ``--option KEY=VALUE`` (repeatable): the same program compiled a
  second time with those XLA options added to ``evjax.COMPILER_OPTIONS``,
  both timed in one process for ``--rounds`` rounds in alternating order
  (so that the machine's drift favours neither), their median and best M
  vehicle-steps/s, and whether the outputs are equal bit for bit.

Run:  python -m benchmarks.step_census [--batch 1000] [--duration 10] [--rounds 6]
          [--option xla_cpu_enable_fast_min_max=true] [--out DIR]
"""

from __future__ import annotations

import argparse
import collections
import glob
import json
import os
import re
import tempfile
import time

from benchmarks import bench_machine as bm

_CALL = re.compile(r"\bcall\b[^@\n]*@([\w.$]+)\(")
_FP_OP = re.compile(r"= (?:fadd|fsub|fmul|fdiv|fneg|fcmp \w+)(?: \w+)* (?:<(\d+) x float>|float)[ ,]")


def ir_calls(ir: str) -> dict[str, int]:
    """Callees of the ``call`` instructions of an LLVM IR text, with counts;
    calls to anything but an ``llvm.`` intrinsic are also summed under
    ``"external"``."""
    out = collections.Counter()
    for name in _CALL.findall(ir):
        out[name] += 1
        if not name.startswith("llvm."):
            out["external"] += 1
    return dict(out)


def vector_ops(ir: str) -> dict[str, int]:
    """Floating-point arithmetic and compare instructions of an LLVM IR
    text by operand width: ``"8"`` for ``<8 x float>``, ``"1"`` for a
    scalar ``float``."""
    out = collections.Counter()
    for lanes in _FP_OP.findall(ir):
        out[lanes or "1"] += 1
    return dict(out)


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1000, help="manoeuvres of the rollout")
    ap.add_argument("--duration", type=float, default=10.0, help="manoeuvre length [s]")
    ap.add_argument("--rounds", type=int, default=6, help="timed runs of each program (with --option)")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1, help="host devices")
    ap.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="an XLA compiler option to time against the default (repeatable)")
    ap.add_argument("--out", default="benchmarks/results", help="output folder")
    args = ap.parse_args()
    options = {}
    for item in args.option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            ap.error(f"--option: expected KEY=VALUE, got {item!r}")
        named = {"true": True, "false": False}
        if value.lower() in named:
            options[key] = named[value.lower()]
        else:
            options[key] = int(value) if value.isdigit() else value
    return args, options


def main():
    args, options = _parse()
    dump = tempfile.mkdtemp(prefix="evjax_census_")
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "")
        + f" --xla_force_host_platform_device_count={args.devices} --xla_dump_to={dump}"
        + " --xla_dump_hlo_module_re=.*jit_program.*"
    )
    import jax
    import jax.numpy as jnp
    import numpy as np

    import evjax

    program, params, ms, width = bm.forward_program(args.batch, args.duration)
    base = jax.jit(program).lower(params, ms).compile(compiler_options=dict(evjax.COMPILER_OPTIONS))
    step = bm.step_loop(base.as_text(), width, by_opcode=True)
    if not step:
        raise SystemExit(f"step_census: found no step loop of width {width} in the compiled program")
    opcodes = dict(sorted(step.items(), key=lambda kv: -kv[1]))

    kernels = sorted(glob.glob(os.path.join(dump, "*jit_program*ir-with-opt.ll")))
    if not kernels:
        raise SystemExit(f"step_census: XLA wrote no *ir-with-opt.ll kernels to {dump}")
    calls, widths = collections.Counter(), collections.Counter()
    for path in kernels:
        with open(path) as f:
            ir = f.read()
        calls.update(ir_calls(ir))
        widths.update(vector_ops(ir))
    results = dict(batch=args.batch, duration_s=args.duration, devices=jax.device_count(), tile=width,
                   jax=jax.__version__, ops_per_vehicle_step=sum(opcodes.values()), opcodes=opcodes,
                   kernels=len(kernels), ir_calls=dict(calls.most_common()),
                   vector_ops={f"{k} lanes": v
                               for k, v in sorted(widths.items(), key=lambda kv: -int(kv[0]))})
    print(f"step loop: {sum(opcodes.values()):.0f} element ops per vehicle-step (tile {width}):",
          ", ".join(f"{k} {v:.0f}" for k, v in opcodes.items()))
    print(f"{len(kernels)} LLVM kernels; calls:", ", ".join(f"{k} {v}" for k, v in calls.most_common(12)),
          f"; external (library) calls: {calls.get('external', 0)}")
    print("floating-point instructions by lanes:", results["vector_ops"], flush=True)

    if options:
        tuned = jax.jit(program).lower(params, ms).compile(
            compiler_options=dict(evjax.COMPILER_OPTIONS, **options))
        runs = {"default": base, "option": tuned}
        outs = {k: jax.block_until_ready(c(params, ms)) for k, c in runs.items()}
        equal = all(bool(jnp.array_equal(a, b))
                    for a, b in zip(jax.tree.leaves(outs["default"]), jax.tree.leaves(outs["option"]),
                                    strict=True))
        times = {k: [] for k in runs}
        for i in range(args.rounds):
            for k in (list(runs) if i % 2 == 0 else list(runs)[::-1]):
                t0 = time.perf_counter()
                jax.block_until_ready(runs[k](params, ms))
                times[k].append(time.perf_counter() - t0)
        steps = args.batch * int(round(args.duration / 1e-3))
        results["compare"] = dict(options={k: str(v) for k, v in options.items()}, rounds=args.rounds,
                                  outputs_bitwise_equal=equal)
        for k, t in times.items():
            results["compare"][k] = dict(median=steps / float(np.median(t)) / 1e6, best=steps / min(t) / 1e6,
                                         rates=[steps / x / 1e6 for x in t])
            print(f"{k}: {results['compare'][k]['median']:.2f} M vehicle-steps/s (median), "
                  f"{results['compare'][k]['best']:.2f} (best)")
        print("outputs equal bit for bit:", equal)

    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "step_census.json")
    with open(path, "w") as f:
        json.dump(results, f, indent=1)
    print("wrote", path)


if __name__ == "__main__":
    main()
