"""Tests of :mod:`evjax.maneuvers.random`: random manoeuvres, their random numbers and their signals.

References: the ranges and smoothness the module's docstring promises, the
physics of the simulated batch (the speed controller tracks the reference),
one ``jax.random.uniform`` per part for the drawn numbers, and the signals'
formulas evaluated directly in float64 NumPy. The batch of 64 manoeuvres is
drawn once (tests/maneuvers/conftest.py) and shared.
"""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax.maneuvers import random as mv
from evjax.maneuvers.library import linear_steer
from tests.maneuvers._cases import N_RANDOM

G = 9.81


# ----------------------------------------------------------------------------
# Random manoeuvres
# ----------------------------------------------------------------------------


def test_random_batch_shapes_and_validity(batch):
    evjax.validate_maneuver(batch, batched=True)
    n = N_RANDOM
    assert batch.dt == 1e-3
    assert batch.steer.shape == (n, 2000) and batch.torque.shape == (n, 2000, 4)
    assert batch.mu.shape == (n, 2000, 4) and batch.path.shape[0] == n and batch.v0.shape == (n,)


def test_random_batch_is_deterministic_and_varied(batch):
    again = mv.random_batch(jax.random.PRNGKey(0), N_RANDOM, duration=2.0)
    for a, b in zip(jax.tree_util.tree_leaves(batch), jax.tree_util.tree_leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = mv.random_batch(jax.random.PRNGKey(1), N_RANDOM, duration=2.0)
    assert not np.allclose(np.asarray(other.steer), np.asarray(batch.steer))
    for name in ("steer", "v_ref", "torque", "mu"):
        x = np.asarray(getattr(batch, name)).reshape(N_RANDOM, -1)
        dist = np.abs(x[:, None] - x[None]).max(axis=-1)
        assert np.all(dist[~np.eye(N_RANDOM, dtype=bool)] > 1e-3), name  # every pair differs
    assert np.std(np.asarray(batch.v0)) > 3.0


def test_random_batch_equals_jitted_single_builds(batch):
    keys = [jax.random.fold_in(jax.random.PRNGKey(0), i) for i in range(N_RANDOM)]
    jitted = jax.jit(mv.random_maneuver, static_argnames=("duration", "dt", "dtype"))
    for i in (0, 37):
        single = jitted(keys[i], duration=2.0)
        assert single.dt == batch.dt
        for a, b in zip(jax.tree_util.tree_leaves(single), jax.tree_util.tree_leaves(batch), strict=True):
            b = np.asarray(b)[i]
            np.testing.assert_allclose(np.asarray(a), b, rtol=1e-5, atol=1e-6 * max(1.0, np.abs(b).max()))


@pytest.mark.parametrize("dtype_name, mu_range", [("float32", None), ("float64", (0.35, 0.8))])
def test_random_draws_equal_jax_random_uniform(request, dtype_name, mu_range):
    """The random manoeuvres' numbers, drawn in three hashes per manoeuvre
    (evjax.maneuvers.random._draw_uniforms_threefry), against one ``jax.random.uniform``
    per part from the part's key (random._draw_uniforms_reference, the
    reference), over 200 keys, jitted and vmapped as the
    builders run them; mu_range traced or not. Parts in [0, 1) are equal
    bit for bit; the scaled ones to 1 ulp, as XLA may contract the scaling
    into a fused multiply-add in one program and not in the other."""
    dtype = _dtype(request, dtype_name)
    lo, hi = mv._check_mu_range(mu_range)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(3), i))(jnp.arange(200))

    results = {}
    for path in ("fast", "reference"):
        fn = jax.jit(jax.vmap(lambda k, b, path=path: _draw_with(path, k, b, dtype), in_axes=(0, None)))
        results[path] = fn(keys, None if mu_range is None else jnp.asarray(mu_range, dtype))
    fast, ref = results["fast"], results["reference"]
    assert fast.keys() == ref.keys() == {p[0] for p in mv._uniform_parts(6, lo, hi)}
    for name, _, shape, low, high in mv._uniform_parts(6, lo, hi):
        a, b = np.asarray(fast[name]), np.asarray(ref[name])
        assert a.dtype == b.dtype == dtype and a.shape == b.shape == (200, *shape), name
        if (low, high) == (0.0, 1.0):
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            np.testing.assert_array_max_ulp(a, b, maxulp=1)
        assert np.all((a >= np.asarray(low, dtype)) & (a <= np.asarray(high, dtype))), name


def _draw_with(path, key, bounds, dtype):
    parts = mv._uniform_parts(6, *mv._check_mu_range(bounds))
    if path == "fast":
        return mv._draw_uniforms_threefry(key, parts, dtype)
    return mv._draw_uniforms_reference(key, parts, dtype)


def test_random_signals_within_their_ranges(batch, params):
    duration = 2.0
    b = jax.tree_util.tree_map(np.asarray, batch)
    t = np.arange(b.steer.shape[-1]) * b.dt
    assert np.all((b.v0 >= 5.0) & (b.v0 <= 30.0))
    np.testing.assert_allclose(b.v_ref[:, 0], b.v0, rtol=1e-6)
    assert np.all((b.v_ref >= 3.0 - 1e-5) & (b.v_ref <= 35.0 + 1e-5))
    # Knots 6 m/s apart at most, every 2 s, raised-cosine joins: |dv/dt| <= pi/2 * 6/2.
    assert np.max(np.abs(np.diff(b.v_ref, axis=-1))) / b.dt <= np.pi / 2 * 3.0 * 1.01
    assert np.all(np.abs(b.torque) <= 200.0 + 1e-3) and np.max(np.abs(b.torque)) > 100.0
    assert np.all(np.abs(b.steer) <= 0.5 + 1e-6) and np.max(np.abs(b.steer)) > 0.1
    assert np.all(b.steer[:, 0] == 0.0) and np.all(b.torque[:, 0] == 0.0)  # start straight, unforced
    # Smooth: |d steer/dt| <= 0.5 (pi / 0.5 + 2 pi) + 4.7 / 3 rad/s (fade, sines, speed).
    assert np.max(np.abs(np.diff(b.steer, axis=-1))) / b.dt <= 0.5 * (np.pi / 0.5 + 2 * np.pi) + 4.72 / 3.0
    assert np.all(b.speed_control == 1.0) and np.all(b.path_follow == 0.0) and np.all(b.brake == 0.0)
    # Friction: per wheel one dry value then one lower wet value, the step in [0.2, 0.8] T.
    assert np.all((b.mu >= 0.2 - 1e-6) & (b.mu <= 1.1 + 1e-6))
    change = np.any(b.mu[:, 1:] != b.mu[:, :-1], axis=-1)  # (n, T-1)
    assert np.all(change.sum(axis=-1) <= 1)
    step = t[1:][np.argmax(change, axis=-1)]
    assert np.all((step >= 0.2 * duration - b.dt) & (step <= 0.8 * duration + b.dt))
    assert np.all(b.mu[:, -1] <= b.mu[:, 0] + 1e-7)
    assert np.std(b.mu[:, 0, 0]) > 0.15  # varied friction across manoeuvres
    assert np.any(np.ptp(b.mu[:, 0], axis=-1) > 0.1)  # some split friction
    # Some manoeuvres ask for more lateral acceleration than the road gives, some far less.
    p, cy = params.vehicle, float(params.tire.cy[0])
    wheelbase = float(p.lf + p.lr)
    k = float(p.m * (p.lr - p.lf)) / (2 * cy * wheelbase**2)
    ay_demand = np.abs(b.steer) * b.v_ref**2 / (wheelbase * (1 + k * b.v_ref**2))
    ratio = np.max(ay_demand / (np.min(b.mu, axis=-1) * G), axis=-1)
    assert np.sum(ratio > 1.0) >= 5 and np.sum(ratio < 0.5) >= 5


def test_random_batch_simulates_finite(batch, params):
    small = jax.tree_util.tree_map(lambda a: a[:8], batch)
    tr = evjax.simulate_batch(params, small)
    assert tr.vx.shape == (8, 2000) and tr.Fx.shape == (8, 2000, 4)
    for field, value in tr._asdict().items():
        if value is None:  # an optional output not asked for (motor, summary)
            continue
        assert np.all(np.isfinite(np.asarray(value))), field
    # The PI controller tracks the random reference roughly (within the road's limits).
    assert np.mean(np.abs(np.asarray(tr.vx) - np.asarray(small.v_ref))) < 2.0


def test_random_batch_members_do_not_depend_on_batch_size(batch):
    small = mv.random_batch(jax.random.PRNGKey(0), 3, duration=2.0)
    for a, b in zip(jax.tree_util.tree_leaves(small), jax.tree_util.tree_leaves(batch), strict=True):
        # Equal up to float32 rounding (the two batch sizes compile differently).
        np.testing.assert_allclose(np.asarray(a), np.asarray(b)[:3], rtol=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------
# The random signals' building blocks, against NumPy in float64
# ----------------------------------------------------------------------------


def _dtype(request, name):
    """``name``'s dtype, float64 enabled for the test where it is asked for
    (the ``x64`` fixture only enables it; it does not say which one)."""
    if name == "float64":
        request.getfixturevalue("x64")
    return jnp.dtype(name)


@pytest.mark.parametrize("dtype_name", ["float32", "float64"])
@pytest.mark.parametrize("n", [1, 127, 1000, 2500])
def test_sine_tables_equal_direct_sines(request, dtype_name, n):
    dtype = _dtype(request, dtype_name)
    x64 = dtype == jnp.float64
    rng = np.random.default_rng(n)
    freq, phase = rng.uniform(0.05, 1.0, (2, 4)), rng.uniform(0.0, 2 * np.pi, (2, 4))
    dt = 1e-3
    tables = mv._sine_tables(jnp.asarray(freq, dtype), jnp.asarray(phase, dtype), n, dt, dtype)
    got = np.asarray(mv._sines(tables, n))
    want = np.sin(2 * np.pi * freq * (np.arange(n) * dt)[:, None, None] + phase)
    assert got.shape == (n, 2, 4) and got.dtype == dtype
    # float32: the phases are rounded to float32 first (an ulp of 2 pi is 5e-7).
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 if x64 else 2e-6)


def test_knot_blend_like_the_formula():
    n_knots, n, dt = 6, 10000, 1e-3
    i, b = mv._knot_blend(n_knots, n, dt)
    # MODEL: knots every 2 s joined by raised cosines, i = floor(t / 2 s).
    t = np.arange(n) * dt
    np.testing.assert_array_equal(i, np.minimum(np.floor(t / 2.0).astype(int), n_knots - 2))
    np.testing.assert_allclose(b, 0.5 * (1.0 - np.cos(np.pi * (t / 2.0 - i))), atol=1e-12)
    assert b[0] == 0.0 and np.all(b[::2000] < 1e-9)  # on the knots
    # A ten-minute manoeuvre: two (n,) arrays, not a (knots, n) matrix.
    i, b = mv._knot_blend(301, 600000, 1e-3)
    assert i.shape == b.shape == (600000,) and i.max() == 299


# ----------------------------------------------------------------------------
# Random batches as their random numbers (RandomBatch), against float64 NumPy
# ----------------------------------------------------------------------------


def _numpy_random_signals(numbers, steps, dt):
    """random_maneuver's signals by its docstring's formulas, in float64
    NumPy, from the drawn numbers (batch-major): the sinusoids evaluated
    directly, no angle addition, no host tables."""
    d = {k: np.asarray(v, np.float64) for k, v in numbers.items()}
    t = np.arange(steps) * dt  # (T,)
    n_knots = d["knots"].shape[1]
    i = np.minimum(np.floor(t / 2.0).astype(int), n_knots - 2)
    blend = 0.5 * (1.0 - np.cos(np.pi * (t / 2.0 - i)))
    v_ref = d["knots"][:, i] + blend * (d["knots"][:, i + 1] - d["knots"][:, i])  # (B, T)
    fade = 0.5 * (1.0 - np.cos(np.pi * np.clip(t / 0.5, 0.0, 1.0)))
    phase = 2 * np.pi * d["steer_freq"][:, :, None] * t + d["steer_phase"][:, :, None]  # (B, 3, T)
    w = d["steer_weight"][:, :, None]
    shape = fade * np.sum(w * np.sin(phase), axis=1) / np.sum(w, axis=1)
    steer = shape * np.minimum(linear_steer(d["ay_peak"][:, None], v_ref), 0.5)
    tq = np.sin(2 * np.pi * d["tq_freq"][..., None] * t + d["tq_phase"][..., None])  # (B, 2, 4, T)
    tw = d["tq_w"][:, :, None]
    torque = d["tq_amp"][:, :, None] * fade * (tw * tq[:, 0] + (1 - tw) * tq[:, 1])  # (B, 4, T)
    mu = np.where(t < d["t_step"][:, None, None], d["mu_dry"][:, :, None], d["mu_wet"][:, :, None])
    return dict(steer=steer, torque=np.swapaxes(torque, 1, 2), mu=np.swapaxes(mu, 1, 2), v_ref=v_ref, t=t)


@pytest.mark.parametrize("dtype_name, duration", [("float32", 10.0), ("float64", 2.0)])
def test_random_source_signals_equal_the_formulas_and_random_batch(request, dtype_name, duration):
    """A RandomBatch's signals, built in one chunk (materialize) and chunk by
    chunk as the rollout builds them, against the formulas in float64 and
    against random_batch (the same random numbers, other sine tables)."""
    dtype = _dtype(request, dtype_name)
    x64 = dtype == jnp.float64
    key, n, dt = jax.random.PRNGKey(11), 5, 1e-3
    src = mv.random_source(key, n, duration=duration, dtype=dtype, offset=3)
    steps = src.num_steps
    assert steps == round(duration / dt) and src.v0.shape == (n,) and src.v0.dtype == dtype
    ref = _numpy_random_signals(src.numbers, steps, dt)
    # float32: phases up to 2 pi f t = 63 rad are rounded to an ulp of 4e-6.
    tol = dict(steer=1e-12, torque=1e-9, v_ref=1e-12) if x64 else dict(steer=1e-5, torque=2e-3, v_ref=2e-5)
    away = np.abs(ref["t"][None, :] - np.asarray(src.numbers["t_step"], np.float64)[:, None]) > 2 * dt

    def check(got, k0=0):
        for f, atol in tol.items():
            want = ref[f][:, k0:k0 + got[f].shape[1]]
            np.testing.assert_allclose(np.asarray(got[f], np.float64), want, rtol=0, atol=atol, err_msg=f)
        span = slice(k0, k0 + got["mu"].shape[1])
        keep = away[:, span]  # the step's own sample may round either way
        np.testing.assert_array_equal(np.asarray(got["mu"])[keep], ref["mu"][:, span][keep])

    m = src.materialize()
    evjax.validate_maneuver(m, batched=True)
    assert m.steer.shape == (n, steps) and m.torque.shape == (n, steps, 4) and m.steer.dtype == dtype
    check(dict(steer=m.steer, torque=m.torque, mu=m.mu, v_ref=m.v_ref))
    assert np.all(np.asarray(m.brake) == 0) and np.all(np.asarray(m.speed_control) == 1)
    np.testing.assert_array_equal(np.asarray(m.v0), np.asarray(src.v0))
    # Chunks of 250 steps, batch-last, starting anywhere.
    numbers = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), src.numbers)
    tables = src.sine_tables(numbers, 250, dtype)
    chunk = jax.jit(lambda k0: src.chunk_signals(numbers, k0, 250, tables, dtype))
    for k0 in (0, 250, steps - 250):
        sig = chunk(k0)
        assert sig["steer"].shape == (250, n) and sig["torque"].shape == (250, 4, n)
        np.testing.assert_allclose(np.asarray(sig["time"]), ref["t"][k0:k0 + 250], rtol=1e-6)
        check({f: np.moveaxis(np.asarray(sig[f]), -1, 0) for f in ("steer", "torque", "mu", "v_ref")}, k0)
    # The same manoeuvres as random_batch: same key, same offset.
    batch = mv.random_batch(key, n, duration=duration, dtype=dtype, offset=3)
    for f, atol in tol.items():
        np.testing.assert_allclose(np.asarray(getattr(m, f)), np.asarray(getattr(batch, f)), rtol=0,
                                   atol=atol, err_msg=f)
    np.testing.assert_array_equal(np.asarray(m.v0), np.asarray(batch.v0))


def test_random_source_rejects_bad_settings():
    key = jax.random.PRNGKey(0)
    for kwargs, field in [(dict(n=0), "n"), (dict(n=2.5), "n"), (dict(offset=-1), "offset"),
                          (dict(duration=-1.0), "duration"), (dict(dt=0.0), "dt"),
                          (dict(mu_range=(0.5, 0.2)), "mu_range"), (dict(mu_range=(np.nan, 1)), "mu_range")]:
        args = dict(n=2, duration=0.1) | kwargs
        with pytest.raises(ValueError, match=field):
            mv.random_source(key, args.pop("n"), **args)
