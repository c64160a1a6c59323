"""Measured data: the one log type, and its file format (reading, validating, writing).

:class:`Log` is every measured log of evjax: what the sensor model
(:func:`evjax.estimation.sensors.measure`) returns, what the estimators
take, what the fitter and the tuner read. It is a JAX pytree of its
signals, so jitted and vmapped code takes it whole.

In a file, a log is a table of signals on one uniform time grid, one row per sample,
in SI units, with the column names of :data:`LOG_COLUMNS` (the names and
the ``name [unit]`` header cells of :mod:`evjax.io`'s trajectory CSV; a
per-wheel signal ``f`` is the four columns ``f_FL, f_FR, f_RL, f_RR``):

=================================  =========  =====================================
column                             unit       meaning
=================================  =========  =====================================
``time``                           s          sample time, strictly increasing, uniform
``steer``                          rad        front road-wheel angle (> 0 turns left)
``wheel_speed_FL`` ... ``_RR``     rad/s      wheel angular speeds (> 0 rolling forward)
``torque_FL`` ... ``_RR``          N m        drive torque at each wheel (> 0 driving)
``yaw_rate``                       rad/s      yaw rate (> 0 turning left)
``ax``, ``ay``                     m/s^2      body-frame accelerations at the CG
``vx``, ``vy`` (optional)          m/s        body-frame CG velocity (e.g. from an INS)
=================================  =========  =====================================

A :class:`Log` may also carry a GNSS ground speed (``gnss_speed``,
``gnss_valid``; the sensor model's, not a file column).

Frames and signs are those of MODEL.md section 1 (ISO 8855 body frame at
the CG, x forward, y left; wheels FL, FR, RL, RR). ``time``, ``steer``,
``yaw_rate``, ``ax`` and ``ay`` are always required; the wheel speeds and
torques are required for a full fit and may be left out (all four of a
kind together) for a lateral-only fit, which then needs ``vx``.

Files: ``.csv`` (a header line of ``name [unit]`` cells, or bare names,
then one row per sample; empty cells and ``nan`` are missing values),
``.npz`` (one array per column under its name; a per-wheel signal may also
be one (T, 4) array under ``wheel_speed`` / ``torque``, as in
:mod:`evjax.io`), and ``.mat`` (one vector per column, through
``scipy.io``, when scipy is installed). Columns with other names are kept
in :attr:`Log.extra`, untouched.

Reading validates and explains (:class:`LogError`, a ``ValueError``, whose
message names the file, the column and the row): missing columns, columns
of different lengths, a time column that is not strictly increasing or
not uniform, missing values (NaN, inf, empty cells) and time gaps, and
values out of physical range that suggest a unit error (degrees for
radians, km/h for m/s, rpm for rad/s). Nothing is dropped or changed:
missing values and gaps are refused unless ``mask_missing=True``, which
keeps them as NaN and marks them in :attr:`Log.valid` (a gap becomes NaN
rows at the missing sample times), so that the fitter leaves exactly
those samples out.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from evjax.io import read_columns

WHEELS = ("FL", "FR", "RL", "RR")

#: The log's signals: ``(field, unit, per_wheel)`` in file order.
SIGNALS = (
    ("time", "s", False),
    ("steer", "rad", False),
    ("wheel_speed", "rad/s", True),
    ("torque", "N m", True),
    ("yaw_rate", "rad/s", False),
    ("ax", "m/s^2", False),
    ("ay", "m/s^2", False),
    ("vx", "m/s", False),
    ("vy", "m/s", False),
)
_UNITS = {name: unit for name, unit, _ in SIGNALS}
PER_WHEEL = tuple(name for name, _, wheel in SIGNALS if wheel)
REQUIRED = ("time", "steer", "yaw_rate", "ax", "ay")
OPTIONAL = ("vx", "vy")


def column_names(field: str) -> tuple[str, ...]:
    """The file columns of a log field: ``("wheel_speed_FL", ...)`` or ``(field,)``."""
    if field in PER_WHEEL:
        return tuple(f"{field}_{w}" for w in WHEELS)
    return (field,)


#: Every column of the format, ``(column name, SI unit)`` in file order.
LOG_COLUMNS = tuple((col, unit) for name, unit, _ in SIGNALS for col in column_names(name))
_COLUMN_UNIT = dict(LOG_COLUMNS)
_COLUMN_FIELD = {col: name for name, _, _ in SIGNALS for col in column_names(name)}

#: Largest plausible magnitude of each signal [SI], and the unit mistake a
#: larger value suggests. Road-wheel angles stay below about 0.6 rad (a
#: passenger car's lock); 1 rad is 57 deg. Yaw rates above 3 rad/s (172
#: deg/s) are beyond a spinning car's. 30 m/s^2 is 3 g. 100 m/s is 360 km/h.
#: 400 rad/s is 3800 rpm, a wheel of R = 0.3 m at 430 km/h. Wheel torques of
#: passenger cars stay below 10 kN m.
PHYSICAL_LIMITS = {
    "steer": (1.0, "more than 1 rad (57 deg) of road-wheel angle: degrees, or the steering-wheel angle?"),
    "yaw_rate": (3.0, "more than 3 rad/s (172 deg/s): deg/s instead of rad/s?"),
    "ax": (30.0, "more than 3 g: not m/s^2?"),
    "ay": (30.0, "more than 3 g: not m/s^2?"),
    "vx": (100.0, "more than 360 km/h: km/h instead of m/s?"),
    "vy": (30.0, "more than 108 km/h sideways: km/h instead of m/s?"),
    "wheel_speed": (400.0, "more than 400 rad/s (3800 rpm): rpm instead of rad/s?"),
    "torque": (1e4, "more than 10 kN m at a wheel: not N m?"),
}

# Relative tolerance on the time step: float32 time stamps of a 100 Hz log
# at t = 700 s carry 6e-5 s of rounding (0.6 % of a step); 2 % leaves room
# for that and still catches a missed or doubled sample.
_TIME_RTOL = 0.02


class LogError(ValueError):
    """A log that cannot be used as it is; the message names column and row."""


@dataclasses.dataclass(frozen=True, eq=False)
class Log:
    """One log: SI signals on one time grid (numpy arrays read from files, JAX
    arrays from the sensor model; a batch of logs adds a leading axis).

    A JAX pytree: the signals, ``valid`` and ``extra`` are its leaves,
    ``source`` and ``notes`` static metadata. The estimators take
    :meth:`arrays`, the signals alone, so that a log's name or extras never
    reach a compiled program.

    Attributes:
      time: (T,) sample times [s].
      steer: (T,) front road-wheel angle [rad].
      yaw_rate: (T,) yaw rate [rad/s].
      ax, ay: (T,) body accelerations at the CG [m/s^2].
      wheel_speed: (T, 4) wheel speeds [rad/s], or None.
      torque: (T, 4) drive torques at the wheels [N m], or None.
      vx, vy: (T,) body-frame CG velocity [m/s], or None (measured, e.g.
        by an INS: the references of the estimates, and the known speed of
        the lateral observer in a log without wheel speeds).
      gnss_speed: (T,) GNSS ground speed sqrt(vx^2 + vy^2) [m/s], held
        between fixes, or None.
      gnss_valid: (T,) 1.0 at the samples that bring a new GNSS fix, else
        0.0, or None.
      valid: ``{field: bool array}`` for the fields with missing values
        (NaN where False), only when read with ``mask_missing=True``;
        empty when every value is present.
      source: where the log came from (a path, or a description).
      extra: columns outside the format, as read.
      notes: what reading found and did (masked values, filled gaps).
    """

    time: np.ndarray
    steer: np.ndarray
    yaw_rate: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    wheel_speed: np.ndarray | None = None
    torque: np.ndarray | None = None
    vx: np.ndarray | None = None
    vy: np.ndarray | None = None
    gnss_speed: np.ndarray | None = None
    gnss_valid: np.ndarray | None = None
    valid: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)
    source: str = ""
    extra: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)
    notes: tuple[str, ...] = ()

    @property
    def num_samples(self) -> int:
        """Number of samples T."""
        return int(self.time.shape[0])

    @property
    def dt(self) -> float:
        """The sample period [s]: the mean time step, to 6 significant digits.

        (The mean, (t_last - t_first) / (T - 1), rather than the median: the
        steps of float32 time stamps alternate between two rounded values,
        e.g. 0.009979 and 0.010010 s at t = 500 s.)
        """
        return float(f"{(self.time[-1] - self.time[0]) / (self.num_samples - 1):.6g}")

    @property
    def duration(self) -> float:
        """T dt [s]."""
        return self.num_samples * self.dt

    @property
    def has_wheels(self) -> bool:
        """Whether the log has wheel speeds and torques (needed by the full fit)."""
        return self.wheel_speed is not None and self.torque is not None

    def fields(self) -> tuple[str, ...]:
        """The fields present, in :data:`SIGNALS` order."""
        return tuple(name for name, _, _ in SIGNALS if getattr(self, name) is not None)

    def valid_mask(self, field: str) -> np.ndarray:
        """Boolean mask of the present values of ``field`` (all True unless masked)."""
        value = getattr(self, field)
        if field in self.valid:
            return np.asarray(self.valid[field], bool)
        return np.ones(np.shape(value), bool)

    def slice(self, start: int = 0, stop: int | None = None) -> Log:
        """The samples ``start:stop`` as a new log (same source, noted)."""
        sl = slice(start, stop)
        cut = lambda a: None if a is None else np.asarray(a)[sl]  # noqa: E731
        values = {name: cut(getattr(self, name)) for name in SIGNAL_FIELDS}
        return dataclasses.replace(
            self, **values,
            valid={k: np.asarray(v)[sl] for k, v in self.valid.items()},
            extra={k: np.asarray(v)[sl] for k, v in self.extra.items()},
            notes=self.notes + (f"rows {start}:{stop if stop is not None else self.num_samples}",),
        )

    def window(self, start: float = 0.0, duration: float | None = None) -> Log:
        """The samples from ``start`` [s] after the first for ``duration`` [s]
        (default: to the end); the log itself when that is all of it.

        Raises:
          ValueError: naming ``start`` or ``duration``, for a window outside
            the log or shorter than two samples.
        """
        rel = np.asarray(self.time, np.float64) - float(self.time[0])
        half = 0.5 * rel[-1] / (len(rel) - 1)  # half the mean step (far above float32 time rounding)
        if not (np.isfinite(start) and 0.0 <= start < rel[-1]):
            raise ValueError(f"start: {start:g} s is outside the log's {rel[-1]:g} s")
        i0 = int(np.searchsorted(rel, start - half))
        if duration is None:
            i1 = len(rel)
        else:
            if not (np.isfinite(duration) and duration > 0):
                raise ValueError(f"duration: must be a positive number of seconds, got {duration!r}")
            if start + duration > rel[-1] + 2.0 * half:
                raise ValueError(
                    f"duration: {start:g} s + {duration:g} s runs past the log's end at {rel[-1]:g} s"
                )
            i1 = int(np.searchsorted(rel, start + duration - half))
        if i1 - i0 < 2:
            raise ValueError(f"duration: {duration!r} s keeps fewer than two samples")
        return self if (i0 == 0 and i1 == len(rel)) else self.slice(i0, i1)

    def replace(self, **changes) -> Log:
        """A copy with the fields ``changes`` replaced."""
        return dataclasses.replace(self, **changes)

    def arrays(self, dtype=None) -> Log:
        """The signals alone as JAX arrays of ``dtype`` (default: each
        array's own, as JAX takes it): no masks, extras, source or notes.
        What the jitted estimators take, so that a log's name or extras
        never key a compiled program."""
        cast = lambda x: None if x is None else jnp.asarray(x, dtype)  # noqa: E731
        return Log(**{name: cast(getattr(self, name)) for name in SIGNAL_FIELDS})

    def columns(self) -> dict[str, np.ndarray]:
        """The log as file columns ``{column name: (T,) array}`` (format columns, then extras)."""
        out = {}
        for name, _, wheel in SIGNALS:
            value = getattr(self, name)
            if value is None:
                continue
            if wheel:
                for i, col in enumerate(column_names(name)):
                    out[col] = np.asarray(value)[:, i]
            else:
                out[name] = np.asarray(value)
        out.update({k: np.asarray(v) for k, v in self.extra.items()})
        return out


#: The signal fields of a :class:`Log`: the file format's and the GNSS pair.
SIGNAL_FIELDS = tuple(name for name, _, _ in SIGNALS) + ("gnss_speed", "gnss_valid")

jax.tree_util.register_dataclass(
    Log, data_fields=[*SIGNAL_FIELDS, "valid", "extra"], meta_fields=["source", "notes"]
)



def validate_log(meas: Log, *, name: str = "meas", complete: bool = True) -> None:
    """Raise ``ValueError`` naming the field if a log cannot be estimated on.

    Checks the type, the shapes ((T,) and (T, 4) on one time axis, T >= 2),
    strictly increasing time, NaN or inf anywhere and, with ``complete``,
    no masked samples (the estimators cannot skip one). Traced values are
    skipped (call this once, on concrete data, before jit).

    Args:
      meas: the log.
      name: the argument's name in the messages.
      complete: refuse masked values (:attr:`Log.valid`).
    """
    if not isinstance(meas, Log):
        raise TypeError(f"{name}: expected evjax.estimation.log.Log, got {type(meas).__name__}")
    t_shape = jnp.shape(meas.time)
    if len(t_shape) != 1 or t_shape[0] < 2:
        raise ValueError(f"{name}.time: expected shape (T,) with T >= 2, got {t_shape}")
    n = t_shape[0]
    for field in SIGNAL_FIELDS:
        value = getattr(meas, field)
        if value is None:
            if field in REQUIRED:
                raise ValueError(f"{name}.{field}: required, got None")
            continue
        want = (n, 4) if field in PER_WHEEL else (n,)
        if tuple(jnp.shape(value)) != want:
            raise ValueError(f"{name}.{field}: expected shape {want}, got {tuple(jnp.shape(value))}")
    if (meas.gnss_speed is None) != (meas.gnss_valid is None):
        raise ValueError(f"{name}.gnss_valid: gnss_speed and gnss_valid must be given together")
    if complete and meas.valid:
        raise ValueError(f"{name}.valid: the log has masked values in {sorted(meas.valid)}; the estimators "
                         "need every sample (cut the log with Log.slice)")
    signals = [getattr(meas, f) for f in SIGNAL_FIELDS]
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(signals)):
        return
    for field, value in zip(SIGNAL_FIELDS, signals, strict=True):
        if value is None:
            continue
        bad = ~np.isfinite(np.asarray(value))
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{name}.{field}: NaN or inf at index {idx}")
    if np.any(np.diff(np.asarray(meas.time)) <= 0):
        raise ValueError(f"{name}.time: must be strictly increasing")

# ----------------------------------------------------------------------------
# Validation: from named columns to a Log


def _where(source: str) -> str:
    return f"{source}: " if source else ""


def _row(i: int, lines: np.ndarray | None) -> str:
    """'row i' (0-based sample index), with the file line where known."""
    return f"row {i}" + (f" (line {int(lines[i])} of the file)" if lines is not None else "")


def log_from_columns(columns: Mapping[str, np.ndarray], *, source: str = "", mask_missing: bool = False,
                     require_wheels: bool = True, check_units: bool = True,
                     lines: np.ndarray | None = None) -> Log:
    """Validate named columns and assemble a :class:`Log`.

    Args:
      columns: ``{column name: 1-D array}`` in SI units (names of
        :data:`LOG_COLUMNS`; a per-wheel signal may also come as one (T, 4)
        array under its field name). Other names go to ``Log.extra``.
      source: the file name, for messages.
      mask_missing: keep missing values (NaN, inf) and time gaps as NaN
        samples marked in ``Log.valid`` instead of refusing the log.
      require_wheels: the wheel speeds and torques must be present (a
        full fit); False allows a log without them (lateral-only fit).
      check_units: refuse values out of physical range (a likely unit
        error, :data:`PHYSICAL_LIMITS`) and inconsistent units between
        columns (``vx`` against the wheel speeds, ``ay`` against
        ``yaw_rate * vx``).
      lines: file line number of each row, for messages (CSV).

    Returns:
      The validated :class:`Log` (float64 arrays).

    Raises:
      LogError: naming the column and the row of the first problem.
    """
    where = _where(source)
    cols: dict[str, np.ndarray] = {}
    extra: dict[str, np.ndarray] = {}
    for name, value in columns.items():
        arr = np.asarray(value)
        if name in PER_WHEEL and arr.ndim == 2:
            if arr.shape[1] != 4:
                raise LogError(f"{where}column {name!r}: a per-wheel array must be (T, 4), got {arr.shape}")
            for i, col in enumerate(column_names(name)):
                cols[col] = arr[:, i]
            continue
        if name in _COLUMN_FIELD:
            if arr.ndim != 1:
                raise LogError(f"{where}column {name!r}: expected a 1-D column, got shape {arr.shape}")
            if not np.issubdtype(arr.dtype, np.number):
                raise LogError(f"{where}column {name!r}: not numeric (dtype {arr.dtype})")
            cols[name] = arr.astype(np.float64)
        else:
            extra[name] = arr

    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        raise LogError(f"{where}missing column(s) {missing}; a log needs {list(REQUIRED)} "
                       f"(units: {', '.join(f'{c} [{_UNITS[c]}]' for c in REQUIRED)})")
    present = {}
    for field in PER_WHEEL:
        names = column_names(field)
        have = [c for c in names if c in cols]
        if have and len(have) < 4:
            lost = [c for c in names if c not in cols]
            raise LogError(f"{where}missing column(s) {lost}: {field} needs all four wheels {list(names)}")
        present[field] = bool(have)
    if require_wheels and not all(present.values()):
        lost = [c for f in PER_WHEEL if not present[f] for c in column_names(f)]
        raise LogError(
            f"{where}missing column(s) {lost}: a full fit needs the wheel speeds and torques; "
            "a log without them can only be fitted lateral-only (vx then follows the log's vx column)"
        )

    n = cols["time"].shape[0]
    for name, arr in cols.items():
        if arr.shape[0] != n:
            raise LogError(
                f"{where}column {name!r} has {arr.shape[0]} rows, column 'time' has {n} "
                "(columns of different lengths)"
            )
    if n < 2:
        raise LogError(f"{where}column 'time': the log has {n} row(s); at least 2 are needed")

    notes: list[str] = []
    time = cols["time"]
    bad = ~np.isfinite(time)
    if bad.any():
        i = int(np.argmax(bad))
        raise LogError(f"{where}column 'time', {_row(i, lines)}: {float(time[i])!r} (time must be present "
                       "and finite in every row; missing time cannot be masked)")
    step = np.diff(time)
    if np.any(step <= 0):
        i = int(np.argmax(step <= 0)) + 1
        raise LogError(
            f"{where}column 'time', {_row(i, lines)}: t = {float(time[i])!r} s does not come after "
            f"t = {float(time[i - 1])!r} s in the row before (time must be strictly increasing)"
        )
    period = float(np.median(step))
    tol = max(_TIME_RTOL * period, 8.0 * float(np.spacing(np.max(np.abs(time)))))
    off = np.abs(step - period) > tol
    fill_at: list[tuple[int, int]] = []  # (row before the gap, missing samples)
    for j in np.flatnonzero(off):
        i = int(j) + 1
        ratio = step[j] / period
        k = int(round(ratio))
        gap = k >= 2 and abs(step[j] - k * period) <= tol
        if not gap:
            raise LogError(
                f"{where}column 'time', {_row(i, lines)}: step {step[j]:.6g} s from the row before differs "
                f"from the log's period {period:.6g} s (irregular time; resample the log to a uniform grid)"
            )
        if not mask_missing:
            raise LogError(
                f"{where}column 'time', {_row(i, lines)}: a gap of {k - 1} missing sample(s) between "
                f"t = {time[i - 1]:.6g} s and t = {time[i]:.6g} s (period {period:.6g} s); "
                "pass mask_missing=True (evjax fit --mask-missing) to fit around it"
            )
        fill_at.append((int(j), k - 1))

    valid: dict[str, np.ndarray] = {}
    for name in list(cols):
        if name == "time":
            continue
        bad = ~np.isfinite(cols[name])
        if bad.any():
            i = int(np.argmax(bad))
            if not mask_missing:
                raise LogError(
                    f"{where}column {name!r}, {_row(i, lines)}: missing value ({float(cols[name][i])!r}; "
                    f"{int(bad.sum())} in this column); pass mask_missing=True (evjax fit --mask-missing) "
                    "to leave such samples out of the fit"
                )
            notes.append(f"column {name!r}: {int(bad.sum())} missing value(s) masked, first at row {i}")
            valid[name] = ~bad

    if fill_at:
        # Insert NaN rows at the missing sample times, marked invalid.
        pieces_t, idx = [], []
        start = 0
        for j, m in fill_at:
            idx.append(np.arange(start, j + 1))
            pieces_t.append(time[start : j + 1])
            gap_t = time[j] + period * np.arange(1, m + 1)
            pieces_t.append(gap_t)
            idx.append(np.full(m, -1))
            start = j + 1
            notes.append(f"time gap after row {j}: {m} missing sample(s) filled with masked NaN rows")
        idx.append(np.arange(start, n))
        pieces_t.append(time[start:])
        index = np.concatenate(idx)
        filled = index < 0
        new_time = np.concatenate(pieces_t)
        for name in list(cols):
            if name == "time":
                continue
            v = np.where(filled, np.nan, cols[name][np.maximum(index, 0)])
            valid[name] = np.where(filled, False, valid.get(name, np.ones(n, bool))[np.maximum(index, 0)])
            cols[name] = v
        for k in list(extra):
            a = np.asarray(extra[k])
            if a.shape[:1] == (n,) and np.issubdtype(a.dtype, np.floating):
                hole = filled.reshape((-1,) + (1,) * (a.ndim - 1))
                extra[k] = np.where(hole, np.nan, a[np.maximum(index, 0)])
        cols["time"] = new_time
        lines = None if lines is None else np.where(filled, -1, np.asarray(lines)[np.maximum(index, 0)])

    if check_units:
        _check_ranges(cols, where, lines)
        _check_consistency(cols, where)

    def field(name):
        if name in PER_WHEEL:
            if not present[name]:
                return None
            return np.stack([cols[c] for c in column_names(name)], axis=1)
        return cols.get(name)

    fields = {name: field(name) for name, _, _ in SIGNALS}
    field_valid = {}
    for name, _, wheel in SIGNALS:
        if wheel and present[name]:
            masks = [valid.get(c) for c in column_names(name)]
            if any(m is not None for m in masks):
                field_valid[name] = np.stack(
                    [m if m is not None else np.ones(fields[name].shape[0], bool) for m in masks], axis=1
                )
        elif name in valid:
            field_valid[name] = valid[name]
    return Log(**fields, valid=field_valid, source=source, extra=extra, notes=tuple(notes))


def _check_ranges(cols, where, lines):
    for name, arr in cols.items():
        field = _COLUMN_FIELD[name]
        if field not in PHYSICAL_LIMITS:
            continue
        limit, hint = PHYSICAL_LIMITS[field]
        with np.errstate(invalid="ignore"):
            bad = np.abs(arr) > limit
        if bad.any():
            i = int(np.argmax(bad))
            raise LogError(
                f"{where}column {name!r}, {_row(i, lines)}: {arr[i]:.6g} {_COLUMN_UNIT[name]} is out of "
                f"physical range (|{name}| <= {limit:g}); {hint} Columns must be in SI units "
                f"({_COLUMN_UNIT[name]})"
            )


def _check_consistency(cols, where):
    """Cross-checks between columns that catch unit errors the ranges miss."""
    vx = cols.get("vx")
    ws = [cols[c] for c in column_names("wheel_speed") if c in cols]
    if vx is not None and len(ws) == 4:
        omega = np.mean(np.stack(ws, axis=1), axis=1)
        moving = np.isfinite(vx) & np.isfinite(omega) & (np.abs(vx) > 3.0) & (np.abs(omega) > 1.0)
        if moving.sum() >= 10:
            # vx / omega is the rolling radius when both are in SI: 0.15-0.6 m
            # covers passenger cars to trucks.
            radius = float(np.median(vx[moving] / omega[moving]))
            if not 0.15 <= radius <= 0.6:
                if 0.15 <= radius / 3.6 <= 0.6:
                    hint = "vx looks like km/h (3.6 times too large)"
                elif 0.15 <= radius * 60.0 / (2.0 * math.pi) <= 0.6:
                    hint = "the wheel speeds look like rpm instead of rad/s"
                elif 0.15 <= radius * 180.0 / math.pi <= 0.6:
                    hint = "the wheel speeds look like deg/s instead of rad/s"
                else:
                    hint = "check the units of vx [m/s] and the wheel speeds [rad/s]"
                raise LogError(
                    f"{where}columns 'vx' and 'wheel_speed_*': vx / wheel speed = {radius:.4g} m over the "
                    f"moving samples, not a wheel radius (0.15 to 0.6 m); {hint}"
                )
    r, ay = cols.get("yaw_rate"), cols["ay"]
    if vx is not None:
        ok = np.isfinite(r) & np.isfinite(ay) & np.isfinite(vx)
        kin = r * vx
        turning = ok & (np.abs(kin) > 1.0)
        if turning.sum() >= 50:
            # In steady cornering ay = r vx (the sideslip rate is small on
            # average): the least-squares ratio is near 1 in SI units.
            k = float(np.sum(ay[turning] * kin[turning]) / np.sum(kin[turning] ** 2))
            if k < 0.2 and 0.2 <= k * 180.0 / math.pi <= 5.0:
                raise LogError(
                    f"{where}column 'yaw_rate': ay / (yaw_rate vx) = {k:.3g} over the turning samples "
                    "(about 1 in SI units); the yaw rate looks like deg/s instead of rad/s"
                )


# ----------------------------------------------------------------------------
# Files


def _read_mat(path: str):
    try:
        import scipy.io
    except ImportError:  # pragma: no cover - scipy is in the test extra
        raise LogError(f"{path}: reading .mat files needs scipy (pip install scipy)") from None
    raw = scipy.io.loadmat(path)
    out = {}
    for name, value in raw.items():
        if name.startswith("__"):
            continue
        arr = np.asarray(value)
        if name in PER_WHEEL and arr.ndim == 2 and 4 in arr.shape and min(arr.shape) == 4 and arr.size > 4:
            out[name] = arr if arr.shape[1] == 4 else arr.T
        elif arr.ndim == 2 and 1 in arr.shape:
            out[name] = arr.reshape(-1)
        else:
            out[name] = arr
    return out


def read_log(path, *, mask_missing: bool = False, require_wheels: bool = True,
             check_units: bool = True) -> Log:
    """Read and validate a log file (``.csv``, ``.npz`` or ``.mat``).

    Args:
      path: the file; the format follows the extension.
      mask_missing, require_wheels, check_units: see :func:`log_from_columns`.

    Returns:
      A :class:`Log`.

    Raises:
      LogError: naming the file, the column and the row of the problem.
      FileNotFoundError: no such file.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such log file")
    ext = os.path.splitext(path)[1].lower()
    lines = None
    if ext in (".csv", ".npz"):
        columns, lines = read_columns(path, units=_COLUMN_UNIT, error=LogError)
    elif ext == ".mat":
        columns = _read_mat(path)
    else:
        raise LogError(f"{path}: unknown log format {ext!r}; expected .csv, .npz or .mat")
    return log_from_columns(columns, source=path, mask_missing=mask_missing, require_wheels=require_wheels,
                            check_units=check_units, lines=lines)


def write_log(path, log: Log) -> str:
    """Write a log as ``.csv``, ``.npz`` or ``.mat`` (by the extension).

    CSV: a header of ``name [unit]`` cells (bare names for extra columns),
    values with 17 significant digits (read back exactly), ``nan`` for
    missing values. npz and mat: one float64 vector per column.

    Returns:
      The path written.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    cols = log.columns()
    if ext == ".csv":
        header = ",".join(f"{c} [{_COLUMN_UNIT[c]}]" if c in _COLUMN_UNIT else c for c in cols)
        table = np.stack([np.asarray(v, np.float64) for v in cols.values()], axis=1)
        np.savetxt(path, table, fmt="%.17g", delimiter=",", header=header, comments="")
    elif ext == ".npz":
        np.savez(path, **{k: np.asarray(v, np.float64) for k, v in cols.items()})
    elif ext == ".mat":
        import scipy.io

        scipy.io.savemat(path, {k: np.asarray(v, np.float64) for k, v in cols.items()})
    else:
        raise LogError(f"{path}: unknown log format {ext!r}; expected .csv, .npz or .mat")
    return path
