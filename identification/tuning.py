"""Tuning the observer's gains by gradient descent (``evjax tune``).

The loss is the estimation error of :func:`evjax.estimation.observer.estimate`
against a simulated truth, over a batch of random manoeuvres measured with
sensor noise, as a function of the free gains. Per manoeuvre i it is

    L_i = w_vx e(vx) + w_vy e(vy) + w_F e(F) / F_scale,

e = the RMSE (``reduction="rmse"``, default) or the mean squared error
(``"mse"``, with F_scale squared) over the samples after ``start``; e(F)
pools Fx and Fy of the four wheels (slip-based forces of eqs. 23-24, on
the samples where the true speed is at least ``min_speed``, as
:func:`~evjax.estimation.observer.estimation_errors` does). The loss is the mean of
L_i over the manoeuvres. The mean of per-manoeuvre RMSEs rather than one
pooled MSE keeps the few manoeuvres that slide far past the friction
limit (vy errors of metres per second) from deciding the gains alone;
``reduction="pooled"`` is that other choice, w_vx RMSE(vx) + w_vy
RMSE(vy) (+ ...) over every sample of the batch (the measure of the
tables).

Truth and estimator differ as in :mod:`evjax.estimation`: the truth is
simulated with the Magic Formula tire and the 'lag' drive at dt = 1 ms,
kept every 10th step (the 100 Hz measurement grid), and measured with the
default production-car sensors (:func:`~evjax.estimation.sensors.default_sensor_params`,
noise scaled by ``noise``); the observer uses the paper's Dugoff model
(``default_params("dugoff")``) and assumes mu = ``gains.mu``.

The observer starts each manoeuvre with vx off by ``vx0_error`` (20 %,
+ and - on alternate manoeuvres, in every set), and the first ``start``
(0.5 s) are left out of the loss and the tables: the tuned gains must keep
the estimator's convergence from a wrong start (20 % within 2 s). From a
correct start the loss never sees that requirement, and tuning narrows
the residual gate until the estimator fails (a 128-manoeuvre run: k_vx
12.7, v_gate 0.034 m/s, v_gate_rel 0.027, still 4 m/s off after 10 s).

Free gains are optimised as unconstrained parameters theta, one per gain
(:mod:`identification.parameters`, :func:`gain_properties`): g = exp(theta)
for every gain that must be positive, g = sigmoid(theta) for ``k_gnss`` (a
share in (0, 1)); the frozen gains are passed through untouched (their
values, with zero gradient). Adam (optax) on theta, after clipping the
gradient's global norm, with a warm-up cosine learning-rate schedule;
steps whose gradient is not finite are skipped (``optax.apply_if_finite``).
It stops after ``steps`` updates, or earlier when the training loss has not
improved by ``rel_tol`` (relative) for ``patience`` steps; the gains
returned are those of the lowest training loss seen.

Manoeuvres come from :func:`evjax.maneuvers.random_batch` with friction
in ``mu_range`` (default [0.3, 1.0], every wheel, dry and after the wet
step), one draw of ``manoeuvres`` split into training and validation
sets; the robustness sets are drawn from other keys with mu outside that
range (default [0.15, 0.3] and [1.0, 1.2]), and the paper manoeuvre
(:func:`evjax.maneuvers.paper`) is one more set. Every key derives from
``seed``. Sets of one length are simulated in one
:func:`~evjax.simulate_batch` and estimated in one vmapped observer, so
the whole run compiles the simulator and the observer's forward pass once
per length and the training step once.

Units SI; frames and signs as in MODEL.md section 1.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from evjax import jit, maneuvers
from evjax.estimation.observer import (
    ObserverConfig,
    ObserverGains,
    default_gains,
    estimate,
    estimation_errors,
    save_gains,
)
from evjax.estimation.sensors import default_sensor_params, measure
from evjax.parallel import replicate, shard_batch
from evjax.params import default_params
from evjax.simulator import SimConfig, simulate_batch
from evjax.vehicle_file import with_tire_model
from identification.parameters import (
    ParameterProperties,
    bounded,
    check_inside,
    from_unconstrained,
    parse_free,
    positive,
    to_unconstrained,
)

#: The range of every gain of :class:`~evjax.estimation.observer.ObserverGains` (all
#: free here; :func:`gain_properties` freezes those not tuned): positive,
#: g = exp(theta), except ``k_gnss``, a share in [0, 1], g = sigmoid(theta).
GAIN_RANGES: dict[str, ParameterProperties] = {
    name: (bounded(0.0, 1.0) if name == "k_gnss" else positive()) for name in ObserverGains._fields
}

#: The gains tuned by default: the longitudinal gain schedule and the
#: lateral gain. Frozen by default: v_lat (acts below a few m/s, which the
#: random manoeuvres rarely reach), k_gnss (no GNSS in the default sensors)
#: and mu (the road's friction, not a gain).
DEFAULT_FREE = ("k_vx", "v_gate", "v_gate_rel", "a_gate", "ax_gate", "f_gate", "tau_wheel", "k_vy")

#: Friction range of the training and validation manoeuvres.
TRAIN_MU = (0.3, 1.0)

#: Robustness sets: friction outside the training range.
ROBUSTNESS_MU = (("mu_low", (0.15, 0.3)), ("mu_high", (1.0, 1.2)))

#: Signals of the before/after tables (those the gains can change).
TABLE_SIGNALS = ("vx", "vy", "sideslip", "slip_ratio", "slip_angle", "Fx", "Fy")

#: Measurement period [s] and simulation step [s].
SENSOR_DT = 0.01


class LossSpec(NamedTuple):
    """The static part of the loss (hashable): :class:`TuneConfig`'s loss
    fields, whose defaults are taken from these (``_LOSS``), so the two
    cannot drift apart."""

    w_vx: float = 1.0
    w_vy: float = 1.0
    w_force: float = 0.0
    force_scale: float = 1000.0
    reduction: str = "rmse"
    start: float = 0.5
    min_speed: float = 1.0
    checkpoint: bool = False

    @classmethod
    def of(cls, config: TuneConfig) -> LossSpec:
        return cls(**{f: getattr(config, f) for f in cls._fields})


_LOSS = LossSpec._field_defaults


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything a tuning run depends on (SI units; hashable).

    Attributes:
      manoeuvres: random manoeuvres drawn for training and validation (>= 2).
      validation_fraction: share of them kept for validation (at least one
        each way).
      duration: length of each random manoeuvre [s] (a multiple of 0.01 s).
      steps: largest number of optimiser updates (>= 1).
      seed: seed of every PRNG key (manoeuvres, sensor noise).
      free: names of the gains to tune (:data:`GAIN_RANGES`); the rest stay.
      mu_range: friction range of the training and validation manoeuvres.
      robustness: ``((name, (mu_lo, mu_hi)), ...)`` sets for the robustness
        report; () for none.
      robustness_manoeuvres: manoeuvres per robustness set; default the
        number of validation manoeuvres.
      paper_duration: length of the paper manoeuvre's set [s]; 0 for none.
      noise: sensor noise over the defaults [-].
      vx0_error: relative error of the observer's initial vx, + and -
        on alternate manoeuvres of every set (:func:`simulate_sets`), so
        that the tuned gains must still converge from a wrong start (the
        estimator's requirement: 20 % within 2 s); 0 for a correct start.
      learning_rate: peak Adam step, in the unconstrained parameters (so
        about a relative change of each gain per step).
      warmup_steps: linear warm-up of the learning rate (default
        min(10, steps // 10)); then a cosine decay to
        ``end_lr_fraction`` of the peak at ``steps``.
      end_lr_fraction: final learning rate over the peak.
      clip_norm: largest global norm of the gradient (clipped before Adam).
      patience, rel_tol: stop when the best training loss has improved by
        less than ``rel_tol`` (relative) over the last ``patience`` steps.
      w_vx, w_vy, w_force: loss weights (module docstring).
      force_scale: force unit of the force term [N].
      reduction: "rmse", "mse" or "pooled" (module docstring).
      start: samples before this time are left out of the loss and the
        tables [s].
      min_speed: force errors only where the true speed is at least this
        [m/s].
      eval_every: evaluate every set's loss every this many steps (for
        the loss plot); 0 for only before and after.
      checkpoint: rematerialise the observer's scan body in the backward
        pass (``ObserverConfig(checkpoint=True)``): less memory, slower.
      shard: split the batches over the visible devices
        (:func:`evjax.parallel.shard_batch`).
      dt: simulation step [s] (must divide 0.01 s).
    """

    manoeuvres: int = 32
    validation_fraction: float = 0.25
    duration: float = 4.0
    steps: int = 100
    seed: int = 0
    free: tuple = DEFAULT_FREE
    mu_range: tuple = TRAIN_MU
    robustness: tuple = ROBUSTNESS_MU
    robustness_manoeuvres: int | None = None
    paper_duration: float = 10.0
    noise: float = 1.0
    vx0_error: float = 0.2
    learning_rate: float = 0.05
    warmup_steps: int | None = None
    end_lr_fraction: float = 0.05
    clip_norm: float = 1.0
    patience: int = 25
    rel_tol: float = 1e-4
    w_vx: float = _LOSS["w_vx"]
    w_vy: float = _LOSS["w_vy"]
    w_force: float = _LOSS["w_force"]
    force_scale: float = _LOSS["force_scale"]
    reduction: str = _LOSS["reduction"]
    start: float = _LOSS["start"]
    min_speed: float = _LOSS["min_speed"]
    eval_every: int = 10
    checkpoint: bool = _LOSS["checkpoint"]
    shard: bool = True
    dt: float = 1e-3

    def __post_init__(self):
        object.__setattr__(self, "free", parse_free(self.free, GAIN_RANGES, noun="gain"))
        object.__setattr__(self, "mu_range", _mu_pair("mu_range", self.mu_range))
        rob = self.robustness.items() if isinstance(self.robustness, dict) else self.robustness
        try:
            rob = tuple((str(n), _mu_pair(f"robustness[{n!r}]", r)) for n, r in rob)
        except (TypeError, ValueError) as exc:
            if str(exc).startswith("robustness"):
                raise
            raise ValueError(
                f"robustness: expected (name, (mu_lo, mu_hi)) pairs, got {self.robustness!r}"
            ) from None
        names = [n for n, _ in rob]
        clash = [n for n in names if n in ("train", "validation", "paper") or names.count(n) > 1]
        if clash:
            raise ValueError(f"robustness: set name {clash[0]!r} is taken or repeated")
        object.__setattr__(self, "robustness", rob)
        if not (_is_int(self.manoeuvres) and self.manoeuvres >= 2):
            raise ValueError(
                f"manoeuvres: need at least 2 (one to train on, one to validate), got {self.manoeuvres!r}"
            )
        if not (isinstance(self.validation_fraction, (int, float)) and 0 < self.validation_fraction < 1):
            raise ValueError(f"validation_fraction: must be in (0, 1), got {self.validation_fraction!r}")
        if not (_is_int(self.steps) and self.steps >= 1):
            raise ValueError(f"steps: must be an int >= 1, got {self.steps!r}")
        if not _is_int(self.seed):
            raise ValueError(f"seed: must be an int, got {self.seed!r}")
        for name in ("duration", "learning_rate", "clip_norm", "force_scale", "noise", "dt"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
        for name in ("paper_duration", "start", "min_speed", "w_vx", "w_vy", "w_force", "rel_tol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
        if self.w_vx + self.w_vy + self.w_force <= 0:
            raise ValueError("w_vx: the loss weights w_vx, w_vy, w_force are all zero")
        if not (isinstance(self.vx0_error, (int, float)) and 0 <= self.vx0_error < 1):
            raise ValueError(f"vx0_error: must be in [0, 1), got {self.vx0_error!r}")
        if not 0 < self.end_lr_fraction <= 1:
            raise ValueError(f"end_lr_fraction: must be in (0, 1], got {self.end_lr_fraction!r}")
        for name in ("patience", "eval_every"):
            if not (_is_int(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name}: must be an int >= 0, got {getattr(self, name)!r}")
        if self.warmup_steps is not None and not (_is_int(self.warmup_steps) and self.warmup_steps >= 0):
            raise ValueError(f"warmup_steps: must be an int >= 0 or None, got {self.warmup_steps!r}")
        if self.robustness_manoeuvres is not None and not (
            _is_int(self.robustness_manoeuvres) and self.robustness_manoeuvres >= 1
        ):
            raise ValueError(
                f"robustness_manoeuvres: must be an int >= 1, got {self.robustness_manoeuvres!r}"
            )
        if self.reduction not in ("rmse", "mse", "pooled"):
            raise ValueError(f"reduction: expected 'rmse', 'mse' or 'pooled', got {self.reduction!r}")
        stride = round(SENSOR_DT / self.dt)
        if stride < 1 or abs(stride * self.dt - SENSOR_DT) > 1e-9:
            raise ValueError(f"dt: must divide the measurement period {SENSOR_DT:g} s, got {self.dt!r}")
        for name in ("duration", "paper_duration"):
            value = getattr(self, name)
            if abs(value / SENSOR_DT - round(value / SENSOR_DT)) > 1e-6:
                raise ValueError(f"{name}: must be a multiple of {SENSOR_DT:g} s, got {value!r}")
        if self.duration <= self.start + SENSOR_DT:
            raise ValueError(f"duration: {self.duration:g} s leaves nothing after start = {self.start:g} s")
        if self.paper_duration and self.paper_duration <= self.start + SENSOR_DT:
            raise ValueError(
                f"paper_duration: {self.paper_duration:g} s leaves nothing after start = {self.start:g} s"
            )

    @property
    def split(self) -> tuple[int, int]:
        """(training, validation) manoeuvre counts."""
        n_val = min(max(1, round(self.manoeuvres * self.validation_fraction)), self.manoeuvres - 1)
        return self.manoeuvres - n_val, n_val

    @property
    def warmup(self) -> int:
        return min(10, self.steps // 10) if self.warmup_steps is None else min(self.warmup_steps, self.steps)

    def schedule(self):
        """The learning rate per step (an optax schedule)."""
        return optax.warmup_cosine_decay_schedule(
            init_value=0.1 * self.learning_rate if self.warmup else self.learning_rate,
            peak_value=self.learning_rate,
            warmup_steps=self.warmup,
            decay_steps=max(self.steps, self.warmup + 1),
            end_value=self.end_lr_fraction * self.learning_rate,
        )


def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


def _mu_pair(name, value):
    try:
        lo, hi = (float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a pair (lo, hi), got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise ValueError(f"{name}: need finite 0 < lo <= hi, got {value!r}")
    return (lo, hi)


# ----------------------------------------------------------------------------
# Unconstrained parameters


def gain_properties(free) -> dict[str, ParameterProperties]:
    """The :class:`~identification.parameters.ParameterProperties` of every gain, by name.

    The gains named in ``free`` (a sequence or ``"k_vx,k_vy"``) are free,
    the others frozen; ranges from :data:`GAIN_RANGES`. The unconstrained
    theta of gains g is ``to_unconstrained(g._asdict(), gain_properties(free))``.

    Raises:
      ValueError: ``"free: ..."`` for an unknown or repeated name, or none.
    """
    free = parse_free(free, GAIN_RANGES, noun="gain")
    return {n: dataclasses.replace(p, free=n in free) for n, p in GAIN_RANGES.items()}


def check_gains(gains: ObserverGains, free) -> None:
    """Check that the free gains can be tuned: finite and inside their range.

    Raises:
      ValueError: ``"gains.NAME: must be > 0 to be tuned"`` (or ``in (0, 1)``
        for a share): on a bound the transform is flat and the gain could
        not move.
    """
    check_inside(gains._asdict(), gain_properties(free), name="gains", purpose="to be tuned")


def _gains(theta: dict, props: dict) -> ObserverGains:
    """The gains of theta (:func:`gain_properties`' transforms; frozen ones as they are)."""
    return ObserverGains(**from_unconstrained(theta, props))


# ----------------------------------------------------------------------------
# Data: simulated truth and measurements


class DataSet(NamedTuple):
    """Truth and measurements of a batch on the 100 Hz grid (leading axes (B, T)).

    Attributes:
      truth: :class:`~evjax.Trajectory`.
      meas: :class:`~evjax.estimation.log.Log`.
      vx0: (B,) the observer's initial vx [m/s], or None for its own
        start (the mean of R omega_i at t_0).
    """

    truth: object
    meas: object
    vx0: object = None


# Data are kept as host (numpy) arrays: slicing and stacking them costs no
# compiled kernels, and the jitted steps take them as they are.


def _cat(trees):
    if len(trees) == 1:
        return jax.tree_util.tree_map(np.asarray, trees[0])
    return jax.tree_util.tree_map(lambda *xs: np.concatenate([np.asarray(x) for x in xs], axis=0), *trees)


def _take(tree, lo, hi):
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[lo:hi], tree)


@functools.partial(jit, static_argnames=("dt_sim",))
def _measure_batch(noise_key, set_index, member_index, traj, sensors, dt_sim):
    fold = jax.random.fold_in
    keys = jax.vmap(lambda j, i: fold(fold(noise_key, j), i))(set_index, member_index)
    return jax.vmap(lambda k, t: measure(k, t, sensors, dt_sim=dt_sim))(keys, traj)


def simulate_sets(sets: dict, seed: int, *, noise: float = 1.0, drive: str = "lag", truth_params=None,
                  shard: bool = True, vx0_error: float = 0.0) -> dict:
    """Simulate and measure named batches of manoeuvres.

    Batches of one length are simulated together in one
    :func:`~evjax.simulate_batch` (Magic Formula tire, ``drive``) with
    output stride 0.01 s / dt and measured with the default sensors
    (noise times ``noise``); the noise of member i of the j-th set comes
    from ``fold_in(fold_in(fold_in(key(seed), 1), j), i)``.

    Args:
      sets: ``{name: Maneuver}`` with a leading batch axis each.
      seed: seed of the sensor noise.
      truth_params: the truth's car; default ``evjax.default_params("magic")``.
      vx0_error: the observer starts member i at the true vx(0) times
        1 + vx0_error (i even) or 1 - vx0_error (i odd); 0: at its own
        start (``DataSet.vx0`` None).

    Returns:
      ``{name: DataSet}``.
    """
    truth_params = default_params("magic") if truth_params is None else truth_params
    sensors = default_sensor_params().scale_noise(noise)
    noise_key = jax.random.fold_in(jax.random.PRNGKey(seed), 1)
    groups: dict = {}
    for j, (name, man) in enumerate(sets.items()):
        groups.setdefault((man.num_steps, man.dt, man.path.shape[1:]), []).append((j, name, man))
    out = {}
    for (_, dt, _), members in groups.items():
        stride = round(SENSOR_DT / dt)
        batch = _cat([m for _, _, m in members])
        traj = simulate_batch(truth_params, shard_batch(batch) if shard else batch,
                              SimConfig(drive=drive, output_stride=stride))
        set_index = np.concatenate([np.full(m.v0.shape[0], j, np.uint32) for j, _, m in members])
        member_index = np.concatenate([np.arange(m.v0.shape[0], dtype=np.uint32) for _, _, m in members])
        meas = _measure_batch(noise_key, set_index, member_index, traj, sensors, SENSOR_DT)
        lo = 0
        for _, name, m in members:
            hi = lo + m.v0.shape[0]
            truth = _take(traj, lo, hi)
            vx0 = None
            if vx0_error:
                sign = 1.0 - 2.0 * (np.arange(hi - lo) % 2)
                vx0 = (truth.vx[:, 0] * (1.0 + vx0_error * sign)).astype(truth.vx.dtype)
            out[name] = DataSet(truth=truth, meas=_take(meas, lo, hi), vx0=vx0)
            lo = hi
    return out


def tuning_sets(config: TuneConfig) -> tuple[dict, dict]:
    """The manoeuvres of a run: ``({name: Maneuver batch}, {name: description dict})``.

    Sets: "train" and "validation" (one draw of ``config.manoeuvres``
    from ``fold_in(key(seed), 0)`` with mu in ``config.mu_range``, split),
    the robustness sets (``fold_in(key(seed), 2 + j)``), and "paper".
    """
    key = jax.random.PRNGKey(config.seed)
    n_train, n_val = config.split
    n_rob = config.robustness_manoeuvres or n_val
    # Every draw has one size (then trimmed): one compiled random_batch for all.
    n_draw = max(config.manoeuvres, n_rob)

    def draw(j, mu, n):
        return _take(maneuvers.random_batch(jax.random.fold_in(key, j), n_draw, duration=config.duration,
                                            dt=config.dt, mu_range=mu), 0, n)

    pool = draw(0, config.mu_range, config.manoeuvres)
    sets = {"train": _take(pool, 0, n_train), "validation": _take(pool, n_train, config.manoeuvres)}
    info = {
        "train": dict(manoeuvres=n_train, duration=config.duration, mu_range=list(config.mu_range)),
        "validation": dict(manoeuvres=n_val, duration=config.duration, mu_range=list(config.mu_range)),
    }
    for j, (name, mu) in enumerate(config.robustness):
        sets[name] = draw(2 + j, mu, n_rob)
        info[name] = dict(manoeuvres=n_rob, duration=config.duration, mu_range=list(mu))
    if config.paper_duration:
        paper = maneuvers.paper(duration=config.paper_duration, dt=config.dt)
        sets["paper"] = jax.tree_util.tree_map(lambda a: np.asarray(a)[None], paper)
        info["paper"] = dict(manoeuvres=1, duration=config.paper_duration, mu_range=[0.9, 0.9])
    return sets, info


# ----------------------------------------------------------------------------
# The loss


_DEFAULT_SPEC = LossSpec()
_FORWARD_CONFIG = ObserverConfig()


def error_terms(est, truth, spec: LossSpec):
    """Per-manoeuvre mean squared errors ``(vx, vy, forces / force_scale^2)``, each (B,).

    Works on batched (B, T) or single (T,) estimates alike (then scalars).
    """
    dtype = jnp.result_type(est.vx)
    keep = (truth.time >= spec.start).astype(dtype)
    n = jnp.maximum(jnp.sum(keep, axis=-1), 1.0)
    mse_vx = jnp.sum(keep * (est.vx - truth.vx) ** 2, axis=-1) / n
    mse_vy = jnp.sum(keep * (est.vy - truth.vy) ** 2, axis=-1) / n
    if not spec.w_force:
        return mse_vx, mse_vy, jnp.zeros_like(mse_vx)
    fast = keep * (jnp.sqrt(truth.vx**2 + truth.vy**2) >= spec.min_speed).astype(dtype)
    per_sample = jnp.mean((est.Fx - truth.Fx) ** 2 + (est.Fy - truth.Fy) ** 2, axis=-1) / 2.0
    mse_f = jnp.sum(fast * per_sample, axis=-1) / jnp.maximum(jnp.sum(fast, axis=-1), 1.0)
    return mse_vx, mse_vy, mse_f / spec.force_scale**2


def loss_from_terms(terms, spec: LossSpec):
    """The loss (a scalar) from :func:`error_terms`: the mean over manoeuvres of L_i."""
    mse_vx, mse_vy, mse_f = terms
    if spec.reduction == "pooled":
        root = lambda m: jnp.sqrt(jnp.mean(m) + 1e-20)  # noqa: E731
        total = spec.w_vx * root(mse_vx) + spec.w_vy * root(mse_vy)
        if spec.w_force:
            total = total + spec.w_force * root(mse_f)
        return total
    if spec.reduction == "rmse":
        # The tiny floor keeps the derivative of sqrt finite at an exact 0.
        f = lambda m: jnp.sqrt(m + 1e-20)  # noqa: E731
    else:
        f = lambda m: m  # noqa: E731
    per_run = spec.w_vx * f(mse_vx) + spec.w_vy * f(mse_vy)
    if spec.w_force:
        per_run = per_run + spec.w_force * f(mse_f)
    return jnp.mean(per_run)


def batch_loss(params, gains: ObserverGains, data: DataSet, spec: LossSpec = _DEFAULT_SPEC):
    """The loss of ``gains`` on a batch: the observer vmapped over its manoeuvres.

    Differentiable with respect to ``gains`` (and ``params``); traceable.
    """
    config = ObserverConfig(checkpoint=spec.checkpoint)
    est = _vmapped_estimate(params, gains, data.meas, data.vx0, config)
    return loss_from_terms(error_terms(est, data.truth, spec), spec)


def make_loss(params, props: dict, data: DataSet, spec: LossSpec = _DEFAULT_SPEC) -> Callable:
    """The loss as a function of the unconstrained gains ``theta``.

    ``theta`` is a dict of every gain, ``to_unconstrained(gains._asdict(),
    props)`` with ``props`` from :func:`gain_properties`; the frozen gains
    are theta's own values and get a zero gradient.
    """

    def loss(theta):
        return batch_loss(params, _gains(theta, props), data, spec)

    return loss


def _clipped_adam_direction(clip_norm: float):
    # Adam's direction only: the (scheduled) step size is applied in the
    # step, from the host, so the compiled step does not depend on the
    # schedule or the number of steps.
    inner = optax.chain(optax.clip_by_global_norm(clip_norm), optax.scale_by_adam())
    return optax.apply_if_finite(inner, max_consecutive_errors=5)


@functools.partial(jit, static_argnames=("spec", "clip_norm", "free"))
def _train_step(theta, opt_state, lr, params, data, spec, clip_norm, free):
    props = gain_properties(free)
    loss, grads = jax.value_and_grad(lambda th: batch_loss(params, _gains(th, props), data, spec))(theta)
    updates, opt_state = _clipped_adam_direction(clip_norm).update(grads, opt_state, theta)
    theta = jax.tree_util.tree_map(lambda t, u: t - lr * u, theta, updates)
    gnorm = jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree_util.tree_leaves(grads)))
    return theta, opt_state, loss, gnorm


def _vmapped_estimate(params, gains, meas, vx0, config):
    if vx0 is None:
        return jax.vmap(lambda m: estimate(params, gains, m, config=config))(meas)
    return jax.vmap(lambda m, v: estimate(params, gains, m, config=config, vx0=v))(meas, vx0)


@functools.partial(jit, static_argnames=("config",))
def _forward(params, gains, meas, vx0, config):
    return _vmapped_estimate(params, gains, meas, vx0, config)


# ----------------------------------------------------------------------------
# Evaluation


def _gains_dict(gains: ObserverGains) -> dict:
    return {f: np.asarray(v).tolist() for f, v in zip(ObserverGains._fields, gains, strict=True)}


def _flat(tree):
    """(B, T, ...) -> (B T, ...): a batch as one long log (for estimation_errors)."""
    return jax.tree_util.tree_map(lambda a: np.asarray(a).reshape((-1,) + np.shape(a)[2:]), tree)


class _Pools:
    """The sets grouped by length, concatenated: one observer call per length."""

    def __init__(self, data: dict):
        groups: dict = {}
        for name, d in data.items():
            groups.setdefault(d.meas.time.shape[1], []).append(name)
        self.groups = []
        for names in groups.values():
            sizes = [data[n].meas.time.shape[0] for n in names]
            meas = _cat([data[n].meas for n in names])
            vx0 = None if data[names[0]].vx0 is None else _cat([data[n].vx0 for n in names])
            self.groups.append((names, sizes, meas, vx0))
        self.data = data

    def estimates(self, params, gains, config=_FORWARD_CONFIG) -> dict:
        out = {}
        for names, sizes, meas, vx0 in self.groups:
            est = _forward(params, gains, meas, vx0, config)
            lo = 0
            for name, size in zip(names, sizes, strict=True):
                out[name] = _take(est, lo, lo + size)
                lo += size
        return out


def evaluate_estimates(est, truth, spec: LossSpec) -> dict:
    """Errors of one set's estimates: ``dict(loss, errors, mean_run_rmse)``.

    ``errors`` is :func:`~evjax.estimation.observer.estimation_errors` of the set as
    one log (RMSE over every sample of every manoeuvre after
    ``spec.start``); ``mean_run_rmse`` the mean over manoeuvres of each
    manoeuvre's RMSE of vx and vy (the loss's own measure).
    """
    terms = error_terms(est, truth, spec)
    errors = estimation_errors(_flat(truth), _flat(est), start=spec.start, min_speed=spec.min_speed)
    return dict(
        loss=float(loss_from_terms(terms, spec)),
        errors=errors,
        mean_run_rmse=dict(vx=float(jnp.mean(jnp.sqrt(terms[0]))), vy=float(jnp.mean(jnp.sqrt(terms[1])))),
    )


# ----------------------------------------------------------------------------
# Tuning


@dataclasses.dataclass
class TuneResult:
    """The outcome of :func:`tune`.

    Attributes:
      gains: the tuned gains (lowest training loss); frozen gains are the
        initial arrays.
      initial_gains: the gains the run started from.
      config: the :class:`TuneConfig`.
      history: per step k = 0..K: ``step``, ``loss`` (training loss at the
        gains before update k), ``grad_norm``, ``lr``, ``elapsed`` [s]
        (since the start, after step k and its evaluation, if any),
        ``gains`` ({free name: value}); ``eval``: ``{set: [loss, ...]}`` at
        ``eval_steps``.
      best_step: the step whose gains are returned.
      stop_reason: why the loop ended.
      evaluation: ``{set: {"before": evaluate_estimates(...), "after": ...}}``.
      sets: ``{set: dict(manoeuvres, duration, mu_range)}``.
      timings: seconds: ``simulate``, ``first_step`` (includes compiling),
        ``train``, ``evaluate``, ``total``.
      data: ``{set: DataSet}``, the truth and measurements (pass to
        :func:`tune` again as ``data`` to skip the simulation).
    """

    gains: ObserverGains
    initial_gains: ObserverGains
    config: TuneConfig
    history: dict
    best_step: int
    stop_reason: str
    evaluation: dict
    sets: dict
    timings: dict
    data: dict | None = dataclasses.field(default=None, repr=False)

    def rmse(self, set_name: str, signal: str, which: str = "after") -> float:
        """Pooled RMSE of ``signal`` on a set, before or after tuning."""
        return self.evaluation[set_name][which]["errors"][signal]["rmse"]

    def change(self, set_name: str, signal: str) -> float:
        """Relative change of the pooled RMSE, (after - before) / before."""
        before = self.rmse(set_name, signal, "before")
        return (self.rmse(set_name, signal, "after") - before) / before

    def table_lines(self, set_name: str, signals=TABLE_SIGNALS) -> list[str]:
        """A before/after table of one set."""
        info = self.sets[set_name]
        ev = self.evaluation[set_name]
        head = (
            f"{set_name}: {info['manoeuvres']} manoeuvre(s) x {info['duration']:g} s, mu "
            f"{info['mu_range'][0]:g}-{info['mu_range'][1]:g}; RMSE after {self.config.start:g} s"
        )
        cols = f"{'signal':<12}{'unit':<6}{'before':>12}{'after':>12}{'change':>10}"
        lines = [head, cols, "-" * len(cols)]
        for s in signals:
            b, a = ev["before"]["errors"].get(s), ev["after"]["errors"].get(s)
            if b is None or a is None:
                continue
            ch = (a["rmse"] - b["rmse"]) / b["rmse"] if b["rmse"] > 0 else float("nan")
            lines.append(f"{s:<12}{b['unit']:<6}{b['rmse']:>12.4g}{a['rmse']:>12.4g}{100 * ch:>+9.1f}%")
        mb, ma = ev["before"]["mean_run_rmse"], ev["after"]["mean_run_rmse"]
        lines.append(
            f"mean per-manoeuvre RMSE: vx {mb['vx']:.4g} -> {ma['vx']:.4g} m/s, vy {mb['vy']:.4g} -> "
            f"{ma['vy']:.4g} m/s; loss {ev['before']['loss']:.4g} -> {ev['after']['loss']:.4g}"
        )
        return lines

    def gains_lines(self) -> list[str]:
        """The free gains before and after."""
        def cell(g):
            v = np.asarray(g)
            return f"{float(v):>12.4g}" if v.ndim == 0 else f"{np.array2string(v, precision=3):>12}"

        lines = [f"{'gain':<12}{'before':>12}{'after':>12}"]
        for name in self.config.free:
            before, after = cell(getattr(self.initial_gains, name)), cell(getattr(self.gains, name))
            lines.append(f"{name:<12}{before}{after}")
        return lines

    def to_json(self) -> dict:
        """A JSON-serialisable dict: config, gains, history, tables, timings."""
        gains = _gains_dict
        return dict(
            config=dataclasses.asdict(self.config),
            free=list(self.config.free),
            initial_gains=gains(self.initial_gains),
            gains=gains(self.gains),
            best_step=self.best_step,
            stop_reason=self.stop_reason,
            sets=self.sets,
            evaluation=self.evaluation,
            history=self.history,
            timings=self.timings,
        )


def _print_progress(line: str) -> None:
    import sys

    print(line, file=sys.stderr, flush=True)


def tune(config: TuneConfig = TuneConfig(), *, init: ObserverGains | None = None, params=None,
         progress: Callable[[str], None] | None = _print_progress, data: dict | None = None) -> TuneResult:
    """Tune the observer's free gains on simulated manoeuvres (module docstring).

    Args:
      config: the run's settings.
      init: starting gains; default :func:`~evjax.estimation.observer.default_gains`.
      params: the observer's model of the car; default ``evjax.default_params("dugoff")``.
        The truth is the same car with the Magic Formula tire
        (:func:`evjax.vehicle_file.with_tire_model`).
      progress: called with one line per step (step, loss, elapsed) and
        per evaluation; None for silence.
      data: ``{set: DataSet}`` from an earlier run's :func:`simulate_sets`
        with the same config (skips the simulation).

    Returns:
      :class:`TuneResult`.

    Raises:
      ValueError: a free initial gain outside its transform's range.
    """
    say = progress or (lambda line: None)
    t0 = time.perf_counter()
    base = default_gains() if init is None else init
    check_gains(base, config.free)
    props = gain_properties(config.free)
    theta = to_unconstrained(base._asdict(), props)
    params = default_params("dugoff") if params is None else params
    spec = LossSpec.of(config)
    sets, info = tuning_sets(config)
    if data is None:
        data = simulate_sets(sets, config.seed, noise=config.noise, shard=config.shard,
                             vx0_error=config.vx0_error, truth_params=with_tire_model(params, "magic"))
        jax.block_until_ready(data)
    t_sim = time.perf_counter() - t0
    n_train, n_val = config.split
    say(
        f"tune: {n_train} training + {n_val} validation manoeuvres x {config.duration:g} s (mu "
        f"{config.mu_range[0]:g}-{config.mu_range[1]:g}), simulated and measured in {t_sim:.1f} s; "
        f"free: {', '.join(config.free)}"
    )
    train = data["train"]
    opt_state = _clipped_adam_direction(config.clip_norm).init(theta)
    if config.shard:
        train = shard_batch(train)
        # What every device shares, placed on all of them: the step's outputs
        # come back so, and a first call on one device compiled the step twice.
        theta, opt_state, base, params = replicate((theta, opt_state, base, params))
    pools = _Pools(data)
    schedule = config.schedule()
    dtype = jnp.result_type(base.k_vx)

    def eval_all(gains):
        est = pools.estimates(params, gains)
        return {name: evaluate_estimates(est[name], data[name].truth, spec) for name in data}

    history = dict(step=[], loss=[], grad_norm=[], lr=[], elapsed=[], gains={n: [] for n in config.free},
                   eval_steps=[], eval={name: [] for name in data})
    best = (math.inf, 0, theta)
    last_check, best_at_check = 0, math.inf
    stop_reason = f"max steps ({config.steps})"
    t_train0 = time.perf_counter()
    t_first = None
    bad = 0
    for k in range(config.steps + 1):
        lr = float(schedule(min(k, config.steps - 1)))
        new_theta, opt_state, loss, gnorm = _train_step(
            theta, opt_state, jnp.asarray(lr, dtype), params, train, spec, config.clip_norm, config.free
        )
        loss, gnorm = float(loss), float(gnorm)
        if t_first is None:
            t_first = time.perf_counter() - t_train0
        history["step"].append(k)
        history["loss"].append(loss)
        history["grad_norm"].append(gnorm)
        history["lr"].append(lr if k < config.steps else 0.0)
        current = _gains(theta, props)
        for n in config.free:
            history["gains"][n].append(np.asarray(getattr(current, n)).tolist())
        if config.eval_every and k % config.eval_every == 0 and k < config.steps:
            ev = eval_all(current)
            history["eval_steps"].append(k)
            for name, e in ev.items():
                history["eval"][name].append(e["loss"])
            extra = f", validation loss {ev['validation']['loss']:.5g}"
        else:
            extra = ""
        # After the evaluation: its first call compiles, and that belongs to step 0's line.
        elapsed = time.perf_counter() - t0
        history["elapsed"].append(elapsed)
        if math.isfinite(loss):
            bad = 0
            if loss < best[0]:
                best = (loss, k, theta)
        else:
            bad += 1
        say(
            f"tune: step {k}/{config.steps}, loss {loss:.5g} (best {best[0]:.5g} at {best[1]}), |grad| "
            f"{gnorm:.3g}, lr {lr:.3g}, elapsed {elapsed:.1f} s{extra}"
            + (" (first step, includes compilation)" if k == 0 else "")
        )
        if k == config.steps:
            break
        if bad >= 5:
            stop_reason = "non-finite loss 5 steps in a row"
            break
        # Plateau: the best loss improved by less than rel_tol over the last `patience` steps.
        if config.patience and k - last_check >= config.patience:
            if best[0] > best_at_check * (1.0 - config.rel_tol):
                stop_reason = (
                    f"plateau: best loss improved by less than {config.rel_tol:g} in {config.patience} steps"
                )
                break
            last_check, best_at_check = k, best[0]
        theta = new_theta
    t_train = time.perf_counter() - t_train0
    if not math.isfinite(best[0]):
        raise FloatingPointError("tune: the training loss was never finite; check the initial gains")
    tuned = from_unconstrained(best[2], props)
    # Gains as concrete arrays of the base's dtype (frozen ones are base's own).
    gains = base._replace(**{n: jnp.asarray(tuned[n], dtype) for n in config.free})

    te = time.perf_counter()
    before, after = eval_all(base), eval_all(gains)
    evaluation = {name: dict(before=before[name], after=after[name]) for name in data}
    t_eval = time.perf_counter() - te
    return TuneResult(
        gains=gains, initial_gains=base, config=config, history=history, best_step=best[1],
        stop_reason=stop_reason, evaluation=evaluation, sets=info,
        timings=dict(simulate=t_sim, first_step=t_first, train=t_train, evaluate=t_eval,
                     total=time.perf_counter() - t0),
        data=data,
    )


# ----------------------------------------------------------------------------
# Outputs


def plot_history(result: TuneResult, path: str) -> str:
    """Loss against step (training, and every evaluated set) and the free gains over their start."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    h = result.history
    fig = Figure(figsize=(10.0, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    ax1.plot(h["step"], h["loss"], "-", color="C0", label="training")
    for i, (name, values) in enumerate(h["eval"].items()):
        if values and name != "train":
            ax1.plot(h["eval_steps"], values, "o--", ms=3, color=f"C{i + 1}", label=name)
    ax1.axvline(result.best_step, color="0.6", lw=0.8, ls=":")
    ax1.set_yscale("log")
    ax1.set_xlabel("step")
    ax1.set_ylabel(f"loss ({result.config.reduction} of vx, vy) [m/s]")
    ax1.set_title("loss")
    ax1.legend(fontsize=8)
    for i, name in enumerate(result.config.free):
        g = np.asarray(h["gains"][name], np.float64)
        ax2.plot(h["step"], g / g[0], color=f"C{i % 10}", label=name)
    ax2.set_yscale("log")
    ax2.set_xlabel("step")
    ax2.set_ylabel("gain / initial gain [-]")
    ax2.set_title("free gains")
    ax2.legend(fontsize=8, ncol=2)
    fig.suptitle(f"evjax tune: {result.config.split[0]} training manoeuvres, stop: {result.stop_reason}",
                 fontsize=10)
    fig.savefig(path, dpi=110)
    return path


def gains_meta(result: TuneResult) -> dict:
    """The ``meta`` of a tuned gains file: how the gains were obtained."""
    c = result.config
    n_train, n_val = c.split
    return dict(
        obtained_by="evjax tune (identification.tuning.tune)",
        method=(
            f"Adam (optax) on the unconstrained parameters of the free gains (log; logit for k_gnss), "
            f"peak learning rate {c.learning_rate:g}, warm-up cosine schedule, gradient clipped at global "
            f"norm {c.clip_norm:g}; loss: mean over manoeuvres of {c.w_vx:g} {c.reduction}(vx) + "
            f"{c.w_vy:g} {c.reduction}(vy)" + (f" + {c.w_force:g} {c.reduction}(F) / {c.force_scale:g} N"
                                               if c.w_force else "")
            + f" after {c.start:g} s"
        ),
        data=(
            f"{n_train} training random manoeuvres x {c.duration:g} s, "
            f"mu {c.mu_range[0]:g}-{c.mu_range[1]:g}, "
            f"seed {c.seed}; truth: Magic Formula tire, lag drive, dt {c.dt:g} s; "
            f"default sensors x {c.noise:g} "
            f"at 100 Hz; observer: Dugoff model, initial vx off by +-{100 * c.vx0_error:g} %"
        ),
        free=list(c.free),
        steps_run=len(result.history["step"]) - 1,
        best_step=result.best_step,
        stop_reason=result.stop_reason,
        initial_gains=_gains_dict(result.initial_gains),
        validation_vy_rmse=dict(before=result.rmse("validation", "vy", "before"),
                                after=result.rmse("validation", "vy", "after"), validation_manoeuvres=n_val),
        config=dataclasses.asdict(c),
    )


def write_outputs(result: TuneResult, out_dir, *, meta: dict | None = None) -> list[str]:
    """Write ``gains.json`` (:func:`~evjax.estimation.observer.save_gains`), ``tune.json``
    (with the entries of ``meta`` added) and ``loss.png``."""
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    files = [save_gains(os.path.join(out_dir, "gains.json"), result.gains, meta=gains_meta(result))]
    path = os.path.join(out_dir, "tune.json")
    with open(path, "w") as fh:
        json.dump(result.to_json() | (meta or {}), fh, indent=2, default=str)
    files.append(path)
    files.append(plot_history(result, os.path.join(out_dir, "loss.png")))
    return files


def report_lines(result: TuneResult, sets=None) -> list[str]:
    """The before/after tables of ``sets`` (default: validation, paper, then the robustness sets)."""
    if sets is None:
        sets = ["validation", "paper"] + [n for n, _ in result.config.robustness]
    lines = []
    for name in sets:
        if name in result.evaluation:
            lines += result.table_lines(name) + [""]
    lines += ["free gains:"] + result.gains_lines()
    t = result.timings
    lines.append(
        f"stopped after {len(result.history['step']) - 1} steps ({result.stop_reason}); gains of step "
        f"{result.best_step}; simulate {t['simulate']:.1f} s, first step {t['first_step']:.1f} s "
        f"(compilation), training {t['train']:.1f} s, total {t['total']:.1f} s"
    )
    return lines


def run(config: TuneConfig, out_dir, *, init: ObserverGains | None = None, params=None, meta=None,
        log=print, progress=_print_progress) -> dict:
    """Tune, print the tables, write the outputs (the body of ``evjax tune``).

    Returns:
      ``dict(result=TuneResult, files=[...])``.
    """
    result = tune(config, init=init, params=params, progress=progress)
    for line in report_lines(result):
        log(line)
    files = write_outputs(result, out_dir, meta=meta)
    return dict(result=result, files=files)
