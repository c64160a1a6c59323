"""Tests of :mod:`evjax.estimation.mbds`: the bundled real log, its reader and the errors it names.

Only the copy bundled with the package is read (evjax/data/mbds_sideslip.npz,
MIT licence beside it), never ../shared. References: the log's own
columns (its time base, and its INS sideslip ``beta_true`` against
atan2(vy, vx) of its INS speeds), and the source's filtered columns for
the filtered inputs. The estimators run on this log in
tests/estimation/test_pipeline.py.
"""

import numpy as np
import pytest

from evjax.estimation import log_references
from evjax.estimation.mbds import (
    MBDS_ASSUMED_MU,
    MBDS_COLUMNS,
    MBDS_SIDESLIP_PATH,
    load_mbds_sideslip,
    read_mbds_log,
)

SEGMENT_START = 200.0  # [s] into the log (t = 350 s), where test_pipeline.py's segment starts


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
