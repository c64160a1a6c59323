"""Extreme but legal manoeuvres, for the batch-correctness and fuzz tests.

Each member draws (NumPy, seeded) from the ranges a user's batch may reach:
v0 from 0 to 60 m/s, steer up to the path follower's limit, wheel torques at
and past the drive envelope (either sign), brakes up to lock, per-wheel
friction from 0 to 1.5, slopes of +-0.2 rad, and a share of members under the
speed controller or the pure-pursuit path follower. The signals change at a
few random instants within the manoeuvre (steps), so that members cross
regimes: a wheel locks, a tire saturates, friction drops to zero.
"""

from __future__ import annotations

import numpy as np

import evjax
from evjax.maneuvers.signals import Maneuver

MAX_STEER = 0.6  # evjax.default_params().driver.max_steer [rad]
MAX_TORQUE = 1500.0  # past the drive envelope's 1000-odd N m at the wheel
MAX_BRAKE = 4000.0  # past what a 0.3 m tire at mu 1.5 transmits under 4 kN


def _piecewise(rng, n, shape, lo, hi, pieces=3):
    """(n, *shape) values held over ``pieces`` random intervals."""
    cuts = np.sort(rng.integers(1, max(n, 2), size=pieces - 1))
    levels = rng.uniform(lo, hi, size=(pieces,) + shape)
    idx = np.searchsorted(cuts, np.arange(n), side="right")
    return levels[idx]


def fuzz_member(rng, n: int, dt: float, *, path_follow: bool = False, dtype=np.float32) -> Maneuver:
    """One extreme manoeuvre of ``n`` steps (see the module docstring)."""
    v0 = float(rng.choice([0.0, rng.uniform(0.0, 60.0), 60.0], p=[0.15, 0.7, 0.15]))
    steer = _piecewise(rng, n, (), -MAX_STEER, MAX_STEER)
    torque = _piecewise(rng, n, (4,), -MAX_TORQUE, MAX_TORQUE)
    torque *= rng.random((1, 4)) < 0.7  # some wheels coast
    brake = _piecewise(rng, n, (4,), 0.0, MAX_BRAKE) * (rng.random((1, 4)) < 0.5)
    mu = _piecewise(rng, n, (4,), 0.0, 1.5)
    mu[:, rng.random(4) < 0.1] = 0.0  # ice under a wheel: zero friction
    slope = _piecewise(rng, n, (), -0.2, 0.2) * (rng.random() < 0.5)
    speed_control = float(rng.random() < 0.3)
    v_ref = _piecewise(rng, n, (), 0.0, 40.0)
    follow = 1.0 if path_follow else 0.0
    s = np.arange(200) * 1.0
    path = np.stack([s, 5.0 * np.sin(s / 15.0) * rng.uniform(0.0, 1.0)], axis=-1)
    return evjax.make_maneuver(
        n, dt, steer=steer.astype(dtype) * (1 - follow), torque=torque.astype(dtype),
        brake=brake.astype(dtype), mu=mu.astype(dtype), slope=slope.astype(dtype), v_ref=v_ref.astype(dtype),
        speed_control=speed_control, path_follow=follow, path=path.astype(dtype), path_ds=1.0, v0=v0,
        dtype=dtype,
    )


def fuzz_batch(seed: int, b: int, n: int, dt: float = 1e-3, *, followers=(), dtype=np.float32) -> Maneuver:
    """A batch of ``b`` extreme manoeuvres; members ``followers`` follow the path."""
    from evjax import maneuvers

    rng = np.random.default_rng(seed)
    follow = set(followers)
    return maneuvers.stack([fuzz_member(rng, n, dt, path_follow=i in follow, dtype=dtype) for i in range(b)])
