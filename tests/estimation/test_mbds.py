"""Tests of the real-log path (evjax.estimation.mbds, evjax.estimation.run_on_log) on the bundled log.

Only the copy bundled with the package is read (evjax/data/mbds_sideslip.npz,
MIT licence beside it), never ../shared. The reference is the log's own
INS sideslip ``beta_true``; the bounds come from what the observer and
the linear single-track KF measure on the whole log
(experiments/real_log_sideslip.py) and on the segment used here, with the
trivial estimator beta = 0 as the floor a bound must beat.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from evjax import default_params
from evjax.estimation import LINEAR_KF, linear_kf_noise_from_log, log_references, reference_errors, run_on_log
from evjax.estimation.log import Log
from evjax.estimation.mbds import (
    MBDS_ASSUMED_MU,
    MBDS_COLUMNS,
    MBDS_SIDESLIP_PATH,
    load_mbds_sideslip,
    mbds_params,
    read_mbds_log,
)

# The segment: 60 s of hard track driving, t = 350 s to 410 s of the log
# (peak |beta_true| 5.3 deg, |ay| to 1.1 g), 6000 samples: about 4 s here.
SEGMENT_START, SEGMENT_LENGTH = 200.0, 60.0
DEG = np.pi / 180.0
# Measured (experiments/real_log_sideslip.py and this segment; default
# gains, raw signals, Dugoff at the source's Cy with mu = 1.2 assumed):
#   observer:  whole log 0.750 deg RMSE (max 2.98), this segment 0.977 deg
#   linear KF: whole log 0.863 deg RMSE (max 4.06), this segment 0.981 deg
#   beta = 0:  whole log 1.69 deg, this segment 1.84 deg
# The bound, 1.25 deg, is 1.28 times the segment's measured value (its
# errors come from the assumed friction in long fast corners: mu = 1.4
# gives 0.67 deg over the whole log, mu = 1.0 1.24 deg) and 1.47 times
# below the trivial beta = 0, so it separates an estimator from none.
BOUND_OBSERVER = 1.25 * DEG
BOUND_LINEAR_KF = 1.25 * DEG


@pytest.fixture(scope="module")
def segment():
    data = read_mbds_log(start=SEGMENT_START, duration=SEGMENT_LENGTH)
    return data, run_on_log(data, mbds_params(), mu=MBDS_ASSUMED_MU)


def test_bundled_log_layout():
    log = load_mbds_sideslip()
    assert MBDS_SIDESLIP_PATH.endswith("evjax/data/mbds_sideslip.npz")
    assert set(log) == set(MBDS_COLUMNS)
    t = log["t"].astype(np.float64)
    assert t.shape == (55001,)
    assert t[0] == pytest.approx(149.99, abs=1e-3) and t[-1] == pytest.approx(699.99, abs=1e-3)
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-4)
    # beta_true is the INS's atan2(vy, vx) (ISO 8855 signs), in rad.
    beta = np.arctan2(log["vy"].astype(np.float64), log["vx"].astype(np.float64))
    assert np.max(np.abs(beta - log["beta_true"])) < 2e-3
    assert np.min(log["vx"]) > 1.0  # the KF's vx > 0 holds on the whole log


def test_observer_sideslip_rmse_on_a_segment(segment):
    """Lateral observer at the INS vx, Dugoff at the source's Cy and mu = 1.2 (assumed).

    Measured: whole log 0.750 deg RMSE, this segment 0.977 deg; bound
    1.25 deg (see BOUND_OBSERVER), below the trivial beta = 0 (1.84 deg
    here, checked with a margin of 1.4).
    """
    data, res = segment
    err = res["errors"]["observer"]["sideslip"]
    assert err["samples"] == 6000
    assert err["rmse"] < BOUND_OBSERVER, f"RMSE {err['rmse'] / DEG:.3f} deg"
    zero = np.sqrt(np.mean(np.asarray(log_references(data)["sideslip"], np.float64) ** 2))
    assert zero > 1.4 * BOUND_OBSERVER


def test_estimates_finite(segment):
    _, res = segment
    for field, value in res["observer"]._asdict().items():
        if value is not None:
            assert np.isfinite(np.asarray(value)).all(), field
    # No wheel speeds: slip ratios are zero (free rolling), no wheel gains.
    assert res["observer"].gain is None and float(jnp.max(jnp.abs(res["observer"].slip_ratio))) == 0.0


def test_linear_kf_comparison_runs(segment):
    """The linear single-track KF on the same inputs, in the same run: finite, and as good as measured.

    Tuned by the source's recipe on the segment itself. Measured on this
    segment 0.981 deg (whole log 0.863 deg); bound 1.25 deg as for the
    observer.
    """
    data, res = segment
    assert res["baseline_name"] == LINEAR_KF
    beta = np.asarray(res["baseline"]["sideslip"])
    assert beta.shape == (6000,) and np.isfinite(beta).all()
    err = res["errors"][LINEAR_KF]["sideslip"]
    assert err["rmse"] < BOUND_LINEAR_KF, f"RMSE {err['rmse'] / DEG:.3f} deg"
    noise = res["lkf_noise"]
    assert all(np.all(np.asarray(x) > 0) for x in noise)


def test_filtered_inputs_and_the_assumed_friction():
    data = read_mbds_log(start=SEGMENT_START, duration=5.0, filtered=True)
    raw = load_mbds_sideslip()
    i0 = int(round(SEGMENT_START / 0.01))
    np.testing.assert_allclose(np.asarray(data.yaw_rate), np.deg2rad(raw["yawRateFilt"][i0:i0 + 500]),
                               rtol=1e-6, atol=1e-7)
    assert any(f"mu = {MBDS_ASSUMED_MU:g} (assumed" in n for n in data.notes)
    # The INS sideslip is the reference, and every other source column is kept.
    np.testing.assert_array_equal(log_references(data)["sideslip"], raw["beta_true"][i0:i0 + 500])
    assert {"mbds_yawRate", "mbds_axCG", "mbds_deltaFL"} <= set(data.extra)


def test_missing_column_is_named(tmp_path):
    log = load_mbds_sideslip()
    del log["ayCG"]
    path = tmp_path / "no_ay.npz"
    np.savez(path, **log)
    with pytest.raises(ValueError, match=r"missing column\(s\) \['ayCG'\]") as info:
        load_mbds_sideslip(path)
    assert str(path) in str(info.value)
    with pytest.raises(ValueError, match="ayCG"):
        read_mbds_log(path)


def test_bad_logs_are_named(tmp_path):
    log = {k: v[:50].copy() for k, v in load_mbds_sideslip().items()}
    bad = dict(log, vx=log["vx"][:-1])
    np.savez(tmp_path / "short.npz", **bad)
    with pytest.raises(ValueError, match="column 'vx' has shape"):
        load_mbds_sideslip(tmp_path / "short.npz")
    nan = dict(log)
    nan["ayCG"] = log["ayCG"].copy()
    nan["ayCG"][7] = np.nan
    np.savez(tmp_path / "nan.npz", **nan)
    with pytest.raises(ValueError, match="column 'ayCG' has NaN or inf at row 7"):
        load_mbds_sideslip(tmp_path / "nan.npz")
    back = dict(log, t=log["t"][::-1].copy())
    np.savez(tmp_path / "back.npz", **back)
    with pytest.raises(ValueError, match="column 't' does not increase at row 1"):
        load_mbds_sideslip(tmp_path / "back.npz")
    (tmp_path / "text.npz").write_text("t,vx\n")
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_mbds_sideslip(tmp_path / "text.npz")
    with pytest.raises(ValueError, match="start"):
        read_mbds_log(start=-1.0)
    with pytest.raises(ValueError, match="past the log's end"):
        read_mbds_log(start=500.0, duration=100.0)


def test_run_on_log_takes_any_readers_log():
    """A Log built by hand (another reader): the observer runs at its vx, errors against its references."""
    data = read_mbds_log(start=SEGMENT_START, duration=2.0)
    other = Log(time=data.time, steer=data.steer, yaw_rate=data.yaw_rate, ax=data.ax, ay=data.ay, vx=data.vx,
                extra={"sideslip": data.extra["sideslip"]}, source="hand-made")
    res = run_on_log(other, default_params("dugoff"), baseline=False)
    assert res["baseline"] is None and set(res["errors"]) == {"observer"}
    # vx is the known speed (no wheel speeds), so only the sideslip is compared.
    assert set(res["errors"]["observer"]) == {"sideslip"}
    # No mu given: the default gains' own.
    assert float(res["gains"].mu) == pytest.approx(0.9)
    with pytest.raises(TypeError, match="Log"):
        run_on_log({"time": data.time}, default_params("dugoff"))


def test_reference_errors_and_kf_noise_recipe():
    t = np.arange(1000) * 0.01
    ref = {"sideslip": np.zeros(1000), "vx": np.full(1000, 10.0)}
    est = {"sideslip": np.where(t < 1.0, 1.0, 0.1), "vy": np.zeros(1000)}
    e = reference_errors(ref, est, time=t)["sideslip"]
    assert e["max"] == pytest.approx(1.0) and e["rmse"] == pytest.approx(np.sqrt(0.1 + 0.9 * 0.01))
    e = reference_errors(ref, est, time=t, start=1.0)
    assert set(e) == {"sideslip"} and e["sideslip"]["rmse"] == pytest.approx(0.1)
    # The noise recipe: white noise of std s above 12.5 Hz keeps 3/4 of its power (12.5..50 Hz).
    rng = np.random.default_rng(0)
    data = read_mbds_log(duration=10.0)
    meas = data.replace(ay=jnp.asarray(rng.standard_normal(1000) * 0.5, jnp.float32))
    noise = linear_kf_noise_from_log(meas)
    assert float(noise.r_ay) == pytest.approx(0.5 * np.sqrt(0.75), rel=0.1)
