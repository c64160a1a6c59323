"""Tests of evjax.tire: the Dugoff and Magic Formula tires (MODEL.md section 5).

References are typed here independently of the library (numpy, float64):
the Dugoff equations of MODEL.md section 5, its locked-wheel limit, the
pure-slip Magic Formula, the linear small-slip tire. Invariants: zero force
at zero slip, symmetry in the slip angle, the friction ellipse. Gradients
must be finite at every singular point the simulator can reach.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import evjax
from evjax.tire import (
    default_dugoff,
    default_magic_formula,
    dugoff_forces,
    dugoff_forces_and_slope,
    effective_friction,
    magic_formula_forces,
    per_wheel,
)

TIRES = ["dugoff", "magic"]
DTYPES = ["float32", "float64"]
FORCES = {"dugoff": dugoff_forces, "magic": magic_formula_forces}

# MODEL.md section 2 (paper Table 1).
CX, CY = 37407.0, 51918.0


@pytest.fixture(params=DTYPES)
def dtype(request):
    """The dtype under test; float64 runs with x64 enabled."""
    if request.param == "float64":
        request.getfixturevalue("x64")
    return jnp.dtype(request.param)


def wheel_tire(kind, dtype, **replace):
    """Default tire parameters of one wheel (scalar leaves), with overrides."""
    tire = default_dugoff(dtype=dtype) if kind == "dugoff" else default_magic_formula(dtype=dtype)
    tire = jax.tree_util.tree_map(lambda a: a[0], per_wheel(tire))
    return tire._replace(**{k: jnp.asarray(v, dtype) for k, v in replace.items()})


def batched(kind, tire_axis=None):
    """jit(vmap) of a tire over points (slip, tan_alpha, fz, mu, speed)."""
    return jax.jit(jax.vmap(FORCES[kind], in_axes=(tire_axis, 0, 0, 0, 0, 0)))


def _as(dtype, *arrays):
    return [jnp.asarray(np.asarray(a, np.float64), dtype) for a in arrays]


def _finite(tree):
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(tree))


def _random_points(n, seed):
    """Random operating points covering the whole range, specials included."""
    rng = np.random.default_rng(seed)
    slip = rng.uniform(-2.0, 2.0, n)
    slip[: n // 10] = rng.choice([-2.0, -1.0, 0.0, 2.0, -0.999999, 1e-6], n // 10)
    tan = rng.uniform(-1.0, 1.0, n) * 10.0 ** rng.uniform(-4, np.log10(50.0), n)
    tan[n // 10 : n // 5] = rng.choice([-50.0, 50.0, 0.0, 1e-7, 1e3], n // 10)
    fz = rng.uniform(0.0, 8000.0, n)
    fz[rng.random(n) < 0.1] = 0.0
    mu = rng.uniform(0.0, 1.2, n)
    mu[rng.random(n) < 0.1] = 0.0
    speed = rng.uniform(-5.0, 60.0, n)
    return slip, tan, fz, mu, speed


def _dugoff_ref(slip, tan, fz, mu, cx=CX, cy=CY):
    """MODEL.md section 5, verbatim, in float64 (needs 1 + lambda > 0, D > 0)."""
    sx, sy = cx * slip, cy * tan
    d = np.sqrt(sx**2 + sy**2)
    sigma = mu * fz * (1.0 + slip) / (2.0 * d)
    f = np.where(sigma < 1.0, sigma * (2.0 - sigma), 1.0)
    return sx * f / (1.0 + slip), sy * f / (1.0 + slip)


def _mf_pure_ref(s, stiffness, c, e, peak):
    """D sin(C atan(B s - E (B s - atan(B s)))), B = stiffness / (C D)."""
    b = stiffness / (c * peak)
    x = b * s
    return peak * np.sin(c * np.arctan(x - e * (x - np.arctan(x))))


# --- invariants -----------------------------------------------------------------


@pytest.mark.parametrize("kind", TIRES)
def test_zero_force_at_zero_slip(kind, dtype):
    tire = wheel_tire(kind, dtype, eps_r=0.015)
    grid = itertools.product([0.0, 1.0, 3800.0, 8000.0], [0.0, 0.3, 0.9, 1.2], [0.0, 20.0, -3.0])
    fz, mu, speed = np.array(list(grid), np.float64).T
    zero = np.zeros_like(fz)
    fx, fy = batched(kind)(tire, *_as(dtype, zero, zero, fz, mu, speed))
    assert fx.dtype == dtype and fy.dtype == dtype
    np.testing.assert_array_equal(np.asarray(fx), 0.0)
    np.testing.assert_array_equal(np.asarray(fy), 0.0)


@pytest.mark.parametrize("kind", TIRES)
def test_symmetry_in_slip_angle(kind, dtype):
    """Fy is odd in tan(alpha), Fx even: a mirrored wheel gives mirrored forces."""
    slip, tan, fz, mu, speed = _random_points(4000, seed=1)
    tire = wheel_tire(kind, dtype, eps_r=0.015)
    f = batched(kind)
    fx_p, fy_p = f(tire, *_as(dtype, slip, tan, fz, mu, speed))
    fx_m, fy_m = f(tire, *_as(dtype, slip, -tan, fz, mu, speed))
    scale = 1e-6 * mu * fz + 1e-9
    np.testing.assert_array_less(np.abs(np.asarray(fy_p) + np.asarray(fy_m)), scale)
    np.testing.assert_array_less(np.abs(np.asarray(fx_p) - np.asarray(fx_m)), scale)
    # Not trivially zero: the lateral force has the sign of tan(alpha).
    mu_eff = mu * np.maximum(1.0 - 0.015 * np.abs(speed) * np.hypot(slip, tan), 0.0)
    moving = (np.abs(tan) > 1e-3) & (mu_eff * fz > 1.0)
    assert moving.sum() > 1000
    assert np.all(np.sign(np.asarray(fy_p)[moving]) == np.sign(tan[moving]))


@pytest.mark.parametrize("kind", TIRES)
def test_friction_ellipse(kind, dtype):
    """sqrt(Fx^2 + Fy^2) <= mu_eff Fz <= mu Fz everywhere, stiffnesses varied."""
    n = 20000
    slip, tan, fz, mu, speed = _random_points(n, seed=2)
    rng = np.random.default_rng(3)
    eps_r = rng.choice([0.0, 0.0, 0.015, 0.05], n)
    cx = CX * rng.uniform(0.2, 5.0, n)
    cy = CY * rng.uniform(0.2, 5.0, n)
    tire = wheel_tire(kind, dtype)
    tires = tire._replace(
        cx=jnp.asarray(cx, dtype), cy=jnp.asarray(cy, dtype), eps_r=jnp.asarray(eps_r, dtype),
        **{k: jnp.full((n,), v, dtype) for k, v in tire._asdict().items() if k not in ("cx", "cy", "eps_r")},
    )
    fx, fy = batched(kind, tire_axis=0)(tires, *_as(dtype, slip, tan, fz, mu, speed))
    assert _finite((fx, fy))
    norm = np.hypot(np.asarray(fx, np.float64), np.asarray(fy, np.float64))
    # Independent mu_eff (MODEL.md section 5), clamped at 0.
    mu_eff = mu * np.maximum(1.0 - eps_r * np.abs(speed) * np.hypot(slip, tan), 0.0)
    rtol = 1e-5 if dtype == jnp.float32 else 1e-12
    assert np.all(norm <= mu * fz * (1.0 + rtol) + 1e-9), np.max(norm - mu * fz)
    # 1 - eps_r |u| |s| cancels near the clamp: its rounding scales with mu Fz.
    assert np.all(norm <= mu_eff * fz + rtol * mu * fz + 1e-9), np.max(norm - mu_eff * fz)
    # Zero load or zero friction: exactly no force.
    np.testing.assert_array_equal(norm[(fz == 0) | (mu == 0)], 0.0)
    # The bound is not vacuous: a locked wheel slides at mu_eff Fz (Dugoff);
    # the Magic Formula's sliding force lies between D sin(C_x pi / 2) and D.
    locked = (slip <= -1.0) & (mu_eff * fz > 100.0)
    assert locked.sum() > 100
    if kind == "dugoff":
        np.testing.assert_allclose(norm[locked], (mu_eff * fz)[locked], rtol=rtol)
    else:
        ratio = norm[locked] / (mu_eff * fz)[locked]
        assert np.all(ratio >= np.sin(1.45 * np.pi / 2) * (1 - rtol)) and np.all(ratio <= 1 + rtol)


# --- Dugoff ---------------------------------------------------------------------


def test_dugoff_full_slide_equality(x64):
    """|F| = mu Fz in full slide (sigma -> 0), approached from both directions."""
    tire = wheel_tire("dugoff", jnp.float64)
    f = batched("dugoff")
    fz, mu = 3800.0, 0.9
    # Locked (lambda = -1) and beyond (lambda < -1: wheel spun backwards): equality.
    tan = np.array([0.0, 0.01, -0.3, 2.0, 50.0, -50.0])
    for slip in (-1.0, -1.5, -2.0):
        pts = _as(jnp.float64, np.full(6, slip), tan, np.full(6, fz), np.full(6, mu), np.zeros(6))
        fx, fy = f(tire, *pts)
        np.testing.assert_allclose(np.hypot(fx, fy), mu * fz, rtol=1e-12)
    # Approaching lock and approaching a pure side slide: |F| / (mu Fz) -> 1 monotonically.
    gap = np.geomspace(1e-1, 1e-8, 8)
    for slip, tan_ in [(-1.0 + gap, np.zeros(8)), (np.full(8, 0.05), 1.0 / gap)]:
        fx, fy = f(tire, *_as(jnp.float64, slip, tan_, np.full(8, fz), np.full(8, mu), np.zeros(8)))
        ratio = np.hypot(fx, fy) / (mu * fz)
        assert np.all(np.diff(ratio) > 0) and np.all(ratio < 1.0)
        assert 1.0 - ratio[-1] < 1e-6


def test_dugoff_matches_model_formula(x64):
    slip, tan, fz, mu, speed = _random_points(20000, seed=4)
    ok = (1.0 + slip > 1e-9) & (np.hypot(CX * slip, CY * tan) > 1e-9)
    slip, tan, fz, mu = slip[ok], tan[ok], fz[ok], mu[ok]
    tire = wheel_tire("dugoff", jnp.float64)
    fx, fy = batched("dugoff")(tire, *_as(jnp.float64, slip, tan, fz, mu, np.zeros_like(slip)))
    rx, ry = _dugoff_ref(slip, tan, fz, mu)
    np.testing.assert_allclose(fx, rx, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fy, ry, rtol=1e-9, atol=1e-9)
    # Both branches are covered.
    sigma = mu * fz * (1.0 + slip) / (2.0 * np.hypot(CX * slip, CY * tan))
    assert np.sum(sigma < 1) > 1000 and np.sum((sigma >= 1) & (mu * fz > 0)) > 100


def test_dugoff_locked_wheel_limit(x64):
    """At and near lambda = -1: Fx = mu Fz Sx (2 - sigma) / (2 D)."""
    tire = wheel_tire("dugoff", jnp.float64)
    f = batched("dugoff")
    tan = np.array([0.0, 0.02, -0.1, 0.5, 3.0, -50.0])
    for fz, mu in [(3800.0, 0.9), (8000.0, 1.2), (500.0, 0.1)]:
        for opl in [0.0, 1e-14, 1e-9, 1e-4, 1e-2]:
            slip = np.full(6, -1.0 + opl)
            sx, sy = CX * slip, CY * tan
            d = np.hypot(sx, sy)
            sigma = mu * fz * opl / (2.0 * d)
            assert np.all(sigma < 1.0)
            fx, fy = f(tire, *_as(jnp.float64, slip, tan, np.full(6, fz), np.full(6, mu), np.zeros(6)))
            np.testing.assert_allclose(fx, mu * fz * sx * (2.0 - sigma) / (2.0 * d), rtol=1e-10)
            np.testing.assert_allclose(fy, mu * fz * sy * (2.0 - sigma) / (2.0 * d), rtol=1e-10, atol=1e-12)
            # Braking force opposes the motion.
            assert np.all(np.asarray(fx) < 0)


# --- small slip -----------------------------------------------------------------


@pytest.mark.parametrize("kind", TIRES)
def test_linear_stiffness_at_zero_slip(kind, dtype):
    """dFx/dslip = Cx, dFy/dtan_alpha = Cy at zero slip (grad and central difference)."""
    grid = itertools.product([0.2, 1.0, 5.0], [3800.0, 200.0, 8000.0], [0.9, 0.1, 1.2])
    scale, fz, mu = np.array(list(grid), np.float64).T
    cx, cy = CX * scale, 1.3 * CY / scale
    tire0 = wheel_tire(kind, dtype)

    def jac(cx, cy, fz, mu):
        tire = tire0._replace(cx=cx, cy=cy)
        zero = jnp.zeros((), dtype)
        return jax.jacrev(lambda a, b: jnp.stack(FORCES[kind](tire, a, b, fz, mu, 10.0)), (0, 1))(zero, zero)

    d_slip, d_tan = jax.jit(jax.vmap(jac))(*_as(dtype, cx, cy, fz, mu))
    np.testing.assert_allclose(d_slip[:, 0], cx, rtol=1e-6)
    np.testing.assert_allclose(d_tan[:, 1], cy, rtol=1e-6)
    np.testing.assert_array_equal(d_slip[:, 1], 0.0)
    np.testing.assert_array_equal(d_tan[:, 0], 0.0)
    if dtype == jnp.float64:
        tire = wheel_tire(kind, dtype)
        h = 1e-7
        fxp, fyp = FORCES[kind](tire, h, h, 3800.0, 0.9, 10.0)
        fxm, fym = FORCES[kind](tire, -h, -h, 3800.0, 0.9, 10.0)
        np.testing.assert_allclose((fxp - fxm) / (2 * h), CX, rtol=1e-5)
        np.testing.assert_allclose((fyp - fym) / (2 * h), CY, rtol=1e-5)


def test_magic_formula_agrees_with_dugoff_at_small_slip(x64):
    g = np.linspace(-0.01, 0.01, 21)
    slip, tan = (a.ravel() for a in np.meshgrid(g, g))
    keep = (slip != 0) | (tan != 0)
    slip, tan = slip[keep], tan[keep]
    n = slip.size
    rest = _as(jnp.float64, np.full(n, 3800.0), np.full(n, 0.9), np.full(n, 15.0))
    dug = batched("dugoff")(wheel_tire("dugoff", jnp.float64), *_as(jnp.float64, slip, tan), *rest)
    mf = batched("magic")(wheel_tire("magic", jnp.float64), *_as(jnp.float64, slip, tan), *rest)
    dug_v, mf_v = np.stack(dug, -1), np.stack(mf, -1)
    err = np.linalg.norm(mf_v - dug_v, axis=-1) / np.linalg.norm(dug_v, axis=-1)
    assert np.max(err) < 0.02, np.max(err)
    # Dugoff is linear here: F = (Cx lambda, Cy tan alpha) / (1 + lambda).
    np.testing.assert_allclose(dug_v, np.stack([CX * slip, CY * tan], -1) / (1 + slip)[:, None], rtol=1e-12)


def test_magic_formula_pure_slip_curves(x64):
    tire = wheel_tire("magic", jnp.float64)
    f = batched("magic")
    slip = np.concatenate([np.linspace(-0.95, 2.0, 296), [-0.999, 1e-5, -1e-5]])
    tan = np.linspace(-3.0, 3.0, 301)
    for fz, mu in [(3800.0, 0.9), (8000.0, 1.2), (300.0, 0.2)]:
        peak = mu * fz
        n = slip.size
        fx, fy = f(tire, *_as(jnp.float64, slip, np.zeros(n), np.full(n, fz), np.full(n, mu), np.zeros(n)))
        sigma = slip / (1.0 + slip)
        ref = _mf_pure_ref(sigma, CX, 1.45, -0.5, peak)
        np.testing.assert_allclose(fx, ref, rtol=1e-10, atol=1e-9 * peak)
        np.testing.assert_array_equal(np.asarray(fy), 0.0)
        m = tan.size
        fx, fy = f(tire, *_as(jnp.float64, np.zeros(m), tan, np.full(m, fz), np.full(m, mu), np.zeros(m)))
        np.testing.assert_allclose(fy, _mf_pure_ref(tan, CY, 1.3, -1.0, peak), rtol=1e-10, atol=1e-9 * peak)
        np.testing.assert_array_equal(np.asarray(fx), 0.0)
        # The curve rises to the peak mu Fz and falls towards D sin(C pi / 2) when locked.
        fx_lock, _ = FORCES["magic"](tire, -1.0, 0.0, fz, mu, 0.0)
        np.testing.assert_allclose(float(fx_lock), -peak * np.sin(1.45 * np.pi / 2), rtol=1e-10)


# --- gradients ------------------------------------------------------------------


SPECIAL = dict(
    slip=[0.0, -1.0, -2.0, 1e-3, 2.0],
    tan=[0.0, 0.05, 50.0, -50.0],
    fz=[0.0, 3800.0],
    mu=[0.0, 0.9],
    speed=[0.0, 20.0],
    eps_r=[0.0, 0.015],
)


@pytest.mark.parametrize("kind", TIRES)
def test_gradients_finite_at_singular_points(kind, dtype):
    """First and second derivatives (both modes) w.r.t. every argument are finite."""
    grid = np.array(list(itertools.product(*SPECIAL.values())), np.float64).T
    slip, tan, fz, mu, speed, eps_r = _as(dtype, *grid)
    tire0 = wheel_tire(kind, dtype)

    def forces(tire, slip, tan, fz, mu, speed, eps_r):
        fx, fy = FORCES[kind](tire._replace(eps_r=eps_r), slip, tan, fz, mu, speed)
        return jnp.stack([fx, fy])

    argnums = (0, 1, 2, 3, 4, 5, 6)
    in_axes = (None, 0, 0, 0, 0, 0, 0)
    # Second derivatives too, as the step's gradient through the integrator's
    # wheel-rate JVP needs them: d/d(everything) of dF/dslip.
    dslip = lambda *a: jax.jacfwd(forces, argnums=1)(*a)  # noqa: E731

    def all_derivatives(*a):
        return dict(
            value=forces(*a),
            rev=jax.jacrev(forces, argnums=argnums)(*a),
            fwd=jax.jacfwd(forces, argnums=argnums)(*a),
            hess=jax.jacrev(dslip, argnums=argnums)(*a),
        )

    args = (tire0, slip, tan, fz, mu, speed, eps_r)
    results = jax.jit(jax.vmap(all_derivatives, in_axes=in_axes))(*args)
    for name, out in results.items():
        leaves, _ = jax.tree_util.tree_flatten_with_path(out)
        for path, leaf in leaves:
            bad = ~np.isfinite(np.asarray(leaf)).reshape(leaf.shape[0], -1).all(-1)
            assert not bad.any(), (name, jax.tree_util.keystr(path), grid.T[bad][:5])


@pytest.mark.parametrize("kind", TIRES)
@pytest.mark.parametrize(
    "point",
    [
        (0.02, 0.01, 3800.0, 0.9, 10.0),  # adhesion (Dugoff sigma > 1)
        (-0.3, 0.2, 3800.0, 0.9, 10.0),  # sliding
        (0.5, -1.5, 2000.0, 0.4, 25.0),  # deep slide
        (-0.98, 0.0, 5000.0, 1.1, 5.0),  # near lock
    ],
)
def test_gradients_match_finite_differences(kind, point, x64):
    tire = wheel_tire(kind, jnp.float64, eps_r=0.01)

    def forces(cx, cy, slip, tan, fz, mu, speed):
        t = tire._replace(cx=cx, cy=cy)
        fx, fy = FORCES[kind](t, slip, tan, fz, mu, speed)
        return jnp.stack([fx, fy]) / 1000.0

    args = tuple(jnp.asarray(v, jnp.float64) for v in (CX, CY, *point))
    check_grads(jax.jit(forces), args, order=1, modes=("fwd", "rev"), eps=1e-6, rtol=1e-5)


# --- speed-dependent friction -----------------------------------------------------


def test_effective_friction(x64):
    rng = np.random.default_rng(5)
    n = 5000
    mu = rng.uniform(0.0, 1.2, n)
    eps_r = rng.choice([0.0, 0.015, 0.1, 10.0], n)
    speed = rng.uniform(-30.0, 60.0, n)
    slip = rng.uniform(-2.0, 2.0, n)
    tan = rng.uniform(-5.0, 5.0, n)
    got = np.asarray(effective_friction(*_as(jnp.float64, mu, eps_r, speed, slip, tan)))
    ref = mu * (1.0 - eps_r * np.abs(speed) * np.sqrt(slip**2 + tan**2))
    assert np.all(got >= 0.0) and np.all(got <= mu)
    np.testing.assert_allclose(got[ref > 0], ref[ref > 0], rtol=1e-12)
    np.testing.assert_array_equal(got[ref <= 0], 0.0)
    assert np.sum(ref <= 0) > 100 and np.sum((ref > 0) & (ref < mu)) > 100


@pytest.mark.parametrize("eps_value", [0.0, 0.015])
def test_effective_friction_derivatives_are_the_full_formulas(eps_value, x64):
    """effective_friction's JVP equals JAX's derivative of the full formula
    mu max(1 - eps_r |u| sqrt(lambda^2 + tan^2 alpha), 0), both when eps_r is
    differentiated and when it is not (then, at eps_r = 0, the rule takes
    mu's tangent alone); also under vmap with a per-member eps_r, where the
    run-time test of eps_r = 0 is batched."""
    rng = np.random.default_rng(8)
    n = 4000
    mu, speed = rng.uniform(0.0, 1.2, n), rng.uniform(-30.0, 60.0, n)
    slip, tan = rng.uniform(-2.0, 2.0, n), rng.uniform(-5.0, 5.0, n)
    eps_r = jnp.asarray(eps_value, jnp.float64)
    args = tuple(_as(jnp.float64, mu, speed, slip, tan))
    dirs = tuple(jnp.asarray(rng.normal(size=n)) for _ in range(4))
    # eps_r a constant: its tangent is a symbolic zero.
    value, got = jax.jvp(lambda m, v, s, t: effective_friction(m, eps_r, v, s, t), args, dirs)
    ref = jax.jvp(lambda m, v, s, t: evjax.tire._speed_friction(m, eps_r, v, s, t), args, dirs)[1]
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-12, atol=1e-15)
    # The rule's value is the function's own, bit for bit.
    own = effective_friction(args[0], eps_r, *args[1:])
    np.testing.assert_array_equal(np.asarray(value), np.asarray(own))
    # eps_r differentiated too: d mu_eff / d eps_r = -mu |u| sqrt(...) at eps_r = 0.
    full = (args[0], jnp.full(n, eps_value)) + args[1:]
    full_dirs = (dirs[0], jnp.ones(n)) + dirs[1:]
    value, got = jax.jvp(effective_friction, full, full_dirs)
    ref = jax.jvp(evjax.tire._speed_friction, full, full_dirs)[1]
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(np.asarray(value), np.asarray(effective_friction(*full)))
    # Per-member eps_r under vmap, not differentiated.
    per = jnp.asarray(rng.choice([0.0, eps_value], n))
    one = lambda e, m, v, s, t, dm, dv, ds, dt: jax.jvp(  # noqa: E731
        lambda m, v, s, t: effective_friction(m, e, v, s, t), (m, v, s, t), (dm, dv, ds, dt))[1]
    ref_one = lambda e, m, v, s, t, dm, dv, ds, dt: jax.jvp(  # noqa: E731
        lambda m, v, s, t: evjax.tire._speed_friction(m, e, v, s, t), (m, v, s, t), (dm, dv, ds, dt))[1]
    np.testing.assert_allclose(np.asarray(jax.vmap(one)(per, *args, *dirs)),
                               np.asarray(jax.vmap(ref_one)(per, *args, *dirs)), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("kind", TIRES)
def test_speed_dependent_friction_reduces_force(kind, x64):
    slip, tan, fz, mu, speed = _random_points(10000, seed=6)
    args = _as(jnp.float64, slip, tan, fz, mu, speed)
    f = batched(kind)
    base = np.hypot(*f(wheel_tire(kind, jnp.float64), *args))
    for eps_r in (0.015, 0.05):
        red = np.hypot(*f(wheel_tire(kind, jnp.float64, eps_r=eps_r), *args))
        assert np.all(red <= base * (1 + 1e-12) + 1e-9), np.max(red - base)
        assert np.mean(red < base * (1 - 1e-3)) > 0.3
    # So large that mu_eff clamps to 0: no force at all, never a reversed one.
    fx, fy = f(wheel_tire(kind, jnp.float64, eps_r=1e3), *args)
    sliding = np.abs(speed) * np.hypot(slip, tan) > 1e-2
    np.testing.assert_array_equal(np.asarray(fx)[sliding], 0.0)
    np.testing.assert_array_equal(np.asarray(fy)[sliding], 0.0)


def test_dugoff_closed_form_slope_matches_autodiff(x64):
    """dugoff_forces_and_slope: same forces as dugoff_forces, slope = JAX's
    derivative of the model's Fx with respect to slip."""

    tire = jax.tree_util.tree_map(lambda a: a[0], evjax.tire.per_wheel(evjax.default_params().tire))
    rng = np.random.default_rng(11)
    n = 20000
    slip = rng.uniform(-1.5, 1.5, n)
    slip[:50] = 0.0
    tan_a = rng.uniform(-2, 2, n)
    tan_a[:25] = 0.0
    fz, mu = rng.uniform(0, 8000, n), rng.uniform(0, 1.2, n)
    with_slope = jax.vmap(lambda s, a, f, m: dugoff_forces_and_slope(tire, s, a, f, m, 20.0))
    fx, fy, slope = with_slope(slip, tan_a, fz, mu)
    fx0, fy0 = jax.vmap(lambda s, a, f, m: evjax.tire.dugoff_forces(tire, s, a, f, m, 20.0))(
        slip, tan_a, fz, mu
    )
    # JAX's derivative of the formula itself (the undecorated function, not
    # the written-out derivatives of evjax.tire._dugoff_jvp).
    plain = evjax.tire._dugoff.fun
    grad = jax.vmap(jax.grad(lambda s, a, f, m: plain(tire.cx, tire.cy, s, a, m, jnp.maximum(f, 0.0))[0]))(
        slip, tan_a, fz, mu
    )
    np.testing.assert_array_equal(np.asarray(fx), np.asarray(fx0))
    np.testing.assert_array_equal(np.asarray(fy), np.asarray(fy0))
    np.testing.assert_allclose(np.asarray(slope), np.asarray(grad), rtol=1e-9, atol=1e-6)


def _dugoff_points(n, rng):
    """Inputs of evjax.tire._dugoff (cx, cy, slip, tan_alpha, mu_eff, max(Fz, 0))
    covering adhesion, sliding, the locked wheel and beyond it, zero slip,
    zero load and zero friction, and D below the slope's 1e-3 N floor."""
    slip = rng.uniform(-1.5, 1.5, n)
    tan_a = rng.uniform(-2.0, 2.0, n)
    small = slice(n // 2, None)  # the tire's linear range: mostly adhesion
    slip[small], tan_a[small] = rng.uniform(-0.05, 0.05, n - n // 2), rng.uniform(-0.05, 0.05, n - n // 2)
    slip[:40], tan_a[:20] = 0.0, 0.0  # zero slip (and zero slip angle)
    slip[40:60] = -1.0  # locked exactly
    slip[60:80] = rng.uniform(-1e-8, 1e-8, 20)  # D below 1e-3 N
    tan_a[60:80] = rng.uniform(-1e-8, 1e-8, 20)
    fz, mu = rng.uniform(0.0, 8000.0, n), rng.uniform(0.0, 1.2, n)
    fz[60:70] = rng.uniform(0.0, 1e-4, 10)  # ... sliding there, on next to no load
    fz[80:100], mu[100:120] = 0.0, 0.0
    cx, cy = rng.uniform(2e4, 6e4, n), rng.uniform(2e4, 8e4, n)
    return cx, cy, slip, tan_a, mu, fz


def test_dugoff_written_derivatives_equal_jax_autodiff(x64):
    """evjax.tire._dugoff's written-out JVP (forces and slope, with respect to
    every input) against JAX's derivative of the undecorated formula, in
    random directions; both branches are hit (adhesion and sliding), and the
    second derivatives through the rule are finite at the special points."""
    rng = np.random.default_rng(12)
    n = 20000
    primals = tuple(jnp.asarray(a) for a in _dugoff_points(n, rng))
    adhesion = np.asarray(primals[4] * primals[5] * np.maximum(1 + np.asarray(primals[2]), 0)
                          >= 2 * np.hypot(primals[0] * primals[2], primals[1] * primals[3]))
    assert 0.1 < adhesion.mean() < 0.9
    tangents = tuple(jnp.asarray(rng.normal(size=n) * s) for s in (1e3, 1e3, 0.1, 0.1, 0.1, 100.0))
    out, dout = jax.jvp(evjax.tire._dugoff, primals, tangents)
    ref, dref = jax.jvp(evjax.tire._dugoff.fun, primals, tangents)
    for a, b in zip(out, ref, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for a, b in zip(dout, dref, strict=True):
        scale = np.maximum(np.abs(np.asarray(b)), 1.0)
        np.testing.assert_array_less(np.abs(np.asarray(a) - np.asarray(b)) / scale, 1e-8)
    # Second derivatives (the gradient of a rollout differentiates the slope).
    hess = jax.vmap(jax.hessian(lambda *a: sum(evjax.tire._dugoff(*a)), argnums=(2, 3, 4, 5)))(*primals)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(hess))
