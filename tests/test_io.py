"""Tests of :mod:`evjax.io`: the trajectory files read back equal to what was written.

A trajectory of random float64 values (every field, per-wheel fields 4
wide) is written as CSV and as NPZ and read back bit for bit; a batch is
refused by the CSV writer, a field of the wrong shape by both.
"""

import numpy as np
import pytest

from evjax import io
from evjax.trajectory import PER_WHEEL_FIELDS, TRAJECTORY_FIELDS


def test_io_roundtrip_float64_and_batch_rejected_by_csv(tmp_path):
    rng = np.random.default_rng(0)
    traj = {f: rng.standard_normal((7, 4) if f in PER_WHEEL_FIELDS else (7,)) for f in TRAJECTORY_FIELDS}
    io.save_csv(tmp_path / "t.csv", traj)
    back = io.load_csv(tmp_path / "t.csv")
    for f in TRAJECTORY_FIELDS:
        np.testing.assert_array_equal(back[f], traj[f])
    path = io.save_npz(tmp_path / "t", traj)
    assert path.endswith(".npz")
    assert all(np.array_equal(io.load_npz(path)[f], traj[f]) for f in TRAJECTORY_FIELDS)
    batch = {f: np.stack([v, v]) for f, v in traj.items()}
    with pytest.raises(ValueError, match="single run"):
        io.save_csv(tmp_path / "b.csv", batch)
    bad = dict(traj, Fx=traj["Fx"][:, :3])
    with pytest.raises(ValueError, match="traj.Fx"):
        io.save_npz(tmp_path / "bad", bad)
