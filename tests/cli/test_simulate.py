"""Tests of ``evjax simulate`` and ``evjax maneuvers`` (:mod:`evjax.cli.simulate`).

Commands run in-process through ``main([...])`` with short horizons
(0.5 s single run, 4 x 0.3 s batch, 0.05 s with the 'dtc' drive); the
module-scoped fixtures run each command once and several tests inspect
its outputs. References: the trajectory's own fields (the CSV reads back
equal to the NPZ, the batch's summary bounds the kept samples' peaks), the
manoeuvre's set-up (20 m/s under speed control), the registry's names.
Replays (``--inputs``) and manoeuvre files (``--maneuver FILE.toml``) are
compared with :func:`evjax.simulate` of the manoeuvre itself, 1 s long.
"""

import csv
import json
import math
import os
import re

import numpy as np
import pytest

import evjax
from evjax import cli, io
from evjax import maneuvers as mv
from evjax.maneuvers import list_maneuvers
from evjax.trajectory import PER_WHEEL_FIELDS, TRAJECTORY_FIELDS
from tests import _inputs_cases as cases
from tests._plots import SINGLE_PNGS, is_png


@pytest.fixture(scope="module")
def single_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("single")
    rc = cli.main(["simulate", "--maneuver", "paper", "--duration", "0.5", "--out", str(out)])
    return rc, out


@pytest.fixture(scope="module")
def batch_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("batch")
    rc = cli.main(
        [
            "simulate",
            "--maneuver",
            "random",
            "--batch",
            "4",
            "--duration",
            "0.3",
            "--seed",
            "3",
            "--out",
            str(out),
        ]
    )
    return rc, out


def test_simulate_writes_npz_with_all_fields(single_run):
    rc, out = single_run
    assert rc == 0
    data = io.load_npz(out / "trajectory.npz")
    assert list(data) == list(TRAJECTORY_FIELDS)
    for name, value in data.items():
        assert value.shape == ((500, 4) if name in PER_WHEEL_FIELDS else (500,)), name
        assert np.isfinite(value).all(), name
    np.testing.assert_allclose(data["time"], np.arange(500) * 1e-3, rtol=0, atol=1e-6)
    # The paper manoeuvre starts straight at 20 m/s under speed control.
    assert data["vx"][0] == pytest.approx(20.0)
    assert abs(data["vx"][-1] - 20.0) < 0.5


def test_simulate_csv_matches_npz(single_run):
    _, out = single_run
    with open(out / "trajectory.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    assert len(body) == 500
    expected = []
    for f in TRAJECTORY_FIELDS:
        if f in PER_WHEEL_FIELDS:
            expected += [f"{f}_{w} [{io.FIELD_UNITS[f]}]" for w in ("FL", "FR", "RL", "RR")]
        else:
            expected.append(f"{f} [{io.FIELD_UNITS[f]}]")
    assert header == expected
    assert header[0] == "time [s]" and "slip_angle_RR [rad]" in header and "Fz_FL [N]" in header
    npz = io.load_npz(out / "trajectory.npz")
    # Every value reads back exactly (9 significant digits for float32).
    back = io.load_csv(out / "trajectory.csv", dtype=npz["time"].dtype)
    for f in TRAJECTORY_FIELDS:
        np.testing.assert_array_equal(back[f], npz[f], err_msg=f)
    table = np.array(body, dtype=np.float64)
    np.testing.assert_array_equal(
        table[:, header.index("Fx_RL [N]")].astype(npz["Fx"].dtype), npz["Fx"][:, 2]
    )


def test_simulate_writes_plots_and_metadata(single_run):
    _, out = single_run
    pngs = {p.name for p in out.glob("*.png")}
    assert pngs == SINGLE_PNGS
    assert all(is_png(out / p) and (out / p).stat().st_size > 5000 for p in pngs)
    meta = json.loads((out / "run.json").read_text())
    assert meta["settings"]["maneuver"] == "paper"
    assert meta["num_steps"] == 500 and meta["samples"] == 500
    assert "trajectory.npz" in meta["files"]


def test_batch_has_leading_axis(batch_run):
    rc, out = batch_run
    assert rc == 0
    data = io.load_npz(out / "trajectory.npz")
    assert list(data) == list(TRAJECTORY_FIELDS)
    # Default batch stride 10: 300 steps -> 30 samples, every 10 ms.
    for name, value in data.items():
        assert value.shape == ((4, 30, 4) if name in PER_WHEEL_FIELDS else (4, 30)), name
    np.testing.assert_allclose(data["time"][0], np.arange(30) * 1e-2, atol=1e-6)
    # Random manoeuvres differ from each other.
    assert len(np.unique(data["vx"][:, 0])) == 4
    assert not (out / "trajectory.csv").exists()
    assert {"batch_histograms.png", "batch_paths.png"} <= {p.name for p in out.glob("*.png")}
    summary = np.loadtxt(out / "summary.csv", delimiter=",", skiprows=1)
    assert summary.shape == (4, 8)
    # Statistics over every step: the peaks at least those of the kept
    # samples; the final speed that of the final state (t = 0.3 s), 10 ms
    # after the last kept sample, so within 10 ms of the peak acceleration.
    peak_ay, peak_ax, final_speed = summary[:, 1], summary[:, 2], summary[:, 5]
    assert np.all(peak_ay >= np.abs(data["ay"]).max(axis=1) * (1 - 1e-5))
    assert np.all(peak_ax >= np.abs(data["ax"]).max(axis=1) * (1 - 1e-5))
    last = np.hypot(data["vx"][:, -1], data["vy"][:, -1])
    assert np.all(np.abs(final_speed - last) <= np.hypot(peak_ax, peak_ay) * 0.01 + 1e-4)
    assert np.any(final_speed != last)


def test_batch_chunks_report_progress(tmp_path, capsys, monkeypatch):
    # 3 manoeuvres in chunks of 2: the last chunk is drawn at full size and
    # trimmed, so both chunks share one compiled shape; 50 steps keep it cheap.
    from evjax import parallel

    calls = []
    monkeypatch.setattr(parallel, "one_kernel_loops", lambda: calls.append(True) or True)
    rc = cli.main(
        [
            "simulate",
            "--maneuver",
            "random",
            "--batch",
            "3",
            "--chunk",
            "2",
            "--duration",
            "0.05",
            "--stride",
            "5",
            "--one-kernel-loops",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    err = capsys.readouterr().err
    assert "2/3 manoeuvres" in err and "3/3 manoeuvres" in err and "vehicle-steps/s" in err and "ETA" in err
    data = io.load_npz(tmp_path / "trajectory.npz")
    assert data["vx"].shape == (3, 10)
    assert calls == [True]  # --one-kernel-loops asks for them before anything runs


def test_maneuvers_lists_all(capsys):
    assert cli.main(["maneuvers"]) == 0
    out = capsys.readouterr().out
    lines = out.strip().splitlines()
    names = [line.split()[0] for line in lines]
    assert names == [n for n, _ in list_maneuvers()]
    for required in (
        "paper",
        "step_steer",
        "sine_with_dwell",
        "double_lane_change",
        "constant_radius",
        "full_acceleration",
        "regen_braking",
        "split_mu_braking",
        "mu_step",
        "random",
    ):
        assert required in names
    assert all(len(line.split(maxsplit=1)) == 2 for line in lines)  # every line has a description


@pytest.mark.parametrize(
    "argv, option",
    [
        (["simulate", "--maneuver", "no_such_thing"], "--maneuver"),
        (["simulate", "--maneuver", "paper", "--dt", "-0.001"], "--dt"),
        (["simulate", "--maneuver", "paper", "--dt", "0"], "--dt"),
        (["simulate", "--maneuver", "paper", "--duration", "0"], "--duration"),
        (["simulate", "--maneuver", "paper", "--duration", "-2"], "--duration"),
        (["simulate", "--maneuver", "paper", "--duration", "nan"], "--duration"),
        (["simulate", "--maneuver", "random", "--batch", "0"], "--batch"),
        (["simulate", "--maneuver", "random", "--batch", "-3"], "--batch"),
        (["simulate", "--maneuver", "paper", "--batch", "4"], "--batch"),
        (["simulate", "--maneuver", "paper", "--stride", "0"], "--stride"),
        (["simulate", "--maneuver", "paper", "--duration", "0.5", "--stride", "7"], "--stride"),
        (["simulate", "--maneuver", "paper", "--tire", "slick"], "--tire"),
        (["simulate"], "--maneuver"),
        # The drive's own checks come before any output, for every kind of run.
        (["simulate", "--maneuver", "paper", "--drive", "dtc", "--dt", "3.3e-5", "--duration", "0.01"],
         "--drive dtc"),
        (["simulate", "--maneuver", "random", "--batch", "2", "--drive", "dtc", "--dt", "3.3e-5",
          "--duration", "0.01"], "--drive dtc"),
        (["simulate", "--maneuver", "paper", "--drive", "dtc", "--dt", "3.3e-5", "--duration", "0.01",
          "--sweep", "m=1000,1200"], "--drive dtc"),
    ],
)
def test_bad_arguments_exit_2(argv, option, tmp_path, capsys):
    rc = cli.main(argv + ["--out", str(tmp_path / "x")])
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert option in lines[0] and "error" in lines[0]
    assert "Traceback" not in captured.err
    assert not (tmp_path / "x").exists()


def test_cli_simulate_drive_dtc(tmp_path):
    rc = cli.main(
        ["simulate", "--maneuver", "paper", "--drive", "dtc", "--duration", "0.05", "--out", str(tmp_path)]
    )
    assert rc == 0
    data = np.load(tmp_path / "trajectory.npz")
    assert data["torque"].shape == (50, 4) and np.isfinite(data["torque"]).all()
    assert math.isclose(float(data["vx"][-1]), 20.0, rel_tol=0.01)
    motor = np.load(tmp_path / "motor.npz")
    assert motor["torque"].shape == (50, 4) and motor["time"].shape == (50,)
    np.testing.assert_allclose(motor["torque"] * 3.0, data["torque"], rtol=1e-5, atol=1e-3)


# ----------------------------------------------------------------------------
# Replayed inputs (--inputs) and manoeuvre files (--maneuver FILE.toml)


def _direct(man):
    """The trajectory of ``man`` as ``evjax simulate`` runs it (default car, lag drive, rk4)."""
    config = evjax.SimConfig(integrator="rk4", drive="lag", output_stride=1)
    traj = evjax.simulate(evjax.default_params("dugoff"), man, config)
    return {f: np.asarray(getattr(traj, f)) for f in TRAJECTORY_FIELDS}


@pytest.mark.parametrize("ext", ["csv", "npz"])
def test_replay_at_the_same_dt_reproduces_the_trajectory(tmp_path, ext, capsys):
    """Every field equal to the direct run's within 4 float32 ulps of its
    peak (the manoeuvre reads back bit for bit; measured: equal)."""
    man = cases.busy()
    path = mv.write_inputs(tmp_path / f"busy.{ext}", man)
    out = tmp_path / "out"
    assert cli.main(["simulate", "--inputs", str(path), "--out", str(out)]) == 0
    assert (
        "used as they are at dt 0.001 s (no interpolation); v0 18 m/s from the v0 column"
        in capsys.readouterr().out
    )
    got, want = io.load_npz(out / "trajectory.npz"), _direct(man)
    assert list(got) == list(TRAJECTORY_FIELDS)
    for name in TRAJECTORY_FIELDS:
        x, y = got[name], want[name]
        assert x.shape == y.shape and x.dtype == y.dtype == np.float32, name
        tol = 4 * np.finfo(np.float32).eps * np.abs(y).max()
        np.testing.assert_allclose(x, y, rtol=0, atol=tol, err_msg=name)
    run = json.loads((out / "run.json").read_text())
    assert run["inputs"]["file"] == os.path.abspath(path) and run["inputs"]["v0_source"] == "v0 column"
    assert run["inputs"]["interpolation"].startswith("none") and run["inputs"]["rate_hz"] == pytest.approx(
        1000.0
    )


def test_replay_at_100_hz_with_linear_interpolation(tmp_path, capsys):
    """10 ms samples of smooth signals replayed at 1 ms: every field within
    2 e of its peak up to the last sample time, e = (2 pi f p)^2 / 8 =
    4.9e-4 the steer sine's relative interpolation bound (as in
    tests/maneuvers/test_inputs.py; measured 5.6e-4 at most)."""
    path = mv.write_inputs(tmp_path / "smooth100.csv", cases.smooth(every=10))
    out = tmp_path / "out"
    assert cli.main(["simulate", "--inputs", str(path), "--out", str(out)]) == 0
    line = capsys.readouterr().out
    assert "100 rows at 100 Hz (period 0.01 s), resampled onto dt 0.001 s by linear interpolation" in line
    got, want = io.load_npz(out / "trajectory.npz"), _direct(cases.smooth())
    e = (2 * np.pi * cases.STEER_FREQUENCY * 0.01) ** 2 / 8
    for name in TRAJECTORY_FIELDS:
        x, y = got[name][:991], want[name][:991]
        assert np.abs(x - y).max() <= 2 * e * np.abs(y).max(), name
    run = json.loads((out / "run.json").read_text())
    assert run["inputs"]["interpolation"] == "linear" and run["inputs"]["rate_hz"] == pytest.approx(100.0)
    assert run["settings"]["interpolation"] == "linear"


def test_maneuver_file_runs_its_builder(tmp_path, monkeypatch):
    (tmp_path / "fast_step.toml").write_text(
        'format = 1\nmaneuver = "step_steer"\n[args]\nspeed = 25.0\nay = 5.0\nduration = 3.0\n'
    )
    monkeypatch.chdir(tmp_path)
    assert cli.main(["simulate", "--maneuver", "fast_step.toml", "--duration", "1"]) == 0
    out = tmp_path / "evjax_out" / "fast_step"  # the default folder: the file's name
    got, want = io.load_npz(out / "trajectory.npz"), _direct(mv.step_steer(speed=25.0, ay=5.0, duration=1.0))
    for name in TRAJECTORY_FIELDS:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    record = json.loads((out / "run.json").read_text())["maneuver_file"]
    assert record == dict(
        file=str(tmp_path / "fast_step.toml"),
        maneuver="step_steer",
        args=dict(speed=25.0, ay=5.0, duration=3.0),
    )


def _one_error_line(capsys, rc):
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err and captured.out == ""
    return lines[0]


@pytest.mark.parametrize("case", cases.BAD_CSV, ids=[c[0] for c in cases.BAD_CSV])
def test_bad_inputs_file_exits_2_naming_file_column_row(tmp_path, capsys, case):
    _, edit, message = case
    path = mv.write_inputs(tmp_path / "bad.csv", cases.small())
    edit(path)
    out = tmp_path / "x"
    line = _one_error_line(capsys, cli.main(["simulate", "--inputs", path, "--out", str(out)]))
    assert line.startswith(f"evjax simulate: error: --inputs: {path}: "), line
    assert re.search(message, line), line
    assert not out.exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--batch", "4"], r"--batch: not with --inputs"),
        (["--duration", "0.5"], r"--duration: not with --inputs"),
        (["--maneuver", "paper"], r"--maneuver: not allowed with argument --inputs"),
        (["--interpolation", "cubic"], r"--interpolation: invalid choice"),
    ],
)
def test_inputs_option_conflicts_exit_2(tmp_path, capsys, extra, message):
    path = mv.write_inputs(tmp_path / "good.csv", cases.small())
    out = tmp_path / "x"
    line = _one_error_line(capsys, cli.main(["simulate", "--inputs", path, *extra, "--out", str(out)]))
    assert re.search(message, line), line
    assert not out.exists()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--inputs", "no_such.csv"], r"--inputs: no_such.csv: no such inputs file"),
        (["--maneuver", "paper", "--interpolation", "previous"], r"--interpolation: only with --inputs"),
        (["--maneuver", "no_such.toml"], r"--maneuver: no_such.toml: no such manoeuvre file"),
        (["--maneuver", "BAD", "--batch", "3"], r"--batch: needs --maneuver random, not a manoeuvre file"),
        (["--maneuver", "BAD"], r"--maneuver: .*bad.toml: key 'args.sped': not an argument of paper"),
    ],
)
def test_bad_source_exits_2(tmp_path, capsys, argv, message):
    bad = tmp_path / "bad.toml"
    bad.write_text('format = 1\nmaneuver = "paper"\n[args]\nsped = 3.0\n')
    argv = [str(bad) if a == "BAD" else a for a in argv]
    out = tmp_path / "x"
    line = _one_error_line(capsys, cli.main(["simulate", *argv, "--out", str(out)]))
    assert re.search(message, line), line
    assert not out.exists()
