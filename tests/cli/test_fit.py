"""Tests of ``evjax fit`` (:mod:`evjax.cli.fit`): its outputs and its errors.

The log is the Dugoff log of tests/_fit_cases.py (simulated once per
process, shared with tests/identification/test_fit.py), written as CSV;
two iterations check the table, fit.json and the plots. Refused logs and
options give one error line and exit status 2.
"""

import json

from evjax import cli
from evjax.estimation.log import write_log


def test_cli_fit_writes_table_json_and_plots(tmp_path, capsys, dugoff_log):
    log, _ = dugoff_log
    path = write_log(tmp_path / "log.csv", log)
    out = tmp_path / "out"
    args = ["fit", str(path), "--free", "cx,cy,mu", "--loss", "huber", "--steps", "2", "--out", str(out)]
    rc = cli.main(args)
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "std. error" in captured.out and "cy_rear" in captured.out
    assert "fit: iteration" in captured.err
    meta = json.loads((out / "fit.json").read_text())
    assert set(meta["parameters"]) == {"cx_front", "cx_rear", "cy_front", "cy_rear", "mu"}
    assert meta["iterations"] == 2 and len(meta["loss_history"]) == 2
    assert {"fit_signals_0.png", "loss.png", "fit.json"} <= {p.name for p in out.iterdir()}
    assert meta["tire"] == "dugoff" and "excitation: front axle" in captured.out
    assert set(meta["excitation"]) == {"friction_use", "tire_friction_use", "slip_ratio", "slip_angle"}
    # A Magic Formula name with a Dugoff fit: refused before the log is fitted.
    for extra in ([], ["--tire", "dugoff"]):
        assert cli.main(["fit", str(path), "--free", "cy,c_y", *extra, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "--free" in err and "'c_y' is a parameter of the Magic Formula" in err, err
    # Bad arguments: one error line, exit status 2.
    assert cli.main(["fit", str(path), "--free", "cz"]) == 2
    assert "--free" in capsys.readouterr().err
    assert cli.main(["fit", str(tmp_path / "missing.csv")]) == 2
    assert "no such log file" in capsys.readouterr().err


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
