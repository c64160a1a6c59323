"""Tests of evjax.params: the default preset and validate_params.

The expected values are MODEL.md section 2's table (paper Table 1 plus the
values marked *assumed*) and section 6's drive values, typed here.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax.params import validate_params

VEHICLE_TABLE = dict(
    m=1562.0, jz=2630.0, jw=1.284, lf=1.104, lr=1.421, h=0.5, area=2.04, rho=1.2, cd=0.25,
    crr=0.01, radius=0.294, bf=1.5, br=1.5, g=9.81, eps_v=0.5, tau_lt=0.02,
)
DRIVE_TABLE = dict(
    gear=3.0, tm_max=385.0, p_max=80e3, tau_m=2e-3, n_max=4000.0 * 2.0 * 3.141592653589793 / 60.0
)


@pytest.mark.parametrize("tire", ["dugoff", "magic"])
def test_default_params_match_model_table(tire):
    p = evjax.default_params(tire)
    for name, value in VEHICLE_TABLE.items():
        np.testing.assert_allclose(float(getattr(p.vehicle, name)), value, rtol=1e-7, err_msg=name)
    for name, value in DRIVE_TABLE.items():
        np.testing.assert_allclose(float(getattr(p.drive, name)), value, rtol=1e-7, err_msg=name)
    np.testing.assert_allclose(np.asarray(p.tire.cx), [37407.0, 37407.0], rtol=1e-7)
    np.testing.assert_allclose(np.asarray(p.tire.cy), [51918.0, 51918.0], rtol=1e-7)
    assert float(p.tire.eps_r) == 0.0
    np.testing.assert_allclose(float(p.driver.lookahead), 5.0)
    expected_type = evjax.DugoffTire if tire == "dugoff" else evjax.MagicFormulaTire
    assert type(p.tire) is expected_type
    validate_params(p)


def test_default_motor_envelope_gives_the_model_traction():
    """MODEL.md section 6: G Tm_max = 1160 N m at the wheel, about 0.4 g or more with four motors."""
    p = evjax.default_params()
    wheel_torque = float(p.drive.gear * p.drive.tm_max)
    np.testing.assert_allclose(wheel_torque, 1155.0, rtol=1e-6)
    accel = 4 * wheel_torque / float(p.vehicle.radius) / float(p.vehicle.m)
    assert accel > 0.4 * 9.81


def test_dtype_float32_by_default():
    p = evjax.default_params("magic")
    for leaf in jax_leaves(p):
        assert leaf.dtype == jnp.float32


def test_dtype_float64_under_x64(x64):
    for tire in ("dugoff", "magic"):
        p = evjax.default_params(tire)
        for leaf in jax_leaves(p):
            assert leaf.dtype == jnp.float64


def test_explicit_dtype_wins_over_x64(x64):
    p = evjax.default_params(dtype=jnp.float32)
    assert all(leaf.dtype == jnp.float32 for leaf in jax_leaves(p))


def jax_leaves(tree):
    return jax.tree_util.tree_leaves(tree)


def test_unknown_tire_raises():
    with pytest.raises(ValueError, match="tire"):
        evjax.default_params("pacejka96")


def _with(p, group, **values):
    obj = getattr(p, group)
    obj = obj._replace(**{k: jnp.asarray(v, dtype=jnp.float32) for k, v in values.items()})
    return p._replace(**{group: obj})


BAD = [
    ("vehicle", "m", 0.0),
    ("vehicle", "m", -1.0),
    ("vehicle", "jz", 0.0),
    ("vehicle", "jz", -2630.0),
    ("vehicle", "jw", 0.0),
    ("vehicle", "jw", -1.0),
    ("vehicle", "radius", 0.0),
    ("vehicle", "radius", -0.3),
    ("vehicle", "h", math.nan),
    ("vehicle", "m", math.inf),
    ("drive", "tau_m", math.nan),
    ("tire", "cx", [-1.0, 37407.0]),
    ("tire", "cy", [51918.0, -5.0]),
    ("tire", "cx", [math.nan, 37407.0]),
    ("tire", "eps_r", -0.01),
    ("tire", "eps_r", math.nan),
]


@pytest.mark.parametrize("tire", ["dugoff", "magic"])
@pytest.mark.parametrize("group,field,value", BAD)
def test_validate_params_names_the_field(tire, group, field, value):
    p = _with(evjax.default_params(tire), group, **{field: value})
    with pytest.raises(ValueError, match=rf"^{group}\.{field}: must be"):
        validate_params(p)


MF_BAD = [
    ("c_x", 2.0),
    ("c_x", 2.5),
    ("c_x", 0.0),
    ("c_x", -1.0),
    ("c_y", 2.0),
    ("c_y", 3.0),
    ("c_y", 0.0),
    ("e_x", 1.01),
    ("e_x", 5.0),
    ("e_y", 1.5),
    ("e_x", math.nan),
]


@pytest.mark.parametrize("field,value", MF_BAD)
def test_validate_magic_formula_shape_factors(field, value):
    p = _with(evjax.default_params("magic"), "tire", **{field: value})
    with pytest.raises(ValueError, match=rf"^tire\.{field}: must be"):
        validate_params(p)


@pytest.mark.parametrize("field,value", [("c_x", 1.99), ("c_y", 0.01), ("e_x", 1.0), ("e_y", -10.0)])
def test_magic_formula_shape_factors_in_range_pass(field, value):
    validate_params(_with(evjax.default_params("magic"), "tire", **{field: value}))


def test_validate_params_rejects_wrong_types():
    p = evjax.default_params()
    with pytest.raises(TypeError, match="params"):
        validate_params(p._asdict())
    with pytest.raises(TypeError, match="tire"):
        validate_params(p._replace(tire=(1.0, 2.0)))
