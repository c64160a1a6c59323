"""Parameter sweeps and Monte Carlo: many parameter sets of one car in one batched rollout.

A *member* is one parameter set: the base car with some values replaced.
A grid sweep (:func:`grid_sets`) takes every combination of the values of
its :class:`SweepSpec` options (cartesian product, the first varying
slowest); a Monte Carlo set (:func:`monte_carlo_sets`) draws N members
from the distributions of its :class:`VarySpec` options. Either way the
result is a :class:`ParameterSets`: the members' values as a table and the
members as one :class:`~evjax.params.Params` whose leaves have a leading
axis B, which :func:`run_sweep` simulates in chunks of one shape with
:func:`evjax.simulate_batch` (``batched_params=True``).

Parameter names (:func:`resolve`): the vehicle-file keys
(:mod:`evjax.vehicle_file`), bare where only one group has them (``m``,
``h``, ``jz``, ``lf``, ``kp``) or group-qualified (``vehicle.m``,
``drive.n_max``); ``cx``, ``cy`` (or ``tire.cx``, ``tire.cy``) set both
axles to the value, ``cx_front``, ``cx_rear``, ``cy_front``, ``cy_rear``
one axle (the names of :data:`identification.fit.PARAMETERS`); and two
road names, which are signals of the manoeuvre rather than parameters:
``mu`` replaces the manoeuvre's friction by the constant value under every
wheel at every step (refused for a manoeuvre whose friction varies over
time or between wheels, since that would erase what the manoeuvre tests),
and ``mu_scale`` multiplies the manoeuvre's own friction.

Every value is in SI units (the units of :data:`evjax.vehicle_file.UNITS`);
per-axle tire leaves are ordered (front, rear). Every member is checked
against the physical ranges of :func:`evjax.validate_params` before
anything compiles: a value outside them is an error naming the parameter,
the member and the value, never clipped.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evjax.maneuvers.signals import Maneuver
from evjax.params import Params, validate_params
from evjax.simulator import SimConfig, simulate_batch
from evjax.summary import SUMMARY_FIELDS
from evjax.trajectory import TRAJECTORY_FIELDS
from evjax.vehicle_file import UNITS

#: The road names: signals of the manoeuvre, not leaves of Params.
ROAD_NAMES = ("mu", "mu_scale")
#: Per-axle tire leaves and their one-axle names (identification.fit's).
_PER_AXLE = ("cx", "cy")
_AXLES = {"front": 0, "rear": 1}
_GROUPS = ("vehicle", "tire", "drive", "driver", "motor")
# Short units for the table's header where UNITS's text is a sentence.
_SHORT_UNITS = {("tire", "cx"): "N", ("tire", "cy"): "N/rad"}


class SweepError(ValueError):
    """A bad sweep or Monte Carlo specification; ``spec`` is the text of the
    option to blame (or None where no single one is)."""

    def __init__(self, message: str, spec: str | None = None):
        super().__init__(message)
        self.spec = spec


class Target(NamedTuple):
    """Where a parameter name points.

    Attributes:
      name: the name as given.
      group: ``vehicle``, ``tire``, ``drive``, ``driver``, ``motor`` or ``road``.
      field: the leaf (``cy``) or the road name (``mu``, ``mu_scale``).
      index: the axle (0 front, 1 rear) of a per-axle leaf; None: all of it.
      unit: the SI unit, for the table's header.
    """

    name: str
    group: str
    field: str
    index: int | None
    unit: str


class SweepSpec(NamedTuple):
    """``NAME=LO:HI:N`` (N evenly spaced values, both ends included) or ``NAME=V1,V2,...``."""

    name: str
    values: tuple[float, ...]
    text: str


class VarySpec(NamedTuple):
    """A Monte Carlo distribution: ``NAME=SD`` (normal, SD in SI units about the
    car's value), ``NAME=P%`` (normal, SD P % of the car's value) or
    ``NAME=LO:HI`` (uniform).

    Attributes:
      name: the parameter.
      kind: ``"sd"``, ``"relative"`` or ``"uniform"``.
      a: the SD [SI], the relative SD [-] (5 % is 0.05), or LO.
      b: HI for ``"uniform"``, else None.
      text: the spec as given.
    """

    name: str
    kind: str
    a: float
    b: float | None
    text: str


@dataclasses.dataclass(frozen=True)
class ParameterSets:
    """The members of a sweep or a Monte Carlo set.

    Attributes:
      specs: the :class:`SweepSpec` or :class:`VarySpec` options, in order.
      targets: one :class:`Target` per spec.
      values: (B, S) float64, member b's value of spec s, rounded to the
        dtype it is simulated in (what the member's run used, exactly).
      params: the members, every leaf with a leading axis B (numpy arrays).
      mu: (B,) the constant road friction of each member, or None.
      mu_scale: (B,) the factor on the manoeuvre's friction, or None.
      shape: the grid's shape (one length per spec) of a sweep; None for
        Monte Carlo.
      seed: the Monte Carlo seed; None for a sweep.
    """

    specs: tuple
    targets: tuple[Target, ...]
    values: np.ndarray
    params: Params
    mu: np.ndarray | None = None
    mu_scale: np.ndarray | None = None
    shape: tuple[int, ...] | None = None
    seed: int | None = None

    @property
    def size(self) -> int:
        """The number of members B."""
        return self.values.shape[0]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.targets)

    @property
    def units(self) -> tuple[str, ...]:
        return tuple(t.unit for t in self.targets)

    def member(self, i: int) -> Params:
        """Member ``i``'s parameters (unbatched, JAX arrays)."""
        return jax.tree_util.tree_map(lambda a: jnp.asarray(a[i]), self.params)


# ----------------------------------------------------------------------------
# Names


def _groups(params: Params) -> dict:
    return {g: getattr(params, g) for g in _GROUPS if getattr(params, g) is not None}


def _unit(group: str, field: str) -> str:
    if (group, field) in _SHORT_UNITS:
        return _SHORT_UNITS[(group, field)]
    return UNITS.get(group, {}).get(field, "-").split(" (")[0].split(",")[0]


def parameter_names(params: Params) -> list[str]:
    """The names :func:`resolve` accepts for ``params`` (bare ones where unique,
    the one-axle names, the road names; every ``group.key`` is accepted too)."""
    owners: dict[str, list[str]] = {}
    for group, obj in _groups(params).items():
        for field in type(obj)._fields:
            owners.setdefault(field, []).append(group)
    names = []
    for field, groups in owners.items():
        names += [field] if len(groups) == 1 else [f"{g}.{field}" for g in groups]
    names += [f"{f}_{axle}" for f in _PER_AXLE for axle in _AXLES]
    return names + list(ROAD_NAMES)


def resolve(name: str, params: Params) -> Target:
    """Where ``name`` points in ``params`` (see the module docstring for the names).

    Raises:
      SweepError: an unknown or ambiguous name, listing the valid ones.
    """
    groups = _groups(params)
    if name in ROAD_NAMES:
        return Target(name, "road", name, None, "-")
    group, _, field = name.rpartition(".")
    index = None
    base, _, axle = field.rpartition("_")
    if base in _PER_AXLE and axle in _AXLES and group in ("", "tire"):
        group, field, index = "tire", base, _AXLES[axle]
    if group:
        if group in groups and field in type(groups[group])._fields:
            return Target(name, group, field, index, _unit(group, field))
    else:
        owners = [g for g, obj in groups.items() if field in type(obj)._fields]
        if len(owners) == 1:
            return Target(name, owners[0], field, index, _unit(owners[0], field))
        if len(owners) > 1:
            raise SweepError(f"{name}: ambiguous; write {' or '.join(f'{g}.{field}' for g in owners)}")
    raise SweepError(
        f"{name}: unknown parameter; expected one of {', '.join(parameter_names(params))} "
        "(or group.key: vehicle.m, tire.cy, driver.kp, ...)"
    )


# ----------------------------------------------------------------------------
# Specifications


def _split(text: str) -> tuple[str, str]:
    name, eq, rhs = text.partition("=")
    name, rhs = name.strip(), rhs.strip()
    if not eq or not name or not rhs:
        raise SweepError(f"{text!r}: expected NAME=VALUE (e.g. m=1500:1700:5)", text)
    return name, rhs


def _float(word: str, what: str, text: str) -> float:
    try:
        value = float(word)
    except ValueError:
        raise SweepError(f"{what}: expected a number, got {word.strip()!r}", text) from None
    if not math.isfinite(value):
        raise SweepError(f"{what}: must be finite, got {word.strip()!r}", text)
    return value


def parse_sweep(text: str) -> SweepSpec:
    """Parse ``NAME=LO:HI:N`` or ``NAME=V1,V2,...`` (names are checked by :func:`grid_sets`).

    ``LO:HI:N`` gives N >= 1 evenly spaced values from LO to HI, both
    included (``numpy.linspace``); N = 1 needs LO = HI.

    Raises:
      SweepError: naming the problem.
    """
    name, rhs = _split(text)
    if ":" in rhs:
        parts = rhs.split(":")
        if len(parts) != 3:
            raise SweepError(f"{rhs!r}: expected LO:HI:N (e.g. 40e3:70e3:16) or V1,V2,...", text)
        lo, hi = _float(parts[0], "LO", text), _float(parts[1], "HI", text)
        try:
            n = int(parts[2])
        except ValueError:
            raise SweepError(f"N: expected an integer, got {parts[2].strip()!r}", text) from None
        if n < 1:
            raise SweepError(f"N: must be >= 1, got {n}", text)
        if n == 1 and lo != hi:
            raise SweepError(f"N = 1 with LO {lo:g} != HI {hi:g}: give one value as {name}={lo:g}", text)
        values = tuple(float(v) for v in np.linspace(lo, hi, n))
    else:
        values = tuple(_float(w, "value", text) for w in rhs.split(","))
    return SweepSpec(name, values, text)


def parse_vary(text: str) -> VarySpec:
    """Parse ``NAME=SD``, ``NAME=P%`` or ``NAME=LO:HI`` (see :class:`VarySpec`).

    Raises:
      SweepError: naming the problem (SD, P <= 0; LO >= HI; malformed).
    """
    name, rhs = _split(text)
    if ":" in rhs:
        parts = rhs.split(":")
        if len(parts) != 2:
            raise SweepError(f"{rhs!r}: expected SD, P% or LO:HI", text)
        lo, hi = _float(parts[0], "LO", text), _float(parts[1], "HI", text)
        if not lo < hi:
            raise SweepError(f"LO:HI: needs LO < HI, got {lo:g}:{hi:g}", text)
        return VarySpec(name, "uniform", lo, hi, text)
    if rhs.endswith("%"):
        p = _float(rhs[:-1], "P%", text)
        if not p > 0:
            raise SweepError(f"P%: must be > 0, got {rhs}", text)
        return VarySpec(name, "relative", p / 100.0, None, text)
    sd = _float(rhs, "SD", text)
    if not sd > 0:
        raise SweepError(f"SD: must be > 0, got {rhs}", text)
    return VarySpec(name, "sd", sd, None, text)


def _targets(params: Params, specs) -> tuple[Target, ...]:
    """Resolve every spec's name; refuse two specs that set the same value."""
    targets, seen = [], {}
    for spec in specs:
        try:
            t = resolve(spec.name, params)
        except SweepError as exc:
            raise SweepError(str(exc), spec.text) from None
        if t.group == "road":
            cells = {("road", "mu")}  # mu and mu_scale both set the friction
        elif t.field in _PER_AXLE:
            cells = {(t.group, t.field, i) for i in ((0, 1) if t.index is None else (t.index,))}
        else:
            cells = {(t.group, t.field)}
        for cell in cells:
            if cell in seen:
                what = "given twice" if seen[cell] == spec.name else f"sets what {seen[cell]} already sets"
                raise SweepError(f"{spec.name}: {what}; give each parameter once", spec.text)
        seen.update({cell: spec.name for cell in cells})
        targets.append(t)
    return tuple(targets)


def _maneuver_mu(maneuver: Maneuver | None, spec) -> float | None:
    """The manoeuvre's constant friction; refuse ``mu`` for one whose friction varies."""
    if maneuver is None:
        return None
    mu = np.asarray(maneuver.mu)
    if mu.ndim != 2:
        raise SweepError("mu: needs one (unbatched) manoeuvre", spec.text)
    if np.any(mu != mu.flat[0]):
        raise SweepError(
            f"mu: the manoeuvre's friction varies over time or between wheels ({mu.min():g} to "
            f"{mu.max():g}); one constant mu would replace it: use mu_scale=... to scale its own friction",
            spec.text,
        )
    return float(mu.flat[0])


# ----------------------------------------------------------------------------
# Members


def _build(params, specs, targets, columns, *, shape, seed, what) -> ParameterSets:
    """The members whose spec s has the values ``columns[s]`` ((B,) float64), checked.

    ``what`` is the advice appended to a range error (Monte Carlo: a smaller spread).
    """
    host = jax.tree_util.tree_map(np.asarray, params)
    b = len(columns[0]) if columns else 1
    groups = {g: dict(getattr(host, g)._asdict()) for g in _GROUPS if getattr(host, g) is not None}
    road: dict[str, np.ndarray] = {}
    values = np.empty((b, len(targets)), np.float64)
    changed = set()
    for s, (t, col) in enumerate(zip(targets, columns, strict=True)):
        if t.group == "road":
            col = np.asarray(col).astype(host.vehicle.m.dtype)
            bad = np.flatnonzero(~(col >= 0))
            if len(bad):
                i = int(bad[0])
                raise SweepError(
                    f"member {i}: {t.name} = {col[i]:g} is outside the physical range (must be >= 0){what}",
                    specs[s].text,
                )
            road[t.field] = col
            values[:, s] = col
            continue
        leaf = groups[t.group][t.field]
        if (t.group, t.field) not in changed:
            leaf = np.array(np.broadcast_to(leaf, (b,) + leaf.shape))
            changed.add((t.group, t.field))
        col = np.asarray(col).astype(leaf.dtype)
        if t.index is None and leaf.ndim == 2:
            leaf[:, :] = col[:, None]
        elif t.index is None:
            leaf[:] = col
        else:
            leaf[:, t.index] = col
        groups[t.group][t.field] = leaf
        values[:, s] = col
    for g, fields in groups.items():
        for f, leaf in fields.items():
            if (g, f) not in changed:
                fields[f] = np.broadcast_to(leaf, (b,) + np.shape(leaf))
    batched = host._replace(**{g: type(getattr(host, g))(**fields) for g, fields in groups.items()})
    # Every member, before anything compiles: simulate_batch checks only the
    # first and the last.
    for i in range(b):
        member = jax.tree_util.tree_map(lambda a, i=i: a[i], batched)
        try:
            validate_params(member)
        except ValueError as exc:
            field = str(exc).split(":")[0]
            blame = next((s for s, t in enumerate(targets) if f"{t.group}.{t.field}" == field), None)
            if blame is None:
                setting = ", ".join(f"{t.name} = {values[i, s]:g}" for s, t in enumerate(targets))
                raise SweepError(f"member {i} ({setting}): {exc}{what}") from None
            t = targets[blame]
            raise SweepError(
                f"member {i}: {t.name} = {values[i, blame]:g} {t.unit} is outside the physical range "
                f"({exc}){what}",
                specs[blame].text,
            ) from None
    return ParameterSets(
        specs=tuple(specs),
        targets=targets,
        values=values,
        params=batched,
        mu=road.get("mu"),
        mu_scale=road.get("mu_scale"),
        shape=shape,
        seed=seed,
    )


def grid_sets(
    params: Params, specs: Sequence[SweepSpec], *, maneuver: Maneuver | None = None
) -> ParameterSets:
    """The full grid of ``specs`` over the base car ``params``.

    Member b is the cartesian product's b-th combination, the first spec
    varying slowest (``numpy.meshgrid(..., indexing="ij")`` flattened in C
    order), so ``values.reshape(shape + (S,))`` is the grid.

    Args:
      params: the base car (unbatched).
      specs: one :class:`SweepSpec` per swept parameter, at least one.
      maneuver: the (unbatched) manoeuvre, needed to refuse ``mu`` where
        its friction varies; without it that check waits for
        :func:`run_sweep`.

    Raises:
      SweepError: an unknown name, a name given twice, ``mu`` on a
        manoeuvre of varying friction, a member outside the physical range.
    """
    specs = tuple(specs)
    if not specs:
        raise SweepError("needs at least one swept parameter")
    targets = _targets(params, specs)
    for spec, t in zip(specs, targets, strict=True):
        if t.field == "mu":
            _maneuver_mu(maneuver, spec)
    axes = np.meshgrid(*[np.asarray(s.values, np.float64) for s in specs], indexing="ij")
    columns = [a.reshape(-1) for a in axes]
    shape = tuple(len(s.values) for s in specs)
    return _build(params, specs, targets, columns, shape=shape, seed=None, what="")


def _base_value(params: Params, t: Target, spec, maneuver) -> float:
    if t.group == "road":
        if t.field == "mu_scale":
            return 1.0
        if maneuver is None:
            raise SweepError("mu: needs the manoeuvre (its friction is the value varied about)", spec.text)
        return _maneuver_mu(maneuver, spec)
    value = np.asarray(getattr(getattr(params, t.group), t.field), np.float64)
    if t.index is not None:
        return float(value[t.index])
    if value.ndim and np.any(value != value.flat[0]):
        raise SweepError(
            f"{spec.name}: the car's front and rear values differ ({value.tolist()}); "
            f"vary {t.field}_front and {t.field}_rear",
            spec.text,
        )
    return float(value.flat[0])


def monte_carlo_sets(
    params: Params, specs: Sequence[VarySpec], n: int, seed: int, *, maneuver: Maneuver | None = None
) -> ParameterSets:
    """``n`` members drawn about the base car ``params``.

    Member i's value of spec s is drawn from ``fold_in(fold_in(PRNGKey(seed),
    s), i)`` (``jax.random``), so it depends on the seed, the spec's position
    and i, not on ``n``: ``n = 10`` gives the first ten members of
    ``n = 1000``. ``NAME=SD`` draws base + SD z, ``NAME=P%`` base (1 + P/100 z),
    z standard normal; ``NAME=LO:HI`` LO + (HI - LO) u, u uniform on [0, 1).
    A both-axle name (``cy``) sets both axles to one draw.

    Args:
      params: the base car (unbatched).
      specs: one :class:`VarySpec` per varied parameter, at least one.
      n: the number of members, >= 1.
      seed: the seed (any int).
      maneuver: the (unbatched) manoeuvre; needed to vary ``mu`` (its
        friction is the base value) and to refuse it where that varies.

    Raises:
      SweepError: as :func:`grid_sets`, and a draw outside the physical
        range, naming the parameter, the member and the value (a draw is
        never clipped: the distribution asked for would not be the one run).
    """
    specs = tuple(specs)
    if not specs:
        raise SweepError("needs at least one varied parameter")
    if not (isinstance(n, int) and n >= 1):
        raise SweepError(f"n: must be an int >= 1, got {n!r}")
    targets = _targets(params, specs)
    key = jax.random.PRNGKey(seed)
    members = jnp.arange(n)
    columns = []
    for s, (spec, t) in enumerate(zip(specs, targets, strict=True)):
        keys = jax.vmap(jax.random.fold_in, (None, 0))(jax.random.fold_in(key, s), members)
        if spec.kind == "uniform":
            u = np.asarray(jax.vmap(jax.random.uniform)(keys), np.float64)
            if t.field == "mu":
                _maneuver_mu(maneuver, spec)
            columns.append(spec.a + (spec.b - spec.a) * u)
            continue
        base = _base_value(params, t, spec, maneuver)
        z = np.asarray(jax.vmap(jax.random.normal)(keys), np.float64)
        sd = spec.a if spec.kind == "sd" else spec.a * abs(base)
        columns.append(base + sd * z)
    return _build(params, specs, targets, columns, shape=None, seed=seed, what="; draw with a smaller spread")


# ----------------------------------------------------------------------------
# Running


class SweepResult(NamedTuple):
    """What :func:`run_sweep` returns.

    Attributes:
      summary: ``{name: (B,) numpy array}`` for :data:`evjax.summary.SUMMARY_FIELDS`
        (peaks over every step, final speed of the final state).
      trajectory: ``{field: (B, T, ...) numpy array}`` of the kept samples, or None.
      chunk: members per chunk; chunks: how many.
      steps, samples: time steps and kept samples per member.
      chunk_s: wall time of each chunk [s] (the first includes compilation).
      sim_s: total wall time [s].
    """

    summary: dict
    trajectory: dict | None
    chunk: int
    chunks: int
    steps: int
    samples: int
    chunk_s: list
    sim_s: float


def member_maneuvers(maneuver: Maneuver, sets: ParameterSets, index) -> Maneuver:
    """The manoeuvres of the members ``index`` ((K,) ints): ``maneuver`` for each,
    its friction replaced by ``sets.mu`` or scaled by ``sets.mu_scale``."""
    index = np.asarray(index)
    k = len(index)
    batched = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (k,) + jnp.shape(a)), maneuver)
    mu = batched.mu
    if sets.mu is not None:
        mu = jnp.broadcast_to(jnp.asarray(sets.mu[index], mu.dtype)[:, None, None], mu.shape)
    elif sets.mu_scale is not None:
        mu = mu * jnp.asarray(sets.mu_scale[index], mu.dtype)[:, None, None]
    return dataclasses.replace(batched, mu=mu)


_DEFAULT_CONFIG = SimConfig()


def run_sweep(
    params: Params,
    maneuver: Maneuver,
    sets: ParameterSets,
    config: SimConfig = _DEFAULT_CONFIG,
    *,
    chunk: int | None = None,
    memory_budget: float = 2 * 2**30,
    trajectory: bool = True,
    progress: Callable[[int, int, float, list], None] | None = None,
) -> SweepResult:
    """Simulate every member of ``sets`` on ``maneuver``, in chunks of one shape.

    Each chunk is one :func:`evjax.simulate_batch` call with
    ``batched_params=True, summary=True``, split over every device
    (:func:`evjax.parallel.shard_batch`). The last chunk is padded to full
    size by repeating the last member and trimmed, so the rollout compiles
    once. Trajectories are gathered on the host (B members of the kept
    samples; ``--stride`` keeps that small).

    Args:
      params: the base car (the members' values are in ``sets``; used for
        the dtype and to check that ``sets`` was made for this car's structure).
      maneuver: one unbatched manoeuvre, the same for every member but
        for its friction (``sets.mu``, ``sets.mu_scale``).
      sets: from :func:`grid_sets` or :func:`monte_carlo_sets`.
      config: static simulator configuration.
      chunk: members per chunk (rounded up to a multiple of the device
        count); default the most ``memory_budget`` allows
        (:func:`evjax.runner.plan_chunk`).
      memory_budget: bytes one chunk may use.
      trajectory: also return the trajectories; False keeps the statistics only.
      progress: called after each chunk as ``progress(done, B, elapsed, chunk_s)``.

    Raises:
      SweepError: ``mu`` on a manoeuvre whose friction varies.
      ValueError: from :func:`evjax.runner.plan_chunk` and :func:`evjax.simulate_batch`.
    """
    from evjax.parallel import batch_multiple, shard_batch
    from evjax.runner import plan_chunk

    if jax.tree_util.tree_structure(params) != jax.tree_util.tree_structure(sets.params):
        raise ValueError("sets: made for parameters of another structure (tire model, motor) than params")
    for spec, t in zip(sets.specs, sets.targets, strict=True):
        if t.field == "mu":
            _maneuver_mu(maneuver, spec)
    n = sets.size
    devices = batch_multiple()
    steps = maneuver.num_steps
    if steps % config.output_stride:
        raise ValueError(f"config.output_stride: {config.output_stride} does not divide the {steps} steps")
    samples = steps // config.output_stride
    itemsize = np.dtype(params.vehicle.m.dtype).itemsize
    if chunk is None:
        chunk = plan_chunk(
            n,
            steps,
            samples,
            itemsize=itemsize,
            memory_budget=memory_budget,
            devices=devices,
            trajectories=trajectory,
        )
    else:
        chunk = math.ceil(min(chunk, n) / devices) * devices
    n_chunks = math.ceil(n / chunk)

    def launch(c):
        index = np.minimum(np.arange(c * chunk, (c + 1) * chunk), n - 1)  # pad with the last member
        p = jax.tree_util.tree_map(lambda a: jnp.asarray(a[index]), sets.params)
        man = member_maneuvers(maneuver, sets, index)
        p, man = shard_batch((p, man))
        return simulate_batch(p, man, config, batched_params=True, summary=True, trajectory=trajectory)

    parts = {k: [] for k in SUMMARY_FIELDS}
    traj_parts = {f: [] for f in TRAJECTORY_FIELDS} if trajectory else None
    chunk_s: list[float] = []
    t0 = tc = time.perf_counter()
    pending = launch(0)
    done = 0
    for c in range(n_chunks):
        out = pending
        # Dispatch the next chunk before copying this one out.
        pending = launch(c + 1) if c + 1 < n_chunks else None
        keep = min(chunk, n - done)
        for k in SUMMARY_FIELDS:
            parts[k].append(np.asarray(out.summary[k])[:keep])
        if traj_parts is not None:
            for f in TRAJECTORY_FIELDS:
                traj_parts[f].append(np.asarray(getattr(out, f))[:keep])
        del out
        done += keep
        now = time.perf_counter()
        chunk_s.append(now - tc)
        tc = now
        if progress is not None:
            progress(done, n, now - t0, chunk_s)
    summary = {k: np.concatenate(v) for k, v in parts.items()}
    traj = None if traj_parts is None else {f: np.concatenate(v) for f, v in traj_parts.items()}
    return SweepResult(
        summary=summary,
        trajectory=traj,
        chunk=chunk,
        chunks=n_chunks,
        steps=steps,
        samples=samples,
        chunk_s=chunk_s,
        sim_s=time.perf_counter() - t0,
    )
