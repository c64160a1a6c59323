"""Tests of :mod:`evjax.plotting`: the batch summary's values and its histogram figure.

The summary is checked on a hand-made batch whose peaks, final speeds,
limits reached and non-finite runs are set by hand (thresholds: slip
ratio 0.2, slip angle 0.1 rad); the figure must be a PNG file.
"""

import numpy as np
import pytest

from evjax import plotting
from evjax.trajectory import PER_WHEEL_FIELDS, TRAJECTORY_FIELDS
from tests._plots import is_png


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
    assert [p.split("/")[-1] for p in paths] == ["batch_histograms.png"] and is_png(paths[0])


def _sweep_summary(values):
    """Statistics that are smooth functions of the values (no simulation)."""
    x = values.sum(axis=1)
    return dict(peak_abs_ay=x, max_abs_slip_angle=0.01 * x, max_abs_slip_ratio=0.001 * x, final_speed=20 - x)


@pytest.mark.parametrize(
    "columns, shape, name",
    [
        (1, (5,), "sweep_lines.png"),
        (2, (3, 4), "sweep_heatmaps.png"),
        (3, (2, 2, 3), "sweep_scatter.png"),
        (2, None, "sweep_scatter.png"),  # Monte Carlo
    ],
)
def test_plot_sweep_picks_the_layout(tmp_path, columns, shape, name):
    n = int(np.prod(shape)) if shape else 40
    rng = np.random.default_rng(0)
    if shape:
        axes = np.meshgrid(*[np.linspace(1.0, 2.0, k) for k in shape], indexing="ij")
        values = np.stack([a.reshape(-1) for a in axes], axis=1)
    else:
        values = rng.uniform(1.0, 2.0, (n, columns))
    names, units = [f"p{j}" for j in range(columns)], ["kg"] * columns
    summary = _sweep_summary(values)
    paths = plotting.plot_sweep(names, units, values, summary, tmp_path, shape=shape, title="t")
    assert [p.rsplit("/", 1)[-1] for p in paths] == [name]
    assert is_png(paths[0])
