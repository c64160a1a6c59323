"""The manoeuvre: the input signals of a rollout on a uniform time grid.

A :class:`Maneuver` holds everything that drives one simulation: the
driver's open-loop commands, the road, the speed and path references the
closed-loop driver follows, and the initial speed. Signals have a leading
time axis of length T (sample k applies on [k dt, (k+1) dt), zero-order
hold); per-wheel signals are (T, 4), wheels (FL, FR, RL, RR). A batch of
manoeuvres has one more leading axis. ``dt`` is static metadata (it is part
of the discretisation), the signals are array leaves.

Conventions (MODEL.md sections 1 and 7): road-wheel steer angle > 0 turns
left; torques at the wheel, > 0 driving forward; slope > 0 uphill.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Maneuver:
    """Input signals of one manoeuvre (or a batch, with a leading axis).

    Attributes:
      steer: (T,) open-loop front road-wheel angle [rad].
      torque: (T, 4) open-loop wheel torque requests [N m].
      brake: (T, 4) friction brake torques [N m], >= 0.
      mu: (T, 4) road friction coefficient under each wheel [-], >= 0.
      slope: (T,) road grade [rad], > 0 uphill.
      v_ref: (T,) reference speed of the PI speed controller [m/s].
      speed_control: (T,) weight of the speed controller's torque, in [0, 1];
        its torque is split equally and added to ``torque``.
      path_follow: (T,) weight of the pure-pursuit steering, in [0, 1]; it is
        added to ``steer``.
      path: (P, 2) reference path (X, Y) [m], P >= 2, points spaced
        ``path_ds`` along the path, starting near the initial position.
      path_ds: () spacing of the path points [m], > 0.
      v0: () initial speed [m/s] (the car starts at the origin heading
        along X, wheels rolling freely, loads static).
      dt: time step of the grid [s] (static).
    """

    steer: jax.Array
    torque: jax.Array
    brake: jax.Array
    mu: jax.Array
    slope: jax.Array
    v_ref: jax.Array
    speed_control: jax.Array
    path_follow: jax.Array
    path: jax.Array
    path_ds: jax.Array
    v0: jax.Array
    dt: float = dataclasses.field(metadata=dict(static=True), default=1e-3)

    @property
    def num_steps(self) -> int:
        """Number of time steps T."""
        return self.steer.shape[-1]

    @property
    def duration(self) -> float:
        """T dt [s]."""
        return self.num_steps * self.dt

    def time(self):
        """The grid t_k = k dt, (T,) [s]."""
        return jnp.arange(self.num_steps) * self.dt


SIGNALS = ("steer", "torque", "brake", "mu", "slope", "v_ref", "speed_control", "path_follow")
_PER_WHEEL = ("torque", "brake", "mu")


def make_maneuver(
    num_steps: int,
    dt: float,
    *,
    steer=0.0,
    torque=0.0,
    brake=0.0,
    mu=0.9,
    slope=0.0,
    v_ref=0.0,
    speed_control=0.0,
    path_follow=0.0,
    path=None,
    path_ds=1.0,
    v0=0.0,
    dtype=None,
) -> Maneuver:
    """Build a :class:`Maneuver`, broadcasting scalars and per-step signals.

    Each signal may be a scalar (constant), a (T,) array, or for per-wheel
    signals a (4,) or (T, 4) array. ``path`` defaults to a straight line
    along X.
    """
    if dtype is None:
        dtype = jnp.asarray(0.0).dtype
    values = dict(
        steer=steer, torque=torque, brake=brake, mu=mu, slope=slope, v_ref=v_ref,
        speed_control=speed_control, path_follow=path_follow,
    )
    out = {}
    for name, value in values.items():
        arr = jnp.asarray(value, dtype=dtype)
        if name in _PER_WHEEL:
            if arr.ndim == 1 and arr.shape[0] == num_steps and num_steps != 4:
                arr = arr[:, None]
            target = (num_steps, 4)
        else:
            target = (num_steps,)
        try:
            out[name] = jnp.broadcast_to(arr, target)
        except ValueError:
            raise ValueError(
                f"{name}: cannot broadcast shape {arr.shape} to {target}"
            ) from None
    if path is None:
        path = jnp.array([[0.0, 0.0], [1.0, 0.0]]) * 1e4
        path_ds = 1e4
    return Maneuver(
        **out,
        path=jnp.asarray(path, dtype=dtype),
        path_ds=jnp.asarray(path_ds, dtype=dtype),
        v0=jnp.asarray(v0, dtype=dtype),
        dt=float(dt),
    )


_CHECKED = SIGNALS + ("path", "path_ds", "v0")
_RANGES = dict(brake=(0.0, None), mu=(0.0, None), speed_control=(0.0, 1.0), path_follow=(0.0, 1.0))
#: Manoeuvres of more numbers than this held in JAX arrays are checked where
#: they lie (:func:`_device_flags`); smaller ones on the host.
DEVICE_CHECK_SIZE = 2**22


@jax.jit
def _invalid_flags(fields):
    """One flag per check of :func:`validate_maneuver`: True where it fails."""
    # Plain sums, minima and maxima of the arrays themselves: XLA's CPU
    # backend runs those about ten times as fast as a reduction of anything
    # computed from them (jnp.all(jnp.isfinite(x)), or max |x|: 0.06 s
    # against 0.006 s for 200 MB). A sum is finite only if every term is
    # (one that overflows only sends the check to the host).
    flags = [~jnp.isfinite(jnp.sum(fields[name])) for name in _CHECKED]
    for name, (lo, hi) in _RANGES.items():
        x = fields[name]
        flags.append((jnp.min(x) < lo) | ((jnp.max(x) > hi) if hi is not None else False))
    flags.append(jnp.min(fields["path_ds"]) <= 0)
    return jnp.stack(flags)


def _spans_processes(x) -> bool:
    """Whether ``x`` is a JAX array with shards on other processes' devices
    (after ``jax.distributed.initialize()``), so that this process cannot
    copy it whole to the host."""
    return isinstance(x, jax.Array) and not x.is_fully_addressable


def _device_flags(maneuver):
    """The flags of :func:`_invalid_flags` (a numpy bool array, True where a
    check fails), computed where the arrays lie, for manoeuvres of JAX
    arrays of more than :data:`DEVICE_CHECK_SIZE` numbers or spread over
    several processes; None where not tried (the host checks then run, and
    name the field and the index where a check fails).

    Copying a large batch to the host for the checks cost a fifth of the
    time of simulating it (0.41 s for 1270 ten-second manoeuvres, sharded
    over 2 CPU devices, against about 2 s for their rollout). Every process
    computes the same (replicated) flags: all of them pass, or all go on
    to the host checks and raise.
    """
    fields = {name: getattr(maneuver, name) for name in _CHECKED}
    if not any(_spans_processes(x) for x in fields.values()):
        if not all(isinstance(x, jax.Array) for x in fields.values()):
            return None
        if sum(x.size for x in fields.values()) <= DEVICE_CHECK_SIZE:
            return None
    return np.asarray(_invalid_flags(fields))


def _host_parts(x):
    """``(offset, numpy array)`` pairs that cover what this process holds of
    ``x``: the whole array, or for an array spread over several processes
    its local shards with their offsets into the global array."""
    if not _spans_processes(x):
        value = np.asarray(x)
        return [((0,) * value.ndim, value)]
    parts = []
    for shard in x.addressable_shards:
        offset = tuple(0 if sl.start is None else sl.start for sl in shard.index)
        offset += (0,) * (x.ndim - len(offset))
        parts.append((offset, np.asarray(shard.data)))
    return parts


def _first_bad(x, bad_of):
    """(global index, value) of the first element of ``x`` where ``bad_of``
    is True among what this process holds; None if none is here."""
    for offset, value in _host_parts(x):
        bad = bad_of(value)
        if bad.any():
            local = np.argwhere(bad)[0]
            return tuple(int(i + o) for i, o in zip(local, offset, strict=True)), value[tuple(local)]
    return None


def _out_of_range(value, *, lo, hi):
    return (value < lo) | ((value > hi) if hi is not None else False)


_ELSEWHERE = "in a part of the batch held by another process"


def validate_maneuver(maneuver: Maneuver, *, batched: bool | None = None) -> None:
    """Raise a clear error if a manoeuvre is malformed; call before jit.

    Checks the type, every signal's shape (time axis, wheel axis, optional
    batch axis), finiteness, and ranges (brake >= 0, mu >= 0, weights in
    [0, 1], path_ds > 0, dt > 0). Traced values are skipped. A manoeuvre of
    JAX arrays with more than :data:`DEVICE_CHECK_SIZE` numbers is checked
    where it lies first (sums, minima and maxima); it is copied to the host
    only when that check fails, to name the field and the index.

    Args:
      maneuver: the manoeuvre.
      batched: whether a leading batch axis is expected; ``None`` accepts
        either, judged from ``steer``.

    Raises:
      TypeError: if ``maneuver`` is not a :class:`Maneuver`.
      ValueError: naming the field and the problem.
    """
    if not isinstance(maneuver, Maneuver):
        raise TypeError(f"maneuver: expected evjax.Maneuver, got {type(maneuver).__name__}")
    if not (isinstance(maneuver.dt, float) and maneuver.dt > 0 and np.isfinite(maneuver.dt)):
        raise ValueError(f"maneuver.dt: must be a positive finite float, got {maneuver.dt!r}")
    steer_ndim = jnp.ndim(maneuver.steer)
    if batched is None:
        batched = steer_ndim == 2
    lead = 1 if batched else 0
    if steer_ndim != 1 + lead:
        raise ValueError(
            f"maneuver.steer: expected {1 + lead} dimensions "
            f"({'batch, ' if batched else ''}time), got shape {jnp.shape(maneuver.steer)}"
        )
    batch = tuple(jnp.shape(maneuver.steer)[:lead])
    t = jnp.shape(maneuver.steer)[lead]
    if t < 1:
        raise ValueError("maneuver.steer: the manoeuvre has no time steps")
    for name in SIGNALS:
        shape = tuple(jnp.shape(getattr(maneuver, name)))
        want = batch + ((t, 4) if name in _PER_WHEEL else (t,))
        if shape != want:
            raise ValueError(f"maneuver.{name}: expected shape {want}, got {shape}")
    pshape = tuple(jnp.shape(maneuver.path))
    if len(pshape) != lead + 2 or pshape[:lead] != batch or pshape[-1] != 2 or pshape[-2] < 2:
        raise ValueError(f"maneuver.path: expected shape {batch + ('P', 2)} with P >= 2, got {pshape}")
    for name in ("path_ds", "v0"):
        shape = tuple(jnp.shape(getattr(maneuver, name)))
        if shape != batch:
            raise ValueError(f"maneuver.{name}: expected shape {batch}, got {shape}")
    leaves = jax.tree_util.tree_leaves(maneuver)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return
    flags = _device_flags(maneuver)
    if flags is not None and not flags.any():
        return
    # An array spread over several processes: each process looks at its own
    # shards; the device flags have told every process that some check
    # fails, so all of them raise, naming the index where it is theirs.
    spread = any(_spans_processes(x) for x in leaves)
    for k, name in enumerate(_CHECKED):
        found = _first_bad(getattr(maneuver, name), lambda v: ~np.isfinite(v))
        if found is not None:
            raise ValueError(f"maneuver.{name}: NaN or inf at index {found[0]}")
        if spread and flags[k]:
            raise ValueError(f"maneuver.{name}: NaN or inf {_ELSEWHERE}")
    for k, (name, (lo, hi)) in enumerate(_RANGES.items(), start=len(_CHECKED)):
        rng = f">= {lo:g}" if hi is None else f"in [{lo:g}, {hi:g}]"
        found = _first_bad(getattr(maneuver, name), functools.partial(_out_of_range, lo=lo, hi=hi))
        if found is not None:
            raise ValueError(f"maneuver.{name}: must be {rng}, got {found[1]!r} at index {found[0]}")
        if spread and flags[k]:
            raise ValueError(f"maneuver.{name}: must be {rng}, not so {_ELSEWHERE}")
    found = _first_bad(maneuver.path_ds, lambda v: v <= 0)
    if found is not None:
        raise ValueError(f"maneuver.path_ds: must be > 0, got {found[1]!r} at index {found[0]}")
    if spread and flags[-1]:
        raise ValueError(f"maneuver.path_ds: must be > 0, not so {_ELSEWHERE}")


def stack(maneuvers: Sequence[Maneuver]) -> Maneuver:
    """Stack same-shape manoeuvres into a batch (a new leading axis).

    Args:
      maneuvers: a non-empty sequence of unbatched manoeuvres with the same
        ``dt``, number of steps and path length.

    Returns:
      A :class:`~evjax.maneuvers.signals.Maneuver` with a leading axis of
      ``len(maneuvers)``.

    Raises:
      ValueError: empty sequence, or naming the field whose shape or dt
        differs.
      TypeError: if an element is not a Maneuver.
    """
    maneuvers = list(maneuvers)
    if not maneuvers:
        raise ValueError("maneuvers: need at least one manoeuvre to stack")
    for j, m in enumerate(maneuvers):
        if not isinstance(m, Maneuver):
            raise TypeError(f"maneuvers[{j}]: expected evjax.Maneuver, got {type(m).__name__}")
    first = maneuvers[0]
    for j, m in enumerate(maneuvers[1:], start=1):
        if m.dt != first.dt:
            raise ValueError(f"maneuvers[{j}].dt: {m.dt!r} differs from maneuvers[0].dt={first.dt!r}")
        for name in SIGNALS + ("path", "path_ds", "v0"):
            a, b = jnp.shape(getattr(m, name)), jnp.shape(getattr(first, name))
            if a != b:
                raise ValueError(f"maneuvers[{j}].{name}: shape {a} differs from maneuvers[0]'s {b}")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *maneuvers)
