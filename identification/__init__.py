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
"""

from identification.fit import FitConfig as FitConfig
from identification.fit import FitResult as FitResult
from identification.fit import prediction_errors as prediction_errors
from identification.reference import excitation_maneuver as excitation_maneuver
from identification.reference import reference_log as reference_log
from identification.tuning import DEFAULT_FREE as DEFAULT_FREE
from identification.tuning import TRANSFORMS as TRANSFORMS
from identification.tuning import TuneConfig as TuneConfig
from identification.tuning import TuneResult as TuneResult
from identification.tuning import batch_loss as batch_loss
from identification.tuning import make_loss as make_loss
from identification.tuning import simulate_sets as simulate_sets
from identification.tuning import to_gains as to_gains
from identification.tuning import to_unconstrained as to_unconstrained
from identification.tuning import tune as tune
from identification.tuning import tuning_sets as tuning_sets
from identification.uncertainty import Uncertainty as Uncertainty
from identification.uncertainty import gauss_newton as gauss_newton
