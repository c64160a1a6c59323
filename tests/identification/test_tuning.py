"""Tests of :mod:`identification.tuning`.

One tuning run on a fixed seed (tests/_tune_cases.py: float32, one
device, computed once per process) is inspected by several tests: the
validation RMSE of vy falls by at least 20 % against the default gains,
the frozen gains are untouched, the saved gains round-trip exactly and
drive ``estimate`` to the same estimates. The float64 finite-difference
check of the loss's gradient runs last: the ``x64`` fixture clears JAX's
caches. ``evjax tune`` is tested in tests/cli/test_tune.py.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from evjax import maneuvers
from evjax.estimation.observer import ObserverGains, default_gains, estimate, load_gains, save_gains
from evjax.params import default_params
from identification import tuning
from identification.parameters import from_unconstrained, to_unconstrained
from tests import _tune_cases


@pytest.fixture(scope="module")
def result():
    return _tune_cases.tuning_result()


def test_tuned_gains_cut_validation_vy_rmse_by_20_percent(result):
    before = result.rmse("validation", "vy", "before")
    after = result.rmse("validation", "vy", "after")
    print("\n".join(result.table_lines("validation")))
    assert after <= 0.8 * before, f"validation vy RMSE {before:.4g} -> {after:.4g} m/s"
    # The training loss fell, and the gains returned are its best.
    h = result.history
    assert min(h["loss"]) < 0.9 * h["loss"][0]
    assert h["loss"][result.best_step] == min(h["loss"])


def test_progress_lines_and_history(result):
    lines = result.progress_lines
    steps = [ln for ln in lines if ln.startswith("tune: step ")]
    assert len(steps) == len(result.history["step"]) >= 2
    assert "loss" in steps[0] and "elapsed" in steps[0] and "compilation" in steps[0]
    assert all(np.isfinite(result.history["loss"]))
    assert set(result.evaluation) == {"train", "validation", "mu_low", "mu_high", "paper"}
    for name, ev in result.evaluation.items():
        for which in ("before", "after"):
            assert set(tuning.TABLE_SIGNALS) <= set(ev[which]["errors"]), (name, which)


def test_tuned_gains_still_converge_from_a_wrong_start(result):
    """The estimator's requirement holds for the tuned gains: from a 20 % wrong initial vx on the
    paper manoeuvre, within 1 % after 2 s (the fixture's paper set is 3 s long).

    Every set starts the observer 20 % off (alternating signs), so the
    loss sees the convergence. Run through the fixture's own compiled
    observer (every set at once, both signs).
    """
    p = default_params("dugoff")
    vx = np.asarray(result.data["paper"].truth.vx[0])
    for f in (0.8, 1.2):
        data = {n: d._replace(vx0=(np.asarray(d.truth.vx[:, 0]) * f).astype(np.float32))
                for n, d in result.data.items()}
        for gains in (result.gains, default_gains()):
            est = tuning._Pools(data).estimates(p, gains)["paper"]
            late = np.asarray(est.time[0]) >= 2.0
            err = np.abs(np.asarray(est.vx[0])[late] - vx[late])
            assert err.max() <= 0.01 * vx[late].max(), (f, float(err.max()))


def test_frozen_gains_untouched(result):
    g0 = default_gains()
    free = set(result.config.free)
    assert free == set(tuning.DEFAULT_FREE)
    for name in ObserverGains._fields:
        a, b = np.asarray(getattr(result.gains, name)), np.asarray(getattr(g0, name))
        assert a.dtype == b.dtype, name
        if name in free:
            assert np.isfinite(a) and a > 0, name
        else:
            assert a.tobytes() == b.tobytes(), name


def test_outputs_and_exact_round_trip(result, tmp_path):
    files = tuning.write_outputs(result, tmp_path)
    assert [p.split("/")[-1] for p in files] == ["gains.json", "tune.json", "loss.png"]
    back = load_gains(tmp_path / "gains.json")
    for name in ObserverGains._fields:
        a, b = np.asarray(getattr(back, name)), np.asarray(getattr(result.gains, name))
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), name
    meta = json.loads((tmp_path / "gains.json").read_text())["meta"]
    assert meta["obtained_by"].startswith("evjax tune") and meta["free"] == list(tuning.DEFAULT_FREE)
    doc = json.loads((tmp_path / "tune.json").read_text())
    assert len(doc["history"]["loss"]) == len(result.history["loss"])
    assert doc["evaluation"]["validation"]["after"]["errors"]["vy"]["rmse"] == result.rmse("validation", "vy")
    with open(tmp_path / "loss.png", "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    # The loaded gains drive the estimator exactly as the tuned ones.
    meas = jax.tree_util.tree_map(lambda a: a[0], result.data["validation"].meas)
    p = default_params("dugoff")
    np.testing.assert_array_equal(estimate(p, back, meas).vy, estimate(p, result.gains, meas).vy)
    # Round trip of arbitrary float32 values too.
    odd = default_gains()._replace(k_vy=jnp.float32(0.1) / 3, v_gate=jnp.nextafter(jnp.float32(0.5), 1))
    back = load_gains(save_gains(tmp_path / "odd.json", odd))
    assert all(np.asarray(a).tobytes() == np.asarray(b).tobytes() for a, b in zip(back, odd, strict=True))


def test_library_bad_inputs():
    with pytest.raises(ValueError, match="free: unknown gain 'mu_road'"):
        tuning.TuneConfig(free=("k_vx", "mu_road"))
    with pytest.raises(ValueError, match="manoeuvres: need at least 2"):
        tuning.TuneConfig(manoeuvres=1)
    with pytest.raises(ValueError, match="reduction"):
        tuning.TuneConfig(reduction="max")
    with pytest.raises(ValueError, match="mu_range"):
        tuning.TuneConfig(mu_range=(0.5, 0.2))
    with pytest.raises(ValueError, match="gains.k_vx: must be > 0 to be tuned"):
        tuning.check_gains(default_gains()._replace(k_vx=jnp.float32(0.0)), ["k_vx"])
    with pytest.raises(ValueError, match="gains.k_gnss: must be in"):
        tuning.check_gains(default_gains()._replace(k_gnss=jnp.float32(1.0)), ["k_gnss"])
    with pytest.raises(ValueError, match="mu_range"):
        maneuvers.random_batch(jax.random.PRNGKey(0), 2, duration=0.1, mu_range=(0.0, 1.0))
    assert tuning.TuneConfig(manoeuvres=2).split == (1, 1)
    assert tuning.TuneConfig(free=" k_vy , tau_wheel ").free == ("k_vy", "tau_wheel")


def test_transforms_invert_and_keep_ranges():
    g = default_gains()
    names = list(ObserverGains._fields)
    props = tuning.gain_properties(names)
    theta = to_unconstrained(g._asdict(), props)
    back = ObserverGains(**from_unconstrained(theta, props))
    for name in names:
        np.testing.assert_allclose(getattr(back, name), getattr(g, name), rtol=1e-6, err_msg=name)
    far = ObserverGains(**from_unconstrained(dict(theta, k_vy=jnp.float32(-50.0), k_gnss=jnp.float32(50.0)),
                                             props))
    assert float(far.k_vy) > 0 and 0 < float(far.k_gnss) <= 1


def test_manoeuvre_friction_ranges(result):
    """Every wheel's friction, dry and after the wet step, stays in its set's range."""
    sets = [("train", tuning.TRAIN_MU), ("validation", tuning.TRAIN_MU), *tuning.ROBUSTNESS_MU]
    for name, (lo, hi) in sets:
        mu = np.asarray(result.data[name].truth.mu)
        assert mu.min() >= lo - 1e-6 and mu.max() <= hi + 1e-6, name
        assert mu.max() - mu.min() > 0.3 * (hi - lo), name  # the range is used, not one value
    assert result.sets["mu_low"]["mu_range"] == [0.15, 0.3]


# --------------------------------------------------------------------------
# Last: float64 (the x64 fixture clears JAX's caches)


def test_gradient_matches_central_differences(result, x64):
    """d loss / d theta for two free gains, reverse mode against central differences, float64.

    A tiny batch: the first two training manoeuvres' first 1.5 s (the
    fixture's float32 truth and measurements, cast to float64). Step
    h = 1e-4 in the unconstrained parameter (a relative step of the gain):
    truncation O(h^2) ~ 1e-8 relative, round-off 1e-16 / h ~ 1e-12.
    Bound 1e-5 relative, far below a wrong derivative. Every default free
    gain's derivative is finite.
    """
    n = 150
    cut = lambda a: jnp.asarray(np.asarray(a)[:2, :n], jnp.float64)  # noqa: E731
    src = result.data["train"]
    tree = jax.tree_util.tree_map
    data = tuning.DataSet(truth=tree(cut, src.truth), meas=tree(cut, src.meas),
                          vx0=jnp.asarray(src.vx0[:2], jnp.float64))
    assert data.meas.ax.dtype == jnp.float64 and data.truth.vy.dtype == jnp.float64
    base = default_gains()
    assert base.k_vx.dtype == jnp.float64
    spec = tuning.LossSpec(start=0.2)
    props = tuning.gain_properties(tuning.DEFAULT_FREE)
    loss = tuning.make_loss(default_params("dugoff"), props, data, spec)
    theta = to_unconstrained(base._asdict(), props)
    value, grads = jax.value_and_grad(loss)(theta)
    assert np.isfinite(float(value)) and float(value) > 0
    for name in tuning.DEFAULT_FREE:
        assert np.isfinite(float(grads[name])), name
    loss_jit = jax.jit(loss)
    h = 1e-4
    for name in ("k_vy", "v_gate_rel"):
        up = dict(theta, **{name: theta[name] + h})
        down = dict(theta, **{name: theta[name] - h})
        fd = (float(loss_jit(up)) - float(loss_jit(down))) / (2 * h)
        ad = float(grads[name])
        assert abs(fd) > 1e-7, f"{name}: the loss does not depend on it; the check would be empty"
        assert abs(ad - fd) <= 1e-5 * abs(fd), f"{name}: grad {ad:.10g}, FD {fd:.10g}"


SHARDED_SCRIPT = """
import numpy as np
from identification import tuning
cfg = dict(manoeuvres=4, validation_fraction=0.5, duration=0.8, steps=3, seed=1, paper_duration=0.8,
           robustness=(), eval_every=2)
sharded = tuning.tune(tuning.TuneConfig(**cfg, shard=True), progress=None)
print("STEP_PROGRAMS", tuning._train_step._cache_size())
one = tuning.tune(tuning.TuneConfig(**cfg, shard=False), progress=None)
for name in sharded.config.free:
    a, b = np.asarray(getattr(sharded.gains, name)), np.asarray(getattr(one.gains, name))
    assert np.allclose(a, b, rtol=1e-4, atol=1e-7), (name, a, b)
print("OK")
"""


def test_sharded_tuning_compiles_its_step_once_and_matches_one_device():
    # Two host devices: the training batch is split over them, and the shared
    # state (gains, optimiser state, parameters) replicated on both, so the
    # step's outputs, replicated too, feed the same compiled program again.
    import os
    import subprocess
    import sys

    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SHARDED_SCRIPT], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.strip().splitlines()
    # One program for the sharded run's every step (the unsharded run adds its own later).
    assert "STEP_PROGRAMS 1" in lines, lines
    assert lines[-1] == "OK"
