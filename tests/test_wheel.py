"""Tests of :mod:`evjax.wheel`: kinematics, slips, the wheel-spin decay rate and the held brake torque.

References: MODEL.md section 4 typed independently in numpy, automatic
differentiation of the spin equation for the closed-form decay rate, and
the backward-Euler brake equation solved by scipy's brentq for the brake
torque a braked wheel holds (its derivatives against central differences
of the solve). The locked wheel in the rollout is tested in
tests/test_wheel_lock.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import evjax
from evjax.tire import per_wheel, tire_forces, tire_forces_and_slope
from evjax.wheel import (
    BRAKE_OMEGA_SCALE,
    contact_velocities,
    held_brake_torque,
    slips,
    wheel_acceleration,
    wheel_spin_rate,
)

RNG = np.random.default_rng(7)


def test_contact_velocities_and_slips_match_model_md(x64):
    v = evjax.default_params().vehicle
    n = 500
    vx, vy, r = RNG.uniform(-5, 40, n), RNG.uniform(-3, 3, n), RNG.uniform(-1, 1, n)
    delta = RNG.uniform(-0.5, 0.5, n)
    omega = RNG.uniform(-20, 150, (n, 4))
    d4 = np.stack([delta, delta, 0 * delta, 0 * delta], axis=-1)
    xs = np.array([1.104, 1.104, -1.421, -1.421])
    ys = np.array([0.75, -0.75, 0.75, -0.75])
    vxi = vx[:, None] - ys * r[:, None]
    vyi = vy[:, None] + xs * r[:, None]
    u_ref = vxi * np.cos(d4) + vyi * np.sin(d4)
    w_ref = -vxi * np.sin(d4) + vyi * np.cos(d4)
    lam_ref = (0.294 * omega - u_ref) / np.maximum(np.maximum(np.abs(0.294 * omega), np.abs(u_ref)), 0.5)
    tan_ref = -w_ref / np.maximum(np.abs(u_ref), 0.5)

    def one(vx, vy, r, c, s, om):
        u, w = contact_velocities(v, vx, vy, r, c, s)
        return (u, w) + slips(v, om, u, w)

    u, w, lam, tan_a = jax.vmap(one)(vx, vy, r, np.cos(delta), np.sin(delta), omega)
    for got, ref in ((u, u_ref), (w, w_ref), (lam, lam_ref), (tan_a, tan_ref)):
        np.testing.assert_allclose(np.asarray(got), ref, rtol=1e-12, atol=1e-12)
    # Forward motion: the slip angle is eq. 14's delta - atan2(vy_i, vx_i).
    fwd = u_ref > 0.5
    alpha14 = d4 - np.arctan2(vyi, vxi)
    np.testing.assert_allclose(np.arctan(np.asarray(tan_a))[fwd], alpha14[fwd], atol=1e-12)


@pytest.mark.parametrize("tire", ["dugoff", "magic"])
def test_spin_rate_equals_autodiff_of_the_spin_equation(tire, x64):
    """k = -d(domega/dt)/domega, from the closed form, against jax.jvp of the spin equation."""
    p = evjax.default_params(tire)
    v = p.vehicle
    tw = jax.tree_util.tree_map(lambda a: a[0], per_wheel(p.tire))
    n = 4000
    u = RNG.uniform(-3, 40, n)
    w = RNG.uniform(-2, 2, n)
    omega = u / 0.294 * RNG.uniform(-0.5, 2.5, n)
    omega[:200] = 0.0  # locked
    omega[200:400] = RNG.uniform(-1, 1, 200)  # near the brake's stiction zone
    u[400:600] = RNG.uniform(-0.4, 0.4, 200)  # below eps_v
    fz = RNG.uniform(0, 8000, n)
    mu = RNG.uniform(0, 1.2, n)
    brake = RNG.uniform(0, 3000, n) * (RNG.uniform(size=n) < 0.5)

    def domega(om, u, w, fz, mu, tb):
        lam, tan_a = slips(v, om, u, w)
        fx, _ = tire_forces(tw, lam, tan_a, fz, mu, u)
        return wheel_acceleration(v, om, 100.0, fx, tb)

    def rate(om, u, w, fz, mu):
        lam, tan_a = slips(v, om, u, w)
        _, _, slope = tire_forces_and_slope(tw, lam, tan_a, fz, mu, u)
        return wheel_spin_rate(v, om, u, slope)

    # The tire's part of the wheel mode: the Jacobian without the brakes
    # (the step holds their torque, evjax.wheel.held_brake_torque).
    jac = jax.vmap(lambda *a: jax.jvp(lambda om: domega(om, *a[1:]), (a[0],), (1.0,))[1])(
        omega, u, w, fz, mu, 0.0 * brake
    )
    k = jax.vmap(rate)(omega, u, w, fz, mu)
    expected = np.maximum(-np.asarray(jac), 0.0)
    # Away from the kinks of max() (where the one-sided slopes differ):
    ro = np.abs(0.294 * omega)
    smooth = (np.abs(ro - np.maximum(np.abs(u), 0.5)) > 1e-3) & (np.abs(np.abs(u) - 0.5) > 1e-3)
    smooth &= omega != 0.0
    assert smooth.sum() > 3000
    np.testing.assert_allclose(np.asarray(k)[smooth], expected[smooth], rtol=1e-8, atol=1e-6)
    assert np.all(np.isfinite(np.asarray(k))) and np.all(np.asarray(k) >= 0)
    # A locked wheel (omega = 0, lambda = -1) sits on the kink of max(1 + lambda, 0):
    # the rate is the one-sided slope from above (a wheel locks from above),
    # checked against a forward difference.
    lock = (omega == 0.0) & (u > 1.0) & (brake == 0.0)
    assert lock.sum() > 50
    h = 1e-7
    fd = jax.vmap(lambda *a: -(domega(h, *a) - domega(0.0, *a)) / h)(u, w, fz, mu, brake)
    np.testing.assert_allclose(
        np.asarray(k)[lock], np.maximum(np.asarray(fd), 0.0)[lock], rtol=1e-4, atol=1e-4
    )


def test_spin_rate_gradient_finite_at_singular_points():
    p = evjax.default_params()
    v = p.vehicle
    tw = jax.tree_util.tree_map(lambda a: a[0], per_wheel(p.tire))

    def k(om, u, fz, mu):
        lam, tan_a = slips(v, om, u, 0.0)
        _, _, slope = tire_forces_and_slope(tw, lam, tan_a, fz, mu, u)
        return wheel_spin_rate(v, om, u, slope)

    grad = jax.grad(k, argnums=(0, 1, 2, 3))
    for point in [
        (0.0, 0.0, 3800.0, 0.9),
        (0.0, 20.0, 3800.0, 0.9),
        (68.0, 20.0, 0.0, 0.9),
        (68.0, 20.0, 3800.0, 0.0),
        (0.0, 0.0, 0.0, 0.0),
        (-5.0, 10.0, 3800.0, 0.9),
    ]:
        g = grad(*(jnp.float32(x) for x in point))
        assert all(np.isfinite(float(x)) for x in g), point
        assert np.isfinite(float(k(*(jnp.float32(x) for x in point))))


def test_slips_written_derivatives_equal_jax_autodiff(x64):
    """evjax.wheel._slips's written-out JVP against JAX's derivative of the
    undecorated formula, in random directions, over every case of the
    denominator max(|R omega|, |u|, eps_v): each term the largest, ties,
    zeros, reverse motion."""
    n = 20000
    r_omega, u, w = RNG.uniform(-30, 30, n), RNG.uniform(-30, 30, n), RNG.uniform(-5, 5, n)
    u[:2000] = RNG.uniform(-0.6, 0.6, 2000)  # |u| near and below eps_v
    r_omega[:1000] = RNG.uniform(-0.6, 0.6, 1000)
    r_omega[2000:2100] = u[2000:2100]  # ties
    r_omega[2100:2200] = -u[2100:2200]
    r_omega[2200:2300], u[2300:2400] = 0.0, 0.0
    u[2400:2500] = 0.5  # at the floor
    eps = np.full(n, 0.5)
    primals = tuple(jnp.asarray(a) for a in (r_omega, u, w, eps))
    tangents = tuple(jnp.asarray(RNG.normal(size=n)) for _ in range(4))
    out, dout = jax.jvp(evjax.wheel._slips, primals, tangents)
    ref, dref = jax.jvp(evjax.wheel._slips.fun, primals, tangents)
    for a, b in zip(out, ref, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for a, b in zip(dout, dref, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------
# The brake torque a braked wheel holds


def _brentq_torque(jw, omega, held, k, tb, h):
    a = jw * (1.0 / h + k)
    f = lambda w: a * (w - omega) - held + tb * np.tanh(w / BRAKE_OMEGA_SCALE)  # noqa: E731
    lo, hi = omega + (held - tb) / a - 1e-9, omega + (held + tb) / a + 1e-9
    return tb * np.tanh(brentq(f, lo, hi, xtol=1e-15, rtol=1e-15) / BRAKE_OMEGA_SCALE)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_held_brake_torque_solves_the_backward_euler_equation(dtype, request):
    if dtype == "float64":
        request.getfixturevalue("x64")
    v = evjax.default_params().vehicle
    rng = np.random.default_rng(0)
    n = 400
    omega = np.concatenate([rng.normal(0, 0.1, n), rng.uniform(-3, 3, n), rng.uniform(-200, 200, n)])
    held = rng.uniform(-5000, 5000, 3 * n)
    tb = rng.uniform(0, 5000, 3 * n) * (rng.random(3 * n) < 0.9)
    k = rng.choice([0.0, 10.0, 6000.0, 1e5], 3 * n)
    for h in (1e-4, 1e-3, 1e-2):
        got = np.asarray(jax.jit(lambda *a, h=h: held_brake_torque(v, *a, h))(
            *(jnp.asarray(x, dtype) for x in (omega, held, k, tb))))
        want = np.array([_brentq_torque(float(v.jw), *c, h) for c in zip(omega, held, k, tb, strict=True)])
        tol = 2e-5 if dtype == "float32" else 1e-11
        np.testing.assert_allclose(got, want, atol=tol * 5000, err_msg=f"h = {h}")


def test_held_brake_torque_derivatives_are_the_implicit_functions(x64):
    """Against central differences of the solve: dTb_held / d(omega, A, k, Tb)."""
    v = evjax.default_params().vehicle
    f = lambda x: held_brake_torque(v, x[0], x[1], x[2], x[3], 1e-3)  # noqa: E731
    for x in ([0.04, 1000.0, 2.0, 3000.0], [1.0, 1000.0, 2.0, 3000.0], [30.0, -500.0, 50.0, 800.0],
              [0.0, 0.0, 6000.0, 1500.0]):
        x = jnp.asarray(x)
        g = np.asarray(jax.grad(f)(x))
        eps = 1e-5 * np.maximum(np.abs(np.asarray(x)), 1.0)
        fd = np.array([(f(x.at[i].add(eps[i])) - f(x.at[i].add(-eps[i]))) / (2 * eps[i]) for i in range(4)])
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-9)
