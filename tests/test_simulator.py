"""Tests of :mod:`evjax.simulator`: reference physics, batching, retracing, errors.

Reference physics is checked against independent results: the linear
bicycle model (steady cornering) and a tight ``scipy`` solve of the
coast-down ODE. Transformation checks: ``simulate_batch`` and
``jax.vmap(simulate)`` equal a Python loop, new values do not retrace, the
dtype is kept, float32 stays close to float64. Structural errors name the
field. The 'dtc' drive's motor-rate window (``motor_window``) equals the
rollout's vehicle-rate motor outputs and aggregates to them.

Compilation dominates the run time, so the tests share a few grids: the
long float64 runs use ``LONG`` (10 s at 2 ms), the batching tests ``SHORT``
(0.2 s at 1 ms).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import evjax
from evjax import SimConfig, default_params, make_maneuver, maneuvers, simulate, simulate_batch
from evjax.powertrain.dtc import MotorTrajectory
from evjax.simulator import (
    _batch_jit,
    _follows_path,
    _rollout,
    _rollout_jit,
    _uses_brakes,
    initial_state,
    motor_window,
    rollout,
)

LONG_T, LONG_DT = 5000, 2e-3  # 10 s
SHORT_T, SHORT_DT = 200, 1e-3  # 0.2 s
DTC, LAG = SimConfig(drive="dtc"), SimConfig(drive="lag")


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


# --------------------------------------------------------------------------
# Steady cornering against the linear bicycle model


@pytest.mark.parametrize("speed", [10.0, 20.0, 30.0])
def test_steady_cornering_matches_linear_bicycle(x64, speed):
    """Constant steer 0.01 rad at constant speed: r / delta of the bicycle model.

    Linear bicycle (two tires per axle, each of cornering stiffness Cy):

        r / delta = vx / (L (1 + K vx^2)),  K = m (lR - lF) / (2 Cy L^2)

    What the full model adds: lateral load transfer (no effect while every
    tire is in Dugoff's linear range), track width (second order), tan(alpha)
    and cos(delta) (second order), and the drive torque that holds the speed
    against drag and rolling resistance. That torque is the only first-order
    difference: its slip lambda (about 0.002 at 20 m/s) divides every
    lateral force by (1 + lambda), raising K to K (1 + lambda), and the front
    tires' drive force Fx_f adds Fx_f sin(delta) to the front lateral force,
    which scales the response by (1 + Fx_f / Cy). Measured: the plain
    bicycle is off by +0.079 %, +0.096 %, +0.116 % at 10, 20, 30 m/s; with
    the two corrections the residual is 3e-5, 1.5e-5, 1.2e-4.
    """
    p = default_params()
    v = p.vehicle
    delta = 0.01
    man = make_maneuver(LONG_T, LONG_DT, steer=delta, speed_control=1.0, v_ref=speed, v0=speed)
    tr = simulate(p, man)
    last = slice(-int(round(1.0 / LONG_DT)), None)  # the last second
    vx = float(np.mean(tr.vx[last]))
    r = float(np.mean(tr.yaw_rate[last]))
    vy = float(np.mean(tr.vy[last]))
    # Settled: the yaw rate is constant to 1e-4 of itself over the last second.
    assert np.std(tr.yaw_rate[last]) < 1e-4 * abs(r)
    assert abs(vx - speed) < 0.01 * speed  # the PI controller holds the speed

    m, lf, lr = float(v.m), float(v.lf), float(v.lr)
    wheelbase = lf + lr
    cy = float(p.tire.cy[0])
    assert cy == float(p.tire.cy[1])
    k_us = m * (lr - lf) / (2.0 * cy * wheelbase**2)
    r_bicycle = vx * delta / (wheelbase * (1.0 + k_us * vx**2))
    err = r / r_bicycle - 1.0
    assert abs(err) < 0.01, f"yaw rate {r} vs linear bicycle {r_bicycle}: {100 * err:.3f} %"

    # The same with the drive-torque corrections: much tighter.
    lam = float(np.mean(tr.slip_ratio[last]))
    fx_front = float(np.mean(tr.Fx[last][:, :2]))
    r_refined = vx * delta * (1.0 + fx_front / cy) / (wheelbase * (1.0 + k_us * (1.0 + lam) * vx**2))
    assert abs(r / r_refined - 1.0) < 5e-4

    # Bicycle sideslip: the rear axle's force m vx r lF / L from its slip
    # angle lR r / vx - vy / vx (measured agreement 0.1-0.4 %).
    vy_bicycle = lr * r - m * vx**2 * r * lf / (wheelbase * 2.0 * cy)
    assert abs(vy / vy_bicycle - 1.0) < 0.02


# --------------------------------------------------------------------------
# Coast-down against the resistance ODE


def test_coast_down_matches_ode(x64):
    """Coasting from 30 m/s: m_eff dv/dt = -(0.5 rho S Cd v^2 + Crr m g tanh(v / 0.1)).

    m_eff = m + 4 Jw / R^2: the free wheels are slowed by their tires, so
    their inertia adds to the car's. Reference: scipy DOP853, rtol 1e-12.
    Measured max relative error over 10 s: 4e-6 (the tire's small slip).
    """
    p = default_params()
    v = p.vehicle
    tr = simulate(p, make_maneuver(LONG_T, LONG_DT, v0=30.0))
    m, jw, radius, g = float(v.m), float(v.jw), float(v.radius), float(v.g)
    m_eff = m + 4.0 * jw / radius**2
    drag = 0.5 * float(v.rho) * float(v.area) * float(v.cd)
    rolling = float(v.crr) * m * g

    def rhs(_, y):
        return [-(drag * y[0] * abs(y[0]) + rolling * np.tanh(y[0] / 0.1)) / m_eff]

    t = np.asarray(tr.time)
    sol = solve_ivp(rhs, (0.0, t[-1]), [30.0], t_eval=t, method="DOP853", rtol=1e-12, atol=1e-12)
    assert sol.success
    rel = np.abs(np.asarray(tr.vx) - sol.y[0]) / sol.y[0]
    assert rel.max() < 1e-3, f"coast-down max relative error {rel.max():.2e}"
    # It slows down noticeably: leaving the wheel inertia out of m_eff would
    # shift vx by 0.35 %, well above the tolerance.
    assert sol.y[0][-1] < 28.0
    # Straight: no lateral motion; the free wheels roll (slip below 1e-3).
    assert np.max(np.abs(tr.vy)) < 1e-9 and np.max(np.abs(tr.yaw_rate)) < 1e-9
    assert np.max(np.abs(tr.slip_ratio)) < 1e-3


# --------------------------------------------------------------------------
# float32 against float64, dtypes kept


def _paper_like(dtype):
    """20 m/s under speed control, steer pulses +-0.03 rad (1-2 s, 4-5 s)."""
    t = np.arange(LONG_T) * LONG_DT
    steer = 0.03 * (((t >= 1.0) & (t < 2.0)).astype(float) - ((t >= 4.0) & (t < 5.0)).astype(float))
    p = default_params(dtype=dtype)
    man = make_maneuver(LONG_T, LONG_DT, steer=steer, speed_control=1.0, v_ref=20.0, v0=20.0, dtype=dtype)
    return simulate(p, man)


def test_float32_close_to_float64_and_dtypes_kept():
    """The paper-like manoeuvre in float32 stays close to float64.

    Measured max differences over 10 s: vx 9.4e-5 m/s (4.7e-6 relative),
    vy 7.7e-7 m/s, yaw rate 4.5e-7 rad/s, Fy 3.4e-3 N. The tolerances below
    leave a margin of 10 to 20.
    """
    tr32 = _paper_like(jnp.float32)
    with jax.enable_x64(True):
        tr64 = _paper_like(jnp.float64)
    for name in evjax.TRAJECTORY_FIELDS:
        assert getattr(tr32, name).dtype == jnp.float32, name
        assert getattr(tr64, name).dtype == jnp.float64, name
    d = {
        name: np.max(np.abs(np.asarray(getattr(tr32, name), np.float64) - np.asarray(getattr(tr64, name))))
        for name in ("vx", "vy", "yaw_rate", "Fy")
    }
    assert np.max(np.abs(tr64.yaw_rate)) > 0.1  # the pulses turn the car
    assert d["vx"] < 1e-4 * 20.0, d
    assert d["vy"] < 1e-5, d
    assert d["yaw_rate"] < 1e-5, d
    assert d["Fy"] < 0.05, d


# --------------------------------------------------------------------------
# Batching: simulate_batch and vmap equal a loop; no retrace


def _short_maneuvers():
    """Three manoeuvres on the SHORT grid that differ in every kind of signal."""
    t = np.arange(SHORT_T) * SHORT_DT
    return [
        make_maneuver(SHORT_T, SHORT_DT, steer=0.05 * np.sin(2 * np.pi * t / 0.2), torque=200.0, v0=15.0),
        make_maneuver(
            SHORT_T, SHORT_DT, steer=-0.1, brake=np.where(t > 0.05, 800.0, 0.0)[:, None] * np.ones(4),
            mu=[0.9, 0.9, 0.4, 0.4], v0=25.0,
        ),
        make_maneuver(SHORT_T, SHORT_DT, speed_control=1.0, v_ref=12.0, v0=8.0, mu=0.6),
    ]


def _param_sets():
    p = default_params()
    q = p._replace(vehicle=p.vehicle._replace(m=p.vehicle.m * 1.2, h=p.vehicle.h * 0.8),
                   tire=p.tire._replace(cy=p.tire.cy * jnp.array([1.1, 0.9])))
    r = p._replace(tire=p.tire._replace(cx=p.tire.cx * 0.7), drive=p.drive._replace(tau_m=p.drive.tau_m * 3))
    return [p, q, r]


@pytest.fixture(scope="module")
def loop_results():
    """Per-manoeuvre reference results from a Python loop of ``simulate``."""
    mans, ps = _short_maneuvers(), _param_sets()
    shared = [simulate(ps[0], m) for m in mans]
    per_params = [simulate(p, m) for p, m in zip(ps, mans, strict=True)]
    return mans, ps, shared, per_params


def _assert_traj_close(batched, singles):
    for name in evjax.TRAJECTORY_FIELDS:
        want = np.stack([np.asarray(getattr(s, name)) for s in singles])
        got = np.asarray(getattr(batched, name))
        assert got.shape == want.shape, name
        # float32 round-off of a different (batch-minor) layout: measured
        # below 4e-6 of each field's scale; a mixed-up batch or wheel axis
        # would be off by O(1).
        scale = max(np.max(np.abs(want)), 1e-3)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4 * scale, err_msg=name)


def test_simulate_batch_equals_loop(loop_results):
    mans, ps, shared, _ = loop_results
    _assert_traj_close(simulate_batch(ps[0], _stack(mans)), shared)


def test_tiled_batch_equals_loop(loop_results, monkeypatch):
    """Batches above BATCH_TILE, or of a badly aligned width, run as tiles,
    the last one overlapping its neighbour where they do not divide the
    batch: 5 manoeuvres in tiles of 3 (members 0-2 and 2-4), shared and
    per-member parameters, against the loop."""
    import evjax.simulator as sim

    # Widths from 64 up: multiples of 16, not of 512.
    assert [sim._width(m) for m in (1, 63, 64, 981, 1000, 1008, 1024, 512)] == [
        1, 63, 64, 992, 1008, 1008, 1040, 528]
    assert sim._tiling(5000) == (5, 1008) and sim._tiling(1031) == (2, 528)  # 1031 is prime
    assert sim._tiling(992) == (1, 992) and sim._tiling(1000) == (1, 1000)
    assert sim._tiling(981) == (2, 496) and sim._tiling(1024) == (2, 528) and sim._tiling(63) == (1, 63)
    mans, ps, shared, per_params = loop_results
    # One-kernel loops (read from XLA_FLAGS) tile by ONE_KERNEL_TILE instead.
    from evjax.parallel import LOOP_OPTION, one_kernel_active

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert not one_kernel_active() and sim._tile_limit() == sim.BATCH_TILE
    monkeypatch.setenv("XLA_FLAGS", f"--xla_backend_extra_options={LOOP_OPTION}=1024")  # XLA's default
    assert not one_kernel_active() and sim._tiling(1000) == (1, 1000)
    monkeypatch.setenv("XLA_FLAGS", f"--xla_force_host_platform_device_count=2 "
                       f"--xla_backend_extra_options={LOOP_OPTION}=1000000000")
    assert one_kernel_active() and sim._tile_limit() == sim.ONE_KERNEL_TILE == 256
    assert sim._tiling(1000) == (4, 256) and sim._tiling(500) == (2, 256) and sim._tiling(640) == (3, 224)
    assert sim._tiling(200) == (1, 200) and sim._tiling(1000, 1024) == (1, 1000)
    monkeypatch.delenv("XLA_FLAGS")
    monkeypatch.setattr(sim, "BATCH_TILE", 3)
    assert sim._tiling(5) == (2, 3)
    five = mans + mans[:2]
    _assert_traj_close(simulate_batch(ps[0], _stack(five)), shared + shared[:2])
    got = simulate_batch(_stack(ps + ps[:2]), _stack(five), batched_params=True)
    _assert_traj_close(got, per_params + per_params[:2])



def test_chunked_batch_equals_loop(loop_results, monkeypatch):
    """Where the batch's signals exceed CHUNK_BYTES, the rollout lays them
    out for the scan one chunk of steps at a time: with every batch chunked
    (CHUNK_BYTES = 0) into chunks of 50 steps, the trajectories equal the
    loop of single rollouts, at output stride 1 and 5."""
    import evjax.simulator as sim

    # The chunk is a multiple of the checkpoint segment dividing the steps,
    # at least CHUNK_STEPS long; one chunk where none fits or all is small.
    assert sim._chunk_steps(10000, 1, 1, 10**6) == 200
    assert sim._chunk_steps(10000, 1000, 1000, 10**6) == 1000
    assert sim._chunk_steps(10000, 10, 0, 10**6) == 200
    assert sim._chunk_steps(10007, 1, 1, 10**6) == 10007  # prime
    assert sim._chunk_steps(10000, 1, 1, 100) == 10000  # 1 MB in all
    assert sim._chunk_steps(10000, 1, 1, None) == 200  # in chunks whatever the size (a generated batch)
    mans, ps, shared, _ = loop_results
    monkeypatch.setattr(sim, "CHUNK_BYTES", 0)
    monkeypatch.setattr(sim, "CHUNK_STEPS", 50)
    assert sim._chunk_steps(SHORT_T, 5, 5, 68) == 50
    sim._batch_jit.clear_cache()
    try:
        _assert_traj_close(simulate_batch(ps[0], _stack(mans)), shared)
        strided = simulate_batch(ps[0], _stack(mans), SimConfig(output_stride=5))
        _assert_traj_close(strided, [jax.tree_util.tree_map(lambda a: a[::5], s) for s in shared])
    finally:
        sim._batch_jit.clear_cache()


def _assert_same_traj(got, want, rel):
    for name in evjax.TRAJECTORY_FIELDS:
        x, y = np.asarray(getattr(got, name)), np.asarray(getattr(want, name))
        assert x.shape == y.shape, name
        assert np.max(np.abs(x - y)) <= rel * max(1.0, float(np.max(np.abs(y)))), name


def test_random_source_rollout_equals_its_stored_signals(monkeypatch):
    """simulate_batch of a RandomBatch, whose signals the rollout builds
    chunk by chunk with the constant ones (brake, slope, path following,
    speed control) closed over, against simulate_batch of the same
    manoeuvres stored (RandomBatch.materialize): trajectory, statistics,
    statistics alone, per-manoeuvre parameters. In one chunk the signals
    are the stored ones, the results equal to float32 rounding (measured:
    bit for bit); in chunks of 50 steps each chunk's sinusoids start from
    its own first step, which moves the signals by float32 rounding (steer
    by up to 1e-7 rad) and the trajectories by up to 2e-5 of their scale."""
    import evjax.simulator as sim
    from evjax import maneuvers

    p = default_params()
    src = maneuvers.random_source(jax.random.PRNGKey(9), 3, duration=0.3)
    stored = src.materialize()
    traj = simulate_batch(p, src, summary=True)
    want_traj = simulate_batch(p, stored, summary=True)
    stats, want = traj.summary, want_traj.summary
    _assert_same_traj(traj, want_traj, 1e-6)
    alone = simulate_batch(p, src, summary=True, trajectory=False).summary
    for k in want:
        ref = np.asarray(want[k], float)
        np.testing.assert_allclose(np.asarray(stats[k], float), ref, rtol=1e-6, err_msg=k)
        np.testing.assert_allclose(np.asarray(alone[k], float), ref, rtol=1e-6, err_msg=k)
    with pytest.raises(TypeError, match="RandomBatch is a batch"):
        simulate(p, src)
    # Chunked, and one parameter set per manoeuvre.
    ps = _stack(_param_sets())
    monkeypatch.setattr(sim, "CHUNK_BYTES", 0)
    monkeypatch.setattr(sim, "CHUNK_STEPS", 50)
    sim._batch_jit.clear_cache()
    try:
        _assert_same_traj(simulate_batch(ps, src, SimConfig(output_stride=5), batched_params=True),
                          simulate_batch(ps, stored, SimConfig(output_stride=5), batched_params=True), 1e-4)
    finally:
        sim._batch_jit.clear_cache()


def test_entry_points_compose_with_user_jit(loop_results):
    """evjax's jitted entry points carry compiler options (evjax._jit), which
    JAX allows only on the outermost jit: at top level they compile with
    them, under a user's jax.jit as a plain nested jit, same values."""
    import evjax.simulator as sim
    from evjax import _jit

    mans, ps, shared, _ = loop_results
    assert _jit._top_level() and evjax.COMPILER_OPTIONS == {"xla_cpu_prefer_vector_width": 512}
    two = _stack(mans[:2])
    tuned = sim._batch_jit._tuned._cache_size()
    _assert_traj_close(simulate_batch(ps[0], two), shared[:2])
    assert sim._batch_jit._tuned._cache_size() == tuned + 1
    # Nested, the tuned jit would raise ValueError ("compiler_options can
    # only be passed to top-level jax.jit").
    _assert_traj_close(jax.jit(simulate_batch)(ps[0], two), shared[:2])
    eqns = jax.make_jaxpr(simulate_batch)(ps[0], two).eqns
    assert [e.params["compiler_options_kvs"] for e in eqns if "compiler_options_kvs" in e.params] == [()]


def test_path_following_decided_before_tracing_or_at_run_time(x64):
    """Whether any sample follows the path is read before tracing where the
    manoeuvre is concrete: the rollout then compiles without the pure-pursuit
    driver (no path followed) or calls it directly, instead of a run-time
    lax.cond, which is kept for a traced manoeuvre (a user's jit; one that
    the jit closes over is concrete, and read). Same
    trajectories either way, single and batched (float64: the variants
    compile differently, and float32 round-off grows to 3e-4 of the slip
    ratio in 0.5 s, which would hide nothing but blur the check)."""
    from evjax import maneuvers

    p = default_params()
    # The path moved 0.5 m to the left, so that the driver steers at once.
    dlc = maneuvers.double_lane_change(duration=0.5)
    follow = dataclasses.replace(dlc, path=np.asarray(dlc.path) + np.array([0.0, 0.5]))
    plain = dataclasses.replace(follow, path_follow=np.zeros_like(follow.path_follow))
    both = maneuvers.stack([plain, follow])
    assert _follows_path(follow) is True and _follows_path(plain) is False and _follows_path(both) is True
    singles = [simulate(p, plain), simulate(p, follow)]
    # Path following steers this manoeuvre: the two differ.
    assert np.max(np.abs(singles[1].steer - singles[0].steer)) > 1e-2
    stack = lambda trajs: jax.tree_util.tree_map(lambda *a: np.stack(a), *trajs)  # noqa: E731
    want = stack(singles)
    traced = stack([jax.jit(simulate)(p, m) for m in (plain, follow)])
    # Concrete manoeuvres closed over by a jit are read before tracing too.
    closed = stack([jax.jit(lambda q, m=m: simulate(q, m))(p) for m in (plain, follow)])
    closed_batch = jax.jit(lambda q: simulate_batch(q, both))(p)
    for got in (traced, closed, simulate_batch(p, both), jax.jit(simulate_batch)(p, both), closed_batch):
        for name in evjax.TRAJECTORY_FIELDS:
            w, g = getattr(want, name), np.asarray(getattr(got, name))
            assert g.dtype == np.float64
            scale = max(np.max(np.abs(w)), 1e-3)
            np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-9 * scale, err_msg=name)

    def conds(follows):
        fn = lambda q, m: _rollout(q, m, initial_state(q, m), SimConfig(), follows_path=follows)  # noqa: E731
        return str(jax.make_jaxpr(fn)(p, follow)).count("cond[")

    # The tire's friction cond is in every variant; the path's only in the traced one.
    assert conds(None) == conds(False) + 1 == conds(True) + 1


def test_brake_model_left_out_only_without_brake_torque():
    """Whether any brake torque acts is read before tracing: without it the
    rollout compiles without the brake model (no tanh(omega / 0.1) a
    stage), with the same trajectories bit for bit (a zero torque times
    the tanh is 0) and the same gradient with respect to the tires; with a
    brake torque anywhere, or a traced one, the model is kept, and it
    matters (a braking manoeuvre run without it comes out different)."""
    from evjax import maneuvers

    p = default_params()
    random = maneuvers.random_batch(jax.random.PRNGKey(3), 6, duration=0.4)
    braking = maneuvers.stack(_short_maneuvers()[:2])  # the second brakes at 800 N m
    assert _uses_brakes(random) is False and _uses_brakes(braking) is True
    assert _uses_brakes(maneuvers.random_source(jax.random.PRNGKey(3), 6, duration=0.4)) is False
    assert _uses_brakes(maneuvers.stack(_short_maneuvers()[::2])) is False
    seen = []
    jax.jit(lambda m: seen.append(_uses_brakes(m)) or 0.0)(random)
    assert seen == [True]  # traced: the brake model is kept
    config = SimConfig()

    def run(ms, brakes, q=p):
        return _batch_jit(q, ms, config, None, False, False, "", brakes)[1]

    with_model, without = run(random, True), run(random, False)
    for name in evjax.TRAJECTORY_FIELDS:
        got, want = np.asarray(getattr(without, name)), np.asarray(getattr(with_model, name))
        np.testing.assert_array_equal(got, want, err_msg=name)
    # What simulate_batch runs for them is the rollout without the model.
    plain = simulate_batch(p, random)
    np.testing.assert_array_equal(np.asarray(plain.wheel_speed), np.asarray(without.wheel_speed))

    def loss(scale, brakes):  # scale: factors on the stiffnesses cx, cy
        tire = p.tire._replace(cx=p.tire.cx * scale[0], cy=p.tire.cy * scale[1])
        tr = run(random, brakes, p._replace(tire=tire))
        return jnp.mean(tr.yaw_rate ** 2) + 0.01 * jnp.mean(tr.ay ** 2)

    one = jnp.ones(2)
    g_with, g_without = jax.grad(loss)(one, True), jax.grad(loss)(one, False)
    assert np.all(np.abs(np.asarray(g_with)) > 1e-5)
    # The two backward programs are compiled apart and round apart (float32).
    np.testing.assert_allclose(np.asarray(g_without), np.asarray(g_with), rtol=1e-4)
    # With brake torque the model is kept: simulate_batch equals the rollout
    # with it, and the rollout without it would differ.
    braked = simulate_batch(p, braking)
    np.testing.assert_array_equal(np.asarray(braked.wheel_speed), np.asarray(run(braking, True).wheel_speed))
    assert np.max(np.abs(np.asarray(run(braking, False).vx) - np.asarray(braked.vx))) > 0.1


def test_rollout_trig_of_signals_equals_step_own(x64):
    """The rollouts take cos and sin of the steer and sin of the slope from
    the signals, computed before the scan (StepInput.cos_steer, sin_steer,
    sin_slope); ``step`` without them computes its own. The rollout equals
    a Python loop of ``step`` without them, and each field is used where
    documented: the steer's only when path following is off before tracing
    (the driver changes the steer), the slope's always."""
    from evjax.simulator import Path, StepInput, _inputs, _with_trig, step

    p = default_params()
    t = np.arange(300) * 1e-3
    man = make_maneuver(300, 1e-3, steer=0.05 * np.sin(20.0 * t), torque=80.0, slope=0.08 * t, v0=15.0)
    cfg = SimConfig()
    path = Path.of(man, jnp.float64, active=False)
    xs = _inputs(man, jnp.float64)
    one = jax.jit(lambda s, u: step(p, cfg, man.dt, path, s, u))
    state, rows = initial_state(p, man), []
    for k in range(man.num_steps):
        state, out = one(state, jax.tree_util.tree_map(lambda a, k=k: a[k], xs))
        rows.append(out)
    want = jax.tree_util.tree_map(lambda *a: np.stack(a), *rows)
    got = simulate(p, man, cfg)
    assert np.max(np.abs(want.steer)) > 0.04 and np.ptp(np.asarray(got.ay)) > 1.0
    for name in evjax.TRAJECTORY_FIELDS:
        w = np.asarray(getattr(want, name))
        scale = max(np.max(np.abs(w)), 1.0)
        np.testing.assert_allclose(getattr(got, name), w, rtol=1e-12, atol=1e-12 * scale, err_msg=name)

    # Each field is read: fields for a steer 0.05 rad and a slope 0.03 rad
    # larger give the step of those signals (all but the recorded steer).
    u = jax.tree_util.tree_map(lambda a: a[150], xs)
    moved = u._replace(steer=u.steer + 0.05, slope=u.slope + 0.03)
    fields = _with_trig(moved, False)._replace(steer=u.steer, slope=u.slope)
    assert fields.cos_steer is not None and isinstance(fields, StepInput)
    for active in (False, True):
        at = path._replace(active=active)
        one = jax.jit(lambda s, u, at=at: step(p, cfg, man.dt, at, s, u))
        plain, shifted, given = one(state, u), one(state, moved), one(state, fields)
        # With the driver on, the steer's fields are ignored (the slope's are not).
        ref_steer = shifted if not active else one(state, u._replace(slope=moved.slope))
        assert abs(float(shifted[1].Fy[0] - plain[1].Fy[0])) > 100.0
        for name in evjax.TRAJECTORY_FIELDS:
            if name == "steer":
                continue
            np.testing.assert_allclose(getattr(given[1], name), getattr(ref_steer[1], name), rtol=1e-12,
                                       atol=1e-9, err_msg=f"{name}, path active {active}")
        leaves = jax.tree_util.tree_leaves
        for a, b in zip(leaves(given[0]), leaves(ref_steer[0]), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_closed_over_parameters_compile_as_arguments_do():
    """Parameters closed over by a jitted function reach XLA as constants,
    and XLA folds them: divisions by parameters become multiplications.
    The rollouts hide the parameters behind an optimization barrier
    (evjax._math.opaque), so the closed-over program computes what the one
    with the parameters as arguments does: the same values and gradients,
    bit for bit, and the same work (XLA's flop count). With JAX 0.10.2 the
    folding costs no speed (without the barrier the flop count here is
    32910 against 32535, and a closed-over 1000 x 4 s rollout runs as
    fast), but it changes the rounding: without the barrier ay differs by
    2e-8 and the gradient by 2e-9 of its size here (6.5e-4 m/s^2 in ay
    over 200 manoeuvres of 4 s), which the equality checks catch. Euler:
    the barrier does not depend on the integrator, and it compiles in half
    of RK4's time."""
    from evjax import maneuvers

    p = default_params()
    man = maneuvers.random_batch(jax.random.PRNGKey(0), 8, duration=0.05)

    def flops(compiled):
        cost = compiled.cost_analysis()
        return (cost[0] if isinstance(cost, list) else cost)["flops"]

    config = SimConfig(integrator="euler")
    as_args = jax.jit(lambda q, m: simulate_batch(q, m, config).ay).lower(p, man).compile()
    closed = jax.jit(lambda m: simulate_batch(p, m, config).ay).lower(man).compile()
    assert flops(closed) <= 1.02 * flops(as_args)
    np.testing.assert_array_equal(closed(man), as_args(p, man))

    def loss(q, cy):
        q = q._replace(tire=q.tire._replace(cy=cy))
        return jnp.mean(simulate_batch(q, man, config).ay ** 2)

    g_closed = jax.jit(jax.grad(lambda cy: loss(p, cy)))(p.tire.cy)
    g_args = jax.jit(jax.grad(loss, argnums=1))(p, p.tire.cy)
    assert np.all(np.abs(np.asarray(g_args)) > 0)
    np.testing.assert_array_equal(g_closed, g_args)


def test_vmap_simulate_equals_loop(loop_results):
    mans, ps, shared, _ = loop_results
    _assert_traj_close(jax.vmap(simulate, in_axes=(None, 0))(ps[0], _stack(mans)), shared)


def test_batched_params_equals_loop(loop_results):
    mans, ps, _, per_params = loop_results
    # The parameter sets differ enough to matter.
    assert np.max(np.abs(per_params[1].yaw_rate - simulate(ps[0], mans[1]).yaw_rate)) > 1e-3
    _assert_traj_close(simulate_batch(_stack(ps), _stack(mans), batched_params=True), per_params)


def test_new_values_do_not_retrace(loop_results):
    mans, ps, _, _ = loop_results
    simulate(ps[0], mans[0])
    before = _rollout_jit._cache_size()
    t = np.arange(SHORT_T) * SHORT_DT
    new_man = make_maneuver(SHORT_T, SHORT_DT, steer=0.02 * t, torque=[10.0, 20.0, 30.0, 40.0],
                            brake=5.0, mu=0.5, v_ref=3.0, speed_control=0.5, v0=11.0)
    p = ps[0]
    new_p = p._replace(vehicle=p.vehicle._replace(m=p.vehicle.m + 100.0, jz=p.vehicle.jz * 0.9),
                       tire=p.tire._replace(cy=p.tire.cy * 0.5), driver=p.driver._replace(kp=p.driver.kp * 2))
    a = simulate(new_p, new_man)
    b = simulate(p, mans[1])
    jax.block_until_ready((a, b))
    assert _rollout_jit._cache_size() == before
    assert not np.allclose(a.vx, b.vx)
    # The batched rollout too.
    simulate_batch(p, _stack(mans))
    before = _batch_jit._cache_size()
    jax.block_until_ready(simulate_batch(new_p, _stack([new_man, mans[0], mans[2]])))
    assert _batch_jit._cache_size() == before


def test_output_stride_keeps_every_nth_sample(loop_results):
    mans, ps, shared, _ = loop_results
    strided = simulate(ps[0], mans[1], SimConfig(output_stride=5))
    full = shared[1]
    for name in evjax.TRAJECTORY_FIELDS:
        got, want = np.asarray(getattr(strided, name)), np.asarray(getattr(full, name))[::5]
        assert got.shape == want.shape, name
        scale = max(np.max(np.abs(want)), 1e-3)
        # float32 round-off of two compilations (fused multiply-adds placed
        # differently): ax, a sum of kN forces, differs by 1e-5 of its scale;
        # neighbouring samples differ by far more than that.
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * scale, err_msg=name)


# --------------------------------------------------------------------------
# Bad inputs: ValueError naming the field, before anything is compiled


def _man():
    return make_maneuver(SHORT_T, SHORT_DT, steer=0.01, v0=10.0)


@pytest.mark.parametrize(
    "field, index", [("steer", (3,)), ("torque", (5, 2)), ("mu", (0, 0)), ("v_ref", (7,))]
)
def test_nan_signal_raises(field, index):
    man = _man()
    bad = dataclasses.replace(man, **{field: getattr(man, field).at[index].set(jnp.nan)})
    with pytest.raises(ValueError, match=f"maneuver.{field}"):
        simulate(default_params(), bad)


def test_nan_initial_speed_raises():
    bad = dataclasses.replace(_man(), v0=jnp.asarray(jnp.nan))
    with pytest.raises(ValueError, match="maneuver.v0"):
        simulate(default_params(), bad)


def test_wrong_shapes_raise():
    man = _man()
    with pytest.raises(ValueError, match="maneuver.torque"):
        simulate(default_params(), dataclasses.replace(man, torque=jnp.zeros((SHORT_T, 3))))
    with pytest.raises(ValueError, match="maneuver.mu"):
        simulate(default_params(), dataclasses.replace(man, mu=jnp.ones((SHORT_T - 1, 4))))
    with pytest.raises(ValueError, match="torque"):
        make_maneuver(SHORT_T, SHORT_DT, torque=jnp.zeros((SHORT_T, 3)))
    # A batch needs a batch axis.
    with pytest.raises(ValueError, match="maneuver.steer"):
        simulate_batch(default_params(), man)


def test_bad_config_raises():
    with pytest.raises(ValueError, match="config.integrator"):
        SimConfig(integrator="rk45")
    with pytest.raises(ValueError, match="config.drive"):
        SimConfig(drive="warp")
    with pytest.raises(ValueError, match="config.output_stride"):
        SimConfig(output_stride=0)
    with pytest.raises(ValueError, match="config.output_stride"):
        simulate(default_params(), _man(), SimConfig(output_stride=3))  # 3 does not divide 200
    with pytest.raises(ValueError, match="config.one_kernel"):
        SimConfig(one_kernel=1)  # True, False or None


def _marked_calls(hlo: str) -> int:
    """Call instructions of compiled HLO text that XLA's CPU backend emits as one kernel."""
    import re

    return len(re.findall(r"= [^\n]*\bcall\([^\n]*xla_cpu_small_call=\"true\"", hlo))


def test_one_kernel_call_same_values_under_transformations():
    """SimConfig.one_kernel (the rollout's scan as one marked call) against
    XLA's default loops: the call is there in the compiled program (under
    ``jax.grad`` both the forward and the backward call), and the
    trajectory, a JVP and a gradient agree to float32 rounding. The batch is
    closed over, so it reaches XLA as constants (which, propagated into the
    call, would abort the process: evjax._jit.one_kernel)."""
    from evjax import maneuvers, simulator

    p = default_params()
    ms = maneuvers.random_batch(jax.random.PRNGKey(2), 6, duration=0.2)
    # Euler: a quarter of RK4's step to compile; the mark does not depend on it.
    on, off = SimConfig(integrator="euler", one_kernel=True), SimConfig(integrator="euler", one_kernel=False)
    # The default decides by the work: 6 x 0.2 s stays with XLA's loops,
    # 1000 x 10 s (500 a device) and one vehicle's 60 s log get one kernel.
    assert SimConfig().one_kernel is None and not simulator._kernel(SimConfig(), ms.num_steps, 6)
    assert simulator._kernel(SimConfig(), 10000, 500) and simulator._kernel(SimConfig(), 60000, 1)
    assert not simulator._kernel(SimConfig(), 10000, 1)  # a 10 s log: the compile would not pay
    assert simulator._tiling(1000, kernel=True) == (4, 256) and simulator._tiling(1000) == (1, 1000)

    def loss(theta, config):
        q = p._replace(tire=p.tire._replace(cy=theta))
        tr = simulator._batch(q, ms, config, None, follows_path=False)[1]
        return jnp.mean(tr.yaw_rate**2) + 0.01 * jnp.mean(tr.ay**2)

    theta = p.tire.cy
    out = {}
    for name, config in (("on", on), ("off", off)):
        fwd = jax.jit(lambda config=config: simulator._batch(p, ms, config, None, follows_path=False)[1])
        grad = jax.jit(jax.grad(lambda t, config=config: loss(t, config)))
        jvp = jax.jit(lambda t, config=config: jax.jvp(lambda u: loss(u, config), (t,), (jnp.ones(2),)))
        fwd, grad = fwd.lower().compile(), grad.lower(theta).compile()  # compiled once: no second compile
        hlo = fwd.as_text(), grad.as_text()
        assert [_marked_calls(h) for h in hlo] == ([1, 2] if name == "on" else [0, 0]), name
        out[name] = (fwd(), grad(theta), jvp(theta))
    (tr_on, g_on, j_on), (tr_off, g_off, j_off) = out["on"], out["off"]
    for field in ("vx", "vy", "yaw_rate", "ay", "wheel_speed"):
        a, b = np.asarray(getattr(tr_on, field)), np.asarray(getattr(tr_off, field))
        assert np.max(np.abs(a - b)) <= 1e-5 * max(1.0, float(np.max(np.abs(b)))), field
    np.testing.assert_allclose(g_on, g_off, rtol=1e-4)
    np.testing.assert_allclose(j_on, j_off, rtol=1e-4)
    assert np.all(np.abs(np.asarray(g_off)) > 0)
    # One vehicle, the 'dtc' drive (a nested scan in the step), under vmap.
    m = make_maneuver(20, SHORT_DT, steer=0.01, v0=10.0)
    cfg = SimConfig(drive="dtc", integrator="euler", one_kernel=True)
    speeds = jnp.array([10.0, 12.0])
    run = lambda c: jax.vmap(lambda v: simulate(p, dataclasses.replace(m, v0=v), c).wheel_speed)(speeds)  # noqa: E731
    marked = jax.jit(lambda: run(cfg)).lower().compile()
    assert _marked_calls(marked.as_text()) == 1  # the mark survives vmap
    ref = run(dataclasses.replace(cfg, one_kernel=False))
    np.testing.assert_allclose(marked(), ref, rtol=1e-5, atol=1e-4)


def test_bad_params_raise():
    p = default_params()
    with pytest.raises(ValueError, match="vehicle.m"):
        simulate(p._replace(vehicle=p.vehicle._replace(m=jnp.asarray(-1.0))), _man())


# --------------------------------------------------------------------------
# Motor-rate window


def test_motor_window_matches_the_vehicle_rate_outputs():
    p = default_params()
    man = maneuvers.build("full_acceleration", duration=0.1)
    _, traj = rollout(p, man, DTC, motor_outputs=True)
    w_traj = motor_window(p, man, DTC, t0=0.05, t1=0.06)
    motor, w_motor, samples = traj.motor, w_traj.motor, w_traj.motor_samples
    n = 40
    assert samples.torque.shape == (10 * n, 4)
    np.testing.assert_allclose(samples.time[::n, 0], np.asarray(traj.time[50:60]), atol=1e-6)
    for f in MotorTrajectory._fields:
        np.testing.assert_allclose(
            getattr(w_motor, f), getattr(motor, f)[50:60], rtol=1e-5, atol=1e-4, err_msg=f
        )
    np.testing.assert_allclose(w_traj.vx, traj.vx[50:60], rtol=1e-6)
    # Samples aggregate to the step rows: switchings, first vector, i_d at t_k, trapezoidal mean torque.
    per_step = lambda a: np.asarray(a).reshape(10, n, 4)  # noqa: E731
    np.testing.assert_array_equal(per_step(samples.commutations).sum(axis=1), w_motor.switchings)
    np.testing.assert_array_equal(per_step(samples.vector)[:, 0], w_motor.vector)
    np.testing.assert_allclose(per_step(samples.i_d)[:, 0], w_motor.i_d, rtol=1e-6, atol=1e-4)
    # Step mean = (1/n) sum_j (T_j + T_{j+1}) / 2, T_n the next step's first sample.
    tq = per_step(samples.torque)
    trap = (tq[:-1].sum(axis=1) - 0.5 * tq[:-1, 0] + 0.5 * tq[1:, 0]) / n
    np.testing.assert_allclose(trap, w_motor.torque[:-1], rtol=1e-5, atol=1e-3)


def test_motor_window_rejects_bad_windows():
    p = default_params()
    man = make_maneuver(10, 1e-3)
    with pytest.raises(ValueError, match="t0, t1"):
        motor_window(p, man, DTC, t0=0.005, t1=0.02)
    with pytest.raises(ValueError, match="config.drive"):
        motor_window(p, man, LAG, t0=0.0, t1=0.005)
