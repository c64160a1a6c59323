"""Tests of evjax.estimation.log: the one log type and its file format (reading, validation, writing).

Every kind of bad log gives a LogError that names the column and the row;
nothing is changed when a log is read (round trips are exact), and masked
values stay NaN and are marked. No simulation: the logs here are built
from closed-form, kinematically consistent signals.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from evjax.estimation.log import (
    LOG_COLUMNS,
    SIGNAL_FIELDS,
    Log,
    LogError,
    column_names,
    log_from_columns,
    read_log,
    validate_log,
    write_log,
)

R = 0.294  # wheel radius of the default vehicle [m]
L = 2.525  # its wheelbase [m]


def _columns(n=400, dt=0.01, speed=20.0):
    """A consistent log: vx, wheel speeds R omega = vx, ay = r vx (kinematic turn)."""
    t = np.arange(n) * dt
    vx = speed + 2.0 * np.sin(2 * np.pi * 0.2 * t)
    ax = 2.0 * 2 * np.pi * 0.2 * np.cos(2 * np.pi * 0.2 * t)
    steer = 0.03 * np.sin(2 * np.pi * 0.5 * t)
    r = vx * steer / L
    cols = dict(time=t, steer=steer, yaw_rate=r, ax=ax, ay=r * vx, vx=vx, vy=0.01 * np.sin(t))
    for i, w in enumerate(column_names("wheel_speed")):
        cols[w] = vx / R * (1.0 + 0.002 * i)
    for i, c in enumerate(column_names("torque")):
        cols[c] = 100.0 + 10.0 * i + 50.0 * np.sin(t)
    return cols


def _write_csv(path, cols, *, units=True):
    names = list(cols)
    units_of = dict(LOG_COLUMNS)
    header = ",".join(f"{c} [{units_of[c]}]" if units and c in units_of else c for c in names)
    table = np.stack([cols[c] for c in names], axis=1)
    np.savetxt(path, table, fmt="%.17g", delimiter=",", header=header, comments="")
    return path


@pytest.mark.parametrize("ext", [".csv", ".npz", ".mat"])
def test_round_trip_is_exact(tmp_path, ext):
    if ext == ".mat":
        pytest.importorskip("scipy")
    cols = _columns()
    log = log_from_columns(cols, source="mem")
    path = write_log(tmp_path / f"log{ext}", log)
    back = read_log(path)
    assert back.fields() == log.fields()
    for name in log.fields():
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name))
    assert back.wheel_speed.shape == (400, 4) and not back.valid
    assert back.dt == 0.01


def test_csv_without_units_and_extra_columns_kept(tmp_path):
    cols = _columns()
    cols["temperature"] = np.full(400, 21.5)
    log = read_log(_write_csv(tmp_path / "a.csv", cols, units=False))
    np.testing.assert_array_equal(log.extra["temperature"], cols["temperature"])
    np.testing.assert_array_equal(log.steer, cols["steer"])


def test_npz_per_wheel_arrays(tmp_path):
    cols = _columns()
    ws = np.stack([cols.pop(c) for c in column_names("wheel_speed")], axis=1)
    np.savez(tmp_path / "a.npz", wheel_speed=ws, **cols)
    np.testing.assert_array_equal(read_log(tmp_path / "a.npz").wheel_speed, ws)


def test_missing_columns(tmp_path):
    cols = _columns()
    del cols["ay"]
    with pytest.raises(LogError, match=r"missing column\(s\) \['ay'\]"):
        read_log(_write_csv(tmp_path / "a.csv", cols))
    cols = _columns()
    del cols["torque_RL"]
    with pytest.raises(LogError, match="torque_RL"):
        log_from_columns(cols)
    cols = {k: v for k, v in _columns().items() if not k.startswith(("wheel_speed", "torque"))}
    with pytest.raises(LogError, match="lateral-only"):
        log_from_columns(cols)
    log = log_from_columns(cols, require_wheels=False)
    assert log.wheel_speed is None and not log.has_wheels


def test_non_monotonic_time_names_row_and_line(tmp_path):
    cols = _columns()
    t = cols["time"].copy()
    t[50], t[51] = t[51], t[50]
    cols["time"] = t
    with pytest.raises(LogError, match=r"'time', row 51 \(line 53 of the file\).*strictly increasing"):
        read_log(_write_csv(tmp_path / "a.csv", cols))


def test_irregular_time():
    cols = _columns()
    cols["time"] = cols["time"].copy()
    cols["time"][120:] += 0.004
    with pytest.raises(LogError, match=r"'time', row 120: step 0.014 s .*irregular"):
        log_from_columns(cols)


def test_gap_refused_or_masked():
    cols = _columns()
    keep = np.r_[0:200, 203:400]
    cut = {k: v[keep] for k, v in cols.items()}
    with pytest.raises(LogError, match=r"row 200: a gap of 3 missing sample\(s\)"):
        log_from_columns(cut)
    log = log_from_columns(cut, mask_missing=True)
    assert log.num_samples == 400
    np.testing.assert_allclose(log.time, cols["time"], atol=1e-12)
    bad = ~log.valid_mask("ay")
    assert np.flatnonzero(bad).tolist() == [200, 201, 202]
    assert np.isnan(log.ay[200:203]).all()
    np.testing.assert_array_equal(log.ay[keep], cols["ay"][keep])
    assert (~log.valid_mask("wheel_speed")).sum() == 12
    assert any("gap" in n for n in log.notes)


def test_nan_and_empty_cells_refused_or_masked(tmp_path):
    cols = _columns()
    cols["ay"] = cols["ay"].copy()
    cols["ay"][17] = np.nan
    path = _write_csv(tmp_path / "a.csv", cols)
    with pytest.raises(LogError, match=r"column 'ay', row 17 \(line 19 of the file\): missing value"):
        read_log(path)
    # An empty cell is the same missing value.
    text = (tmp_path / "a.csv").read_text().replace("nan", "")
    (tmp_path / "b.csv").write_text(text)
    with pytest.raises(LogError, match=r"column 'ay', row 17"):
        read_log(tmp_path / "b.csv")
    log = read_log(tmp_path / "b.csv", mask_missing=True)
    assert np.flatnonzero(~log.valid_mask("ay")).tolist() == [17]
    assert np.isnan(log.ay[17])
    others = np.r_[0:17, 18:400]
    np.testing.assert_array_equal(log.ay[others], cols["ay"][others])
    np.testing.assert_array_equal(log.yaw_rate, cols["yaw_rate"])
    with pytest.raises(ValueError, match="masked"):
        validate_log(log)


def test_columns_of_different_lengths(tmp_path):
    cols = _columns()
    path = _write_csv(tmp_path / "a.csv", cols)
    lines = path.read_text().splitlines()
    lines[10] = ",".join(lines[10].split(",")[:-2])
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogError, match=r"row 9 \(line 11 of the file\) has 13 cell\(s\), the header has 15"):
        read_log(path)
    cols["vx"] = cols["vx"][:-5]
    np.savez(tmp_path / "a.npz", **cols)
    with pytest.raises(LogError, match=r"column 'vx' has 395 rows, column 'time' has 400"):
        read_log(tmp_path / "a.npz")


def test_non_numeric_cell(tmp_path):
    path = _write_csv(tmp_path / "a.csv", _columns())
    lines = path.read_text().splitlines()
    cells = lines[5].split(",")
    cells[2] = "abc"
    lines[5] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogError, match=r"column 'yaw_rate', row 4 \(line 6 of the file\): cannot read 'abc'"):
        read_log(path)


def test_wrong_unit_in_header(tmp_path):
    path = _write_csv(tmp_path / "a.csv", _columns())
    text = path.read_text().replace("steer [rad]", "steer [deg]", 1)
    path.write_text(text)
    with pytest.raises(LogError, match=r"column 'steer': unit \[deg\] is not the format's SI unit \[rad\]"):
        read_log(path)


@pytest.mark.parametrize(
    "column, factor, match",
    [
        ("steer", 180 / np.pi * 10, r"column 'steer', row \d+: .*degrees"),  # 0.3 rad peak in degrees
        ("yaw_rate", 180 / np.pi * 10, r"column 'yaw_rate', row \d+: .*deg/s"),
        ("wheel_speed", 60 / (2 * np.pi), r"column 'wheel_speed_FL', row 0: .*rpm"),
        ("ay", 100.0, r"column 'ay', row \d+: .*3 g"),
    ],
)
def test_unit_errors_out_of_range(column, factor, match):
    cols = _columns()
    for c in column_names(column):
        cols[c] = cols[c] * factor
    with pytest.raises(LogError, match=match):
        log_from_columns(cols)


def test_unit_errors_caught_by_cross_checks():
    cols = _columns()
    cols["vx"] = cols["vx"] * 3.6  # 72 km/h: within range, but not R omega
    with pytest.raises(LogError, match="vx looks like km/h"):
        log_from_columns(cols)
    cols = _columns(speed=8.0)
    # A gentle turn (r up to 0.048 rad/s, ay = r vx) with the yaw rate in
    # deg/s: a peak of 2.7, within range, but 57 times ay / vx.
    cols["yaw_rate"] = np.rad2deg(0.4 * cols["yaw_rate"])
    cols["ay"] = 0.4 * cols["ay"]
    with pytest.raises(LogError, match="deg/s"):
        log_from_columns(cols)
    log_from_columns(cols, check_units=False)


def test_log_is_a_pytree_and_its_arrays_are_the_estimators_input():
    """The signals are the leaves (the metadata is static); arrays() casts the
    signals alone, and a jitted function takes a log whole."""
    log = log_from_columns(dict(_columns(), brand=np.arange(400.0)), source="a.csv")
    leaves, tree = jax.tree_util.tree_flatten(log)
    back = jax.tree_util.tree_unflatten(tree, leaves)
    assert isinstance(back, Log) and back.source == "a.csv" and set(back.extra) == {"brand"}
    for f in SIGNAL_FIELDS:
        a, b = getattr(back, f), getattr(log, f)
        assert (a is None) == (b is None) and (a is None or np.array_equal(a, b)), f
    arrays = log.arrays(jnp.float32)
    assert arrays.source == "" and not arrays.extra and arrays.gnss_speed is None
    assert arrays.wheel_speed.dtype == jnp.float32 and arrays.wheel_speed.shape == (400, 4)
    np.testing.assert_allclose(np.asarray(arrays.torque), log.torque, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(arrays.vx), log.vx, rtol=1e-6)
    doubled = jax.jit(lambda x: x.replace(ay=2.0 * x.ay))(arrays)
    np.testing.assert_allclose(np.asarray(doubled.ay), 2.0 * log.ay, rtol=1e-6, atol=1e-6)
    validate_log(arrays)
