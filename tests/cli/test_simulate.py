"""Tests of ``evjax simulate`` and ``evjax maneuvers`` (:mod:`evjax.cli.simulate`).

Commands run in-process through ``main([...])`` with short horizons
(0.5 s single run, 4 x 0.3 s batch, 0.05 s with the 'dtc' drive); the
module-scoped fixtures run each command once and several tests inspect
its outputs. References: the trajectory's own fields (the CSV reads back
equal to the NPZ, the batch's summary bounds the kept samples' peaks), the
manoeuvre's set-up (20 m/s under speed control), the registry's names.
"""

import csv
import json
import math

import numpy as np
import pytest

from evjax import cli, io
from evjax.maneuvers import list_maneuvers
from evjax.trajectory import PER_WHEEL_FIELDS, TRAJECTORY_FIELDS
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
