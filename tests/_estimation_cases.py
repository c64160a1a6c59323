"""Simulated manoeuvres shared by the estimator tests (computed once per process).

Every case is 10 s at dt = 1 ms, simulated with the Magic Formula tire (the
truth; the estimators use Dugoff) and kept at 100 Hz, the measurement
grid. All cases with a straight reference path run in one
``simulate_batch``; the two path-following ones in their own rollouts;
then they are stacked, so that one vmapped observer and one vmapped EKF
cover them all. ``functools.cache`` shares the result between test
modules of one pytest process.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp

from evjax import SimConfig, default_params, maneuvers, simulate, simulate_batch
from evjax.estimation.sensors import default_sensor_params, measure
from evjax.maneuvers.signals import make_maneuver

DURATION, DT, GRID = 10.0, 1e-3, 0.01
STEPS = int(round(DURATION / DT))


def _with_mu(m, mu):
    return dataclasses.replace(m, mu=jnp.broadcast_to(jnp.asarray(mu, m.mu.dtype), m.mu.shape))


def _straight_cases():
    build = functools.partial(maneuvers.build, duration=DURATION, dt=DT)
    return {
        "paper": build("paper"),
        "step_steer": build("step_steer"),
        "sine_with_dwell": build("sine_with_dwell"),
        "full_acceleration": build("full_acceleration"),
        "regen_braking": build("regen_braking"),
        "split_mu_braking": build("split_mu_braking"),
        "mu_step": build("mu_step"),
        "random": build("random", seed=0),
        # Full acceleration on mu = 0.3: all four wheels spin (to the speed limiter).
        "spin_mu03": _with_mu(build("full_acceleration"), 0.3),
        # 400 N m on every wheel from 10 m/s, the front-left on mu = 0.3:
        # that wheel spins, the other three grip with 3 % slip.
        "one_wheel_ice": make_maneuver(STEPS, DT, torque=400.0, mu=[0.3, 0.9, 0.9, 0.9], v0=10.0),
        # Straight at 20 m/s under speed control (the lateral error dynamics).
        "straight20": make_maneuver(STEPS, DT, v_ref=20.0, speed_control=1.0, v0=20.0),
        # Parked: nothing moves.
        "standstill": make_maneuver(STEPS, DT, v0=0.0),
    }


@functools.cache
def suite():
    """``(names, truth)``: every case's trajectory (float32) on the 100 Hz grid, leading axis B."""
    params = default_params("magic")
    config = SimConfig(output_stride=int(round(GRID / DT)))
    cases = _straight_cases()
    names = list(cases)
    batch = simulate_batch(params, maneuvers.stack(list(cases.values())), config)
    extra = []
    for name in ("double_lane_change", "constant_radius"):
        extra.append(simulate(params, maneuvers.build(name, duration=DURATION, dt=DT), config))
        names.append(name)
    truth = jax.tree_util.tree_map(lambda a, *b: jnp.concatenate([a] + [x[None] for x in b]), batch, *extra)
    return tuple(names), truth


@functools.cache
def suite_measurements(noise_scale: float = 1.0, seed: int = 0):
    """Measurements of every case with the default sensors times ``noise_scale``."""
    names, truth = suite()
    sensors = default_sensor_params().scale_noise(noise_scale)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(names))
    return jax.vmap(lambda k, t: measure(k, t, sensors, dt_sim=GRID))(keys, truth)


def case(tree, names, name):
    """Member ``name`` of a batched pytree."""
    i = names.index(name)
    return jax.tree_util.tree_map(lambda a: a[i], tree)
