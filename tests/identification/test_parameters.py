"""Tests of :mod:`identification.parameters`: ranges, transforms, free and frozen leaves, the parser.

The maps are checked against facts that do not come from the code: the
centre of each range (z = 0: sigmoid 1/2, so the arithmetic mean of a
linear range and the geometric mean of a log-scaled one), the analytic
derivative dp/dz = (hi - lo) s (1 - s) of the linear map, exp(log 2) = 2,
and an optax step that must leave a frozen leaf where it is. float32 unless
a test says otherwise; the float64 test runs last (the ``x64`` fixture
clears JAX's caches).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from identification.parameters import (
    ParameterProperties,
    bounded,
    check_inside,
    from_unconstrained,
    parse_free,
    positive,
    to_unconstrained,
)

#: One leaf of each kind: log-scaled bounded (a stiffness [N/rad]), linear
#: bounded from 0 (a share, as k_gnss), positive (a gain) and a frozen one.
PROPS = dict(cy=bounded(2e3, 5e5), eps=bounded(0.0, 0.1), share=bounded(0.0, 1.0), gain=positive(),
             frozen=positive(free=False))
VALUES = dict(cy=52000.0, eps=0.02, share=0.5, gain=2.0, frozen=7.25)
FREE = ("cy", "eps", "share", "gain")


def _f32(tree):
    return {k: jnp.asarray(v, jnp.float32) for k, v in tree.items()}


def test_round_trip_and_dtype_kept():
    p = _f32(VALUES)
    z = to_unconstrained(p, PROPS)
    back = from_unconstrained(z, PROPS)
    for k in VALUES:
        assert back[k].dtype == jnp.float32, k
        np.testing.assert_allclose(float(back[k]), VALUES[k], rtol=1e-5, err_msg=k)
    # Near each end of the range too (well inside float32's resolution).
    for k, prop in PROPS.items():
        if prop.free and not prop.positive:
            for frac in (1e-4, 1 - 1e-4):
                v = prop.lower + frac * (prop.upper - prop.lower)
                got = float(from_unconstrained({k: to_unconstrained({k: jnp.float32(v)}, {k: prop})[k]},
                                               {k: prop})[k])
                np.testing.assert_allclose(got, v, rtol=1e-4, err_msg=(k, frac))


def test_centre_of_each_range_is_z_zero():
    zero = _f32(dict.fromkeys(VALUES, 0.0))
    p = from_unconstrained(zero, PROPS)
    np.testing.assert_allclose(float(p["cy"]), math.sqrt(2e3 * 5e5), rtol=1e-6)  # geometric mean
    np.testing.assert_allclose(float(p["eps"]), 0.05, rtol=1e-6)  # arithmetic mean
    np.testing.assert_allclose(float(p["share"]), 0.5, rtol=1e-7)
    assert float(p["gain"]) == 1.0
    np.testing.assert_allclose(float(from_unconstrained({"g": jnp.float32(math.log(2.0))},
                                                        {"g": positive()})["g"]), 2.0, rtol=1e-6)
    # The inverse: the centres map to z = 0.
    centres = dict(cy=math.sqrt(2e3 * 5e5), eps=0.05, share=0.5, gain=1.0, frozen=7.25)
    z = to_unconstrained(_f32(centres), PROPS)
    for k in FREE:
        assert abs(float(z[k])) < 1e-5, (k, float(z[k]))


def test_derivative_of_the_linear_map_is_the_analytic_one():
    prop = bounded(0.0, 0.1)
    for zv in (-2.0, 0.3, 4.0):
        grad = jax.grad(lambda z: from_unconstrained({"e": z}, {"e": prop})["e"])(jnp.float32(zv))
        s = 1.0 / (1.0 + math.exp(-zv))
        np.testing.assert_allclose(float(grad), 0.1 * s * (1.0 - s), rtol=1e-5)


@pytest.mark.parametrize("zv", [-1e6, 1e6])
def test_extreme_unconstrained_values_stay_inside_the_range(zv):
    z = _f32(dict.fromkeys(VALUES, zv))
    p = from_unconstrained(z, PROPS)
    for k in FREE:
        v = p[k]
        assert np.isfinite(v), (k, v)
        # The bounds as float32 holds them (0.1 is 0.10000000149 there).
        assert np.float32(PROPS[k].lower) <= v <= np.float32(PROPS[k].upper), (k, v)
    # At the end of the range (exp(log lo) may round one ulp inside it).
    end = "upper" if zv > 0 else "lower"
    for k in ("cy", "eps", "share"):
        np.testing.assert_allclose(float(p[k]), getattr(PROPS[k], end), rtol=1e-6, atol=0, err_msg=k)
    if zv < 0:
        assert float(p["gain"]) == 0.0
    grads = jax.grad(lambda z: sum(v for k, v in from_unconstrained(z, PROPS).items() if k in FREE))(z)
    for k in FREE:
        assert np.isfinite(float(grads[k])), k


def test_finite_values_and_gradients_at_the_bounds():
    for at in ("lower", "upper"):
        p = _f32({k: getattr(prop, at) if prop.free and not prop.positive else VALUES[k]
                  for k, prop in PROPS.items()})
        if at == "lower":
            p["gain"] = jnp.float32(0.0)
        z = to_unconstrained(p, PROPS)
        for k in FREE:
            assert np.isfinite(float(z[k])), (at, k, float(z[k]))
        grads = jax.grad(lambda p: sum(to_unconstrained(p, PROPS)[k] for k in FREE))(p)
        for k in FREE:
            assert np.isfinite(float(grads[k])), (at, k)
        # And z at the bound maps back to the bound.
        back = from_unconstrained(z, PROPS)
        for k in ("cy", "eps", "share"):
            np.testing.assert_allclose(float(back[k]), float(p[k]), rtol=1e-6, atol=1e-6, err_msg=(at, k))


def test_values_outside_the_range_go_to_its_ends_with_finite_gradients():
    """p = 0 below a log-scaled range (log 0 = -inf), p < 0, p past the upper end."""
    for outside, end in ((dict(cy=0.0, eps=-1.0, share=-0.5, gain=-3.0), "lower"),
                         (dict(cy=1e7, eps=0.5, share=2.0, gain=VALUES["gain"]), "upper")):
        p = _f32(dict(VALUES, **outside))
        z = to_unconstrained(p, PROPS)
        grads = jax.grad(lambda p: sum(to_unconstrained(p, PROPS)[k] for k in FREE))(p)
        back = from_unconstrained(z, PROPS)
        for k in FREE:
            assert np.isfinite(float(z[k])) and np.isfinite(float(grads[k])), (end, k)
        for k in ("cy", "eps", "share"):
            np.testing.assert_allclose(float(back[k]), getattr(PROPS[k], end), rtol=1e-6, atol=1e-6,
                                       err_msg=(end, k))


def test_frozen_leaves_unchanged_with_zero_gradient():
    p = _f32(VALUES)
    z = to_unconstrained(p, PROPS)
    assert z["frozen"] is p["frozen"]
    back = from_unconstrained(z, PROPS)
    assert back["frozen"].tobytes() == p["frozen"].tobytes()

    def loss(z):
        q = from_unconstrained(z, PROPS)
        return sum(q[k] ** 2 for k in q)

    grads = jax.grad(loss)(z)
    assert float(grads["frozen"]) == 0.0
    assert all(float(grads[k]) != 0.0 for k in FREE)
    # An optimiser therefore leaves it where it is, bit for bit.
    opt = optax.adam(0.1)
    state = opt.init(z)
    for _ in range(3):
        updates, state = opt.update(jax.grad(loss)(z), state, z)
        z = optax.apply_updates(z, updates)
    assert z["frozen"].tobytes() == p["frozen"].tobytes()
    assert float(z["gain"]) != float(to_unconstrained(p, PROPS)["gain"])


def test_traceable_under_jit():
    p = _f32(VALUES)
    f = jax.jit(lambda p: from_unconstrained(to_unconstrained(p, PROPS), PROPS))
    back = f(p)
    for k in VALUES:
        np.testing.assert_allclose(float(back[k]), VALUES[k], rtol=1e-5, err_msg=k)


def test_vector_leaf_and_tuple_tree():
    props = (bounded(2e3, 5e5), positive())
    p = (jnp.asarray([3e3, 4e4, 4e5], jnp.float32), jnp.float32(0.9))
    back = from_unconstrained(to_unconstrained(p, props), props)
    np.testing.assert_allclose(np.asarray(back[0]), np.asarray(p[0]), rtol=1e-5)
    np.testing.assert_allclose(float(back[1]), 0.9, rtol=1e-6)


def test_structure_and_property_errors():
    with pytest.raises(ValueError, match="props: structure"):
        to_unconstrained(_f32(VALUES), {"cy": PROPS["cy"]})
    with pytest.raises(TypeError, match=r"props\.cy: expected ParameterProperties, got str"):
        from_unconstrained({"cy": jnp.float32(0.0)}, {"cy": "log"})
    with pytest.raises(ValueError, match="upper: expected finite lower < upper"):
        bounded(1.0, 1.0)
    with pytest.raises(ValueError, match="lower: a range without upper bound must start at 0"):
        ParameterProperties(lower=1.0)


def test_check_inside_names_the_leaf_and_the_problem():
    good = _f32(VALUES)
    check_inside(good, PROPS)
    with pytest.raises(ValueError, match=r"gains\.gain: must be > 0 to be tuned, got 0\.0"):
        check_inside(dict(good, gain=jnp.float32(0.0)), PROPS, name="gains", purpose="to be tuned")
    with pytest.raises(ValueError, match=r"params\.share: must be in \(0, 1\) to be fitted, got 1\.0"):
        check_inside(dict(good, share=jnp.float32(1.0)), PROPS)
    with pytest.raises(ValueError, match=r"params\.cy: must be in \(2000, 500000\)"):
        check_inside(dict(good, cy=jnp.float32(np.nan)), PROPS)
    # Frozen leaves are not checked.
    check_inside(dict(good, frozen=jnp.float32(-1.0)), PROPS)


NAMES = ("cx_front", "cx_rear", "cy_front", "cy_rear", "mu")
GROUPS = {"cx": ("cx_front", "cx_rear"), "cy": ("cy_front", "cy_rear")}


def test_parser_reads_strings_sequences_and_groups():
    assert parse_free("cy,mu", NAMES, groups=GROUPS) == ("cy_front", "cy_rear", "mu")
    assert parse_free(" mu , cx_rear ", NAMES, groups=GROUPS) == ("mu", "cx_rear")
    assert parse_free(["cx", "cy_rear"], NAMES, groups=GROUPS) == ("cx_front", "cx_rear", "cy_rear")
    assert parse_free(("mu",), NAMES) == ("mu",)


@pytest.mark.parametrize(
    "free, message",
    [
        ("cy,cz", "free: unknown parameter 'cz'; expected some of cx, cy, cx_front"),
        (["mu", "Mu"], "free: unknown parameter 'Mu'"),
        ("cy,cy_rear", "free: parameter 'cy_rear' given twice"),
        ("mu,mu", "free: parameter 'mu' given twice"),
        (" , ", "free: name at least one parameter of"),
        ([], "free: name at least one parameter of"),
        (3, "free: expected parameter names, got 3"),
    ],
)
def test_parser_errors_name_the_bad_entry(free, message):
    with pytest.raises(ValueError) as info:
        parse_free(free, NAMES, groups=GROUPS)
    assert str(info.value).startswith(message), str(info.value)


def test_parser_noun():
    with pytest.raises(ValueError, match="free: unknown gain 'k_x'"):
        parse_free("k_x", ("k_vx", "k_vy"), noun="gain")


# --------------------------------------------------------------------------
# Last: float64 (the x64 fixture clears JAX's caches)


def test_round_trip_float64(x64):
    p = {k: jnp.asarray(v, jnp.float64) for k, v in VALUES.items()}
    back = from_unconstrained(to_unconstrained(p, PROPS), PROPS)
    for k in VALUES:
        assert back[k].dtype == jnp.float64, k
        np.testing.assert_allclose(float(back[k]), VALUES[k], rtol=1e-13, err_msg=k)
    # The bounds in float64: z finite, within 36.8 of 0 (1 - epsneg is the
    # largest double below 1: log((1 - e) / e) = 36.7).
    z = to_unconstrained(dict(p, cy=jnp.float64(5e5), eps=jnp.float64(0.0)), PROPS)
    assert 30.0 < float(z["cy"]) < 36.8 and -36.8 < float(z["eps"]) < -30.0
