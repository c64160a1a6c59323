"""The manoeuvres by name: the registry behind ``evjax simulate --maneuver``."""

from __future__ import annotations

from collections.abc import Callable

import jax

from evjax._jit import jit
from evjax.maneuvers.library import (
    constant_radius,
    double_lane_change,
    full_acceleration,
    mu_step,
    num_steps,
    paper,
    regen_braking,
    sine_with_dwell,
    split_mu_braking,
    step_steer,
)
from evjax.maneuvers.random import default_dtype, random_maneuver
from evjax.maneuvers.signals import Maneuver

_random_jit = jit(random_maneuver, static_argnames=("duration", "dt", "dtype"))


def _random_seeded(*, seed=0, duration=10.0, dt=1e-3, dtype=None) -> Maneuver:
    """:func:`random_maneuver` from ``jax.random.PRNGKey(seed)`` (jitted: one dispatch)."""
    num_steps(duration, dt)
    return _random_jit(jax.random.PRNGKey(seed), duration=float(duration), dt=float(dt),
                       dtype=default_dtype(dtype))


MANEUVERS: dict[str, tuple[Callable[..., Maneuver], str]] = {
    "paper": (paper, "source paper: 20 m/s, left then right 0.03 rad steer pulse, 10 s"),
    "step_steer": (step_steer, "ISO 7401 step steer at 80 km/h to 4 m/s^2"),
    "sine_with_dwell": (sine_with_dwell, "FMVSS 126 sine with dwell, 0.7 Hz, 80 km/h coasting"),
    "double_lane_change": (
        double_lane_change,
        "ISO 3888-1 double lane change at 60 km/h, pure-pursuit driver",
    ),
    "constant_radius": (constant_radius, "ISO 4138 constant radius 40 m, speed ramp to 0.9 g"),
    "full_acceleration": (full_acceleration, "full torque from rest, straight, 10 s"),
    "regen_braking": (regen_braking, "regenerative braking 25 m/s to rest at 4 m/s^2, brake hold"),
    "split_mu_braking": (split_mu_braking, "straight braking on split mu 0.9 / 0.2, no ABS"),
    "mu_step": (mu_step, "cornering at 20 m/s, 4 m/s^2, mu 0.9 -> 0.3 at 4 s"),
    "random": (_random_seeded, "random smooth steer, speed, torque vectoring, friction (seeded)"),
}


def list_maneuvers() -> list[tuple[str, str]]:
    """The registered manoeuvres as (name, one-line description) pairs."""
    return [(name, desc) for name, (_, desc) in MANEUVERS.items()]


def build(name: str, *, dt=1e-3, duration=None, seed=0, dtype=None) -> Maneuver:
    """Build a registered manoeuvre by name.

    Args:
      name: a key of :data:`MANEUVERS` (see :func:`list_maneuvers`).
      dt: time step [s]; default 1e-3.
      duration: length [s]; default the manoeuvre's own.
      seed: PRNG seed, used by ``"random"`` only.
      dtype: floating dtype; default JAX's default float.

    Raises:
      ValueError: unknown name (the message lists the valid names).
    """
    if name not in MANEUVERS:
        raise ValueError(f"unknown manoeuvre {name!r}; valid names: {', '.join(MANEUVERS)}")
    builder = MANEUVERS[name][0]
    kwargs = dict(dt=dt, dtype=dtype)
    if duration is not None:
        kwargs["duration"] = duration
    if name == "random":
        kwargs["seed"] = seed
    return builder(**kwargs)
