"""Benchmark: rollout loops compiled as one kernel, against XLA's default.

Claim supported: :func:`evjax.parallel.one_kernel_loops` (XLA's CPU option
``xla_cpu_small_while_loop_byte_threshold`` raised so that each rollout loop
compiles to one kernel) makes the programs below faster or slower by the
ratios printed, at the compile times printed, on this machine.

The option is read once per process, when JAX starts its backend, so one
process cannot time both settings. This script runs
``benchmarks/bench_compare.py`` on this checkout in child processes,
alternating the two settings ``--repeats`` times per case (so that both see
the machine's drift alike), and takes, per setting, the median of the
children's medians. Cases (RK4, 'lag' drive, random manoeuvres; the forward
cases shard the batch over one host device per core, the gradient cases run
on one device, as bench_compare.py does):

* forward rollouts: N = 2000 x 2 s sharded, 1000 x 2 s on one device,
  10000 x 1 s sharded, and 2000 x 2 s sharded in float64;
* the trajectory loss of bench_gradients.py and its reverse-mode gradient
  (5 tire parameters) and one forward-mode JVP: N = 100 x 10 s, and
  N = 1000 x 1 s (gradient only);
* with ``--fit``, the wall time of ``evjax fit example --steps 60`` (a
  compile-bound job: most of its time is compilation).

Run:  python -m benchmarks.bench_loops [--repeats K] [--rounds R] [--fit] [--quick] [--out DIR]

Output: DIR/bench_loops.json (default benchmarks/results) and a table on
stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

from evjax.parallel import one_kernel_flag  # noqa: E402  (no JAX backend started)

SETTINGS = {"default": "", "one_kernel": one_kernel_flag()}

CASES = [
    ("forward N=2000x2s sharded", ["--batch", "2000", "--duration", "2"]),
    ("forward N=1000x2s 1 device", ["--batch", "1000", "--duration", "2", "--devices", "1"]),
    ("forward N=10000x1s sharded", ["--batch", "10000", "--duration", "1"]),
    ("forward N=2000x2s sharded float64", ["--batch", "2000", "--duration", "2", "--x64"]),
    ("gradient N=100x10s", ["--grad", "--jvp", "--batch", "100", "--duration", "10"]),
    ("gradient N=1000x1s", ["--grad", "--batch", "1000", "--duration", "1"]),
]
QUICK = [
    ("forward N=200x1s sharded", ["--batch", "200", "--duration", "1"]),
    ("gradient N=20x1s", ["--grad", "--jvp", "--batch", "20", "--duration", "1"]),
]

_LINE = re.compile(r"^\S+ (\w+): compile ([0-9.]+) s, best ([0-9.]+), median ([0-9.]+)")


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2, help="child processes per setting and case")
    ap.add_argument("--rounds", type=int, default=3, help="timed rounds inside each child")
    ap.add_argument("--fit", action="store_true", help="also time 'evjax fit example --steps 60'")
    ap.add_argument("--quick", action="store_true", help="two small cases (for a smoke test)")
    ap.add_argument("--out", default=os.path.join("benchmarks", "results"))
    return ap.parse_args()


def _env(setting: str) -> dict:
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    if "--xla_backend_extra_options" in flags:
        raise SystemExit("XLA_FLAGS already sets --xla_backend_extra_options; unset it to compare")
    env["XLA_FLAGS"] = (flags + " " + SETTINGS[setting]).strip()
    return env


def _child(args: list[str], setting: str, rounds: int) -> dict:
    """{kind: (compile_s, median M vehicle-steps/s)} of one bench_compare.py run."""
    cmd = [sys.executable, "-m", "benchmarks.bench_compare", ROOT, *args, "--rounds", str(rounds)]
    done = subprocess.run(cmd, env=_env(setting), capture_output=True, text=True, check=False, cwd=ROOT)
    if done.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    rows = {}
    for line in done.stdout.splitlines():
        m = _LINE.match(line)
        if m:
            rows[m.group(1)] = (float(m.group(2)), float(m.group(4)))
    if not rows:
        raise SystemExit(f"no timings in the output of {' '.join(cmd)}:\n{done.stdout[-2000:]}")
    return rows


def _fit_time(setting: str) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "evjax", "fit", "example", "--steps", "60", "--loss", "huber",
               "--out", os.path.join(tmp, "fit")]
        t0 = time.perf_counter()
        done = subprocess.run(cmd, env=_env(setting), capture_output=True, text=True, check=False, cwd=tmp)
        if done.returncode:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
        return time.perf_counter() - t0


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main():
    args = _parse()
    results = []
    for name, case_args in QUICK if args.quick else CASES:
        runs = {s: [] for s in SETTINGS}
        for _ in range(args.repeats):
            for setting in SETTINGS:
                runs[setting].append(_child(case_args, setting, args.rounds))
        for kind in runs["default"][0]:
            row = dict(case=name, program=kind)
            for setting, children in runs.items():
                row[setting] = dict(
                    median_msteps=statistics.median(c[kind][1] for c in children),
                    children_msteps=[c[kind][1] for c in children],
                    compile_s=statistics.median(c[kind][0] for c in children),
                )
            row["speed_ratio"] = row["one_kernel"]["median_msteps"] / row["default"]["median_msteps"]
            results.append(row)
        # Gradient (and JVP) time over the forward pass's, per setting.
        forward = next((r for r in results if r["case"] == name and r["program"] == "forward"), None)
        for r in results:
            if forward is not None and r["case"] == name and r["program"] in ("grad", "jvp"):
                for setting in SETTINGS:
                    r[setting]["over_forward"] = (
                        forward[setting]["median_msteps"] / r[setting]["median_msteps"]
                    )
    fit = None
    if args.fit:
        times = {s: [] for s in SETTINGS}
        for _ in range(args.repeats):
            for setting in SETTINGS:
                times[setting].append(_fit_time(setting))
        fit = {s: dict(median_s=statistics.median(t), runs_s=t) for s, t in times.items()}

    print(f"{'case':36s} {'program':8s} {'default':>9s} {'one kernel':>10s} {'ratio':>6s} "
          f"{'compile s':>13s} {'/forward':>11s}")
    for r in results:
        d, o = r["default"], r["one_kernel"]
        over = f"{d['over_forward']:.2f}/{o['over_forward']:.2f}" if "over_forward" in d else ""
        print(f"{r['case']:36s} {r['program']:8s} {d['median_msteps']:9.2f} {o['median_msteps']:10.2f} "
              f"{r['speed_ratio']:6.2f} {d['compile_s']:6.1f}/{o['compile_s']:<6.1f} {over:>11s}")
    if fit:
        print(f"evjax fit example --steps 60: {fit['default']['median_s']:.1f} s default, "
              f"{fit['one_kernel']['median_s']:.1f} s one kernel")
    print("(M vehicle-steps/s, medians; ratio = one kernel / default; /forward = gradient or JVP time "
          "over the forward pass's, default/one kernel)")

    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "bench_loops.json")
    meta = dict(
        machine=_cpu_name(), cpus=os.cpu_count(), python=platform.python_version(),
        repeats=args.repeats, rounds=args.rounds, settings=SETTINGS,
    )
    with open(path, "w") as fh:
        json.dump(dict(meta=meta, results=results, fit=fit), fh, indent=1)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
