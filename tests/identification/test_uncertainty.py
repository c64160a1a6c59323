"""Tests of :mod:`identification.uncertainty`: the Gauss-Newton verdicts on a fit.

The truth is known: a gentle log (lateral acceleration below a third of
mu g, small torques; tests/_fit_cases.py) cannot show the friction
coefficient, so the uncertainty must call mu not identifiable, and name
the friction limit as the reason, while the stiffnesses stay
identifiable. The standard errors of a log that does show every
parameter are checked with the fit that recovers them
(tests/identification/test_fit.py).
"""

import evjax
import identification.fit as F
from tests._fit_cases import CONFIG, fit_log


def test_mu_far_from_the_limit_is_reported_not_identifiable():
    # A gentle log: ay below a third of mu g and small torques.
    log, _ = fit_log("dugoff", seed=2, level=0.3, torque_level=0.1, key=12)
    r = F.fit(log, evjax.default_params("dugoff"), mu=0.9, config=CONFIG)
    i = r.names.index("mu")
    assert not r.uncertainty.identifiable[i]
    assert any(w.startswith("mu: not identifiable") and "friction limit" in w for w in r.uncertainty.warnings)
    # The stiffnesses still are.
    assert all(r.uncertainty.identifiable[r.names.index(n)] for n in ("cy_front", "cy_rear"))
