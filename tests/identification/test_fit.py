"""Tests of the fitter (:mod:`identification.fit`).

The truth is always known: logs are simulated with chosen parameters
(identification.reference, tests/_fit_cases.py), measured with the
production-car sensor noise and biases, and the fit must find the truth
again (Dugoff logs), or at least predict a held-out manoeuvre better than
the defaults (Magic Formula logs, a model the fit cannot match exactly).
Gradients are checked against central finite differences in float64. The
logs share one length and the fits one structure, so the jitted fit
compiles once (float32) and is reused; the float64 test comes last
(switching x64 clears JAX's caches, conftest.py). The uncertainty's
verdicts are tested in tests/identification/test_uncertainty.py,
``evjax fit`` in tests/cli/test_fit.py.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
import identification.fit as F
from identification.parameters import to_unconstrained
from tests import _fit_cases
from tests._fit_cases import CONFIG, DURATION, TRUE_CX, TRUE_CY, TRUE_MU, fit_log


@pytest.fixture(scope="module")
def dugoff_log():
    return _fit_cases.dugoff_log()


@pytest.fixture(scope="module")
def dugoff_fit(dugoff_log):
    log, _ = dugoff_log
    return F.fit(log, evjax.default_params("dugoff"), mu=0.9, config=CONFIG)


def test_recovers_dugoff_parameters_from_noisy_log(dugoff_fit):
    r = dugoff_fit
    truth = dict(cx_front=TRUE_CX[0], cx_rear=TRUE_CX[1], cy_front=TRUE_CY[0], cy_rear=TRUE_CY[1], mu=TRUE_MU)
    for name, value in truth.items():
        tol = 0.05 if name == "mu" else 0.02
        assert abs(r.value(name) / value - 1.0) < tol, (name, r.value(name), value)
    # It started away from the truth (the defaults) and moved there.
    assert abs(r.start[r.names.index("cy_rear")] / TRUE_CY[1] - 1.0) > 0.2
    assert r.loss_final < 0.5 * r.loss_start
    # The standard errors are small and every parameter is identifiable here.
    unc = r.uncertainty
    assert np.all(unc.rel_se < 0.05) and unc.identifiable.all(), unc.warnings
    assert np.allclose(np.diag(unc.corr), 1.0)


def test_frozen_parameters_untouched(dugoff_fit):
    base = evjax.default_params("dugoff")
    fitted = dugoff_fit.params
    for group in ("vehicle", "drive", "driver", "motor"):
        for a, b in zip(jax.tree_util.tree_leaves(getattr(base, group)),
                        jax.tree_util.tree_leaves(getattr(fitted, group)), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(base.tire.eps_r), np.asarray(fitted.tire.eps_r))


def test_apply_values_changes_only_the_named_axle():
    base = evjax.default_params("dugoff")
    p, mu = F.apply_values(base, 0.9, ("cy_rear", "jz"), jnp.asarray([70000.0, 3000.0]))
    assert float(p.tire.cy[1]) == 70000.0 and float(p.vehicle.jz) == 3000.0 and mu == 0.9
    assert np.asarray(p.tire.cy)[0] == np.asarray(base.tire.cy)[0]
    np.testing.assert_array_equal(np.asarray(p.tire.cx), np.asarray(base.tire.cx))
    assert F.FitConfig(free="cx,mu").free == ("cx_front", "cx_rear", "mu")
    with pytest.raises(ValueError, match="unknown parameter 'cz'"):
        F.FitConfig(free="cz")


def test_magic_formula_fit_predicts_a_held_out_manoeuvre_better_than_the_defaults():
    mf = dict(cx=(45000.0, 41000.0), cy=(60000.0, 70000.0))
    # Two training logs fitted jointly (3 + 3 segments: the compiled fit of
    # one 6 s log serves), a held-out manoeuvre at another speed and level.
    train = [fit_log("magic", seed=s, mu=0.8, key=13 + s, duration=DURATION / 2, **mf)[0] for s in (3, 6)]
    held_out, _ = fit_log("magic", seed=4, mu=0.8, level=0.9, torque_level=0.7, speed=17.0, key=14, **mf)
    base = evjax.default_params("dugoff")
    r = F.fit(train, base, mu=0.9, config=CONFIG, uncertainty=False)
    assert len(r.problem.segments) == 6 and {seg.log for seg in r.problem.segments} == {0, 1}
    before = F.prediction_errors(held_out, base, mu=0.9, config=CONFIG)
    after = F.prediction_errors(held_out, r.params, mu=r.mu, config=CONFIG)
    assert after["loss"] < 0.7 * before["loss"], (before, after)
    for s in ("yaw_rate", "ay", "wheel_speed"):
        assert after["rms"][s] < before["rms"][s], (s, before["rms"], after["rms"])


def test_masked_samples_and_segments_are_left_out_and_reported(dugoff_log):
    from evjax.estimation.log import log_from_columns

    log, _ = dugoff_log
    cols = log.columns()
    cols["ay"] = cols["ay"].copy()
    cols["ay"][130] = np.nan  # a measurement: masked in the loss
    cols["torque_RL"] = cols["torque_RL"].copy()
    cols["torque_RL"][250] = np.nan  # an input: its segment (rows 200-299) is left out
    masked = log_from_columns(cols, mask_missing=True)
    problem = F.build_problem(masked, config=CONFIG)
    assert [seg.start for seg in problem.segments] == [0, 100, 300, 400, 500]
    assert any("segment at row 200 left out" in n for n in problem.notes)
    w_ay = np.asarray(problem.data.weight[problem.static.signals.index("ay")])
    assert w_ay[1, 30] == 0 and np.count_nonzero(w_ay == 0) == 1
    assert np.isfinite(np.asarray(problem.data.meas[problem.static.signals.index("ay")])).all()
    with pytest.raises(ValueError, match="missing wheel_speed"):
        F.build_problem(log_from_columns({k: v for k, v in cols.items() if not k.startswith("torque")},
                                         require_wheels=False, mask_missing=True), config=CONFIG)


def test_loss_gradient_matches_finite_differences(x64):
    log, _ = fit_log("dugoff", seed=5, duration=0.6, key=15)
    for lateral in (False, True):
        config = F.FitConfig(free=("cx", "cy", "mu", "jz"), segment=0.3, lateral_only=lateral, loss="huber",
                             robust_scale=1.0)
        problem = F.build_problem(log, evjax.default_params("dugoff"), mu=0.85, config=config)
        st = problem.static
        z = {"p": jnp.stack(to_unconstrained((40000.0, 40000.0, 55000.0, 60000.0, 0.8, 2500.0), st.props)),
             "q": jnp.asarray(problem.q0)}
        # One compiled function for both (compilation dominates the test).
        vg = jax.jit(jax.value_and_grad(functools.partial(F._loss_z, st, problem.base, problem.data)))
        f = lambda z, vg=vg: vg(z)[0]  # noqa: E731
        g = vg(z)[1]["p"]
        assert g.dtype == jnp.float64
        eps = 1e-5
        for i in range(z["p"].size):
            e = jnp.zeros_like(z["p"]).at[i].set(eps)
            fd = (f(dict(z, p=z["p"] + e)) - f(dict(z, p=z["p"] - e))) / (2 * eps)
            np.testing.assert_allclose(g[i], fd, rtol=2e-4, atol=1e-9 * abs(float(f(z))),
                                       err_msg=f"lateral={lateral}, {st.names[i]}")
