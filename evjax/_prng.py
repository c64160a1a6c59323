"""Random numbers as ``jax.random`` draws them, in few calls of the hash.

``jax.random``'s default keys are Threefry-2x32 keys. In the partitionable
layout (JAX's default since 0.5) ``split(k, m)[j]`` and ``fold_in(k, j)``
are the hash of the counter (0, j) under k, and a draw of ``shape`` hashes
the counters (0, i), i = 0 .. size - 1 in row-major order. Each call of
``jax.random`` is its own hash, which XLA's CPU backend compiles as a loop
of its own; a random manoeuvre's 14 draws (17 hashes with the splits) took
2.35 s to compile for 8 manoeuvres. Here every element carries its own key,
so that one level of keys is one hash: the same random bits in a
fraction of the compile time.

Keys of other kinds (``jax.random.key(0, impl="rbg")``), the legacy
layout (``jax_threefry_partitionable=False``) and floats other than
float32 and float64 are not handled here (:func:`threefry_data`,
:func:`float_supported`): callers draw those with ``jax.random``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_PARITY = np.uint32(0x1BD11BDA)


def threefry(k1, k2, c1, c2):
    """Threefry-2x32, 20 rounds (Salmon et al., "Parallel random numbers:
    as easy as 1, 2, 3", SC 2011), of the counters (c1, c2) under the keys
    (k1, k2): uint32 arrays, broadcast together. Returns the two words.

    Written out in ``jax.numpy`` rather than through ``jax.random``'s
    primitive, which lowers on CPU to a loop of five iterations: vmapped
    over 8 members, three levels of hashes compiled in 0.29 s written out
    and in 0.97 s through the primitive.
    """
    k1, k2, c1, c2 = (jnp.asarray(x, jnp.uint32) for x in (k1, k2, c1, c2))
    ks = (k1, k2, k1 ^ k2 ^ _PARITY)
    x0, x1 = c1 + ks[0], c2 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = x0 ^ ((x1 << np.uint32(r)) | (x1 >> np.uint32(32 - r)))
        x0, x1 = x0 + ks[(i + 1) % 3], x1 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x0, x1


def threefry_data(key):
    """The uint32 (2,) data of ``key`` when ``jax.random`` draws from it as
    this module does (a threefry key, typed or raw, partitionable layout);
    None otherwise."""
    if not getattr(jax.config, "jax_threefry_partitionable", True):
        return None
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        if str(jax.random.key_impl(key)) != "threefry2x32" or key.shape != ():
            return None
        return jax.random.key_data(key)
    if jax.config.jax_default_prng_impl != "threefry2x32" or key.shape != (2,) or key.dtype != jnp.uint32:
        return None
    return key


def float_supported(dtype) -> bool:
    """Whether :func:`uniform` and :func:`normal` draw ``dtype`` (float32 and
    float64; callers draw other floats with ``jax.random``)."""
    return jnp.dtype(dtype) in (jnp.dtype(jnp.float32), jnp.dtype(jnp.float64))


def subkeys(k1, k2, n: int):
    """The words of ``jax.random.split(k, n)``, or of ``fold_in(k, j)``, j < n: (n,) each."""
    return threefry(k1, k2, 0, np.arange(n, dtype=np.uint32))


def spread(words, slots, sizes):
    """``words[slots[i]]`` repeated ``sizes[i]`` times, for each i, in order."""
    return words[np.repeat(np.asarray(slots, np.int32), sizes)]


def counters(sizes):
    """Each part's row-major element index, 0 .. size - 1, parts in order (uint32)."""
    return np.concatenate([np.arange(size, dtype=np.uint32) for size in sizes])


def uniform(w1, w2, lo, hi, dtype):
    """``jax.random.uniform``'s float from a hash's words: the top mantissa
    bits (23 of w1 ^ w2 in float32, 52 of (w1 << 32) | w2 in float64) as u
    in [1, 2), then max(lo, (u - 1) (hi - lo) + lo)."""
    dtype = jnp.dtype(dtype)
    if dtype == jnp.float64:
        bits = (w1.astype(jnp.uint64) << 32) | w2.astype(jnp.uint64)
        mant = (bits >> 12) | np.array(1.0, np.float64).view(np.uint64)
    elif dtype == jnp.float32:
        mant = ((w1 ^ w2) >> 9) | np.array(1.0, np.float32).view(np.uint32)
    else:
        raise TypeError(f"dtype: draws are float32 or float64, got {dtype}")
    u = jax.lax.bitcast_convert_type(mant, dtype) - jnp.asarray(1.0, dtype)
    return jnp.maximum(lo, u * (hi - lo) + lo)


def normal(w1, w2, dtype):
    """``jax.random.normal``'s float from a hash's words: sqrt(2) erfinv(u),
    u uniform in [nextafter(-1, 0), 1)."""
    dtype = jnp.dtype(dtype)
    lo = np.nextafter(np.array(-1.0, dtype), np.array(0.0, dtype), dtype=dtype)
    u = uniform(w1, w2, lo, np.array(1.0, dtype), dtype)
    return np.array(np.sqrt(2), dtype) * jax.lax.erf_inv(u)
