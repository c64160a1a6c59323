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
"""

from __future__ import annotations

import os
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
