"""The chunked batch runner (evjax.runner) against one simulate_batch of the whole batch."""

import functools
import os

import jax
import numpy as np
import pytest

import evjax
from evjax import SimConfig, maneuvers, runner, simulator
from evjax.plotting import batch_summary
from evjax.trajectory import TRAJECTORY_FIELDS

N, DURATION, STRIDE = 10, 0.2, 10


@pytest.fixture(scope="module")
def reference():
    p = evjax.default_params()
    key = jax.random.PRNGKey(7)
    make = functools.partial(maneuvers.random_batch, key, duration=DURATION)
    whole = evjax.simulate_batch(p, make(N, offset=0), SimConfig(output_stride=STRIDE))
    return p, key, jax.tree_util.tree_map(np.asarray, whole)


@pytest.fixture(scope="module")
def every_step(reference):
    """The batch's trajectory at every step and its final state (the
    runner's statistics are over every step and end at the final state)."""
    p, key, _ = reference
    ms = maneuvers.random_batch(key, N, duration=DURATION)
    final, traj = simulator._batch_jit(p, ms, SimConfig(), None, False, False)
    traj = jax.tree_util.tree_map(np.asarray, traj)
    return traj, np.hypot(np.asarray(final.vehicle.vx), np.asarray(final.vehicle.vy))


def _make(key):
    return lambda offset, size: maneuvers.random_batch(key, size, duration=DURATION, offset=offset)


def test_chunks_stream_the_same_trajectories_and_summary(reference, every_step, tmp_path):
    p, key, whole = reference
    calls, firsts = [], []

    def progress(done, n, elapsed, chunk_s):
        calls.append((done, n))
        firsts.append((elapsed, chunk_s[0]))

    res = runner.run_batch(p, _make(key), N, config=SimConfig(output_stride=STRIDE), chunk=4,
                           folder=str(tmp_path / "traj"), progress=progress)
    if len(jax.devices()) in (1, 2, 4):
        assert (res.chunk, res.chunks, res.samples) == (4, 3, 20)  # 4 + 4 + 2 (the last trimmed)
        assert calls == [(4, N), (8, N), (10, N)]
    # The first chunk's time is the run's until then: it includes the
    # drawing and compiling of the first launch, as BatchResult says.
    assert firsts[0][0] == firsts[0][1] and len(res.chunk_s) == res.chunks
    got = runner.load_folder(res.folder)
    for f in TRAJECTORY_FIELDS:
        want = getattr(whole, f)
        assert got[f].shape == want.shape, f
        # Chunks of 4 against one block of 10: float32 rounding of other
        # block sizes only (measured below 1e-5 of the scale).
        scale = max(1.0, float(np.max(np.abs(want))))
        assert np.max(np.abs(got[f] - want)) <= 1e-4 * scale, f
    # The statistics folded in the scan equal the NumPy summary (an
    # independent implementation, evjax.plotting.batch_summary) of the
    # trajectory at every step, whatever the stride kept; the final speed
    # is the final state's.
    traj, final_speed = every_step
    ref = batch_summary({f: getattr(traj, f) for f in TRAJECTORY_FIELDS})
    ref["final_speed"] = final_speed
    for k in runner.SUMMARY_FIELDS:
        np.testing.assert_allclose(res.summary[k].astype(float), ref[k].astype(float), rtol=1e-4, atol=1e-5,
                                   err_msg=k)
    # The kept samples miss some of the peaks.
    kept = batch_summary({f: getattr(whole, f) for f in TRAJECTORY_FIELDS})
    assert np.all(kept["peak_abs_ay"] <= res.summary["peak_abs_ay"] * (1 + 1e-6))
    assert np.any(kept["peak_abs_ay"] < res.summary["peak_abs_ay"] * (1 - 1e-4))
    # Packed into one .npz without loading: np.load reads the same arrays.
    path = runner.pack_npz(res.folder, str(tmp_path / "trajectory.npz"))
    with np.load(path) as z:
        assert sorted(z.files) == sorted(TRAJECTORY_FIELDS)
        np.testing.assert_array_equal(z["Fy"], got["Fy"])


def test_generated_chunks_equal_stored_ones(reference, every_step, tmp_path):
    """Chunks of RandomBatch (maneuvers.random_source, what the CLI runs):
    the signals built in the rollout from the members' random numbers give
    the trajectories and statistics of the stored batch (random_batch)."""
    p, key, whole = reference
    make = lambda offset, size: maneuvers.random_source(key, size, duration=DURATION, offset=offset)  # noqa: E731
    res = runner.run_batch(p, make, N, config=SimConfig(output_stride=STRIDE), chunk=4,
                           folder=str(tmp_path / "traj"))
    got = runner.load_folder(res.folder)
    for f in TRAJECTORY_FIELDS:
        want = getattr(whole, f)
        scale = max(1.0, float(np.max(np.abs(want))))
        assert got[f].shape == want.shape and np.max(np.abs(got[f] - want)) <= 1e-4 * scale, f
    alone = runner.run_batch(p, make, N, config=SimConfig(output_stride=STRIDE), chunk=4)
    np.testing.assert_allclose(alone.summary["final_speed"], every_step[1], rtol=1e-5)
    peak_ay = np.max(np.abs(every_step[0].ay), axis=1)
    np.testing.assert_allclose(alone.summary["peak_abs_ay"], peak_ay, rtol=1e-4)
    for k in runner.SUMMARY_FIELDS:
        np.testing.assert_allclose(alone.summary[k].astype(float), res.summary[k].astype(float), rtol=1e-6,
                                   err_msg=k)


def test_summary_only_and_the_memory_budget(reference, every_step, tmp_path):
    p, key, whole = reference
    steps, samples = 200, 20
    per = runner.bytes_per_maneuver(steps, samples, 4, trajectories=False)
    budget = 3 * per + 1  # room for 3 manoeuvres
    assert runner.plan_chunk(N, steps, samples, itemsize=4, memory_budget=budget, trajectories=False) == 3
    res = runner.run_batch(p, _make(key), N, config=SimConfig(output_stride=STRIDE), memory_budget=budget)
    # A multiple of the device count (2 when another test's CLI run set up a
    # host device per core before JAX started).
    d = len(jax.devices())
    assert res.folder is None and res.chunk == 3 // d * d and res.chunks == -(-N // res.chunk)
    np.testing.assert_allclose(res.summary["final_speed"], every_step[1], rtol=1e-5)
    peak_ay = np.max(np.abs(every_step[0].ay), axis=1)
    np.testing.assert_allclose(res.summary["peak_abs_ay"], peak_ay, rtol=1e-5)
    assert not os.listdir(tmp_path)


def test_plan_chunk_rules():
    # A multiple of the device count, never more than the batch needs.
    assert runner.plan_chunk(5, 100, 10, itemsize=4, memory_budget=2**30, devices=4) == 8
    assert runner.plan_chunk(100000, 10000, 1000, itemsize=4, memory_budget=2**30, devices=2) % 2 == 0
    # 100000 ten-second manoeuvres at the default batch stride in a 24 GB
    # machine's share: chunks of at most the budget.
    per = runner.bytes_per_maneuver(10000, 1000, 4)
    c = runner.plan_chunk(100000, 10000, 1000, itemsize=4, memory_budget=4 * 2**30, devices=2)
    assert c * per <= 4 * 2**30 < (c + 2) * per
    with pytest.raises(ValueError, match="memory_budget"):
        runner.plan_chunk(10, 10000, 10000, itemsize=4, memory_budget=1000)
    with pytest.raises(ValueError, match="memory_budget"):
        runner.plan_chunk(10, 100, 10, itemsize=4, memory_budget=-1)
