"""Random manoeuvres for training and fitting, one at a time or generated batches.

:func:`random_maneuver` is pure ``jax.numpy`` with static shapes, so that it
can be jitted and vmapped over PRNG keys; :func:`random_batch` and
:func:`random_source` draw whole batches (a :class:`RandomBatch` holds only
the members' random numbers, from which the rollout builds the signals
chunk by chunk). Conventions and the open-loop steer amplitudes as in
:mod:`evjax.maneuvers.library` (MODEL.md sections 1, 2 and 7).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from evjax import _prng
from evjax._jit import jit
from evjax._math import materialize, sincos
from evjax.maneuvers.library import G, linear_steer, num_steps
from evjax.maneuvers.signals import Maneuver, make_maneuver

# Ranges of the random manoeuvres (see random_maneuver's docstring).
_V_RANGE = (3.0, 35.0)  # reference speed [m/s]
_V0_RANGE = (5.0, 30.0)  # initial speed [m/s]
_MU_RANGE = (0.2, 1.1)  # friction [-]
_FREQ_RANGE = (0.05, 1.0)  # steer and torque frequencies [Hz]
# Largest lateral acceleration asked for, as a fraction of the dry friction
# limit mu g of the manoeuvre's lowest-friction wheel [-]: from gentle to the
# limit, without asking for more than the road gives before the wet step.
_AY_FRACTION = (0.1, 1.0)
_TORQUE_OFFSET = 200.0  # largest per-wheel torque offset [N m]
_STEER_MAX = 0.5  # largest open-loop steer amplitude [rad] (below the 0.6 rad lock)
_KNOT_SPACING = 2.0  # spacing of the v_ref knots [s]
_KNOT_STEP = 6.0  # largest v_ref change between knots [m/s]
_RAMP_IN = 0.5  # inputs fade in over this time [s]
_N_SINES = 3  # sinusoids in the steer


def default_dtype(dtype):
    return jnp.asarray(0.0).dtype if dtype is None else jnp.dtype(dtype)


def _check_mu_range(mu_range):
    """``mu_range`` as a (lo, hi) pair of floats, 0 < lo <= hi; None gives the default.

    Traced bounds (inside :func:`random_batch`'s jit) pass unchecked.
    """
    if mu_range is None:
        return _MU_RANGE
    if isinstance(mu_range, jax.core.Tracer) or any(isinstance(x, jax.core.Tracer) for x in mu_range):
        return mu_range[0], mu_range[1]
    try:
        lo, hi = (float(x) for x in mu_range)
    except (TypeError, ValueError):
        raise ValueError(f"mu_range: expected a pair (lo, hi) of numbers, got {mu_range!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
        raise ValueError(f"mu_range: need finite 0 < lo <= hi, got {mu_range!r}")
    return (lo, hi)


def random_maneuver(key, *, duration=10.0, dt=1e-3, dtype=None, mu_range=None) -> Maneuver:
    """A random smooth manoeuvre from a PRNG key (jittable, vmappable).

    Pure ``jax.numpy`` with shapes fixed by the static ``duration`` and
    ``dt``, so ``jax.vmap(lambda k: random_maneuver(k, duration=d))`` over
    keys gives a batch. With t the time grid and w(t) a raised-cosine fade
    in over the first 0.5 s (the car starts straight and unforced):

    - v0 ~ U[5, 30] m/s.
    - v_ref: knots every 2 s, the first at v0, each next one a step
      U[-6, 6] m/s from the previous, clipped to [3, 35] m/s, joined by
      raised cosines (peak slope 4.7 m/s^2: within the PI controller's
      limits); speed_control = 1.
    - steer: w(t) s(t) min(delta_ay(t), 0.5 rad), s = sum_j w_j sin(2 pi
      f_j t + phi_j) / sum_j w_j over 3 sinusoids with frequencies
      U[0.05, 1] Hz, phases U[0, 2 pi), weights U[0.2, 1] (so |s| <= 1);
      delta_ay(t) = ``linear_steer(ay_peak, v_ref(t))`` with ay_peak ~
      U[0.1, 1] min_i(mu_dry_i) g the largest lateral acceleration asked
      for: up to the dry friction limit, so that many manoeuvres reach it
      (more so after the wet step) without most of them spinning out. |steer| <= 0.5 rad and
      |d steer / dt| <= 0.5 (pi / 0.5 + 2 pi) + 1.6 = 6.3 rad/s (the last
      term from the speed changes).
    - torque: per-wheel offsets (torque vectoring) added to the speed
      controller's torque, w(t) A_i s_i(t), A_i ~ U[0, 200] N m, s_i a
      weighted sum of 2 sinusoids (U[0.05, 1] Hz) with |s_i| <= 1.
    - mu: a base friction U[lo, hi] plus per-wheel U[-0.15, 0.15],
      clipped to [lo, hi]; at a random time U[0.2, 0.8] duration it
      steps down (dry to wet) to lo + (mu - lo) U[0, 1] per wheel. So
      every wheel's friction stays in ``mu_range`` = [lo, hi] (default
      [0.2, 1.1]).
    - no brakes, no slope, no path following.

    Args:
      key: a JAX PRNG key.
      duration: length [s] (static); default 10.
      dt: time step [s] (static); default 1e-3.
      dtype: floating dtype of the signals (static); default JAX's default
        float.
      mu_range: (lo, hi) bounds of the friction, 0 < lo <= hi (floats, or
        traced values); default (0.2, 1.1). The random bits are
        ``jax.random.uniform``'s (:func:`_draw_uniforms` hashes them with
        Threefry-2x32 written out, three hashes per manoeuvre; tested equal),
        and the sinusoids are evaluated by angle addition
        (:func:`_sine_tables`).

    Returns:
      A :class:`~evjax.maneuvers.signals.Maneuver`.
    """
    dtype = default_dtype(dtype)
    n = num_steps(duration, dt)
    return _random_signals(_random_draws(key, duration, n, dt, dtype, mu_range), n, dt, dtype)


# Block length of the sinusoids' angle addition [steps] (:func:`_random_draws`).
_SINE_BLOCK = 128


def _sine_tables(freq, phase, n: int, dt: float, dtype):
    """Tables for sin(2 pi f k dt + phase), k = 0 .. n - 1, by angle addition.

    With k = a B + j (B = :data:`_SINE_BLOCK`), theta_a = 2 pi f a B dt +
    phase and theta_j = 2 pi f j dt:

        sin(theta_a + theta_j) = sin(theta_a) cos(theta_j) + cos(theta_a) sin(theta_j)

    Returns ``(sin theta_a, cos theta_a, sin theta_j, cos theta_j)``, shaped
    (n / B rounded up, *F) and (B, *F); :func:`_sines` combines them.
    """
    blocks = -(-n // _SINE_BLOCK)
    w = (2.0 * np.pi * dt) * freq
    a = jnp.arange(blocks, dtype=dtype).reshape((blocks,) + (1,) * w.ndim) * _SINE_BLOCK
    j = jnp.arange(_SINE_BLOCK, dtype=dtype).reshape((_SINE_BLOCK,) + (1,) * w.ndim)
    theta_a, theta_j = w * a + phase, w * j
    return jnp.sin(theta_a), jnp.cos(theta_a), jnp.sin(theta_j), jnp.cos(theta_j)


def _sines(tables, n: int):
    """The (n, *F) sinusoids of :func:`_sine_tables`' tables."""
    sa, ca, sj, cj = tables
    out = sa[:, None] * cj[None] + ca[:, None] * sj[None]
    return out.reshape((-1,) + sa.shape[1:])[:n]


def _random_draws(key, duration: float, n: int, dt: float, dtype, mu_range) -> dict:
    """The random numbers of :func:`random_maneuver`, and its sine tables.

    Kept apart from :func:`_random_signals` so that :func:`random_batch`
    can compile the two separately: compiled together, XLA fused the draws
    (threefry) and the sines into the loop over every step and wheel and
    evaluated them there again for each element. With the stages apart,
    the sinusoids by angle addition and v_ref's knot indices and blends
    from the host, a batch of 1270 ten-second manoeuvres (sharded over 2
    CPU devices, float32) took 0.56 to 0.62 s to draw instead of 1.29 s
    (bests of 3 to 6), against about 2 s to simulate it; writing the 864 MB
    of signals is most of what is left.
    """
    d = _random_numbers(key, duration, dtype, mu_range)
    d["steer_tables"] = _sine_tables(d.pop("steer_freq"), d.pop("steer_phase"), n, dt, dtype)
    d["tq_tables"] = _sine_tables(d.pop("tq_freq"), d.pop("tq_phase"), n, dt, dtype)
    return d


def _random_numbers(key, duration: float, dtype, mu_range) -> dict:
    """Every random number of :func:`random_maneuver` (its sinusoids'
    frequencies [Hz] and phases [rad] among them): about 60 per manoeuvre,
    from which :func:`_random_draws` and :class:`RandomBatch` build the
    signals. All are uniform draws, the parts of :func:`_uniform_parts`."""
    mu_lo, mu_hi = _check_mu_range(mu_range)
    n_knots = int(math.ceil(duration / _KNOT_SPACING)) + 1
    z = _draw_uniforms(key, _uniform_parts(n_knots, mu_lo, mu_hi), dtype)
    d = {}
    d["v0"] = v0 = z["v0"]
    # Speed reference: clipped random walk on knots.
    walk = jnp.concatenate([jnp.zeros((1,), dtype), jnp.cumsum(z["knot_steps"])])
    d["knots"] = jnp.clip(v0 + walk, *_V_RANGE)
    # Steer: sum of sinusoids, weights normalised when the signals are built.
    for name in ("steer_freq", "steer_phase", "steer_weight"):
        d[name] = z[name]
    # Per-wheel torque offsets: 2 sinusoids each.
    for name in ("tq_amp", "tq_freq", "tq_phase", "tq_w"):
        d[name] = z[name]
    # Friction: per-wheel dry values, stepping down at a random time.
    d["mu_dry"] = mu_dry = jnp.clip(z["mu_base"] + z["mu_wheel"], mu_lo, mu_hi)
    d["t_step"] = z["t_step"] * duration
    d["mu_wet"] = mu_lo + (mu_dry - mu_lo) * z["mu_drop"]
    d["ay_peak"] = z["ay_fraction"] * jnp.min(mu_dry) * G
    return d


def _uniform_parts(n_knots: int, mu_lo, mu_hi) -> tuple:
    """The uniform draws of :func:`_random_numbers`: (name, key path, shape,
    low, high). The key path says which key draws the part: (j,) is
    ``jax.random.split(key, 12)[j]``, (j, i) is
    ``jax.random.split(split(key, 12)[j])[i]``."""
    two_pi = 2.0 * np.pi
    return (
        ("v0", (0,), (), *_V0_RANGE),
        ("knot_steps", (1,), (n_knots - 1,), -_KNOT_STEP, _KNOT_STEP),
        ("steer_freq", (2,), (_N_SINES,), *_FREQ_RANGE),
        ("steer_phase", (3,), (_N_SINES,), 0.0, two_pi),
        ("steer_weight", (4,), (_N_SINES,), 0.2, 1.0),
        ("ay_fraction", (5,), (), *_AY_FRACTION),
        ("tq_amp", (6,), (4,), 0.0, _TORQUE_OFFSET),
        ("tq_freq", (7,), (2, 4), *_FREQ_RANGE),
        ("tq_phase", (8,), (2, 4), 0.0, two_pi),
        ("tq_w", (9,), (4,), 0.0, 1.0),
        ("mu_base", (10, 0), (), mu_lo, mu_hi),
        ("mu_wheel", (10, 1), (4,), -0.15, 0.15),
        ("t_step", (11, 0), (), 0.2, 0.8),
        ("mu_drop", (11, 1), (4,), 0.0, 1.0),
    )


def _draw_uniforms(key, parts, dtype) -> dict:
    """``{name: jax.random.uniform(k, shape, dtype, low, high)}`` over
    ``parts`` (see :func:`_uniform_parts`), k the part's key path from ``key``.

    For threefry keys (JAX's default) in its partitionable layout (JAX's
    default since 0.5), :func:`_threefry_uniforms` draws them in three
    hashes, one per level of keys; other keys go through ``jax.random``,
    one call per part (:func:`_draw_uniforms_reference`, how earlier
    versions drew). The random bits are the same; the floats too, but where
    XLA contracts the scaling (u (high - low) + low) into a fused
    multiply-add in one program and not in the other: then by 1 ulp. XLA's
    CPU backend compiles each call of the hash as a loop of its own, and
    drawn part by part (17 hashes) the numbers of 8 manoeuvres took 2.35 s
    to compile; in three hashes, 0.79 s.
    """
    raw = _prng.threefry_data(key)
    if raw is not None and _prng.float_supported(dtype):
        return _draw_uniforms_threefry(raw, parts, dtype)
    return _draw_uniforms_reference(key, parts, dtype)


def _draw_uniforms_reference(key, parts, dtype) -> dict:
    """:func:`_draw_uniforms` by ``jax.random``, one call per part and key."""
    level1 = jax.random.split(key, 12)
    level2 = {}
    out = {}
    for name, path, shape, lo, hi in parts:
        k = level1[path[0]]
        if len(path) == 2:
            if path[0] not in level2:
                level2[path[0]] = jax.random.split(k)
            k = level2[path[0]][path[1]]
        out[name] = jax.random.uniform(k, shape, dtype, minval=lo, maxval=hi)
    return out


def _draw_uniforms_threefry(raw, parts, dtype) -> dict:
    """:func:`_draw_uniforms` for a threefry key's data ``raw`` (uint32 (2,))."""
    layout = tuple((name, path, shape) for name, path, shape, _, _ in parts)
    sizes = [math.prod(shape) for _, _, shape in layout]

    def bound(column):
        return jnp.concatenate([jnp.broadcast_to(jnp.asarray(p[column], dtype), (size,))
                                for p, size in zip(parts, sizes, strict=True)])

    x = _threefry_uniforms(raw, bound(3), bound(4), layout=layout, dtype=jnp.dtype(dtype))
    out, start = {}, 0
    for (name, _, shape), size in zip(layout, sizes, strict=True):
        out[name] = x[start:start + size].reshape(shape)
        start += size
    return out


@functools.partial(jax.jit, static_argnames=("layout", "dtype"))
def _threefry_uniforms(raw, lo, hi, *, layout, dtype):
    """The draws of :func:`_draw_uniforms_threefry`, flat, in ``layout``'s
    order, each element in [lo, hi) of its own: three hashes
    (:mod:`evjax._prng`), one per level of keys. Jitted (inlined where
    the caller is jitted), so that called eagerly the scaling is compiled
    as ``jax.random.uniform``'s is."""
    # Level 1: the 12 keys of split(key, 12); level 2: the two-way splits of keys 10 and 11.
    a1, a2 = _prng.subkeys(raw[0], raw[1], 12)
    second = sorted({path[0] for _, path, _ in layout if len(path) == 2})
    pairs = [2] * len(second)
    b1, b2 = _prng.threefry(_prng.spread(a1, second, pairs), _prng.spread(a2, second, pairs),
                            0, _prng.counters(pairs))
    keys1, keys2 = jnp.concatenate([a1, b1]), jnp.concatenate([a2, b2])
    slot = {(j,): j for j in range(12)}
    slot |= {(j, i): 12 + 2 * second.index(j) + i for j in second for i in range(2)}
    # Level 3: every part's elements, with their part's key and their index in the part.
    slots = [slot[path] for _, path, _ in layout]
    sizes = [math.prod(shape) for _, _, shape in layout]
    w1, w2 = _prng.threefry(_prng.spread(keys1, slots, sizes), _prng.spread(keys2, slots, sizes),
                            0, _prng.counters(sizes))
    return _prng.uniform(w1, w2, lo, hi, dtype)


@functools.lru_cache(maxsize=16)
def _knot_blend(n_knots: int, n: int, dt: float):
    """(i, b): at step k, v_ref lies between knots i = floor(t_k / 2 s) and
    i + 1, with the raised-cosine blend b = (1 - cos(pi frac)) / 2 of the
    way from one to the other. Both (n,), computed once on the host (the
    grid is static), so the signals stage does no per-step index arithmetic
    or cosine for them."""
    t = np.arange(n) * dt
    q = t / _KNOT_SPACING
    i = np.clip(np.floor(q).astype(np.int32), 0, n_knots - 2)
    blend = 0.5 * (1.0 - np.cos(np.pi * np.clip(q - i, 0.0, 1.0)))
    i.flags.writeable = blend.flags.writeable = False
    return i, blend


def _cos(x):
    """cos x in vectorisable arithmetic (:func:`evjax._math.sincos`): XLA's
    CPU backend calls the C library once per element of ``jnp.cos``, which
    made these per-step cosines most of the cost of the steer signal."""
    return sincos(x)[1]


def _random_signals(d: dict, n: int, dt: float, dtype) -> Maneuver:
    """The manoeuvre :func:`random_maneuver` builds from its draws ``d``."""
    t = jnp.arange(n, dtype=dtype) * jnp.asarray(dt, dtype)
    # v_ref: the knots joined by raised cosines, with the knot index and
    # the blend of every step fixed on the host (the grid is static).
    knots = d["knots"]
    i, blend = _knot_blend(knots.shape[-1], n, dt)
    lo, hi = knots[i], knots[i + 1]
    v_ref = lo + jnp.asarray(blend, dtype) * (hi - lo)

    fade = 0.5 * (1.0 - _cos(np.pi * jnp.clip(t / _RAMP_IN, 0.0, 1.0)))

    # Normalised by the sum of the weights, not by the realised peak, so that
    # |shape| <= 1 and |d shape / dt| <= pi / 0.5 s + 2 pi f_max hold a priori.
    # The sinusoids one at a time: stacked on a minor axis of 3 and summed
    # over it, they vectorised poorly.
    weight, tables = d["steer_weight"], d["steer_tables"]
    wave = sum(weight[j] * _sines(tuple(a[:, j] for a in tables), n) for j in range(_N_SINES))
    shape = fade * wave / jnp.sum(weight)

    # Per-wheel torque offsets: |offset| <= amplitude.
    tables, tq_w = d["tq_tables"], d["tq_w"]
    first, second = (_sines(tuple(a[:, i] for a in tables), n) for i in range(2))  # (T, 4) each
    torque = d["tq_amp"] * fade[:, None] * (tq_w * first + (1.0 - tq_w) * second)

    mu = jnp.where(t[:, None] < d["t_step"], d["mu_dry"], d["mu_wet"])
    steer = shape * jnp.minimum(linear_steer(d["ay_peak"], v_ref), _STEER_MAX)

    return make_maneuver(
        n, dt, steer=steer, torque=torque, mu=mu, v_ref=v_ref, speed_control=1.0, v0=d["v0"], dtype=dtype,
    )


def _draws_impl(key, n, duration, steps, dt, dtype, offset, mu_range):
    # mu_range: None (the default bounds, as Python constants folded into
    # the compiled builder) or a traced (2,) array, so that every other
    # range shares one compiled builder.
    # Member i uses fold_in(key, offset + i): it does not depend on n, so the
    # first members of a larger batch equal a smaller batch from the same key,
    # and a batch can be drawn in chunks (offset = start of the chunk).
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(offset + jnp.arange(n))
    return jax.vmap(lambda k: _random_draws(k, duration, steps, dt, dtype, mu_range))(keys)


def _signals_impl(draws, steps, dt, dtype):
    return jax.vmap(lambda d: _random_signals(d, steps, dt, dtype))(draws)


_DRAW_STATIC = ("n", "duration", "steps", "dt", "dtype")
_SIGNAL_STATIC = ("steps", "dt", "dtype")


@functools.lru_cache(maxsize=8)
def _random_batch_jits(sharding):
    """The two compiled stages of :func:`random_batch` (draws, then signals;
    see :func:`_random_draws`), each placing member i on its device of
    ``sharding`` (None: default placement)."""
    out = {} if sharding is None else dict(out_shardings=sharding)
    return (jit(_draws_impl, static_argnames=_DRAW_STATIC, **out),
            jit(_signals_impl, static_argnames=_SIGNAL_STATIC, **out))


def random_batch(key, n, *, duration=10.0, dt=1e-3, dtype=None, offset=0, mu_range=None,
                 sharding=None) -> Maneuver:
    """A batch of ``n`` random manoeuvres; member i from ``jax.random.fold_in(key, offset + i)``.

    Args:
      key: a JAX PRNG key.
      n: batch size B (>= 1).
      duration: length [s]; default 10.
      dt: time step [s]; default 1e-3.
      dtype: floating dtype; default JAX's default float.
      offset: index of the first member (for drawing a batch in chunks).
      mu_range: (lo, hi) friction bounds of :func:`random_maneuver`;
        default (0.2, 1.1).
      sharding: a ``jax.sharding.Sharding`` of the batch axis (e.g.
        :func:`evjax.parallel.batch_sharding`): each device then draws its
        own members in place. n must split evenly over it.

    Returns:
      A :class:`~evjax.maneuvers.signals.Maneuver` with a leading axis B on every
      leaf (for :func:`evjax.simulate_batch`).
    """
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n: must be an int >= 1, got {n!r}")
    num_steps(duration, dt)
    if not (isinstance(offset, (int, np.integer)) and offset >= 0):
        raise ValueError(f"offset: must be an int >= 0, got {offset!r}")
    if mu_range is not None:
        mu_range = jnp.asarray(_check_mu_range(mu_range), default_dtype(dtype))
    draw, signals = _random_batch_jits(sharding)
    steps, dtype = num_steps(duration, dt), default_dtype(dtype)
    draws = draw(key, int(n), float(duration), steps, float(dt), dtype, int(offset), mu_range)
    return signals(draws, steps, float(dt), dtype)


# ----------------------------------------------------------------------------
# Random batches generated inside the rollout
# ----------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RandomBatch:
    """A batch of :func:`random_maneuver` manoeuvres held as their random numbers.

    :func:`evjax.simulate_batch` accepts it in place of a
    :class:`~evjax.maneuvers.signals.Maneuver` and builds the signals inside the
    rollout, one chunk of steps at a time (:meth:`chunk_signals`), so a
    batch never holds its 17 numbers per step and manoeuvre (864 MB for
    1270 ten-second manoeuvres in float32) and is not drawn, written and
    read back before it is simulated. Build it with :func:`random_source`;
    :meth:`materialize` gives the same manoeuvres as a
    :class:`~evjax.maneuvers.signals.Maneuver`.

    The signals are those of :func:`random_batch` from the same key and
    offset: the same random numbers, the same formulas, except that the
    sinusoids are evaluated by angle addition from each chunk's first step
    (sin(theta_0 + w j) with theta_0 = w k0 + phi) instead of from blocks
    of 128 steps. They agree to float32 rounding: over 5 two-second
    manoeuvres steer within 6e-8 rad and torque within 1e-4 N m of
    random_batch's, friction and v_ref equal; tests/maneuvers/test_random.py holds
    both to float64 evaluations of the formulas (1e-5 rad, 2e-3 N m).
    Brake, slope and path following are zero and the speed controller's
    weight is one, as in :func:`random_maneuver`: the rollout takes them as
    constants.

    Attributes:
      numbers: the random numbers of :func:`_random_numbers`, each with a
        leading batch axis B (v0 (B,), knots (B, K), ...).
      num_steps: steps T of every manoeuvre (static).
      dt: time step [s] (static).
    """

    numbers: dict
    num_steps: int = dataclasses.field(metadata=dict(static=True))
    dt: float = dataclasses.field(metadata=dict(static=True))

    @property
    def v0(self):
        """(B,) initial speeds [m/s]."""
        return self.numbers["v0"]

    @property
    def duration(self) -> float:
        """T dt [s]."""
        return self.num_steps * self.dt

    def sine_tables(self, numbers, length: int, dtype):
        """sin(w j) and cos(w j), j = 0 .. length - 1, of every sinusoid:
        steer (length, 3, B), torque (length, 2, 4, B), w = 2 pi f dt.
        ``numbers`` batch-last, as in :meth:`chunk_signals`. They do not
        depend on the chunk, so a rollout computes them once."""
        j = jnp.arange(length, dtype=dtype)
        out = []
        for f in ("steer_freq", "tq_freq"):
            theta = (2.0 * np.pi * self.dt) * numbers[f] * j.reshape((length,) + (1,) * numbers[f].ndim)
            # Polynomial sin and cos (evjax._math.sincos), not the C library's
            # per element (a call per element on XLA's CPU backend).
            out += list(sincos(theta))
        return tuple(out)

    def chunk_signals(self, numbers, k0, length: int, tables, dtype) -> dict:
        """The signals of steps k0 .. k0 + length - 1, batch-last.

        Args:
          numbers: :attr:`numbers` (or some of its members) with the batch
            axis moved last: v0 (B,), knots (K, B), steer_freq (3, B), ...
          k0: first step (int, may be traced).
          length: steps (static); k0 + length <= T.
          tables: :meth:`sine_tables` for ``length``.
          dtype: floating dtype.

        Returns:
          ``dict(time=(length,), steer=(length, B), torque=(length, 4, B),
          mu=(length, 4, B), v_ref=(length, B))``; brake, slope and path
          following are zero, speed control one.
        """
        d = numbers
        t = (k0 + jnp.arange(length)).astype(dtype) * jnp.asarray(self.dt, dtype)
        # v_ref: as _random_signals, the knot indices and blends from the host.
        knots = d["knots"]
        i, blend = _knot_blend(knots.shape[0], self.num_steps, self.dt)
        i = jax.lax.dynamic_slice_in_dim(jnp.asarray(i), k0, length)
        blend = jax.lax.dynamic_slice_in_dim(jnp.asarray(blend, dtype), k0, length)
        lo, hi = jnp.take(knots, i, axis=0), jnp.take(knots, i + 1, axis=0)  # (length, B)
        v_ref = lo + blend[:, None] * (hi - lo)
        fade = 0.5 * (1.0 - _cos(np.pi * jnp.clip(t / _RAMP_IN, 0.0, 1.0)))

        def sines(f, p, s_j, c_j):  # sin(theta_0 + w j), theta_0 = w k0 + phi
            theta0 = (2.0 * np.pi * self.dt) * d[f] * jnp.asarray(k0, dtype) + d[p]
            # Stored: fused into the products, they would be evaluated again
            # for every step of the chunk (a C library call per element).
            s0, c0 = materialize((jnp.sin(theta0), jnp.cos(theta0)))
            return s0 * c_j + c0 * s_j

        s_steer, c_steer, s_tq, c_tq = tables
        wave_j = sines("steer_freq", "steer_phase", s_steer, c_steer)  # (length, 3, B)
        weight = d["steer_weight"]
        wave = sum(weight[j] * wave_j[:, j] for j in range(_N_SINES))
        shape = fade[:, None] * wave / jnp.sum(weight, axis=0)
        steer = shape * jnp.minimum(linear_steer(d["ay_peak"], v_ref), _STEER_MAX)

        tq = sines("tq_freq", "tq_phase", s_tq, c_tq)  # (length, 2, 4, B)
        tq_w = d["tq_w"]
        torque = d["tq_amp"] * fade[:, None, None] * (tq_w * tq[:, 0] + (1.0 - tq_w) * tq[:, 1])
        mu = jnp.where(t[:, None, None] < d["t_step"], d["mu_dry"], d["mu_wet"])
        return dict(time=t, steer=steer, torque=torque, mu=mu, v_ref=v_ref)

    def materialize(self) -> Maneuver:
        """The batch as a :class:`~evjax.maneuvers.signals.Maneuver` (leading axis B):
        the signals :meth:`chunk_signals` gives, built in one chunk."""
        return _materialize_jit(self)


def _materialize(source: RandomBatch) -> Maneuver:
    dtype = source.v0.dtype
    numbers = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), source.numbers)
    n = source.num_steps
    sig = source.chunk_signals(numbers, 0, n, source.sine_tables(numbers, n, dtype), dtype)
    first = lambda a: jnp.moveaxis(a, -1, 0)  # noqa: E731  (T, ..., B) -> (B, T, ...)
    build = lambda steer, torque, mu, v_ref, v0: make_maneuver(  # noqa: E731
        n, source.dt, steer=steer, torque=torque, mu=mu, v_ref=v_ref, speed_control=1.0, v0=v0, dtype=dtype
    )
    return jax.vmap(build)(first(sig["steer"]), first(sig["torque"]), first(sig["mu"]),
                           first(sig["v_ref"]), source.v0)


_materialize_jit = jit(_materialize)


def _numbers_impl(key, n, duration, dtype, offset, mu_range):
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(offset + jnp.arange(n))
    return jax.vmap(lambda k: _random_numbers(k, duration, dtype, mu_range))(keys)


@functools.lru_cache(maxsize=8)
def _numbers_jit(sharding):
    out = {} if sharding is None else dict(out_shardings=sharding)
    return jit(_numbers_impl, static_argnames=("n", "duration", "dtype"), **out)


def random_source(key, n, *, duration=10.0, dt=1e-3, dtype=None, offset=0, mu_range=None,
                  sharding=None) -> RandomBatch:
    """The manoeuvres of :func:`random_batch`, as a :class:`RandomBatch`.

    Only the random numbers are drawn (about 60 per manoeuvre); the
    rollout builds the signals as it goes. Member i comes from
    ``jax.random.fold_in(key, offset + i)``, as in :func:`random_batch`,
    whose arguments these are.
    """
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n: must be an int >= 1, got {n!r}")
    steps = num_steps(duration, dt)
    if not (isinstance(offset, (int, np.integer)) and offset >= 0):
        raise ValueError(f"offset: must be an int >= 0, got {offset!r}")
    dtype = default_dtype(dtype)
    if mu_range is not None:
        mu_range = jnp.asarray(_check_mu_range(mu_range), dtype)
    numbers = _numbers_jit(sharding)(key, int(n), float(duration), dtype, int(offset), mu_range)
    return RandomBatch(numbers=numbers, num_steps=steps, dt=float(dt))
