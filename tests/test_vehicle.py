"""Tests of :mod:`evjax.vehicle`: the tire state at a vehicle state (``tire_state``).

References: MODEL.md section 4 typed here in NumPy (contact-point
velocities in the wheel frames, the slip ratio with its floor, the slip
angle's tangent with the rolling speed floored), and the tire models of
:mod:`evjax.tire` (tested against their own references in
tests/test_tire.py) evaluated at those slips. Free rolling (no wheel
speeds given) means zero slip ratio and so no longitudinal force.
"""

import jax
import numpy as np
import pytest

import evjax
from evjax.tire import per_wheel, tire_forces, tire_forces_and_slope
from evjax.vehicle import tire_state

RNG = np.random.default_rng(11)
N = 300


def _states():
    """N random states: body velocities, steer, wheel speeds, loads and friction."""
    vx, vy, r = RNG.uniform(-5, 40, N), RNG.uniform(-3, 3, N), RNG.uniform(-1, 1, N)
    delta = RNG.uniform(-0.5, 0.5, N)
    omega = RNG.uniform(-20, 150, (N, 4))
    fz = RNG.uniform(500, 6000, (N, 4))
    mu = RNG.uniform(0.1, 1.2, N)
    return vx, vy, r, delta, omega, fz, mu


def _model_md_slips(vx, vy, r, delta, omega):
    """(u, w, slip ratio, tan alpha) of every wheel, MODEL.md section 4 (default vehicle)."""
    d4 = np.stack([delta, delta, 0 * delta, 0 * delta], axis=-1)
    xs = np.array([1.104, 1.104, -1.421, -1.421])
    ys = np.array([0.75, -0.75, 0.75, -0.75])
    vxi = vx[:, None] - ys * r[:, None]
    vyi = vy[:, None] + xs * r[:, None]
    u = vxi * np.cos(d4) + vyi * np.sin(d4)
    w = -vxi * np.sin(d4) + vyi * np.cos(d4)
    lam = (0.294 * omega - u) / np.maximum(np.maximum(np.abs(0.294 * omega), np.abs(u)), 0.5)
    tan_alpha = -w / np.maximum(np.abs(u), 0.5)
    return u, w, lam, tan_alpha


@pytest.mark.parametrize("tire", ["dugoff", "magic"])
def test_tire_state_free_rolling_and_at_given_wheel_speeds(x64, tire):
    p = evjax.default_params(tire)
    v, wheels = p.vehicle, per_wheel(p.tire)
    vx, vy, r, delta, omega, fz, mu = _states()
    u_ref, w_ref, lam_ref, tan_ref = _model_md_slips(vx, vy, r, delta, omega)

    def run(vx, vy, r, cos_d, sin_d, omega, fz, mu, free, slope):
        ts = tire_state(v, wheels, vx, vy, r, cos_d, sin_d, None if free else omega, fz, mu, slope=slope)
        return ts._replace(dfx_dslip=0.0 * fz if ts.dfx_dslip is None else ts.dfx_dslip)

    for free in (True, False):
        for slope in (False, True):
            states = (vx, vy, r, np.cos(delta), np.sin(delta), omega, fz, mu)
            ts = jax.vmap(lambda *a, free=free, slope=slope: run(*a, free, slope))(*states)
            lam = np.zeros_like(lam_ref) if free else lam_ref
            kinematics = (("u", ts.u, u_ref), ("w", ts.w, w_ref), ("tan_alpha", ts.tan_alpha, tan_ref))
            for name, got, want in kinematics:
                np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12, atol=1e-12, err_msg=name)
            if free:
                assert np.all(np.asarray(ts.slip) == 0.0)  # free rolling: no slip, exactly
                assert np.all(np.asarray(ts.fx) == 0.0)  # and so no longitudinal force
            else:
                np.testing.assert_allclose(np.asarray(ts.slip), lam, rtol=1e-12, atol=1e-12)
            # The forces are the tire model's at those slips, wheel by wheel.
            args = (lam, tan_ref, fz, mu[:, None], u_ref)
            if slope:
                fx, fy, dfx = jax.vmap(lambda *a: tire_forces_and_slope(wheels, *a))(*args)
                np.testing.assert_allclose(np.asarray(ts.dfx_dslip), np.asarray(dfx), rtol=1e-10, atol=1e-6)
            else:
                fx, fy = jax.vmap(lambda *a: tire_forces(wheels, *a))(*args)
            np.testing.assert_allclose(np.asarray(ts.fx), np.asarray(fx), rtol=1e-10, atol=1e-8)
            np.testing.assert_allclose(np.asarray(ts.fy), np.asarray(fy), rtol=1e-10, atol=1e-8)
    assert np.abs(lam_ref).max() > 0.5 and np.abs(np.asarray(fx)).max() > 1000.0  # slips that matter


def test_tire_state_without_slope_leaves_it_out():
    p = evjax.default_params()
    ts = tire_state(p.vehicle, per_wheel(p.tire), 20.0, 0.1, 0.05, 1.0, 0.0, None, np.full(4, 3800.0), 0.9)
    assert ts.dfx_dslip is None
    ts = tire_state(p.vehicle, per_wheel(p.tire), 20.0, 0.1, 0.05, 1.0, 0.0, None, np.full(4, 3800.0), 0.9,
                    slope=True)
    assert ts.dfx_dslip.shape == (4,)
