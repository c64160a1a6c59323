"""Parameters of the vehicle, its drives and its driver, as pytrees.

Every leaf is an array, so that changing a value never retraces a jitted
function and every value can be differentiated. The default preset is the
vehicle of MODEL.md section 2 (Table 1 of the source paper, plus the values
MODEL.md marks *assumed*).

Conventions (MODEL.md section 1): SI units, ISO 8855 body frame at the CG
(x forward, y left, z up). Per-axle quantities are ordered (front, rear);
per-wheel quantities (FL, FR, RL, RR).

The tire parameters live in :mod:`evjax.tire` (``DugoffTire``,
``MagicFormulaTire``); the tire's *type* selects the model.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evjax.powertrain.pmsm import MOTOR_RULES, MotorParams, check_motor_relations, default_motor_params
from evjax.tire import DugoffTire, MagicFormulaTire, default_dugoff, default_magic_formula


class VehicleParams(NamedTuple):
    """Body, wheel and resistance parameters (MODEL.md section 2).

    Attributes (all scalars):
      m: vehicle mass [kg] (paper Table 1: 1562).
      jz: yaw inertia [kg m^2] (Table 1: 2630).
      jw: inertia of one wheel with its motor rotor, at the wheel [kg m^2]
        (Table 1: 1.284).
      lf: CG to front axle [m] (Table 1: 1.104).
      lr: CG to rear axle [m] (Table 1: 1.421).
      h: CG height [m] (Table 1: 0.5).
      area: frontal area S [m^2] (Table 1: 2.04).
      rho: air density [kg/m^3] (Table 1: 1.2).
      cd: drag coefficient [-] (Table 1: 0.25).
      crr: rolling resistance coefficient [-] (Table 1: 0.01).
      radius: wheel radius R [m] (Table 1: 0.294).
      bf: front track width [m] (MODEL.md: 1.5, assumed).
      br: rear track width [m] (MODEL.md: 1.5, assumed).
      g: gravity [m/s^2] (9.81).
      eps_v: speed floor in the slip denominators [m/s] (MODEL.md: 0.5,
        assumed, numerical).
      tau_lt: time constant of the load-transfer lag [s] (MODEL.md section 4:
        0.02, assumed; stands for the suspension).
    """

    m: jax.Array
    jz: jax.Array
    jw: jax.Array
    lf: jax.Array
    lr: jax.Array
    h: jax.Array
    area: jax.Array
    rho: jax.Array
    cd: jax.Array
    crr: jax.Array
    radius: jax.Array
    bf: jax.Array
    br: jax.Array
    g: jax.Array
    eps_v: jax.Array
    tau_lt: jax.Array


class DriveParams(NamedTuple):
    """Torque-level drive parameters (MODEL.md section 6).

    Attributes (all scalars):
      gear: reduction ratio G, motor speed / wheel speed [-] (3, assumed).
      tm_max: peak motor torque [N m] (385: the motor table's PMSM at its
        400 A peak current on the MTPA curve).
      p_max: power limit per wheel [W] (80e3, assumed: inverter and battery).
      tau_m: closed-loop torque time constant of the 'lag' drive [s] (2e-3).
      n_max: top motor speed [rad/s] (4000 rpm = 418.9 rad/s, the motor
        table's n_max). The drive's speed limiter fades the driving torque
        linearly to zero between n_max and 1.1 n_max (wheel speeds n_max / G
        to 1.1 n_max / G); braking torque is not faded. Without it the
        torque-level drives would keep accelerating past the speed at which
        the inverter's voltage can no longer hold the flux the torque needs
        (about 5000 rpm with the 400 V bus), where the 'dtc' drive loses
        its torque: the envelope must be one the full drive can deliver.
    """

    gear: jax.Array
    tm_max: jax.Array
    p_max: jax.Array
    tau_m: jax.Array
    n_max: jax.Array


class DriverParams(NamedTuple):
    """The driver model of MODEL.md section 7.

    Attributes (all scalars):
      lookahead: pure-pursuit look-ahead distance b [m] (Table 1: 5).
      max_steer: steering limit of the path follower, road-wheel angle [rad]
        (0.6, a typical passenger-car lock angle).
      kp: proportional gain of the PI speed controller, acceleration per
        speed error [1/s] (2.0: a 0.5 s speed time constant).
      ki: integral gain [1/s^2] (0.5).
      a_max: largest acceleration the speed controller asks for [m/s^2] (6).
      a_min: most negative acceleration it asks for [m/s^2] (-9).
    """

    lookahead: jax.Array
    max_steer: jax.Array
    kp: jax.Array
    ki: jax.Array
    a_max: jax.Array
    a_min: jax.Array


class Params(NamedTuple):
    """All model parameters: a pytree of arrays.

    Attributes:
      vehicle: :class:`VehicleParams`.
      tire: :class:`~evjax.tire.DugoffTire` or
        :class:`~evjax.tire.MagicFormulaTire`; the type selects the model.
      drive: :class:`DriveParams`.
      driver: :class:`DriverParams`.
      motor: :class:`~evjax.powertrain.pmsm.MotorParams` of the in-wheel PMSMs and
        their inverters, used by the 'dtc' drive only; None (no leaves) is
        allowed for the other drives. :func:`default_params` fills it.
    """

    vehicle: VehicleParams
    tire: DugoffTire | MagicFormulaTire
    drive: DriveParams
    driver: DriverParams
    motor: MotorParams | None = None


def _arrays(cls, dtype, **values):
    return cls(**{k: jnp.asarray(v, dtype=dtype) for k, v in values.items()})


#: The default vehicle, drive and driver (MODEL.md section 2, the paper's
#: Table 1 where it gives a value), in SI units: the one place they are
#: written. :func:`default_params` makes them arrays; the open-loop
#: manoeuvre builders (:mod:`evjax.maneuvers`) and the reference logs
#: (:mod:`identification.reference`) size their inputs from them.
DEFAULT_VEHICLE = dict(
    m=1562.0, jz=2630.0, jw=1.284, lf=1.104, lr=1.421, h=0.5, area=2.04,
    rho=1.2, cd=0.25, crr=0.01, radius=0.294, bf=1.5, br=1.5, g=9.81,
    eps_v=0.5, tau_lt=0.02,
)
DEFAULT_DRIVE = dict(gear=3.0, tm_max=385.0, p_max=80e3, tau_m=2e-3, n_max=4000.0 * 2.0 * np.pi / 60.0)
DEFAULT_DRIVER = dict(lookahead=5.0, max_steer=0.6, kp=2.0, ki=0.5, a_max=6.0, a_min=-9.0)


def default_params(tire: str = "dugoff", *, dtype=None) -> Params:
    """The default preset: the vehicle of MODEL.md section 2.

    Args:
      tire: ``"dugoff"`` (MODEL.md section 5) or ``"magic"`` (the Magic
        Formula tire with the same stiffnesses and friction).
      dtype: floating dtype of the leaves; default: JAX's default float
        (float32, or float64 when x64 is enabled).

    Returns:
      A :class:`Params` pytree.
    """
    if dtype is None:
        dtype = jnp.asarray(0.0).dtype
    vehicle = _arrays(VehicleParams, dtype, **DEFAULT_VEHICLE)
    if tire == "dugoff":
        tire_params = default_dugoff(dtype=dtype)
    elif tire in ("magic", "magic_formula"):
        tire_params = default_magic_formula(dtype=dtype)
    else:
        raise ValueError(f"tire: unknown tire model {tire!r}; expected 'dugoff' or 'magic'")
    drive = _arrays(DriveParams, dtype, **DEFAULT_DRIVE)
    driver = _arrays(DriverParams, dtype, **DEFAULT_DRIVER)
    return Params(
        vehicle=vehicle, tire=tire_params, drive=drive, driver=driver, motor=default_motor_params(dtype=dtype)
    )


# Field -> (lower bound, strict?) for the value checks. ``None``: any finite.
_POSITIVE = (0.0, True)
_NONNEG = (0.0, False)
_RULES: dict[str, dict[str, tuple[float, bool] | None]] = {
    "vehicle": dict(
        m=_POSITIVE, jz=_POSITIVE, jw=_POSITIVE, lf=_POSITIVE, lr=_POSITIVE, h=_NONNEG,
        area=_NONNEG, rho=_NONNEG, cd=_NONNEG, crr=_NONNEG, radius=_POSITIVE, bf=_POSITIVE,
        br=_POSITIVE, g=_NONNEG, eps_v=_POSITIVE, tau_lt=_POSITIVE,
    ),
    "drive": dict(gear=_POSITIVE, tm_max=_NONNEG, p_max=_NONNEG, tau_m=_POSITIVE, n_max=_POSITIVE),
    "driver": dict(
        lookahead=_POSITIVE, max_steer=_POSITIVE, kp=_NONNEG, ki=_NONNEG, a_max=_NONNEG, a_min=None
    ),
}


def _is_concrete(tree) -> bool:
    return all(not isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def validate_params(params: Params) -> None:
    """Raise ``ValueError`` naming the field if a parameter is unphysical.

    Checks every leaf for NaN/inf and for its physical range (masses,
    inertias, lengths, radius, stiffnesses and time constants > 0; friction,
    drag and resistance coefficients >= 0; Magic Formula shape factors in
    their admissible ranges). Traced values (inside a user's ``jit`` or
    ``grad``) cannot be inspected and are skipped: call this once on concrete
    parameters at the API boundary.

    Raises:
      TypeError: if ``params`` is not a :class:`Params` or the tire is not a
        known tire type.
      ValueError: naming the field, e.g. ``"vehicle.m: must be > 0, got -1.0"``.
    """
    if not isinstance(params, Params):
        raise TypeError(f"params: expected evjax.Params, got {type(params).__name__}")
    if not isinstance(params.tire, (DugoffTire, MagicFormulaTire)):
        raise TypeError(
            f"params.tire: expected DugoffTire or MagicFormulaTire, got {type(params.tire).__name__}"
        )
    if not _is_concrete(params):
        return
    groups = {
        "vehicle": params.vehicle,
        "drive": params.drive,
        "driver": params.driver,
        "tire": params.tire,
    }
    rules = dict(_RULES)
    rules["tire"] = params.tire.rules()
    if params.motor is not None:
        if not isinstance(params.motor, MotorParams):
            name = type(params.motor).__name__
            raise TypeError(f"params.motor: expected evjax.powertrain.pmsm.MotorParams or None, got {name}")
        groups["motor"] = params.motor
        rules["motor"] = MOTOR_RULES
    for group, obj in groups.items():
        for field, rule in rules[group].items():
            value = np.asarray(getattr(obj, field))
            name = f"{group}.{field}"
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{name}: must be finite, got {value.tolist()}")
            if rule is None:
                continue
            lo, strict = rule
            bad = value <= lo if strict else value < lo
            if np.any(bad):
                op = ">" if strict else ">="
                raise ValueError(f"{name}: must be {op} {lo:g}, got {value.tolist()}")
    if isinstance(params.tire, MagicFormulaTire):
        # Upper bounds of the Magic Formula shape factors: C < 2 keeps
        # C atan(.) below pi (a force that keeps the sign of the slip), and
        # E <= 1 keeps the curve's argument monotonic in the slip.
        upper = (("c_x", 2.0, True), ("c_y", 2.0, True), ("e_x", 1.0, False), ("e_y", 1.0, False))
        for field, hi, strict in upper:
            value = np.asarray(getattr(params.tire, field))
            bad = value >= hi if strict else value > hi
            if np.any(bad):
                op = "<" if strict else "<="
                raise ValueError(f"tire.{field}: must be {op} {hi:g}, got {value.tolist()}")
    if params.motor is not None:
        check_motor_relations(params.motor)
    dr = params.driver
    if float(dr.a_min) > 0:
        raise ValueError(f"driver.a_min: must be <= 0, got {float(dr.a_min)}")
