"""``jax.jit`` with the XLA compiler options evjax's rollouts are fastest with.

XLA's CPU backend asks LLVM for 256-bit vectors by default, even where the
CPU has 512-bit ones (AVX-512), because wide vectors lower the clock of
some Intel cores under mixed loads. evjax's step is long runs of
element-wise work over the batch, where the wider vectors pay. Measured on
the 2-core AVX-512 benchmark machine, ``python -m benchmarks.bench_simulate``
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

from evjax._math import opaque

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


# --- One-kernel calls -------------------------------------------------------
#
# XLA's CPU runtime runs a while loop (a rollout's scan) as a sequence of
# separately dispatched kernels per iteration, one per fused loop of its body.
# It compiles a ``call`` whose frontend attributes say
# ``xla_cpu_small_call="true"`` into a single kernel instead (its legacy
# emitter, which handles the loop itself): that is how XLA's own
# SmallWhileLoopHoistingPass treats loops below
# ``xla_cpu_small_while_loop_byte_threshold``, the switch behind
# :func:`evjax.parallel.one_kernel_loops`. :func:`one_kernel` asks for it per
# computation: a nested ``jax.jit`` (lowered as ``func.call``) whose call op
# gets that attribute and ``inlineable="false"`` (so that XLA's call inliner
# keeps it), on CPU only (a lowering rule for the CPU platform; elsewhere the
# marker is an identity and the call is inlined as usual).

_ONE_KERNEL_ATTRIBUTES = {"inlineable": "false", "xla_cpu_small_call": "true"}


def _make_markers():
    """(marker, inputs): identity primitives for :func:`one_kernel`, or
    (None, None) where this JAX lacks the extension APIs they need.

    ``marker``'s CPU lowering tags the call producing its operand (the
    call's outputs pass through it). ``inputs`` lowers to nothing; its
    transpose is ``marker`` (the call's arguments pass through it, so in
    reverse mode their cotangents, the outputs of the transposed call, do).
    """
    try:
        from jax.extend.core import Primitive
        from jax.extend.mlir import ir
        from jax.interpreters import ad, batching, mlir
    except ImportError:  # pragma: no cover - an older JAX: calls stay plain
        return None, None
    marker = Primitive("evjax_one_kernel")
    marker.def_impl(lambda x: x)
    marker.def_abstract_eval(lambda aval: aval)
    batching.defvectorized(marker)
    # Linear: a JVP marks the tangents too (so a forward-mode call is one
    # kernel as well); the transpose is the identity: the backward call is
    # marked through ``inputs`` instead.
    ad.deflinear2(marker, lambda ct, x: [ct])
    inputs = Primitive("evjax_one_kernel_inputs")
    inputs.def_impl(lambda x: x)
    inputs.def_abstract_eval(lambda aval: aval)
    batching.defvectorized(inputs)
    ad.deflinear2(inputs, lambda ct, x: [marker.bind(ct)])  # symbolic zeros never reach it
    mlir.register_lowering(inputs, lambda ctx, x: [x])

    def plain(ctx, x):
        return [x]

    def tag(ctx, x):
        owner = x.owner
        op = getattr(owner, "operation", owner)
        if not isinstance(owner, ir.Block) and op.name == "func.call":
            attrs = {k: ir.StringAttr.get(v) for k, v in _ONE_KERNEL_ATTRIBUTES.items()}
            if "mhlo.frontend_attributes" in op.attributes:
                for a in ir.DictAttr(op.attributes["mhlo.frontend_attributes"]):
                    attrs[a.name] = a.attr
            op.attributes["mhlo.frontend_attributes"] = ir.DictAttr.get(attrs)
        return [x]

    mlir.register_lowering(marker, plain)
    # Not cacheable: a cached lowering would see the cached function, not the call.
    mlir.register_lowering(marker, tag, platform="cpu", cacheable=False)
    return marker, inputs


_MARKER, _INPUTS = _make_markers()


def one_kernel(fun):
    """``fun`` as a nested ``jax.jit`` that XLA's CPU backend compiles as one kernel.

    For a loop (``lax.scan``) this removes the per-iteration dispatch of
    each fused loop of its body, the cost that dominates small batches. The
    values are XLA's for the same operations; compiling is slower (the
    kernel is one large LLVM function). On other platforms it is a plain
    nested ``jax.jit``. Under ``jax.jvp`` the call is still one kernel, and
    under ``jax.grad`` both the forward call and the backward (transposed)
    call are.

    The backward call is marked through :func:`_make_markers`' ``inputs``.
    It pays because :func:`evjax._math.opaque` leaves the tangents of
    undifferentiated parameters and signals symbolic zeros: otherwise the
    backward loop would compute their cotangents too, which XLA cannot drop
    as dead code out of a call it keeps (it compiled for minutes).

    Every array entering the call (its arguments and what ``fun`` closes
    over) passes through :func:`evjax._math.opaque` first. XLA would
    otherwise propagate a constant operand (a manoeuvre or parameter the
    caller's ``jax.jit`` closed over) into the call, and its one-kernel
    emitter aborts the process on a constant it does not own (a failed
    ``CHECK`` in ``ir_emitter.cc``: "All or none of the slices should have
    an explicit index"; seen with a batch of 6 closed-over manoeuvres).
    """
    if _MARKER is None:  # pragma: no cover - an older JAX
        return jax.jit(fun)

    @functools.wraps(fun)
    def call(*args):
        flat, tree = jax.tree_util.tree_flatten(args)
        unflat = lambda *a: fun(*jax.tree_util.tree_unflatten(tree, a))  # noqa: E731
        closed, shapes = jax.make_jaxpr(unflat, return_shape=True)(*flat)
        run = jax.jit(lambda consts, a: jax.core.eval_jaxpr(closed.jaxpr, consts, *a))
        consts = [_INPUTS.bind(c) for c in opaque(list(closed.consts))]
        out = run(consts, [_INPUTS.bind(a) for a in opaque(flat)])
        out = [_MARKER.bind(x) for x in out]
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(shapes), out)

    return call
