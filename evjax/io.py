"""Writing and reading simulated trajectories (npz and CSV).

A :class:`~evjax.trajectory.Trajectory` is stored field by field under the
names of :data:`~evjax.trajectory.TRAJECTORY_FIELDS`, in SI units (the units
are listed in :data:`FIELD_UNITS`). Frames and signs are those of the
trajectory (MODEL.md section 1: ISO 8855 body frame at the CG, earth frame
X, Y, psi; wheels FL, FR, RL, RR).

* npz (:func:`save_npz`, :func:`load_npz`): every field as a full-precision
  array with its original dtype and shape, (T,) and (T, 4), with a leading
  batch axis (B, T, ...) for a batch. Nothing else is stored in the file, so
  its keys are exactly the trajectory's fields.
* CSV (:func:`save_csv`, :func:`load_csv`): one run only, one row per time
  sample, one header line ``name [unit]``; a per-wheel field ``f`` becomes
  the four columns ``f_FL, f_FR, f_RL, f_RR``. Numbers are written with
  enough significant digits (9 for float32, 17 for float64) to read back
  bit-exactly.

:func:`read_columns` reads any such table of named columns (CSV with
``name [unit]`` header cells, or npz): the one reader behind the log
format (:mod:`evjax.estimation.log`) and the inputs format
(:mod:`evjax.maneuvers.inputs`), which add their own columns and checks.
"""

from __future__ import annotations

import csv
import os
import re
from collections.abc import Mapping

import numpy as np

from evjax.trajectory import PER_WHEEL_FIELDS, TRAJECTORY_FIELDS

WHEELS = ("FL", "FR", "RL", "RR")

#: SI unit of every trajectory field ("-" for dimensionless).
FIELD_UNITS = {
    "time": "s",
    "X": "m",
    "Y": "m",
    "psi": "rad",
    "vx": "m/s",
    "vy": "m/s",
    "yaw_rate": "rad/s",
    "ax": "m/s^2",
    "ay": "m/s^2",
    "wheel_speed": "rad/s",
    "slip_ratio": "-",
    "slip_angle": "rad",
    "Fx": "N",
    "Fy": "N",
    "Fz": "N",
    "torque": "N m",
    "mu": "-",
    "steer": "rad",
}
assert set(FIELD_UNITS) == set(TRAJECTORY_FIELDS), "FIELD_UNITS must cover TRAJECTORY_FIELDS"


def trajectory_arrays(traj) -> dict[str, np.ndarray]:
    """The fields of a trajectory as a dict of numpy arrays.

    Args:
      traj: a :class:`~evjax.trajectory.Trajectory` (single or batched) or a
        mapping with every field of :data:`TRAJECTORY_FIELDS` (e.g. from
        :func:`load_npz`).

    Returns:
      ``{field: np.ndarray}`` in :data:`TRAJECTORY_FIELDS` order.

    Raises:
      TypeError: if ``traj`` is neither.
      ValueError: naming a missing field.
    """
    if isinstance(traj, Mapping):
        get = traj.__getitem__
        missing = [f for f in TRAJECTORY_FIELDS if f not in traj]
    elif all(hasattr(traj, f) for f in TRAJECTORY_FIELDS):
        get = lambda f: getattr(traj, f)  # noqa: E731
        missing = []
    else:
        raise TypeError(
            f"traj: expected an evjax.Trajectory or a mapping of its fields, got {type(traj).__name__}"
        )
    if missing:
        raise ValueError(f"traj: missing field(s) {missing}")
    return {f: np.asarray(get(f)) for f in TRAJECTORY_FIELDS}


def _check_shapes(arrays: dict[str, np.ndarray]) -> tuple[int, ...]:
    """Check the fields share their leading (batch..., time) axes; return them."""
    lead = arrays["time"].shape
    if len(lead) < 1:
        raise ValueError("traj.time: expected a time axis, got a scalar")
    for name, a in arrays.items():
        want = lead + ((4,) if name in PER_WHEEL_FIELDS else ())
        if a.shape != want:
            raise ValueError(f"traj.{name}: expected shape {want}, got {a.shape}")
    return lead


def save_npz(path, traj) -> str:
    """Write a trajectory (single or batched) to an uncompressed ``.npz`` file.

    Args:
      path: file name; ``.npz`` is appended by numpy if missing.
      traj: a :class:`~evjax.trajectory.Trajectory` or a mapping of its fields,
        with shapes (T,) / (T, 4), or (B, T) / (B, T, 4) for a batch.

    Returns:
      The path written.
    """
    arrays = trajectory_arrays(traj)
    _check_shapes(arrays)
    path = os.fspath(path)
    if not path.endswith(".npz"):
        path += ".npz"
    np.savez(path, **arrays)
    return path


def load_npz(path) -> dict[str, np.ndarray]:
    """Read a file written by :func:`save_npz`.

    Returns:
      ``{field: np.ndarray}`` with the stored dtypes and shapes.
    """
    with np.load(os.fspath(path), allow_pickle=False) as data:
        return {name: data[name] for name in data.files}


def csv_columns() -> list[tuple[str, str]]:
    """The CSV columns: ``(column name, unit)`` in file order."""
    cols = []
    for f in TRAJECTORY_FIELDS:
        if f in PER_WHEEL_FIELDS:
            cols += [(f"{f}_{w}", FIELD_UNITS[f]) for w in WHEELS]
        else:
            cols.append((f, FIELD_UNITS[f]))
    return cols


def save_csv(path, traj) -> str:
    """Write a single-run trajectory to CSV, one row per time sample.

    The header is one line of ``name [unit]`` cells (:func:`csv_columns`).
    Values are written with ``%.9g`` for float32 and narrower, ``%.17g``
    otherwise, which reads back exactly.

    Args:
      path: file name.
      traj: a single-run :class:`~evjax.trajectory.Trajectory` (fields (T,)
        and (T, 4)) or a mapping of its fields.

    Returns:
      The path written.

    Raises:
      ValueError: for a batched trajectory (write it with :func:`save_npz`).
    """
    arrays = trajectory_arrays(traj)
    lead = _check_shapes(arrays)
    if len(lead) != 1:
        raise ValueError(
            f"traj: save_csv writes a single run, got a batch with leading axes {lead}; use save_npz"
        )
    cols = []
    for f, a in arrays.items():
        cols += [a[:, i] for i in range(4)] if f in PER_WHEEL_FIELDS else [a]
    table = np.stack([np.asarray(c, dtype=np.float64) for c in cols], axis=1)
    wide = any(np.dtype(a.dtype).itemsize > 4 for a in arrays.values())
    fmt = "%.17g" if wide else "%.9g"
    header = ",".join(f"{name} [{unit}]" for name, unit in csv_columns())
    path = os.fspath(path)
    np.savetxt(path, table, fmt=fmt, delimiter=",", header=header, comments="")
    return path


def load_csv(path, *, dtype=np.float64) -> dict[str, np.ndarray]:
    """Read a file written by :func:`save_csv` back into trajectory fields.

    Args:
      path: file name.
      dtype: dtype of the returned arrays (a float32 run reads back exactly
        with ``dtype=np.float32``).

    Returns:
      ``{field: array}`` with per-wheel fields reassembled to (T, 4).

    Raises:
      ValueError: if the header does not match :func:`csv_columns`.
    """
    path = os.fspath(path)
    with open(path) as fh:
        header = fh.readline().strip()
    want = ",".join(f"{name} [{unit}]" for name, unit in csv_columns())
    if header != want:
        raise ValueError(f"{path}: unexpected CSV header {header[:80]!r}...")
    table = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float64, ndmin=2)
    out, col = {}, 0
    for f in TRAJECTORY_FIELDS:
        width = 4 if f in PER_WHEEL_FIELDS else 1
        block = table[:, col : col + width]
        out[f] = (block if width == 4 else block[:, 0]).astype(dtype)
        col += width
    return out


def trajectory_nbytes(batch: int, samples: int, itemsize: int = 4) -> int:
    """Bytes of a trajectory with ``batch`` runs of ``samples`` samples each.

    Every sample holds the scalar fields plus four values per per-wheel
    field (42 numbers).
    """
    per_sample = len(TRAJECTORY_FIELDS) - len(PER_WHEEL_FIELDS) + 4 * len(PER_WHEEL_FIELDS)
    return int(batch) * int(samples) * per_sample * int(itemsize)


# ----------------------------------------------------------------------------
# Tables of named columns (logs, input files)

_HEADER_CELL = re.compile(r"^\s*([^\[\]]*?)\s*(?:\[\s*([^\]]*?)\s*\])?\s*$")


def same_unit(a: str, b: str) -> bool:
    """Whether two unit strings name the same unit (``m/s^2``, ``m/s2``,
    ``m s-2``; ``N m``, ``N*m``, ``Nm``): spaces and ``*`` are ignored."""
    norm = lambda u: u.replace(" ", "").replace("*", "").replace("m/s2", "m/s^2").replace("s-2", "/s^2")  # noqa: E731
    return norm(a) == norm(b)


def _read_csv_columns(path: str, units: Mapping[str, str], error: type[Exception]):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise error(f"{path}: empty file (expected a header line of column names)")
    header = rows[0]
    names = []
    for j, cell in enumerate(header):
        m = _HEADER_CELL.match(cell)
        name, unit = (m.group(1), m.group(2)) if m else (cell.strip(), None)
        if not name:
            raise error(f"{path}: header cell {j + 1} is empty (every column needs a name)")
        if unit is not None and name in units and not same_unit(unit, units[name]):
            raise error(
                f"{path}: column {name!r}: unit [{unit}] is not the format's SI unit [{units[name]}]; "
                "convert the column (the format is SI only)"
            )
        if name in names:
            raise error(f"{path}: column {name!r} appears twice in the header")
        names.append(name)
    body = rows[1:]
    while body and not any(c.strip() for c in body[-1]):
        body.pop()  # trailing blank lines carry no data
    data = np.empty((len(body), len(names)))
    for i, row in enumerate(body):
        line = i + 2
        if len(row) != len(names):
            raise error(
                f"{path}: row {i} (line {line} of the file) has {len(row)} cell(s), the header has "
                f"{len(names)} columns (columns of different lengths)"
            )
        for j, cell in enumerate(row):
            text = cell.strip()
            if text == "":
                data[i, j] = np.nan
                continue
            try:
                data[i, j] = float(text)
            except ValueError:
                raise error(
                    f"{path}: column {names[j]!r}, row {i} (line {line} of the file): cannot read {text!r} "
                    "as a number"
                ) from None
    return {name: data[:, j] for j, name in enumerate(names)}, np.arange(len(body)) + 2


def _read_npz_columns(path: str, error: type[Exception]):
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 - whatever np.load rejects, say which file
        raise error(f"{path}: not a readable .npz archive ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise error(f"{path}: a single .npy array; expected an .npz archive of named columns")
    with data:
        return {name: data[name] for name in data.files}


def read_columns(
    path, *, units: Mapping[str, str] | None = None, error: type[Exception] = ValueError
) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """Read a table of named columns from a ``.csv`` or ``.npz`` file, as it is.

    CSV: a header line of ``name [unit]`` cells (or bare names), then one
    row per sample, every row with one cell per column; an empty cell
    reads as NaN (so a column may be shorter than the others, padded with
    empty cells), trailing blank lines are dropped. A header unit is
    compared with ``units[name]`` where the name is known, and a unit
    other than that SI unit is refused rather than converted (the formats
    are SI only: a silent conversion would hide a mislabelled column).
    npz: one array per name, shapes and dtypes as stored.

    Nothing is checked beyond the file's own structure: which columns a
    format needs, their lengths and their values are the caller's checks.

    Args:
      path: the file; the format follows the extension.
      units: the SI unit of each column name the format knows.
      error: the exception type raised (a ``ValueError`` subclass of the
        caller's format), its message naming the file, and the column,
        the row (0-based) and the file line where they apply.

    Returns:
      ``({name: array}, lines)``: the columns (float64 (N,) arrays from a
      CSV), and for a CSV the file line of each row (``None`` for npz).

    Raises:
      error: an unreadable file, a bad header or cell, or an unknown
        extension.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".csv":
        return _read_csv_columns(path, units or {}, error)
    if ext == ".npz":
        return _read_npz_columns(path, error), None
    raise error(f"{path}: unknown table format {ext!r}; expected .csv or .npz")
