"""Tests of :mod:`evjax.maneuvers.registry`: the names, building by name and its options.

References: the list of manoeuvres typed here (tests/maneuvers/_cases.py),
the options' effect on the steps, the time step and the dtype, and the
seed's effect on the random manoeuvre.
"""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from evjax import maneuvers as mv
from tests.maneuvers._cases import NAMES


def test_registry_lists_every_manoeuvre():
    listed = mv.list_maneuvers()
    assert [name for name, _ in listed] == NAMES
    for name, desc in listed:
        assert isinstance(desc, str) and desc and "\n" not in desc
        assert mv.MANEUVERS[name][1] == desc


def test_build_unknown_name_lists_valid_names():
    with pytest.raises(ValueError, match="'nope'") as err:
        mv.build("nope")
    for name in NAMES:
        assert name in str(err.value)


def test_build_duration_and_dt_options():
    m = mv.build("step_steer", duration=1.5, dt=2e-3)
    assert m.num_steps == 750 and m.dt == 2e-3
    with pytest.raises(ValueError, match="duration"):
        mv.build("paper", duration=-1.0)
    with pytest.raises(ValueError, match="dt"):
        mv.build("paper", dt=0.0)


@pytest.mark.parametrize("name", NAMES)
def test_dtype_follows_option(name, x64):
    m64 = mv.build(name, duration=0.5, dtype=jnp.float64)
    m32 = mv.build(name, duration=0.5, dtype=jnp.float32)
    for leaf in jax.tree_util.tree_leaves(m64):
        assert leaf.dtype == jnp.float64
    for leaf in jax.tree_util.tree_leaves(m32):
        assert leaf.dtype == jnp.float32


def test_random_seeded_through_build():
    a, b = mv.build("random", duration=2.0), mv.build("random", duration=2.0)
    c = mv.build("random", duration=2.0, seed=1)
    np.testing.assert_array_equal(np.asarray(a.steer), np.asarray(b.steer))
    assert not np.allclose(np.asarray(a.v_ref), np.asarray(c.v_ref))
    with pytest.raises(ValueError, match="n"):
        mv.random_batch(jax.random.PRNGKey(0), 0)
