"""Benchmark: evjax against a plain NumPy loop and scipy's solve_ivp (one run).

Claim supported: at N = 1000 manoeuvres, evjax's batched rollout (RK4,
float32, dt = 1 ms, all cores as host devices) does the vehicle-steps per
second written to the JSON, as ratios to (a) the same model and integrator
written as a NumPy loop vectorised over the batch (benchmarks/numpy_model.py,
checked equal to evjax by tests/benchmarks/test_numpy_model.py; float64, NumPy's
natural precision) and (b) scipy.integrate.solve_ivp (RK45, rtol 1e-6,
atol 1e-8) per manoeuvre on the same ODE, with the PI speed controller in
continuous time (its integral a state of the ODE).

Run:  python -m benchmarks.bench_baselines [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import time


def _load_numpy_model():
    from benchmarks import numpy_model

    return numpy_model


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--batch", type=int, default=1000)
    args = ap.parse_args()

    from evjax.parallel import shard_batch, use_all_cores

    use_all_cores()
    import jax
    import numpy as np
    from scipy.integrate import solve_ivp

    import evjax
    from evjax import maneuvers

    nm = _load_numpy_model()
    n = 100 if args.quick else args.batch
    duration = 0.5 if args.quick else 2.0
    params = evjax.default_params()
    ms = maneuvers.random_batch(jax.random.PRNGKey(0), n, duration=duration)
    steps = ms.num_steps
    config = evjax.SimConfig(output_stride=steps)

    # evjax (float32), sharded over all host devices.
    sharded = shard_batch(ms)
    jax.block_until_ready(evjax.simulate_batch(params, sharded, config))
    t0 = time.perf_counter()
    jax.block_until_ready(evjax.simulate_batch(params, sharded, config))
    evjax_s = time.perf_counter() - t0
    evjax_rate = n * steps / evjax_s

    # NumPy loop over time, vectorised over the batch.
    p_np = nm.params_from_evjax(params)
    m_np = nm.maneuvers_to_numpy(ms)
    t0 = time.perf_counter()
    nm.simulate(p_np, m_np)
    numpy_s = time.perf_counter() - t0
    numpy_rate = n * steps / numpy_s

    # solve_ivp, one manoeuvre at a time, on a few manoeuvres.
    n_ivp = 2 if args.quick else 5
    keys = ("X", "Y", "psi", "vx", "vy", "r", "omega", "torque", "ax_lt", "ay_lt")
    sizes = (1, 1, 1, 1, 1, 1, 4, 4, 1, 1)
    v, drv = p_np["vehicle"], p_np["driver"]
    m_eff = v["m"] + 4 * v["jw"] / v["radius"] ** 2

    def unpack(y):
        out, i = {}, 0
        for key, size in zip(keys, sizes, strict=True):
            out[key] = y[i:i + size].reshape((4, 1) if size == 4 else (1,))
            i += size
        return out, y[i:i + 1]

    ivp_s, ivp_nfev = [], []
    for j in range(n_ivp):
        mj = {k: (a[j:j + 1] if isinstance(a, np.ndarray) else a) for k, a in m_np.items()}

        def rhs(t, y, mj=mj):
            s, integ = unpack(y)
            k = min(int(t / mj["dt"]), steps - 1)
            err = mj["v_ref"][:, k] - s["vx"]
            a_cmd = np.clip(drv["kp"] * err + drv["ki"] * integ, drv["a_min"], drv["a_max"])
            steer = mj["steer"][:, k]
            cs, sn = np.cos(steer), np.sin(steer)
            u = dict(
                cos=np.stack([cs, cs, [1.0], [1.0]]),
                sin=np.stack([sn, sn, [0.0], [0.0]]),
                torque=mj["torque"][:, k].T + mj["speed_control"][:, k] * m_eff * v["radius"] * a_cmd / 4,
                brake=mj["brake"][:, k].T,
                mu=mj["mu"][:, k].T,
                slope=mj["slope"][:, k],
            )
            # solve_ivp integrates the continuous model: the envelope at the current speed.
            u["torque_ref"] = nm.clamp_torque(p_np["drive"], u["torque"], s["omega"])
            d = nm.derivative(p_np, s, u)
            return np.concatenate([d[key].ravel() for key in keys] + [err * mj["speed_control"][:, k]])

        y0 = np.concatenate(
            [
                np.zeros(3),
                mj["v0"],
                np.zeros(2),
                np.full(4, mj["v0"][0] / v["radius"]),
                np.zeros(4),
                np.zeros(2),
                np.zeros(1),
            ]
        )
        t0 = time.perf_counter()
        sol = solve_ivp(rhs, (0.0, duration), y0, method="RK45", rtol=1e-6, atol=1e-8)
        ivp_s.append(time.perf_counter() - t0)
        ivp_nfev.append(int(sol.nfev))
    ivp_per_maneuver = float(np.mean(ivp_s))
    ivp_rate = steps / ivp_per_maneuver

    result = dict(
        benchmark="bench_baselines",
        batch=n,
        steps=steps,
        dt=float(ms.dt),
        devices=len(jax.devices()),
        evjax=dict(run_s=evjax_s, steps_per_s=evjax_rate, dtype="float32"),
        numpy=dict(run_s=numpy_s, steps_per_s=numpy_rate, dtype="float64"),
        solve_ivp=dict(
            maneuvers=n_ivp,
            mean_s_per_maneuver=ivp_per_maneuver,
            nfev=ivp_nfev,
            steps_per_s=ivp_rate,
            method="RK45",
            rtol=1e-6,
        ),
        evjax_over_numpy=evjax_rate / numpy_rate,
        evjax_over_solve_ivp=evjax_rate / ivp_rate,
    )
    print(json.dumps(result, indent=2))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "bench_baselines.json"), "w") as f:
        json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
