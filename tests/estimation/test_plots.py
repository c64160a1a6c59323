"""Tests of :mod:`evjax.estimation.plots`: what the estimation figures draw, and the files they write.

The figures are caught as they are saved and their lines read back: each
of the paper's figures 3-9 must draw the simulated signal and every
estimate of it (per wheel, in the order FL, FR, RL, RR, for the wheel
signals), figure 3 the measured steer; the sideslip figure must draw the
reference and each estimate in degrees, their errors, and an RMSE over
the plotted window computed here in NumPy. The inputs are synthetic
(random signals of known values), so no estimator runs.
"""

import types

import numpy as np
import pytest

from evjax.estimation import plots
from tests._plots import is_png

T = 60
# The paper's figures 3-9 (file, signal, unit, per wheel), typed here.
FIGURES = [
    ("fig3_steering.png", "steer", "rad", False), ("fig4_vx.png", "vx", "m/s", False),
    ("fig5_vy.png", "vy", "m/s", False), ("fig6_slip_ratio.png", "slip_ratio", "-", True),
    ("fig7_slip_angle.png", "slip_angle", "rad", True), ("fig8_Fx.png", "Fx", "N", True),
    ("fig9_Fy.png", "Fy", "N", True),
]
SIGNALS = [f[1] for f in FIGURES]


def _signals(rng, **extra):
    shape = lambda s: (T, 4) if s in ("slip_ratio", "slip_angle", "Fx", "Fy") else (T,)  # noqa: E731
    values = {s: rng.standard_normal(shape(s)) for s in SIGNALS}
    return types.SimpleNamespace(time=np.arange(T) * 0.01, **values, **extra)


@pytest.fixture
def saved(monkeypatch):
    """The figures plots.py saves, by file name."""
    figures = {}
    original = plots.save_figure

    def keep(fig, out_dir, name, title, paths):
        figures[name] = fig
        original(fig, out_dir, name, title, paths)

    monkeypatch.setattr(plots, "save_figure", keep)
    return figures


def _lines(axis):
    return {line.get_label(): line for line in axis.get_lines()}


def test_paper_figures_draw_the_truth_and_every_estimate(tmp_path, saved):
    rng = np.random.default_rng(0)
    truth = _signals(rng)
    meas = types.SimpleNamespace(time=truth.time, steer=rng.standard_normal(T))
    observer = _signals(rng, Fx_wheel=rng.standard_normal((T, 4)), gain=rng.standard_normal((T, 4)))
    ekf = _signals(rng, Fx_wheel=None, gain=None)
    estimates = {"observer": observer, "EKF": ekf}
    paths = plots.plot_estimates(tmp_path, estimates=estimates, truth=truth, meas=meas)
    assert paths == [str(tmp_path / f[0]) for f in FIGURES] + [str(tmp_path / "gains.png")]
    assert all(is_png(p) for p in paths)
    for fname, name, unit, wheels in FIGURES:
        axes = saved[fname].get_axes()
        assert len(axes) == (4 if wheels else 1), fname
        for w, axis in enumerate(axes):
            pick = (lambda a, w=w: np.asarray(a)[:, w]) if wheels else np.asarray
            if wheels:
                assert axis.get_title() == ("FL", "FR", "RL", "RR")[w]
            assert axis.get_ylabel() == f"{name} [{unit}]"
            lines = _lines(axis)
            np.testing.assert_array_equal(lines["simulated"].get_ydata(), pick(getattr(truth, name)))
            if name == "steer":  # the measured steer, no estimate of it
                assert set(lines) == {"simulated", "measured"}
                np.testing.assert_array_equal(lines["measured"].get_ydata(), meas.steer)
                continue
            expected = {"simulated", "observer", "EKF"}
            if name == "Fx":  # and the observer's wheel-equation force (the EKF has none)
                expected.add("observer (wheel equation)")
            assert set(lines) == expected, (fname, set(lines))
            for label, est in (("observer", observer), ("EKF", ekf)):
                np.testing.assert_array_equal(lines[label].get_xdata(), truth.time)
                np.testing.assert_array_equal(lines[label].get_ydata(), pick(getattr(est, name)))
            if name == "Fx":
                np.testing.assert_array_equal(lines["observer (wheel equation)"].get_ydata(),
                                              pick(observer.Fx_wheel))
    gains = _lines(saved["gains.png"].get_axes()[0])
    assert set(gains) == {f"observer K_{w}" for w in ("FL", "FR", "RL", "RR")}
    np.testing.assert_array_equal(gains["observer K_RL"].get_ydata(), observer.gain[:, 2])


def test_paper_figures_without_gains_or_truth(tmp_path, saved):
    """Estimates and the measured steer only: no simulated line, no gains figure."""
    rng = np.random.default_rng(1)
    ekf = _signals(rng, Fx_wheel=None, gain=None)
    meas = types.SimpleNamespace(time=ekf.time, steer=rng.standard_normal(T))
    paths = plots.plot_estimates(tmp_path, estimates={"EKF": ekf}, meas=meas, title="run")
    assert paths == [str(tmp_path / f[0]) for f in FIGURES]  # no wheel gains: no gains.png
    assert not (tmp_path / "gains.png").exists()
    vy = saved["fig5_vy.png"]
    assert set(_lines(vy.get_axes()[0])) == {"EKF"}
    assert set(_lines(saved["fig3_steering.png"].get_axes()[0])) == {"measured"}
    assert vy.get_suptitle() == "run: Fig. 5: lateral speed vy"


def test_sideslip_figure_in_degrees_with_the_window_rmse(tmp_path, saved):
    t = np.arange(1000) * 0.01
    beta = 0.02 * np.sin(t)
    inside = (t >= 2.0) & (t <= 5.0)
    # Off by 0.01 rad inside the window, 0.05 rad outside it.
    est = beta + np.where(inside, 0.01, 0.05)
    paths = plots.plot_sideslip(tmp_path, t, beta, {"observer": est}, window=(2.0, 5.0))
    assert paths == [str(tmp_path / "sideslip.png")] and is_png(paths[0])
    top, bottom = saved["sideslip.png"].get_axes()
    rmse = np.sqrt(np.mean((np.degrees(est - beta)[inside]) ** 2))  # 0.573 deg
    lines = _lines(top)
    assert set(lines) == {"measured (INS)", f"observer (RMSE {rmse:.2f} deg)"}
    np.testing.assert_allclose(lines["measured (INS)"].get_xdata(), t[inside])
    np.testing.assert_allclose(lines["measured (INS)"].get_ydata(), np.degrees(beta[inside]), rtol=1e-12)
    np.testing.assert_allclose(lines[f"observer (RMSE {rmse:.2f} deg)"].get_ydata(), np.degrees(est[inside]),
                               rtol=1e-12)
    np.testing.assert_allclose(_lines(bottom)["observer"].get_ydata(), np.degrees(0.01), rtol=1e-9)
