"""Benchmark: the gradient-based fit against scipy.optimize.least_squares with finite differences.

Claim supported: on the same synthetic problem (a noisy Dugoff log of
identification.reference.excitation_maneuver, free cx, cy per axle and mu,
1 s multiple-shooting segments, the same normalised residuals), evjax's
fit (optax L-BFGS on jax.grad) and scipy's trust-region least squares
(method 'trf', Jacobian by 2-point finite differences, each residual
evaluation the same jitted function), both over the same unknowns (the 5
parameters and the starting vx, vy of each segment), reach the same
optimum; the JSON gives the wall time of each (both after compilation,
timed in the same run on the same machine) and their ratio, for logs of
6 s (17 unknowns), 24 s (53) and 96 s (197): the finite-difference
Jacobian costs one residual evaluation per unknown, the gradient a fixed
few.
float64 throughout, so the finite differences are accurate.

Run:  nice -n 5 python -m benchmarks.bench_fit_scipy [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import time

# One BLAS thread: scipy's dense linear algebra with OpenBLAS's default
# threads ran 5 to 7 times slower on the shared 2-core benchmark machine
# (threads spinning against the other processes), which would flatter the
# gradient-based fit. Set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


def bench(duration: float, repeats: int = 3) -> dict:
    """Fit one log of ``duration`` seconds both ways; return the numbers."""
    import jax
    import numpy as np
    from scipy.optimize import least_squares

    import evjax
    from identification.fit import FitConfig, build_problem, fit
    from identification.reference import excitation_maneuver, reference_log, truth_params

    truth = dict(cx=(42000.0, 38000.0), cy=(58000.0, 66000.0), mu=0.85)
    man = excitation_maneuver(mu=truth["mu"], duration=duration, level=1.1, torque_level=0.9, seed=1)
    params = truth_params("dugoff", cx=truth["cx"], cy=truth["cy"])
    log, _ = reference_log(man, jax.random.PRNGKey(11), params=params)
    base = evjax.default_params("dugoff")
    config = FitConfig(free=("cx", "cy", "mu"), segment=1.0, steps=200, ftol=1e-10, gtol=1e-9)

    # evjax: compile once (a first fit), then time identical fits (the
    # fastest of ``repeats``: the machine is shared).
    t0 = time.perf_counter()
    fit(log, base, mu=0.9, config=config, uncertainty=False)
    first_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ours = fit(log, base, mu=0.9, config=config, uncertainty=False)
        times.append(time.perf_counter() - t0)
    ours_s = min(times)

    # scipy: the same residuals (jitted, compiled before timing), over the
    # same unknowns: the free parameters and the starting vx, vy of every
    # segment (FitConfig.fit_initial).
    problem = build_problem(log, base, mu=0.9, config=config)
    st = problem.static
    p, q_shape = len(st.names), problem.q0.shape
    calls = {"n": 0}

    def residuals(x):
        calls["n"] += 1
        return np.asarray(problem.residuals(x[:p], x[p:].reshape(q_shape)), np.float64)

    x0 = np.concatenate([ours.start, problem.q0.reshape(-1)])
    lower = np.concatenate([st.lower, np.full(problem.q0.size, -np.inf)])
    upper = np.concatenate([st.upper, np.full(problem.q0.size, np.inf)])
    scale = np.concatenate([np.abs(ours.start), np.ones(problem.q0.size)])
    residuals(x0)
    scipy_times = []
    for _ in range(repeats):
        calls["n"] = 0
        t0 = time.perf_counter()
        sp = least_squares(residuals, x0, jac="2-point", bounds=(lower, upper), x_scale=scale, method="trf",
                           xtol=1e-10, ftol=1e-10, gtol=1e-10)
        scipy_times.append(time.perf_counter() - t0)
    scipy_s = min(scipy_times)
    n_count = float(problem.data.count)
    scipy_loss = float(0.5 * np.sum(sp.fun**2) / n_count)
    # One residual evaluation and one loss gradient, for the cost model.
    t0 = time.perf_counter()
    for _ in range(10):
        residuals(x0)
    residual_s = (time.perf_counter() - t0) / 10

    rel = (ours.values - sp.x[:p]) / sp.x[:p]
    return dict(
        duration=duration, unknowns=int(x0.size), residuals=int(sp.fun.size), names=list(ours.names),
        truth=[truth["cx"][0], truth["cx"][1], truth["cy"][0], truth["cy"][1], truth["mu"]],
        evjax=dict(values=ours.values.tolist(), loss=ours.loss_final, iterations=ours.iterations,
                   reason=ours.reason, wall_s=ours_s, wall_s_all=times, first_call_s=first_s),
        scipy=dict(values=sp.x[:p].tolist(), loss=scipy_loss, nfev=int(sp.nfev), njev=int(sp.njev or 0),
                   residual_calls=calls["n"], status=int(sp.status), message=sp.message, wall_s=scipy_s,
                   wall_s_all=scipy_times),
        residual_eval_s=residual_s, relative_difference=rel.tolist(),
        max_abs_difference_segment_velocities=float(np.max(np.abs(sp.x[p:] - ours.q.reshape(-1)))),
        speed_ratio=scipy_s / ours_s,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one 2 s log")
    ap.add_argument("--durations", default="6,24,96", help="log lengths [s], comma-separated")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)  # a script may; the library never does

    durations = (2.0,) if args.quick else tuple(float(d) for d in args.durations.split(","))
    runs = [bench(d) for d in durations]
    for r in runs:
        print(f"log of {r['duration']:g} s: {r['unknowns']} unknowns, {r['residuals']} residuals")
        print(f"  {'parameter':<10} {'truth':>10} {'evjax':>12} {'scipy':>12} {'rel. diff':>10}")
        for i, nme in enumerate(r["names"]):
            print(f"  {nme:<10} {r['truth'][i]:>10.6g} {r['evjax']['values'][i]:>12.7g} "
                  f"{r['scipy']['values'][i]:>12.7g} {r['relative_difference'][i]:>10.2e}")
        ev, sc = r["evjax"], r["scipy"]
        print(f"  loss: evjax {ev['loss']:.9g} ({ev['iterations']} L-BFGS iterations, {ev['reason']}), "
              f"scipy {sc['loss']:.9g} ({sc['nfev']} evaluations, {sc['residual_calls']} residual calls with "
              f"the FD Jacobian); segment starts differ by {r['max_abs_difference_segment_velocities']:.2g} "
              "m/s at most")
        print(f"  wall time after compilation (fastest of 3): evjax {ev['wall_s']:.2f} s (first call with "
              f"compilation {ev['first_call_s']:.1f} s), scipy {sc['wall_s']:.2f} s; scipy / evjax = "
              f"{r['speed_ratio']:.2f}; one residual evaluation {1e3 * r['residual_eval_s']:.1f} ms")
    out = dict(claim=__doc__.splitlines()[0], quick=args.quick, runs=runs, device=str(jax.devices()[0]),
               jax_version=jax.__version__)
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "bench_fit_scipy" + ("_quick" if args.quick else "") + ".json")
    with open(path, "w") as fh:
        json.dump(out, fh, indent=2)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
