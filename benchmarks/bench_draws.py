"""Benchmark: random manoeuvres' numbers and sensor noise, evjax._prng against jax.random.

Claim supported: drawing a random manoeuvre's numbers in three hashes per
manoeuvre (``maneuvers._draw_uniforms_threefry``, Threefry written out in
``jax.numpy``), and the sensors' noise in one hash per channel
(``sensors._noise``), compiles in the fraction printed of the time that
drawing the same numbers with ``jax.random`` takes (one call per part or
channel: ``_draw_uniforms_reference`` and
``jax.random.normal(fold_in(key, j), ...)``), and runs at the speeds
printed; and that the two give the same numbers (largest difference in
ulp printed).

Both paths are compiled and timed in this one process, in turn (compile
times: medians of ``--repeats`` fresh compiles, caches cleared between;
run times: medians of ``--rounds`` calls), vmapped over N keys and jitted,
as ``random_batch`` / ``random_source`` and a vmapped ``measure`` run
them. Cases: the numbers of N = 8 and N = 1000 manoeuvres of 10 s, and
the noise of N = 8 and N = 1000 ten-second logs at 100 Hz (7 channels,
GNSS on), float32.

Run:  python -m benchmarks.bench_draws [--repeats K] [--rounds R] [--out DIR]

Output: DIR/bench_draws.json (default benchmarks/results) and a table on
stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from evjax import maneuvers, sensors  # noqa: E402

DURATION = 10.0
LOG_SAMPLES = 1000  # 10 s at 100 Hz
CHANNELS = [(LOG_SAMPLES,)] * 4 + [(LOG_SAMPLES, 4)] * 2 + [(LOG_SAMPLES,)]  # as measure with GNSS


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="fresh compiles per program")
    ap.add_argument("--rounds", type=int, default=5, help="timed calls per program")
    ap.add_argument("--out", default=os.path.join("benchmarks", "results"))
    return ap.parse_args()


def _numbers(path):
    n_knots = int(np.ceil(DURATION / maneuvers._KNOT_SPACING)) + 1
    parts = maneuvers._uniform_parts(n_knots, *maneuvers._MU_RANGE)
    draw = maneuvers._draw_uniforms_threefry if path == "prng" else maneuvers._draw_uniforms_reference
    return jax.vmap(lambda k: draw(k, parts, jnp.float32))


def _noise(path):
    if path == "prng":
        return jax.vmap(lambda k: sensors._noise(k, CHANNELS, jnp.float32))
    return jax.vmap(lambda k: [jax.random.normal(jax.random.fold_in(k, j), shape, jnp.float32)
                               for j, shape in enumerate(CHANNELS)])


def _time(fn, keys, repeats, rounds):
    compiles = []
    for _ in range(repeats):
        jax.clear_caches()
        t = time.perf_counter()
        compiled = jax.jit(fn).lower(keys).compile()
        compiles.append(time.perf_counter() - t)
    jax.block_until_ready(compiled(keys))
    runs = []
    for _ in range(rounds):
        t = time.perf_counter()
        out = jax.block_until_ready(compiled(keys))
        runs.append(time.perf_counter() - t)
    return statistics.median(compiles), statistics.median(runs), out


def _max_ulp(a, b):
    a, b = (np.asarray(x, np.float32).ravel() for x in (a, b))
    ia, ib = (x.view(np.int32).astype(np.int64) for x in (a, b))
    ia = np.where(ia < 0, np.int64(-(2**31)) - ia, ia)  # order the bit patterns as the floats
    ib = np.where(ib < 0, np.int64(-(2**31)) - ib, ib)
    return int(np.max(np.abs(ia - ib)))


def main():
    args = _parse()
    results = []
    for kind, build in (("manoeuvre numbers", _numbers), ("sensor noise", _noise)):
        for n in (8, 1000):
            keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(0), i))(jnp.arange(n))
            row = dict(case=f"{kind}, N={n}", n=n)
            outs = {}
            for path in ("jax.random", "prng"):
                compile_s, run_s, outs[path] = _time(build(path), keys, args.repeats, args.rounds)
                row[path] = dict(compile_s=compile_s, run_s=run_s)
            ref, new = (jax.tree_util.tree_leaves(outs[p]) for p in ("jax.random", "prng"))
            row["max_ulp"] = max(_max_ulp(a, b) for a, b in zip(ref, new, strict=True))
            row["compile_ratio"] = row["prng"]["compile_s"] / row["jax.random"]["compile_s"]
            row["run_ratio"] = row["prng"]["run_s"] / row["jax.random"]["run_s"]
            results.append(row)

    print(f"{'case':28s} {'compile s jax.random/prng':>26s} {'ratio':>6s} {'run ms jax.random/prng':>24s} "
          f"{'ratio':>6s} {'max ulp':>8s}")
    for r in results:
        a, b = r["jax.random"], r["prng"]
        print(f"{r['case']:28s} {a['compile_s']:12.2f} / {b['compile_s']:<11.2f} {r['compile_ratio']:6.2f} "
              f"{1e3 * a['run_s']:11.2f} / {1e3 * b['run_s']:<10.2f} {r['run_ratio']:6.2f} {r['max_ulp']:8d}")
    print("(medians; ratio = prng / jax.random; max ulp: largest difference of the numbers drawn)")

    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "bench_draws.json")
    meta = dict(cpus=os.cpu_count(), python=platform.python_version(), jax=jax.__version__,
                devices=[str(d) for d in jax.devices()], repeats=args.repeats, rounds=args.rounds)
    with open(path, "w") as fh:
        json.dump(dict(meta=meta, results=results), fh, indent=1)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
