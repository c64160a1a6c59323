"""identification: fitting and tuning on top of evjax's public API.

Fitting tire and vehicle parameters to logs (``evjax fit``) and tuning the
estimator's gains (``evjax tune``) with optax live here, apart from the
simulator: the evjax library never imports this package (only the
command line's commands do, when they run), and this package uses only
evjax's public names.

- :mod:`identification.tuning`: the observer's gains by gradient descent on
  the estimation error over random manoeuvres (``evjax tune``).
- :mod:`identification.reference`: reference logs simulated with a known
  truth and sensor noise; the example log in ``identification/data``.
- :mod:`identification.fit`: tire and vehicle parameters fitted to logs
  (multiple shooting, optax Adam / L-BFGS; ``evjax fit``).
- :mod:`identification.uncertainty`: Gauss-Newton standard errors and
  identifiability warnings.
- :mod:`identification.parameters`: free and frozen parameters, their
  ranges and unconstrained coordinates (fitting and tuning alike); the
  parser of a user's free-parameter list.
- :mod:`identification.robust`: the robust losses (l2, Huber, Cauchy).
"""

from identification.fit import FitConfig as FitConfig
from identification.fit import FitResult as FitResult
from identification.fit import prediction_errors as prediction_errors
from identification.parameters import ParameterProperties as ParameterProperties
from identification.parameters import from_unconstrained as from_unconstrained
from identification.parameters import parse_free as parse_free
from identification.parameters import to_unconstrained as to_unconstrained
from identification.reference import excitation_maneuver as excitation_maneuver
from identification.reference import reference_log as reference_log
from identification.tuning import DEFAULT_FREE as DEFAULT_FREE
from identification.tuning import GAIN_RANGES as GAIN_RANGES
from identification.tuning import TuneConfig as TuneConfig
from identification.tuning import TuneResult as TuneResult
from identification.tuning import batch_loss as batch_loss
from identification.tuning import check_gains as check_gains
from identification.tuning import gain_properties as gain_properties
from identification.tuning import make_loss as make_loss
from identification.tuning import simulate_sets as simulate_sets
from identification.tuning import tune as tune
from identification.tuning import tuning_sets as tuning_sets
from identification.uncertainty import Uncertainty as Uncertainty
from identification.uncertainty import gauss_newton as gauss_newton
