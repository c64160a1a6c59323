"""Manoeuvres: the input signals of a rollout, the standard ones and random ones.

- :mod:`~evjax.maneuvers.signals`: the :class:`Maneuver` type (the signals
  on a uniform time grid), its constructor, checks and :func:`stack`;
- :mod:`~evjax.maneuvers.library`: the standard manoeuvres (ISO 7401,
  FMVSS 126, ISO 3888-1, ISO 4138, the source paper's, braking and
  friction steps);
- :mod:`~evjax.maneuvers.random`: random manoeuvres and generated batches
  (:class:`RandomBatch`) for training and fitting;
- :mod:`~evjax.maneuvers.registry`: the manoeuvres by name
  (:func:`build`, :func:`list_maneuvers`);
- :mod:`~evjax.maneuvers.inputs`: input files, a manoeuvre's signals as a
  CSV or npz table (:func:`read_inputs`, :func:`write_inputs`);
- :mod:`~evjax.maneuvers.file`: manoeuvre files, a library manoeuvre and
  its arguments in TOML (:func:`read_maneuver_file`).
"""

from evjax.maneuvers.file import ManeuverFileError as ManeuverFileError
from evjax.maneuvers.file import read_maneuver_file as read_maneuver_file
from evjax.maneuvers.inputs import InputError as InputError
from evjax.maneuvers.inputs import read_inputs as read_inputs
from evjax.maneuvers.inputs import read_inputs_file as read_inputs_file
from evjax.maneuvers.inputs import write_inputs as write_inputs
from evjax.maneuvers.library import constant_radius as constant_radius
from evjax.maneuvers.library import double_lane_change as double_lane_change
from evjax.maneuvers.library import full_acceleration as full_acceleration
from evjax.maneuvers.library import lane_change_profile as lane_change_profile
from evjax.maneuvers.library import linear_steer as linear_steer
from evjax.maneuvers.library import mu_step as mu_step
from evjax.maneuvers.library import paper as paper
from evjax.maneuvers.library import regen_braking as regen_braking
from evjax.maneuvers.library import sine_with_dwell as sine_with_dwell
from evjax.maneuvers.library import split_mu_braking as split_mu_braking
from evjax.maneuvers.library import step_steer as step_steer
from evjax.maneuvers.random import RandomBatch as RandomBatch
from evjax.maneuvers.random import random_batch as random_batch
from evjax.maneuvers.random import random_maneuver as random_maneuver
from evjax.maneuvers.random import random_source as random_source
from evjax.maneuvers.registry import MANEUVERS as MANEUVERS
from evjax.maneuvers.registry import build as build
from evjax.maneuvers.registry import list_maneuvers as list_maneuvers
from evjax.maneuvers.signals import SIGNALS as SIGNALS
from evjax.maneuvers.signals import Maneuver as Maneuver
from evjax.maneuvers.signals import make_maneuver as make_maneuver
from evjax.maneuvers.signals import stack as stack
from evjax.maneuvers.signals import validate_maneuver as validate_maneuver
