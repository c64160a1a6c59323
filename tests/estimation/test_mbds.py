"""Tests of :mod:`evjax.estimation.mbds`: the bundled real log in the log format, and its reader.

Only the copy bundled with the package is read (evjax/data/mbds_sideslip.npz,
MIT licence beside it), never ../shared. References: the log's own
columns (its time base, and its INS sideslip against atan2(vy, vx) of its
INS speeds), and the raw signals against the logger's filtered ones (the
same signal: a deg/s left unconverted would be 57 times the raw yaw rate).
The estimators run on this log in tests/estimation/test_pipeline.py; the
format's refusals are tested in tests/estimation/test_log.py.
"""

import numpy as np
import pytest

from evjax.estimation import log_references
from evjax.estimation.log import LogError, read_log
from evjax.estimation.mbds import FILTERED, MBDS_ASSUMED_MU, MBDS_SIDESLIP_PATH, read_mbds_log

SEGMENT_START = 200.0  # [s] into the log (t = 350 s), where test_pipeline.py's segment starts


def test_bundled_log_layout():
    log = read_log(MBDS_SIDESLIP_PATH, require_wheels=False)
    assert MBDS_SIDESLIP_PATH.endswith("evjax/data/mbds_sideslip.npz")
    assert log.fields() == ("time", "steer", "yaw_rate", "ax", "ay", "vx", "vy")
    assert set(log.extra) == {"sideslip", "yaw_rate_filtered", "ax_filtered", "ay_filtered",
                              "yaw_acceleration", "yaw_acceleration_filtered", "steer_FL", "steer_FR"}
    t = log.time
    assert t.shape == (55001,)
    assert t[0] == pytest.approx(149.99, abs=1e-3) and t[-1] == pytest.approx(699.99, abs=1e-3)
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-4)
    # The INS sideslip is atan2(vy, vx) of the INS speeds (ISO 8855 signs), in rad.
    beta = np.arctan2(log.vy, log.vx)
    assert np.max(np.abs(beta - log.extra["sideslip"])) < 2e-3
    assert np.min(log.vx) > 1.0  # the KF's vx > 0 holds on the whole log
    # The filtered signals are the raw ones smoothed, in the same SI units.
    for signal, column in FILTERED.items():
        raw, filt = getattr(log, signal), log.extra[column]
        rms = float(np.sqrt(np.mean((raw - filt) ** 2)))
        assert rms < 0.2 * float(np.sqrt(np.mean(raw**2))), (signal, rms)


def test_filtered_inputs_and_the_assumed_friction():
    data = read_mbds_log(start=SEGMENT_START, duration=5.0, filtered=True)
    whole = read_log(MBDS_SIDESLIP_PATH, require_wheels=False)
    i0 = int(round(SEGMENT_START / 0.01))
    np.testing.assert_array_equal(data.yaw_rate, whole.extra["yaw_rate_filtered"][i0:i0 + 500])
    np.testing.assert_array_equal(data.extra["yaw_rate_raw"], whole.yaw_rate[i0:i0 + 500])
    assert any(f"mu = {MBDS_ASSUMED_MU:g} (assumed" in n for n in data.notes)
    # The INS sideslip is the reference, and the other extra columns are kept.
    np.testing.assert_array_equal(log_references(data)["sideslip"], whole.extra["sideslip"][i0:i0 + 500])
    assert {"steer_FL", "steer_FR", "yaw_acceleration"} <= set(data.extra)


def test_bad_logs_are_named(tmp_path):
    with np.load(MBDS_SIDESLIP_PATH) as data:
        cols = {k: data[k][:50] for k in data.files}
    path = tmp_path / "no_ay.npz"
    np.savez(path, **{k: v for k, v in cols.items() if k != "ay"})
    with pytest.raises(LogError, match=r"missing column\(s\) \['ay'\]") as info:
        read_mbds_log(path)
    assert str(path) in str(info.value)
    plain = tmp_path / "plain.npz"
    np.savez(plain, **{k: v for k, v in cols.items() if k not in FILTERED.values()})
    assert read_mbds_log(plain).num_samples == 50
    with pytest.raises(ValueError, match="filtered: .* has no column"):
        read_mbds_log(plain, filtered=True)
    (tmp_path / "text.npz").write_text("t,vx\n")
    with pytest.raises(LogError, match="not a readable .npz"):
        read_mbds_log(tmp_path / "text.npz")
    with pytest.raises(ValueError, match="start"):
        read_mbds_log(start=-1.0)
    with pytest.raises(ValueError, match="past the log's end"):
        read_mbds_log(start=500.0, duration=100.0)
