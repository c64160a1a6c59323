"""Tests of :mod:`evjax.parallel`: a sharded batch equals the single-device run.

The host-device count must be set before JAX starts, so the check runs in a
subprocess with XLA_FLAGS=--xla_force_host_platform_device_count=4.
"""

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    import evjax
    from evjax import maneuvers
    from evjax.parallel import shard_batch
    assert len(jax.devices()) == 4, jax.devices()
    p = evjax.default_params()
    ms = maneuvers.random_batch(jax.random.PRNGKey(3), 8, duration=0.3)
    sharded = shard_batch(ms)
    assert len(sharded.steer.sharding.device_set) == 4
    a = evjax.simulate_batch(p, sharded)
    assert len(a.vx.sharding.device_set) == 4  # the result stays distributed
    b = evjax.simulate_batch(p, jax.device_put(ms, jax.devices()[0]))
    for name in evjax.Trajectory._fields:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        scale = max(1.0, float(np.max(np.abs(y))))
        assert np.max(np.abs(x - y)) <= 1e-5 * scale, name
    # Tiled: 24 manoeuvres, 6 per device, each device's share in tiles of 4
    # (padded to 8) with BATCH_TILE = 4; against one untiled block.
    import evjax.simulator as sim
    ms24 = maneuvers.random_batch(jax.random.PRNGKey(4), 24, duration=0.2)
    sim.BATCH_TILE = 4
    a = evjax.simulate_batch(p, shard_batch(ms24))
    sim.BATCH_TILE = 1024
    b = evjax.simulate_batch(p, jax.device_put(ms24, jax.devices()[0]))
    for name in evjax.Trajectory._fields:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.shape == y.shape, name
        # Other block sizes, other float32 rounding: measured up to 2.6e-5 of
        # the scale (Fx = Cx lambda amplifies the slip's rounding); a
        # misplaced member or tile would be off by O(1).
        scale = max(1.0, float(np.max(np.abs(y))))
        assert np.max(np.abs(x - y)) <= 1e-4 * scale, name
    # Drawn in place on each device: the same members as drawn on one.
    from evjax.parallel import batch_sharding
    drawn = maneuvers.random_batch(jax.random.PRNGKey(3), 8, duration=0.3, sharding=batch_sharding())
    assert len(drawn.steer.sharding.device_set) == 4
    for x, y in zip(jax.tree_util.tree_leaves(drawn), jax.tree_util.tree_leaves(ms), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-6)
    # Not divisible by the device count: left on one device, still correct.
    odd = jax.tree_util.tree_map(lambda a: a[:3], ms)
    assert shard_batch(odd) is odd
    print("OK")
    """
)


def test_sharded_batch_equals_single_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("OK")


def test_use_all_cores_respects_user_flags(monkeypatch):
    from evjax.parallel import use_all_cores

    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=3 --foo")
    assert use_all_cores() == 3
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=3 --foo"
    monkeypatch.setenv("XLA_FLAGS", "--foo")
    assert use_all_cores(5) == 5
    assert os.environ["XLA_FLAGS"] == "--foo --xla_force_host_platform_device_count=5"
