"""Tests of :mod:`identification.uncertainty`: the Gauss-Newton verdicts on a fit, and the
coverage of the cluster-robust intervals.

The truth is known: a gentle log (lateral acceleration below a third of
mu g, small torques; tests/_fit_cases.py) cannot show the friction
coefficient, so the uncertainty must call mu not identifiable, and name
the friction limit as the reason, while the stiffnesses stay
identifiable. The standard errors of a log that does show every
parameter are checked with the fit that recovers them
(tests/identification/test_fit.py); their calibration here: over ten
matched-model logs the robust 95 % intervals must miss the truth at most
as often as exact ones would with probability 0.997, and the Gauss-Newton
intervals, for white residuals, must fail that bound.
"""

import numpy as np
import pytest

import evjax
import identification.fit as F
from tests._fit_cases import CONFIG, TRUE_CX, TRUE_CY, TRUE_MU, fit_log


def test_mu_far_from_the_limit_is_reported_not_identifiable():
    # A gentle log: ay below a third of mu g and small torques.
    log, _ = fit_log("dugoff", seed=2, level=0.3, torque_level=0.1, key=12)
    r = F.fit(log, evjax.default_params("dugoff"), mu=0.9, config=CONFIG)
    i = r.names.index("mu")
    assert not r.uncertainty.identifiable[i]
    assert any(w.startswith("mu: not identifiable") and "friction limit" in w for w in r.uncertainty.warnings)
    # The stiffnesses still are.
    assert all(r.uncertainty.identifiable[r.names.index(n)] for n in ("cy_front", "cy_rear"))


#: Coverage trials: matched-model (Dugoff truth, Dugoff fit) logs of the
#: shared shape (6 s, so the fit compiled for the other tests serves), each
#: with its own manoeuvre seed and noise key, the default sensors (noise,
#: quantisation and biases). experiments/se_calibration.py runs 30 of them.
COVERAGE_SEEDS = range(200, 210)
#: Most misses of the 95 % intervals over 10 fits x 5 parameters: with
#: exact intervals (p = 0.95, taken as independent) P(misses >= 9) = 0.003.
MOST_MISSES = 8


@pytest.fixture(scope="module")
def coverage_fits():
    truth = np.array([*TRUE_CX, *TRUE_CY, TRUE_MU])
    out = []
    for seed in COVERAGE_SEEDS:
        log, _ = fit_log("dugoff", seed=seed, key=seed)
        r = F.fit(log, evjax.default_params("dugoff"), mu=0.9, config=CONFIG)
        out.append((np.abs(r.values - truth), r.uncertainty))
    return out


def test_robust_intervals_cover_the_truth_and_gauss_newton_ones_do_not(coverage_fits):
    robust = sum(int(np.sum(err > u.t_quantile * u.se)) for err, u in coverage_fits)
    gn = sum(int(np.sum(err > 1.96 * u.se_gauss_newton)) for err, u in coverage_fits)
    n = 5 * len(coverage_fits)
    assert robust <= MOST_MISSES, (robust, n)
    # The white-residual intervals fail the same test (the test can fail).
    assert gn > MOST_MISSES, (gn, n)
    # Six segments for five parameters: said so.
    u = coverage_fits[0][1]
    assert u.clusters == 6 and any("rest on 6 segments" in w for w in u.warnings)
    assert u.t_quantile == pytest.approx(2.5706, abs=1e-4)  # Student's t, 5 degrees of freedom
