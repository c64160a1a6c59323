"""The bundled real log: a 550 s test-track run with measured sideslip.

``evjax/data/mbds_sideslip.npz`` is the log published with Leanza, Reina,
Blanco-Claraco, "A Factor-Graph-Based Approach to Vehicle Sideslip Angle
Estimation", Sensors 21(16):5409, 2021 (public repository
MBDS/sideslip-angle-vehicle-estimation, folder
datasets/20140222_01_01_03_250lm, MIT licence: ``LICENSE-mbds-sideslip``
beside the data), in evjax's log format (:mod:`evjax.estimation.log`,
written by ``experiments/make_real_log.py``): 55001 samples at 100 Hz
(t = 149.99 s to 699.99 s) of ``time``, ``steer``, ``yaw_rate``, ``ax``,
``ay`` and the INS ``vx``, ``vy``, and as extras the INS ``sideslip``
(the estimators' reference), the logger's filtered ``yaw_rate_filtered``,
``ax_filtered``, ``ay_filtered``, the yaw accelerations
``yaw_acceleration``, ``yaw_acceleration_filtered`` and the two
road-wheel angles ``steer_FL``, ``steer_FR``; SI units, ISO 8855 signs
(yaw rate > 0 turning left, ay > 0 to the left, beta = atan2(vy, vx)).

The log has no wheel speeds and no torques: it exercises the lateral
observer with vx taken from the INS. Any reader of the format reads it
(:func:`evjax.estimation.log.read_log`, ``evjax estimate --log``, ``evjax
fit``); :func:`read_mbds_log` adds the time window, the filtered signals
and the notes on the logged car, :func:`mbds_params` gives that car.
"""

from __future__ import annotations

import os

import jax.numpy as jnp
import numpy as np

from evjax.estimation.log import Log, read_log
from evjax.params import Params, default_params
from evjax.tire import DugoffTire

#: Path of the bundled log.
MBDS_SIDESLIP_PATH = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "mbds_sideslip.npz")

#: The extra columns of the bundled log that hold the logger's filtered
#: signals, by the signal they replace with ``filtered=True``.
FILTERED = {"yaw_rate": "yaw_rate_filtered", "ax": "ax_filtered", "ay": "ay_filtered"}


#: The logged car as the source's estimator code gives it (their
#: main.cpp and BetaStanfordLinear.m), and what we assume for the rest.
MBDS_CAR = dict(
    m=982.0,  # [kg], source
    jz=982.0 / 12.0 * (1.7**2 + 4.09**2),  # [kg m^2] = 1605, source's estimate m (w^2 + l^2) / 12
    lf=1.33,  # [m], source
    lr=1.07,  # [m], source
    bf=1.35,  # [m], source (track, front and rear)
    br=1.35,
    # Assumed: the source gives no CG height (its h = 1.115 m is not one);
    # 0.45 m is a typical sports car's. It sets the lateral load transfer.
    h=0.45,
    # Assumed: the source's (commented) rolling radii are 0.298 / 0.320 m.
    radius=0.31,
    # Linear axle cornering stiffnesses of the source's Kalman filter,
    # Cf = 7.0e4 N/rad, Cr = 1.2e5 N/rad, split over two tires each.
    cy_front=7.0e4 / 2.0,
    cy_rear=1.2e5 / 2.0,
)


def mbds_params(*, dtype=None, **overrides) -> Params:
    """Parameters of the logged car (:data:`MBDS_CAR`) on the default template.

    The tire is Dugoff with the source's cornering stiffnesses; cx stays
    the default (unused: the log has no wheel speeds, so the observer
    takes lambda = 0). Resistance and the other vehicle values are the
    default preset's (unused by the lateral observer). Keyword overrides
    replace entries of :data:`MBDS_CAR`.
    """
    car = dict(MBDS_CAR, **overrides)
    p = default_params("dugoff", dtype=dtype)
    dt = p.vehicle.m.dtype
    vehicle = p.vehicle._replace(**{k: jnp.asarray(car[k], dt) for k in
                                    ("m", "jz", "lf", "lr", "bf", "br", "h", "radius")})
    tire = DugoffTire(cx=p.tire.cx, cy=jnp.asarray([car["cy_front"], car["cy_rear"]], dt), eps_r=p.tire.eps_r)
    return p._replace(vehicle=vehicle, tire=tire)


#: Friction the estimators assume on the bundled log (Dugoff's mu). The
#: source gives none. The car reaches |ay| = 12 m/s^2 in the logger's
#: filtered signal (1.2 g) on a dry track, so the tire-road friction is at
#: least that; 1.2 is that floor, i.e. the assumption that the driver used
#: the grip there was. Not fitted (a fit of Cy and mu to this log is
#: experiments/fit_real_log.py's job).
MBDS_ASSUMED_MU = 1.2


def read_mbds_log(path: str | os.PathLike | None = None, *, start: float = 0.0, duration: float | None = None,
                  filtered: bool = False, check_units: bool = True) -> Log:
    """The bundled real log (or a log of the same columns), a time window of it, with notes on its car.

    Args:
      path: a log file (:func:`evjax.estimation.log.read_log`); default the bundled one.
      start: skip this much of the log [s] (from its first sample).
      duration: keep this much from ``start`` [s]; default to the end.
      filtered: the logger's filtered ax, ay and yaw rate (:data:`FILTERED`)
        in place of the raw ones (the raw ones then go to the extras as
        ``<signal>_raw``).
      check_units: as in :func:`~evjax.estimation.log.log_from_columns`.

    Returns:
      The :class:`~evjax.estimation.log.Log`, float64, with notes on the
      logged car (:func:`mbds_params`, :data:`MBDS_ASSUMED_MU`).

    Raises:
      LogError: from the reader (naming the file, the column and the row).
      ValueError: a window outside the log or shorter than two samples, or
        ``filtered`` on a log without the filtered columns.
    """
    path = os.fspath(path or MBDS_SIDESLIP_PATH)
    log = read_log(path, require_wheels=False, check_units=check_units)
    if path == MBDS_SIDESLIP_PATH:
        log = log.replace(source="mbds-sideslip (bundled)")
    notes = log.notes
    log = log.window(start, duration).replace(notes=notes)
    if filtered:
        missing = [c for c in FILTERED.values() if c not in log.extra]
        if missing:
            raise ValueError(f"filtered: {log.source} has no column(s) {', '.join(missing)}")
        extra = dict(log.extra)
        changes = {}
        for signal, column in FILTERED.items():
            extra[f"{signal}_raw"] = getattr(log, signal)
            changes[signal] = np.asarray(extra.pop(column), np.float64)
        log = log.replace(extra=extra, **changes)
    notes = notes + (
        f"car: m = {MBDS_CAR['m']:g} kg, Jz = {MBDS_CAR['jz']:.0f} kg m^2, lF = {MBDS_CAR['lf']:g} m, "
        f"lR = {MBDS_CAR['lr']:g} m (source); CG height {MBDS_CAR['h']:g} m (assumed)",
        f"tire: Dugoff, Cy = {2 * MBDS_CAR['cy_front']:.3g} / {2 * MBDS_CAR['cy_rear']:.3g} N/rad per axle "
        f"(the source's linear values), mu = {MBDS_ASSUMED_MU:g} (assumed, not fitted)",
        f"inputs: {'filtered' if filtered else 'raw'} ay, ax, yaw rate; vx from the INS; no wheel speeds",
    )
    return log.replace(notes=notes)
