"""The drives as objects: one ``init`` and one ``step`` signature, one registry.

A drive turns the driver's wheel-torque requests into the torque at the
wheels (MODEL.md section 6). Its ``step`` runs once per vehicle step, at
the step start's wheel speeds, and returns what the vehicle integrator holds
over the step; its ``torque`` gives the torque and its rate at each
integrator stage. The simulator looks a drive up by name in :data:`DRIVES`
and calls these methods, so it never tests a drive's name (after diffrax's
solvers, ``diffrax/_solver/euler.py``: ``init`` and ``step`` under one
signature).

Drives (static, hashable; no traced values):
  ``ideal``: the request clamped to the torque-speed envelope at every
    stage's wheel speeds (:func:`~evjax.powertrain.envelope.clamp_torque`).
  ``lag``: a first-order lag tau_m to the request clamped once a step and
    held; its exact response over the step is applied by the integrator
    (``relax``).
  ``dtc``: the four PMSMs under Direct Torque Control run dt / Ts samples
    (:mod:`evjax.powertrain.dtc`); their step-mean torque is held.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp

from evjax._math import materialize
from evjax.powertrain.dtc import (
    MotorSamples,
    MotorTrajectory,
    dtc_interval,
    initial_motor_state,
    num_samples,
)
from evjax.powertrain.envelope import clamp_torque, lag_torque_rate
from evjax.powertrain.pmsm import flux_reference

if TYPE_CHECKING:
    from evjax.params import Params

NO_MOTOR = "params.motor: the 'dtc' drive needs motor parameters (evjax.default_params fills them)"


class DriveStep(NamedTuple):
    """What a drive's ``step`` hands the vehicle step (fields None where a drive has none).

    Attributes:
      state: the drive's own state after the step (the motors'
        :class:`~evjax.powertrain.dtc.MotorState`), or None.
      torque: (4,) wheel torque held over the step [N m], replacing the
        vehicle state's ``torque``; None keeps the state's.
      torque_ref: (4,) clamped request held over the step [N m] (the 'lag'
        drive's reference), or None (clamped at each stage).
      motor: the step's :class:`~evjax.powertrain.dtc.MotorTrajectory` row, or None.
      samples: the step's :class:`~evjax.powertrain.dtc.MotorSamples`, or None.
    """

    state: Any = None
    torque: jax.Array | None = None
    torque_ref: jax.Array | None = None
    motor: MotorTrajectory | None = None
    samples: MotorSamples | None = None


@dataclasses.dataclass(frozen=True)
class Drive:
    """A drive: the interface the simulator calls (see the module docstring).

    Attributes:
      name: the registry key.
      motor_rate: whether the drive has motor-rate outputs (``motor_outputs``,
        :func:`evjax.simulator.motor_window`).
    """

    name: str = ""
    motor_rate: bool = False

    def check(self, params: Params, config, dt: float) -> None:
        """Raise ValueError, naming the field, where the drive cannot run ``params`` at ``dt``."""

    def init(self, params: Params, omega, state=None):
        """The drive's state at the start (``state`` if given), for wheel speeds ``omega``."""
        return state

    def step(self, params: Params, config, dt: float, state, omega, torque_request, t0, samples=False):
        """The drive over one vehicle step from t0 at the wheel speeds ``omega``: a :class:`DriveStep`."""
        return DriveStep(state=state)

    def torque(self, params: Params, torque, torque_request, torque_ref, omega):
        """(wheel torque, its rate d T / dt) at one integrator stage [N m, N m / s].

        ``torque`` is the vehicle state's, ``omega`` the stage's wheel speeds.
        """
        return torque, jnp.zeros_like(torque)

    def relax(self, params: Params, dt: float, torque_ref):
        """The exact relaxation the integrator applies over the step, or None
        (``relax`` of :func:`evjax.integrators.rk4_step`)."""
        return None


@dataclasses.dataclass(frozen=True)
class IdealDrive(Drive):
    """The request clamped to the envelope at every stage: T = clamp(T_req, omega)."""

    name: str = "ideal"

    def torque(self, params, torque, torque_request, torque_ref, omega):
        return clamp_torque(params.drive, torque_request, omega), jnp.zeros_like(torque)


@dataclasses.dataclass(frozen=True)
class LagDrive(Drive):
    """First-order lag: dT/dt = (clamp(T_req, omega_k) - T) / tau_m.

    The request is clamped at the step start's wheel speeds and held, as the
    'dtc' drive's reference is (its controller samples the wheel speed once a
    vehicle step); the torque then follows its exact first-order response to
    that held reference, T(t + dt) = T_ref + (T - T_ref) exp(-dt / tau_m)
    (RK4 on the lag diverged above dt = 2.79 tau_m).
    """

    name: str = "lag"

    def step(self, params, config, dt, state, omega, torque_request, t0, samples=False):
        # Stored: every stage's exact torque reads it.
        torque_ref = materialize(clamp_torque(params.drive, torque_request, omega))
        return DriveStep(state=state, torque_ref=torque_ref)

    def torque(self, params, torque, torque_request, torque_ref, omega):
        if torque_ref is None:
            return torque, lag_torque_rate(params.drive, torque, torque_request, omega)
        return torque, (torque_ref - torque) / params.drive.tau_m

    def relax(self, params, dt, torque_ref):
        return ("torque", torque_ref, jnp.exp(-dt / (2.0 * params.drive.tau_m)))


@dataclasses.dataclass(frozen=True)
class DtcDrive(Drive):
    """The four PMSMs under DTC over the step; their step-mean torque G Tm is held.

    The request is clamped to the same envelope as the other drives, divided
    by G, and held with the flux reference and the wheel speed of the step
    start; the motors run dt / Ts samples (a nested ``lax.scan``).
    """

    name: str = "dtc"
    motor_rate: bool = True

    def check(self, params, config, dt):
        if params.motor is None:
            raise ValueError(NO_MOTOR)
        num_samples(dt, config.dtc_ts)

    def init(self, params, omega, state=None):
        if state is not None:
            return state
        if params.motor is None:
            raise ValueError(NO_MOTOR)
        return initial_motor_state(params.motor, jnp.shape(omega))

    def step(self, params, config, dt, state, omega, torque_request, t0, samples=False):
        if params.motor is None:
            raise ValueError(NO_MOTOR)
        n = num_samples(dt, config.dtc_ts)
        motor, gear = params.motor, params.drive.gear
        torque_ref = clamp_torque(params.drive, torque_request, omega) / gear
        omega_el = motor.p * gear * omega
        psi_ref = flux_reference(motor, torque_ref, omega_el)
        state, out, rows = dtc_interval(
            motor, state, torque_ref, psi_ref, omega_el, ts=config.dtc_ts, n=n, t0=t0, samples=samples
        )
        return DriveStep(state=state, torque=gear * out.torque, motor=out, samples=rows)


#: The drives by name: the one place their names live.
DRIVES = {d.name: d for d in (IdealDrive(), LagDrive(), DtcDrive())}

#: The drive names, in :data:`DRIVES` order.
DRIVE_NAMES = tuple(DRIVES)


def get_drive(drive: str | Drive) -> Drive:
    """The drive of a name in :data:`DRIVES` (a :class:`Drive` is returned as it is)."""
    if isinstance(drive, Drive):
        return drive
    if drive not in DRIVES:
        raise ValueError(f"drive: unknown drive {drive!r}; expected one of {DRIVE_NAMES}")
    return DRIVES[drive]
