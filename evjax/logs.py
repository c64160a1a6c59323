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
"""

from __future__ import annotations

import os

import jax.numpy as jnp
import numpy as np

from evjax.params import Params, default_params
from evjax.sensors import Measurements
from evjax.tire import DugoffTire

#: Path of the bundled log.
MBDS_SIDESLIP_PATH = os.path.join(os.path.dirname(__file__), "data", "mbds_sideslip.npz")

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
      ValueError: naming a missing column or one of another length.
    """
    path = os.fspath(path or MBDS_SIDESLIP_PATH)
    with np.load(path, allow_pickle=False) as data:
        missing = [c for c in MBDS_COLUMNS if c not in data.files]
        if missing:
            raise ValueError(f"{path}: missing column(s) {missing}")
        out = {c: data[c] for c in MBDS_COLUMNS}
    n = out["t"].shape
    for c, a in out.items():
        if a.shape != n:
            raise ValueError(f"{path}: column {c!r} has shape {a.shape}, expected {n}")
    return out


def mbds_measurements(log: dict, *, filtered: bool = False, start: int = 0, stop: int | None = None,
                      dtype=None) -> tuple[Measurements, jnp.ndarray, jnp.ndarray]:
    """The log as observer inputs, with its known speed and measured sideslip.

    Args:
      log: from :func:`load_mbds_sideslip`.
      filtered: use the logger's filtered accelerations and yaw rate
        (``axCGFilt``, ``ayCGFilt``, ``yawRateFilt`` converted from deg/s)
        instead of the raw ones.
      start, stop: sample range.
      dtype: floating dtype; default JAX's default float.

    Returns:
      ``(meas, vx, beta_true)``: :class:`~evjax.sensors.Measurements`
      without wheel speeds, torques or GNSS; the INS vx (T,) [m/s]; the INS
      sideslip (T,) [rad].
    """
    sl = slice(start, stop)
    a = lambda name: jnp.asarray(np.asarray(log[name][sl], np.float64), dtype)  # noqa: E731
    if filtered:
        yaw = jnp.asarray(np.deg2rad(np.asarray(log["yawRateFilt"][sl], np.float64)), dtype)
        ax, ay = a("axCGFilt"), a("ayCGFilt")
    else:
        yaw, ax, ay = a("yawRate"), a("axCG"), a("ayCG")
    meas = Measurements(time=a("t"), steer=a("delta"), yaw_rate=yaw, ax=ax, ay=ay)
    return meas, a("vx"), a("beta_true")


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
