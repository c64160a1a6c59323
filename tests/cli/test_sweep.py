"""Tests of ``evjax simulate --sweep`` and ``--monte-carlo`` (:func:`evjax.cli.simulate.simulate_sweep`).

Commands run in-process through ``main([...])``. One 2 x 3 sweep (mass x
front cornering stiffness) of a 2.5 s step steer and one 6-member Monte
Carlo set of the same manoeuvre (the same batch shape: one compiled
rollout) are each run once per module and inspected by several tests.
References: single runs of :func:`evjax.simulate` with the parameters set
by hand (not through :mod:`evjax.sweep`), field by field within
:data:`tests._members.RTOL_FIELD` of each field's scale; the linear bicycle model's
steady yaw-rate gain.
"""

import contextlib
import csv
import io
import json

import jax.numpy as jnp
import numpy as np
import pytest

from evjax import SimConfig, cli, default_params, simulate
from evjax.maneuvers import build
from evjax.trajectory import TRAJECTORY_FIELDS
from tests._members import assert_member_equals
from tests._plots import is_png

DURATION = 2.5  # [s]: the yaw rate settles within 1 s of the step's end (0.65 s)
STRIDE = 10  # the default for a 2500-step sweep (gcd(2500, 10))
M = (1300.0, 1800.0)  # [kg]
CY_FRONT = (40e3, 50e3, 60e3)  # [N/rad], per tire
COMMAND = f"simulate --maneuver step_steer --duration {DURATION} --out".split()
SWEEP_M = f"m={M[0]:g},{M[1]:g}"


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(argv)
    return rc, out.getvalue(), err.getvalue()


def _read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=np.float64)


@pytest.fixture(scope="module")
def sweep_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    rc, stdout, stderr = _run(COMMAND + [str(out), "--sweep", SWEEP_M, "--sweep", "cy_front=40e3:60e3:3"])
    return rc, out, stdout, stderr


@pytest.fixture(scope="module")
def single_runs():
    """The six members simulated one by one, parameters set by hand: m, and the
    front entry of tire.cy (the rear keeps the default car's)."""
    base = default_params()
    man = build("step_steer", duration=DURATION)
    runs = {}
    for m in M:
        for cyf in CY_FRONT:
            p = base._replace(
                vehicle=base.vehicle._replace(m=jnp.asarray(m, jnp.float32)),
                tire=base.tire._replace(cy=jnp.asarray([cyf, float(base.tire.cy[1])], jnp.float32)),
            )
            runs[(m, cyf)] = simulate(p, man, SimConfig(output_stride=STRIDE))
    return runs


def test_sweep_writes_its_files(sweep_run):
    rc, out, stdout, stderr = sweep_run
    assert rc == 0, stderr
    names = {p.name for p in out.iterdir()}
    assert names == {"summary.csv", "trajectory.npz", "sweep_heatmaps.png", "run.json"}
    assert is_png(out / "sweep_heatmaps.png")
    assert "6/6 manoeuvres" in stderr and "ETA" in stderr  # progress, as for batches
    assert "sweep: 6 members (2 m x 3 cy_front)" in stdout and "peak |ay|:" in stdout
    assert stdout.strip().splitlines()[-1].startswith("wrote 4 files to")
    meta = json.loads((out / "run.json").read_text())
    assert meta["kind"] == "sweep" and meta["shape"] == [2, 3] and meta["members"] == 6
    assert meta["grid"] == {"m": list(M), "cy_front": list(CY_FRONT)}
    assert meta["settings"]["sweep"] == [SWEEP_M, "cy_front=40e3:60e3:3"]
    assert meta["vehicle"]["values"]["vehicle"]["m"] == 1562.0  # the base car


def test_summary_csv_holds_the_grid_first_parameter_slowest(sweep_run):
    _, out, _, _ = sweep_run
    header, table = _read_csv(out / "summary.csv")
    assert header[:4] == ["run", "m [kg]", "cy_front [N/rad]", "peak_abs_ay [m/s^2]"]
    assert header[-1] == "finite [bool]" and len(header) == 10
    want = [(m, c) for m in M for c in CY_FRONT]
    np.testing.assert_array_equal(table[:, 0], np.arange(6))
    np.testing.assert_array_equal(table[:, 1:3], np.array(want))
    assert table[:, -1].all()


def test_each_member_equals_its_single_run(sweep_run, single_runs):
    _, out, _, _ = sweep_run
    data = np.load(out / "trajectory.npz")
    assert list(data) == list(TRAJECTORY_FIELDS)
    assert data["vx"].shape == (6, round(DURATION * 1000 / STRIDE))
    for i, key in enumerate((m, c) for m in M for c in CY_FRONT):
        assert_member_equals(data, i, single_runs[key], f"member {i} {key}")


def test_yaw_rate_gain_follows_the_bicycle_model(sweep_run):
    """Steady state of the step steer: r / delta = (vx / L) / (1 + K vx^2),
    K = m / L^2 (lr / Cf - lf / Cr) with the axle stiffnesses Cf, Cr twice the
    per-tire cy (MODEL.md section 2). The car's tires stay in the Dugoff
    model's linear range at 4 m/s^2 (sigma < 1), where this is exact up to
    small-angle terms, the drive's slip and the last sample's residual
    transient; seen within 1.3 %, bound 3 %. Over the grid the gain spans
    4.4 to 7.7 1/s, so a value applied to the wrong member or axle misses it."""
    _, out, _, _ = sweep_run
    data = np.load(out / "trajectory.npz")
    _, table = _read_csv(out / "summary.csv")
    base = default_params()
    lf, lr = float(base.vehicle.lf), float(base.vehicle.lr)
    length = lf + lr
    cy_rear = float(base.tire.cy[1])
    gains = []
    for i, (m, cyf) in enumerate(table[:, 1:3]):
        vx, r, delta = data["vx"][i, -1], data["yaw_rate"][i, -1], data["steer"][i, -1]
        k = m / length**2 * (lr / (2 * cyf) - lf / (2 * cy_rear))
        want = (vx / length) / (1 + k * vx**2)
        assert r / delta == pytest.approx(want, rel=0.03), (m, cyf)
        gains.append(r / delta)
    assert max(gains) / min(gains) > 1.5


def test_one_parameter_summary_only(tmp_path):
    """``--summary-only``: summary.csv and the lines plot, no trajectory. At a
    fixed steer the heavier car understeers more (K grows with m), so its
    peak |ay| is lower: the statistics fall along the mass."""
    rc, _, stderr = _run(COMMAND + [str(tmp_path), "--sweep", "m=1300:1800:6", "--summary-only"])
    assert rc == 0, stderr
    assert {p.name for p in tmp_path.iterdir()} == {"summary.csv", "sweep_lines.png", "run.json"}
    header, table = _read_csv(tmp_path / "summary.csv")
    np.testing.assert_array_equal(table[:, 1], np.linspace(1300.0, 1800.0, 6))
    ay = table[:, header.index("peak_abs_ay [m/s^2]")]
    assert np.all(np.diff(ay) < 0), ay


@pytest.fixture(scope="module")
def mc_runs(tmp_path_factory):
    """The same 6-member Monte Carlo set twice (same seed), in two folders."""
    outs = []
    for name in ("mc1", "mc2"):
        out = tmp_path_factory.mktemp(name)
        rc, _, stderr = _run(
            COMMAND
            + [str(out)]
            + "--monte-carlo 6 --vary m=5% --vary h=0.05 --vary cy=45e3:55e3 --seed 11".split()
        )
        assert rc == 0, stderr
        outs.append(out)
    return outs


def test_monte_carlo_is_seeded(mc_runs):
    a, b = ((out / "summary.csv").read_text() for out in mc_runs)
    assert a == b
    header, table = _read_csv(mc_runs[0] / "summary.csv")
    assert header[1:4] == ["m [kg]", "h [m]", "cy [N/rad]"]
    assert len(np.unique(table[:, 1])) == 6 and ((table[:, 3] >= 45e3) & (table[:, 3] < 55e3)).all()
    assert {p.name for p in mc_runs[0].iterdir()} >= {"sweep_scatter.png", "trajectory.npz", "run.json"}
    meta = json.loads((mc_runs[0] / "run.json").read_text())
    assert meta["kind"] == "monte_carlo" and meta["seed"] == 11
    # 9 significant digits in the CSV: the float32 values simulated, exactly.
    np.testing.assert_array_equal(np.float32(meta["values"]), np.float32(table[:, 1:4]))


def test_monte_carlo_member_reproduces_when_run_singly(mc_runs):
    """Members 0 and 5: their values as summary.csv writes them (9 digits: the
    float32 values exactly), set by hand (cy on both axles), simulated alone."""
    out = mc_runs[0]
    _, table = _read_csv(out / "summary.csv")
    data = np.load(out / "trajectory.npz")
    base = default_params()
    man = build("step_steer", duration=DURATION)
    for i in (0, 5):
        m, h, cy = table[i, 1:4]
        p = base._replace(
            vehicle=base.vehicle._replace(m=jnp.asarray(m, jnp.float32), h=jnp.asarray(h, jnp.float32)),
            tire=base.tire._replace(cy=jnp.asarray([cy, cy], jnp.float32)),
        )
        assert_member_equals(data, i, simulate(p, man, SimConfig(output_stride=STRIDE)), f"member {i}")


STEP = "simulate --maneuver step_steer --duration 0.5 "
ON_MU_STEP = "simulate --maneuver mu_step "


@pytest.mark.parametrize(
    "argv, option, words",
    [
        (STEP + "--sweep mass=1,2", "--sweep mass=1,2", ["unknown parameter", "cy_front", "mu_scale"]),
        (STEP + "--sweep m=1000:2000", "--sweep m=1000:2000", ["LO:HI:N"]),
        (STEP + "--sweep m=1000:2000:0", "--sweep m=1000:2000:0", ["N", ">= 1"]),
        (STEP + "--sweep m=1000:2000:2.5", "--sweep m=1000:2000:2.5", ["integer"]),
        (STEP + "--sweep m=1000,abc", "--sweep m=1000,abc", ["number"]),
        (STEP + "--sweep m", "--sweep m", ["NAME=VALUE"]),
        (STEP + "--sweep m=1000,1200 --sweep m=1,2", "--sweep m=1,2", ["twice"]),
        (STEP + "--sweep m=1000,1200 --sweep vehicle.m=1,2", "--sweep vehicle.m=1,2", ["sets what m"]),
        (STEP + "--sweep cy=4e4,5e4 --sweep tire.cy_rear=1,2", "--sweep tire.cy_rear", ["sets what cy"]),
        (STEP + "--sweep m=1000,-5", "--sweep m=1000,-5", ["member 1", "m = -5", "must be > 0"]),
        (STEP + "--sweep n_max=1,2", "--sweep n_max=1,2", ["drive.n_max", "motor.n_max"]),
        (ON_MU_STEP + "--sweep mu=0.3,0.9", "--sweep mu=0.3,0.9", ["varies", "mu_scale"]),
        ("simulate --maneuver split_mu_braking --sweep mu=0.5", "--sweep mu=0.5", ["varies", "mu_scale"]),
        (STEP + "--sweep mu=0.5,-0.1", "--sweep mu=0.5,-0.1", ["member 1", ">= 0"]),
        (STEP + "--monte-carlo 200 --vary h=0.3", "--vary h=0.3", ["member", "h = -", "smaller spread"]),
        (STEP + "--monte-carlo 4 --vary m=-5%", "--vary m=-5%", ["> 0"]),
        (STEP + "--monte-carlo 4 --vary m=2:1", "--vary m=2:1", ["LO < HI"]),
        (STEP + "--vary m=5%", "--vary", ["--monte-carlo"]),
        (STEP + "--monte-carlo 4", "--monte-carlo", ["--vary"]),
        (STEP + "--monte-carlo 4 --vary m=5% --sweep h=0.4,0.5", "--sweep, --monte-carlo", []),
        ("simulate --maneuver random --batch 4 --sweep m=1000,1200", "--batch", []),
        (STEP + "--monte-carlo 0 --vary m=5%", "--monte-carlo", []),
    ],
)
def test_bad_specs_exit_2(argv, option, words, tmp_path, capsys):
    rc = cli.main(argv.split() + ["--out", str(tmp_path / "x")])
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert option in lines[0] and "error" in lines[0], lines[0]
    assert all(w in lines[0] for w in words), lines[0]
    assert "Traceback" not in captured.err
    assert not (tmp_path / "x").exists()
