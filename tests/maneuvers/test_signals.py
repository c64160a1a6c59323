"""Tests of :mod:`evjax.maneuvers.signals`: stacking manoeuvres and validating them where they lie.

References: the members of a stack are the manoeuvres stacked, leaf by
leaf; a bad value found by the device checks of a large batch is the one
the host checks name (field, message and index), with the checks counted.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax import maneuvers as mv

# ----------------------------------------------------------------------------
# Stacking
# ----------------------------------------------------------------------------


def test_stack_matches_individual_manoeuvres():
    parts = [mv.paper(duration=1.0), mv.step_steer(duration=1.0), mv.regen_braking(duration=1.0)]
    batch = mv.stack(parts)
    evjax.validate_maneuver(batch, batched=True)
    assert batch.dt == 1e-3 and batch.steer.shape == (3, 1000) and batch.torque.shape == (3, 1000, 4)
    for i, part in enumerate(parts):
        for a, b in zip(jax.tree_util.tree_leaves(part), jax.tree_util.tree_leaves(batch), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[i])


def test_stack_rejects_mismatched_manoeuvres():
    with pytest.raises(ValueError, match="steer"):
        mv.stack([mv.paper(duration=1.0), mv.paper(duration=2.0)])
    with pytest.raises(ValueError, match="dt"):
        mv.stack([mv.paper(duration=1.0), mv.paper(duration=1.0, dt=2e-3)])
    with pytest.raises(ValueError, match="path"):
        mv.stack([mv.paper(duration=1.0), mv.double_lane_change(duration=1.0)])
    with pytest.raises(ValueError, match="at least one"):
        mv.stack([])


# ----------------------------------------------------------------------------
# Validation of large manoeuvres where they lie
# ----------------------------------------------------------------------------


def _first_steps(batch):
    """The first 4 members' first 20 steps."""
    return jax.tree_util.tree_map(lambda a: a[:4, :20] if a.ndim > 1 and a.shape[1] == 2000 else a[:4], batch)


@pytest.fixture
def device_checks(monkeypatch):
    """Every manoeuvre of JAX arrays checked on the device, the calls counted."""
    from evjax.maneuvers import signals as maneuver_module

    calls = []
    flags = maneuver_module._invalid_flags

    def counted(fields):
        calls.append(1)
        return flags(fields)

    monkeypatch.setattr(maneuver_module, "DEVICE_CHECK_SIZE", 0)
    monkeypatch.setattr(maneuver_module, "_invalid_flags", counted)
    return calls


@pytest.mark.parametrize(
    "field, index, value, message",
    [
        ("torque", (2, 7, 3), np.nan, r"maneuver.torque: NaN or inf at index \(2, 7, 3\)"),
        ("steer", (1, 0), np.inf, r"maneuver.steer: NaN or inf at index \(1, 0\)"),
        ("brake", (0, 5, 1), -1.0, r"maneuver.brake: must be >= 0, got .* at index \(0, 5, 1\)"),
        ("speed_control", (3, 9), 1.5,
         r"maneuver.speed_control: must be in \[0, 1\], got .* at index \(3, 9\)"),
        ("path_ds", (2,), 0.0, r"maneuver.path_ds: must be > 0"),
    ],
)
def test_device_checks_find_what_the_host_checks_find(batch, device_checks, field, index, value, message):
    small = _first_steps(batch)
    evjax.validate_maneuver(small, batched=True)  # valid: the device checks pass it
    assert len(device_checks) == 1
    bad = dataclasses.replace(small, **{field: getattr(small, field).at[index].set(value)})
    with pytest.raises(ValueError, match=message):
        evjax.validate_maneuver(bad, batched=True)
    assert len(device_checks) == 2


def test_device_checks_pass_huge_finite_values(batch, device_checks):
    # Their sum overflows to inf: the device check defers to the host, which
    # finds nothing wrong.
    small = _first_steps(batch)
    huge = dataclasses.replace(small, torque=jnp.full_like(small.torque, 3e38))
    evjax.validate_maneuver(huge, batched=True)
    assert len(device_checks) == 1
