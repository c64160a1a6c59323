"""Tests of ``evjax estimate`` (:mod:`evjax.cli.estimate`).

Commands run in-process through ``main([...])`` on short horizons: the
paper manoeuvre for 2 s (the truth simulated with the Magic Formula tire,
measured with the default sensors), the bundled real log for 20 s. The
module-scoped fixture runs the default command once and several tests read
its files; the --gains runs reuse its compiled rollout and observer (same
shapes). References: the observer's and the EKF's errors on the 10 s
paper manoeuvre (tests/estimation/test_observer.py, tests/estimation/test_ekf.py: vx and vy
RMSE near 0.01 m/s), of which 2 s must stay within a few times; the
output folder must not exist after a refused command (every check comes
before anything is compiled or written).
"""

import contextlib
import io
import json

import numpy as np
import pytest

from evjax import cli
from evjax.estimation import load_estimates
from evjax.estimation.observer import default_gains, save_gains
from evjax.estimation.plots import PAPER_FIGURES

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SAMPLES = 200  # 2 s at the sensors' 100 Hz


def _run(argv):
    """``cli.main(argv)`` with its stdout captured: (rc, stdout)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(argv)
    return rc, buf.getvalue()


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("estimate")
    rc, stdout = _run(["estimate", "--maneuver", "paper", "--duration", "2", "--out", str(out)])
    return rc, stdout, out


def test_estimate_writes_files_with_finite_values(sim_run):
    rc, stdout, out = sim_run
    assert rc == 0, stdout
    names = {p.name for p in out.iterdir()}
    assert {"estimates.npz", "errors.json", "gains.png"} <= names
    assert {f[0] for f in PAPER_FIGURES} <= names
    for f in PAPER_FIGURES:
        with open(out / f[0], "rb") as fh:
            assert fh.read(8) == PNG_MAGIC, f[0]
    data = load_estimates(out / "estimates.npz")
    assert {"observer", "ekf", "truth", "meas"} <= set(data)
    for group in ("observer", "ekf"):
        for field in ("vx", "vy", "sideslip", "slip_ratio", "slip_angle", "Fx", "Fy", "Fz"):
            a = data[group][field]
            assert a.shape[0] == SAMPLES, (group, field)
            assert np.isfinite(a).all(), (group, field)
    assert data["observer"]["gain"].shape == (SAMPLES, 4)
    assert data["truth"]["vx"].shape == (SAMPLES,) and data["meas"]["wheel_speed"].shape == (SAMPLES, 4)
    np.testing.assert_allclose(data["observer"]["time"], data["truth"]["time"], atol=1e-6)


def test_estimate_errors_are_sane(sim_run):
    """errors.json holds both estimators' table; errors a few times the 10 s run's (about 0.01 m/s)."""
    _, stdout, out = sim_run
    meta = json.loads((out / "errors.json").read_text())
    assert meta["kind"] == "simulated" and meta["finite"] is True and meta["samples"] == SAMPLES
    assert set(meta["errors"]) == {"observer", "EKF"}
    for name in ("observer", "EKF"):
        err = meta["errors"][name]
        assert err["vx"]["rmse"] < 0.05 and err["vy"]["rmse"] < 0.05, (name, err["vx"], err["vy"])
        assert err["vx"]["max"] >= err["vx"]["rmse"] > 0
        assert err["Fy"]["rmse"] < 200.0, name
    assert meta["gains"]["k_vy"] == pytest.approx(float(default_gains().k_vy))
    # The table is printed: a header with both estimators and one row per signal.
    assert "observer RMSE" in stdout and "EKF RMSE" in stdout
    rows = {line.split()[0] for line in stdout.splitlines() if line.startswith("  ") and line.split()}
    assert {"vx", "vy", "sideslip", "slip_ratio", "Fy"} <= rows


def test_gains_file_is_used(sim_run, tmp_path):
    """Saved default gains reproduce the default run; a larger k_vy changes vy (and nothing breaks)."""
    _, _, out = sim_run
    base = load_estimates(out / "estimates.npz")["observer"]
    same = tmp_path / "same.json"
    save_gains(same, default_gains())
    rc, _ = _run(["estimate", "--duration", "2", "--no-ekf", "--gains", str(same),
                  "--out", str(tmp_path / "a")])
    assert rc == 0
    a = load_estimates(tmp_path / "a" / "estimates.npz")
    assert "ekf" not in a
    np.testing.assert_array_equal(a["observer"]["vy"], base["vy"])

    changed = tmp_path / "k_vy.json"
    save_gains(changed, default_gains()._replace(k_vy=default_gains().k_vy * 5.0))
    rc, stdout = _run(["estimate", "--duration", "2", "--no-ekf", "--gains", str(changed),
                       "--out", str(tmp_path / "b")])
    assert rc == 0
    b = load_estimates(tmp_path / "b" / "estimates.npz")["observer"]
    assert np.max(np.abs(b["vy"] - base["vy"])) > 1e-3
    meta = json.loads((tmp_path / "b" / "errors.json").read_text())
    assert meta["gains"]["k_vy"] == pytest.approx(5.0 * float(default_gains().k_vy))
    assert str(changed) in stdout


def _bad_gains(tmp_path, kind):
    path = tmp_path / f"{kind}.json"
    if kind == "missing_file":
        return tmp_path / "no_such_gains.json", "no such file"
    if kind == "not_json":
        path.write_text("k_vx = 2\n")
        return path, "not a JSON file"
    doc = json.loads(open(save_gains(path, default_gains())).read())
    if kind == "not_gains":
        doc = {"k_vx": 2.0}
        match = "not an evjax observer-gains file"
    elif kind == "missing_gain":
        del doc["gains"]["k_vy"]
        match = "k_vy"
    else:  # negative
        doc["gains"]["a_gate"] = -1.0
        match = "gains.a_gate"
    path.write_text(json.dumps(doc))
    return path, match


@pytest.mark.parametrize("kind", ["missing_file", "not_json", "not_gains", "missing_gain", "negative"])
def test_bad_gains_file_is_a_clear_error(tmp_path, capsys, kind):
    path, match = _bad_gains(tmp_path, kind)
    rc = cli.main(["estimate", "--duration", "1", "--gains", str(path), "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and "--gains" in err[0] and str(path) in err[0] and match in err[0], err
    assert "Traceback" not in err[0]
    assert not (tmp_path / "x").exists()


def test_log_mbds_on_a_short_segment(tmp_path):
    """The bundled real log, 20 s from 100 s (t = 250 s to 270 s): observer and linear KF against beta_true.

    Measured on this window: observer 0.79 deg RMSE, linear KF 0.95 deg,
    beta = 0 1.80 deg (whole log: 0.75 and 0.86 deg,
    experiments/real_log_sideslip.py). Bound 1.5 deg for both.
    """
    out = tmp_path / "log"
    rc, stdout = _run(["estimate", "--log", "mbds", "--start", "100", "--duration", "20", "--out", str(out)])
    assert rc == 0, stdout
    assert {"estimates.npz", "errors.json", "sideslip.png"} <= {p.name for p in out.iterdir()}
    data = load_estimates(out / "estimates.npz")
    assert {"observer", "lkf", "ref", "meas"} <= set(data)
    assert data["observer"]["sideslip"].shape == (2000,)
    for group in ("observer", "lkf"):
        assert np.isfinite(data[group]["sideslip"]).all(), group
    meta = json.loads((out / "errors.json").read_text())
    assert meta["kind"] == "log" and meta["baseline"] == "linear KF" and meta["samples"] == 2000
    assert meta["gains"]["mu"] == pytest.approx(1.2)
    for name in ("observer", "linear KF"):
        rmse = meta["errors"][name]["sideslip"]["rmse"]
        assert 0 < rmse < np.deg2rad(1.5), (name, np.rad2deg(rmse))
    assert "vx" not in meta["errors"]["observer"]  # vx is the log's, not an estimate
    assert "sideslip: RMSE" in stdout and "assumed" in stdout


def _bad_log(tmp_path, kind):
    if kind == "unknown_format":
        path = tmp_path / "log.txt"
        path.write_text("t,ay\n0,0\n")
        return ["--log", str(path)], "--log", "unknown log format '.txt'"
    if kind == "missing_file":
        return ["--log", str(tmp_path / "nope.npz")], "--log", "no such file"
    if kind == "missing_column":
        from evjax.estimation.mbds import MBDS_SIDESLIP_PATH

        with np.load(MBDS_SIDESLIP_PATH) as data:
            log = {k: data[k][:100] for k in data.files if k != "ay"}
        path = tmp_path / "short.npz"
        np.savez(path, **log)
        return ["--log", str(path)], "--log", "missing column(s) ['ay']"
    if kind == "not_npz":
        path = tmp_path / "fake.npz"
        path.write_text("hello")
        return ["--log", str(path)], "--log", "not a readable .npz"
    if kind == "past_end":
        return ["--log", "mbds", "--start", "540", "--duration", "20"], "--duration", "past the log's end"
    if kind == "start_outside":
        return ["--log", "mbds", "--start", "600"], "--start", "outside the log"
    if kind == "with_maneuver":
        return ["--log", "mbds", "--maneuver", "paper"], "--log", "not both"
    if kind == "with_seed":
        return ["--log", "mbds", "--seed", "3"], "--seed", "not with --log"
    if kind == "start_without_log":
        return ["--start", "3"], "--start", "only with --log"
    if kind == "unknown_maneuver":
        return ["--maneuver", "nope"], "--maneuver", "unknown"
    if kind == "duration_not_whole_periods":
        return ["--duration", "0.555"], "--duration", "sensors"
    raise AssertionError(kind)


BAD = ["unknown_format", "missing_file", "missing_column", "not_npz", "past_end", "start_outside",
       "with_maneuver", "with_seed", "start_without_log", "unknown_maneuver", "duration_not_whole_periods"]


@pytest.mark.parametrize("kind", BAD)
def test_bad_arguments_and_logs_exit_2(tmp_path, capsys, kind):
    argv, option, match = _bad_log(tmp_path, kind)
    rc = cli.main(["estimate"] + argv + ["--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith(f"evjax estimate: error: {option}") and match in err[0], err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("which", ["example", "real_csv"])
def test_log_files_of_the_format_give_the_python_apis_estimates(tmp_path, which):
    """``estimate --log`` reads the log format ``fit`` reads: the example log (wheel
    speeds: observer and EKF) and 10 s of the real log written as CSV (lateral-only:
    the observer at its vx, the linear KF), each equal to the Python API on the same
    log, bit for bit."""
    from evjax.estimation import run_on_log
    from evjax.estimation.log import read_log, write_log
    from evjax.estimation.mbds import read_mbds_log
    from evjax.params import default_params
    from identification.reference import EXAMPLE_LOG_PATH

    if which == "example":
        path = EXAMPLE_LOG_PATH
    else:
        path = write_log(tmp_path / "real.csv", read_mbds_log(duration=10.0))
    out = tmp_path / "out"
    rc, stdout = _run(["estimate", "--log", str(path), "--out", str(out)])
    assert rc == 0, stdout
    got = load_estimates(out / "estimates.npz")
    want = run_on_log(read_log(path, require_wheels=False), default_params("dugoff"))
    for field in ("vy", "sideslip"):
        assert np.array_equal(got["observer"][field], np.asarray(getattr(want["observer"], field))), field
    base = "ekf" if which == "example" else "lkf"
    assert want["baseline_name"] == ("EKF" if which == "example" else "linear KF")
    assert np.array_equal(got[base]["sideslip"], np.asarray(want["baseline"]["sideslip"]))
    errors = json.loads((out / "errors.json").read_text())["errors"]
    assert "sideslip" in errors["observer"]  # against the log's own reference
