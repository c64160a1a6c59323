"""Tests of ``evjax params`` (:mod:`evjax.cli.params`) and of ``--params`` on the commands.

References: the default parameters (``params show`` reads back equal to
them), and the fit's own output (the car ``evjax fit`` writes carries the
values of its fit.json, and ``simulate`` and ``estimate`` given that file
record exactly those values as the ones they ran). Bad files give one
error line that names the file and the key, and exit status 2.
"""

import json
import sys

import jax
import numpy as np

import evjax
from evjax import cli
from evjax.estimation.log import write_log
from evjax.vehicle_file import params_from_dict

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def test_params_show_reads_back_as_the_default_car(capsys):
    assert cli.main(["params", "show"]) == 0
    p = params_from_dict(tomllib.loads(capsys.readouterr().out))
    default = evjax.default_params()
    for a, b in zip(jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves(default), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert cli.main(["params", "show", "--preset", "mbds", "--tire", "magic"]) == 0
    text = capsys.readouterr().out
    assert 'model = "magic"' in text and "m = 982.0  # kg" in text


def test_params_check_and_bad_files(tmp_path, capsys):
    good = tmp_path / "car.toml"
    assert cli.main(["params", "show"]) == 0
    good.write_text(capsys.readouterr().out.replace("m = 1562.0", "m = 1800.0"))
    assert cli.main(["params", "check", str(good)]) == 0
    assert "m = 1800 kg" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text("format = 1\n[vehicle]\nm = 0.0\n")
    for argv in (["params", "check", str(bad)],
                 ["simulate", "--maneuver", "paper", "--params", str(bad), "--out", str(tmp_path / "s")],
                 ["fit", "example", "--params", str(bad), "--out", str(tmp_path / "f")]):
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(bad) in err and "vehicle.m: must be > 0" in err, err
    assert not (tmp_path / "s").exists() and not (tmp_path / "f").exists()
    assert cli.main(["params", "check", str(tmp_path / "none.toml")]) == 2
    assert "no such vehicle file" in capsys.readouterr().err


def test_fitted_values_flow_into_simulate_and_estimate(tmp_path, capsys, dugoff_log):
    log, _ = dugoff_log
    path = write_log(tmp_path / "log.csv", log)
    car = tmp_path / "car.toml"
    assert cli.main(["params", "show"]) == 0
    car.write_text(capsys.readouterr().out)
    fit_dir = tmp_path / "fit"
    argv = ["fit", str(path), "--free", "cx,cy,mu", "--loss", "huber", "--steps", "2", "--params", str(car),
            "--out", str(fit_dir)]
    assert cli.main(argv) == 0, capsys.readouterr().err
    meta = json.loads((fit_dir / "fit.json").read_text())
    assert meta["vehicle"]["file"] == str(car.resolve())
    fitted = {k: v["value"] for k, v in meta["parameters"].items()}
    written = (fit_dir / "params.toml").read_text()
    assert "cy_front fitted" in written and "mu fitted" in written  # values, errors, start as comments
    road = tomllib.loads(written)["road"]
    assert np.float32(road["mu"]) == np.float32(fitted["mu"]) == np.float32(meta["mu"])  # fitted, exactly
    want = dict(cx=[fitted["cx_front"], fitted["cx_rear"]], cy=[fitted["cy_front"], fitted["cy_rear"]])

    sim_dir, est_dir = tmp_path / "sim", tmp_path / "est"
    params = str(fit_dir / "params.toml")
    assert cli.main(["simulate", "--maneuver", "paper", "--duration", "0.5", "--params", params,
                     "--out", str(sim_dir)]) == 0
    argv = ["estimate", "--duration", "1", "--no-ekf", "--params", params, "--out", str(est_dir)]
    assert cli.main(argv) == 0
    capsys.readouterr()
    for used in (json.loads((sim_dir / "run.json").read_text())["vehicle"],
                 json.loads((est_dir / "errors.json").read_text())["vehicle"]):
        assert used["file"].endswith("params.toml")
        for field, values in want.items():
            # The float32 values the fit reported, exactly.
            assert np.array_equal(np.float32(used["values"]["tire"][field]), np.float32(values)), field
    # A simulated manoeuvre keeps its own road and says that the file's is not used.
    assert json.loads((est_dir / "errors.json").read_text())["mu_source"] == "default gains"


def test_the_fitted_friction_is_what_estimate_assumes_on_a_log(tmp_path, capsys, dugoff_log):
    log, _ = dugoff_log
    path = str(write_log(tmp_path / "log.csv", log))
    car = tmp_path / "car.toml"
    assert cli.main(["params", "show"]) == 0
    car.write_text(capsys.readouterr().out + "[road]\nmu = 0.75\n")
    fit_dir = tmp_path / "fit"
    # mu held (not free): the file's road friction is the fit's, and is written on.
    argv = ["fit", path, "--free", "cy", "--steps", "2", "--params", str(car), "--out", str(fit_dir)]
    assert cli.main(argv) == 0, capsys.readouterr().err
    meta = json.loads((fit_dir / "fit.json").read_text())
    assert meta["mu"] == 0.75 and meta["mu_source"] == f"{car} [road]"
    fitted = str(fit_dir / "params.toml")
    assert tomllib.loads((fit_dir / "params.toml").read_text())["road"]["mu"] == 0.75
    for extra, mu, source in (([], 0.75, f"{fitted} [road]"), (["--mu", "0.6"], 0.6, "--mu")):
        est_dir = tmp_path / f"est{len(extra)}"
        argv = ["estimate", "--log", path, "--no-ekf", "--params", fitted, "--out", str(est_dir), *extra]
        assert cli.main(argv) == 0
        out = capsys.readouterr().out
        errors = json.loads((est_dir / "errors.json").read_text())
        assert np.float32(errors["gains"]["mu"]) == np.float32(mu) and errors["mu_source"] == source
        assert f"mu = {mu:g} ({source})" in out
