"""Gradients of rollout losses, in forward or reverse mode by the number of parameters.

Reverse mode (``jax.grad``) costs a fixed multiple of the forward pass
whatever the number of parameters; forward mode costs about one forward
pass *per parameter*. Which is cheaper depends on the program, so the
threshold is measured, not assumed (``python -m benchmarks.bench_gradients``
and ``python -m benchmarks.bench_compare . --grad --jvp``; figures in
docs/benchmarks.md): on the batched simulator one JVP costs about 2.3
forward passes and the reverse-mode gradient about 3.5, so forward mode
pays for one free parameter only, which is :data:`FORWARD_MAX`.

Forward mode runs its JVPs in groups of :data:`FORWARD_BATCH` tangents
(a ``vmap`` within a ``lax.map``): batched tangents share each step's
work, at the cost of their temporaries, where one JVP at a time in a
``lax.map`` took nearly twice as long for 5 parameters.

Frames, units: whatever ``fun`` computes; this module only differentiates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

#: Most free parameters (scalar leaves of the differentiated arguments) for
#: which ``mode="auto"`` uses forward mode: one JVP costs a little less
#: than the checkpointed reverse-mode gradient, two cost more (measured:
#: the module docstring).
FORWARD_MAX = 1

#: Forward mode's JVPs run this many at a time (a ``vmap`` of the tangents
#: inside a ``lax.map`` over groups, ``lax.map(..., batch_size=)``): faster
#: than one at a time, with memory bounded by the group (module docstring).
FORWARD_BATCH = 8

MODES = ("auto", "forward", "reverse")


def choose_mode(num_params: int, mode: str = "auto", forward_max: int = FORWARD_MAX) -> str:
    """``"forward"`` or ``"reverse"`` for a gradient with ``num_params`` scalars.

    Args:
      num_params: number of scalar parameters differentiated (>= 0).
      mode: ``"auto"`` (forward for at most ``forward_max`` parameters,
        else reverse), or ``"forward"`` / ``"reverse"`` to force one.
      forward_max: the threshold of ``"auto"``.
    """
    if mode not in MODES:
        raise ValueError(f"mode: unknown {mode!r}; expected one of {MODES}")
    if not (isinstance(forward_max, int) and forward_max >= 0):
        raise ValueError(f"forward_max: must be an int >= 0, got {forward_max!r}")
    if mode != "auto":
        return mode
    return "forward" if num_params <= forward_max else "reverse"


def _argnums_tuple(argnums):
    if isinstance(argnums, int):
        return (argnums,), True
    if isinstance(argnums, tuple) and argnums and all(isinstance(a, int) for a in argnums):
        return argnums, False
    raise TypeError(f"argnums: expected an int or a non-empty tuple of ints, got {argnums!r}")


def value_and_grad(fun, argnums=0, *, has_aux: bool = False, mode: str = "auto",
                   forward_max: int = FORWARD_MAX):
    """``jax.value_and_grad``, in forward or reverse mode by the parameter count.

    Same call signature and results as ``jax.value_and_grad(fun, argnums,
    has_aux=has_aux)``: ``fun`` returns a real scalar (or ``(scalar, aux)``
    with ``has_aux``), and the gradient has the structure of the
    differentiated arguments. The mode is chosen when the function is traced,
    from the total size of those arguments (:func:`choose_mode`).

    In forward mode the gradient is assembled from one ``jax.jvp`` per scalar
    parameter (over the unit vectors, :data:`FORWARD_BATCH` at a time); each JVP also evaluates
    ``fun``, and the value and aux of the first are returned.

    Args:
      fun: the function to differentiate.
      argnums: an int or a tuple of ints, as in ``jax.value_and_grad``.
      has_aux: ``fun`` returns ``(value, aux)``.
      mode: ``"auto"``, ``"forward"`` or ``"reverse"``.
      forward_max: parameters up to which ``"auto"`` uses forward mode.

    Returns:
      A function of the same arguments as ``fun`` returning
      ``(value, grad)`` or ``((value, aux), grad)``.
    """
    nums, single = _argnums_tuple(argnums)
    choose_mode(0, mode, forward_max)  # validates mode and forward_max now

    def wrapped(*args):
        for a in nums:
            if a >= len(args):
                raise TypeError(f"argnums: {a} is out of range for {len(args)} positional arguments")
        diff = tuple(args[a] for a in nums)
        flat, unravel = ravel_pytree(diff)
        if choose_mode(int(flat.size), mode, forward_max) == "reverse":
            return jax.value_and_grad(fun, argnums, has_aux=has_aux)(*args)
        if not jnp.issubdtype(flat.dtype, jnp.floating):
            raise TypeError(f"value_and_grad: differentiated arguments must be real floats, got {flat.dtype}")

        def of_flat(z):
            new = list(args)
            for a, x in zip(nums, unravel(z), strict=True):
                new[a] = x
            return fun(*new)

        def column(e):
            if has_aux:
                value, tangent, aux = jax.jvp(of_flat, (flat,), (e,), has_aux=True)
                return value, tangent, aux
            value, tangent = jax.jvp(of_flat, (flat,), (e,))
            return value, tangent, None

        basis = jnp.eye(flat.size, dtype=flat.dtype)
        values, tangents, auxes = jax.lax.map(column, basis, batch_size=min(FORWARD_BATCH, flat.size))
        value = values[0]
        grads = unravel(tangents.astype(flat.dtype))
        grad = grads[0] if single else grads
        if has_aux:
            aux = jax.tree_util.tree_map(lambda a: a[0], auxes)
            return (value, aux), grad
        return value, grad

    return wrapped


def grad(fun, argnums=0, *, has_aux: bool = False, mode: str = "auto", forward_max: int = FORWARD_MAX):
    """``jax.grad`` with the mode chosen as in :func:`value_and_grad`."""
    vg = value_and_grad(fun, argnums, has_aux=has_aux, mode=mode, forward_max=forward_max)

    def wrapped(*args):
        out, g = vg(*args)
        return (g, out[1]) if has_aux else g

    return wrapped


def jacobian_forward(fun):
    """Jacobian of ``fun(x)`` (x a flat real array) by one JVP per column.

    ``jax.jacfwd`` computes the same matrix with a ``vmap`` over all the
    tangents; here they run in groups of :data:`FORWARD_BATCH` (module
    docstring), so memory stays bounded. Returns a function ``x -> (fun(x), J)``
    with ``J`` of shape ``fun(x).shape + x.shape``.
    """

    def wrapped(x):
        x = jnp.asarray(x)
        if x.ndim != 1:
            raise ValueError(f"x: expected a flat (P,) array, got shape {x.shape}")

        def column(e):
            return jax.jvp(fun, (x,), (e,))

        basis = jnp.eye(x.size, dtype=x.dtype)
        values, cols = jax.lax.map(column, basis, batch_size=min(FORWARD_BATCH, x.size))
        return values[0], jnp.moveaxis(cols, 0, -1)

    return wrapped
