"""Tests of evjax._prng: the hash and the floats against jax.random itself.

jax.random is the reference: the library draws its random manoeuvres and
sensor noise with evjax._prng so that they equal what jax.random draws
from the same keys. The hash is integer arithmetic and must match bit for
bit; floats are compared to 1 ulp where XLA may contract a multiply-add.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from evjax import _prng

KEY = jax.random.PRNGKey(20261220)


def test_threefry_splits_folds_and_draws_bits_as_jax_random():
    """split(k, 12) hashes the counters (0, j), fold_in(k, d) the counter
    (0, d), and a draw's 32 bits are the two words of the counters (0, i)
    xored: equal to jax.random's, bit for bit."""
    k1, k2 = KEY[0], KEY[1]
    a1, a2 = jax.jit(lambda: _prng.subkeys(k1, k2, 12))()
    np.testing.assert_array_equal(np.stack([a1, a2], axis=-1), jax.random.split(KEY, 12))
    f1, f2 = _prng.threefry(k1, k2, 0, 987654321)
    np.testing.assert_array_equal([f1, f2], jax.random.fold_in(KEY, 987654321))
    w1, w2 = _prng.threefry(k1, k2, 0, jnp.arange(1000, dtype=jnp.uint32))
    np.testing.assert_array_equal(w1 ^ w2, jax.random.bits(KEY, (1000,), jnp.uint32))
    # Per-element keys: element i hashed under its own key, as jax.random would under that key.
    keys = jax.random.split(KEY, 3)
    slots, sizes = [0, 1, 2], [4, 1, 3]
    e1, e2 = _prng.threefry(_prng.spread(keys[:, 0], slots, sizes),
                            _prng.spread(keys[:, 1], slots, sizes), 0, _prng.counters(sizes))
    expect = np.concatenate([jax.random.bits(keys[0], (4,), jnp.uint32),
                             jax.random.bits(keys[1], (), jnp.uint32)[None],
                             jax.random.bits(keys[2], (3,), jnp.uint32)])
    np.testing.assert_array_equal(e1 ^ e2, expect)


@pytest.mark.parametrize("dtype_name", ["float32", "float64"])
def test_uniform_and_normal_floats_are_jax_randoms(request, dtype_name):
    """uniform and normal from the hash's words against jax.random.uniform
    and jax.random.normal on the same key (10000 draws, jitted): uniform in
    [0, 1) equal bit for bit, in [-3, 5) to 1 ulp (multiply-add), normal to
    2 ulp (erfinv, compiled in another program)."""
    if dtype_name == "float64":
        request.getfixturevalue("x64")
    dtype = jnp.dtype(dtype_name)
    n = 10000
    counts = jnp.arange(n, dtype=jnp.uint32)

    @jax.jit
    def ours(k):
        w1, w2 = _prng.threefry(k[0], k[1], 0, counts)
        return (_prng.uniform(w1, w2, jnp.asarray(0.0, dtype), jnp.asarray(1.0, dtype), dtype),
                _prng.uniform(w1, w2, jnp.asarray(-3.0, dtype), jnp.asarray(5.0, dtype), dtype),
                _prng.normal(w1, w2, dtype))

    @jax.jit
    def theirs(k):
        return (jax.random.uniform(k, (n,), dtype), jax.random.uniform(k, (n,), dtype, -3.0, 5.0),
                jax.random.normal(k, (n,), dtype))

    (u01, u35, z), (r01, r35, rz) = ours(KEY), theirs(KEY)
    for x in (u01, u35, z):
        assert x.dtype == dtype
    np.testing.assert_array_equal(u01, r01)
    np.testing.assert_array_max_ulp(np.asarray(u35), np.asarray(r35), maxulp=1)
    np.testing.assert_array_max_ulp(np.asarray(z), np.asarray(rz), maxulp=2)
    assert 0.0 <= float(jnp.min(u01)) and float(jnp.max(u01)) < 1.0
    assert abs(float(jnp.mean(z))) < 0.05 and abs(float(jnp.std(z)) - 1.0) < 0.03


def test_threefry_data_recognises_the_keys_it_handles():
    typed = jax.random.key(5)
    np.testing.assert_array_equal(_prng.threefry_data(typed), jax.random.key_data(typed))
    np.testing.assert_array_equal(_prng.threefry_data(jax.random.PRNGKey(5)), jax.random.PRNGKey(5))
    assert _prng.threefry_data(jax.random.key(5, impl="rbg")) is None
    assert _prng.threefry_data(jax.random.split(typed, 2)) is None  # a batch of keys, not one
    assert _prng.float_supported(jnp.float32) and _prng.float_supported(jnp.float64)
    assert not _prng.float_supported(jnp.bfloat16)


def test_other_floats_draw_through_jax_random():
    """A bfloat16 random manoeuvre builds, drawing with jax.random: its
    start speed is
    ``jax.random.uniform(split(key, 12)[0], (), bfloat16, 5, 30)``, and its
    friction lies in the default range."""
    from evjax.maneuvers.registry import _random_seeded

    m = _random_seeded(seed=9, duration=0.05, dtype=jnp.bfloat16)
    assert m.mu.dtype == jnp.bfloat16
    key0 = jax.random.split(jax.random.PRNGKey(9), 12)[0]
    assert float(m.v0) == float(jax.random.uniform(key0, (), jnp.bfloat16, 5.0, 30.0))
    mu = np.asarray(m.mu, np.float32)
    assert np.all((mu >= 0.2 - 1e-2) & (mu <= 1.1 + 1e-2))
