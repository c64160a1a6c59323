"""The estimator: sensors, the paper's observer, the EKF baselines and measured logs.

- :mod:`~evjax.estimation.log`: :class:`Log`, the one type of measured
  data, and its file format (CSV, NPZ, MAT; read, validated, written);
- :mod:`~evjax.estimation.sensors`: the sensor model (noise, bias,
  quantisation, rates) that turns a trajectory into a :class:`Log`;
- :mod:`~evjax.estimation.observer`: the paper's longitudinal and lateral
  velocity observers, slip, sideslip and tire-force estimates;
- :mod:`~evjax.estimation.ekf`: the extended and linear Kalman filter
  baselines;
- :mod:`~evjax.estimation.mbds`: the bundled real test-track log;
- :mod:`~evjax.estimation.pipeline`: simulate, measure, estimate and score,
  on simulated data or on a log;
- :mod:`~evjax.estimation.plots`: the estimation figures (matplotlib,
  imported on use).
"""

from evjax.estimation.ekf import default_ekf_noise as default_ekf_noise
from evjax.estimation.ekf import ekf as ekf
from evjax.estimation.ekf import linear_kf as linear_kf
from evjax.estimation.log import Log as Log
from evjax.estimation.log import LogError as LogError
from evjax.estimation.log import read_log as read_log
from evjax.estimation.log import validate_log as validate_log
from evjax.estimation.log import write_log as write_log
from evjax.estimation.mbds import mbds_params as mbds_params
from evjax.estimation.mbds import read_mbds_log as read_mbds_log
from evjax.estimation.observer import ObserverConfig as ObserverConfig
from evjax.estimation.observer import ObserverGains as ObserverGains
from evjax.estimation.observer import default_gains as default_gains
from evjax.estimation.observer import estimate as estimate
from evjax.estimation.observer import estimation_errors as estimation_errors
from evjax.estimation.pipeline import LINEAR_KF as LINEAR_KF
from evjax.estimation.pipeline import linear_kf_noise_from_log as linear_kf_noise_from_log
from evjax.estimation.pipeline import load_estimates as load_estimates
from evjax.estimation.pipeline import log_references as log_references
from evjax.estimation.pipeline import reference_errors as reference_errors
from evjax.estimation.pipeline import run_estimators as run_estimators
from evjax.estimation.pipeline import run_on_log as run_on_log
from evjax.estimation.pipeline import save_estimates as save_estimates
from evjax.estimation.pipeline import simulate_and_measure as simulate_and_measure
from evjax.estimation.sensors import SensorConfig as SensorConfig
from evjax.estimation.sensors import default_sensor_params as default_sensor_params
from evjax.estimation.sensors import measure as measure
