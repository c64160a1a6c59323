"""The running summary statistics (evjax.summary) against NumPy, and simulate_batch's summary modes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
from evjax import SimConfig, maneuvers, summary
from evjax.trajectory import PER_WHEEL_FIELDS, TRAJECTORY_FIELDS, Trajectory

B, T = 5, 30


def _samples(seed=0):
    """T random samples of a (B,) batch, per-wheel fields (4, B) as the scan sees them."""
    rng = np.random.default_rng(seed)
    fields = {}
    for f in TRAJECTORY_FIELDS:
        shape = (T, 4, B) if f in PER_WHEEL_FIELDS else (T, B)
        fields[f] = rng.normal(size=shape).astype(np.float32)
    return fields


def _fold(fields):
    acc = summary.fold_init(jnp.zeros(B))
    for k in range(T):
        acc = summary.fold_step(acc, Trajectory(**{f: jnp.asarray(v[k]) for f, v in fields.items()}))
    return acc


def test_fold_equals_numpy_maxima():
    fields = _samples()
    acc = _fold(fields)
    np.testing.assert_array_equal(np.asarray(acc.peak_ay), np.abs(fields["ay"]).max(axis=0))
    np.testing.assert_array_equal(np.asarray(acc.peak_ax), np.abs(fields["ax"]).max(axis=0))
    np.testing.assert_array_equal(np.asarray(acc.slip_ratio), np.abs(fields["slip_ratio"]).max(axis=(0, 1)))
    np.testing.assert_array_equal(np.asarray(acc.slip_angle), np.abs(fields["slip_angle"]).max(axis=(0, 1)))
    assert np.all(np.asarray(acc.finite))
    vx, vy = np.full(B, 3.0, np.float32), np.full(B, 4.0, np.float32)
    out = summary.fold_finish(acc, jnp.asarray(vx), jnp.asarray(vy))
    assert sorted(out) == sorted(summary.SUMMARY_FIELDS)
    np.testing.assert_allclose(np.asarray(out["final_speed"]), 5.0)
    limit = (np.abs(fields["slip_ratio"]).max(axis=(0, 1)) > summary.SLIP_RATIO_LIMIT) | (
        np.abs(fields["slip_angle"]).max(axis=(0, 1)) > summary.SLIP_ANGLE_LIMIT
    )
    np.testing.assert_array_equal(np.asarray(out["reached_limit"]), limit)


@pytest.mark.parametrize(
    "field, index",
    [("Fy", (7, 2, 1)), ("torque", (3, 1, 4)), ("X", (29, 3)), ("ay", (0, 0)), ("slip_angle", (4, 0, 2))],
)
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_value_marks_its_run(field, index, bad):
    fields = _samples(1)
    fields[field][index] = bad
    run = index[-1]
    out = summary.fold_finish(_fold(fields), jnp.ones(B), jnp.zeros(B))
    finite = np.asarray(out["finite"])
    assert not finite[run] and finite.sum() == B - 1
    for k in ("peak_abs_ay", "peak_abs_ax", "max_abs_slip_ratio", "max_abs_slip_angle", "final_speed"):
        value = np.asarray(out[k])
        assert np.isnan(value[run]) and np.all(np.isfinite(np.delete(value, run))), k
    assert not np.asarray(out["reached_limit"])[run]


def test_simulate_batch_summary_modes():
    p = evjax.default_params()
    ms = maneuvers.random_batch(jax.random.PRNGKey(2), 4, duration=0.1)
    config = SimConfig(output_stride=10)
    plain = evjax.simulate_batch(p, ms, config)
    traj = evjax.simulate_batch(p, ms, config, summary=True)
    stats = traj.summary
    only = evjax.simulate_batch(p, ms, config, summary=True, trajectory=False).summary
    for f in TRAJECTORY_FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(traj, f)), np.asarray(getattr(plain, f)), err_msg=f)
    for k in summary.SUMMARY_FIELDS:
        np.testing.assert_allclose(np.asarray(only[k]).astype(float), np.asarray(stats[k]).astype(float),
                                   rtol=1e-6, err_msg=k)
        assert np.shape(only[k]) == (4,)
    with pytest.raises(ValueError, match="trajectory"):
        evjax.simulate_batch(p, ms, config, trajectory=False)
