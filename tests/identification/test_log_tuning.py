"""Tests of :mod:`identification.log_tuning`: observer gains fitted to a log's reference.

References: a brute-force scan of the loss over the gain (the tuned gain
must reach the scan's minimum, which the start does not), central finite
differences of the loss (its reverse-mode gradient through the observer's
scan, float64), and the observer run by itself (the RMSE the result
reports is the observer's own on those samples). The log is a 30 s window
of the bundled real log (INS sideslip as the reference).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from evjax.estimation.mbds import mbds_params, read_mbds_log
from evjax.estimation.observer import default_gains, estimate
from evjax.estimation.pipeline import known_speed, log_references
from identification import log_tuning
from identification.parameters import to_unconstrained
from identification.tuning import gain_properties

WINDOW = dict(start=100.0, duration=30.0)


@pytest.fixture(scope="module")
def window():
    return read_mbds_log(**WINDOW)


def _rmse(log, params, gains, start=1.0):
    """The observer's sideslip RMSE on the loss's samples, computed directly."""
    meas = log.arrays(params.vehicle.m.dtype)
    est = estimate(params, gains, meas, vx=known_speed(meas))
    ref = log_references(log)["sideslip"]
    t = np.asarray(log.time) - float(log.time[0])
    keep = (t >= start) & (np.abs(np.asarray(log.vx)) > 1.0)
    return float(np.sqrt(np.mean((np.asarray(est.sideslip, np.float64)[keep] - ref[keep]) ** 2)))


def test_the_tuned_gain_reaches_the_minimum_of_a_scan(window):
    params = mbds_params()
    gains = default_gains()._replace(mu=jnp.float32(1.2))
    result = log_tuning.tune_on_log(window, params, gains=gains, steps=40)
    assert result.free == ("k_vy",) and result.signal == "sideslip"
    # The reported figures are the observer's own.
    assert result.rmse_before == pytest.approx(_rmse(window, params, gains), rel=1e-4)
    assert result.rmse_after == pytest.approx(_rmse(window, params, result.gains), rel=1e-4)
    # Only k_vy moved.
    for name in gains._fields:
        if name != "k_vy":
            assert float(getattr(result.gains, name)) == float(getattr(gains, name)), name
    scan = [_rmse(window, params, gains._replace(k_vy=jnp.float32(k))) for k in np.geomspace(0.05, 5.0, 21)]
    best = min(scan)
    assert result.rmse_after <= best * (1 + 1e-3), (result.rmse_after, best, float(result.gains.k_vy))
    assert result.rmse_before > best * 1.05  # the start is not already the optimum: the test can fail


def test_the_loss_gradient_matches_central_differences(x64, window):
    params = mbds_params(dtype=jnp.float64)
    gains = default_gains(dtype=jnp.float64)._replace(mu=jnp.float64(1.2))
    props = gain_properties("k_vy")
    z_all = to_unconstrained(gains._asdict(), props)
    fixed = {n: v for n, v in z_all.items() if n != "k_vy"}
    meas = window.arrays(jnp.float64)
    ref = log_references(window)["sideslip"]
    weight = log_tuning._weights(window, ref, 1.0, 1.0)
    data = (meas, known_speed(meas), jnp.asarray(np.where(weight, ref, 0.0)), jnp.asarray(weight))
    loss = jax.jit(functools.partial(log_tuning._loss, data=data, props=props, fixed=fixed, params=params,
                                     signal="sideslip"))
    z = float(z_all["k_vy"])
    grad = float(jax.grad(lambda x: loss({"k_vy": x}))(jnp.float64(z)))
    h = 1e-5
    fd = (float(loss({"k_vy": jnp.float64(z + h)})) - float(loss({"k_vy": jnp.float64(z - h)}))) / (2 * h)
    assert grad == pytest.approx(fd, rel=1e-5)
    assert abs(grad) > 1e-3  # not a flat spot


def test_bad_input_is_refused_before_tuning(window):
    params = mbds_params()
    no_reference = window.replace(vy=None, extra={})
    with pytest.raises(ValueError, match="no reference to tune against"):
        log_tuning.tune_on_log(no_reference, params)
    with pytest.raises(ValueError, match="free: unknown gain"):
        log_tuning.tune_on_log(window, params, free="k_vz")
    with pytest.raises(ValueError, match="no sample after the 40 s warm-up"):
        log_tuning.tune_on_log(window, params, start=40.0)
