"""Check: two checkouts of evjax simulate the same trajectories bit for bit (float64).

Claim supported: a change that should not change any result (a move, a
rename, a new layout) does not. Each checkout runs in its own process
(``PYTHONPATH`` set to it) and writes, in float64: the default parameters
(both tires), every library manoeuvre (2 s), the paper manoeuvre's whole
trajectory (with the 'lag' and 'ideal' drives, and 1 s of the 'dtc'), 3 s of
split-mu braking, the paper manoeuvre's measurements and its observer and
EKF estimates (4 s), and the trajectories of 100 random manoeuvres (seed 0,
``simulate_batch``); the leaves are then compared with ``np.array_equal``.

Run:  python -m benchmarks.bit_for_bit OLD_TREE NEW_TREE [--duration S]

``OLD_TREE`` is a checkout of the previous commit, e.g.
``git worktree add /tmp/prev HEAD~1``. Exits 1 if anything differs.
"""

from __future__ import annotations

import argparse
import os
import pickle
import subprocess
import sys
import tempfile

import numpy as np

_CAPTURE = r"""
import pickle, sys
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import evjax
from evjax import maneuvers

duration = float(sys.argv[2])
leaves = lambda tree: [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]
p = evjax.default_params()
out = {"params": leaves(p), "params_magic": leaves(evjax.default_params(tire="magic"))}
for name, _ in maneuvers.list_maneuvers():
    out["maneuver " + name] = leaves(maneuvers.build(name, duration=2.0))
out["paper trajectory"] = leaves(evjax.simulate(p, maneuvers.build("paper")))
for drive, seconds in (("ideal", 10.0), ("dtc", 1.0)):
    config = evjax.SimConfig(drive=drive)
    out[f"paper trajectory, {drive} drive"] = leaves(
        evjax.simulate(p, maneuvers.build("paper", duration=seconds), config))
braking = maneuvers.build("split_mu_braking", duration=3.0)
out["split-mu braking trajectory"] = leaves(evjax.simulate(p, braking))
from evjax.estimation import run_estimators, simulate_and_measure
truth, meas = simulate_and_measure(maneuvers.build("paper", duration=4.0), jax.random.PRNGKey(1))
out["paper measurements"] = [np.asarray(getattr(meas, f)) for f in ("time", "steer", "yaw_rate", "ax", "ay",
                                                                   "wheel_speed", "torque")]
out["paper estimates (observer, EKF)"] = leaves(run_estimators(truth, meas))
batch = maneuvers.random_batch(jax.random.PRNGKey(0), 100, duration=duration)
out["100 random trajectories"] = leaves(evjax.simulate_batch(p, batch))
pickle.dump(out, open(sys.argv[1], "wb"))
"""


def _capture(tree: str, duration: float, path: str) -> dict:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree))
    subprocess.run([sys.executable, "-c", _CAPTURE, path, str(duration)], env=env, cwd=tree, check=True)
    with open(path, "rb") as fh:
        return pickle.load(fh)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--duration", type=float, default=10.0, help="random manoeuvres' length [s]")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        old = _capture(args.old, args.duration, os.path.join(tmp, "old.pkl"))
        new = _capture(args.new, args.duration, os.path.join(tmp, "new.pkl"))
    differ = sorted(set(old) ^ set(new))
    for key in sorted(set(old) & set(new)):
        a, b = old[key], new[key]
        same = len(a) == len(b) and all(
            x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, b, strict=False))
        if not same:
            differ.append(key)
    print(f"{len(old)} groups compared; " + (f"differ: {differ}" if differ else "all equal bit for bit"))
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
