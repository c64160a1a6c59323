"""Tests of the command line (evjax.cli), the trajectory writers (evjax.io)
and the plots (evjax.plotting).

Commands run in-process through ``main([...])`` with short horizons
(0.5 s single run, 4 x 0.3 s batch, the demo's --quick), so the whole file
compiles four rollouts; the module-scoped fixtures run each command once and
several tests inspect its outputs. One subprocess test checks the installed
console script.
"""

import csv
import json
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from evjax import cli, io, plotting
from evjax.cli.common import one_kernel_wanted, use_compile_cache
from evjax.cli.parser import _build_parser
from evjax.maneuvers import list_maneuvers
from evjax.simulator import PER_WHEEL_FIELDS, TRAJECTORY_FIELDS

SINGLE_PNGS = {
    "path.png",
    "velocity.png",
    "yaw_rate_steer.png",
    "acceleration.png",
    "slip_ratio.png",
    "slip_angle.png",
    "Fx.png",
    "Fy.png",
    "Fz.png",
    "torque.png",
    "wheel_speed.png",
    "mu.png",
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path):
    with open(path, "rb") as fh:
        return fh.read(8) == PNG_MAGIC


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
    assert all(_is_png(out / p) and (out / p).stat().st_size > 5000 for p in pngs)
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




@pytest.mark.parametrize(
    "argv, wanted",
    [
        (["simulate", "--maneuver", "random", "--batch", "30000"], True),  # 3e8 vehicle-steps
        (["simulate", "--maneuver", "random", "--batch", "10000"], False),  # 1e8
        (["simulate", "--maneuver", "random", "--batch", "10000", "--duration", "20"], True),
        (["simulate", "--maneuver", "random", "--batch", "10000", "--dt", "0.002", "--duration", "20"],
         False),
        (["simulate", "--maneuver", "random", "--batch", "30000", "--no-one-kernel-loops"], False),
        (["simulate", "--maneuver", "random", "--batch", "3", "--one-kernel-loops"], True),
        (["simulate", "--maneuver", "step_steer"], False),
        (["tune"], False),
        (["tune", "--one-kernel-loops"], True),
    ],
)
def test_one_kernel_loops_by_itself_for_big_batches(argv, wanted, capsys, monkeypatch):
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")  # the automatic choice is for CPUs
    args = _build_parser().parse_args(argv)
    assert one_kernel_wanted(args) is wanted
    said = "one-kernel loops on" in capsys.readouterr().err
    assert said == (wanted and "--one-kernel-loops" not in argv)  # the automatic choice is announced


def test_one_kernel_loops_not_by_itself_where_an_accelerator_may_run(monkeypatch):
    big = ["simulate", "--maneuver", "random", "--batch", "30000"]
    monkeypatch.setenv("JAX_PLATFORMS", "cuda")
    assert one_kernel_wanted(_build_parser().parse_args(big)) is False
    assert one_kernel_wanted(_build_parser().parse_args(big + ["--one-kernel-loops"])) is True
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    assert one_kernel_wanted(_build_parser().parse_args(big)) is True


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


def test_help_exits_0(capsys):
    assert cli.main(["--help"]) == 0
    assert "simulate" in capsys.readouterr().out


def test_demo_quick(tmp_path, capsys):
    rc = cli.main(["demo", "--quick", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    paper = tmp_path / "paper"
    assert {"trajectory.npz", "trajectory.csv", "run.json"} <= {p.name for p in paper.iterdir()}
    assert SINGLE_PNGS <= {p.name for p in paper.glob("*.png")}
    assert io.load_npz(paper / "trajectory.npz")["vx"].shape == (2000,)
    batch = tmp_path / "random_batch"
    data = io.load_npz(batch / "trajectory.npz")
    assert data["ay"].shape == (20, 200)
    assert (batch / "batch_histograms.png").exists()
    assert "peak |ay|" in out and "friction limit" in out and "vehicle-steps/s" in out
    assert str(tmp_path) in out
    meta = json.loads((batch / "run.json").read_text())
    assert meta["batch"] == 20 and 0.0 <= meta["stats"]["reached_limit_fraction"] <= 1.0


def test_demo_stages_are_a_list():
    names = [name for name, _ in cli.DEMO_STAGES]
    assert names[:2] == ["paper", "random_batch"]
    assert all(callable(fn) for _, fn in cli.DEMO_STAGES)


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


def test_batch_summary_values_and_plot_from_summary(tmp_path):
    b, t = 3, 5
    traj = {f: np.zeros((b, t, 4) if f in PER_WHEEL_FIELDS else (b, t)) for f in TRAJECTORY_FIELDS}
    traj["ay"][0, 2] = -7.0
    traj["slip_ratio"][1, 3, 2] = -0.3  # past the 0.2 slip-ratio threshold
    traj["slip_angle"][2, 1, 0] = 0.05  # below the 0.1 rad threshold
    traj["vx"][:, -1] = [3.0, 4.0, 0.0]
    traj["vy"][:, -1] = [4.0, 3.0, 0.0]
    s = plotting.batch_summary(traj)
    np.testing.assert_allclose(s["peak_abs_ay"], [7.0, 0.0, 0.0])
    np.testing.assert_allclose(s["final_speed"], [5.0, 5.0, 0.0])
    assert s["reached_limit"].tolist() == [False, True, False]
    traj["X"][2, 3] = np.nan
    s = plotting.batch_summary(traj)
    assert s["finite"].tolist() == [True, True, False] and np.isnan(s["peak_abs_ay"][2])
    paths = plotting.plot_batch_summary(s, tmp_path)
    assert [p.split("/")[-1] for p in paths] == ["batch_histograms.png"] and _is_png(paths[0])


def test_console_script_maneuvers():
    exe = shutil.which("evjax")
    cmd = [exe, "maneuvers"] if exe else [sys.executable, "-m", "evjax", "maneuvers"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert {n for n, _ in list_maneuvers()} == {line.split()[0] for line in proc.stdout.splitlines()}


def test_compile_cache_folder_by_option_environment_and_default(tmp_path):
    home = str(tmp_path / "xdg")
    assert cli.compile_cache_dir(None, {"XDG_CACHE_HOME": home}) == str(tmp_path / "xdg" / "evjax" / "xla")
    assert cli.compile_cache_dir(None, {}) == str(pathlib.Path.home() / ".cache" / "evjax" / "xla")
    for off in ("off", " OFF ", "0", "no", "false", "None", ""):
        assert cli.compile_cache_dir(None, {cli.COMPILE_CACHE_ENV: off, "XDG_CACHE_HOME": home}) is None, off
        assert cli.compile_cache_dir(off, {cli.COMPILE_CACHE_ENV: str(tmp_path)}) is None, off
    env = {cli.COMPILE_CACHE_ENV: str(tmp_path / "env"), "XDG_CACHE_HOME": home}
    assert cli.compile_cache_dir(None, env) == str(tmp_path / "env")
    assert cli.compile_cache_dir(str(tmp_path / "opt"), env) == str(tmp_path / "opt")  # the option wins
    assert cli.compile_cache_dir("rel/dir", {}) == str(pathlib.Path.cwd() / "rel" / "dir")


def _cli_subprocess(args, env_extra, cwd):
    unset = ("EVJAX_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR")
    env = {k: v for k, v in os.environ.items() if k not in unset}
    env.update(env_extra, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "evjax", *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def test_compile_cache_second_run_is_served_from_it_with_the_same_results(tmp_path):
    cache = tmp_path / "cache"
    run = ["simulate", "--maneuver", "step_steer", "--duration", "0.3"]
    # JAX_LOG_COMPILES makes JAX report each persistent-cache hit on stderr.
    log = {"JAX_LOG_COMPILES": "1"}
    first = _cli_subprocess(["--compile-cache", str(cache), *run, "--out", "a"], log, tmp_path)
    assert first.returncode == 0, first.stderr
    assert "Persistent compilation cache hit" not in first.stderr
    assert any(cache.iterdir()), "the first run cached nothing"
    second = _cli_subprocess(run + ["--out", "b"], {cli.COMPILE_CACHE_ENV: str(cache), **log}, tmp_path)
    assert second.returncode == 0, second.stderr
    assert "Persistent compilation cache hit" in second.stderr
    a, b = np.load(tmp_path / "a" / "trajectory.npz"), np.load(tmp_path / "b" / "trajectory.npz")
    assert sorted(a.files) == sorted(b.files)
    for key in a.files:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_compile_cache_leaves_a_configured_jax_cache_alone(tmp_path):
    # This process's cache is set (tests/conftest.py), as JAX_COMPILATION_CACHE_DIR
    # or a calling program would set it: evjax neither replaces it nor makes its folder.
    import jax

    before = jax.config.jax_compilation_cache_dir
    assert before
    assert use_compile_cache(str(tmp_path / "ours")) is None
    assert jax.config.jax_compilation_cache_dir == before and not (tmp_path / "ours").exists()


def test_compile_cache_off_or_unusable_runs_without_one(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    run = ["maneuvers"]
    bad = _cli_subprocess(["--compile-cache", str(blocker / "sub"), *run], {}, tmp_path)
    assert bad.returncode == 0, bad.stderr
    assert "compile cache off: cannot use" in bad.stderr and str(blocker / "sub") in bad.stderr
    xdg = tmp_path / "xdg"
    off = _cli_subprocess(run, {cli.COMPILE_CACHE_ENV: "off", "XDG_CACHE_HOME": str(xdg)}, tmp_path)
    assert off.returncode == 0 and off.stderr == "", off.stderr
    assert not xdg.exists()
    default = _cli_subprocess(run, {"XDG_CACHE_HOME": str(xdg)}, tmp_path)
    assert default.returncode == 0, default.stderr
    assert (xdg / "evjax" / "xla").is_dir()


def test_bad_log_names_its_file_once_and_prints_plain_numbers(tmp_path, capsys):
    """A log whose time steps back: one line that names the file once and
    the times as plain numbers (not NumPy reprs such as np.float64(0.02))."""
    path = tmp_path / "back.csv"
    times = (0.0, 0.01, 0.02, 0.015, 0.03)
    rows = ["time,vx,ax,ay,yaw_rate,steer"] + [f"{t},20.0,0.0,0.5,0.02,0.01" for t in times]
    path.write_text("\n".join(rows) + "\n")
    rc = cli.main(["fit", str(path), "--lateral", "--out", str(tmp_path / "fit")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert err.count(str(path)) == 1, err
    assert "np.float" not in err and "t = 0.015 s does not come after t = 0.02 s" in err, err
