"""Tests of ``evjax demo`` (:mod:`evjax.cli.demo`): its quick run and its stages.

The quick run writes each stage's files (the paper manoeuvre's trajectory
and plots, the random batch's summary) and prints the batch's numbers;
the stages are a list, the estimation stage after the paper manoeuvre.
"""

import json

from evjax import cli, io
from tests._plots import SINGLE_PNGS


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


def test_demo_has_an_estimation_stage():
    names = [name for name, _ in cli.DEMO_STAGES]
    assert "estimation" in names and names.index("estimation") > names.index("paper")
