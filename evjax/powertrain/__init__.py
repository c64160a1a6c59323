"""The powertrain: the in-wheel motors and the drives built on them (MODEL.md section 6).

- :mod:`~evjax.powertrain.envelope`: the torque-speed envelope every drive
  clamps to, and the 'lag' drive's rate;
- :mod:`~evjax.powertrain.pmsm`: the PMSM's parameters, equations and
  torque references (MTPA, flux);
- :mod:`~evjax.powertrain.dtc`: the two-level inverter under Direct Torque
  Control, sample by sample and over a vehicle step;
- :mod:`~evjax.powertrain.drives`: the drives 'ideal', 'lag' and 'dtc' as
  objects with one ``init`` / ``step`` signature, and their registry.
"""

from evjax.powertrain.drives import DRIVE_NAMES as DRIVE_NAMES
from evjax.powertrain.drives import DRIVES as DRIVES
from evjax.powertrain.drives import Drive as Drive
from evjax.powertrain.drives import DriveStep as DriveStep
from evjax.powertrain.drives import get_drive as get_drive
from evjax.powertrain.dtc import DEFAULT_TS as DEFAULT_TS
from evjax.powertrain.dtc import MotorSamples as MotorSamples
from evjax.powertrain.dtc import MotorState as MotorState
from evjax.powertrain.dtc import MotorTrajectory as MotorTrajectory
from evjax.powertrain.dtc import initial_motor_state as initial_motor_state
from evjax.powertrain.dtc import simulate_motor as simulate_motor
from evjax.powertrain.envelope import clamp_torque as clamp_torque
from evjax.powertrain.envelope import torque_limit as torque_limit
from evjax.powertrain.pmsm import MotorParams as MotorParams
from evjax.powertrain.pmsm import default_motor_params as default_motor_params
