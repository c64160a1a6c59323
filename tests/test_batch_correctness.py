"""The batched rollout against the single one, field by field, and bit for bit across calls.

``simulate_batch`` runs the batch in its own (4, B) layout, tiled and
chunked, compiled with evjax's XLA options; ``jax.vmap(evjax.simulate)``
runs each member as the single rollout does. Their trajectories must agree
within float rounding in every field, for random and extreme (tests/_fuzz.py)
batches, at several sizes and strides, with and without the summary; two
identical calls must agree bit for bit; and every summary statistic must equal
the same statistic computed with NumPy from the stride-1 trajectory.
"""

import csv

import jax
import numpy as np
import pytest

import evjax
import evjax.simulator as sim
from evjax import SimConfig, maneuvers, summary
from tests._fuzz import fuzz_batch

# float32 round-off of the batch-minor layout against vmap's, relative to
# each field's scale (measured below 6e-6 on the fuzz and random batches; a
# wrong lane or member is off by O(1), a wheel that chatters by 1e-2 or
# more). A field's scale is its largest value, but at least its natural
# unit: the slips are differences of speeds over a speed, rounded relative
# to 1 (0.1); the tire forces follow from the slips times stiffnesses and
# are rounded relative to a wheel's load (m g / 4); the accelerations sum
# the forces (1 g); the drive torque 300 N m; the rest 1 in SI units.
REL = {"float32": 2e-5, "float64": 1e-11}
FLOOR = {"ax": 9.81, "ay": 9.81, "slip_ratio": 0.1, "slip_angle": 0.1, "Fx": 3830.0, "Fy": 3830.0,
         "Fz": 3830.0, "torque": 300.0}


def _vmapped(params, man, config):
    """(final state, trajectory) of every member through the single rollout."""
    return jax.vmap(lambda m: evjax.rollout(params, m, config), in_axes=(0,))(man)


def _assert_fields_close(got, want, rel, label=""):
    for name in evjax.TRAJECTORY_FIELDS:
        a, b = np.asarray(getattr(got, name)), np.asarray(getattr(want, name))
        assert a.shape == b.shape, (label, name)
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(b)), (label, name)
        scale = max(float(np.max(np.abs(b))), FLOOR.get(name, 1.0))
        err = float(np.max(np.abs(a - b)))
        assert err <= rel * scale, f"{label} {name}: max |batch - vmap| = {err:.3g} (scale {scale:.3g})"


def _assert_bitwise(a, b, label=""):
    for x, y, path in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b),
                          jax.tree_util.tree_flatten_with_path(a)[0], strict=True):
        same = np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        assert same, (label, jax.tree_util.keystr(path[0]))


def _numpy_statistics(traj, final):
    """:data:`evjax.summary.SUMMARY_FIELDS` from a stride-1 trajectory and the final state, in NumPy."""
    b = traj.time.shape[0]
    flat = lambda x: np.abs(np.asarray(x, np.float64)).reshape(b, -1)  # noqa: E731
    ratio, angle = flat(traj.slip_ratio).max(axis=1), flat(traj.slip_angle).max(axis=1)
    return dict(
        peak_abs_ay=flat(traj.ay).max(axis=1),
        peak_abs_ax=flat(traj.ax).max(axis=1),
        max_abs_slip_ratio=ratio,
        max_abs_slip_angle=angle,
        final_speed=np.hypot(*(np.asarray(v, np.float64) for v in (final.vehicle.vx, final.vehicle.vy))),
        reached_limit=(ratio > summary.SLIP_RATIO_LIMIT) | (angle > summary.SLIP_ANGLE_LIMIT),
        finite=np.all([np.all(np.isfinite(np.asarray(x).reshape(b, -1)), axis=1)
                       for x in jax.tree_util.tree_leaves(traj)], axis=0),
    )


def _assert_statistics(stats, want, rel, label=""):
    assert sorted(stats) == sorted(summary.SUMMARY_FIELDS)
    for k in summary.SUMMARY_FIELDS:
        got = np.asarray(stats[k])
        if k in ("reached_limit", "finite"):
            # A peak within rounding of a threshold may fall either side of it.
            ratio, angle = want["max_abs_slip_ratio"], want["max_abs_slip_angle"]
            near = ((np.abs(ratio - summary.SLIP_RATIO_LIMIT) < 1e-4)
                    | (np.abs(angle - summary.SLIP_ANGLE_LIMIT) < 1e-4))
            assert np.array_equal(got[~near], want[k][~near]), (label, k)
            continue
        assert np.all(got >= 0), (label, k, got.min())  # peaks of absolute values, speeds
        np.testing.assert_allclose(got, want[k], rtol=rel, atol=rel * max(1.0, want[k].max()),
                                   err_msg=f"{label} {k}")


# ---------------------------------------------------------------------------
# Field by field against vmap of the single rollout


@pytest.fixture(scope="module")
def fuzz200():
    """200 extreme manoeuvres of 0.3 s, a path follower every 7th member from 3 on."""
    params = evjax.default_params()
    man = fuzz_batch(0, 200, 300, followers=range(3, 200, 7))
    return params, man, _vmapped(params, man, SimConfig())


@pytest.mark.parametrize("one_kernel", [False, True])
def test_extreme_batch_equals_vmap_field_by_field(fuzz200, one_kernel):
    params, man, (_, want) = fuzz200
    got = evjax.simulate_batch(params, man, SimConfig(one_kernel=one_kernel))
    _assert_fields_close(got, want, REL["float32"], f"one_kernel={one_kernel}")


def test_tiled_extreme_batch_equals_vmap(fuzz200, monkeypatch):
    """Tiles of 80 over 200 members (the last overlapping its neighbour), the
    path followers (every 7th member) at every position of a tile in turn:
    equal to vmap, and bit for bit equal across two calls."""
    params, man, (_, want) = fuzz200
    monkeypatch.setattr(sim, "BATCH_TILE", 96)
    assert sim._tiling(200) == (3, 80)
    sim._batch_jit.clear_cache()
    try:
        got = evjax.simulate_batch(params, man)
        again = evjax.simulate_batch(params, man)
    finally:
        sim._batch_jit.clear_cache()
    _assert_fields_close(got, want, REL["float32"], "tiled")
    _assert_bitwise(got, again, "tiled")


def test_strided_batch_with_summary_equals_vmap_and_numpy(fuzz200):
    """Stride 10 with the summary folded in: the kept samples equal vmap's
    every tenth, and each statistic equals NumPy's over vmap's stride-1
    trajectory (peaks over every step, the final speed of the final state)."""
    params, man, (final, want) = fuzz200
    got = evjax.simulate_batch(params, man, SimConfig(output_stride=10), summary=True)
    stats = got.summary
    _assert_fields_close(got, jax.tree_util.tree_map(lambda a: a[:, ::10], want), REL["float32"], "stride 10")
    numpy_stats = _numpy_statistics(want, final)
    assert numpy_stats["finite"].all()
    _assert_statistics(stats, numpy_stats, 1e-4, "stride 10")
    config = SimConfig(output_stride=10)
    only = evjax.simulate_batch(params, man, config, summary=True, trajectory=False).summary
    _assert_statistics(only, numpy_stats, 1e-4, "summary only")


@pytest.mark.parametrize("b", [1, 16, 1000, 2048])
def test_random_batches_equal_vmap(b):
    """Random batches (the CLI's) of 1, 16, 1000 and 2048 (two tiles) members,
    built inside the rollout (and, but for 16, stored), against vmap of the
    single rollout of their signals."""
    params = evjax.default_params()
    source = maneuvers.random_source(jax.random.PRNGKey(b), b, duration=0.2)
    stored = source.materialize()
    final, want = _vmapped(params, stored, SimConfig())
    if b != 16:
        _assert_fields_close(evjax.simulate_batch(params, stored), want, REL["float32"], f"stored {b}")
    got = evjax.simulate_batch(params, source, summary=True)
    stats = got.summary
    _assert_fields_close(got, want, REL["float32"], f"source {b}")
    _assert_statistics(stats, _numpy_statistics(want, final), 1e-4, f"source {b}")


def test_float64_extreme_batch_equals_vmap_and_is_deterministic(x64):
    params = evjax.default_params()
    man = fuzz_batch(1, 64, 200, followers=(0, 17, 63), dtype=np.float64)
    _, want = _vmapped(params, man, SimConfig())
    got = evjax.simulate_batch(params, man)
    _assert_fields_close(got, want, REL["float64"], "float64")
    _assert_bitwise(got, evjax.simulate_batch(params, man), "float64")
    _assert_bitwise(got, evjax.simulate_batch(params, man), "float64, third call")


# ---------------------------------------------------------------------------
# Bit for bit across identical calls


def test_mixed_batch_is_bitwise_deterministic():
    """124 members of 0.4 s (15 path followers, brakes, zero friction), three
    identical calls, every output bit equal; with the summary, and with one
    kernel forced both ways."""
    params = evjax.default_params()
    man = fuzz_batch(2, 124, 400, followers=range(3, 124, 8))
    for config in (SimConfig(), SimConfig(one_kernel=True)):
        first = evjax.simulate_batch(params, man, config, summary=True)
        for _ in range(2):
            _assert_bitwise(first, evjax.simulate_batch(params, man, config, summary=True), str(config))


def test_dtc_batch_is_bitwise_deterministic():
    params = evjax.default_params()
    man = fuzz_batch(3, 64, 20, followers=(5, 40))
    config = SimConfig(drive="dtc")
    a = evjax.simulate_batch(params, man, config, motor_outputs=True)
    _assert_bitwise(a, evjax.simulate_batch(params, man, config, motor_outputs=True), "dtc")
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(a))


# ---------------------------------------------------------------------------
# The command line's summary.csv against NumPy


def test_summary_csv_equals_numpy_of_the_trajectory(tmp_path):
    """``evjax simulate --maneuver random --batch 48 --summary-only``: every
    column of summary.csv equals the statistic NumPy computes from the
    stride-1 trajectory of the same random manoeuvres (vmap of the single
    rollout), to the file's 6 digits."""
    from evjax.cli import main

    out = tmp_path / "batch"
    assert main(["simulate", "--maneuver", "random", "--batch", "48", "--duration", "0.3", "--seed", "5",
                 "--summary-only", "--out", str(out)]) == 0
    with open(out / "summary.csv") as fh:
        rows = list(csv.reader(fh))
    header, values = rows[0], np.asarray(rows[1:], float)
    cols = {h.split(" [")[0]: values[:, i] for i, h in enumerate(header)}
    params = evjax.default_params()
    man = maneuvers.random_source(jax.random.PRNGKey(5), 48, duration=0.3).materialize()
    final, traj = _vmapped(params, man, SimConfig())
    want = _numpy_statistics(traj, final)
    np.testing.assert_array_equal(cols["run"], np.arange(48))
    _assert_statistics({k: cols[k] for k in summary.SUMMARY_FIELDS}, want, 2e-5, "summary.csv")
