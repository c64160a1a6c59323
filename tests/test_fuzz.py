"""Property-based fuzzing of whole batched manoeuvres at the extremes.

Hypothesis draws batches of extreme manoeuvres (tests/_fuzz.py: v0 0 to
60 m/s, steer to the limit, torques past the envelope, brakes to lock,
per-wheel friction 0 to 1.5, slopes, speed control and path following) at
1 ms and 10 ms. For each: every output value finite, the gradients of a
trajectory loss with respect to the tire's stiffnesses and the road friction
finite, and two identical batched calls equal bit for bit. Single steps are
fuzzed in tests/test_step_properties.py. Shapes are fixed (8 members of 60
steps), so each time step compiles once and Hypothesis only feeds values.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import evjax
from tests._fuzz import fuzz_batch

B, T = 8, 60


def _loss(params, man, log_theta):
    th = jnp.exp(log_theta)
    q = params._replace(tire=params.tire._replace(cx=params.tire.cx * th[0], cy=params.tire.cy * th[1]))
    tr = evjax.simulate_batch(q, dataclasses.replace(man, mu=man.mu * th[2]))
    return jnp.mean(tr.vy ** 2) + jnp.mean(tr.yaw_rate ** 2) + 1e-3 * jnp.mean(tr.wheel_speed ** 2)


_grad = jax.jit(jax.grad(_loss, argnums=2))


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_extreme_batches_finite_differentiable_and_deterministic(dt):
    params = evjax.default_params()

    @settings(max_examples=6, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
    @given(seed=st.integers(0, 2**31 - 1), followers=st.sets(st.integers(0, B - 1), max_size=3))
    def check(seed, followers):
        man = fuzz_batch(seed, B, T, dt, followers=sorted(followers))
        a = evjax.simulate_batch(params, man)
        b = evjax.simulate_batch(params, man)
        for name in evjax.TRAJECTORY_FIELDS:
            x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
            assert np.all(np.isfinite(x)), (seed, name)
            assert np.array_equal(x, y), (seed, name)
        g = np.asarray(_grad(params, man, jnp.zeros(3)))
        assert np.all(np.isfinite(g)), (seed, g)

    check()
