"""Tuning the observer's gains by gradient descent: a fuller run than ``evjax tune``'s defaults.

Claim supported: Adam on the estimation error of vx and vy
(:mod:`identification.tuning`: mean over manoeuvres of the per-manoeuvre
RMSE of vx plus that of vy), over random manoeuvres with friction in
[0.3, 1.0] simulated with the Magic Formula tire and measured with the
default production-car sensors, changes the observer's RMSE (Dugoff
model) by the amounts printed here: on held-out validation manoeuvres of
the same distribution, on the paper's manoeuvre, and on manoeuvres with
friction outside the training range ([0.15, 0.3] and [1.0, 1.2]: the
robustness report). The tables compare the tuned gains with the
defaults (``evjax.estimation.observer.DEFAULT_GAINS``) on the same measurements.

Writes (to --out, default experiments/results/tune_observer): gains.json
(``evjax.estimation.observer.load_gains`` / ``evjax estimate --gains``), tune.json
(config, loss history, every table), loss.png; and
experiments/results/tune_observer.json (the summary printed here).

Run:  python experiments/tune_observer.py [--manoeuvres N] [--steps K] [--duration S] [--seed S]
                                          [--free a,b,...] [--detune F] [--quick] [--out DIR]

--quick: 16 manoeuvres x 3 s, 30 steps. --detune F starts from the
defaults with every free gain times F (a deliberately wrong start).
"""

from __future__ import annotations

import argparse
import json
import os
import time


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--manoeuvres", type=int, default=128, help="training + validation (default 128)")
    ap.add_argument("--steps", type=int, default=200, help="largest number of Adam steps (default 200)")
    ap.add_argument("--duration", type=float, default=4.0, help="manoeuvre length [s] (default 4)")
    ap.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    ap.add_argument("--free", default=None, help="comma-separated free gains (default: schedule, k_vy)")
    ap.add_argument("--lr", type=float, default=0.05, help="peak learning rate (default 0.05)")
    ap.add_argument("--w-force", type=float, default=0.0, help="weight of the force RMSE per kN (default 0)")
    ap.add_argument("--detune", type=float, default=None, help="start from the free gains times this factor")
    ap.add_argument("--quick", action="store_true", help="16 manoeuvres x 3 s, 30 steps")
    ap.add_argument("--out", default=os.path.join("experiments", "results", "tune_observer"))
    return ap.parse_args()


def main():
    args = _parse()
    from evjax.parallel import use_all_cores

    use_all_cores()
    import jax.numpy as jnp

    from evjax.estimation.observer import default_gains
    from identification import tuning

    kwargs = dict(manoeuvres=args.manoeuvres, steps=args.steps, duration=args.duration, seed=args.seed,
                  learning_rate=args.lr, w_force=args.w_force)
    if args.quick:
        kwargs.update(manoeuvres=16, steps=30, duration=3.0)
    if args.free:
        kwargs["free"] = args.free
    config = tuning.TuneConfig(**kwargs)
    init = None
    if args.detune is not None:
        g = default_gains()
        init = g._replace(**{n: getattr(g, n) * jnp.asarray(args.detune, g.k_vx.dtype) for n in config.free})

    t0 = time.perf_counter()
    n_train, n_val = config.split
    print(
        f"tuning {', '.join(config.free)} on {n_train} random manoeuvres x {config.duration:g} s "
        f"(mu {config.mu_range[0]:g}-{config.mu_range[1]:g}), {n_val} for validation, seed {config.seed}; "
        f"truth: Magic Formula tire, lag drive; sensors: defaults; observer: Dugoff"
        + (f"; start: free gains x {args.detune:g}" if init is not None else "; start: default gains")
    )
    out = tuning.run(config, args.out, init=init, log=lambda line: None)
    result = out["result"]
    for name in ["train", "validation", "paper"] + [n for n, _ in config.robustness]:
        print()
        print("\n".join(result.table_lines(name)))
    print()
    print("robustness (friction outside the training range), pooled RMSE, start -> tuned:")
    head = f"{'set':<12}{'mu':<12}{'vx before':>11}{'vx after':>11}{'change':>9}"
    head += f"{'vy before':>11}{'vy after':>11}"
    head += f"{'change':>9}"
    print(head)
    print("-" * len(head))
    summary_sets = {}
    for name in ["validation"] + [n for n, _ in config.robustness] + ["paper"]:
        info = result.sets[name]
        row = {}
        cells = f"{name:<12}{info['mu_range'][0]:g}-{info['mu_range'][1]:g}".ljust(24)
        for sig in ("vx", "vy"):
            b, a = result.rmse(name, sig, "before"), result.rmse(name, sig, "after")
            row[sig] = dict(before=b, after=a, change=(a - b) / b)
            cells += f"{b:>11.4g}{a:>11.4g}{100 * (a - b) / b:>+8.1f}%"
        summary_sets[name] = dict(info, rmse=row)
        print(cells)
    print()
    print("free gains:")
    print("\n".join(result.gains_lines()))
    t = result.timings
    print(
        f"stopped after {len(result.history['step']) - 1} steps ({result.stop_reason}); best step "
        f"{result.best_step}; training loss {result.history['loss'][0]:.5g} -> "
        f"{min(result.history['loss']):.5g}; "
        f"simulate {t['simulate']:.1f} s, first step {t['first_step']:.1f} s, training {t['train']:.1f} s, "
        f"total {time.perf_counter() - t0:.1f} s"
    )
    summary = dict(
        config=result.to_json()["config"],
        start=f"detuned x {args.detune:g}" if init is not None else "defaults",
        sets=summary_sets, gains=result.to_json()["gains"], initial_gains=result.to_json()["initial_gains"],
        best_step=result.best_step, stop_reason=result.stop_reason, timings=t, files=out["files"],
    )
    path = os.path.join(os.path.dirname(os.path.abspath(args.out)), os.path.basename(args.out) + ".json")
    with open(path, "w") as fh:
        json.dump(summary, fh, indent=2)
    print(f"wrote {len(out['files'])} files to {os.path.abspath(args.out)} and {path}")


if __name__ == "__main__":
    main()
