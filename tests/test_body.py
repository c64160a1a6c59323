"""The body's kinematics: the stages' heading by angle addition."""

import jax.numpy as jnp
import numpy as np
import pytest

from evjax.body import planar_kinematics


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_heading_by_angle_addition_matches_cos_sin(dtype, request):
    """dX/dt, dY/dt with the heading's cosine and sine by angle addition from
    a nearby heading psi0 equal the direct ones (numpy's float64 cos, sin),
    for offsets up to 0.1 rad (a stage offset is c h r: 0.002 rad at
    h = 1 ms, r = 2 rad/s), at headings far from zero (several turns)."""
    if dtype == "float64":
        request.getfixturevalue("x64")
    rng = np.random.default_rng(0)
    psi0 = rng.uniform(-60.0, 60.0, 2000)
    d = rng.uniform(-0.1, 0.1, 2000)
    vx, vy = rng.uniform(-40.0, 40.0, 2000), rng.uniform(-5.0, 5.0, 2000)
    psi0_t, psi_t = jnp.asarray(psi0, dtype), jnp.asarray(psi0, dtype) + jnp.asarray(d, dtype)
    psi = np.asarray(psi_t, np.float64)  # the heading as the integrator holds it
    heading = (psi0_t, jnp.cos(psi0_t), jnp.sin(psi0_t))
    dx, dy = planar_kinematics(jnp.asarray(vx, dtype), jnp.asarray(vy, dtype), psi_t, heading)
    vx_t = np.asarray(jnp.asarray(vx, dtype), np.float64)
    vy_t = np.asarray(jnp.asarray(vy, dtype), np.float64)
    ref_x = vx_t * np.cos(psi) - vy_t * np.sin(psi)
    ref_y = vx_t * np.sin(psi) + vy_t * np.cos(psi)
    eps = np.finfo(dtype).eps
    # The offset psi - psi0 is computed to within eps |psi - psi0|, so only
    # rounding of the products and the truncation (1.4e-9 at 0.1 rad) remain.
    bound = (8 * eps + 2e-9) * np.hypot(vx_t, vy_t)
    assert np.all(np.abs(np.asarray(dx) - ref_x) <= bound)
    assert np.all(np.abs(np.asarray(dy) - ref_y) <= bound)
    # Without the nearby heading: the direct path agrees too.
    dx0, dy0 = planar_kinematics(jnp.asarray(vx, dtype), jnp.asarray(vy, dtype), psi_t)
    scale = np.hypot(vx_t, vy_t) * np.maximum(1, np.abs(psi))
    assert np.all(np.abs(np.asarray(dx0) - ref_x) <= 8 * eps * scale)
