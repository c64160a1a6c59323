"""The NumPy baseline of benchmarks/ computes what evjax computes.

The benchmark compares evjax's speed with benchmarks/numpy_model.py; this
test checks that the two are the same computation (float64, random
manoeuvres with the speed controller, torque vectoring and split friction).
"""


import jax
import numpy as np

import evjax
from benchmarks import numpy_model
from evjax import maneuvers


def test_numpy_baseline_matches_evjax(x64):
    params = evjax.default_params()
    # 3 s, so that the torque-speed envelope binds: evjax and the baseline
    # both clamp the 'lag' drive's request at the step start's wheel speeds
    # (a clamp at every stage's speeds instead moved the wheel speeds by
    # 0.02 rad/s here).
    ms = maneuvers.random_batch(jax.random.PRNGKey(5), 6, duration=3.0)
    traj = evjax.simulate_batch(params, ms)
    final, (vx, r, omega) = numpy_model.simulate(
        numpy_model.params_from_evjax(params), numpy_model.maneuvers_to_numpy(ms), record=True
    )
    np.testing.assert_allclose(vx, np.asarray(traj.vx), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(r, np.asarray(traj.yaw_rate), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(omega, np.asarray(traj.wheel_speed), rtol=1e-9, atol=1e-8)


def test_numpy_baseline_sees_the_exact_lag(x64, monkeypatch):
    """The comparison above resolves how the 'lag' drive's torque is
    integrated: the baseline with the torque by RK4's stages instead of
    its exact solution differs from evjax by
    far more than the tolerance of the comparison (measured: 3.6e-5 rad/s
    in wheel speed, against 1.5e-12 with the exact solution)."""
    params = evjax.default_params()
    ms = maneuvers.random_batch(jax.random.PRNGKey(5), 6, duration=3.0)
    traj = evjax.simulate_batch(params, ms)
    monkeypatch.setattr(numpy_model, "EXACT_LAG", False)
    _, (_, _, omega) = numpy_model.simulate(
        numpy_model.params_from_evjax(params), numpy_model.maneuvers_to_numpy(ms), record=True
    )
    assert np.max(np.abs(omega - np.asarray(traj.wheel_speed))) > 1e-5
