"""Tests of evjax.loads.wheel_loads: load transfer and lift-off (MODEL.md section 4).

The reference is paper eq. 13 as corrected in MODEL.md, typed here in numpy
(float64). Wheels (FL, FR, RL, RR); ax > 0 moves load rearwards, ay > 0
(turning left) moves it to the right wheels.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax.loads import wheel_loads

# MODEL.md section 2.
M, G, LF, LR, H, BF, BR = 1562.0, 9.81, 1.104, 1.421, 0.5, 1.5, 1.5


def _eq13(ax, ay, m=M, g=G, lf=LF, lr=LR, h=H, bf=BF, br=BR):
    """MODEL.md eq. 13 (corrected), unclamped; returns (..., 4)."""
    wb = lf + lr
    front = m * (lr * g - h * ax) / wb
    rear = m * (lf * g + h * ax) / wb
    return np.stack([
        front * (0.5 - h * ay / (bf * g)),
        front * (0.5 + h * ay / (bf * g)),
        rear * (0.5 - h * ay / (br * g)),
        rear * (0.5 + h * ay / (br * g)),
    ], -1)


def _vehicles(n, seed):
    """Random vehicle geometries and masses around the default."""
    rng = np.random.default_rng(seed)
    return dict(
        m=M * rng.uniform(0.2, 5.0, n), lf=rng.uniform(0.5, 2.0, n), lr=rng.uniform(0.5, 2.0, n),
        h=rng.uniform(0.2, 1.2, n), bf=rng.uniform(1.0, 2.0, n), br=rng.uniform(1.0, 2.0, n),
    )


def _loads(dtype, ax, ay, **vehicle):
    """wheel_loads vmapped over points, vehicle fields optionally per point."""
    v = evjax.default_params(dtype=dtype).vehicle
    n = np.shape(ax)[0]
    fields = {k: jnp.asarray(vehicle.get(k, np.full(n, float(x))), dtype) for k, x in v._asdict().items()}
    vs = type(v)(**fields)
    fz = jax.jit(jax.vmap(wheel_loads))(vs, jnp.asarray(ax, dtype), jnp.asarray(ay, dtype))
    return np.asarray(fz, np.float64)


def _random_acc(n, seed):
    rng = np.random.default_rng(seed)
    ax = rng.uniform(-60.0, 60.0, n)
    ay = rng.uniform(-60.0, 60.0, n)
    ax[: n // 4] *= 0.1  # plenty of points inside the no-lift range too
    ay[: n // 4] *= 0.1
    ax[-4:] = [1e6, -1e6, 0.0, 0.0]
    ay[-4:] = [0.0, 0.0, 1e6, -1e6]
    return ax, ay


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_loads_sum_to_weight_and_are_nonnegative(dtype, request):
    if dtype == "float64":
        request.getfixturevalue("x64")
    n = 5000
    ax, ay = _random_acc(n, seed=0)
    veh = _vehicles(n, seed=1)
    fz = _loads(jnp.dtype(dtype), ax, ay, **veh)
    assert np.all(np.isfinite(fz))
    assert np.all(fz >= 0.0)
    rtol = 1e-6 if dtype == "float32" else 1e-12
    np.testing.assert_allclose(fz.sum(-1), veh["m"] * G, rtol=rtol)
    # Some points do lift a wheel (otherwise the clamp is untested here).
    assert np.sum(np.any(_eq13(ax, ay, **{k: veh[k] for k in veh}) < 0, -1)) > 1000


def test_loads_match_eq13_without_lift(x64):
    n = 5000
    ax, ay = _random_acc(n, seed=2)
    veh = _vehicles(n, seed=3)
    ref = _eq13(ax, ay, **veh)
    inside = np.all(ref >= 0.0, -1)
    assert inside.sum() > 500
    fz = _loads(jnp.float64, ax[inside], ay[inside], **{k: v[inside] for k, v in veh.items()})
    np.testing.assert_allclose(fz, ref[inside], rtol=1e-12, atol=1e-9)


def test_static_loads(x64):
    fz = _loads(jnp.float64, np.zeros(1), np.zeros(1))[0]
    wb = LF + LR
    np.testing.assert_allclose(fz, [M * G * LR / (2 * wb)] * 2 + [M * G * LF / (2 * wb)] * 2, rtol=1e-12)


def test_lift_off(x64):
    """Beyond the limits the inner (or unloaded) wheels carry exactly 0."""
    wb = LF + LR
    ay_lim = BF * G / (2 * H)  # 14.7 m/s^2 with equal tracks
    ax_rear_lift = -LF * G / H  # braking harder than this lifts the rear axle
    ax_front_lift = LR * G / H  # accelerating harder than this lifts the front axle
    ay = np.array([1.01, 1.5, 3.0]) * ay_lim
    # Turning left (ay > 0): the left wheels lift, the right ones carry each axle.
    fz = _loads(jnp.float64, np.zeros(3), ay)
    np.testing.assert_array_equal(fz[:, [0, 2]], 0.0)
    np.testing.assert_allclose(fz[:, 1], M * G * LR / wb, rtol=1e-12)
    np.testing.assert_allclose(fz[:, 3], M * G * LF / wb, rtol=1e-12)
    # Turning right: the right wheels lift.
    fz = _loads(jnp.float64, np.zeros(3), -ay)
    np.testing.assert_array_equal(fz[:, [1, 3]], 0.0)
    np.testing.assert_allclose(fz[:, 0] + fz[:, 2], M * G, rtol=1e-12)
    # Just inside the limit the inner wheel still carries load, as eq. 13 says.
    fz = _loads(jnp.float64, np.zeros(1), np.array([0.99 * ay_lim]))
    np.testing.assert_allclose(fz, _eq13(0.0, 0.99 * ay_lim)[None], rtol=1e-10)
    assert fz[0, 0] > 0
    # Longitudinal lift: hard braking unloads the rear, hard acceleration the front.
    fz = _loads(jnp.float64, np.array([1.2 * ax_rear_lift, 1.2 * ax_front_lift]), np.zeros(2))
    np.testing.assert_array_equal(fz[0, 2:], 0.0)
    np.testing.assert_allclose(fz[0, :2], M * G / 2, rtol=1e-12)
    np.testing.assert_array_equal(fz[1, :2], 0.0)
    np.testing.assert_allclose(fz[1, 2:], M * G / 2, rtol=1e-12)
    # Braking and turning beyond both limits: one wheel carries the whole car.
    fz = _loads(jnp.float64, np.array([2 * ax_rear_lift]), np.array([2 * ay_lim]))
    np.testing.assert_allclose(fz[0], [0.0, M * G, 0.0, 0.0], rtol=1e-12, atol=0)


def test_load_gradients_finite(x64):
    """Gradients w.r.t. accelerations and geometry stay finite, also past lift-off."""
    p = evjax.default_params(dtype=jnp.float64).vehicle
    ax = jnp.asarray([0.0, 5.0, 30.0, -30.0, 1e3])
    ay = jnp.asarray([0.0, -4.0, 20.0, -20.0, 0.0])
    jac = jax.jit(jax.vmap(jax.jacrev(wheel_loads, argnums=(0, 1, 2)), in_axes=(None, 0, 0)))(p, ax, ay)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(jac))
    # In the linear range dFz1/dax = -m h / (2 L) (eq. 13 at ay = 0).
    np.testing.assert_allclose(float(jac[1][0, 0]), -M * H / (2 * (LF + LR)), rtol=1e-12)
