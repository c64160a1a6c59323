"""The bundled real log: a 550 s test-track run with measured sideslip.

``evjax/data/mbds_sideslip.npz`` holds every column of the log published
with Leanza, Reina, Blanco-Claraco, "A Factor-Graph-Based Approach to
Vehicle Sideslip Angle Estimation", Sensors 21(16):5409, 2021 (public
repository MBDS/sideslip-angle-vehicle-estimation, folder
datasets/20140222_01_01_03_250lm, MIT licence: ``LICENSE-mbds-sideslip``
beside the data), one float32 array per original ``.txt`` file, under the
file's name: ``t``, ``vx``, ``vy``, ``yawRate``, ``yawRateFilt``,
``yawAngAcc``, ``yawAngAccFilt``, ``axCG``, ``axCGFilt``, ``ayCG``,
``ayCGFilt``, ``delta``, ``deltaFL``, ``deltaFR``, ``beta_true``; 55001
samples at 100 Hz (t = 149.99 s to 699.99 s). Units SI, except
``yawRateFilt``, which the logger left in deg/s. Signs follow ISO 8855
(yaw rate > 0 turning left, ay > 0 to the left, beta = atan2(vy, vx)).

The log has no wheel speeds and no torques: it exercises the lateral
observer with vx taken from the INS.

:func:`read_mbds_log` reads it as a :class:`~evjax.estimation.log.Log`
(the one log type: the estimators, the fitter and the tuner take it), with
the INS velocity as ``vx``, ``vy``, the INS sideslip as the extra column
``sideslip`` and the source's other columns as extras ``mbds_<name>``;
:func:`mbds_params` gives the logged car.
"""

from __future__ import annotations

import os

import jax.numpy as jnp
import numpy as np

from evjax.estimation.log import Log, log_from_columns
from evjax.params import Params, default_params
from evjax.tire import DugoffTire

#: Path of the bundled log.
MBDS_SIDESLIP_PATH = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "mbds_sideslip.npz")

#: Columns of the bundled log, as the source's file names.
MBDS_COLUMNS = (
    "t", "vx", "vy", "yawRate", "yawRateFilt", "yawAngAcc", "yawAngAccFilt", "axCG", "axCGFilt",
    "ayCG", "ayCGFilt", "delta", "deltaFL", "deltaFR", "beta_true",
)


def load_mbds_sideslip(path: str | os.PathLike | None = None) -> dict[str, np.ndarray]:
    """Read the bundled real log (or a file of the same layout).

    Args:
      path: an ``.npz`` with the :data:`MBDS_COLUMNS`; default the bundled
        :data:`MBDS_SIDESLIP_PATH`.

    Returns:
      ``{column: (N,) float32 array}``.

    Raises:
      ValueError: naming the file and the problem: not an ``.npz``
        archive, a missing column, a column of another shape, a NaN or inf
        (with its row), or a time column ``t`` that does not increase.
    """
    path = os.fspath(path or MBDS_SIDESLIP_PATH)
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 - whatever np.load rejects, say which file
        raise ValueError(f"{path}: not a readable .npz archive ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: a single .npy array, expected an .npz archive of the columns "
                         f"{', '.join(MBDS_COLUMNS)}")
    with data:
        missing = [c for c in MBDS_COLUMNS if c not in data.files]
        if missing:
            raise ValueError(f"{path}: missing column(s) {missing} (expected {', '.join(MBDS_COLUMNS)})")
        out = {c: data[c] for c in MBDS_COLUMNS}
    n = out["t"].shape
    if len(n) != 1 or n[0] < 2:
        raise ValueError(f"{path}: column 't' has shape {n}, expected (N,) with N >= 2")
    for c, a in out.items():
        if a.shape != n:
            raise ValueError(f"{path}: column {c!r} has shape {a.shape}, expected {n}")
        if not np.issubdtype(a.dtype, np.number):
            raise ValueError(f"{path}: column {c!r} has dtype {a.dtype}, expected numbers")
        bad = ~np.isfinite(a)
        if bad.any():
            raise ValueError(f"{path}: column {c!r} has NaN or inf at row {int(np.argmax(bad))}")
    steps = np.diff(np.asarray(out["t"], np.float64))
    if np.any(steps <= 0):
        raise ValueError(f"{path}: column 't' does not increase at row {int(np.argmax(steps <= 0)) + 1}")
    return out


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
    """The bundled real log (or a file of its layout) as a :class:`~evjax.estimation.log.Log`.

    Columns: ``t`` -> time, ``delta`` -> steer, ``yawRate`` -> yaw_rate,
    ``axCG`` / ``ayCG`` -> ax / ay (``filtered``: the logger's
    ``yawRateFilt``, converted from deg/s, ``axCGFilt``, ``ayCGFilt``), the
    INS ``vx``, ``vy``, and ``beta_true`` -> the extra ``sideslip``; the
    source's other columns are extras ``mbds_<name>``. No wheel speeds or
    torques: the lateral observer runs at the INS vx.

    Args:
      path: an ``.npz`` with the :data:`MBDS_COLUMNS`; default the bundled one.
      start: skip this much of the log [s] (from its first sample).
      duration: keep this much from ``start`` [s]; default to the end.
      filtered: the logger's filtered ax, ay and yaw rate instead of the raw ones.
      check_units: as in :func:`~evjax.estimation.log.log_from_columns`.

    Returns:
      The :class:`~evjax.estimation.log.Log`, float64, with notes on the
      logged car (:func:`mbds_params`, :data:`MBDS_ASSUMED_MU`).

    Raises:
      ValueError: from :func:`load_mbds_sideslip` (naming the file and the
        column), or a range outside the log or shorter than two samples.
    """
    raw = load_mbds_sideslip(path)
    t = np.asarray(raw["t"], np.float64)
    rel = t - t[0]
    half = 0.5 * rel[-1] / (len(t) - 1)  # half the mean step: the float32 time's rounding is far smaller
    if not (np.isfinite(start) and 0.0 <= start < rel[-1]):
        raise ValueError(f"start: {start:g} s is outside the log's {rel[-1]:g} s")
    i0 = int(np.searchsorted(rel, start - half))
    if duration is None:
        i1 = len(t)
    else:
        if not (np.isfinite(duration) and duration > 0):
            raise ValueError(f"duration: must be a positive number of seconds, got {duration!r}")
        if start + duration > rel[-1] + 2.0 * half:
            raise ValueError(
                f"duration: {start:g} s + {duration:g} s runs past the log's end at {rel[-1]:g} s"
            )
        i1 = int(np.searchsorted(rel, start + duration - half))
    if i1 - i0 < 2:
        raise ValueError(f"duration: {duration!r} s keeps fewer than two samples")
    f = lambda k: np.asarray(raw[k][i0:i1], np.float64)  # noqa: E731
    cols = dict(time=f("t"), steer=f("delta"), vx=f("vx"), vy=f("vy"), sideslip=f("beta_true"))
    if filtered:
        cols.update(yaw_rate=np.deg2rad(f("yawRateFilt")), ax=f("axCGFilt"), ay=f("ayCGFilt"))
        used = {"t", "delta", "vx", "vy", "beta_true", "yawRateFilt", "axCGFilt", "ayCGFilt"}
    else:
        cols.update(yaw_rate=f("yawRate"), ax=f("axCG"), ay=f("ayCG"))
        used = {"t", "delta", "vx", "vy", "beta_true", "yawRate", "axCG", "ayCG"}
    cols.update({f"mbds_{k}": f(k) for k in raw if k not in used})
    source = os.fspath(path) if path else "mbds-sideslip (bundled)"
    log = log_from_columns(cols, source=source, require_wheels=False, check_units=check_units)
    notes = (
        f"car: m = {MBDS_CAR['m']:g} kg, Jz = {MBDS_CAR['jz']:.0f} kg m^2, lF = {MBDS_CAR['lf']:g} m, "
        f"lR = {MBDS_CAR['lr']:g} m (source); CG height {MBDS_CAR['h']:g} m (assumed)",
        f"tire: Dugoff, Cy = {2 * MBDS_CAR['cy_front']:.3g} / {2 * MBDS_CAR['cy_rear']:.3g} N/rad per axle "
        f"(the source's linear values), mu = {MBDS_ASSUMED_MU:g} (assumed, not fitted)",
        f"inputs: {'filtered' if filtered else 'raw'} ay, ax, yaw rate; vx from the INS; no wheel speeds",
    )
    return log.replace(notes=log.notes + notes)
