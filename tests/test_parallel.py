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
    # Euler: what is tested is where members run, not the integrator, and
    # Euler's step compiles in about half of RK4's time.
    cfg = evjax.SimConfig(integrator="euler")
    ms = maneuvers.random_batch(jax.random.PRNGKey(3), 8, duration=0.3)
    sharded = shard_batch(ms)
    assert len(sharded.steer.sharding.device_set) == 4
    a = evjax.simulate_batch(p, sharded, cfg)
    assert len(a.vx.sharding.device_set) == 4  # the result stays distributed
    b = evjax.simulate_batch(p, jax.device_put(ms, jax.devices()[0]), cfg)
    for name in evjax.TRAJECTORY_FIELDS:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        # Blocks of 2 against one of 8: other float32 rounding is allowed
        # (measured 0 with Euler; up to 4.7e-5 of the scale with RK4, in Fx,
        # where Cx lambda amplifies the slip's rounding); a misplaced member
        # would be off by O(1).
        scale = max(1.0, float(np.max(np.abs(y))))
        assert np.max(np.abs(x - y)) <= 1e-4 * scale, name
    # Tiled: 24 manoeuvres, 6 per device, each device's share in tiles of 4
    # (padded to 8) with BATCH_TILE = 4; against one untiled block.
    import evjax.simulator as sim
    ms24 = maneuvers.random_batch(jax.random.PRNGKey(4), 24, duration=0.2)
    sim.BATCH_TILE = 4
    a = evjax.simulate_batch(p, shard_batch(ms24), cfg)
    sim.BATCH_TILE = 1024
    b = evjax.simulate_batch(p, jax.device_put(ms24, jax.devices()[0]), cfg)
    for name in evjax.TRAJECTORY_FIELDS:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.shape == y.shape, name
        # Other block sizes, other float32 rounding (measured 0 with Euler;
        # up to 2.6e-5 of the scale with RK4, Fx = Cx lambda amplifying the
        # slip's rounding); a misplaced member or tile would be off by O(1).
        scale = max(1.0, float(np.max(np.abs(y))))
        assert np.max(np.abs(x - y)) <= 1e-4 * scale, name
    # Drawn in place on each device: the same members as drawn on one.
    from evjax.parallel import batch_sharding
    drawn = maneuvers.random_batch(jax.random.PRNGKey(3), 8, duration=0.3, sharding=batch_sharding())
    assert len(drawn.steer.sharding.device_set) == 4
    for x, y in zip(jax.tree_util.tree_leaves(drawn), jax.tree_util.tree_leaves(ms), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-6)
    # Generated in the rollout (RandomBatch), the random numbers drawn in
    # place: the same trajectories as the stored batch on one device.
    src = maneuvers.random_source(jax.random.PRNGKey(3), 8, duration=0.3, sharding=batch_sharding())
    assert len(src.v0.sharding.device_set) == 4
    a = evjax.simulate_batch(p, src, cfg)
    assert len(a.vx.sharding.device_set) == 4
    b = evjax.simulate_batch(p, jax.device_put(ms, jax.devices()[0]), cfg)
    for name in evjax.TRAJECTORY_FIELDS:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert np.max(np.abs(x - y)) <= 1e-4 * max(1.0, float(np.max(np.abs(y)))), name
    # A gradient through the sharded rollout, its forward and backward loops
    # one kernel on each device: that of the unmarked single-device rollout.
    import jax.numpy as jnp
    mesh = sim._batch_mesh(sharded)
    def loss(cy, m, one_kernel):
        q = p._replace(tire=p.tire._replace(cy=cy))
        c = evjax.SimConfig(integrator="euler", one_kernel=one_kernel)
        run = sim._batch_sharded_jit(*mesh, c, None, False, False) if one_kernel else (
            lambda q, m: sim._batch(q, m, c, None, follows_path=False))
        tr = run(q, m)[1]
        return jnp.mean(tr.yaw_rate**2) + 0.01 * jnp.mean(tr.ay**2)
    grad = jax.jit(jax.grad(lambda cy, m: loss(cy, m, True))).lower(p.tire.cy, sharded).compile()
    marked = [line for line in grad.as_text().splitlines()
              if " call(" in line and 'xla_cpu_small_call="true"' in line]
    assert len(marked) == 2, len(marked)  # the forward and the backward call
    g = grad(p.tire.cy, sharded)
    g_ref = jax.grad(lambda cy: loss(cy, jax.device_put(ms, jax.devices()[0]), False))(p.tire.cy)
    assert np.all(np.abs(np.asarray(g_ref)) > 0)
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-4)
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


# One-kernel loops (evjax.parallel.one_kernel_loops): the rollout and its
# gradient, run in a fresh process with the switch and in one without.
LOOPS_SCRIPT = textwrap.dedent(
    """
    import sys, re, numpy as np, jax, jax.numpy as jnp
    import evjax
    from evjax import maneuvers, simulator
    from evjax.parallel import one_kernel_loops
    if sys.argv[1] == "on":
        assert one_kernel_loops()
    p = evjax.default_params()
    ms = maneuvers.random_batch(jax.random.PRNGKey(5), 6, duration=0.3)
    # The switch alone, without the rollout's marked call; Euler compiles in
    # half of RK4's time, and the switch acts on the loop, not the step.
    config = evjax.SimConfig(one_kernel=False, integrator="euler")

    def loss(theta):
        q = p._replace(tire=p.tire._replace(cx=theta[:2], cy=theta[2:]))
        tr = simulator._batch(q, ms, config, None, follows_path=False)[1]
        return jnp.mean(tr.yaw_rate ** 2) + 0.01 * jnp.mean(tr.ay ** 2)

    theta = jnp.concatenate([p.tire.cx, p.tire.cy])
    grad = jax.jit(jax.grad(loss))
    grad = grad.lower(theta).compile()  # compiled once, inspected and run
    hlo = grad.as_text()
    loops = len(re.findall(r" while\\(", hlo))
    kernels = hlo.count("xla_cpu_small_call")
    tr = evjax.simulate_batch(p, ms, config)
    np.savez(sys.argv[2], vx=tr.vx, ay=tr.ay, omega=tr.wheel_speed, fx=tr.Fx, grad=grad(theta),
             loops=loops, kernels=kernels)
    """
)


def test_one_kernel_loops_same_results_and_whole_gradient(tmp_path):
    import numpy as np

    from evjax.parallel import one_kernel_flag

    runs = {}
    for mode in ("off", "on"):
        env = dict(os.environ, JAX_PLATFORMS="cpu")
        env.pop("XLA_FLAGS", None)
        if mode == "off":  # no loop as one kernel, whatever XLA's default threshold
            env["XLA_FLAGS"] = one_kernel_flag(0)
        path = tmp_path / f"{mode}.npz"
        out = subprocess.run([sys.executable, "-c", LOOPS_SCRIPT, mode, str(path)], env=env,
                             capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-3000:]
        runs[mode] = np.load(path)
    off, on = runs["off"], runs["on"]
    # With the switch, both loops of the gradient (the forward scan and the
    # backward scan) compile as one kernel each: a scatter (the gradient of
    # a gather) in the step would keep the backward scan out.
    assert int(on["loops"]) == 2 and int(on["kernels"]) == 2, (on["loops"], on["kernels"])
    assert int(off["loops"]) == 2 and int(off["kernels"]) == 0, (off["loops"], off["kernels"])
    # Same values: the same fused loops, run in one kernel, up to rounding
    # (here, Euler: ay differs by 9.4e-8 of its scale from step 187 of
    # member 1, vx, the wheel speeds and Fx not at all; with RK4 a wheel
    # speed differed by 4 float32 ulps). The tire force is the slip
    # stiffness times the slip ratio, so its rounding is bounded relative to
    # the stiffness Cx (per unit slip), not to the force. The gradient sums
    # its per-vehicle terms in another order, so its rounding is bounded
    # relative to its largest component (d/d cy_front, 350 times the
    # smallest): measured up to 4.9e-7 of a component, 7e-16 absolute.
    for name in ("vx", "ay", "omega"):
        scale = max(1.0, float(np.max(np.abs(off[name]))))
        assert np.max(np.abs(on[name] - off[name])) <= 1e-6 * scale, name
    cx = 37407.0  # N per unit slip (the default tire, paper Table 1)
    assert np.max(np.abs(on["fx"] - off["fx"])) <= 1e-6 * cx
    np.testing.assert_allclose(on["grad"], off["grad"], rtol=1e-5, atol=1e-6 * np.max(np.abs(off["grad"])))
    assert np.all(np.abs(off["grad"]) > 0)


def test_one_kernel_loops_flags(monkeypatch):
    import warnings

    import pytest

    from evjax import parallel

    option = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"
    monkeypatch.setattr(parallel, "_backend_started", lambda: False)
    monkeypatch.setenv("XLA_FLAGS", "--foo")
    assert parallel.one_kernel_loops() is True
    assert os.environ["XLA_FLAGS"] == "--foo " + option
    # Already there (a second call), or the user's own backend options: left alone.
    assert parallel.one_kernel_loops() is True
    assert os.environ["XLA_FLAGS"] == "--foo " + option
    monkeypatch.setenv("XLA_FLAGS", "--xla_backend_extra_options=xla_cpu_other=1")
    assert parallel.one_kernel_loops() is False
    assert os.environ["XLA_FLAGS"] == "--xla_backend_extra_options=xla_cpu_other=1"
    # The user's threshold at XLA's default (1024 bytes) makes no loop one kernel.
    monkeypatch.setenv("XLA_FLAGS", option.replace("=1000000000", "=1024"))
    assert parallel.one_kernel_loops() is False and not parallel.one_kernel_active()
    monkeypatch.delenv("XLA_FLAGS")
    assert parallel.one_kernel_loops(5000) is True
    assert os.environ["XLA_FLAGS"] == option.replace("=1000000000", "=5000")
    with pytest.raises(ValueError, match="threshold"):
        parallel.one_kernel_loops(-1)
    # Too late once JAX's backend runs: a warning, nothing changed.
    monkeypatch.setattr(parallel, "_backend_started", lambda: True)
    monkeypatch.setenv("XLA_FLAGS", "--foo")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert parallel.one_kernel_loops() is False
    assert any("already started" in str(w.message) for w in caught)
    assert os.environ["XLA_FLAGS"] == "--foo"


def test_backend_started_reads_jax():
    import jax.numpy as jnp

    from evjax import parallel

    jnp.zeros(1).block_until_ready()
    assert parallel._backend_started() is True
