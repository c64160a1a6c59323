"""Fitting tire and vehicle parameters to logs by gradient descent.

The user picks the free parameters (:data:`PARAMETERS`: the slip and
cornering stiffnesses per axle, the road friction mu, optionally the yaw
inertia Jz, the CG height h, the speed dependence eps_r of friction and,
for a Magic Formula tire, its shape and curvature factors);
everything else stays at the value of the base parameters, bit for bit.
The tire model is the one of the base parameters (its type: Dugoff or
Magic Formula); a free name the model lacks is refused before anything
compiles (:func:`check_free_for_tire`).
Each free parameter p is bounded by a transform of an unconstrained z
(:func:`identification.parameters.bounded`),

    p = exp(log lo + (log hi - log lo) sigmoid(z))   (lo > 0: positive, log-scaled)
    p = lo + (hi - lo) sigmoid(z)                    (lo = 0),

so the optimiser (Levenberg-Marquardt, :mod:`identification.least_squares`,
or optax L-BFGS or Adam, :class:`FitConfig`) works on z.

Model and multiple shooting. The log is cut into segments of
``FitConfig.segment`` seconds; each segment is simulated from the logged
state at its first sample and driven by the logged inputs, and all
segments of all logs run in one ``vmap``. Short segments keep the
gradients of long logs from exploding (a trajectory error cannot grow for
longer than one segment) and let several logs be fitted jointly.

* Full mode (logs with wheel speeds and torques): :func:`evjax.rollout`
  with drive 'ideal' fed the logged wheel torques (they are the torques
  the drive delivered) and the logged steer, at ``substeps`` simulation
  steps per log sample (dt = dt_log / substeps). Each step holds the
  inputs at the middle of the step, linearly interpolated between log
  samples (second-order accurate for smooth inputs; holding the sample
  value would delay the inputs by half a sample). A segment starts from
  the logged yaw rate, wheel speeds, torques and accelerations (as the
  load-transfer lag state); its starting vx and vy are unknowns of the
  fit, one pair per segment (the usual treatment of the slow states in
  multiple shooting: ``FitConfig.fit_initial``), started from the logged
  values, or where the log has none from the mean of R omega_i (vx) and
  0 (vy). (The fast states, yaw rate, wheel speeds and load lag, forget
  their logged noise within 0.1 s.)
* Lateral-only mode (logs without wheel speeds or torques, e.g. the
  bundled real log): vx follows the log. The lateral and yaw dynamics of
  MODEL.md section 3 with free-rolling tires (slip ratio 0: the
  longitudinal forces are not modelled), loads from the logged ax and the
  model's own ay behind the load-transfer lag tau_lt:

      dvy/dt = ay - r vx,  Jz dr/dt = sum_i (x_i Fyb_i - y_i Fxb_i),
      ay = sum_i Fyb_i / m,  d ay_lt/dt = (ay - ay_lt) / tau_lt,

  integrated by classical RK4 (:func:`evjax.integrators.rk4_step`) with
  ``substeps`` steps per log sample and the inputs (vx, steer, ax)
  linearly interpolated at the stage times. Outputs: yaw rate, ay, vy.

Loss. For each measured output s (yaw rate, ax, ay, the wheel speeds, and
vx, vy when logged; lateral-only: yaw rate, ay, vy) the residual is
normalised by a per-signal scale sigma_s (``normalise="noise"``: the
signal's noise level estimated from the log's second differences,
1.4826 MAD(x_{k+1} - 2 x_k + x_{k-1}) / sqrt(6); ``"std"``: the signal's
standard deviation; or given), and

    loss = sum_i rho(r_i) / N,   r_i = (y_model - y_log) / sigma_s

over the N present samples, with rho(r) = r^2 / 2 (``"l2"``), Huber's
(``"huber"``, quadratic up to c) or Cauchy's c^2/2 log(1 + (r/c)^2)
(``"cauchy"``), c = ``robust_scale``. Missing (masked) samples are left
out; a segment whose inputs or starting state are missing is left out
whole, and the result says so.

Frames and signs: MODEL.md section 1. Units SI.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time as _time
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

import evjax
from evjax import jit
from evjax.estimation.log import Log, LogError
from evjax.estimation.observer import tire_model
from evjax.integrators import rk4_step
from evjax.loads import wheel_loads
from identification.adequacy import Adequacy, assess
from identification.least_squares import LMConfig, LMState, lm_chunk, lm_init
from identification.parameters import (
    ParameterProperties,
    bounded,
    from_unconstrained,
    parse_free,
    to_unconstrained,
)
from identification.robust import robust_residual, robust_rho
from identification.uncertainty import Uncertainty, gauss_newton

# ----------------------------------------------------------------------------
# Free parameters


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """A fittable scalar: where it lives, its default bounds and unit.

    ``tires`` names the tire models that have it (``"dugoff"``,
    ``"magic"``: :data:`TIRE_MODELS`); the vehicle's and the road's
    parameters belong to every model.
    """

    group: str  # "tire", "vehicle" or "road"
    field: str
    index: int | None
    lower: float
    upper: float
    unit: str
    description: str
    tires: tuple[str, ...] = ("dugoff", "magic")


#: The tire models a fit can use, by the vehicle file's name (``[tire] model``).
TIRE_MODELS = {"dugoff": evjax.DugoffTire, "magic": evjax.MagicFormulaTire}
_TIRE_TEXT = {"dugoff": "Dugoff", "magic": "Magic Formula"}


#: Fittable scalars. Bounds are wide, physical ranges (per tire for the
#: stiffnesses: 2 kN to 500 kN per unit slip / per rad covers bicycle to
#: truck tires; the defaults are 37 kN and 52 kN). The stiffnesses, mu and
#: eps_r mean the same in both tire models (evjax.tire: the Magic
#: Formula's BCD_x, BCD_y are the Dugoff cx, cy, and its peak D = mu Fz).
#: The Magic Formula's shape and curvature factors are one value for all
#: four tires (:class:`evjax.MagicFormulaTire` holds them as scalars):
#:
#:     F_i0 = D sin(C_i atan(B_i s - E_i (B_i s - atan(B_i s))))
#:
#: C_i in [1, 2]: above 1 the curve has a peak, and at 2 the sliding force
#: sin(C pi / 2) D falls to 0 (Pacejka 2012, sec. 4.3.2: C = 1.3 lateral,
#: 1.65 longitudinal are typical); E_i in [-4, 1]: E <= 1 keeps the curve
#: single-peaked (the argument stays increasing in s), and below -4 the peak
#: is sharper than any published passenger-car fit. The peak friction is the
#: road mu on every wheel: the model has no per-axle friction scale, and one
#: would multiply mu (only their product is seen), so it is not offered.
PARAMETERS: dict[str, ParamSpec] = {
    "cx_front": ParamSpec("tire", "cx", 0, 2e3, 5e5, "N", "longitudinal slip stiffness per front tire"),
    "cx_rear": ParamSpec("tire", "cx", 1, 2e3, 5e5, "N", "longitudinal slip stiffness per rear tire"),
    "cy_front": ParamSpec("tire", "cy", 0, 2e3, 5e5, "N/rad", "cornering stiffness per front tire"),
    "cy_rear": ParamSpec("tire", "cy", 1, 2e3, 5e5, "N/rad", "cornering stiffness per rear tire"),
    "mu": ParamSpec("road", "mu", None, 0.1, 2.0, "-", "road friction coefficient (all logs, all wheels)"),
    "jz": ParamSpec("vehicle", "jz", None, 100.0, 2e4, "kg m^2", "yaw inertia"),
    "h": ParamSpec("vehicle", "h", None, 0.05, 1.5, "m", "CG height"),
    "eps_r": ParamSpec("tire", "eps_r", None, 0.0, 0.1, "s/m", "speed dependence of friction"),
    "c_x": ParamSpec("tire", "c_x", None, 1.0, 2.0, "-",
                     "Magic Formula longitudinal shape factor C_x (all tires)", tires=("magic",)),
    "c_y": ParamSpec("tire", "c_y", None, 1.0, 2.0, "-", "Magic Formula lateral shape factor C_y (all tires)",
                     tires=("magic",)),
    "e_x": ParamSpec("tire", "e_x", None, -4.0, 1.0, "-",
                     "Magic Formula longitudinal curvature factor E_x (all tires)", tires=("magic",)),
    "e_y": ParamSpec("tire", "e_y", None, -4.0, 1.0, "-",
                     "Magic Formula lateral curvature factor E_y (all tires)", tires=("magic",)),
}
#: Shorthands: a name for both axles.
GROUPS = {"cx": ("cx_front", "cx_rear"), "cy": ("cy_front", "cy_rear")}

FULL_SIGNALS = ("yaw_rate", "ax", "ay", "wheel_speed", "vx", "vy")
LATERAL_SIGNALS = ("yaw_rate", "ay", "vy")
#: The model's per-wheel tire state, for :meth:`Problem.predict` (not
#: measured): slip ratio lambda [-], slip angle alpha [rad] (MODEL.md
#: section 4) and friction use sqrt(Fx^2 + Fy^2) / (mu Fz) [-] (the road
#: mu; mu Fz floored at 1 N, for a wheel off the ground).
TIRE_SIGNALS = ("slip_ratio", "slip_angle", "friction_use")
_UNITS = dict(yaw_rate="rad/s", ax="m/s^2", ay="m/s^2", wheel_speed="rad/s", vx="m/s", vy="m/s")
# Floors of the normalisation scales [SI]: a tenth of the default sensors'
# noise (evjax.estimation.sensors.DEFAULT_ERRORS), so a noise-free log cannot send a
# scale to 0.
_SCALE_FLOOR = dict(yaw_rate=1.7e-4, ax=0.01, ay=0.01, wheel_speed=0.005, vx=0.002, vy=0.002)


def tire_model_of(params: evjax.Params) -> str:
    """The name (:data:`TIRE_MODELS`) of the tire model of ``params``."""
    for model, cls in TIRE_MODELS.items():
        if isinstance(params.tire, cls):
            return model
    known = ", ".join(c.__name__ for c in TIRE_MODELS.values())
    raise TypeError(f"params.tire: expected one of {known}, got {type(params.tire).__name__}")


def check_free_for_tire(names: Sequence[str], model: str) -> None:
    """Refuse free names that the tire model ``model`` does not have.

    Raises:
      ValueError: ``"free: 'c_y' is a parameter of the Magic Formula tire
        only; ..."``, for the first such name.
    """
    if model not in TIRE_MODELS:
        raise ValueError(f"tire: unknown model {model!r}; expected one of {', '.join(TIRE_MODELS)}")
    for n in names:
        tires = PARAMETERS[n].tires
        if model not in tires:
            owners = " and ".join(f"{_TIRE_TEXT[t]} ({t!r})" for t in tires)
            raise ValueError(f"free: {n!r} is a parameter of the {owners} tire only; the fit's tire is "
                             f"{_TIRE_TEXT[model]} ({model!r})")


def base_value(params: evjax.Params, mu, name: str) -> float:
    """The value of a fittable scalar in ``params`` (or ``mu``)."""
    spec = PARAMETERS[name]
    if spec.group == "road":
        return float(mu)
    value = np.asarray(getattr(getattr(params, spec.group), spec.field))
    return float(value if spec.index is None else value[spec.index])


def apply_values(params: evjax.Params, mu, names: Sequence[str], values):
    """Put the free values into the parameters: ``(params, mu)``.

    Traceable; fields not named keep their leaves unchanged.
    """
    tire, vehicle = params.tire, params.vehicle
    for i, name in enumerate(names):
        spec = PARAMETERS[name]
        v = values[i]
        if spec.group == "road":
            mu = v
            continue
        obj = tire if spec.group == "tire" else vehicle
        old = getattr(obj, spec.field)
        new = v.astype(old.dtype) if spec.index is None else old.at[spec.index].set(v.astype(old.dtype))
        obj = obj._replace(**{spec.field: new})
        if spec.group == "tire":
            tire = obj
        else:
            vehicle = obj
    return params._replace(tire=tire, vehicle=vehicle), mu


# ----------------------------------------------------------------------------
# Configuration


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Static choices of a fit (hashable).

    Attributes:
      free: free parameters (names of :data:`PARAMETERS` or :data:`GROUPS`;
        each must belong to the base parameters' tire model, checked by
        :func:`build_problem`).
      segment: multiple-shooting segment length [s].
      lateral_only: the lateral-only mode (vx follows the log; module
        docstring); needed for logs without wheel speeds or torques.
      substeps: simulation steps per log sample; default 1 in the full mode
        (dt = 10 ms at 100 Hz: on a Dugoff log at the friction limit, the
        loss at the truth was 1.1 % above that with 5 substeps, and the
        fitted values moved by less than 0.1 % with 2), 2 in the
        lateral-only mode (RK4 on the lateral
        mode, about -sum(Cy) / (m vx), stays stable at dt = 5 ms down to
        the 0.5 m/s speed floor).
      signals: measured outputs in the loss; default all the logs have
        (full: yaw_rate, ax, ay, wheel_speed, vx, vy; lateral: yaw_rate,
        ay, vy).
      loss: ``"l2"``, ``"huber"`` or ``"cauchy"``.
      robust_scale: c of the robust losses, in normalised units.
      normalise: ``"noise"`` or ``"std"`` (module docstring).
      optimizer: ``"lm"`` (Levenberg-Marquardt on the exact forward-mode
        Jacobian, with the segment unknowns eliminated by a Schur
        complement: :mod:`identification.least_squares`), ``"lbfgs"``
        (optax.lbfgs with its zoom line search; for problems with many
        free parameters, where the Jacobian's n_p + n_q forward passes
        cost more than a gradient) or ``"adam"``.
      steps: most iterations (for lm: residual-and-Jacobian evaluations,
        accepted steps or not).
      learning_rate: Adam's step size in z (the transformed parameters).
      ftol: stop when the loss falls by less than ftol (relative) for
        ``patience`` iterations in a row (lm: in one accepted step).
      gtol: stop when the gradient norm of the loss in (z, q) is below gtol.
      patience: see ``ftol``.
      xtol: lm only: stop when the next step in (z, q) is below
        xtol (|(z, q)| + xtol).
      bounds: ``((name, lower, upper), ...)`` replacing default bounds.
      fit_initial: fit the starting vx, vy of every segment with the
        parameters (default), starting from the log's values; False takes
        them from the log where logged. A logged velocity carries noise
        (0.02 m/s from an INS) that stays in the whole segment's simulated
        vx: at 20 m/s that is a slip error of 1e-3, 5 % of a driven
        wheel's slip, and it biased the fitted cx by 2 % in
        tests/identification/test_fit.py's log; fitted, the start is set by all of the
        segment's samples.
      checkpoint: wrap each segment's simulation in ``jax.checkpoint``
        (less memory for the gradient of long segments, more time).
      chunk: iterations per jitted call (progress is reported between).
    """

    free: tuple[str, ...] = ("cx", "cy", "mu")
    segment: float = 1.0
    lateral_only: bool = False
    substeps: int | None = None
    signals: tuple[str, ...] | None = None
    loss: str = "l2"
    robust_scale: float = 3.0
    normalise: str = "noise"
    optimizer: str = "lm"
    steps: int = 100
    learning_rate: float = 0.05
    ftol: float = 1e-7
    gtol: float = 1e-7
    patience: int = 3
    xtol: float = 1e-10
    bounds: tuple = ()
    fit_initial: bool = True
    checkpoint: bool = False
    chunk: int = 10

    def __post_init__(self):
        object.__setattr__(self, "free", parse_free(self.free, PARAMETERS, groups=GROUPS))
        if self.signals is not None:
            object.__setattr__(self, "signals", tuple(self.signals))
        object.__setattr__(self, "bounds", tuple(tuple(b) for b in self.bounds))
        if not (math.isfinite(self.segment) and self.segment > 0):
            raise ValueError(f"config.segment: must be > 0 s, got {self.segment!r}")
        if self.substeps is not None and not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"config.substeps: must be an int >= 1, got {self.substeps!r}")
        if self.loss not in ("l2", "huber", "cauchy"):
            raise ValueError(f"config.loss: expected 'l2', 'huber' or 'cauchy', got {self.loss!r}")
        if self.normalise not in ("noise", "std"):
            raise ValueError(f"config.normalise: expected 'noise' or 'std', got {self.normalise!r}")
        if self.optimizer not in ("lm", "lbfgs", "adam"):
            raise ValueError(f"config.optimizer: expected 'lm', 'lbfgs' or 'adam', got {self.optimizer!r}")
        if not (isinstance(self.steps, int) and self.steps >= 1):
            raise ValueError(f"config.steps: must be an int >= 1, got {self.steps!r}")
        if not self.robust_scale > 0:
            raise ValueError(f"config.robust_scale: must be > 0, got {self.robust_scale!r}")
        allowed = LATERAL_SIGNALS if self.lateral_only else FULL_SIGNALS
        for s in self.signals or ():
            if s not in allowed:
                mode = "lateral-only" if self.lateral_only else "full"
                raise ValueError(f"config.signals: {s!r} is not an output of the {mode} fit; expected some "
                                 f"of "
                                 f"{allowed}")
        for b in self.bounds:
            if len(b) != 3 or b[0] not in PARAMETERS or not (0 <= float(b[1]) < float(b[2])):
                raise ValueError(f"config.bounds: expected (name, lower, upper) with 0 <= lower < upper, "
                                 f"got {b!r}")

    def substeps_for_mode(self) -> int:
        """The simulation steps per log sample actually used."""
        if self.substeps is not None:
            return self.substeps
        return 2 if self.lateral_only else 1

    def bounds_of(self, name: str) -> tuple[float, float]:
        """(lower, upper) of a free parameter."""
        for b in self.bounds:
            if b[0] == name:
                return float(b[1]), float(b[2])
        spec = PARAMETERS[name]
        return spec.lower, spec.upper


# ----------------------------------------------------------------------------
# The problem: segments as arrays


class _Init(NamedTuple):
    vx: jax.Array  # (N,)
    vy: jax.Array
    yaw_rate: jax.Array
    ax: jax.Array
    ay: jax.Array
    omega: jax.Array | None  # (N, 4)
    torque: jax.Array | None


class _Data(NamedTuple):
    """Segment arrays (leading axis N segments); see :func:`build_problem`."""

    steer: jax.Array
    torque: jax.Array | None
    vx_in: jax.Array | None
    ax_in: jax.Array | None
    init: _Init
    logged: jax.Array  # (N, n_nuis): 1 where the log has the starting velocity
    meas: tuple
    weight: tuple
    mu0: jax.Array
    count: jax.Array


@dataclasses.dataclass(frozen=True)
class _Static:
    names: tuple
    lower: tuple
    upper: tuple
    lateral: bool
    signals: tuple
    seg_len: int
    substeps: int
    dt_sim: float
    loss: str
    robust_scale: float
    nuis: tuple
    checkpoint: bool

    @property
    def props(self) -> tuple[ParameterProperties, ...]:
        """The transform of each free parameter (:mod:`identification.parameters`)."""
        return tuple(bounded(lo, hi) for lo, hi in zip(self.lower, self.upper, strict=True))


@dataclasses.dataclass
class Segment:
    """Where a segment comes from: log index, first sample, samples used."""

    log: int
    start: int
    samples: int


class Problem:
    """Logs cut into segments, with the jitted loss and residuals of a fit.

    Attributes:
      static: the static structure (hashable).
      data: the segment arrays (a pytree of arrays).
      base: the base :class:`evjax.Params`.
      logs: the logs.
      segments: a :class:`Segment` per row of ``data``.
      scales: the normalisation scale of each signal.
      q0: (N, n_nuis) starting values of the per-segment unknowns.
      notes: what was left out and why.
      residual_function: :func:`residuals`, the pure function
        ``(static, base, data, values, q) -> (M,)`` of the normalised
        residuals, for derivatives of them under ``jit`` with ``static``
        static (:func:`identification.uncertainty.gauss_newton`).
    """

    def __init__(self, static, data, base, logs, segments, scales, q0, notes):
        self.static, self.data, self.base, self.logs = static, data, base, logs
        self.segments, self.scales, self.q0, self.notes = segments, scales, q0, notes

    @property
    def names(self):
        return self.static.names

    @property
    def units(self) -> tuple[str, ...]:
        """The unit of each free parameter."""
        return tuple(PARAMETERS[n].unit for n in self.static.names)

    @property
    def residual_function(self):
        """:func:`residuals` (class docstring)."""
        return residuals

    @property
    def _static_all(self) -> _Static:
        """The static part with the tire's signals appended to the fit's: the one
        program of every forward evaluation outside the solver (residuals,
        predictions, the excitation summary), so that it compiles once."""
        extra = tuple(s for s in TIRE_SIGNALS if s not in self.static.signals)
        return dataclasses.replace(self.static, signals=self.static.signals + extra)

    def _predict(self, values, q):
        """The fit's signals (the first outputs of :attr:`_static_all`'s program)."""
        q = self.q0 if q is None else q
        dtype = self.data.mu0.dtype
        values, q = jnp.asarray(values, dtype), jnp.asarray(q, dtype)
        pred = _predict_jit(self._static_all, self.base, self.data, values, q)
        return pred[: len(self.static.signals)]

    def residuals(self, values, q=None):
        """Normalised residuals, flat (masked entries 0), at physical free values."""
        pred = self._predict(values, q)
        d = self.data
        parts = [((p - m) * w).reshape(-1) for p, m, w in zip(pred, d.meas, d.weight, strict=True)]
        return jnp.concatenate(parts)

    def loss(self, values, q=None):
        """The loss at physical free values."""
        r = self.residuals(values, q)
        return float(_robust_sum(self.static, r) / self.data.count)

    def signal_slices(self) -> list[tuple[str, int, int]]:
        """``(signal, start, stop)`` of each signal in the flat residual vector."""
        out, k = [], 0
        for s, m in zip(self.static.signals, self.data.meas, strict=True):
            n = int(np.prod(m.shape))
            out.append((s, k, k + n))
            k += n
        return out

    def predict(self, values, q=None, *, signals: Sequence[str] | None = None) -> list[dict[str, np.ndarray]]:
        """Model outputs on each log's grid: ``[{signal: (T,) or (T, 4)}]`` per log.

        ``signals``: default the fit's; or any of them and of
        :data:`TIRE_SIGNALS` (the model's slips, per wheel; NaN outside
        the segments).
        """
        static = self.static
        allowed = (LATERAL_SIGNALS if static.lateral else FULL_SIGNALS) + TIRE_SIGNALS
        if signals is not None:
            signals = tuple(signals)
            for s in signals:
                if s not in allowed:
                    raise ValueError(f"signals: {s!r} is not an output of this fit's model; expected some of "
                                     f"{allowed}")
        wanted = static.signals if signals is None else signals
        static = self._static_all  # whatever is asked: one program (see _static_all)
        q = self.q0 if q is None else q
        dtype = self.data.mu0.dtype
        pred = _predict_jit(static, self.base, self.data, jnp.asarray(values, dtype), jnp.asarray(q, dtype))
        pred = [np.asarray(p, np.float64) for p in pred]
        out = []
        for li, log in enumerate(self.logs):
            t = log.num_samples
            per = {}
            for s, p in zip(static.signals, pred, strict=True):
                if s not in wanted:
                    continue
                arr = np.full((t,) + p.shape[2:], np.nan)
                for j, seg in enumerate(self.segments):
                    if seg.log == li:
                        arr[seg.start : seg.start + seg.samples] = p[j, : seg.samples]
                per[s] = arr
            out.append(per)
        return out


def _noise_scale(x: np.ndarray, ok: np.ndarray) -> float:
    """Noise std from second differences: 1.4826 MAD / sqrt(6) (module docstring)."""
    d2 = x[2:] - 2.0 * x[1:-1] + x[:-2]
    keep = ok[2:] & ok[1:-1] & ok[:-2]
    d2 = d2[keep]
    if d2.size < 3:
        return 0.0
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def _signal_values(log: Log, s: str):
    v = getattr(log, s)
    return None if v is None else (np.asarray(v, np.float64), log.valid_mask(s) & np.isfinite(v))


def _scales(logs, signals, normalise, given):
    scales = {}
    for s in signals:
        if given and s in given:
            scales[s] = float(given[s])
            if not scales[s] > 0:
                raise ValueError(f"scales[{s!r}]: must be > 0, got {given[s]!r}")
            continue
        vals = []
        for log in logs:
            sv = _signal_values(log, s)
            if sv is None:
                continue
            x, ok = sv
            cols = x.T if x.ndim == 2 else [x]
            oks = ok.T if ok.ndim == 2 else [ok]
            for xc, okc in zip(cols, oks, strict=True):
                if normalise == "noise":
                    vals.append(_noise_scale(xc, okc))
                else:
                    vals.append(float(np.std(xc[okc])) if okc.any() else 0.0)
        scales[s] = max(float(np.median(vals)) if vals else 0.0, _SCALE_FLOOR[s])
    return scales


def _interp_mid(u: np.ndarray, k: np.ndarray, n: int) -> np.ndarray:
    """Inputs at the middle of each of n sub-steps of the sample intervals k (linear)."""
    t = u.shape[0]
    u0 = u[np.clip(k, 0, t - 1)]
    u1 = u[np.clip(k + 1, 0, t - 1)]
    frac = (np.arange(n) + 0.5) / n
    shape = (frac.size,) + (1,) * (u.ndim - 1)
    mid = u0[:, None] + frac.reshape(shape)[None] * (u1 - u0)[:, None]
    return mid.reshape((k.size * n,) + u.shape[1:])


def build_problem(logs: Sequence[Log], params: evjax.Params | None = None, *, mu: float = 0.9,
                  config: FitConfig = FitConfig(), scales: Mapping[str, float] | None = None) -> Problem:
    """Cut the logs into segments and set up the loss of a fit (no fitting).

    Args:
      logs: one or more :class:`~evjax.estimation.log.Log` with one sample
        period.
      params: base parameters (the frozen values and the free ones'
        starting values); default ``evjax.default_params("dugoff")``.
      mu: the road friction the logs were driven on, or mu's start [-].
      config: the fit's static choices.
      scales: per-signal normalisation scales overriding ``config.normalise``.

    Raises:
      LogError: a log that the chosen mode cannot use (missing columns).
      ValueError: logs of different sample periods, a segment shorter than
        two samples or longer than a log, bounds that exclude the start, no usable segment.
    """
    if isinstance(logs, Log):
        logs = [logs]
    logs = list(logs)
    if not logs:
        raise ValueError("logs: need at least one log")
    if params is None:
        params = evjax.default_params("dugoff")
    evjax.validate_params(params)
    check_free_for_tire(config.free, tire_model_of(params))
    dtype = jnp.result_type(params.vehicle.m)
    lateral = config.lateral_only
    for log in logs:
        if not isinstance(log, Log):
            raise TypeError(f"logs: expected evjax.estimation.log.Log, got {type(log).__name__}")
        if lateral and log.vx is None:
            raise LogError(f"{log.source or 'log'}: missing column 'vx': the lateral-only fit takes vx from "
                           "the log")
        if not lateral and not log.has_wheels:
            raise LogError(
                f"{log.source or 'log'}: missing wheel_speed_* / torque_* columns: the full fit drives the "
                "model "
                "with the logged torques and compares wheel speeds; use the lateral-only mode for this log"
            )
    dt_log = logs[0].dt
    for log in logs[1:]:
        if abs(log.dt - dt_log) > 1e-6 * dt_log:
            raise ValueError(f"logs: sample periods differ ({log.source}: {log.dt:g} s, "
                             f"{logs[0].source}: {dt_log:g} s); resample them to one period")
    seg_len = int(round(config.segment / dt_log))
    if seg_len < 2:
        raise ValueError(f"config.segment: {config.segment:g} s is shorter than two samples of {dt_log:g} s")
    for log in logs:
        if log.num_samples < seg_len:
            raise ValueError(f"config.segment: {log.source or 'a log'} has {log.num_samples} samples "
                             f"({log.num_samples * dt_log:g} s), fewer than one segment of "
                             f"{config.segment:g} s ({seg_len} samples); choose a shorter segment")
    n_sub = config.substeps_for_mode()
    allowed = LATERAL_SIGNALS if lateral else FULL_SIGNALS
    signals = config.signals or tuple(s for s in allowed if any(getattr(g, s) is not None for g in logs))
    if config.fit_initial:
        nuis = ("vy",) if lateral else ("vx", "vy")
    else:
        nuis = tuple(c for c in ("vx", "vy") if any(getattr(g, c) is None for g in logs))
    names = config.free
    lower = tuple(config.bounds_of(n)[0] for n in names)
    upper = tuple(config.bounds_of(n)[1] for n in names)
    scale = _scales(logs, signals, config.normalise, scales)
    radius = float(params.vehicle.radius)

    rows: dict[str, list] = {k: [] for k in ("steer", "torque", "vx_in", "ax_in", "logged", "q0")}
    init_rows: dict[str, list] = {k: [] for k in _Init._fields}
    meas_rows: dict[str, list] = {s: [] for s in signals}
    weight_rows: dict[str, list] = {s: [] for s in signals}
    segments: list[Segment] = []
    notes: list[str] = []
    for li, log in enumerate(logs):
        t = log.num_samples
        arr = lambda name: None if getattr(log, name) is None else np.asarray(getattr(log, name), np.float64)  # noqa: B023, E731
        inputs = ["steer"] + (["vx", "ax"] if lateral else ["torque"])
        state = ["yaw_rate", "ax", "ay"] + ([] if lateral else ["wheel_speed", "torque"])
        state += [c for c in ("vx", "vy") if getattr(log, c) is not None]
        dropped = 0
        for k0 in range(0, t, seg_len):
            k = k0 + np.arange(seg_len)
            inside = k < t
            kc = np.minimum(k, t - 1)
            used = int(inside.sum())
            # Inputs over the segment (and the next sample, for interpolation)
            # and the starting state must all be present.
            span = np.unique(np.minimum(np.arange(k0, k0 + seg_len + 1), t - 1))
            ok = all(np.all(np.isfinite(arr(n)[span])) for n in inputs)
            ok = ok and all(np.all(np.isfinite(arr(n)[k0])) for n in state)
            if not ok:
                dropped += 1
                notes.append(f"log {li} ({log.source}): segment at row {k0} left out (missing input or "
                             "starting state)")
                continue
            segments.append(Segment(li, k0, used))
            if lateral:
                kk = np.minimum(np.arange(k0, k0 + seg_len + 1), t - 1)
                rows["steer"].append(arr("steer")[kk])
                rows["vx_in"].append(arr("vx")[kk])
                rows["ax_in"].append(arr("ax")[kk])
            else:
                rows["steer"].append(_interp_mid(arr("steer"), kc, n_sub))
                rows["torque"].append(_interp_mid(arr("torque"), kc, n_sub))
            ws = arr("wheel_speed")
            if log.vx is not None:
                vx0 = arr("vx")[k0]
            else:
                vx0 = radius * float(np.mean(ws[k0])) if ws is not None else 0.0
            vy0 = arr("vy")[k0] if log.vy is not None else 0.0
            init_rows["vx"].append(vx0)
            init_rows["vy"].append(vy0)
            init_rows["yaw_rate"].append(arr("yaw_rate")[k0])
            init_rows["ax"].append(arr("ax")[k0])
            init_rows["ay"].append(arr("ay")[k0])
            init_rows["omega"].append(None if lateral else ws[k0])
            init_rows["torque"].append(None if lateral else arr("torque")[k0])
            rows["logged"].append([1.0 if getattr(log, c) is not None and not config.fit_initial else 0.0
                                   for c in nuis])
            rows["q0"].append([vx0 if c == "vx" else vy0 for c in nuis])
            for s in signals:
                sv = _signal_values(log, s)
                if sv is None:
                    shape = (seg_len, 4) if s == "wheel_speed" else (seg_len,)
                    meas_rows[s].append(np.zeros(shape))
                    weight_rows[s].append(np.zeros(shape))
                    continue
                x, okm = sv
                m = np.where(okm[kc], x[kc], 0.0)
                w = np.where(okm[kc], 1.0 / scale[s], 0.0)
                w = w * (inside.reshape((-1,) + (1,) * (w.ndim - 1)))
                meas_rows[s].append(m)
                weight_rows[s].append(w)
        if dropped:
            notes.append(f"log {li} ({log.source}): {dropped} of {math.ceil(t / seg_len)} segments left out")
    if not segments:
        raise ValueError("logs: no usable segment (every segment has a missing input or starting state)")

    a = lambda x: jnp.asarray(np.asarray(x, np.float64), dtype)  # noqa: E731
    init = _Init(**{k: (None if v[0] is None else a(np.stack(v))) for k, v in init_rows.items()})
    n_seg = len(segments)
    data = _Data(
        steer=a(np.stack(rows["steer"])),
        torque=None if lateral else a(np.stack(rows["torque"])),
        vx_in=a(np.stack(rows["vx_in"])) if lateral else None,
        ax_in=a(np.stack(rows["ax_in"])) if lateral else None,
        init=init,
        logged=a(np.reshape(rows["logged"], (n_seg, len(nuis)))),
        meas=tuple(a(np.stack(meas_rows[s])) for s in signals),
        weight=tuple(a(np.stack(weight_rows[s])) for s in signals),
        mu0=jnp.asarray(mu, dtype),
        count=jnp.asarray(sum(float(np.sum(np.stack(weight_rows[s]) > 0)) for s in signals), dtype),
    )
    if float(data.count) == 0:
        raise ValueError(f"signals: none of {signals} is present in the logs")
    static = _Static(
        names=names, lower=lower, upper=upper, lateral=lateral, signals=signals, seg_len=seg_len,
        substeps=n_sub, dt_sim=dt_log / n_sub, loss=config.loss, robust_scale=float(config.robust_scale),
        nuis=nuis, checkpoint=config.checkpoint,
    )
    q0 = np.reshape(np.asarray(rows["q0"], np.float64), (n_seg, len(nuis)))
    return Problem(static, data, params, logs, segments, scale, q0, notes)


# ----------------------------------------------------------------------------
# Segment models


def _segment_full(static: _Static, params, mu, steer, torque, init: _Init):
    """One full-model segment from its logged start: outputs (S,) / (S, 4)."""
    n_steps = static.seg_len * static.substeps
    dtype = params.vehicle.m.dtype
    man = evjax.make_maneuver(n_steps, static.dt_sim, steer=steer, torque=torque, mu=mu, dtype=dtype)
    s0 = evjax.initial_state(params, man)
    vehicle = s0.vehicle._replace(
        vx=init.vx, vy=init.vy, yaw_rate=init.yaw_rate, omega=init.omega, torque=init.torque,
        ax_lt=init.ax, ay_lt=init.ay,
    )
    config = evjax.SimConfig(drive="ideal", output_stride=static.substeps)
    _, traj = evjax.rollout(params, man, config, state0=s0._replace(vehicle=vehicle))
    out = {s: getattr(traj, s) for s in static.signals if s != "friction_use"}
    if "friction_use" in static.signals:
        out["friction_use"] = _friction_use(traj.Fx, traj.Fy, traj.mu * traj.Fz)
    return out


def _friction_use(fx, fy, peak):
    """sqrt(Fx^2 + Fy^2) / (mu Fz), mu Fz floored at 1 N (:data:`TIRE_SIGNALS`)."""
    return jnp.hypot(fx, fy) / jnp.maximum(peak, 1.0)


def _lateral_rate(params, mu, x, vx, steer, ax):
    """d(vy, r, ay_lt)/dt of the lateral-only model, and (ay, (4,) tan alpha,
    (4,) friction use) (module docstring)."""
    v = params.vehicle
    vy, r, ay_lt = x[0], x[1], x[2]
    fz = wheel_loads(v, ax, ay_lt)
    out = tire_model(params, mu, vx, vy, r, steer, None, fz)
    ay = out.fy_body / v.m
    tires = (ay, out.tan_alpha, _friction_use(out.fx, out.fy, mu * fz))
    return jnp.stack([ay - r * vx, out.yaw_moment / v.jz, (ay - ay_lt) / v.tau_lt]), tires


def _segment_lateral(static: _Static, params, mu, steer, vx_in, ax_in, init: _Init):
    """One lateral-only segment: RK4 with inputs linear between samples.

    Each step is :func:`evjax.integrators.rk4_step` (classical RK4) on the
    state (x, tau), x = (vy, r, ay_lt) and tau the time since the sample
    with dtau/dt = 1, so each stage reads the inputs at its own time,
    u(tau) = u_k + (tau / dt_log) (u_{k+1} - u_k).
    """
    n = static.substeps
    h = static.dt_sim
    dt_log = n * h
    f = functools.partial(_lateral_rate, params, mu)

    def sample(x, u):
        vx0, vx1, d0, d1, a0, a1 = u

        def rate(y):
            lat, tau = y
            s = tau / dt_log
            dx, ay = f(lat, vx0 + s * (vx1 - vx0), d0 + s * (d1 - d0), a0 + s * (a1 - a0))
            return (dx, jnp.ones_like(tau)), ay

        # The first step's aux is ay (and tan alpha) at the sample (tau = 0:
        # the logged inputs).
        y, (ay, tan_alpha, use) = rk4_step(rate, (x, jnp.zeros_like(vx0)), h, stiff_wheels=False)
        for _ in range(n - 1):
            y, _ = rk4_step(rate, y, h, stiff_wheels=False)
        # The tire state (TIRE_SIGNALS) only where asked for: free rolling, lambda = 0.
        # atan2(t, 1) = atan t; a report's signal, outside any gradient's hot loop.
        out = dict(yaw_rate=x[1], ay=ay, vy=x[0], slip_ratio=jnp.zeros_like(tan_alpha),
                   slip_angle=jnp.arctan2(tan_alpha, jnp.ones_like(tan_alpha)), friction_use=use)
        return y[0], {s: out[s] for s in static.signals}

    x0 = jnp.stack([init.vy, init.yaw_rate, init.ay])
    xs = (vx_in[:-1], vx_in[1:], steer[:-1], steer[1:], ax_in[:-1], ax_in[1:])
    _, outs = jax.lax.scan(sample, x0, xs)
    return outs


def _predict(static: _Static, base, data: _Data, values, q):
    params, mu = apply_values(base, data.mu0, static.names, values)
    init = data.init
    for j, c in enumerate(static.nuis):
        logged = data.logged[:, j]
        value = jnp.where(logged > 0, getattr(init, c), q[:, j])
        init = init._replace(**{c: value})
    if static.lateral:
        seg = functools.partial(_segment_lateral, static, params, mu)
        if static.checkpoint:
            seg = jax.checkpoint(seg)
        outs = jax.vmap(seg)(data.steer, data.vx_in, data.ax_in, init)
    else:
        seg = functools.partial(_segment_full, static, params, mu)
        if static.checkpoint:
            seg = jax.checkpoint(seg)
        outs = jax.vmap(seg)(data.steer, data.torque, init)
    return tuple(outs[s] for s in static.signals)


def residuals(static: _Static, base, data: _Data, values, q):
    """Normalised residuals (y_model - y_log) / sigma_s, flat, masked entries 0; traceable.

    ``values``: (p,) physical free values; ``q``: (N, n_nuis) per-segment
    unknown starting velocities [m/s].
    """
    pred = _predict(static, base, data, values, q)
    parts = [((p - m) * w).reshape(-1) for p, m, w in zip(pred, data.meas, data.weight, strict=True)]
    return jnp.concatenate(parts)


_predict_jit = jit(_predict, static_argnames=("static",))


def _robust_sum(static: _Static, r):
    return jnp.sum(robust_rho(static.loss, static.robust_scale, r))


def _physical(static: _Static, zp):
    """(p,) free values from their unconstrained (p,) z (:mod:`identification.parameters`)."""
    return jnp.stack(from_unconstrained(tuple(zp), static.props))


def _loss_z(static: _Static, base, data: _Data, z):
    values = _physical(static, z["p"])
    r = residuals(static, base, data, values, z["q"])
    return _robust_sum(static, r) / data.count


def _segment_residuals_z(static: _Static, base, data: _Data, zp, q):
    """(N, m) residuals per segment, robust-transformed, at unconstrained zp.

    Row i holds segment i's normalised residuals of every signal
    (masked entries 0) through :func:`identification.robust.robust_residual`,
    so half their sum of squares is ``count`` times the loss, and it
    depends on zp and q[i] only (the structure
    :mod:`identification.least_squares` uses).
    """
    pred = _predict(static, base, data, _physical(static, zp), q)
    n_seg = pred[0].shape[0]
    parts = [((p - m) * w).reshape(n_seg, -1) for p, m, w in zip(pred, data.meas, data.weight, strict=True)]
    return robust_residual(static.loss, static.robust_scale, jnp.concatenate(parts, axis=1))


# ----------------------------------------------------------------------------
# Optimisation


@dataclasses.dataclass(frozen=True)
class _OptConfig:
    """The optimiser's part of :class:`FitConfig` (static in the jitted loop)."""

    optimizer: str
    learning_rate: float
    ftol: float
    gtol: float
    patience: int
    chunk: int
    xtol: float

    @classmethod
    def of(cls, c: FitConfig) -> _OptConfig:
        return cls(c.optimizer, float(c.learning_rate), float(c.ftol), float(c.gtol), int(c.patience),
                   int(c.chunk), float(c.xtol))

    def lm(self) -> LMConfig:
        """The Levenberg-Marquardt tolerances (:mod:`identification.least_squares`)."""
        return LMConfig(ftol=self.ftol, gtol=self.gtol, xtol=self.xtol, chunk=self.chunk)


def _adam_or_lbfgs(config):
    """optax.adam at the configured step, or optax.lbfgs with its zoom line search."""
    if config.optimizer == "adam":
        return optax.adam(config.learning_rate)
    return optax.lbfgs()


class _Carry(NamedTuple):
    z: dict
    opt_state: object
    it: jax.Array
    stall: jax.Array
    code: jax.Array  # 0 running, 1 gtol, 2 ftol, 3 non-finite
    prev: jax.Array
    best_z: dict
    best: jax.Array
    history: jax.Array
    gnorm: jax.Array


@functools.partial(jit, static_argnames=("static", "config"))
def _run_chunk(static: _Static, config: _OptConfig, base, data, carry: _Carry, stop_at):
    opt = _adam_or_lbfgs(config)
    f = functools.partial(_loss_z, static, base, data)
    if config.optimizer == "lbfgs":
        vg = optax.value_and_grad_from_state(f)
    else:
        # Forward or reverse mode by the number of free parameters
        # (evjax.gradients: forward pays for a single parameter).
        vg = lambda z, state: evjax.gradients.value_and_grad(f)(z)  # noqa: E731

    def cond(c: _Carry):
        return (c.it < stop_at) & (c.code == 0)

    def body(c: _Carry):
        value, grad = vg(c.z, state=c.opt_state)
        gnorm = optax.tree.norm(grad)
        finite = jnp.isfinite(value) & jnp.isfinite(gnorm)
        better = finite & (value < c.best)
        best_z = jax.tree_util.tree_map(lambda a, b: jnp.where(better, a, b), c.z, c.best_z)
        best = jnp.where(better, value, c.best)
        small = (c.prev - value) <= config.ftol * jnp.abs(value)
        stall = jnp.where(small & (c.it > 0), c.stall + 1, 0).astype(jnp.int32)
        code = jnp.where(stall >= config.patience, 2, 0)
        code = jnp.where(~finite, 3, jnp.where(gnorm <= config.gtol, 1, code))
        code = code.astype(jnp.int32)
        if config.optimizer == "lbfgs":
            updates, state = opt.update(grad, c.opt_state, c.z, value=value, grad=grad, value_fn=f)
        else:
            updates, state = opt.update(grad, c.opt_state, c.z)
        z_new = optax.apply_updates(c.z, updates)
        keep = code != 0
        z = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), c.z, z_new)
        return _Carry(z=z, opt_state=state, it=c.it + 1, stall=stall, code=code, prev=value, best_z=best_z,
                      best=best, history=c.history.at[c.it % config.chunk].set(value), gnorm=gnorm)

    return jax.lax.while_loop(cond, body, carry)


def value_text(value: float, se: float | None, *, digits: int = 2) -> tuple[str, str]:
    """A value and its standard error as text, to the digits the error supports.

    The SE is written to ``digits`` significant digits and the value
    rounded to the same decimal place, 10^k with
    k = floor(log10(SE)) - digits + 1 (value 41234.7, SE 53.17: k = 0,
    "41235" and "53"; value 0.79876, SE 0.00024: k = -5, "0.79876" and
    "0.00024"; value 0.85, SE 60: "1" and "60"). Fixed-point notation,
    with -k decimals where k < 0. Without a finite, positive SE the value
    is written to 6 significant digits and the SE left empty ("" for None,
    else as given: "0", "inf", "nan").

    Returns:
      ``(value_text, se_text)``.
    """
    if se is None:
        return f"{value:.6g}", ""
    se = float(se)
    if not (math.isfinite(se) and se > 0) or not math.isfinite(value):
        return f"{value:.6g}", f"{se:g}"
    # The SE rounded first: 0.0996 to 2 digits is 0.10, whose place is 10^-2.
    k = math.floor(math.log10(se)) - digits + 1
    se_r = round(se, -k)
    k = math.floor(math.log10(se_r)) - digits + 1
    places = max(-k, 0)
    return f"{round(float(value), -k):.{places}f}", f"{round(se_r, -k):.{places}f}"


@functools.partial(jit, static_argnames=("static", "config"))
def _run_lm_chunk(static: _Static, config: _OptConfig, base, data, state: LMState, stop_at):
    """Levenberg-Marquardt iterations (:func:`identification.least_squares.lm_chunk`) on z.

    The unknowns are the unconstrained free parameters z (shared) and the
    per-segment velocities q (segment i's residuals depend on q[i] only);
    the residuals are :func:`_segment_residuals_z`, so the cost F is
    ``count`` times the loss and the history holds the loss.
    """
    fun = functools.partial(_segment_residuals_z, static, base, data)
    return lm_chunk(fun, state, stop_at, config.lm(), scale=data.count)


def _lm_start(config: _OptConfig, data: _Data, zp, q) -> LMState:
    """The Levenberg-Marquardt state at the start (no model evaluation)."""
    m = sum(int(np.prod(x.shape[1:])) for x in data.meas)
    return lm_init(m, zp, q, config.lm())


def _lm_jacobian(problem: Problem, state: LMState, values: np.ndarray):
    """The residuals and Jacobian at the end of a Levenberg-Marquardt fit, as
    :func:`identification.uncertainty.gauss_newton` takes them; None for a
    robust loss (the solver's are of the transformed residuals).

    Its coordinates are x = (values / scale, the active unknowns), scale =
    max(|values|, 1e-6), so dr/dx_k = dr/dz_k scale_k / (dp_k/dz_k) for a
    parameter (p_k depends on z_k alone); the rows go from the solver's
    per-segment layout to the signal-major flat layout of :func:`residuals`.
    """
    st, data = problem.static, problem.data
    if st.loss != "l2":
        return None
    r, jp, jq = (np.asarray(a, np.float64) for a in (state.r, state.jp, state.jq))
    n_seg, m = r.shape
    n_q = jq.shape[2]
    # Row k of the flat layout: signal s's block of (N, n_s) entries.
    sizes = [int(np.prod(x.shape[1:])) for x in data.meas]
    offsets = np.cumsum([0] + sizes[:-1])
    rows = np.concatenate([(np.arange(n_seg)[:, None] * m + o + np.arange(n)[None]).reshape(-1)
                           for o, n in zip(offsets, sizes, strict=True)])
    _, dpdz = jax.jvp(functools.partial(_physical, st), (state.p,), (jnp.ones_like(state.p),))
    scale = np.maximum(np.abs(values), 1e-6)
    jac_p = jp.reshape(n_seg * m, -1) * (scale / np.asarray(dpdz, np.float64))
    jac_q = np.zeros((n_seg, m, n_seg, n_q))
    jac_q[np.arange(n_seg), :, np.arange(n_seg), :] = jq
    jac_q = jac_q.reshape(n_seg * m, n_seg * n_q)
    active = np.flatnonzero(~(np.asarray(data.logged) > 0).reshape(-1))
    jac = np.concatenate([jac_p, jac_q[:, active]], axis=1)
    return r.reshape(-1)[rows], jac[rows]


_REASONS = {0: "step limit reached", 1: "gradient norm below gtol", 2: "loss change below ftol",
            3: "non-finite loss or gradient (stopped; best iterate kept)",
            4: "step below xtol (no step lowers the loss)"}


@dataclasses.dataclass
class FitResult:
    """What :func:`fit` found.

    Attributes:
      names: the free parameters.
      values, start: fitted and starting values (physical units).
      lower, upper: bounds.
      units: unit of each.
      params: the fitted :class:`evjax.Params` (frozen fields untouched).
      mu: fitted (or fixed) road friction.
      loss_history: the loss at each iterate (first: the start).
      loss_start, loss_final: loss at the start and at the result.
      iterations: iterations run.
      converged: a stopping criterion (gtol, ftol) was met.
      reason: why it stopped.
      q: (N, n_nuis) fitted per-segment starting velocities (the
        unknowns for velocities a log lacks).
      problem: the :class:`Problem` (for predictions and uncertainty).
      uncertainty: :class:`~identification.uncertainty.Uncertainty`, or None.
      adequacy: :class:`~identification.adequacy.Adequacy` (residual
        whiteness and split consistency), or None (no uncertainty, or a
        fit of fewer than 2 segments).
      wall_s: seconds spent fitting (including compilation).
      config: the :class:`FitConfig`.
    """

    names: tuple
    values: np.ndarray
    start: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    units: tuple
    params: evjax.Params
    mu: float
    loss_history: np.ndarray
    loss_start: float
    loss_final: float
    iterations: int
    converged: bool
    reason: str
    q: np.ndarray
    problem: Problem
    uncertainty: Uncertainty | None
    wall_s: float
    config: FitConfig
    adequacy: Adequacy | None = None

    def value(self, name: str) -> float:
        """The fitted value of one free parameter."""
        return float(self.values[self.names.index(name)])

    def table(self) -> list[str]:
        """Lines of a table: name, value, standard error, start, bounds, unit.

        Each value is printed to the digits its standard error supports
        (:func:`value_text`: rounded where the SE's second significant
        digit is); without an SE, to 6 significant digits. ``values``,
        ``to_json`` and the fitted parameters keep full precision.
        """
        unc = self.uncertainty
        head = (f"{'parameter':<10} {'value':>12} {'std. error':>12} {'rel. SE':>8} {'start':>12} "
                f"{'bounds':>21}  unit")
        lines = [head, "-" * len(head)]
        for i, n in enumerate(self.names):
            value, se = value_text(self.values[i], None if unc is None else unc.se[i])
            rel = "" if unc is None else f"{100 * unc.rel_se[i]:.2g} %"
            bounds = f"[{self.lower[i]:.3g}, {self.upper[i]:.3g}]"
            lines.append(f"{n:<10} {value:>12} {se:>12} {rel:>8} {self.start[i]:>12.6g} "
                         f"{bounds:>21}  {self.units[i]}")
        if unc is not None:
            lines.append(f"std. error: cluster-robust over {unc.clusters} segments (95 % interval: value +- "
                         f"{unc.t_quantile:.2f} SE); Gauss-Newton (white residuals): "
                         + ", ".join(f"{n} {se:.3g}" for n, se in zip(self.names, unc.se_gauss_newton,
                                                                       strict=True)))
        if self.adequacy is not None:
            lines += self.adequacy.lines(self.names)
        return lines

    def to_json(self) -> dict:
        """A JSON-serialisable summary (values, errors, correlations, history)."""
        unc = self.uncertainty
        out = dict(
            parameters={
                n: dict(value=float(self.values[i]), start=float(self.start[i]), lower=float(self.lower[i]),
                        upper=float(self.upper[i]), unit=self.units[i],
                        std_error=None if unc is None else float(unc.se[i]),
                        rel_std_error=None if unc is None else float(unc.rel_se[i]))
                for i, n in enumerate(self.names)
            },
            loss_start=self.loss_start, loss_final=self.loss_final, iterations=self.iterations,
            converged=self.converged, reason=self.reason, loss_history=[float(x) for x in self.loss_history],
            scales=self.problem.scales, signals=list(self.problem.static.signals),
            segments=len(self.problem.segments), segment_samples=self.problem.static.seg_len,
            substeps=self.problem.static.substeps, dt_sim=self.problem.static.dt_sim,
            logs=[g.source for g in self.problem.logs], notes=list(self.problem.notes),
            config={k: (list(v) if isinstance(v, tuple) else v)
                    for k, v in dataclasses.asdict(self.config).items()},
            wall_s=self.wall_s,
        )
        if unc is not None:
            out["correlation"] = np.asarray(unc.corr).tolist()
            out["residual_std"] = unc.residual_std
            out["warnings"] = list(unc.warnings)
            out["condition_number"] = unc.condition
            out["std_error_method"] = dict(method="cluster-robust sandwich, segments as clusters",
                                           clusters=unc.clusters, t_quantile_95=unc.t_quantile)
            for i, n in enumerate(self.names):
                out["parameters"][n]["std_error_gauss_newton"] = float(unc.se_gauss_newton[i])
        if self.adequacy is not None:
            out["adequacy"] = self.adequacy.to_json()
        return out


def fit(logs, params: evjax.Params | None = None, *, mu: float = 0.9, config: FitConfig = FitConfig(),
        scales: Mapping[str, float] | None = None, uncertainty: bool = True,
        progress: Callable[[str], None] | None = None) -> FitResult:
    """Fit the free parameters of ``config`` to one or more logs.

    Args:
      logs: a :class:`~evjax.estimation.log.Log` or a sequence of them.
      params: base parameters; default ``evjax.default_params("dugoff")``.
        Their dtype (float32 or float64) is the fit's.
      mu: road friction of the logs (the start when mu is free) [-].
      config: :class:`FitConfig`.
      scales: per-signal normalisation scales (override ``config.normalise``).
      uncertainty: compute the Gauss-Newton standard errors
        (:func:`identification.uncertainty.gauss_newton`) at the result.
      progress: called with a progress line after each chunk of iterations.

    Returns:
      :class:`FitResult`.
    """
    t0 = _time.perf_counter()
    problem = build_problem(logs, params, mu=mu, config=config, scales=scales)
    st = problem.static
    base = problem.base
    start = np.array([base_value(base, mu, n) for n in st.names])
    for i, n in enumerate(st.names):
        lo, hi = st.lower[i], st.upper[i]
        if not lo < start[i] < hi:
            if n == "eps_r" and start[i] == lo:
                # Its default 0 sits on the bound, where the transform is flat.
                start[i] = lo + 0.01 * (hi - lo)
                problem.notes.append(f"eps_r starts at {start[i]:g} s/m (its base value {lo:g} is on the "
                                     "bound)")
            else:
                raise ValueError(f"{n}: start {start[i]:g} lies outside its bounds [{lo:g}, {hi:g}] "
                                 "(config.bounds)")
    dtype = problem.data.mu0.dtype
    z = {"p": jnp.stack(to_unconstrained(tuple(jnp.asarray(start, dtype)), st.props)),
         "q": jnp.asarray(problem.q0, dtype)}
    opt_config = _OptConfig.of(config)
    done = 0
    history: list[float] = []
    if config.optimizer == "lm":
        carry = _lm_start(opt_config, problem.data, z["p"], z["q"])
    else:
        opt = _adam_or_lbfgs(opt_config)
        inf = jnp.asarray(jnp.inf, dtype)
        i0 = jnp.asarray(0, jnp.int32)
        # Strong dtypes throughout (optax leaves some weakly typed at init), so
        # the carry has one type and the chunk compiles once.
        opt_state = jax.tree_util.tree_map(lambda x: jnp.asarray(x, x.dtype), opt.init(z))
        carry = _Carry(z=z, opt_state=opt_state, it=i0, stall=i0, code=i0,
                       prev=inf, best_z=z, best=inf, history=jnp.full((opt_config.chunk,), jnp.nan, dtype),
                       gnorm=inf)
    while done < config.steps:
        stop = jnp.asarray(min(done + config.chunk, config.steps), jnp.int32)
        if config.optimizer == "lm":
            carry = _run_lm_chunk(st, opt_config, base, problem.data, carry, stop)
            loss_now = float(carry.cost / problem.data.count)
        else:
            carry = _run_chunk(st, opt_config, base, problem.data, carry, stop)
            loss_now = float(carry.prev)
        history += np.asarray(carry.history, np.float64)[: int(carry.it) - done].tolist()
        done = int(carry.it)
        if progress is not None:
            progress(f"fit: iteration {done}/{config.steps}, loss {loss_now:.6g}, "
                     f"|grad| {float(carry.gnorm):.3g}, {(_time.perf_counter() - t0):.1f} s")
        if int(carry.code) != 0:
            break
    code = int(carry.code)
    history = np.asarray(history)
    z_best = {"p": carry.p, "q": carry.q} if config.optimizer == "lm" else carry.best_z
    values = np.asarray(_physical(st, z_best["p"]), np.float64)
    q = np.asarray(z_best["q"], np.float64)
    if config.optimizer == "lm":  # F / count at the result, already evaluated
        loss_final = float(carry.cost / problem.data.count)
    else:
        loss_final = problem.loss(values, q)
    fitted, mu_fit = apply_values(base, problem.data.mu0, st.names, jnp.asarray(values, dtype))
    unc = None
    if uncertainty:
        jacobian = _lm_jacobian(problem, carry, values) if config.optimizer == "lm" else None
        unc = gauss_newton(problem, values, q, jacobian)
    adequacy = None
    if unc is not None and len(problem.segments) >= 2:
        adequacy = assess(_segment_residuals(problem, values, q),
                          _split_values(problem, opt_config, z_best["p"], z_best["q"]), unc.se, unc.clusters)
    return FitResult(
        names=st.names, values=values, start=start, lower=np.array(st.lower), upper=np.array(st.upper),
        units=problem.units, params=fitted, mu=float(mu_fit),
        loss_history=history, loss_start=float(history[0]) if history.size else loss_final,
        loss_final=loss_final, iterations=done, converged=code in (1, 2, 4), reason=_REASONS[code], q=q,
        problem=problem, uncertainty=unc, wall_s=_time.perf_counter() - t0, config=config, adequacy=adequacy,
    )


#: Weight of the other half's residuals in a split refit (:func:`_split_values`).
_SPLIT_WEIGHT = 1e-3
#: Levenberg-Marquardt iterations of a split refit, from the optimum.
_SPLIT_STEPS = 20


def _segment_residuals(problem: Problem, values, q) -> dict:
    """``{signal: (e, used)}``: the normalised residuals per segment, (N, T) or (N, T, 4), and their mask."""
    r = np.asarray(problem.residuals(values, q), np.float64)
    out = {}
    for (s, a, b), m, w in zip(problem.signal_slices(), problem.data.meas, problem.data.weight, strict=True):
        out[s] = (r[a:b].reshape(m.shape), np.asarray(w).reshape(m.shape) != 0)
    return out


def _split_values(problem: Problem, opt_config: _OptConfig, zp, q) -> np.ndarray:
    """(2, p): the free values refitted on the first and on the second half of the segments.

    Each refit runs :data:`_SPLIT_STEPS` Levenberg-Marquardt iterations from
    the optimum (zp, q) with the other half's residuals weighted by
    :data:`_SPLIT_WEIGHT`: their pull on the parameters is 1e-6 of the
    kept half's, while their own q_i stay determined (a weight of 0 would
    leave B_i = Q_i^T Q_i singular), and the arrays keep their shapes, so
    the fit's compiled program serves.
    """
    st, data = problem.static, problem.data
    n = len(problem.segments)
    out = []
    for half in (np.arange(n) < n // 2, np.arange(n) >= n // 2):
        f = np.where(half, 1.0, _SPLIT_WEIGHT)
        weight = tuple(w * jnp.asarray(f.reshape((n,) + (1,) * (w.ndim - 1)), w.dtype) for w in data.weight)
        d = data._replace(weight=weight)
        state = _lm_start(opt_config, d, zp, jnp.asarray(q, zp.dtype))
        state = _run_lm_chunk(st, opt_config, problem.base, d, state, jnp.asarray(_SPLIT_STEPS, jnp.int32))
        out.append(np.asarray(_physical(st, state.p), np.float64))
    return np.stack(out)


def prediction_errors(logs, params: evjax.Params, *, mu: float, config: FitConfig = FitConfig(),
                      scales: Mapping[str, float] | None = None) -> dict:
    """RMS model-minus-log error of each signal, and the loss, with given parameters.

    The logs are simulated as in a fit (segments of ``config.segment``
    restarted from the log) with the parameters as given (the values of
    ``config.free`` are read from ``params`` and ``mu``); per-segment
    unknown velocities stay at their starting guesses.

    Returns:
      ``{"rms": {signal: RMS [SI]}, "loss": loss, "scales": {...}}``.
    """
    problem = build_problem(logs, params, mu=mu, config=config, scales=scales)
    values = np.array([base_value(params, mu, n) for n in problem.names])
    r = np.asarray(problem.residuals(values), np.float64)
    rms = {}
    for s, a, b in problem.signal_slices():
        w = np.asarray(problem.data.weight[problem.static.signals.index(s)]).reshape(-1)
        used = w > 0
        err = r[a:b][used] * problem.scales[s]
        rms[s] = float(np.sqrt(np.mean(err**2))) if used.any() else float("nan")
    return dict(rms=rms, loss=problem.loss(values), scales=problem.scales)


# ----------------------------------------------------------------------------
# Plots


def plot_fit(result: FitResult, out_dir: str) -> list[str]:
    """PNG plots: measured against fitted signals (one file per log) and the loss.

    Returns:
      The paths written.
    """
    import os

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    os.makedirs(out_dir, exist_ok=True)
    paths = []
    problem = result.problem
    start_pred = problem.predict(result.start, problem.q0)
    pred = problem.predict(result.values, result.q)
    for li, log in enumerate(problem.logs):
        signals = problem.static.signals
        fig = Figure(figsize=(9.0, 2.2 * len(signals)), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(len(signals), 1, squeeze=False, sharex=True)[:, 0]
        t = log.time
        for ax, s in zip(axes, signals, strict=True):
            y = getattr(log, s)
            if y is None:
                ax.set_visible(False)
                continue
            cols = range(4) if np.ndim(y) == 2 else [None]
            for c in cols:
                meas = y if c is None else y[:, c]
                fitted = pred[li][s] if c is None else pred[li][s][:, c]
                st = start_pred[li][s] if c is None else start_pred[li][s][:, c]
                ax.plot(t, st, color="C3", lw=0.7, ls="--", label="start" if c in (None, 0) else None)
                ax.plot(t, fitted, color="C0", lw=1.0, label="fitted" if c in (None, 0) else None)
                ax.plot(t, meas, color="k", lw=0.6, alpha=0.6, label="log" if c in (None, 0) else None)
            ax.set_ylabel(f"{s} [{_UNITS[s]}]")
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[-1].set_xlabel("time [s]")
        fig.suptitle(f"{os.path.basename(log.source) or 'log ' + str(li)}: log against the fitted model "
                     f"(segments of {problem.static.seg_len} samples)")
        path = os.path.join(out_dir, f"fit_signals_{li}.png")
        fig.savefig(path, dpi=100)
        paths.append(path)
    fig = Figure(figsize=(6.0, 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    h = result.loss_history
    ax.semilogy(np.arange(h.size), h, marker=".")
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss [-]")
    ax.set_title(f"loss ({result.config.optimizer}): {result.reason}")
    ax.grid(alpha=0.3)
    path = os.path.join(out_dir, "loss.png")
    fig.savefig(path, dpi=100)
    paths.append(path)
    return paths
