"""Tests of :mod:`evjax.maneuvers.inputs` and :mod:`evjax.maneuvers.file`.

References: the manoeuvre written is the one read back, leaf by leaf and
bit for bit; a 100 Hz file of smooth signals resampled linearly onto 1 ms
is within the interpolation error bound p^2 max|x''| / 8 of the signals
themselves (closed-form derivatives, tests/_inputs_cases.py), and its
simulation within twice the steer's relative bound of the 1 ms run's; a
piecewise-constant file held by ``previous`` is the 1 ms manoeuvre
exactly; a manoeuvre file is its builder called with its arguments, bit
for bit; each bad file is refused with a message naming the file, the
column and the row (typed in tests/_inputs_cases.py).
"""

import re

import jax
import numpy as np
import pytest

import evjax
from evjax import maneuvers as mv
from evjax.maneuvers.file import ManeuverFileError, read_maneuver_spec
from evjax.maneuvers.inputs import InputError, read_inputs_file
from evjax.trajectory import TRAJECTORY_FIELDS
from tests import _inputs_cases as cases

FIELDS = (
    "steer",
    "torque",
    "brake",
    "mu",
    "slope",
    "v_ref",
    "speed_control",
    "path_follow",
    "path",
    "path_ds",
    "v0",
)


def assert_same_maneuver(a, b):
    assert a.dt == b.dt
    for name in FIELDS:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)


@pytest.mark.parametrize("ext", ["csv", "npz"])
def test_written_inputs_read_back_exactly(tmp_path, ext):
    man = cases.busy()
    path = mv.write_inputs(tmp_path / f"busy.{ext}", man)
    info = read_inputs_file(path, dt=1e-3)
    assert_same_maneuver(info.maneuver, man)
    assert info.interpolation is None and info.rows == 1000 and info.v0_source == "v0 column"
    assert info.notes == () and info.ignored == ()


def test_csv_path_longer_than_the_signals(tmp_path):
    # busy() has 120 path points; 50 steps leave the time column shorter than the path's.
    man = cases.busy(steps=50)
    path = mv.write_inputs(tmp_path / "short.csv", man)
    assert_same_maneuver(mv.read_inputs(path, dt=1e-3), man)


def test_100hz_linear_within_the_interpolation_bound(tmp_path):
    """Signals sampled every 10 ms, replayed at 1 ms: within p^2 max|x''| / 8
    (+ float32 rounding) of the 1 ms signals up to the last sample time, the
    last sample held after it; the trajectory within 2 e of each field's
    peak, e = (2 pi f p)^2 / 8 = 4.9e-4 the steer's relative bound (the
    response to a sine interpolates as the sine does; the factor 2 covers the
    tires' nonlinearity; measured 5.6e-4 at most, in slip_angle)."""
    p, dt = 0.01, 1e-3
    fine, coarse = cases.smooth(), cases.smooth(every=10)
    path = mv.write_inputs(tmp_path / "smooth100.csv", coarse)
    info = read_inputs_file(path, dt=dt)
    man = info.maneuver
    assert info.interpolation == "linear" and info.period == pytest.approx(p) and man.num_steps == 1000
    last = 991  # steps at t <= t_last = 0.99 s
    w = 2 * np.pi * cases.STEER_FREQUENCY
    second = dict(
        steer=cases.STEER_AMPLITUDE * w**2,
        torque=1.2 * 100 * np.pi**2,
        mu=0.2 * np.pi**2,
        slope=0.02 * np.pi**2,
    )
    for name, x2 in second.items():
        got, want = np.asarray(getattr(man, name)), np.asarray(getattr(fine, name))
        rounding = 4 * np.finfo(np.float32).eps * np.abs(want).max()
        assert np.abs(got - want)[:last].max() <= p**2 * x2 / 8 + rounding, name
        np.testing.assert_array_equal(got[last:], np.broadcast_to(got[last - 1], got[last:].shape))
    e = (w * p) ** 2 / 8
    params = evjax.default_params("dugoff")
    a, b = evjax.simulate(params, fine), evjax.simulate(params, man)
    for name in TRAJECTORY_FIELDS:
        x, y = np.asarray(getattr(a, name))[:last], np.asarray(getattr(b, name))[:last]
        assert np.abs(x - y).max() <= 2 * e * np.abs(x).max(), name


def test_previous_holds_piecewise_constant_inputs_exactly(tmp_path):
    fine, coarse = cases.staircase()
    path = mv.write_inputs(tmp_path / "stairs.npz", coarse)
    held = read_inputs_file(path, dt=1e-3, interpolation="previous")
    assert held.interpolation == "previous"
    assert_same_maneuver(held.maneuver, fine)
    linear = mv.read_inputs(path, dt=1e-3, interpolation="linear")
    assert not np.array_equal(np.asarray(linear.steer), np.asarray(fine.steer))


def test_steps_cover_the_rows_periods(tmp_path):
    """N rows of period p give round(N p / dt) steps: 100 rows of 10 ms are 500 steps of 2 ms."""
    path = mv.write_inputs(tmp_path / "s.csv", cases.smooth(every=10))
    assert mv.read_inputs(path, dt=2e-3).num_steps == 500


def test_defaults_a_recorded_log_and_a_resampled_path(tmp_path):
    t = np.arange(20) * 0.01
    cols = {
        "time": t,
        "steer": 0.01 + 0 * t,
        "vx": 12.0 + t,
        "yaw_rate": 0 * t,
        "v_ref": 15.0 + 0 * t,
        "path_X": np.array([0.0, 10.0, 10.5]),
        "path_Y": np.array([0.0, 0.0, 0.0]),
    }
    cols["path_X"] = np.pad(cols["path_X"], (0, 17), constant_values=np.nan)
    cols["path_Y"] = np.pad(cols["path_Y"], (0, 17), constant_values=np.nan)
    for f in ("torque", "brake", "mu"):
        for w in ("FL", "FR", "RL", "RR"):
            cols[f"{f}_{w}"] = 0.5 + 0 * t
    path = tmp_path / "log.csv"
    np.savetxt(path, np.stack(list(cols.values()), axis=1), delimiter=",", header=",".join(cols), comments="")
    with open(path) as fh:
        text = fh.read().replace("nan", "")
    path.write_text(text)
    info = read_inputs_file(path, dt=0.01)
    man = info.maneuver
    assert info.v0_source == "vx column" and float(man.v0) == 12.0
    assert info.ignored == ("vx", "yaw_rate")
    np.testing.assert_array_equal(np.asarray(man.speed_control), 1.0)  # v_ref without speed_control
    np.testing.assert_array_equal(np.asarray(man.path_follow), 0.0)  # a path without path_follow
    assert float(man.path_ds) == 0.5 and man.path.shape == (22, 2)  # 10.5 m at 0.5 m: 22 points
    np.testing.assert_allclose(np.asarray(man.path)[:, 0], np.arange(22) * 0.5)
    assert len(info.notes) == 4, info.notes


@pytest.mark.parametrize("case", cases.BAD_CSV, ids=[c[0] for c in cases.BAD_CSV])
def test_bad_csv_is_refused_naming_file_column_row(tmp_path, case):
    _, edit, message = case
    path = mv.write_inputs(tmp_path / "bad.csv", cases.small())
    edit(path)
    with pytest.raises(InputError) as err:
        mv.read_inputs(path, dt=1e-3)
    text = str(err.value)
    assert "\n" not in text and text.startswith(f"{path}: "), text
    assert re.search(message, text), text


def test_bad_npz_is_refused(tmp_path):
    good = {k: v for k, v in np.load(mv.write_inputs(tmp_path / "g.npz", cases.small())).items()}
    path = tmp_path / "bad.npz"
    np.savez(path, **dict(good, steer=good["steer"][:9]))
    with pytest.raises(InputError, match=r"bad.npz: column 'steer' has 9 rows, column 'time' has 10"):
        mv.read_inputs(path, dt=1e-3)
    np.savez(path, **dict(good, brake=good["brake"][:, :3]))
    with pytest.raises(InputError, match=r"column 'brake': a per-wheel array must be \(T, 4\)"):
        mv.read_inputs(path, dt=1e-3)
    bad = good["brake"].copy()
    bad[7, 2] = -5.0
    np.savez(path, **dict(good, brake=bad))
    with pytest.raises(InputError, match=r"column 'brake_RL', row 7: -5 N m; must be >= 0"):
        mv.read_inputs(path, dt=1e-3)


# ----------------------------------------------------------------------------
# Manoeuvre files


def _toml(tmp_path, text):
    path = tmp_path / "m.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "name, args",
    [
        ("step_steer", dict(speed=25.0, ay=5.0, duration=1.0)),
        ("double_lane_change", dict(offset=3.0, path_ds=0.25, duration=1.0)),
        ("random", dict(seed=7, duration=1.0)),
    ],
)
def test_maneuver_file_is_its_builder(tmp_path, name, args):
    lines = "\n".join(f"{k} = {v!r}" for k, v in args.items())
    path = _toml(tmp_path, f'format = 1\nmaneuver = "{name}"\n[args]\n{lines}\n')
    got = mv.read_maneuver_file(path, dt=1e-3)
    want = getattr(mv, name)(**args) if name != "random" else mv.build("random", duration=1.0, seed=7)
    assert_same_maneuver(got, want)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_maneuver_file_duration_argument_wins(tmp_path):
    path = _toml(tmp_path, 'format = 1\nmaneuver = "paper"\n[args]\nduration = 3.0\nspeed = 15\n')
    assert mv.read_maneuver_file(path, dt=1e-3).num_steps == 3000
    man = mv.read_maneuver_file(path, dt=1e-3, duration=0.5)
    assert_same_maneuver(man, mv.paper(duration=0.5, speed=15.0))


@pytest.mark.parametrize(
    "text, message",
    [
        ('format = 1\nmaneuver = "paper"\nspeed = 3.0\n', r"key 'speed': unknown"),
        ('maneuver = "paper"\n', r"key 'format': missing"),
        ('format = 2\nmaneuver = "paper"\n', r"key 'format': 2"),
        (
            'format = 1\nmaneuver = "slalom"\n',
            r"key 'maneuver': unknown manoeuvre 'slalom'; one of paper, step_steer",
        ),
        (
            'format = 1\nmaneuver = "paper"\n[args]\nsped = 3.0\n',
            r"key 'args.sped': not an argument of paper; its arguments are speed, amplitude, pulse_width",
        ),
        (
            'format = 1\nmaneuver = "paper"\n[args]\ndt = 0.01\n',
            r"key 'args.dt': not an argument of paper \(the time step",
        ),
        (
            'format = 1\nmaneuver = "paper"\n[args]\nspeed = "fast"\n',
            r"key 'args.speed': expected a number, got 'fast'",
        ),
        (
            'format = 1\nmaneuver = "random"\n[args]\nseed = 1.5\n',
            r"key 'args.seed': expected an integer, got 1.5",
        ),
        (
            'format = 1\nmaneuver = "paper"\n[args]\nduration = -1.0\n',
            r"key 'args': paper\(duration=-1.0\): duration",
        ),
        (
            'format = 1\nmaneuver = "step_steer"\n[args]\nrise = 0.0\n',
            r"key 'args': step_steer\(rise=0.0\): maneuver.steer",
        ),
        ("format = 1\nmaneuver = [\n", r"not valid TOML"),
    ],
)
def test_bad_maneuver_file_names_file_and_key(tmp_path, text, message):
    path = _toml(tmp_path, text)
    with pytest.raises(ManeuverFileError, match=message) as err:
        mv.read_maneuver_file(path, dt=1e-3, duration=None)
    assert str(err.value).startswith(f"{path}: ")


def test_maneuver_spec_converts_integers_for_float_arguments(tmp_path):
    spec = read_maneuver_spec(_toml(tmp_path, 'format = 1\nmaneuver = "paper"\n[args]\nspeed = 15\n'))
    assert spec == ("paper", {"speed": 15.0}) and isinstance(spec.args["speed"], float)
