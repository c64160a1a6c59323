"""PNG figures of estimates against the simulated truth (the paper's figures 3-9).

Same conventions as :mod:`evjax.plotting` (headless Agg canvas, no pyplot,
matplotlib imported lazily; SI units on the axes; ISO 8855 signs, steer > 0
turns left; wheels FL, FR, RL, RR).
"""

from __future__ import annotations

import os

import numpy as np

from evjax.io import WHEELS
from evjax.plotting import figure, save_figure

#: The paper's figures 3-9: (file, title, signal, unit, per wheel).
PAPER_FIGURES = (
    ("fig3_steering.png", "Fig. 3: front road-wheel steer angle", "steer", "rad", False),
    ("fig4_vx.png", "Fig. 4: longitudinal speed vx", "vx", "m/s", False),
    ("fig5_vy.png", "Fig. 5: lateral speed vy", "vy", "m/s", False),
    ("fig6_slip_ratio.png", "Fig. 6: slip ratios", "slip_ratio", "-", True),
    ("fig7_slip_angle.png", "Fig. 7: tire sideslip (slip) angles", "slip_angle", "rad", True),
    ("fig8_Fx.png", "Fig. 8: longitudinal tire forces", "Fx", "N", True),
    ("fig9_Fy.png", "Fig. 9: lateral tire forces", "Fy", "N", True),
)

_STYLES = ("C1", "C2", "C3", "C4")


def plot_estimates(out_dir, *, estimates: dict, truth=None, meas=None, title: str | None = None) -> list[str]:
    """The paper's figures 3-9 (simulated against estimated) and the wheel gains.

    Args:
      out_dir: folder, created if missing.
      estimates: ``{label: Estimates}`` (e.g. ``{"observer": ..., "EKF": ...}``).
      truth: a trajectory on the estimates' grid (or None: estimates only).
      meas: the :class:`~evjax.estimation.log.Log` (the measured steer in
        figure 3).
      title: optional title prefix.

    Returns:
      The paths written: the files of :data:`PAPER_FIGURES`, then
      ``gains.png`` where an estimate has wheel gains.
    """
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    paths: list[str] = []
    sub = lambda s: f"{title}: {s}" if title else s  # noqa: E731
    first = next(iter(estimates.values()))
    t = np.asarray(first.time)
    for fname, text, name, unit, wheels in PAPER_FIGURES:
        if wheels:
            fig, axes = figure(2, 2, figsize=(10.0, 6.5))
            axes = axes.ravel()
        else:
            fig, axes = figure(figsize=(8.0, 4.5))
            axes = axes.ravel()
        for w, axis in enumerate(axes):
            pick = (lambda a, w=w: np.asarray(a)[:, w]) if wheels else (lambda a: np.asarray(a))
            if truth is not None:
                axis.plot(np.asarray(truth.time), pick(getattr(truth, name)), "k", lw=1.4, label="simulated",
                          zorder=3)
            if name == "steer":
                if meas is not None:
                    axis.plot(np.asarray(meas.time), np.asarray(meas.steer), "C0", lw=0.9, label="measured")
            else:
                for (label, est), color in zip(estimates.items(), _STYLES, strict=False):
                    axis.plot(t, pick(getattr(est, name)), color=color, lw=0.9, label=label)
                    if name == "Fx" and est.Fx_wheel is not None:
                        axis.plot(t, pick(est.Fx_wheel), color=color, lw=0.9, ls=":",
                                  label=f"{label} (wheel equation)")
            axis.set_ylabel(f"{name} [{unit}]")
            axis.set_xlabel("time [s]")
            if wheels:
                axis.set_title(WHEELS[w])
            axis.grid(True, alpha=0.3)
        axes[0].legend(fontsize=8)
        save_figure(fig, out_dir, fname, sub(text), paths)
    gains = {k: e.gain for k, e in estimates.items() if e.gain is not None}
    if gains:
        fig, axes = figure(figsize=(8.0, 4.5))
        axis = axes[0, 0]
        for label, g in gains.items():
            for w, style in enumerate(("-", "--", "-.", ":")):
                axis.plot(t, np.asarray(g)[:, w], style, label=f"{label} K_{WHEELS[w]}")
        axis.set_xlabel("time [s]")
        axis.set_ylabel("wheel gain K_i [1/s]")
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize=8, ncols=2)
        save_figure(fig, out_dir, "gains.png", sub("longitudinal observer's wheel gains"), paths)
    return paths


def plot_sideslip(out_dir, time, beta_true, estimates: dict, *, title: str | None = None,
                  name: str = "sideslip.png", window: tuple[float, float] | None = None) -> list[str]:
    """Sideslip angle at the CG: measured (``beta_true``) against estimates, and their errors, in degrees.

    Args:
      out_dir: folder, created if missing.
      time: (T,) [s].
      beta_true: (T,) reference sideslip [rad].
      estimates: ``{label: (T,) sideslip [rad]}``.
      title: optional title.
      name: file name.
      window: optional (t0, t1) [s] to plot only that span.

    Returns:
      The path written, in a list.
    """
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    paths: list[str] = []
    t = np.asarray(time, np.float64)
    keep = np.ones(t.shape, bool) if window is None else (t >= window[0]) & (t <= window[1])
    ref = np.rad2deg(np.asarray(beta_true, np.float64))
    fig, axes = figure(2, 1, figsize=(11.0, 6.5))
    top, bottom = axes[0, 0], axes[1, 0]
    top.plot(t[keep], ref[keep], "k", lw=1.4, label="measured (INS)")
    for (label, beta), color in zip(estimates.items(), _STYLES, strict=False):
        b = np.rad2deg(np.asarray(beta, np.float64))
        rmse = float(np.sqrt(np.mean((b - ref)[keep] ** 2)))
        top.plot(t[keep], b[keep], color=color, lw=0.8, label=f"{label} (RMSE {rmse:.2f} deg)")
        bottom.plot(t[keep], (b - ref)[keep], color=color, lw=0.8, label=label)
    top.set_ylabel("sideslip beta [deg]")
    bottom.set_ylabel("estimate - measured [deg]")
    for axis in (top, bottom):
        axis.set_xlabel("time [s]")
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize=8)
    save_figure(fig, out_dir, name, title, paths)
    return paths
