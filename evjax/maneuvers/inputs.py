"""Input files: a manoeuvre's signals as a table, replayed or hand-made.

An inputs file is a table of the signals of a :class:`Maneuver`, one row
per sample, in SI units, with the column names of the log format
(:mod:`evjax.estimation.log`, :mod:`evjax.io`): a per-wheel signal ``f`` is
the four columns ``f_FL, f_FR, f_RL, f_RR``.

==============================  =====  ========  =========================================
column                          unit   needed    meaning
==============================  =====  ========  =========================================
``time``                        s      yes       sample time, strictly increasing, uniform
``steer``                       rad    yes       open-loop front road-wheel angle (> 0 left)
``torque_FL`` ... ``_RR``       N m    yes       wheel torque requests (> 0 driving)
``brake_FL`` ... ``_RR``        N m    yes       friction brake torques, >= 0
``mu_FL`` ... ``_RR``           \\-     yes       road friction under each wheel, >= 0
``slope``                       rad    no (0)    road grade, > 0 uphill
``v_ref``                       m/s    no (0)    reference speed of the PI speed controller
``speed_control``               \\-     no        weight of the speed controller, in [0, 1]
``path_follow``                 \\-     no (0)    weight of the pure-pursuit steering, in [0, 1]
``path_X``, ``path_Y``          m      no        reference path points (earth frame)
``path_ds``                     m      no        spacing of the path points (first cell)
``v0``                          m/s    no        initial speed (first cell)
==============================  =====  ========  =========================================

Frames and signs are those of MODEL.md sections 1 and 7 (ISO 8855; wheels
FL, FR, RL, RR; the car starts at the origin heading along +X). Defaults
where a column is absent:

- ``speed_control`` is 1 where ``v_ref`` is given (a reference speed is
  given to be followed), else 0; ``speed_control`` without ``v_ref`` is
  refused where it is non-zero (it would hold v_ref = 0).
- ``path_follow`` is 0 where it is absent, even with a path (a path alone
  steers nothing; the reading notes it); ``path_follow`` without a path is
  refused where it is non-zero (it would follow the default straight line).
- ``v0`` is the first cell of a ``v0`` column; else the first ``vx``
  sample where the file has a ``vx`` column (a recorded log); else the
  first ``v_ref`` sample; else 0. :class:`InputsFile` says which.
- the path: points given at uniform arc-length spacing (segments within
  1 % of their mean, or of ``path_ds`` where given) are used as they are,
  with that spacing; other polylines are resampled at uniform spacing
  ``path_ds`` (default 0.5 m, a tenth of the driver's 5 m look-ahead, as
  the library's paths), linearly between the given points. Without a path
  the car has the default straight line along X.

A recorded log (:mod:`evjax.estimation.log`) with brake and mu columns
added is an inputs file: its measurement columns (``yaw_rate``, ``ax``,
``ay``, ``vx``, ``vy``, ``wheel_speed_*``) are outputs of the car, not
inputs; they are accepted, ignored (``vx`` apart, for ``v0``) and listed in
:attr:`InputsFile.ignored`. Every other column name is refused, so that
nothing given is silently left out. An evjax trajectory CSV is not an
inputs file: its ``steer`` and ``torque`` are the applied values (after
the driver and the drive), not the requests, and it has no brake column;
:func:`write_inputs` writes a manoeuvre's own inputs.

Files: ``.csv`` (a header of ``name [unit]`` cells or bare names; a header
unit other than the column's SI unit is refused; ``path_X``, ``path_Y``,
``path_ds`` and ``v0`` may be shorter than the other columns, padded with
empty cells, and so may the signals be shorter than the path) and ``.npz``
(one array per column; a per-wheel signal may also be one (T, 4) array
under its name, ``torque``, ``brake``, ``mu``; ``v0`` and ``path_ds`` one
number each).

Time grid. Row i applies on [t_i, t_i + p) with p the sample period, the
manoeuvre's own zero-order hold (:mod:`evjax.maneuvers.signals`), and the
file's first time becomes t = 0. When p is the simulation step dt (within
2 %, the log format's tolerance on a period) the rows are the steps as
they are, with no interpolation, so a replay at the same dt is exact.
Otherwise the N rows are resampled onto T = round(N p / dt) steps at
t_0 + k dt: ``interpolation="linear"`` interpolates linearly between the
sample times and holds the last sample after the last time (an error of at
most p^2 max|x''| / 8 on a smooth signal x; steps become ramps of length
p), ``"previous"`` holds each sample until the next (zero-order hold:
exact for inputs constant between the sample times).
"""

from __future__ import annotations

import math
import os
from typing import NamedTuple

import numpy as np

from evjax.io import FIELD_UNITS, WHEELS, read_columns
from evjax.maneuvers.library import uniform_path
from evjax.maneuvers.signals import Maneuver, make_maneuver, validate_maneuver

#: The inputs format's per-wheel signals.
PER_WHEEL = ("torque", "brake", "mu")
#: The signal fields of a :class:`Maneuver` in file order, and their SI units.
SIGNAL_UNITS = {
    "steer": "rad",
    "torque": "N m",
    "brake": "N m",
    "mu": "-",
    "slope": "rad",
    "v_ref": "m/s",
    "speed_control": "-",
    "path_follow": "-",
}
#: Signals without which an inputs file is refused.
REQUIRED = ("time", "steer", "torque", "brake", "mu")
#: Columns of one number (the first cell).
SCALARS = {"path_ds": "m", "v0": "m/s"}
#: The path's columns.
PATH_COLUMNS = {"path_X": "m", "path_Y": "m"}
#: Measurement columns of a recorded log: accepted and ignored (``vx`` gives v0).
MEASUREMENTS = ("yaw_rate", "ax", "ay", "vx", "vy", "wheel_speed")
#: Interpolation methods onto a simulation step other than the file's period.
INTERPOLATIONS = ("linear", "previous")
#: Spacing of a resampled path [m] where the file gives no ``path_ds``: a
#: tenth of the pure-pursuit driver's 5 m look-ahead, as the library's paths.
DEFAULT_PATH_DS = 0.5

# Relative tolerance on the time step, as the log format's: float32 time
# stamps of a 100 Hz log at t = 700 s carry 0.6 % of a step of rounding; 2 %
# leaves room for that and still catches a missed or doubled sample.
_TIME_RTOL = 0.02
# Relative spread of segment lengths under which given path points count as
# uniformly spaced (float32 points of a 0.5 m path 1 km long differ by 1e-4).
_PATH_RTOL = 0.01

#: Largest plausible magnitude of each signal [SI] and the mistake a larger
#: value suggests. 1 rad is 57 deg (a passenger car's road wheels stop
#: below 0.6 rad; no road is as steep); 10 kN m at a wheel is beyond a
#: passenger car's drive or brake; friction above 3 is no tire's; 100 m/s
#: is 360 km/h.
LIMITS = {
    "steer": (1.0, "more than 1 rad (57 deg) of road-wheel angle: degrees, or the steering-wheel angle?"),
    "slope": (1.0, "more than 1 rad (57 deg) of grade: degrees, or percent?"),
    "torque": (1e4, "more than 10 kN m at a wheel: not N m?"),
    "brake": (1e4, "more than 10 kN m at a wheel: not N m?"),
    "mu": (3.0, "a friction coefficient above 3: percent?"),
    "v_ref": (100.0, "more than 360 km/h: km/h instead of m/s?"),
    "v0": (100.0, "more than 360 km/h: km/h instead of m/s?"),
}
#: Lower and upper bounds of the signals that have them.
RANGES = {"brake": (0.0, None), "mu": (0.0, None), "speed_control": (0.0, 1.0), "path_follow": (0.0, 1.0)}


def column_names(field: str) -> tuple[str, ...]:
    """The file columns of a field: ``("torque_FL", ...)`` for a per-wheel one, else ``(field,)``."""
    if field in PER_WHEEL or field == "wheel_speed":
        return tuple(f"{field}_{w}" for w in WHEELS)
    return (field,)


def _units() -> dict[str, str]:
    units = {"time": "s"}
    for field, unit in SIGNAL_UNITS.items():
        units.update({c: unit for c in column_names(field)})
    units.update(PATH_COLUMNS)
    units.update(SCALARS)
    for field in MEASUREMENTS:
        units.update({c: FIELD_UNITS[field] for c in column_names(field)})
    return units


#: Every column the format knows, with its SI unit, in file order.
COLUMN_UNITS = _units()
_INPUT_COLUMNS = [c for c in COLUMN_UNITS if not any(c in column_names(f) for f in MEASUREMENTS)]
_MEASUREMENT_COLUMNS = [c for f in MEASUREMENTS for c in column_names(f)]


class InputError(ValueError):
    """An inputs file that cannot be used as it is; the message names the
    file, the column and the row (and the file line of a CSV)."""


class InputsFile(NamedTuple):
    """An inputs file as read: the manoeuvre and how it was made.

    Attributes:
      maneuver: the :class:`Maneuver` on the simulation grid.
      period: the file's sample period p [s], (t_last - t_first) / (N - 1).
      rows: the number of samples N in the file.
      interpolation: the method that resampled the rows onto the grid,
        ``"linear"`` or ``"previous"``; None where the rows are the steps as
        they are (p equals dt within 2 %).
      v0_source: where v0 comes from: ``"v0 column"``, ``"vx column"``,
        ``"v_ref"`` or ``"default"`` (0).
      ignored: the measurement columns read and left out.
      notes: what reading decided (defaults taken, the path resampled).
    """

    maneuver: Maneuver
    period: float
    rows: int
    interpolation: str | None
    v0_source: str
    ignored: tuple[str, ...]
    notes: tuple[str, ...]


def _row(i: int, lines) -> str:
    """'row i' (0-based sample index), with the file line where known."""
    return f"row {i}" + (f" (line {int(lines[i])} of the file)" if lines is not None else "")


def _split_columns(raw: dict, where: str) -> dict[str, np.ndarray]:
    """The file's arrays as float64 columns by column name; (T, 4) per-wheel
    arrays split into their four columns; unknown names refused."""
    cols: dict[str, np.ndarray] = {}
    for name, value in raw.items():
        arr = np.asarray(value)
        if (name in PER_WHEEL or name == "wheel_speed") and arr.ndim == 2:
            if arr.shape[1] != 4:
                raise InputError(f"{where}column {name!r}: a per-wheel array must be (T, 4), got {arr.shape}")
            parts = {c: arr[:, i] for i, c in enumerate(column_names(name))}
        elif name in COLUMN_UNITS:
            parts = {name: arr.reshape(-1) if name in SCALARS else arr}
        else:
            raise InputError(
                f"{where}column {name!r}: not a column of the inputs format; its columns are "
                f"{', '.join(_INPUT_COLUMNS)} (and, ignored, a log's {', '.join(_MEASUREMENT_COLUMNS)})"
            )
        for col, a in parts.items():
            if col in cols:
                raise InputError(f"{where}column {col!r}: given twice (as {col!r} and in {name!r})")
            if a.ndim != 1:
                raise InputError(f"{where}column {col!r}: expected a 1-D column, got shape {a.shape}")
            if not (np.issubdtype(a.dtype, np.number) and not np.issubdtype(a.dtype, np.complexfloating)):
                raise InputError(f"{where}column {col!r}: not numeric (dtype {a.dtype})")
            cols[col] = a.astype(np.float64)
    return cols


def _leading(arr: np.ndarray, csv: bool) -> int:
    """Length of a column without its trailing empty cells (CSV only)."""
    if not csv:
        return arr.shape[0]
    present = np.flatnonzero(~np.isnan(arr))
    return int(present[-1]) + 1 if present.size else 0


def _check_finite(name: str, arr: np.ndarray, where: str, lines) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.argmax(bad))
        what = "missing value (empty cell or nan)" if np.isnan(arr[i]) else f"{float(arr[i])!r}"
        raise InputError(
            f"{where}column {name!r}, {_row(i, lines)}: {what}; every sample must be a finite number"
        )


def _check_range(field: str, name: str, arr: np.ndarray, where: str, lines) -> None:
    unit = COLUMN_UNITS[name]
    if field in RANGES:
        lo, hi = RANGES[field]
        bad = (arr < lo) | ((arr > hi) if hi is not None else False)
        if bad.any():
            i = int(np.argmax(bad))
            rule = f">= {lo:g}" if hi is None else f"in [{lo:g}, {hi:g}]"
            raise InputError(f"{where}column {name!r}, {_row(i, lines)}: {arr[i]:.6g} {unit}; must be {rule}")
    if field in LIMITS:
        limit, hint = LIMITS[field]
        bad = np.abs(arr) > limit
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(
                f"{where}column {name!r}, {_row(i, lines)}: {arr[i]:.6g} {unit} is out of physical range "
                f"(|{field}| <= {limit:g}); {hint} Columns must be in SI units ({unit})"
            )


def _check_time(time: np.ndarray, where: str, lines) -> float:
    """The period p of a strictly increasing, uniform time column [s]."""
    step = np.diff(time)
    if np.any(step <= 0):
        i = int(np.argmax(step <= 0)) + 1
        raise InputError(
            f"{where}column 'time', {_row(i, lines)}: t = {time[i]!r} s does not come after "
            f"t = {time[i - 1]!r} s in the row before (time must be strictly increasing)"
        )
    period = float(np.median(step))
    tol = max(_TIME_RTOL * period, 8.0 * float(np.spacing(np.max(np.abs(time)))))
    off = np.abs(step - period) > tol
    if off.any():
        i = int(np.argmax(off)) + 1
        raise InputError(
            f"{where}column 'time', {_row(i, lines)}: step {step[i - 1]:.6g} s from the row before differs "
            f"from the file's period {period:.6g} s by more than {100 * _TIME_RTOL:g} % (irregular time or a "
            "missing sample; resample the file to a uniform grid)"
        )
    return float((time[-1] - time[0]) / (time.size - 1))


def _resample(time: np.ndarray, x: np.ndarray, grid: np.ndarray, method: str, period: float) -> np.ndarray:
    """Signal ``x`` sampled at ``time``, at the times ``grid`` (see the module docstring)."""
    if method == "linear":
        return np.interp(grid, time, x)
    # The sample in force at each grid time; a grid time within 1e-6 p before
    # a sample time (rounding of k dt) counts as that sample's.
    idx = np.searchsorted(time, grid + 1e-6 * period, side="right") - 1
    return x[np.clip(idx, 0, time.size - 1)]


def _path(cols: dict, csv: bool, where: str, lines, notes: list[str]):
    """(points (P, 2), spacing) of the file's path, or (None, None)."""
    have = [c for c in PATH_COLUMNS if c in cols]
    ds_given = cols.get("path_ds")
    if not have:
        if ds_given is not None:
            raise InputError(f"{where}column 'path_ds': given without a path (path_X, path_Y)")
        return None, None
    if len(have) == 1:
        lost = next(c for c in PATH_COLUMNS if c not in cols)
        raise InputError(f"{where}missing column {lost!r}: a path needs both path_X and path_Y")
    xy = []
    for name in PATH_COLUMNS:
        arr = cols[name][: _leading(cols[name], csv)]
        _check_finite(name, arr, where, lines)
        xy.append(arr)
    x, y = xy
    if x.size != y.size:
        raise InputError(
            f"{where}column 'path_Y' has {y.size} point(s), column 'path_X' has {x.size} (a path needs both "
            "coordinates of every point)"
        )
    if x.size < 2:
        raise InputError(f"{where}column 'path_X': the path has {x.size} point(s); at least 2 are needed")
    seg = np.hypot(np.diff(x), np.diff(y))
    keep = np.concatenate([[True], seg > 0])
    if not keep.all():
        notes.append(f"path: {int((~keep).sum())} repeated point(s) dropped")
        x, y, seg = x[keep], y[keep], seg[seg > 0]
        if x.size < 2:
            raise InputError(f"{where}column 'path_X': the path's points all coincide")
    ds = None if ds_given is None else float(ds_given[0])
    ref = ds if ds is not None else float(np.mean(seg))
    if np.all(np.abs(seg - ref) <= _PATH_RTOL * ref):
        return np.stack([x, y], axis=-1), ref
    ds = DEFAULT_PATH_DS if ds is None else ds
    try:
        points = uniform_path(x, y, ds)
    except ValueError as exc:
        raise InputError(f"{where}column 'path_ds': {exc}") from None
    notes.append(f"path: {x.size} points resampled to {points.shape[0]} at uniform spacing {ds:g} m")
    return points, ds


def read_inputs_file(path, *, dt: float, interpolation: str = "linear", dtype=None) -> InputsFile:
    """Read and validate an inputs file (``.csv`` or ``.npz``) onto a time grid.

    The format, the defaults of absent columns and the time grid are those
    of the module docstring: rows at the period p = dt (within 2 %) are the
    steps as they are; other periods are resampled onto T = round(N p / dt)
    steps by ``interpolation``, ``"linear"`` (linear between the sample
    times, the last sample held after the last time) or ``"previous"``
    (zero-order hold).

    Args:
      path: the file.
      dt: the simulation time step [s], > 0.
      interpolation: ``"linear"`` or ``"previous"``, used only where the
        file's period is not dt.
      dtype: floating dtype of the manoeuvre; default JAX's default float.

    Returns:
      An :class:`InputsFile`: the manoeuvre and how it was made.

    Raises:
      InputError: naming the file, the column and the row (and file line)
        of the first problem: an unknown or missing column, a unit other
        than the SI one, a cell that is not a number, NaN or inf, a value
        out of range, time not strictly increasing or not uniform, fewer
        than 2 rows.
      FileNotFoundError: no such file.
      ValueError: a bad ``dt`` or ``interpolation``.
    """
    path = os.fspath(path)
    if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt: must be a positive finite number, got {dt!r}")
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation: expected one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such inputs file")
    where = f"{path}: "
    raw, lines = read_columns(path, units=COLUMN_UNITS, error=InputError)
    csv = lines is not None
    cols = _split_columns(raw, where)

    missing = [c for f in REQUIRED for c in column_names(f) if c not in cols]
    if missing:
        raise InputError(
            f"{where}missing column(s) {missing}; an inputs file needs "
            + ", ".join(f"{c} [{COLUMN_UNITS[c]}]" for f in REQUIRED for c in column_names(f))
        )
    n = _leading(cols["time"], csv)
    if n < 2:
        raise InputError(f"{where}column 'time': the file has {n} row(s); at least 2 are needed")
    signal_cols = [c for c in cols if c not in PATH_COLUMNS and c not in SCALARS]
    for name in signal_cols:
        arr = cols[name]
        if not csv and arr.shape[0] != n:
            raise InputError(f"{where}column {name!r} has {arr.shape[0]} rows, column 'time' has {n}")
        if csv and _leading(arr, True) > n:
            i = _leading(arr, True) - 1
            raise InputError(
                f"{where}column {name!r}, {_row(i, lines)}: a value after the last time (row {n - 1}); "
                "the signals end where the time column does"
            )
        cols[name] = arr[:n]
    for name in signal_cols:
        if name not in _MEASUREMENT_COLUMNS:
            _check_finite(name, cols[name], where, lines)
    if "vx" in cols:
        _check_finite("vx", cols["vx"][:1], where, lines)
    for name in SCALARS:
        if name not in cols:
            continue
        arr = cols[name]
        if not np.isfinite(arr[:1]).all():
            raise InputError(
                f"{where}column {name!r}, {_row(0, lines)}: needs a finite number in its first cell"
            )
        if arr.size > 1 and not np.isnan(arr[1:]).all():
            i = 1 + int(np.argmax(~np.isnan(arr[1:])))
            raise InputError(
                f"{where}column {name!r}, {_row(i, lines)}: a second value; {name} is one number, in the "
                "first cell (leave the others empty)"
            )
    time = cols["time"]
    period = _check_time(time, where, lines)

    fields = {}
    for field in SIGNAL_UNITS:
        names = column_names(field)
        if names[0] not in cols:
            continue
        for name in names:
            _check_range(field, name, cols[name], where, lines)
        fields[field] = np.stack([cols[c] for c in names], axis=1) if field in PER_WHEEL else cols[names[0]]
    if "v0" in cols:
        _check_range("v0", "v0", cols["v0"][:1], where, lines)
    if "path_ds" in cols and not cols["path_ds"][0] > 0:
        raise InputError(
            f"{where}column 'path_ds', {_row(0, lines)}: {cols['path_ds'][0]:.6g} m; must be > 0"
        )

    notes: list[str] = []
    if "v_ref" in fields and "speed_control" not in fields:
        fields["speed_control"] = np.ones(n)
        notes.append("v_ref without speed_control: speed_control = 1")
    if "speed_control" in fields and "v_ref" not in fields and np.any(fields["speed_control"] != 0):
        i = int(np.argmax(fields["speed_control"] != 0))
        raise InputError(
            f"{where}column 'speed_control', {_row(i, lines)}: a speed-control weight without a v_ref column "
            "(the controller would hold v_ref = 0); add v_ref [m/s]"
        )
    points, path_ds = _path(cols, csv, where, lines, notes)
    if points is not None and "path_follow" not in fields:
        notes.append("a path without path_follow: path_follow = 0 (the path steers nothing)")
    if points is None and "path_follow" in fields and np.any(fields["path_follow"] != 0):
        i = int(np.argmax(fields["path_follow"] != 0))
        raise InputError(
            f"{where}column 'path_follow', {_row(i, lines)}: a path-following weight without a path; "
            "add path_X [m] and path_Y [m]"
        )

    if "v0" in cols:
        v0, v0_source = float(cols["v0"][0]), "v0 column"
    elif "vx" in cols:
        v0, v0_source = float(cols["vx"][0]), "vx column"
    elif "v_ref" in fields:
        v0, v0_source = float(fields["v_ref"][0]), "v_ref"
    else:
        v0, v0_source = 0.0, "default"
    if v0_source != "v0 column":
        _check_range("v0", "vx" if v0_source == "vx column" else "v_ref", np.array([v0]), where, lines)

    if abs(period - dt) <= _TIME_RTOL * dt:
        steps, method = n, None
    else:
        steps = int(round(n * period / dt))
        if steps < 1:
            raise InputError(
                f"{where}column 'time': {n} rows of {period:g} s are shorter than one step {dt:g} s"
            )
        grid = time[0] + np.arange(steps) * float(dt)
        fields = {
            f: np.stack([_resample(time, v[:, j], grid, interpolation, period) for j in range(4)], axis=1)
            if v.ndim == 2
            else _resample(time, v, grid, interpolation, period)
            for f, v in fields.items()
        }
        method = interpolation

    extra = {} if points is None else dict(path=points, path_ds=path_ds)
    man = make_maneuver(steps, float(dt), **fields, **extra, v0=v0, dtype=dtype)
    try:
        validate_maneuver(man, batched=False)
    except ValueError as exc:  # pragma: no cover - the checks above cover validate_maneuver's
        raise InputError(f"{where}{exc}") from None
    ignored = tuple(c for c in cols if c in _MEASUREMENT_COLUMNS)
    if ignored:
        notes.append(
            "measurements, not inputs, ignored: "
            + ", ".join(ignored)
            + (" (vx gives v0)" if "vx" in ignored else "")
        )
    return InputsFile(man, period, n, method, v0_source, ignored, tuple(notes))


def read_inputs(path, *, dt: float, interpolation: str = "linear", dtype=None) -> Maneuver:
    """The :class:`Maneuver` of an inputs file (:func:`read_inputs_file`, which see)."""
    return read_inputs_file(path, dt=dt, interpolation=interpolation, dtype=dtype).maneuver


def inputs_columns(maneuver: Maneuver) -> dict[str, np.ndarray]:
    """A manoeuvre as inputs-file columns ``{name: float64 array}``.

    Every signal on the grid t_k = k dt ((T,) columns), the path
    (``path_X``, ``path_Y``, (P,)) and ``path_ds`` and ``v0`` (one number
    each, (1,)).

    Raises:
      ValueError: a batched or malformed manoeuvre.
    """
    validate_maneuver(maneuver, batched=False)
    f64 = lambda x: np.asarray(x, np.float64)  # noqa: E731
    out = {"time": np.arange(maneuver.num_steps) * maneuver.dt}
    for field in SIGNAL_UNITS:
        value = f64(getattr(maneuver, field))
        if field in PER_WHEEL:
            out.update({c: value[:, i] for i, c in enumerate(column_names(field))})
        else:
            out[field] = value
    path = f64(maneuver.path)
    out["path_X"], out["path_Y"] = path[:, 0], path[:, 1]
    out["path_ds"] = f64(maneuver.path_ds).reshape(1)
    out["v0"] = f64(maneuver.v0).reshape(1)
    return out


def write_inputs(path, maneuver: Maneuver) -> str:
    """Write a manoeuvre as an inputs file, ``.csv`` or ``.npz`` by the extension.

    Every column of the format (:func:`inputs_columns`): the signals, the
    path and its spacing, v0. CSV: a header of ``name [unit]`` cells, values
    with 17 significant digits (they read back exactly, float32 and float64
    alike), empty cells where a column is shorter than the table. npz: one
    float64 array per column, the per-wheel signals as (T, 4) arrays under
    ``torque``, ``brake``, ``mu``. Read back by :func:`read_inputs` at the
    manoeuvre's dt, it gives the same manoeuvre.

    Returns:
      The path written.

    Raises:
      ValueError: an extension other than .csv and .npz, or a batched or
        malformed manoeuvre.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".csv", ".npz"):
        raise ValueError(f"{path}: unknown inputs format {ext!r}; expected .csv or .npz")
    cols = inputs_columns(maneuver)
    if ext == ".npz":
        arrays = {k: v for k, v in cols.items() if not any(k in column_names(f) for f in PER_WHEEL)}
        for field in PER_WHEEL:
            arrays[field] = np.stack([cols[c] for c in column_names(field)], axis=1)
        np.savez(path, **arrays)
        return path
    rows = max(v.size for v in cols.values())
    with open(path, "w") as fh:
        fh.write(",".join(f"{c} [{COLUMN_UNITS[c]}]" for c in cols) + "\n")
        for i in range(rows):
            fh.write(",".join(f"{v[i]:.17g}" if i < v.size else "" for v in cols.values()) + "\n")
    return path
