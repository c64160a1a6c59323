"""Free and frozen parameters and their unconstrained coordinates.

Fitting (:mod:`identification.fit`) and tuning (:mod:`identification.tuning`)
both run an optimiser on unconstrained values z in R, one per physical
value p. Every leaf of the physical parameters carries a
:class:`ParameterProperties` (free or frozen, and its range) in a pytree of
the same structure, as in dynamax's ``parameters.py``. Elementwise, with
s = sigmoid(z):

    positive  (0, inf):                   p = exp(z)
    bounded   [lo, hi], lo <= 0:          p = lo + (hi - lo) s
    bounded   [lo, hi], lo > 0:           p = exp(log lo + (log hi - log lo) s)

The bounded map with lo > 0 is linear in log p, so that a range over
decades (a stiffness from 2 kN to 500 kN) moves by equal ratios. Frozen
leaves are not transformed: :func:`to_unconstrained` returns them as they
are and :func:`from_unconstrained` passes them through
``lax.stop_gradient``, so they come back unchanged and get a zero gradient
(an optimiser's update of them is then zero).

Both directions are finite and have finite gradients everywhere, bounds
included: p comes back clipped into its range (exp(log hi) can round one
unit in the last place above hi; z of a positive value is capped at
log(max) - 1, 87.7 in float32, where exp would overflow),
and the inverse clips u = (p - lo) / (hi - lo) (or its log form) into
[e, 1 - e], e = ``finfo(dtype).epsneg`` (6e-8 in float32, 1.1e-16 in
float64), so z = log u - log(1 - u) stays within 16.6 (float32) or 36.7
(float64) of 0; a positive p is floored at ``finfo(dtype).tiny``. Clipping
moves only values within e (hi - lo) of a bound.

:func:`parse_free` reads a user's list of free names (``"cy,mu"`` or a
sequence; group names expand to their members).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class ParameterProperties:
    """How one leaf is optimised (hashable; a leaf of JAX's tree utilities).

    Attributes:
      free: optimised (True) or held at its value (False).
      lower, upper: the range, in the leaf's unit: (0, inf) for a positive
        value (p = exp(z)), or finite lower < upper for a bounded one
        (module docstring).
    """

    free: bool = True
    lower: float = 0.0
    upper: float = math.inf

    def __post_init__(self):
        object.__setattr__(self, "free", bool(self.free))
        object.__setattr__(self, "lower", float(self.lower))
        object.__setattr__(self, "upper", float(self.upper))
        if self.upper == math.inf:
            if self.lower != 0.0:
                raise ValueError(f"lower: a range without upper bound must start at 0, got {self.lower!r}")
        elif not (math.isfinite(self.lower) and math.isfinite(self.upper) and self.lower < self.upper):
            raise ValueError(f"upper: expected finite lower < upper, got [{self.lower!r}, {self.upper!r}]")

    @property
    def positive(self) -> bool:
        """The range is (0, inf) (p = exp(z))."""
        return self.upper == math.inf

    def range_text(self) -> str:
        """The open range as text: ``"> 0"`` or ``"in (lo, hi)"``."""
        return "> 0" if self.positive else f"in ({self.lower:g}, {self.upper:g})"


def positive(*, free: bool = True) -> ParameterProperties:
    """A value in (0, inf): p = exp(z)."""
    return ParameterProperties(free=free)


def bounded(lower: float, upper: float, *, free: bool = True) -> ParameterProperties:
    """A value in [lower, upper] (module docstring: log-scaled for lower > 0)."""
    return ParameterProperties(free=free, lower=lower, upper=upper)


def _float(x):
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.result_type(float))


def _to_physical(z, prop: ParameterProperties):
    z = _float(z)
    if prop.positive:
        # z capped one below log(max): exp(z) and its derivative stay finite
        # (log(max) itself, rounded to the dtype, can land above it).
        return jnp.exp(jnp.minimum(z, math.log(float(jnp.finfo(z.dtype).max)) - 1.0))
    lo, hi = prop.lower, prop.upper
    s = jax.nn.sigmoid(z)
    if lo > 0:
        p = jnp.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * s)
    else:
        p = lo + (hi - lo) * s
    return jnp.clip(p, lo, hi)


def _to_unconstrained(p, prop: ParameterProperties):
    p = _float(p)
    info = jnp.finfo(p.dtype)
    if prop.positive:
        return jnp.log(jnp.maximum(p, info.tiny))
    lo, hi = prop.lower, prop.upper
    if lo > 0:
        # Clipped first: log of p <= 0 would make the gradient NaN.
        u = (jnp.log(jnp.clip(p, lo, hi)) - math.log(lo)) / (math.log(hi) - math.log(lo))
    else:
        u = (p - lo) / (hi - lo)
    u = jnp.clip(u, info.epsneg, 1.0 - info.epsneg)
    return jnp.log(u) - jnp.log1p(-u)


def _check_structure(params, props):
    tp, tq = jax.tree_util.tree_structure(params), jax.tree_util.tree_structure(props)
    if tp != tq:
        raise ValueError(f"props: structure {tq} does not match the parameters' {tp}")
    for path, prop in jax.tree_util.tree_flatten_with_path(props)[0]:
        if not isinstance(prop, ParameterProperties):
            raise TypeError(
                f"props{_path_text(path)}: expected ParameterProperties, got {type(prop).__name__}"
            )


def to_unconstrained(params, props):
    """Unconstrained values of ``params``: z of each free leaf, frozen leaves as they are.

    Args:
      params: a pytree of physical values (arrays or floats).
      props: a pytree of :class:`ParameterProperties` of the same structure.

    Returns:
      A pytree of the structure of ``params``. Traceable.

    Raises:
      ValueError, TypeError: ``props`` of another structure, or a leaf of
        it not a :class:`ParameterProperties`.
    """
    _check_structure(params, props)
    return jax.tree_util.tree_map(
        lambda p, prop: _to_unconstrained(p, prop) if prop.free else p, params, props
    )


def from_unconstrained(z, props):
    """Physical values from unconstrained ones: the inverse of :func:`to_unconstrained`.

    Free leaves are mapped into their range; frozen leaves pass through
    ``lax.stop_gradient`` (the same values, zero gradient). Traceable.
    """
    _check_structure(z, props)
    return jax.tree_util.tree_map(
        lambda x, prop: _to_physical(x, prop) if prop.free else jax.lax.stop_gradient(x), z, props
    )


def _path_text(path) -> str:
    parts = []
    for key in path:
        if isinstance(key, jax.tree_util.DictKey):
            parts.append(f".{key.key}")
        elif isinstance(key, jax.tree_util.GetAttrKey):
            parts.append(f".{key.name}")
        elif isinstance(key, jax.tree_util.SequenceKey):
            parts.append(f"[{key.idx}]")
        else:
            parts.append(str(key))
    return "".join(parts)


def check_inside(params, props, *, name: str = "params", purpose: str = "to be fitted") -> None:
    """Check that every free leaf lies strictly inside its range, and is finite.

    On a bound the transform is flat (dp/dz = 0), so the optimiser could
    not move the value off it. Leaves that are tracers are not checked
    (call this at the API boundary, on concrete values).

    Raises:
      ValueError: ``"{name}.{leaf}: must be > 0 {purpose}, got ..."`` (or
        ``"in (lo, hi)"``) for the first leaf outside.
    """
    _check_structure(params, props)
    for (path, p), prop in zip(
        jax.tree_util.tree_flatten_with_path(params)[0], jax.tree_util.tree_leaves(props), strict=True
    ):
        if not prop.free or isinstance(p, jax.core.Tracer):
            continue
        v = np.asarray(p)
        if not (np.all(np.isfinite(v)) and np.all(v > prop.lower) and np.all(v < prop.upper)):
            raise ValueError(
                f"{name}{_path_text(path)}: must be {prop.range_text()} {purpose}, got {v.tolist()}"
            )


def parse_free(
    free: str | Iterable[str],
    names: Iterable[str],
    *,
    groups: Mapping[str, Sequence[str]] | None = None,
    noun: str = "parameter",
) -> tuple[str, ...]:
    """The free names of a user's list, in the order given, groups expanded.

    Args:
      free: a comma-separated string (``"cy,mu"``; spaces around names are
        ignored) or a sequence of names.
      names: the valid names.
      groups: shorthands ``{group: (name, ...)}`` (``"cy"`` for both axles).
      noun: what a name is called in the messages (``"parameter"``, ``"gain"``).

    Raises:
      ValueError: ``"free: ..."`` naming the entry: an unknown name, a name
        given twice (also through a group), no name, or ``free`` not a
        list of names.
    """
    names = tuple(names)
    groups = dict(groups or {})
    if isinstance(free, str):
        entries = [s.strip() for s in free.split(",") if s.strip()]
    else:
        try:
            entries = [str(s) for s in free]
        except TypeError:
            raise ValueError(f"free: expected {noun} names, got {free!r}") from None
    valid = ", ".join(list(groups) + list(names))
    if not entries:
        raise ValueError(f"free: name at least one {noun} of {valid}")
    out: list[str] = []
    for entry in entries:
        for n in groups.get(entry, (entry,)):
            if n not in names:
                raise ValueError(f"free: unknown {noun} {entry!r}; expected some of {valid}")
            if n in out:
                raise ValueError(f"free: {noun} {n!r} given twice")
            out.append(n)
    return tuple(out)
