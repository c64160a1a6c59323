"""Tests of :mod:`evjax.powertrain.envelope`: the torque-speed envelope, the speed limiter and the lag's rate.

References: MODEL.md section 6 typed here (G = 3, Tm_max = 385 N m,
P_max = 80 kW per wheel, n_max = 4000 rpm at the motor, tau_m = 2 ms):
the wheel torque limit min(G Tm_max, P_max / |omega|), the power limit
|T omega| <= P_max, and the speed limiter's linear fade of the driving
torque from n_max / G to 1.1 n_max / G (braking torque is not faded).
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax.powertrain.envelope import clamp_torque, lag_torque_rate, speed_fade, torque_limit

G, TM_MAX, P_MAX, TAU_M = 3.0, 385.0, 80e3, 2e-3
W_TOP = 4000.0 * 2.0 * math.pi / 60.0 / G  # top wheel speed, 139.6 rad/s


def _limit(omega):
    """MODEL.md: T_lim = min(G Tm_max, P_max / |omega|) [N m]."""
    return min(G * TM_MAX, P_MAX / abs(omega)) if omega else G * TM_MAX


def _fade(omega):
    return min(max((1.1 * W_TOP - abs(omega)) / (0.1 * W_TOP), 0.0), 1.0)


SPEEDS = [0.0, 1e-4, 10.0, -10.0, 69.0, 69.3, -69.3, 70.0, 100.0, -100.0, 139.0, 145.0, -145.0, 153.0, 154.0,
          200.0, -200.0]


def test_torque_limit_is_the_smaller_of_torque_and_power(x64):
    drive = evjax.default_params().drive
    for omega in SPEEDS:
        np.testing.assert_allclose(float(torque_limit(drive, jnp.asarray(omega))), _limit(omega), rtol=1e-12,
                                   err_msg=omega)
    # The corner speed P_max / (G Tm_max) = 69.3 rad/s: below it the torque limit binds, above it the power.
    corner = P_MAX / (G * TM_MAX)
    assert float(torque_limit(drive, corner - 1.0)) == pytest.approx(G * TM_MAX)
    assert float(torque_limit(drive, corner + 1.0)) < G * TM_MAX


def test_speed_fade_is_linear_above_the_top_speed(x64):
    drive = evjax.default_params().drive
    for omega in SPEEDS:
        np.testing.assert_allclose(float(speed_fade(drive, omega)), _fade(omega), rtol=1e-12, atol=1e-12,
                                   err_msg=omega)


def test_clamp_keeps_the_envelope_and_passes_requests_inside_it(x64):
    drive = evjax.default_params().drive
    requests = np.array([-5000.0, -1155.0, -800.0, -300.0, -1.0, 0.0, 1.0, 300.0, 800.0, 1155.0, 5000.0])
    for omega in SPEEDS:
        got = np.asarray(clamp_torque(drive, jnp.asarray(requests), jnp.asarray(omega)))
        limit = _limit(omega)
        driving_limit = limit * _fade(omega)  # T omega > 0: the speed limiter's fade
        upper = driving_limit if omega >= 0 else limit
        lower = -limit if omega >= 0 else -driving_limit
        want = np.clip(requests, lower, upper)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9, err_msg=omega)
        assert np.all(np.abs(got) <= G * TM_MAX * (1 + 1e-12))
        assert np.all(np.abs(got * omega) <= P_MAX * (1 + 1e-12)), omega
        inside = (requests >= lower) & (requests <= upper)
        np.testing.assert_array_equal(got[inside], requests[inside])
    # Past 1.1 n_max / G no driving torque is left, but full braking (regeneration) is.
    got = np.asarray(clamp_torque(drive, jnp.asarray([5000.0, -5000.0]), jnp.asarray(160.0)))
    np.testing.assert_allclose(got, [0.0, -P_MAX / 160.0], rtol=1e-12, atol=1e-12)


def test_lag_rate_relaxes_towards_the_clamped_request(x64):
    drive = evjax.default_params().drive
    for torque, request, omega in ((0.0, 200.0, 20.0), (500.0, 5000.0, 100.0), (-300.0, 100.0, -50.0)):
        upper = _limit(omega) * (_fade(omega) if omega >= 0 else 1.0)
        target = float(np.clip(request, -_limit(omega), upper))
        got = float(lag_torque_rate(drive, jnp.asarray(torque), jnp.asarray(request), jnp.asarray(omega)))
        np.testing.assert_allclose(got, (target - torque) / TAU_M, rtol=1e-12)
