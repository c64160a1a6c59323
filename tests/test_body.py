"""The body's kinematics: the step frame's velocities and the pose turned back."""

import jax.numpy as jnp
import numpy as np
import pytest

from evjax.body import planar_kinematics, pose_from_step_frame


def _cast(x, dtype):
    """``x`` rounded to ``dtype`` and back to float64 (the values the code sees)."""
    return np.asarray(jnp.asarray(x, dtype), np.float64)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_step_frame_velocity_matches_cos_sin(dtype, request):
    """dX/dt, dY/dt in the step frame, turned by the heading change d through
    planar_kinematics' polynomials, equal the rotation by numpy's float64
    cos d, sin d, for d up to 0.1 rad (a stage's d is c h r: 0.002 rad at
    h = 1 ms, r = 2 rad/s); the direct path (absolute heading, several
    turns) agrees too."""
    if dtype == "float64":
        request.getfixturevalue("x64")
    rng = np.random.default_rng(0)
    d = _cast(rng.uniform(-0.1, 0.1, 2000), dtype)
    vx, vy = _cast(rng.uniform(-40.0, 40.0, 2000), dtype), _cast(rng.uniform(-5.0, 5.0, 2000), dtype)
    args = [jnp.asarray(a, dtype) for a in (vx, vy, d)]
    dx, dy = planar_kinematics(*args, relative=True)
    ref_x = vx * np.cos(d) - vy * np.sin(d)
    ref_y = vx * np.sin(d) + vy * np.cos(d)
    eps = np.finfo(dtype).eps
    # Rounding of the products and the truncation (1.4e-9 at 0.1 rad).
    bound = (8 * eps + 2e-9) * np.hypot(vx, vy)
    assert np.all(np.abs(np.asarray(dx) - ref_x) <= bound)
    assert np.all(np.abs(np.asarray(dy) - ref_y) <= bound)
    # The absolute heading: the full sincos.
    psi = _cast(rng.uniform(-60.0, 60.0, 2000), dtype)
    dx0, dy0 = planar_kinematics(args[0], args[1], jnp.asarray(psi, dtype))
    ref_x = vx * np.cos(psi) - vy * np.sin(psi)
    ref_y = vx * np.sin(psi) + vy * np.cos(psi)
    scale = np.hypot(vx, vy) * np.maximum(1, np.abs(psi))
    assert np.all(np.abs(np.asarray(dx0) - ref_x) <= 8 * eps * scale)
    assert np.all(np.abs(np.asarray(dy0) - ref_y) <= 8 * eps * scale)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_pose_from_step_frame_turns_the_displacement(dtype, request):
    """A step's displacement in the frame of heading psi0, turned into the
    earth frame, equals numpy's float64 rotation of it, to rounding of the
    sums; far from the origin and at headings of several turns."""
    if dtype == "float64":
        request.getfixturevalue("x64")
    rng = np.random.default_rng(1)
    n = 2000
    x0, y0 = _cast(rng.uniform(-5e3, 5e3, n), dtype), _cast(rng.uniform(-5e3, 5e3, n), dtype)
    psi0 = _cast(rng.uniform(-60.0, 60.0, n), dtype)
    c0, s0 = _cast(np.cos(psi0), dtype), _cast(np.sin(psi0), dtype)
    dx, dy = _cast(rng.uniform(-0.05, 0.05, n), dtype), _cast(rng.uniform(-0.005, 0.005, n), dtype)
    dpsi = _cast(rng.uniform(-0.01, 0.01, n), dtype)
    out = pose_from_step_frame(*(jnp.asarray(a, dtype) for a in (x0, y0, psi0, c0, s0, dx, dy, dpsi)))
    x, y, psi = (np.asarray(o, np.float64) for o in out)
    eps = np.finfo(dtype).eps
    np.testing.assert_array_less(np.abs(x - (x0 + c0 * dx - s0 * dy)), 2 * eps * (np.abs(x0) + 0.1))
    np.testing.assert_array_less(np.abs(y - (y0 + s0 * dx + c0 * dy)), 2 * eps * (np.abs(y0) + 0.1))
    np.testing.assert_array_less(np.abs(psi - (psi0 + dpsi)), 2 * eps * np.abs(psi0) + 1e-300)
    # Turned by psi0 (not left in the step frame): a displacement along the
    # start heading moves the car along (cos psi0, sin psi0).
    ahead = pose_from_step_frame(*(jnp.asarray(a, dtype) for a in (0 * x0, 0 * y0, psi0, c0, s0)),
                                 jnp.ones(n, dtype), jnp.zeros(n, dtype), jnp.zeros(n, dtype))
    np.testing.assert_allclose(np.asarray(ahead[0]), c0, atol=0)
    np.testing.assert_allclose(np.asarray(ahead[1]), s0, atol=0)


def test_tire_resultant_matches_the_per_wheel_sums(x64):
    """The per-axle resultant against MODEL.md section 3's per-wheel sums,
    written out in NumPy, with delta_i = (delta, delta, 0, 0); without a
    lateral force too (the momentum correction's case)."""
    import evjax
    from evjax.body import tire_resultant

    rng = np.random.default_rng(3)
    v = evjax.default_params().vehicle
    n = 400
    fx, fy = rng.uniform(-8e3, 8e3, (4, n)), rng.uniform(-8e3, 8e3, (4, n))
    delta = rng.uniform(-0.6, 0.6, n)
    d4 = np.stack([delta, delta, 0 * delta, 0 * delta])
    xs = np.array([1.104, 1.104, -1.421, -1.421])[:, None]
    ys = np.array([0.75, -0.75, 0.75, -0.75])[:, None]
    for lateral in (fy, None):
        fy_ = np.zeros_like(fx) if lateral is None else lateral
        fxb = fx * np.cos(d4) - fy_ * np.sin(d4)
        fyb = fx * np.sin(d4) + fy_ * np.cos(d4)
        got = tire_resultant(v, jnp.asarray(fx), None if lateral is None else jnp.asarray(lateral),
                             jnp.cos(delta), jnp.sin(delta))
        mz = (xs * fyb - ys * fxb).sum(0)
        for value, ref in ((got.fx, fxb.sum(0)), (got.fy, fyb.sum(0)), (got.mz, mz)):
            np.testing.assert_allclose(np.asarray(value), ref, rtol=1e-12, atol=1e-8)


def test_body_accelerations_match_model_md(x64):
    """The 3-DOF body dynamics against MODEL.md section 3 written out in
    NumPy: m (dvx/dt - r vy) = sum Fxb - F_res, m (dvy/dt + r vx) = sum Fyb,
    Jz dr/dt = sum (x_i Fyb_i - y_i Fxb_i), F_res of paper eq. 9. States
    with |r vy| up to 1.6 m/s^2 and |r vx| up to 20 m/s^2, so that each
    velocity-coupling term is far above the tolerance."""
    import evjax
    from evjax.body import body_accelerations

    rng = np.random.default_rng(4)
    v = evjax.default_params().vehicle
    n = 200
    fx, fy = rng.uniform(-6e3, 6e3, (4, n)), rng.uniform(-6e3, 6e3, (4, n))
    delta, slope = rng.uniform(-0.4, 0.4, n), rng.uniform(-0.1, 0.1, n)
    vx, vy, r = rng.uniform(-5.0, 40.0, n), rng.uniform(-2.0, 2.0, n), rng.uniform(-0.8, 0.8, n)
    d4 = np.stack([delta, delta, 0 * delta, 0 * delta])
    xs = np.array([1.104, 1.104, -1.421, -1.421])[:, None]
    ys = np.array([0.75, -0.75, 0.75, -0.75])[:, None]
    fxb = fx * np.cos(d4) - fy * np.sin(d4)
    fyb = fx * np.sin(d4) + fy * np.cos(d4)
    m, jz, g = 1562.0, 2630.0, 9.81
    drag = 0.5 * 1.2 * 2.04 * 0.25 * vx * np.abs(vx)
    f_res = drag + m * g * np.sin(slope) + 0.01 * m * g * np.tanh(vx / 0.1)
    got = body_accelerations(v, jnp.asarray(vx), jnp.asarray(vy), jnp.asarray(r), jnp.asarray(fx),
                             jnp.asarray(fy), jnp.cos(delta), jnp.sin(delta), jnp.sin(slope))
    ax, ay = (fxb.sum(0) - f_res) / m, fyb.sum(0) / m
    for value, ref in ((got.ax, ax), (got.ay, ay), (got.dvx, ax + r * vy), (got.dvy, ay - r * vx),
                       (got.dyaw_rate, (xs * fyb - ys * fxb).sum(0) / jz)):
        np.testing.assert_allclose(np.asarray(value), ref, rtol=1e-10, atol=1e-10)
