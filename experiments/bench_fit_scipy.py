"""Benchmark: the gradient-based fit against scipy.optimize.least_squares with finite differences.

Claim supported: on the same synthetic problem (a noisy 6 s Dugoff log of
identification.reference.excitation_maneuver, free cx, cy per axle and mu,
1 s multiple-shooting segments, the same normalised residuals), evjax's
fit (optax L-BFGS on jax.grad) and scipy's trust-region least squares
(method 'trf', Jacobian by 2-point finite differences, each residual
evaluation the same jitted function), both over the same unknowns (the 5
parameters and the starting vx, vy of each segment), reach the same optimum, and the JSON
gives the wall time of each (both after compilation, timed in the same
run on the same machine) and their ratio. float64 throughout, so the
finite differences are accurate.

Run:  nice -n 5 python experiments/bench_fit_scipy.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import time


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 2 s log")
    ap.add_argument("--out", default="experiments/results")
    args = ap.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)  # a script may; the library never does
    import numpy as np
    from scipy.optimize import least_squares

    import evjax
    from identification.fit import FitConfig, build_problem, fit
    from identification.reference import excitation_maneuver, reference_log, truth_params

    duration = 2.0 if args.quick else 6.0
    truth = dict(cx=(42000.0, 38000.0), cy=(58000.0, 66000.0), mu=0.85)
    man = excitation_maneuver(mu=truth["mu"], duration=duration, level=1.1, torque_level=0.9, seed=1)
    params = truth_params("dugoff", cx=truth["cx"], cy=truth["cy"])
    log, _ = reference_log(man, jax.random.PRNGKey(11), params=params)
    base = evjax.default_params("dugoff")
    config = FitConfig(free=("cx", "cy", "mu"), segment=1.0, steps=100, ftol=1e-10, gtol=1e-9)

    # evjax: compile once (a first fit), then time a second identical fit.
    t0 = time.perf_counter()
    fit(log, base, mu=0.9, config=config, uncertainty=False)
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ours = fit(log, base, mu=0.9, config=config, uncertainty=False)
    ours_s = time.perf_counter() - t0

    # scipy: the same residuals (jitted, compiled before timing).
    problem = build_problem(log, base, mu=0.9, config=config)
    st = problem.static
    calls = {"n": 0}

    # The same unknowns as the fit: the free parameters and the starting
    # vx, vy of every segment (FitConfig.fit_initial).
    p, q_shape = len(st.names), problem.q0.shape

    def residuals(x):
        calls["n"] += 1
        return np.asarray(problem.residuals(x[:p], x[p:].reshape(q_shape)), np.float64)

    x0 = np.concatenate([ours.start, problem.q0.reshape(-1)])
    lower = np.concatenate([st.lower, np.full(problem.q0.size, -np.inf)])
    upper = np.concatenate([st.upper, np.full(problem.q0.size, np.inf)])
    scale = np.concatenate([np.abs(ours.start), np.ones(problem.q0.size)])
    residuals(x0)
    calls["n"] = 0
    t0 = time.perf_counter()
    sp = least_squares(residuals, x0, jac="2-point", bounds=(lower, upper), x_scale=scale, method="trf",
                       xtol=1e-10, ftol=1e-10, gtol=1e-10)
    scipy_s = time.perf_counter() - t0
    q_diff = float(np.max(np.abs(sp.x[p:] - ours.q.reshape(-1))))
    sp.x = sp.x[:p]
    n_count = float(problem.data.count)
    scipy_loss = float(0.5 * np.sum(sp.fun**2) / n_count)

    rel = (ours.values - sp.x) / sp.x
    out = dict(
        claim=__doc__.splitlines()[0], quick=args.quick, duration=duration, names=list(ours.names),
        truth=[truth["cx"][0], truth["cx"][1], truth["cy"][0], truth["cy"][1], truth["mu"]],
        evjax=dict(values=ours.values.tolist(), loss=ours.loss_final, iterations=ours.iterations,
                   reason=ours.reason, wall_s=ours_s, first_call_s=first_s),
        scipy=dict(values=sp.x.tolist(), loss=scipy_loss, nfev=int(sp.nfev), residual_calls=calls["n"],
                   status=int(sp.status), message=sp.message, wall_s=scipy_s),
        relative_difference=rel.tolist(), speed_ratio=scipy_s / ours_s, unknowns=int(x0.size),
        max_abs_difference_segment_velocities=q_diff,
        residuals=int(sp.fun.size), device=str(jax.devices()[0]), jax_version=jax.__version__,
    )
    print(f"{'parameter':<10} {'truth':>10} {'evjax':>12} {'scipy':>12} {'rel. diff':>10}")
    for i, nme in enumerate(ours.names):
        print(f"{nme:<10} {out['truth'][i]:>10.6g} {ours.values[i]:>12.7g} {sp.x[i]:>12.7g} {rel[i]:>10.2e}")
    print(f"loss: evjax {ours.loss_final:.9g} ({ours.iterations} L-BFGS iterations, {ours.reason}), "
          f"scipy {scipy_loss:.9g} ({sp.nfev} evaluations, {calls['n']} residual calls with the FD Jacobian)")
    print(f"wall time after compilation: evjax {ours_s:.2f} s (first call with compilation {first_s:.2f} s), "
          f"scipy {scipy_s:.2f} s; scipy / evjax = {scipy_s / ours_s:.2f}")
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "bench_fit_scipy" + ("_quick" if args.quick else "") + ".json")
    with open(path, "w") as fh:
        json.dump(out, fh, indent=2)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
