"""Benchmark: evjax's Levenberg-Marquardt fit against scipy.optimize.least_squares.

Claim supported: on the same problem (a noisy Dugoff log of
identification.reference.excitation_maneuver, free cx, cy per axle and mu,
1 s multiple-shooting segments, l2 loss, the same normalised residuals and
the same start, the free parameters and every segment's starting vx, vy
as unknowns), evjax's fit (``optimizer="lm"``: Levenberg-Marquardt on the
exact forward-mode Jacobian, the segment unknowns eliminated by a Schur
complement, in jitted ``lax.while_loop`` chunks) and scipy's trust-region
least squares (method 'trf', bounds on the parameters, given the exact
Jacobian: the same forward-mode Jacobian, assembled dense) reach the same
optimum. For logs of 6, 24 and 96 s the table gives the iterations
(evjax: residual-and-Jacobian evaluations; scipy: residual evaluations
nfev and Jacobian evaluations njev), the wall time of the first call
(with compilation) and of the second (compiled), the final loss and the
largest relative difference of the parameters. float64 throughout; one
BLAS thread.

Run:  nice -n 5 python -m benchmarks.bench_fit_lm [--durations 6,24,96] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import time

# One BLAS thread (benchmarks/bench_fit_scipy.py: OpenBLAS's threads spin
# against the other processes of the shared 2-core machine). Before numpy.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


def bench(duration: float) -> dict:
    """Fit one log of ``duration`` seconds both ways; return the numbers."""
    import functools

    import jax
    import jax.numpy as jnp
    import numpy as np
    from scipy.optimize import least_squares

    import evjax
    import identification.fit as F
    from identification.least_squares import arrowhead_jacobian
    from identification.parameters import to_unconstrained
    from identification.reference import excitation_maneuver, reference_log, truth_params

    truth = dict(cx=(42000.0, 38000.0), cy=(58000.0, 66000.0), mu=0.85)
    man = excitation_maneuver(mu=truth["mu"], duration=duration, level=1.1, torque_level=0.9, seed=1)
    log, _ = reference_log(man, jax.random.PRNGKey(11), params=truth_params("dugoff", cx=truth["cx"],
                                                                             cy=truth["cy"]))
    base = evjax.default_params("dugoff")
    config = F.FitConfig(free=("cx", "cy", "mu"), segment=1.0, steps=200, ftol=1e-10, gtol=1e-9, xtol=1e-10)

    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        ours = F.fit(log, base, mu=0.9, config=config, uncertainty=False)
        times.append(time.perf_counter() - t0)

    # scipy: the same residuals (the fit's per-segment layout) in the
    # physical parameters, with bounds, and their exact Jacobian.
    problem = ours.problem
    st, data = problem.static, problem.data
    p, q_shape = len(st.names), problem.q0.shape

    def seg_residuals(values, q):
        zp = jnp.stack(to_unconstrained(tuple(values), st.props))
        return F._segment_residuals_z(st, problem.base, data, zp, q)

    res_jit = jax.jit(lambda x: seg_residuals(x[:p], x[p:].reshape(q_shape)).reshape(-1))
    jac_jit = jax.jit(lambda x: arrowhead_jacobian(seg_residuals, x[:p], x[p:].reshape(q_shape)))
    n_seg, n_q = q_shape

    def fun(x):
        return np.asarray(res_jit(jnp.asarray(x)), np.float64)

    def jac(x):
        _, jp, jq = (np.asarray(a, np.float64) for a in jac_jit(jnp.asarray(x)))
        m = jp.shape[1]
        j = np.zeros((n_seg, m, p + n_seg * n_q))
        j[:, :, :p] = jp
        for i in range(n_seg):
            j[i, :, p + i * n_q:p + (i + 1) * n_q] = jq[i]
        return j.reshape(n_seg * m, -1)

    x0 = np.concatenate([ours.start, problem.q0.reshape(-1)])
    bounds = (np.concatenate([st.lower, np.full(x0.size - p, -np.inf)]),
              np.concatenate([st.upper, np.full(x0.size - p, np.inf)]))
    run = functools.partial(least_squares, fun, x0, jac=jac, bounds=bounds, method="trf",
                            x_scale=np.maximum(np.abs(x0), 1.0), xtol=1e-10, ftol=1e-10, gtol=1e-10)
    scipy_times = []
    for _ in range(2):
        t0 = time.perf_counter()
        sp = run()
        scipy_times.append(time.perf_counter() - t0)
    count = float(data.count)
    rel = (ours.values - sp.x[:p]) / sp.x[:p]
    return dict(
        duration=duration, unknowns=int(x0.size), residuals=int(sp.fun.size), names=list(ours.names),
        evjax=dict(values=ours.values.tolist(), loss=ours.loss_final, iterations=ours.iterations,
                   reason=ours.reason, first_s=times[0], second_s=times[1]),
        scipy=dict(values=sp.x[:p].tolist(), loss=float(0.5 * np.sum(sp.fun**2) / count), nfev=int(sp.nfev),
                   njev=int(sp.njev), status=int(sp.status), message=sp.message, first_s=scipy_times[0],
                   second_s=scipy_times[1]),
        max_rel_difference=float(np.max(np.abs(rel))),
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", default="6,24,96", help="log lengths [s], comma-separated")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)  # a script may; the library never does

    runs = []
    head = (f"{'log':>5} {'unknowns':>8} {'solver':<7} {'iterations':>14} {'first [s]':>10} "
            f"{'second [s]':>10} {'loss':>16} {'max rel. diff':>13}")
    print(head)
    print("-" * len(head))
    for d in (float(x) for x in args.durations.split(",")):
        r = bench(d)
        runs.append(r)
        ev, sc = r["evjax"], r["scipy"]
        print(f"{d:>4g}s {r['unknowns']:>8} {'lm':<7} {ev['iterations']:>14} {ev['first_s']:>10.2f} "
              f"{ev['second_s']:>10.2f} {ev['loss']:>16.12g} {r['max_rel_difference']:>13.2e}", flush=True)
        its = f"{sc['nfev']} f, {sc['njev']} J"
        print(f"{'':>5} {'':>8} {'scipy':<7} {its:>14} {sc['first_s']:>10.2f} {sc['second_s']:>10.2f} "
              f"{sc['loss']:>16.12g}", flush=True)
    out = dict(claim=__doc__.splitlines()[0], runs=runs, device=str(jax.devices()[0]),
               jax_version=jax.__version__)
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "bench_fit_lm.json")
    with open(path, "w") as fh:
        json.dump(out, fh, indent=2)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
