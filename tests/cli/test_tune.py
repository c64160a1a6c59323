"""Tests of ``evjax tune`` (:mod:`evjax.cli.tune`): its outputs and its errors.

``evjax tune`` runs once (two steps) with the shapes of the tuning run of
tests/_tune_cases.py, after it, so that it reuses that run's compiled
functions; bad options give one error line and exit status 2, before any
output folder is made.
"""

import json

import pytest

from evjax import cli
from evjax.estimation.observer import ObserverGains, load_gains
from tests import _tune_cases
from tests._tune_cases import CONFIG


@pytest.fixture(scope="module")
def result():
    return _tune_cases.tuning_result()


def test_cli_tune(result, tmp_path, capsys):
    out = tmp_path / "tune"
    rc = cli.main(["tune", "--manoeuvres", str(CONFIG["manoeuvres"]), "--duration", str(CONFIG["duration"]),
                   "--paper-duration", str(CONFIG["paper_duration"]), "--steps", "2", "--seed", "0",
                   "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "tune: step 2/2" in captured.err and "elapsed" in captured.err
    assert "validation:" in captured.out and "paper:" in captured.out and "mu_low:" in captured.out
    assert {p.name for p in out.iterdir()} == {"gains.json", "tune.json", "loss.png"}
    g = load_gains(out / "gains.json")
    assert isinstance(g, ObserverGains)


@pytest.mark.parametrize(
    "argv, option, text",
    [
        (["--free", "k_vx,nope"], "--free", "unknown gain 'nope'"),
        (["--free", "k_vy,k_vy"], "--free", "twice"),
        (["--free", ","], "--free", "at least one"),
        (["--manoeuvres", "1"], "--manoeuvres", "at least 2"),
        (["--manoeuvres", "0"], "--manoeuvres", "must be > 0"),
        (["--steps", "0"], "--steps", "must be > 0"),
        (["--duration", "0.005"], "--duration", "multiple of 0.01"),
        (["--duration", "0.5"], "--duration", "leaves nothing"),
        (["--init", "/no/such/gains.json"], "--init", "gains.json"),
    ],
)
def test_cli_tune_bad_arguments(argv, option, text, tmp_path, capsys):
    rc = cli.main(["tune", *argv, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and option in lines[0] and text in lines[0] and "Traceback" not in err, err
    assert not (tmp_path / "x").exists()


def test_cli_tune_on_a_log_writes_gains_that_estimate_reads(tmp_path, capsys):
    out = tmp_path / "tune"
    window = ["--start", "100", "--duration", "20"]
    assert cli.main(["tune", "--log", "mbds", *window, "--steps", "20", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "free k_vy" in text and "sideslip RMSE on this window" in text
    assert {p.name for p in out.iterdir()} == {"gains.json", "tune.json", "sideslip.png"}
    tuned = load_gains(out / "gains.json")
    est = tmp_path / "est"
    assert cli.main(["estimate", "--log", "mbds", *window, "--gains", str(out / "gains.json"), "--no-ekf",
                     "--out", str(est)]) == 0
    errors = json.loads((est / "errors.json").read_text())
    assert errors["gains"]["k_vy"] == float(tuned.k_vy) != 0.2  # the tuned gain, not the default
    assert errors["mu_source"] == f"gains {out / 'gains.json'}"


@pytest.mark.parametrize(
    "argv, option",
    [
        (["--log", "mbds", "--manoeuvres", "8"], "--manoeuvres"),
        (["--log", "mbds", "--lr", "0.1"], "--lr"),
        (["--log", "/no/such/log.csv"], "--log"),
        (["--log", "mbds", "--free", "k_vz"], "--free"),
        (["--start", "3"], "--start"),
    ],
)
def test_cli_tune_on_a_log_bad_arguments(argv, option, tmp_path, capsys):
    rc = cli.main(["tune", *argv, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and option in lines[0] and "Traceback" not in err, err
    assert not (tmp_path / "x").exists()
