"""Sideslip on a real test-track log: the paper's lateral observer against a linear single-track KF.

Claim supported: on the bundled 550 s log of a real car driven hard on a
track (evjax/data/mbds_sideslip.npz, 100 Hz, INS sideslip (``beta_true`` in the source);
Leanza, Reina, Blanco-Claraco, Sensors 21(16):5409, 2021, MIT licence),
the paper's lateral velocity observer (eqs. 19-20, Dugoff tire) run at the
INS's vx estimates the CG sideslip with the RMSE and maximum error printed
here, next to the linear single-track Kalman filter of the study that
published the log, computed in the same run on the same inputs.

Set-up (all of it printed and stored with the numbers):

- Inputs to both estimators: the raw steer angle, yaw rate and lateral
  acceleration (``steer``, ``yaw_rate``, ``ay``; the observer also reads
  ``ax`` for the load transfer), and vx from the INS (the log has no
  wheel speeds); a second run uses the logger's filtered signals.
- The car: ``evjax.estimation.mbds.mbds_params``: m, Jz, lF, lR and the track from
  the source's code; CG height 0.45 m assumed (the source gives none).
- The tire: Dugoff with the source's linear cornering stiffnesses (Cf =
  7.0e4, Cr = 1.2e5 N/rad per axle, the values of their linear KF) and the
  friction ASSUMED at mu = 1.2 (``evjax.estimation.mbds.MBDS_ASSUMED_MU``: the peak
  filtered lateral acceleration is 1.2 g, so the grip is at least that).
  The stiffnesses are never fitted here (fitting Cy and mu to this log is
  experiments/fit_real_log.py's job).
- The observer: the default gains (``evjax.estimation.observer.DEFAULT_GAINS``, chosen
  on simulated manoeuvres of another car), with mu as above; vy_hat(0) = 0.
- The linear KF (``evjax.estimation.ekf.linear_kf``): tuned by the source's recipe
  (``evjax.estimation.linear_kf_noise_from_log``: measurement noise from
  the signals' content above 12.5 Hz, the process noise 1000 times the
  steer's, P0 = 1e4 I), beta(0) = 0.
- Errors against ``beta_true`` over the whole log (every sample, no
  warm-up excluded), per 55 s segment, and where |beta_true| > 1 deg;
  vy against the INS vy.
- A second, calibrated variant: the observer's assumed mu and its lateral
  gain k_vy picked from a grid (mu 1.0 to 2.0, k_vy 0.1 to 1) by the
  sideslip RMSE on the first 30 % of the log, then scored on the last
  70 % next to the uncalibrated observer and the linear KF on the same
  70 %. The whole grid's RMSE is stored as a sensitivity table.

Writes (to --out, default experiments/results/real_log_sideslip):
real_log_sideslip.json (every number printed), sideslip.png (the whole
log) and sideslip_zoom.png (30 s around the largest measured sideslip).

Run:  python experiments/real_log_sideslip.py [--out DIR] [--quick]

--quick runs the first 60 s only.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

SEGMENTS = 10
FIT_SHARE = 0.3
MU_GRID = (1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.8, 2.0)
K_VY_GRID = (0.1, 0.2, 0.5, 1.0)


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join("experiments", "results", "real_log_sideslip"))
    ap.add_argument("--quick", action="store_true", help="the first 60 s only")
    return ap.parse_args()


def _err(est, ref, keep=None):
    e = np.asarray(est, np.float64) - np.asarray(ref, np.float64)
    if keep is not None:
        e = e[keep]
    return dict(rmse_deg=float(np.rad2deg(np.sqrt(np.mean(e**2)))),
                max_deg=float(np.rad2deg(np.max(np.abs(e)))))


def main():
    args = _parse()
    import jax.numpy as jnp

    from evjax.estimation import LINEAR_KF, log_references, run_on_log
    from evjax.estimation.log import read_log
    from evjax.estimation.mbds import MBDS_ASSUMED_MU, MBDS_SIDESLIP_PATH, mbds_params, read_mbds_log
    from evjax.estimation.observer import default_gains, estimate
    from evjax.estimation.plots import plot_sideslip

    t0 = time.perf_counter()
    duration = 60.0 if args.quick else None
    data = read_mbds_log(duration=duration)
    params, reference = mbds_params(), log_references(data)
    meas = data.arrays(params.vehicle.m.dtype)
    log_name, seconds = data.source, float(data.time[-1] - data.time[0])
    whole = read_log(MBDS_SIDESLIP_PATH, require_wheels=False)
    print(f"log: {log_name}, {seconds:g} s, {data.time.shape[0]} samples at 100 Hz")
    for note in data.notes:
        print("  " + note)
    print(f"  peak |ay_filtered| = {np.max(np.abs(whole.extra['ay_filtered'])):.2f} m/s^2, peak |ay| = "
          f"{np.max(np.abs(whole.ay)):.2f} m/s^2, peak |sideslip| = "
          f"{np.rad2deg(np.max(np.abs(whole.extra['sideslip']))):.2f} deg, vx in "
          f"[{np.min(whole.vx):.1f}, {np.max(whole.vx):.1f}] m/s")

    res = run_on_log(data, params, mu=MBDS_ASSUMED_MU)
    jnp.asarray(res["observer"].vy).block_until_ready()
    run_s = time.perf_counter() - t0
    beta_ref = np.asarray(reference["sideslip"], np.float64)
    t = np.asarray(data.time, np.float64)
    est = {"observer": np.asarray(res["observer"].sideslip),
           LINEAR_KF: np.asarray(res["baseline"]["sideslip"])}
    vy_est = {"observer": np.asarray(res["observer"].vy), LINEAR_KF: np.asarray(res["baseline"]["vy"])}

    large = np.abs(beta_ref) > np.deg2rad(1.0)
    results = dict(
        log=log_name, duration=seconds, samples=int(t.size), notes=list(data.notes),
        assumed_mu=MBDS_ASSUMED_MU, cy_fitted=False, gains="default",
        linear_kf_noise={k: np.asarray(v).tolist() for k, v in res["lkf_noise"]._asdict().items()},
        whole={}, large_sideslip={}, vy={}, segments=[], filtered={}, calibrated={}, grid=[],
    )
    for name, b in est.items():
        results["whole"][name] = _err(b, beta_ref)
        results["large_sideslip"][name] = dict(_err(b, beta_ref, large), samples=int(large.sum()))
        e = vy_est[name] - np.asarray(reference["vy"], np.float64)
        results["vy"][name] = dict(rmse=float(np.sqrt(np.mean(e**2))), max=float(np.max(np.abs(e))))
    bounds = np.linspace(0, t.size, SEGMENTS + 1).astype(int)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        row = dict(t0=float(t[a]), t1=float(t[b - 1]),
                   max_abs_beta_deg=float(np.rad2deg(np.max(np.abs(beta_ref[a:b])))))
        for name, beta in est.items():
            row[name] = _err(beta[a:b], beta_ref[a:b])
        results["segments"].append(row)

    # The logger's filtered ax, ay, yaw rate as inputs to both.
    filt = run_on_log(read_mbds_log(duration=duration, filtered=True), params, mu=MBDS_ASSUMED_MU)
    results["filtered"] = {"observer": _err(filt["observer"].sideslip, beta_ref),
                           LINEAR_KF: _err(filt["baseline"]["sideslip"], beta_ref)}

    # Calibration of (mu, k_vy) on the first 30 %, scored on the rest (same jit: gains are arrays).
    split = int(FIT_SHARE * t.size)
    fit, test = slice(0, split), slice(split, None)
    gains = default_gains()
    best = None
    for k_vy in K_VY_GRID:
        for mu in MU_GRID:
            g = gains._replace(mu=jnp.asarray(mu, gains.mu.dtype), k_vy=jnp.asarray(k_vy, gains.k_vy.dtype))
            b = np.asarray(estimate(params, g, meas, vx=meas.vx).sideslip)
            row = dict(mu=mu, k_vy=k_vy, whole=_err(b, beta_ref), fit=_err(b[fit], beta_ref[fit]),
                       test=_err(b[test], beta_ref[test]))
            results["grid"].append(row)
            if best is None or row["fit"]["rmse_deg"] < best["fit"]["rmse_deg"]:
                best = row
    results["calibrated"] = dict(
        split_time=float(t[split]), mu=best["mu"], k_vy=best["k_vy"], fit_rmse_deg=best["fit"]["rmse_deg"],
        test={"observer, calibrated": best["test"], "observer": _err(est["observer"][test], beta_ref[test]),
              LINEAR_KF: _err(est[LINEAR_KF][test], beta_ref[test])},
    )

    # Report.
    print(f"\nsideslip error against beta_true [deg], raw inputs, default gains, mu = {MBDS_ASSUMED_MU:g} "
          f"(assumed), Cy = source's linear values:")
    print(f"{'':<28}{'observer RMSE':>15}{'observer max':>14}{'linear KF RMSE':>16}{'linear KF max':>15}")

    def line(label, row_obs, row_kf):
        print(f"{label:<28}{row_obs['rmse_deg']:>15.3f}{row_obs['max_deg']:>14.3f}"
              f"{row_kf['rmse_deg']:>16.3f}{row_kf['max_deg']:>15.3f}")

    line("whole log", results["whole"]["observer"], results["whole"][LINEAR_KF])
    line(f"|beta_true| > 1 deg ({int(large.sum())})", results["large_sideslip"]["observer"],
         results["large_sideslip"][LINEAR_KF])
    for row in results["segments"]:
        line(f"t {row['t0']:.0f}-{row['t1']:.0f} s (max {row['max_abs_beta_deg']:.1f})", row["observer"],
             row[LINEAR_KF])
    line("filtered inputs, whole log", results["filtered"]["observer"], results["filtered"][LINEAR_KF])
    print(f"\nvy error against the INS vy [m/s]: observer RMSE {results['vy']['observer']['rmse']:.3f} "
          f"(max {results['vy']['observer']['max']:.3f}), linear KF RMSE "
          f"{results['vy'][LINEAR_KF]['rmse']:.3f} (max {results['vy'][LINEAR_KF]['max']:.3f})")
    cal = results["calibrated"]
    print(f"\ncalibrated on t < {cal['split_time']:.0f} s (first {100 * FIT_SHARE:.0f} %): "
          f"mu = {cal['mu']:g}, "
          f"k_vy = {cal['k_vy']:g} (fit RMSE {cal['fit_rmse_deg']:.3f} deg); scored on the rest [deg]:")
    for name, row in cal["test"].items():
        print(f"  {name:<22} RMSE {row['rmse_deg']:.3f}  max {row['max_deg']:.3f}")
    print("\nobserver sideslip RMSE over the whole log [deg] by (k_vy, mu) (sensitivity):")
    print("  k_vy \\ mu " + "".join(f"{mu:>7g}" for mu in MU_GRID))
    for k_vy in K_VY_GRID:
        cells = [r["whole"]["rmse_deg"] for r in results["grid"] if r["k_vy"] == k_vy]
        print(f"  {k_vy:<10g}" + "".join(f"{c:>7.3f}" for c in cells))
    noise = results["linear_kf_noise"]
    print(f"linear KF noise (source's recipe): q_steer {noise['q_steer']:.4g} rad, r_ay {noise['r_ay']:.4g} "
          f"m/s^2, r_yaw {noise['r_yaw']:.4g} rad/s")

    os.makedirs(args.out, exist_ok=True)
    title = f"{log_name}: sideslip, default gains, mu = {MBDS_ASSUMED_MU:g} assumed"
    paths = plot_sideslip(args.out, t, beta_ref, est, title=title)
    k = int(np.argmax(np.abs(beta_ref)))
    window = (max(t[0], t[k] - 15.0), min(t[-1], t[k] + 15.0))
    paths += plot_sideslip(args.out, t, beta_ref, est, window=window, name="sideslip_zoom.png",
                           title=f"{log_name}: sideslip around its largest value")
    results["run_s"] = run_s
    results["wall_s"] = time.perf_counter() - t0
    results["figures"] = [os.path.basename(p) for p in paths]
    path = os.path.join(args.out, "real_log_sideslip.json")
    with open(path, "w") as fh:
        json.dump(results, fh, indent=2)
    print(f"wrote {path} and {len(paths)} figures in {results['wall_s']:.1f} s")


if __name__ == "__main__":
    main()
