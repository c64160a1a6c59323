"""How far the logs of a fit drive the tires: the excitation summary.

A parameter is only identified by a log that exercises it: the friction
coefficient by samples near the friction limit, the slip stiffnesses by
slip that is measurably non-zero, the Magic Formula's shape and curvature
factors by slip past the peak. The summary says what a fit's logs reached,
so that a fitted value can be read against it.

* Friction use, per sample, from the logged body accelerations at the CG:

      u = sqrt(ax^2 + ay^2) / (mu g),

  with mu the fit's road friction (fitted or held) and g the vehicle's.
  On a level road without aerodynamic load, m |a| is the magnitude of the
  sum of the tire forces and m g the sum of the loads, so u is the share
  of the available friction the whole car uses: the busiest tire uses at
  least as much (u is the load-weighted mean of the tires' uses only when
  all forces point the same way). The summary gives the share of the
  samples (of all logs, where both ax and ay are valid) with u > 0.5 and
  u > 0.8, and the largest u. The logged accelerations carry the sensor's
  noise and bias (0.05 m/s^2 for the default sensors, 0.6 % of mu g at
  mu = 0.8), so the shares are good to about that much of u.
  A log that drives and brakes single wheels to their limit (the
  example log) uses each of those tires fully while the car's u stays
  low, so the summary also gives the tires' own use, from the model:
* Per axle, from the fitted model's prediction (the fit's segments, at the
  fitted values and per-segment starting velocities;
  :meth:`identification.fit.Problem.predict`), over the samples of the
  segments and the two wheels of the axle: the smallest and largest slip
  ratio lambda [-] and slip angle alpha [rad], and the share of samples
  (wheel-samples) whose tire friction use sqrt(Fx^2 + Fy^2) / (mu Fz)
  exceeds 0.5 and 0.8. The lateral-only fit's tires roll freely
  (lambda = 0).

Frames and signs: MODEL.md sections 1 and 4 (lambda > 0 driving, alpha > 0
when the contact patch slides to the right). Units SI.
"""

from __future__ import annotations

import math

import numpy as np

#: Friction-use thresholds of the summary [-].
THRESHOLDS = (0.5, 0.8)
_AXLES = (("front", (0, 1)), ("rear", (2, 3)))


def friction_use(ax, ay, mu: float, g: float) -> np.ndarray:
    """Per-sample friction use u = sqrt(ax^2 + ay^2) / (mu g) [-] (module docstring).

    Args:
      ax, ay: (T,) body-frame accelerations at the CG [m/s^2].
      mu: road friction [-].
      g: gravity [m/s^2].
    """
    ax, ay = np.asarray(ax, np.float64), np.asarray(ay, np.float64)
    return np.hypot(ax, ay) / (float(mu) * float(g))


def friction_use_summary(logs, mu: float, g: float) -> dict:
    """The friction-use part of :func:`excitation`, from the logs alone.

    Args:
      logs: :class:`~evjax.estimation.log.Log` s (their ax, ay; samples
        where either is invalid are left out).
      mu: road friction [-].
      g: gravity [m/s^2].

    Returns:
      ``dict(above_0.5=share, above_0.8=share, max=u, samples=count, mu=mu,
      g=g)``, shares in [0, 1]; NaN without a valid sample.
    """
    uses = []
    for log in logs:
        ax, ay = np.asarray(log.ax, np.float64), np.asarray(log.ay, np.float64)
        ok = log.valid_mask("ax") & log.valid_mask("ay") & np.isfinite(ax) & np.isfinite(ay)
        uses.append(friction_use(ax[ok], ay[ok], mu, g))
    u = np.concatenate(uses) if uses else np.zeros(0)
    share = {f"above_{t:g}": float(np.mean(u > t)) if u.size else math.nan for t in THRESHOLDS}
    return dict(share, max=float(np.max(u)) if u.size else math.nan, samples=int(u.size), mu=float(mu),
                g=float(g))


def excitation(problem, values, q, mu: float) -> dict:
    """The excitation summary of a fit's logs (module docstring), JSON-ready.

    Args:
      problem: the fit's :class:`identification.fit.Problem`.
      values: (p,) the free parameters' values (physical units).
      q: (N, n_nuis) the per-segment starting velocities, or None (their
        starting guesses).
      mu: the fit's road friction (fitted or held) [-].

    Returns:
      ``dict(friction_use=dict(above_0.5=share, above_0.8=share, max=u,
      samples=count, mu=mu, g=g), tire_friction_use=dict(front=dict(
      above_0.5=share, above_0.8=share), rear=...), slip_ratio=dict(
      front=[lo, hi], rear=[lo, hi]), slip_angle=dict(front=[lo, hi],
      rear=[lo, hi]))``;
      shares in [0, 1], slip ratios [-], slip angles [rad]; NaN where no
      sample is valid.
    """
    use = friction_use_summary(problem.logs, mu, float(problem.base.vehicle.g))
    pred = problem.predict(values, q, signals=("slip_ratio", "slip_angle", "friction_use"))
    out = dict(friction_use=use, tire_friction_use={})
    for s in ("slip_ratio", "slip_angle", "friction_use"):
        x = np.concatenate([p[s] for p in pred], axis=0)  # (T, 4), NaN outside the segments
        for axle, wheels in _AXLES:
            v = x[:, wheels]
            v = v[np.isfinite(v)]
            if s == "friction_use":
                out["tire_friction_use"][axle] = {
                    f"above_{t:g}": float(np.mean(v > t)) if v.size else math.nan for t in THRESHOLDS}
            else:
                out.setdefault(s, {})[axle] = [float(v.min()), float(v.max())] if v.size else [math.nan] * 2
    return out


def excitation_lines(summary: dict) -> list[str]:
    """The summary of :func:`excitation` as lines of text (slip angles in degrees)."""
    use = summary["friction_use"]
    shares = ", ".join(f"{100 * use[f'above_{t:g}']:.1f} % above {100 * t:g} %" for t in THRESHOLDS)
    lines = [f"friction use |a| / (mu g) (logged ax, ay; mu {use['mu']:.4g}): {shares} of {use['samples']} "
             f"samples, max {100 * use['max']:.0f} %"]
    for axle, _ in _AXLES:
        lo, hi = summary["slip_ratio"][axle]
        alo, ahi = (math.degrees(a) for a in summary["slip_angle"][axle])
        tire = summary["tire_friction_use"][axle]
        tires = ", ".join(f"{100 * tire[f'above_{t:g}']:.1f} % above {100 * t:g} %" for t in THRESHOLDS)
        lines.append(f"{axle} axle (fitted model): slip ratio {lo:.3g} to {hi:.3g}, slip angle "
                     f"{alo:.2f} to {ahi:.2f} deg; tire friction use {tires}")
    return lines
