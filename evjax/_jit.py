"""``jax.jit`` with the XLA compiler options evjax's rollouts are fastest with.

XLA's CPU backend asks LLVM for 256-bit vectors by default, even where the
CPU has 512-bit ones (AVX-512), because wide vectors lower the clock of
some Intel cores under mixed loads. evjax's step is long runs of
element-wise work over the batch, where the wider vectors pay. Measured on
the 2-core AVX-512 benchmark machine, ``python experiments/bench_simulate.py``
(batched RK4 rollout, ten-second manoeuvres, sharded over both cores,
rerun with XLA's defaults in the same run as ``compiler_options_speedup``):
``xla_cpu_prefer_vector_width = 512`` made it 1.08 times as fast at N = 100
and 1.05 at N = 1000 in float32, 1.11 and 1.07 with ``--x64``. It is a
preference: LLVM uses the widest vectors the CPU has, so on a CPU without
AVX-512 nothing changes, and other backends should ignore ``xla_cpu_``
options (not yet checked on a GPU).

JAX accepts compiler options only on the outermost jit of a computation.
So evjax's entry points compile with them when called at top level, and
as a plain ``jax.jit`` when called under a transformation (the user's own
``jax.jit``, ``grad``, ``vmap``): the computation then compiles with the
options of the user's outermost jit, to which :data:`COMPILER_OPTIONS` can
be passed (``jax.jit(f, compiler_options=evjax.COMPILER_OPTIONS)``).
"""

from __future__ import annotations

import functools

import jax

try:  # no public equivalent: is any JAX trace or transformation active?
    from jax._src.core import trace_state_clean as _top_level
except ImportError:  # pragma: no cover - a JAX without it: never pass options

    def _top_level():
        return False


#: XLA compiler options of evjax's jitted entry points (see the module docstring).
COMPILER_OPTIONS = {"xla_cpu_prefer_vector_width": 512}


class _Jitted:
    """A jitted function compiled with :data:`COMPILER_OPTIONS` at top level
    and as a plain ``jax.jit`` under a transformation."""

    def __init__(self, fun, **kwargs):
        self._tuned = jax.jit(fun, compiler_options=dict(COMPILER_OPTIONS), **kwargs)
        self._plain = jax.jit(fun, **kwargs)
        functools.update_wrapper(self, fun)

    def _pick(self):
        return self._tuned if _top_level() else self._plain

    def __call__(self, *args, **kwargs):
        return self._pick()(*args, **kwargs)

    def lower(self, *args, **kwargs):
        return self._pick().lower(*args, **kwargs)

    def _cache_size(self):
        return self._tuned._cache_size() + self._plain._cache_size()

    def clear_cache(self):
        self._tuned.clear_cache()
        self._plain.clear_cache()


def jit(fun=None, **kwargs):
    """``jax.jit(fun, **kwargs)``, compiled with :data:`COMPILER_OPTIONS`
    where JAX allows (usable as a decorator, also through ``functools.partial``)."""
    if fun is None:
        return lambda f: jit(f, **kwargs)
    return _Jitted(fun, **kwargs)
