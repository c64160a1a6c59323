"""Experiment: cornering stiffness and friction fitted to the bundled real log.

Claim supported: on the bundled test-track log (evjax/data/mbds_sideslip.npz,
no wheel speeds or torques), a lateral-only fit (vx follows the log's INS
speed) of the front and rear cornering stiffness and mu on the first 70 %
of the log predicts the yaw rate and ay of the last 30 % with the RMS
errors written to the JSON, compared with the source's linear axle
stiffnesses Cf = 7.0e4, Cr = 1.2e5 N/rad (Dugoff per tire: half of
them; with mu 0.9 and with the fitted mu) and with evjax's default tire;
the fitted stiffnesses are compared with the source's.

The fit starts from evjax's default tire (51918 N/rad per tire, mu 0.9)
on the logged car's geometry and mass (evjax.estimation.mbds.MBDS_CAR), so agreement
with the source's values is not built in. Loss: yaw rate, ay and the
INS vy, each normalised by its standard deviation ("std": the residuals
here are model error, not sensor noise), multiple shooting with 2 s
segments. The held-out errors are given for the same 2 s restarts and for
a free run over the whole held-out part (one segment).

Run:  nice -n 5 python experiments/fit_real_log.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import time


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a tenth of the log, 20 iterations")
    ap.add_argument("--out", default="experiments/results")
    ap.add_argument("--segment", type=float, default=2.0)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--filtered", action="store_true",
                    help="the logger's filtered yaw rate and accelerations")
    args = ap.parse_args()

    import jax.numpy as jnp
    import numpy as np

    from evjax.estimation.mbds import MBDS_CAR, mbds_params, read_mbds_log
    from identification.fit import FitConfig, fit, plot_fit, prediction_errors

    log = read_mbds_log(filtered=args.filtered)
    if args.quick:
        log = log.slice(0, log.num_samples // 10)
    n = log.num_samples
    split = int(0.7 * n)
    train, test = log.slice(0, split), log.slice(split, n)
    steps = 20 if args.quick else args.steps

    source = mbds_params()  # the source's linear stiffnesses, per tire
    dt = source.vehicle.m.dtype
    start = source._replace(tire=source.tire._replace(cy=jnp.asarray([51918.0, 51918.0], dt)))
    config = FitConfig(free=("cy", "mu"), segment=args.segment, lateral_only=True, normalise="std",
                       steps=steps)
    print(f"real log: {n} samples at {log.dt:g} s ({log.duration:.1f} s); fit on the first {split} "
          f"({train.duration:.1f} s), test on the last {n - split}; "
          f"vx {log.vx.min():.2f} to {log.vx.max():.2f} m/s")
    t0 = time.perf_counter()
    result = fit(train, start, mu=0.9, config=config, progress=print)
    fit_s = time.perf_counter() - t0
    for line in result.table():
        print("  " + line)
    print(f"  {result.reason} after {result.iterations} iterations, {fit_s:.1f} s (including compilation)")
    for w in result.uncertainty.warnings:
        print("  warning:", w)

    whole = FitConfig(free=("cy", "mu"), segment=test.duration, lateral_only=True, normalise="std")
    candidates = {
        "fitted": (result.params, result.mu),
        "source_stiffness": (source, 0.9),
        "source_stiffness_fitted_mu": (source, result.mu),
        "evjax_default": (start, 0.9),
    }
    errors = {}
    for name, (p, mu) in candidates.items():
        seg = prediction_errors(test, p, mu=mu, config=config, scales=result.problem.scales)
        free = prediction_errors(test, p, mu=mu, config=whole, scales=result.problem.scales)
        errors[name] = dict(segments=seg["rms"], free_run=free["rms"])
        print(f"  held-out RMS, {name:<14} ({args.segment:g} s restarts): "
              + ", ".join(f"{k} {v:.4g}" for k, v in seg["rms"].items())
              + "; free run: " + ", ".join(f"{k} {v:.4g}" for k, v in free["rms"].items()))
    cy = result.values[:2]
    axle = 2.0 * cy
    src_axle = np.array([2.0 * MBDS_CAR["cy_front"], 2.0 * MBDS_CAR["cy_rear"]])
    print(f"  axle cornering stiffness: fitted Cf = {axle[0]:.4g}, Cr = {axle[1]:.4g} N/rad; "
          f"source Cf = {src_axle[0]:.4g}, Cr = {src_axle[1]:.4g} (ratio {axle[0] / src_axle[0]:.3f}, "
          f"{axle[1] / src_axle[1]:.3f})")
    os.makedirs(args.out, exist_ok=True)
    out = dict(
        claim=__doc__.splitlines()[0], quick=args.quick, samples=n, train_samples=split, dt=log.dt,
        fit=result.to_json(), fit_s=fit_s,
        axle_stiffness=dict(fitted=axle.tolist(), source=src_axle.tolist(),
                            se=(2.0 * result.uncertainty.se[:2]).tolist()),
        mu=result.mu, held_out_rms=errors,
    )
    path = os.path.join(args.out, "fit_real_log" + ("_quick" if args.quick else "") + ".json")
    with open(path, "w") as fh:
        json.dump(out, fh, indent=2, default=float)
    plots = plot_fit(result, os.path.join(args.out, "fit_real_log_plots"))
    print(f"wrote {path} and {len(plots)} plots")


if __name__ == "__main__":
    main()
