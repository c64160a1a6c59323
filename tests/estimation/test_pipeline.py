"""Tests of :mod:`evjax.estimation.pipeline`: the estimators on a log (run_on_log) and the error tables.

On the bundled real log (evjax/data/mbds_sideslip.npz, never ../shared) the
reference is the log's own INS sideslip (its extra ``sideslip``); the bounds come
from what the observer and the linear single-track KF measure on the whole
log (experiments/real_log_sideslip.py) and on the segment used here, with
the trivial estimator beta = 0 as the floor a bound must beat. The error
table and the linear KF's noise recipe are checked on signals whose
errors and spectra are known in closed form.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from evjax import default_params
from evjax.estimation import LINEAR_KF, linear_kf_noise_from_log, log_references, reference_errors, run_on_log
from evjax.estimation.log import Log
from evjax.estimation.mbds import MBDS_ASSUMED_MU, mbds_params, read_mbds_log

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
