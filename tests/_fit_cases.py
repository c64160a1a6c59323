"""Simulated logs shared by the fitter's tests (identification and ``evjax fit``).

The truth is known: a log is simulated with chosen parameters
(identification.reference), measured with the production-car sensor noise
and biases. The logs share one length and the fits one structure, so the
jitted fit compiles once (float32) and is reused. ``functools.cache``
shares the Dugoff log between the test modules of one pytest process
(tests/identification/test_fit.py, tests/cli/test_fit.py).
"""

import functools

import jax

import identification.fit as F
from identification.reference import excitation_maneuver, reference_log, truth_params

TRUE_CX = (42000.0, 38000.0)
TRUE_CY = (58000.0, 66000.0)
TRUE_MU = 0.85
DURATION = 6.0
# Huber's loss (c = 3 noise sigmas): quadratic for the noise of a model that
# fits, linear for the large wheel-spin residuals where Dugoff cannot follow
# a Magic Formula truth (with l2 those dominate, and the fitted model then
# predicted the held-out wheel speeds worse than the defaults).
CONFIG = F.FitConfig(free=("cx", "cy", "mu"), segment=1.0, steps=60, loss="huber")


def fit_log(tire, *, seed, mu=TRUE_MU, level=1.1, torque_level=0.9, speed=20.0, cx=TRUE_CX, cy=TRUE_CY,
            duration=DURATION, key=0):
    man = excitation_maneuver(mu=mu, duration=duration, level=level, torque_level=torque_level, seed=seed,
                              speed=speed)
    return reference_log(man, jax.random.PRNGKey(key), params=truth_params(tire, cx=cx, cy=cy))


@functools.cache
def dugoff_log():
    """``(log, truth)``: the Dugoff log the fit must recover TRUE_CX, TRUE_CY and TRUE_MU from."""
    return fit_log("dugoff", seed=1, key=11)
