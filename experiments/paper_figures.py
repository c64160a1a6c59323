"""The paper's figures 3-9 and an error table, observer against EKF.

Claim supported: on the paper's manoeuvre (20 m/s, a left then a right
0.03 rad steer pulse, 10 s), simulated with the Magic Formula tire and
measured with the default production-car sensors (noise, bias,
quantisation, 100 Hz), the paper's observer (Dugoff model) estimates vx,
vy, the slips and slip angles and the tire forces with the RMSE and
maximum errors printed here, next to an EKF on the same model and the
same measurements. The truth's tire is not the estimators' tire, so the
table measures model error as well as noise.

Writes (to --out, default experiments/results/paper_figures):
fig3_steering.png ... fig9_Fy.png (simulated against estimated), gains.png,
errors.json (the table, with per-wheel RMSE), and prints the table.

Run:  python experiments/paper_figures.py [--quick] [--seed S] [--noise F] [--out DIR]

--quick runs 4 s of the manoeuvre (the first pulse) instead of 10 s.
"""

from __future__ import annotations

import argparse
import json
import os
import time


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 s instead of 10 s, for CI")
    ap.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    ap.add_argument("--noise", type=float, default=1.0, help="noise scale over the defaults (default 1)")
    ap.add_argument("--out", default=os.path.join("experiments", "results", "paper_figures"))
    return ap.parse_args()


def main():
    args = _parse()
    import jax

    from evjax import maneuvers
    from evjax.estimation import run_estimators, simulate_and_measure
    from evjax.estimation.observer import format_errors
    from evjax.estimation.plots import plot_estimates
    from evjax.estimation.sensors import default_sensor_params

    t0 = time.perf_counter()
    man = maneuvers.paper(duration=4.0 if args.quick else 10.0)
    truth, meas = simulate_and_measure(
        man, jax.random.PRNGKey(args.seed), sensor_params=default_sensor_params().scale_noise(args.noise)
    )
    res = run_estimators(truth, meas)
    paths = plot_estimates(args.out, estimates={"observer": res["observer"], "EKF": res["ekf"]},
                           truth=truth, meas=meas, title="paper manoeuvre")
    table = format_errors(res["errors"])
    print(f"paper manoeuvre, {man.duration:g} s; truth: Magic Formula tire, lag drive; sensors: defaults x "
          f"{args.noise:g}, seed {args.seed}; estimators: Dugoff model, mu = 0.9")
    print("\n".join(table))
    print(f"EKF corrections skipped: {int(res['ekf_info'].status.sum())}")
    with open(os.path.join(args.out, "errors.json"), "w") as fh:
        json.dump(dict(duration=man.duration, seed=args.seed, noise=args.noise, errors=res["errors"],
                       figures=[os.path.basename(p) for p in paths]), fh, indent=2)
    print(f"wrote {len(paths) + 1} files to {os.path.abspath(args.out)} in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
