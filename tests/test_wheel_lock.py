"""Braked wheels at lock in the rollout: the hold point, the step's tangent, and the gradients.

References: the stick-slip equilibrium of MODEL.md section 4's spin
equation, T - R Fx - Tb tanh(omega / 0.1) = 0, checked on the trajectory;
the backward-Euler factor of a held wheel; central finite differences in
float64. The implicit brake torque itself (evjax.wheel.held_brake_torque,
against scipy's brentq) is tested in tests/test_wheel.py.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax.wheel import BRAKE_OMEGA_SCALE


def _locked(dt, seconds, v0=20.0, brake=3000.0, steer=0.2, mu=0.9):
    n = int(round(seconds / dt))
    return evjax.make_maneuver(n, dt, steer=steer, brake=brake, mu=mu, v0=v0)


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_braked_wheel_holds_at_the_stick_slip_equilibrium(dt):
    """3 kN m on every wheel of a car turning at 20 m/s, more than any tire
    transmits (R mu Fz < 1.6 kN m): once locked, every wheel sits at the
    equilibrium of its spin equation, T - R Fx = Tb tanh(omega / 0.1), i.e.
    omega* = 0.1 atanh((T - R Fx) / Tb) for the sample's tire force, while
    the car slides, without chatter.

    Measured: |omega - omega*| below 2e-4 rad/s at 1 ms and 3e-3 at 10 ms
    (the tanh's scale is 0.1 rad/s; bounds 1e-3 and 1e-2); step-to-step
    changes of omega below 1e-3 rad/s at 1 ms and 1e-2 at 10 ms, turning at
    most twice. With the brake in the explicit stages instead, the front
    wheels wandered between 0.2 and 1.5 rad/s at 1 ms."""
    p = evjax.default_params()
    tr = evjax.simulate(p, _locked(dt, 1.0))
    sliding = (np.asarray(tr.time) >= 0.3) & (np.asarray(tr.vx) > 5.0)
    assert sliding.sum() >= 0.4 / dt
    omega = np.asarray(tr.wheel_speed, np.float64)[sliding]
    held = np.asarray(tr.torque - float(p.vehicle.radius) * tr.Fx, np.float64)[sliding] / 3000.0
    assert np.all(np.abs(held) < 1.0)  # the brake can hold every wheel
    target = BRAKE_OMEGA_SCALE * np.arctanh(held)
    tol = 1e-3 if dt == 1e-3 else 1e-2
    assert np.max(np.abs(omega - target)) < tol, np.max(np.abs(omega - target))
    assert np.all((omega > 0.0) & (omega < 0.3))  # held: within the brake's tanh, rolling forward
    step = np.diff(omega, axis=0)
    assert np.max(np.abs(step)) < tol, np.max(np.abs(step))
    flips = np.sum(np.sign(step[1:]) * np.sign(step[:-1]) < 0, axis=0)
    assert np.all(flips <= 2), flips  # a drift that may turn once or twice, not a chatter


def test_held_wheel_step_tangent_is_contracting(x64):
    """d omega_{n+1} / d omega_n of a held wheel, from jax.jacfwd of one step:
    in (0, 1), as the backward-Euler factor a / (a + Tb sech^2 / s) says
    (0.05 at 1 ms); the explicit brake made it -5 to -30 (chatter)."""
    from evjax.simulator import Path, SimConfig, StepInput, rollout, step

    p = evjax.default_params()
    man = _locked(1e-3, 0.5)
    final, _ = rollout(p, man)
    u = StepInput(time=jnp.asarray(0.5), steer=jnp.asarray(0.2), torque=jnp.zeros(4),
                  brake=jnp.full(4, 3000.0), mu=jnp.full(4, 0.9), slope=jnp.asarray(0.0),
                  v_ref=jnp.asarray(0.0),
                  speed_control=jnp.asarray(0.0), path_follow=jnp.asarray(0.0))
    path = Path.of(man, jnp.float64, False)

    def next_omega(omega):
        state = final._replace(vehicle=final.vehicle._replace(omega=omega))
        return step(p, SimConfig(), 1e-3, path, state, u)[0].vehicle.omega

    jac = np.asarray(jax.jacfwd(next_omega)(final.vehicle.omega))
    assert np.all(np.asarray(final.vehicle.omega) < 0.3)  # held
    diag = np.diag(jac)
    assert np.all((diag > 0.0) & (diag < 0.2)), diag
    assert np.max(np.abs(jac - np.diag(diag))) < 0.05


@pytest.mark.parametrize("seconds", [1.0, 5.0, 30.0])
def test_locked_braking_gradients_bounded_and_equal_finite_differences(x64, seconds):
    """Gradients of a trajectory loss over 1, 5 and 30 s of locked braking
    (the car slides to rest; the 30 s case starts at 60 m/s and stands
    still for its last 20 s), with respect to the tire's stiffnesses and the
    road friction (a scale on the manoeuvre's mu): bounded, the loss's
    relative sensitivity |d ln loss / d ln theta| <= 5 (measured: 3.1 at
    most; with the brake in the explicit stages the gradient reaches 1e11
    after 0.2 s and 1e28 after 0.3 s), and equal to central differences to 1e-6
    (measured: 1e-8)."""
    p = evjax.default_params()
    long = seconds == 30.0
    man = _locked(1e-3, seconds, v0=60.0 if long else 20.0, brake=2500.0 if long else 3000.0,
                  steer=0.05 if long else 0.2)

    def loss(log_theta):
        th = jnp.exp(log_theta)
        q = p._replace(tire=p.tire._replace(cx=p.tire.cx * th[0], cy=p.tire.cy * th[1]))
        m = dataclasses.replace(man, mu=man.mu * th[2])
        tr = evjax.simulate(q, m)
        return jnp.mean(tr.vy ** 2) + 1e-3 * jnp.mean(tr.vx ** 2)

    x = jnp.zeros(3)
    g = np.asarray(jax.grad(loss)(x))
    assert np.all(np.isfinite(g)) and np.max(np.abs(g)) <= 5.0 * float(loss(x)), (g, float(loss(x)))
    eps = 1e-6
    fd = np.array([(loss(x.at[i].add(eps)) - loss(x.at[i].add(-eps))) / (2 * eps) for i in range(3)])
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9 * max(1.0, np.max(np.abs(fd))))
