"""Observer gains fitted to a log's own reference (``evjax tune --log``).

:func:`identification.tuning.tune` tunes the gains on simulated
manoeuvres, whose truth is known everywhere. A test-drive log with a
reference (an INS's sideslip, or a measured vy) allows the same on the
real car: the gains minimise the observer's error against that reference,

    J(g) = mean_k w_k ((y_hat_k(g) - y_k) / s)^2,

with y the log's sideslip reference where it has one (else its vy), s its
scale (1 deg, or 0.1 m/s), and w_k = 1 on the samples after the warm-up
``start`` where the reference is finite and the car moves faster than
``min_speed`` (sideslip is undefined at standstill), else 0. The gains
are optimised in the unconstrained coordinates of
:data:`identification.tuning.GAIN_RANGES` with L-BFGS (optax.lbfgs, zoom
line search: a handful of gains, a smooth loss), the gradient through the
observer's whole scan by reverse mode.

Fit on one part of a log and judge on another: the gains fitted to a
window, like any parameter fitted to it, describe that window best.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np
import optax

from evjax import jit
from evjax.estimation.log import Log, validate_log
from evjax.estimation.observer import ObserverGains, default_gains, estimate
from evjax.estimation.pipeline import known_speed, log_references
from evjax.params import Params
from identification.parameters import from_unconstrained, to_unconstrained
from identification.tuning import check_gains, gain_properties

#: Scale of each reference signal in the loss (its units per unit of loss).
SCALES = {"sideslip": float(np.deg2rad(1.0)), "vy": 0.1}

#: The gains tuned by default on a log without wheel speeds: only the
#: lateral observer runs there (at the log's vx).
LATERAL_FREE = ("k_vy",)


@dataclasses.dataclass
class LogTuneResult:
    """What :func:`tune_on_log` found.

    Attributes:
      gains: the tuned gains; start_gains: the gains it started from.
      free: the tuned gains' names.
      signal: the reference the loss compares (``"sideslip"`` or ``"vy"``).
      rmse_before, rmse_after: the observer's RMSE of ``signal`` on the
        loss's samples, with the start and the tuned gains [rad or m/s].
      history: the loss at each iterate (first: the start).
      iterations: iterations run; reason: why it stopped.
      samples: samples in the loss; wall_s: seconds (including compilation).
    """

    gains: ObserverGains
    start_gains: ObserverGains
    free: tuple[str, ...]
    signal: str
    rmse_before: float
    rmse_after: float
    history: list[float]
    iterations: int
    reason: str
    samples: int
    wall_s: float

    def to_json(self) -> dict:
        """A JSON-serialisable summary."""
        as_dict = lambda g: {k: float(np.asarray(v)) for k, v in g._asdict().items()}  # noqa: E731
        return dict(gains=as_dict(self.gains), start_gains=as_dict(self.start_gains), free=list(self.free),
                    signal=self.signal, rmse_before=self.rmse_before, rmse_after=self.rmse_after,
                    history=self.history, iterations=self.iterations, reason=self.reason,
                    samples=self.samples, wall_s=self.wall_s)


def _weights(log: Log, reference: np.ndarray, start: float, min_speed: float) -> np.ndarray:
    t = np.asarray(log.time, np.float64)
    w = (t - t[0] >= start) & np.isfinite(reference)
    if log.vx is not None:
        w &= np.abs(np.asarray(log.vx)) > min_speed
    return w


def _loss(z, data, *, props, fixed, params: Params, signal: str):
    """J(g) of the module docstring at the unconstrained free gains ``z``;
    ``data = (meas, vx, reference, weight)``."""
    meas, vx, reference, weight = data
    gains = ObserverGains(**from_unconstrained(z | fixed, props))
    est = estimate(params, gains, meas, vx=vx)
    err = jnp.where(weight, (getattr(est, signal) - reference) / SCALES[signal], 0.0)
    return jnp.sum(err**2) / jnp.sum(weight)


def tune_on_log(log: Log, params: Params, *, gains: ObserverGains | None = None, free=None,
                steps: int = 50, start: float = 1.0, min_speed: float = 1.0, gtol: float = 1e-6,
                ftol: float = 1e-7, progress: Callable[[str], None] | None = None) -> LogTuneResult:
    """Tune observer gains to a log's reference (see the module docstring).

    Args:
      log: a :class:`~evjax.estimation.log.Log` with a ``sideslip`` extra or
        a ``vy`` column (the reference), cast to the dtype of ``params``.
      params: the estimators' model of the logged car (e.g. a fitted one).
      gains: the start (default :func:`~evjax.estimation.observer.default_gains`).
      free: the gains to tune (names or ``"a,b"``); default :data:`LATERAL_FREE`
        on a log without wheel speeds, else
        :data:`identification.tuning.DEFAULT_FREE`.
      steps: most L-BFGS iterations.
      start: warm-up left out of the loss [s].
      min_speed: samples at or below this speed are left out [m/s].
      gtol, ftol: stop at a gradient norm (unconstrained coordinates) at or
        below ``gtol``, or a relative loss change at or below ``ftol``.
      progress: called with a line every tenth iteration.

    Raises:
      ValueError: no reference, no sample left, or gains that cannot be tuned.
    """
    from identification.tuning import DEFAULT_FREE

    t0 = time.perf_counter()
    validate_log(log, name="log")
    refs = log_references(log)
    signal = "sideslip" if "sideslip" in refs else "vy" if "vy" in refs else None
    if signal is None:
        raise ValueError(f"{log.source or 'log'}: no reference to tune against (a 'sideslip' extra column or "
                         "a 'vy' column)")
    if steps < 1:
        raise ValueError(f"steps: must be >= 1, got {steps}")
    free = (LATERAL_FREE if log.wheel_speed is None else DEFAULT_FREE) if free is None else free
    gains = default_gains(dtype=params.vehicle.m.dtype) if gains is None else gains
    props = gain_properties(free)
    free = tuple(n for n, p in props.items() if p.free)
    check_gains(gains, free)
    weight = _weights(log, refs[signal], start, min_speed)
    if not weight.any():
        raise ValueError(f"{log.source or 'log'}: no sample after the {start:g} s warm-up with a finite "
                         f"{signal} reference above {min_speed:g} m/s")

    dtype = params.vehicle.m.dtype
    meas = log.arrays(dtype)
    vx = known_speed(meas)
    reference = jnp.asarray(np.where(weight, refs[signal], 0.0), dtype)
    weight_j = jnp.asarray(weight)
    z_all = to_unconstrained(gains._asdict(), props)
    z = {n: z_all[n] for n in free}
    fixed = {n: v for n, v in z_all.items() if n not in free}
    scale = SCALES[signal]
    data = (meas, vx, reference, weight_j)
    loss = functools.partial(_loss, props=props, fixed=fixed, params=params, signal=signal)
    opt = optax.lbfgs()

    @jit
    def update(z_, state, data_):
        f = functools.partial(loss, data=data_)
        value, grad = optax.value_and_grad_from_state(f)(z_, state=state)
        updates, state = opt.update(grad, state, z_, value=value, grad=grad, value_fn=f)
        return optax.apply_updates(z_, updates), state, value, optax.tree.norm(grad)

    state = opt.init(z)
    history, reason, it = [], "step limit reached", 0
    best_z, best = z, np.inf
    for it in range(1, steps + 1):
        z_new, state, value, gnorm = update(z, state, data)
        value, gnorm = float(value), float(gnorm)  # the loss and gradient at z
        if not (np.isfinite(value) and np.isfinite(gnorm)):
            reason = "non-finite loss or gradient (stopped; best iterate kept)"
            break
        if value < best:
            best_z, best = z, value
        history.append(value)
        if progress is not None and it % 10 == 0:
            progress(f"tune: iteration {it}/{steps}, loss {value:.6g}, |grad| {gnorm:.3g}, "
                     f"{time.perf_counter() - t0:.1f} s")
        if gnorm <= gtol:
            reason = "gradient norm below gtol"
            break
        if len(history) > 1 and history[-2] - value <= ftol * abs(value):
            reason = "loss change below ftol"
            break
        z = z_new
    else:
        value = float(jit(loss)(z, data))
        history.append(value)
        if value < best:
            best_z, best = z, value
    tuned = ObserverGains(**from_unconstrained(best_z | fixed, props))
    rmse = lambda loss: float(np.sqrt(loss) * scale)  # noqa: E731
    return LogTuneResult(gains=tuned, start_gains=gains, free=free, signal=signal,
                         rmse_before=rmse(history[0]), rmse_after=rmse(best), history=history,
                         iterations=it, reason=reason,
                         samples=int(weight.sum()), wall_s=time.perf_counter() - t0)
