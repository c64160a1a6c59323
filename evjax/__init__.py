"""evjax: a differentiable simulator of electric vehicles with four in-wheel motors.

Pure JAX functions over pytrees, rolled out with ``lax.scan``, batched with
``vmap`` and differentiable with ``grad``. The model is documented in
MODEL.md (copied from the project's shared reference); frames follow
ISO 8855, units are SI.
"""

from evjax import gradients as gradients
from evjax._jit import COMPILER_OPTIONS as COMPILER_OPTIONS
from evjax._jit import jit as jit
from evjax.maneuvers.signals import Maneuver as Maneuver
from evjax.maneuvers.signals import make_maneuver as make_maneuver
from evjax.maneuvers.signals import validate_maneuver as validate_maneuver
from evjax.params import DriveParams as DriveParams
from evjax.params import DriverParams as DriverParams
from evjax.params import Params as Params
from evjax.params import VehicleParams as VehicleParams
from evjax.params import default_params as default_params
from evjax.params import validate_params as validate_params
from evjax.simulator import SimConfig as SimConfig
from evjax.simulator import State as State
from evjax.simulator import initial_state as initial_state
from evjax.simulator import rollout as rollout
from evjax.simulator import simulate as simulate
from evjax.simulator import simulate_batch as simulate_batch
from evjax.simulator import step as step
from evjax.tire import DugoffTire as DugoffTire
from evjax.tire import MagicFormulaTire as MagicFormulaTire
from evjax.tire import dugoff_forces as dugoff_forces
from evjax.tire import magic_formula_forces as magic_formula_forces
from evjax.tire import tire_forces as tire_forces
from evjax.trajectory import TRAJECTORY_FIELDS as TRAJECTORY_FIELDS
from evjax.trajectory import Trajectory as Trajectory

__version__ = "0.1.0"
