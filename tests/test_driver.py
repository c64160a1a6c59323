"""Tests of :mod:`evjax.driver`: the pure-pursuit path follower and the PI speed controller.

References, typed here in float64 NumPy from the laws the module cites:

* pure pursuit (Coulter, "Implementation of the pure pursuit path tracking
  algorithm", CMU-RI-TR-92-01, 1992): a goal point at lateral offset y_g in
  the vehicle frame, at distance l from the rear axle, is reached on the arc
  of curvature gamma = 2 y_g / l^2, which the kinematic bicycle of wheelbase
  L drives at the road-wheel angle delta = atan(L gamma). On a straight path
  with the car parallel to it and offset by d, the goal point one look-ahead
  b ahead of the car's projection lies (b + lR, -d) from the rear axle:
  delta = -atan(2 L d / ((b + lR)^2 + d^2)), clipped to the steering limit;
* the PI controller: a_cmd = clip(kp e + ki I, a_min, a_max) on the speed
  error e = v_ref - vx, applied at the wheels as (m + 4 Jw / R^2) R a_cmd
  (the car and its four wheels accelerated together), the integral I held
  while the command is saturated in the error's direction.
"""

import math

import jax
import numpy as np
import pytest

import evjax
from evjax import driver

DS = 0.5  # path point spacing [m]


def _straight_path(heading, n=401):
    """Points spaced DS along a line through the origin at ``heading``, from s = -100 m."""
    s = -100.0 + DS * np.arange(n)
    return s[0], s * math.cos(heading), s * math.sin(heading)


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.5])
def test_pure_pursuit_on_a_straight_path_is_coulters_arc(x64, heading):
    p = evjax.default_params()
    v, d_par = p.vehicle, p.driver
    wheelbase, lr, b = float(v.lf + v.lr), float(v.lr), float(d_par.lookahead)
    assert b == 5.0 and float(d_par.max_steer) == 0.6
    s0, px, py = _straight_path(heading)
    c, s = math.cos(heading), math.sin(heading)
    law = jax.jit(lambda path_s, x, y, psi: driver.pure_pursuit(v, d_par, path_s, px, py, DS, x, y, psi))
    for along, offset in ((3.0, 0.0), (10.25, 0.3), (-20.0, -1.0), (40.0, 2.5), (0.0, -6.0), (5.0, 30.0)):
        # The CG `along` metres down the path from the origin, `offset` to its left, heading along it;
        # the progress starts 4 m behind (one projection step is exact on a straight line).
        x, y = along * c - offset * s, along * s + offset * c
        steer, new_s = law(along - s0 - 4.0, x, y, heading)
        l2 = (b + lr) ** 2 + offset**2
        want = np.clip(-math.atan(2.0 * wheelbase * offset / l2), -0.6, 0.6)
        np.testing.assert_allclose(float(steer), want, rtol=1e-12, atol=1e-14, err_msg=(along, offset))
        np.testing.assert_allclose(float(new_s), along - s0, rtol=0, atol=1e-9)
    # On the path but turned 90 degrees to its left: the goal point lies at
    # (lR, -b) from the rear axle, which asks for atan(-2 L b / (lR^2 + b^2))
    # = -0.75 rad, past the lock: clipped there, towards the path.
    unclipped = math.atan(-2.0 * wheelbase * b / (lr**2 + b**2))
    assert unclipped < -0.7
    steer, _ = law(10.0 - s0, 10.0 * c, 10.0 * s, heading + math.pi / 2)
    assert float(steer) == pytest.approx(-0.6, abs=1e-12)


def test_pure_pursuit_turns_towards_the_path_at_an_angle(x64):
    """On the path but heading 0.2 rad to its left: the goal point, b ahead
    on the path, lies at (b cos 0.2 + lR, -b sin 0.2) from the rear axle in
    the car's frame, so the car steers right by atan(2 L y_g / l^2)."""
    p = evjax.default_params()
    v, d_par = p.vehicle, p.driver
    wheelbase, lr, b = float(v.lf + v.lr), float(v.lr), float(d_par.lookahead)
    s0, px, py = _straight_path(0.0)
    steer, _ = driver.pure_pursuit(v, d_par, 10.0 - s0, px, py, DS, 10.0, 0.0, 0.2)
    gx, gy = b * math.cos(0.2) + lr, -b * math.sin(0.2)
    want = math.atan(2.0 * wheelbase * gy / (gx**2 + gy**2))
    assert want < 0
    np.testing.assert_allclose(float(steer), want, rtol=1e-12)


def _m_eff_r(v):
    """(m + 4 Jw / R^2) R from the parameters [kg m]."""
    return (float(v.m) + 4.0 * float(v.jw) / float(v.radius) ** 2) * float(v.radius)


def test_speed_controller_at_zero_error_gives_the_integral_term(x64):
    p = evjax.default_params()
    v, d_par = p.vehicle, p.driver
    kp, ki, a_max, a_min = (float(getattr(d_par, k)) for k in ("kp", "ki", "a_max", "a_min"))
    assert (kp, ki, a_max, a_min) == (2.0, 0.5, 6.0, -9.0)
    for integral in (0.0, 1.0, -3.0, 11.5, 40.0, -30.0):
        torque, new_int = driver.speed_control_torque(v, d_par, integral, 20.0, 20.0, 1e-3)
        want = _m_eff_r(v) * np.clip(ki * integral, a_min, a_max)
        np.testing.assert_allclose(float(torque), want, rtol=1e-12, atol=1e-9, err_msg=integral)
        assert float(new_int) == integral  # no error: nothing to integrate
    # Without an integral the proportional term alone: 2 (1 m/s) times the effective mass.
    torque, new_int = driver.speed_control_torque(v, d_par, 0.0, 21.0, 20.0, 1e-3)
    np.testing.assert_allclose(float(torque), _m_eff_r(v) * kp * 1.0, rtol=1e-12)
    np.testing.assert_allclose(float(new_int), 1e-3, rtol=1e-12)


def test_speed_controller_holds_its_integral_while_saturated(x64):
    """Saturated in the error's direction: I is held (conditional integration);
    saturated against it, or not saturated, I integrates e dt."""
    p = evjax.default_params()
    v, d_par = p.vehicle, p.driver
    dt = 1e-2
    cases = [  # (integral, v_ref, vx, integrates)
        (0.0, 30.0, 20.0, False),  # kp e = 20 > a_max, e > 0
        (20.0, 21.0, 20.0, False),  # kp e + ki I = 12 > a_max, e > 0
        (20.0, 19.0, 20.0, True),  # saturated high but the error is negative
        (0.0, 10.0, 20.0, False),  # -20 < a_min, e < 0
        (-30.0, 21.0, 20.0, True),  # saturated low, error positive
        (2.0, 21.0, 20.0, True),  # 3 m/s^2: not saturated
    ]
    for integral, v_ref, vx, integrates in cases:
        torque, new_int = driver.speed_control_torque(v, d_par, integral, v_ref, vx, dt)
        e = v_ref - vx
        np.testing.assert_allclose(float(new_int), integral + (e * dt if integrates else 0.0), rtol=1e-12,
                                   err_msg=(integral, v_ref, vx))
        want = _m_eff_r(v) * np.clip(2.0 * e + 0.5 * integral, -9.0, 6.0)
        np.testing.assert_allclose(float(torque), want, rtol=1e-12, err_msg=(integral, v_ref, vx))
