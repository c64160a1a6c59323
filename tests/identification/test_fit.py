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
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evjax
import identification.fit as F
from evjax.estimation.log import read_log
from evjax.vehicle_file import with_tire_model
from identification.adequacy import WARNING as ADEQUACY_WARNING
from identification.excitation import excitation, friction_use_summary
from identification.parameters import to_unconstrained
from identification.reference import EXAMPLE_LOG_PATH, EXAMPLE_TRUTH
from tests import _fit_cases
from tests._fit_cases import CONFIG, DURATION, TRUE_CX, TRUE_CY, TRUE_MU, fit_log

#: Every recovery starts 25 % from the truth on every free parameter (cx
#: and mu above it, cy below), so that it cannot lean on a start near it.
OFF = 0.25


def _truth(cx, cy, mu):
    return dict(cx_front=cx[0], cx_rear=cx[1], cy_front=cy[0], cy_rear=cy[1], mu=mu)


def _off_start(params, cx, cy):
    """``params`` with cx (1 + OFF) and cy (1 - OFF) times the truth's."""
    dtype = params.vehicle.m.dtype
    tire = params.tire._replace(cx=jnp.asarray(cx, dtype) * (1 + OFF), cy=jnp.asarray(cy, dtype) * (1 - OFF))
    return params._replace(tire=tire)


def _check_recovery(r, truth, tol):
    for name, value in truth.items():
        start = r.start[r.names.index(name)]
        assert abs(start / value - 1.0) >= 0.2, (name, start, value)
        assert abs(r.value(name) / value - 1.0) < tol[name], (name, r.value(name), value)


@pytest.fixture(scope="module")
def dugoff_log():
    return _fit_cases.dugoff_log()


@pytest.fixture(scope="module")
def dugoff_fit(dugoff_log):
    log, _ = dugoff_log
    base = _off_start(evjax.default_params("dugoff"), TRUE_CX, TRUE_CY)
    return F.fit(log, base, mu=TRUE_MU * (1 + OFF), config=CONFIG)


def test_recovers_dugoff_parameters_from_noisy_log(dugoff_fit):
    # The matched model: a Dugoff log fitted with Dugoff.
    r = dugoff_fit
    truth = _truth(TRUE_CX, TRUE_CY, TRUE_MU)
    _check_recovery(r, truth, {n: 0.03 if n == "mu" else 0.01 for n in truth})
    assert r.loss_final < 0.5 * r.loss_start
    # The standard errors are small and every parameter is identifiable here.
    unc = r.uncertainty
    assert np.all(unc.rel_se < 0.05) and unc.identifiable.all(), unc.warnings
    assert np.allclose(np.diag(unc.corr), 1.0)


def test_frozen_parameters_untouched(dugoff_fit):
    base = dugoff_fit.problem.base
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


def test_table_prints_values_to_the_digits_of_their_standard_errors(dugoff_fit):
    assert F.value_text(41234.7, 53.17) == ("41235", "53")
    assert F.value_text(0.79876, 0.00024) == ("0.79876", "0.00024")
    assert F.value_text(0.85, 60.0) == ("1", "60")
    assert F.value_text(1.3, 0.0996) == ("1.30", "0.10")  # the SE rounds up to 0.10
    assert F.value_text(123456.0, 1234.0) == ("123500", "1200")
    assert F.value_text(5.0, None) == ("5", "")
    r = dugoff_fit
    rows = {line.split()[0]: line.split() for line in r.table()[2:]}
    for i, name in enumerate(r.names):
        value, se = rows[name][1], rows[name][2]
        se_true = float(r.uncertainty.se[i])
        # The SE to two significant digits, the value to the same place.
        assert len(se.replace(".", "").lstrip("0")) == 2 or float(se) >= 10, (name, se)
        assert abs(float(se) - se_true) <= 0.05 * se_true, (name, se, se_true)
        decimals = len(value.split(".")[1]) if "." in value else 0
        assert decimals == (len(se.split(".")[1]) if "." in se else 0), (name, value, se)
        place = 10.0 ** -decimals if decimals else 10.0 ** (math.floor(math.log10(float(se))) - 1)
        assert abs(float(value) - r.values[i]) <= 0.5 * place * (1 + 1e-9), (name, value, r.values[i])
    # fit.json keeps full precision.
    assert r.to_json()["parameters"]["mu"]["value"] == float(r.values[r.names.index("mu")])


def test_a_name_of_the_other_tire_model_is_refused_before_compiling(dugoff_log):
    log, _ = dugoff_log
    for name in ("c_x", "c_y", "e_x", "e_y"):
        config = F.FitConfig(free=("cy", name))
        with pytest.raises(ValueError, match=f"free: '{name}' is a parameter of the Magic Formula"):
            F.build_problem(log, evjax.default_params("dugoff"), config=config)
        F.check_free_for_tire(config.free, "magic")
    # Each shape factor goes to its own field of the Magic Formula tire.
    base = evjax.default_params("magic")
    names = ("c_x", "c_y", "e_x", "e_y")
    p, _ = F.apply_values(base, 0.9, names, jnp.asarray([1.6, 1.5, 0.3, -0.2]))
    assert [float(getattr(p.tire, n)) for n in names] == pytest.approx([1.6, 1.5, 0.3, -0.2])
    assert [F.base_value(p, 0.9, n) for n in names] == pytest.approx([1.6, 1.5, 0.3, -0.2])


def test_friction_use_summary_of_a_known_excitation():
    # ay ramps from 0 to 1.2 mu g over 1000 samples, ax = 0 but for 100
    # samples of ax = -mu g (u = 1, with ay = 0 there): u > 0.5 on 583
    # ramp samples plus the 100, u > 0.8 on 333 plus 100.
    from evjax.estimation.log import Log

    mu, g = 0.8, 9.81
    n = 1000
    k = np.arange(n)
    ay = 1.2 * mu * g * k / n
    ax = np.zeros(n)
    ay[:100], ax[:100] = 0.0, -mu * g
    log = Log(time=0.01 * k, steer=np.zeros(n), yaw_rate=np.zeros(n), ax=ax, ay=ay)
    u = 1.2 * k[100:] / n
    summary = friction_use_summary([log, log], mu, g)
    assert summary["above_0.5"] == pytest.approx((np.sum(u > 0.5) + 100) / n)
    assert summary["above_0.8"] == pytest.approx((np.sum(u > 0.8) + 100) / n)
    assert summary["samples"] == 2 * n and summary["max"] == pytest.approx(1.2 * (n - 1) / n)


def test_excitation_summary_matches_the_true_trajectory(dugoff_fit, dugoff_log):
    _, truth = dugoff_log
    r = dugoff_fit
    e = excitation(r.problem, r.values, r.q, r.mu)
    g = float(r.params.vehicle.g)
    u = np.hypot(np.asarray(truth.ax), np.asarray(truth.ay)) / (TRUE_MU * g)
    for t in (0.5, 0.8):
        # The logged accelerations' noise and bias flip a few samples.
        assert abs(e["friction_use"][f"above_{t:g}"] - np.mean(u > t)) < 0.01, (t, e["friction_use"])
    slip, alpha = np.asarray(truth.slip_ratio), np.asarray(truth.slip_angle)
    use = np.hypot(np.asarray(truth.Fx), np.asarray(truth.Fy)) / (np.asarray(truth.mu) * np.asarray(truth.Fz))
    for axle, wheels in (("front", [0, 1]), ("rear", [2, 3])):
        lo, hi = e["slip_ratio"][axle]
        assert lo == pytest.approx(slip[:, wheels].min(), abs=0.005) and hi == pytest.approx(
            slip[:, wheels].max(), abs=0.005), (axle, e["slip_ratio"])
        lo, hi = e["slip_angle"][axle]
        assert lo == pytest.approx(alpha[:, wheels].min(), abs=0.001) and hi == pytest.approx(
            alpha[:, wheels].max(), abs=0.001), (axle, e["slip_angle"])
        for t in (0.5, 0.8):
            share = np.mean(use[:, wheels] > t)
            assert abs(e["tire_friction_use"][axle][f"above_{t:g}"] - share) < 0.01, (axle, t, share)


@pytest.fixture(scope="module")
def magic_fit():
    """The shipped example log (a Magic Formula truth) fitted with the Magic Formula."""
    start = _off_start(evjax.default_params("dugoff"), EXAMPLE_TRUTH["cx"], EXAMPLE_TRUTH["cy"])
    base = with_tire_model(start, "magic")
    return F.fit(read_log(EXAMPLE_LOG_PATH), base, mu=EXAMPLE_TRUTH["mu"] * (1 + OFF), config=CONFIG,
                 uncertainty=False)


def test_magic_formula_fit_recovers_the_example_log_truth(magic_fit):
    truth = _truth(EXAMPLE_TRUTH["cx"], EXAMPLE_TRUTH["cy"], EXAMPLE_TRUTH["mu"])
    _check_recovery(magic_fit, truth, {n: 0.03 if n == "mu" else 0.02 for n in truth})
    assert isinstance(magic_fit.params.tire, evjax.MagicFormulaTire)


def test_adequacy_passes_on_the_matched_log(dugoff_fit):
    a = dugoff_fit.adequacy
    assert a.adequate and a.warning == "", a
    assert set(a.whiteness) == set(dugoff_fit.problem.static.signals)
    lines = dugoff_fit.table()
    assert any(line.startswith("adequacy: residual autocorrelation") for line in lines)
    assert not any(ADEQUACY_WARNING in line for line in lines)
    assert dugoff_fit.to_json()["adequacy"]["adequate"] is True


def test_adequacy_warns_on_the_example_log_fitted_with_dugoff():
    # The example log's first 6 s (the shared shape: the compiled fit serves),
    # a Magic Formula truth, fitted with Dugoff.
    from evjax.estimation.log import log_from_columns

    cols = {k: v[:600] for k, v in read_log(EXAMPLE_LOG_PATH).columns().items()}
    r = F.fit(log_from_columns(cols), evjax.default_params("dugoff"), mu=0.9, config=CONFIG)
    a = r.adequacy
    assert not a.adequate and a.warning == ADEQUACY_WARNING, a
    assert any(line == f"warning: {ADEQUACY_WARNING}" for line in r.table())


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

