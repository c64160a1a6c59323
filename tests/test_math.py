"""Tests of evjax._math: the gradient-safe elementwise functions and the arctangent.

Each function is checked against its plain formula (numpy, float64) away
from its singular point, and for a finite value, gradient and second
derivative *at* the singular point, in float32 and in float64. The
arctangent is checked against numpy's, compiled with the library's XLA
options on a batch's array shapes.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax._jit import COMPILER_OPTIONS
from evjax._math import (
    PHI1_SWITCH,
    arctan,
    clip,
    materialize,
    maximum,
    minimum,
    opaque,
    phi1,
    phi1_terms,
    safe_atan2,
    safe_div,
    safe_norm,
    sincos,
)

DTYPES = ["float32", "float64"]
RTOL = {"float32": 2e-6, "float64": 1e-13}


@pytest.fixture(params=DTYPES)
def dtype(request):
    """The dtype under test; float64 runs with x64 enabled."""
    if request.param == "float64":
        request.getfixturevalue("x64")
    return jnp.dtype(request.param)


def _finite(tree):
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(tree))


@functools.partial(jax.jit, static_argnums=0)
def _derivatives(f, *args):
    """Reverse- and forward-mode first derivatives and the Hessian, in one jit."""
    argnums = tuple(range(len(args)))
    return (
        jax.grad(f, argnums=argnums)(*args),
        jax.jacfwd(f, argnums=argnums)(*args),
        jax.hessian(f, argnums=argnums)(*args),
    )


def _rng_pairs(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-10, 10, n) * 10.0 ** rng.uniform(-3, 3, n)
    b = rng.uniform(-10, 10, n) * 10.0 ** rng.uniform(-3, 3, n)
    return a, b


# --- safe_div -----------------------------------------------------------------


def test_safe_div_values(dtype):
    num, den = _rng_pairs()
    got = jax.jit(safe_div)(jnp.asarray(num, dtype), jnp.asarray(den, dtype))
    assert got.dtype == dtype
    num_c = np.asarray(jnp.asarray(num, dtype), np.float64)
    den_c = np.asarray(jnp.asarray(den, dtype), np.float64)
    np.testing.assert_allclose(np.asarray(got, np.float64), num_c / den_c, rtol=RTOL[dtype.name])
    # The fallback where the denominator is exactly zero.
    zero = jnp.zeros((3,), dtype)
    np.testing.assert_array_equal(safe_div(jnp.asarray([1.0, -2.0, 0.0], dtype), zero), 0.0)
    np.testing.assert_array_equal(safe_div(jnp.asarray([1.0, -2.0, 0.0], dtype), zero, fallback=3.5), 3.5)


def test_safe_div_gradient_away_from_zero(dtype):
    num, den = jnp.asarray(3.0, dtype), jnp.asarray(-0.5, dtype)
    (gn, gd), _, _ = _derivatives(safe_div, num, den)
    np.testing.assert_allclose(gn, 1.0 / -0.5, rtol=RTOL[dtype.name])
    np.testing.assert_allclose(gd, -3.0 / 0.25, rtol=RTOL[dtype.name])


@pytest.mark.parametrize("num", [0.0, 1.0, -7.0])
def test_safe_div_finite_at_zero_denominator(dtype, num):
    n, d = jnp.asarray(num, dtype), jnp.asarray(0.0, dtype)
    assert float(safe_div(n, d)) == 0.0
    grads, jac_fwd, hess = _derivatives(safe_div, n, d)
    assert _finite(grads) and _finite(hess) and _finite(jac_fwd)
    # The fallback is a constant: its gradient is zero.
    assert float(grads[0]) == 0.0 and float(grads[1]) == 0.0
    assert grads[0].dtype == dtype


# --- safe_norm ----------------------------------------------------------------


def test_safe_norm_values(dtype):
    x, y = _rng_pairs(seed=1)
    got = jax.jit(safe_norm)(jnp.asarray(x, dtype), jnp.asarray(y, dtype))
    assert got.dtype == dtype
    xc = np.asarray(jnp.asarray(x, dtype), np.float64)
    yc = np.asarray(jnp.asarray(y, dtype), np.float64)
    np.testing.assert_allclose(np.asarray(got, np.float64), np.hypot(xc, yc), rtol=RTOL[dtype.name])


def test_safe_norm_gradient_away_from_origin(dtype):
    x, y = jnp.asarray(3.0, dtype), jnp.asarray(-4.0, dtype)
    (gx, gy), _, hess = _derivatives(safe_norm, x, y)
    np.testing.assert_allclose([gx, gy], [3.0 / 5.0, -4.0 / 5.0], rtol=RTOL[dtype.name])
    # Second derivative d2/dx2 sqrt(x^2 + y^2) = y^2 / r^3.
    np.testing.assert_allclose(hess[0][0], 16.0 / 125.0, rtol=10 * RTOL[dtype.name])


def test_safe_norm_finite_at_origin(dtype):
    z = jnp.asarray(0.0, dtype)
    assert float(safe_norm(z, z)) == 0.0
    grads, jac_fwd, hess = _derivatives(safe_norm, z, z)
    assert _finite(grads) and _finite(hess) and _finite(jac_fwd)
    assert float(grads[0]) == 0.0 and float(grads[1]) == 0.0


# --- safe_atan2 ---------------------------------------------------------------


def test_safe_atan2_values(dtype):
    y, x = _rng_pairs(seed=2)
    got = jax.jit(safe_atan2)(jnp.asarray(y, dtype), jnp.asarray(x, dtype))
    assert got.dtype == dtype
    yc = np.asarray(jnp.asarray(y, dtype), np.float64)
    xc = np.asarray(jnp.asarray(x, dtype), np.float64)
    np.testing.assert_allclose(
        np.asarray(got, np.float64), np.arctan2(yc, xc), rtol=RTOL[dtype.name], atol=1e-7
    )
    # All four quadrants and the axes.
    pts = [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0), (0.0, -2.0), (2.0, 0.0), (-2.0, 0.0)]
    for yy, xx in pts:
        np.testing.assert_allclose(
            float(safe_atan2(jnp.asarray(yy, dtype), jnp.asarray(xx, dtype))), math.atan2(yy, xx), rtol=1e-6
        )


def test_safe_atan2_gradient_away_from_origin(dtype):
    y, x = jnp.asarray(2.0, dtype), jnp.asarray(-1.0, dtype)
    (gy, gx), _, _ = _derivatives(safe_atan2, y, x)
    # d atan2(y, x) = (x dy - y dx) / (x^2 + y^2).
    np.testing.assert_allclose([gy, gx], [-1.0 / 5.0, -2.0 / 5.0], rtol=RTOL[dtype.name])


def test_safe_atan2_finite_at_origin(dtype):
    z = jnp.asarray(0.0, dtype)
    assert float(safe_atan2(z, z)) == 0.0
    grads, jac_fwd, hess = _derivatives(safe_atan2, z, z)
    assert _finite(grads) and _finite(hess) and _finite(jac_fwd)
    assert float(grads[0]) == 0.0 and float(grads[1]) == 0.0


# --- phi1 ---------------------------------------------------------------------


def _phi1_ref(x):
    """(1 - exp(-x)) / x in float64: series below 0.5, expm1 above."""
    x = np.asarray(x, np.float64)
    series = sum((-x) ** k / math.factorial(k + 1) for k in range(25))
    with np.errstate(divide="ignore", invalid="ignore"):
        direct = -np.expm1(-x) / x
    return np.where(x < 0.5, series, direct)


def _dphi1_ref(x):
    """d/dx (1 - exp(-x)) / x in float64: series below 0.5, closed form above."""
    x = np.asarray(x, np.float64)
    series = sum(k * (-1) ** k * x ** (k - 1) / math.factorial(k + 1) for k in range(1, 25))
    with np.errstate(divide="ignore", invalid="ignore"):
        direct = (np.exp(-x) * (x + 1.0) - 1.0) / (x * x)
    return np.where(x < 0.5, series, direct)


def test_phi1_values(dtype):
    x = np.concatenate([np.linspace(0.0, 1.0, 101), np.geomspace(1e-2, 200.0, 200)])
    got = jax.jit(phi1)(jnp.asarray(x, dtype))
    assert got.dtype == dtype
    xc = np.asarray(jnp.asarray(x, dtype), np.float64)
    np.testing.assert_allclose(np.asarray(got, np.float64), _phi1_ref(xc), rtol=RTOL[dtype.name] * 2)


def test_phi1_terms_expm1(dtype):
    """phi1_terms' first output is expm1(-x), on both sides of its switch."""
    x = np.concatenate([np.linspace(0.0, 2.0, 2001), np.geomspace(1e-8, 200.0, 400)])
    xd = jnp.asarray(x, dtype)
    em, g = jax.jit(phi1_terms)(xd)
    assert em.dtype == dtype and g.dtype == dtype
    xc = np.asarray(xd, np.float64)
    np.testing.assert_allclose(np.asarray(em, np.float64), np.expm1(-xc), rtol=RTOL[dtype.name] * 2, atol=0)
    np.testing.assert_array_equal(np.asarray(g), np.asarray(jax.jit(phi1)(xd)))


def test_phi1_accurate_near_switch(dtype):
    """The series and the quotient meet at PHI1_SWITCH without a visible
    jump, in value and slope."""
    core = np.geomspace(1e-6, 2.0, 400)
    edge = PHI1_SWITCH * (1.0 + np.linspace(-1e-3, 1e-3, 41))
    x = jnp.asarray(np.concatenate([core, edge, [PHI1_SWITCH]]), dtype)
    below = np.nextafter(np.asarray(PHI1_SWITCH, dtype), 0)
    above = np.nextafter(np.asarray(PHI1_SWITCH, dtype), 1)
    x = jnp.concatenate([x, jnp.asarray([below, above], dtype)])
    xc = np.asarray(x, np.float64)
    got = np.asarray(jax.jit(phi1)(x), np.float64)
    rtol = 2e-7 if dtype == jnp.float32 else 1e-15
    np.testing.assert_allclose(got, _phi1_ref(xc), rtol=rtol)
    # Slope. Above the switch the autodiff derivative of -(e^{-x} - 1)/x
    # subtracts terms of sizes e^{-x}/x and (1 - e^{-x})/x^2 that cancel to
    # about a quarter of either at x = 0.5, which costs a few ulps there.
    slope = np.asarray(jax.jit(jax.vmap(jax.grad(phi1)))(x), np.float64)
    rtol = 2e-6 if dtype == jnp.float32 else 1e-14
    np.testing.assert_allclose(slope, _dphi1_ref(xc), rtol=rtol)


def test_phi1_at_zero(dtype):
    z = jnp.asarray(0.0, dtype)
    assert float(phi1(z)) == 1.0
    (d1,), (d1f,), ((d2,),) = _derivatives(phi1, z)
    assert _finite((d1, d2, d1f))
    # phi1(x) = 1 - x/2 + x^2/6 - ...: phi1'(0) = -1/2, phi1''(0) = 1/3.
    np.testing.assert_allclose(float(d1), -0.5, rtol=1e-7)
    np.testing.assert_allclose(float(d1f), -0.5, rtol=1e-7)
    np.testing.assert_allclose(float(d2), 1.0 / 3.0, rtol=1e-6)


def test_phi1_finite_gradient_large_argument(dtype):
    x = jnp.asarray([1e-3, 1.0, 50.0, 1e4, 1e8], dtype)
    (g,), _, ((h,),) = jax.vmap(functools.partial(_derivatives, phi1))(x)
    assert _finite((g, h))
    x64_ = np.asarray(x[2:4], np.float64)
    np.testing.assert_allclose(np.asarray(g[2:4], np.float64), _dphi1_ref(x64_), rtol=1e-5)


# --- materialize --------------------------------------------------------------


def test_materialize_is_the_identity_in_value_and_derivatives(dtype):
    """Bit-exact values, and the derivatives of the unwrapped function (the
    analytic ones of f(x) = x^3 sin(x)), in every mode and to second order,
    over values from 1e-30 to 1e30 of either sign and zero."""
    x = jnp.asarray(
        np.concatenate([[0.0, -0.0], np.geomspace(1e-30, 1e30, 25), -np.geomspace(1e-30, 1e30, 25)]),
        dtype,
    )
    tree = {"a": x, "b": (x[:3], None)}
    out = materialize(tree)
    assert jax.tree_util.tree_structure(out) == jax.tree_util.tree_structure(tree)
    np.testing.assert_array_equal(np.asarray(out["a"]), np.asarray(x))
    # Under differentiation too (the conditional returns its operand).
    primal, tangent = jax.jvp(materialize, (x,), (x,))
    np.testing.assert_array_equal(np.asarray(primal), np.asarray(x))
    np.testing.assert_array_equal(np.asarray(tangent), np.asarray(x))

    y = jnp.asarray(np.linspace(-3.0, 3.0, 13), dtype)
    f = lambda v: jnp.sum(materialize(v) ** 3 * jnp.sin(materialize(v)))  # noqa: E731
    g, jf, hess = _derivatives(f, y)
    yn = np.asarray(y, np.float64)
    dg = 3 * yn**2 * np.sin(yn) + yn**3 * np.cos(yn)
    d2 = 6 * yn * np.sin(yn) + 6 * yn**2 * np.cos(yn) - yn**3 * np.sin(yn)
    np.testing.assert_allclose(np.asarray(g[0]), dg, rtol=RTOL[dtype.name] * 10, atol=1e-5)
    np.testing.assert_allclose(np.asarray(jf[0]), dg, rtol=RTOL[dtype.name] * 10, atol=1e-5)
    np.testing.assert_allclose(np.diag(np.asarray(hess[0][0])), d2, rtol=RTOL[dtype.name] * 10, atol=1e-4)
    assert np.asarray(g[0]).dtype == dtype


def test_materialize_stores_in_every_mode():
    """The fusion boundary (a conditional, which XLA cannot fuse across)
    survives compilation of the function, its gradient and its JVP."""
    x = jnp.linspace(-1.0, 1.0, 8)
    f = lambda v: jnp.sum(jnp.sin(materialize(v * 2.0)) ** 2)  # noqa: E731
    for g in (f, jax.grad(f), lambda v: jax.jvp(f, (v,), (v,))):
        assert jax.jit(g).lower(x).compile().as_text().count("conditional(") >= 1


def test_materialize_under_vmap_and_grad():
    """vmap inside grad and grad inside vmap, with batched and shared
    values in one tree, inside a jitted scan (a conditional inside a custom
    JVP rule failed here): the analytic gradient of sum_i p0 p1 x_i 10 per step."""

    def roll(p, x):
        def body(s, _):
            fz = materialize(jnp.stack([x, 2 * x, 3 * x, 4 * x]) * p[0])
            shared = materialize(p[1] * jnp.ones(4))
            both = materialize((fz, shared))
            return s + jnp.sum(both[0] * both[1]), None

        return jax.lax.scan(body, 0.0, None, length=3)[0]

    roll = jax.jit(roll)
    p, xs = jnp.array([1.5, 2.0]), jnp.array([0.0, 1.0, 3.0])
    g = jax.grad(lambda q: jnp.sum(jax.vmap(roll, in_axes=(None, 0))(q, xs)))(p)
    np.testing.assert_allclose(np.asarray(g), [3 * 10 * 2.0 * 4.0, 3 * 10 * 1.5 * 4.0], rtol=1e-6)
    per = jax.vmap(jax.grad(roll), in_axes=(None, 0))(p, xs)
    np.testing.assert_allclose(np.asarray(per), 3 * np.outer(np.asarray(xs), [20.0, 15.0]), rtol=1e-6)


# sincos: against numpy's sin and cos of the same (rounded) arguments, in
# float64. Bounds: a few ulp of 1 (float32 eps 1.2e-7, float64 2.2e-16).
SINCOS_ATOL = {"float32": 2.5e-7, "float64": 1e-15}


@pytest.mark.parametrize("span", [10.0, 1e4])
def test_sincos_matches_numpy(dtype, span):
    rng = np.random.default_rng(0)
    x = np.concatenate([
        rng.uniform(-span, span, 100_000),
        np.arange(-40, 41) * (np.pi / 4),  # quadrant boundaries and the points between
        [0.0, -0.0, 1e-30, -1e-30],
    ]).astype(dtype)
    s, c = jax.jit(sincos)(jnp.asarray(x))
    assert s.dtype == dtype and c.dtype == dtype
    ref = x.astype(np.float64)
    np.testing.assert_allclose(np.asarray(s, np.float64), np.sin(ref), rtol=0, atol=SINCOS_ATOL[dtype.name])
    np.testing.assert_allclose(np.asarray(c, np.float64), np.cos(ref), rtol=0, atol=SINCOS_ATOL[dtype.name])


def test_sincos_derivatives(dtype):
    """d sin = cos and d cos = -sin, in both modes, to the same accuracy."""
    x = jnp.asarray(np.linspace(-20.0, 20.0, 2001), dtype)
    ds = jax.vmap(jax.grad(lambda t: sincos(t)[0]))(x)
    dc = jax.vmap(jax.jacfwd(lambda t: sincos(t)[1]))(x)
    ref = np.asarray(x, np.float64)
    atol = 2 * SINCOS_ATOL[dtype.name]
    np.testing.assert_allclose(np.asarray(ds, np.float64), np.cos(ref), rtol=0, atol=atol)
    np.testing.assert_allclose(np.asarray(dc, np.float64), -np.sin(ref), rtol=0, atol=atol)


def _piecewise_cases(dtype):
    """(a, b) pairs of every ordering, the ties included, broadcast against a
    scalar and a (3,) operand."""
    a = jnp.asarray([-2.0, 0.5, 1.0, 3.0, 1.0, -1.0], dtype)
    b = jnp.asarray([1.0, 0.5, -1.0, 3.5, 1.0, -1.0], dtype)
    return a, b


@pytest.mark.parametrize("ours, theirs, pick_b", [
    (maximum, jnp.maximum, lambda a, b: a < b),
    (minimum, jnp.minimum, lambda a, b: a > b),
])
def test_maximum_minimum_values_and_one_sided_derivatives(dtype, ours, theirs, pick_b):
    """Values equal jnp.maximum / jnp.minimum (ties, broadcasting, NaN in the
    first operand); the derivative is that of the operand taken, the first
    one at a tie, in reverse and forward mode."""
    a, b = _piecewise_cases(dtype)
    np.testing.assert_array_equal(ours(a, b), theirs(a, b))
    np.testing.assert_array_equal(ours(a, dtype.type(0.75)), theirs(a, dtype.type(0.75)))
    np.testing.assert_array_equal(ours(a[:3], b[:3][:, None]), theirs(a[:3], b[:3][:, None]))
    assert bool(jnp.isnan(ours(jnp.asarray(jnp.nan, dtype), dtype.type(1.0))))
    takes_b = np.asarray(pick_b(a, b))
    ga, gb = jax.vmap(jax.grad(ours, argnums=(0, 1)))(a, b)
    np.testing.assert_array_equal(ga, np.where(takes_b, 0.0, 1.0))
    np.testing.assert_array_equal(gb, np.where(takes_b, 1.0, 0.0))
    _, ta = jax.jvp(ours, (a, b), (jnp.ones_like(a), jnp.zeros_like(b)))
    np.testing.assert_array_equal(ta, np.where(takes_b, 0.0, 1.0))
    # Away from the ties the derivative is jnp's own; at a tie jnp splits it.
    ja = jax.vmap(jax.grad(theirs))(a, b)
    off_tie = np.asarray(a != b)
    np.testing.assert_array_equal(np.asarray(ga)[off_tie], np.asarray(ja)[off_tie])
    np.testing.assert_array_equal(np.asarray(ja)[~off_tie], 0.5)


def test_clip_values_and_one_sided_derivatives(dtype):
    """clip equals jnp.clip; its derivative is the bound's outside [lo, hi]
    and x's inside and on the bounds; a derivative finite-differenced on the
    side of the tie the derivative belongs to agrees."""
    x = jnp.asarray([-3.0, -1.0, 0.2, 1.0, 2.5], dtype)
    lo, hi = dtype.type(-1.0), dtype.type(1.0)
    np.testing.assert_array_equal(clip(x, lo, hi), jnp.clip(x, lo, hi))
    np.testing.assert_array_equal(clip(x, x - 1.0, x + 2.0), x)
    gx, glo, ghi = jax.vmap(jax.grad(clip, argnums=(0, 1, 2)), in_axes=(0, None, None))(x, lo, hi)
    np.testing.assert_array_equal(gx, [0.0, 1.0, 1.0, 1.0, 0.0])
    np.testing.assert_array_equal(glo, [1.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(ghi, [0.0, 0.0, 0.0, 0.0, 1.0])
    # At x = hi the derivative in x is 1: that of the side below the bound.
    h = dtype.type(1e-3)
    fd = (clip(hi, lo, hi) - clip(hi - h, lo, hi)) / h
    np.testing.assert_allclose(fd, gx[3], rtol=1e-3)
    _, t = jax.jvp(clip, (x, lo, hi), (jnp.zeros_like(x), jnp.ones_like(lo), jnp.ones_like(hi)))
    np.testing.assert_array_equal(t, [1.0, 0.0, 0.0, 0.0, 1.0])


def test_opaque_is_the_identity_and_keeps_symbolic_zero_tangents(dtype):
    """opaque: values, first and second derivatives and vmap of the identity;
    and a leaf that is not differentiated gets no tangent (JAX's own
    optimization_barrier gives it one of zeros, which the rollout's
    gradients then carried through every step: evjax._math.opaque)."""
    dt = dtype
    a = jnp.asarray([0.5, -1.0, 2.0], dt)
    b = jnp.asarray([3.0, 0.0, -0.25], dt)

    def f(a, b):
        x, y = opaque((a, b))
        return jnp.sum(jnp.sin(x) * y**2)

    def ref(a, b):
        return jnp.sum(jnp.sin(a) * b**2)

    x, y = opaque((a, b))
    assert x.dtype == dt and np.array_equal(x, a) and np.array_equal(y, b)
    for g, r in ((jax.grad(f, (0, 1)), jax.grad(ref, (0, 1))), (jax.hessian(f), jax.hessian(ref))):
        for got, want in zip(jax.tree_util.tree_leaves(jax.jit(g)(a, b)),
                             jax.tree_util.tree_leaves(r(a, b)), strict=True):
            np.testing.assert_allclose(got, want, rtol=RTOL[dt.name])
    batched = jax.vmap(jax.grad(f), in_axes=(0, None))(jnp.stack([a, 2 * a]), b)
    np.testing.assert_allclose(batched[1], jax.grad(ref)(2 * a, b), rtol=RTOL[dt.name])
    _, tangent = jax.jvp(lambda u: f(u, b), (a,), (jnp.ones_like(a),))
    np.testing.assert_allclose(tangent, jnp.sum(jnp.cos(a) * b**2), rtol=RTOL[dt.name])
    # The derivative in a alone: the barrier in the linear map holds one operand, a's tangent.
    _, linear = jax.linearize(lambda u: f(u, b), a)
    barriers = [e for e in jax.make_jaxpr(linear)(a).jaxpr.eqns
                if e.primitive.name in ("evjax_opaque", "optimization_barrier")]
    assert barriers and all(len(e.invars) == 1 for e in barriers)
    # An output left unused: its cotangent is a symbolic zero through the transpose.
    np.testing.assert_array_equal(jax.grad(lambda u: jnp.sum(opaque((u, 2 * u))[0]))(a), jnp.ones_like(a))
    assert opaque(()) == () and opaque({}) == {}


# ---------------------------------------------------------------------------
# The arctangent: XLA's own is miscompiled with 512-bit vectors on AVX-512


def test_arctan_matches_numpy_under_the_library_compiler_options():
    """evjax's arctangent, compiled with evjax's options, on the array shapes
    a batch gives it ((4, B) with B = 16 to 1000): numpy's within 3 ulp.
    XLA's own ``jnp.arctan`` under the same options returned whole vector
    lanes of zeros on the AVX-512 machine (the batch's corrupted slip angles)."""
    rng = np.random.default_rng(0)
    f = jax.jit(arctan, compiler_options=dict(COMPILER_OPTIONS))
    for b in (16, 64, 200, 1000):
        x = (rng.standard_normal((4, b)) * rng.choice([1e-3, 1.0, 30.0], (4, b))).astype(np.float32)
        got = np.asarray(f(jnp.asarray(x)))
        want = np.arctan(x.astype(np.float64))
        assert np.all(np.abs(got - want) <= 3 * np.spacing(np.abs(want).astype(np.float32))), b


def test_the_library_never_calls_xla_arctan():
    """No module of evjax or identification calls ``jnp.arctan`` (see the test above)."""
    import pathlib

    import identification

    roots = [pathlib.Path(evjax.__file__).parent, pathlib.Path(identification.__file__).parent]
    calls = [f"{p}:{i}" for r in roots for p in r.rglob("*.py")
             for i, line in enumerate(p.read_text().splitlines(), 1) if "jnp.arctan(" in line]
    assert not calls, calls
