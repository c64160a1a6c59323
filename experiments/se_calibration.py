"""Coverage of the fit's 95 % intervals on matched-model logs: robust against Gauss-Newton.

Each trial simulates a Dugoff truth (tests/_fit_cases.py's stiffnesses and
mu) on :func:`identification.reference.excitation_maneuver` with its own
manoeuvre seed and noise key, measures it with the production-car sensors
(noise, quantisation and biases; ``--bias random`` draws each channel's
bias per log from N(0, b^2), b the default bias of
:data:`evjax.estimation.sensors.DEFAULT_ERRORS`, the population of
sensors; ``--bias default`` keeps the default constant biases), fits it
with Dugoff from the default start (all logs one shape: one compiled fit)
and counts, per parameter, how often value +- t se covers the truth, for
the cluster-robust se (t from Student's t with G - 1 degrees of freedom,
G segments) and for the Gauss-Newton se (t = 1.96). The binomial band is
the central 95 % range of the coverage of n trials at p = 0.95.

Run:  python experiments/se_calibration.py [--trials 30] [--duration 6] [--segment 1] [--bias random]
"""

from __future__ import annotations

import argparse
import time


def bias_params(rng, mode: str):
    """The sensors of :func:`evjax.estimation.sensors.default_sensor_params`, with the bias of
    each channel kept (``"default"``) or drawn from N(0, b^2) (``"random"``)."""
    import jax.numpy as jnp

    from evjax.estimation.sensors import default_sensor_params

    sp = default_sensor_params()
    if mode == "default":
        return sp
    return type(sp)(*(c._replace(bias=jnp.asarray(float(c.bias) * rng.standard_normal(), c.bias.dtype))
                      for c in sp))


def run(trials: int, duration: float, segment: float, bias: str, first_seed: int = 100):
    """Per-trial errors and standard errors: dict of (trials, p) arrays and the names."""
    import jax
    import numpy as np

    import evjax
    import identification.fit as F
    from identification.reference import excitation_maneuver, reference_log, truth_params
    from tests._fit_cases import CONFIG, TRUE_CX, TRUE_CY, TRUE_MU

    config = F.FitConfig(**{**CONFIG.__dict__, "segment": segment})
    truth = np.array([*TRUE_CX, *TRUE_CY, TRUE_MU])
    rng = np.random.default_rng(first_seed)
    err, se, se_gn, t_q = [], [], [], []
    names = None
    for k in range(trials):
        seed = first_seed + k
        man = excitation_maneuver(mu=TRUE_MU, duration=duration, level=1.1, torque_level=0.9, seed=seed)
        truth_p = truth_params("dugoff", cx=TRUE_CX, cy=TRUE_CY)
        log, _ = reference_log(man, jax.random.PRNGKey(seed), params=truth_p,
                               sensor_params=bias_params(rng, bias))
        r = F.fit(log, evjax.default_params("dugoff"), mu=0.9, config=config)
        u = r.uncertainty
        names = r.names
        err.append(r.values - truth)
        se.append(u.se)
        se_gn.append(u.se_gauss_newton)
        t_q.append(u.t_quantile)
    return dict(names=names, err=np.array(err), se=np.array(se), se_gn=np.array(se_gn), t=np.array(t_q))


def table(res) -> list[str]:
    """The coverage table: per parameter, coverage and mean |error| / se of both estimates, the
    median ratio of the two se, and the mean signed error / robust se (a bias shows there)."""
    import numpy as np
    from scipy.stats import binom

    n = res["err"].shape[0]
    lo, hi = binom.ppf(0.025, n, 0.95) / n, binom.ppf(0.975, n, 0.95) / n
    a = np.abs(res["err"])
    cov_r = a <= res["t"][:, None] * res["se"]
    cov_g = a <= 1.96 * res["se_gn"]
    lines = [f"{n} fits; 95 % binomial band of the coverage at p = 0.95: "
             f"[{100 * lo:.0f} %, {100 * hi:.0f} %]",
             f"{'parameter':<10} {'robust cov.':>11} {'GN cov.':>8} {'|err|/SE rob.':>13} "
             f"{'|err|/SE GN':>11} {'SE rob./GN':>10} {'mean err/SE rob.':>16}"]
    for i, name in enumerate(res["names"]):
        lines.append(f"{name:<10} {100 * cov_r[:, i].mean():>9.0f} % {100 * cov_g[:, i].mean():>6.0f} % "
                     f"{np.mean(a[:, i] / res['se'][:, i]):>13.2f} "
                     f"{np.mean(a[:, i] / res['se_gn'][:, i]):>11.2f} "
                     f"{np.median(res['se'][:, i] / res['se_gn'][:, i]):>10.2f} "
                     f"{np.mean(res['err'][:, i] / res['se'][:, i]):>+16.2f}")
    lines.append(f"{'all':<10} {100 * cov_r.mean():>9.0f} % {100 * cov_g.mean():>6.0f} %")
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--duration", type=float, default=6.0, help="log length [s]")
    ap.add_argument("--segment", type=float, default=1.0, help="segment length [s]")
    ap.add_argument("--bias", choices=("random", "default"), default="random")
    args = ap.parse_args()
    t0 = time.perf_counter()
    res = run(args.trials, args.duration, args.segment, args.bias)
    print(f"se_calibration: {args.trials} Dugoff logs of {args.duration:g} s, segments of "
          f"{args.segment:g} s, {args.bias} sensor biases; {time.perf_counter() - t0:.0f} s")
    print("\n".join(table(res)))


if __name__ == "__main__":
    main()
