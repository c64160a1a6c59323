"""PNG plots of simulated trajectories and of batch statistics.

matplotlib is imported lazily, inside the plotting functions, and only its
object-oriented API with the Agg canvas is used: no pyplot, no display, no
change to matplotlib's global backend, so importing evjax stays cheap and
works on headless machines.

Units on the axes are SI, as in the trajectory (MODEL.md section 1: ISO
8855 body frame at the CG, steer > 0 turns left; wheels FL, FR, RL, RR).
"""

from __future__ import annotations

import os

import numpy as np

from evjax.io import FIELD_UNITS, WHEELS, trajectory_arrays
from evjax.summary import SLIP_ANGLE_LIMIT, SLIP_RATIO_LIMIT  # noqa: F401 (the thresholds live there)

_WHEEL_STYLE = dict(FL="-", FR="--", RL="-.", RR=":")

_PER_WHEEL_TITLES = {
    "slip_ratio": "Slip ratio",
    "slip_angle": "Slip angle",
    "Fx": "Longitudinal tyre force",
    "Fy": "Lateral tyre force",
    "Fz": "Vertical load",
    "torque": "Drive torque at the wheel",
    "wheel_speed": "Wheel speed",
    "mu": "Road friction coefficient",
}


def figure(nrows=1, ncols=1, *, figsize=(8.0, 4.5)):
    """A headless figure on the Agg canvas (no pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _label(name: str, text: str | None = None) -> str:
    return f"{text or name} [{FIELD_UNITS[name]}]"


def save_figure(fig, out_dir: str, name: str, title: str | None, paths: list[str]) -> None:
    if title:
        fig.suptitle(title)
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=110)
    paths.append(path)


def plot_trajectory(traj, out_dir, *, title: str | None = None) -> list[str]:
    """Plot the main signals of one run as PNG files in ``out_dir``.

    Files: ``path.png`` (X-Y, equal axes), ``velocity.png`` (vx, vy),
    ``yaw_rate_steer.png``, ``acceleration.png`` (ax, ay), and one file per
    per-wheel signal with the four wheels FL/FR/RL/RR: ``slip_ratio.png``,
    ``slip_angle.png``, ``Fx.png``, ``Fy.png``, ``Fz.png``, ``torque.png``,
    ``wheel_speed.png``, ``mu.png``.

    Args:
      traj: a single-run :class:`~evjax.trajectory.Trajectory` or a mapping of
        its fields (:func:`evjax.io.load_npz`).
      out_dir: folder, created if missing.
      title: optional title prefix for every figure (e.g. the manoeuvre).

    Returns:
      The paths written, in the order above.

    Raises:
      ValueError: for a batched trajectory (use :func:`plot_batch_summary`).
    """
    a = trajectory_arrays(traj)
    if a["time"].ndim != 1:
        raise ValueError(
            f"traj: plot_trajectory plots a single run, got leading axes {a['time'].shape}; "
            "use plot_batch_summary"
        )
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    t = a["time"]
    paths: list[str] = []
    sub = lambda s: f"{title}: {s}" if title else s  # noqa: E731

    fig, ax = figure(figsize=(7.0, 6.0))
    ax = ax[0, 0]
    ax.plot(a["X"], a["Y"], label="CG path")
    ax.plot(a["X"][:1], a["Y"][:1], "o", label="start")
    ax.set_xlabel(_label("X", "X (earth)"))
    ax.set_ylabel(_label("Y", "Y (earth)"))
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend()
    save_figure(fig, out_dir, "path.png", sub("path"), paths)

    fig, ax = figure(2, 1, figsize=(8.0, 6.0))
    for i, (name, text) in enumerate([("vx", "longitudinal speed vx"), ("vy", "lateral speed vy")]):
        ax[i, 0].plot(t, a[name], label=name)
        ax[i, 0].set_ylabel(_label(name, text))
        ax[i, 0].grid(True, alpha=0.3)
        ax[i, 0].legend()
    ax[1, 0].set_xlabel(_label("time"))
    save_figure(fig, out_dir, "velocity.png", sub("body-frame velocity"), paths)

    fig, ax = figure(2, 1, figsize=(8.0, 6.0))
    ax[0, 0].plot(t, a["yaw_rate"], label="yaw rate r")
    ax[0, 0].set_ylabel(_label("yaw_rate", "yaw rate"))
    ax[1, 0].plot(t, a["steer"], color="C1", label="front road-wheel angle")
    ax[1, 0].set_ylabel(_label("steer", "steer"))
    for axis in ax[:, 0]:
        axis.grid(True, alpha=0.3)
        axis.legend()
    ax[1, 0].set_xlabel(_label("time"))
    save_figure(fig, out_dir, "yaw_rate_steer.png", sub("yaw rate and steer"), paths)

    fig, ax = figure(2, 1, figsize=(8.0, 6.0))
    for i, (name, text) in enumerate([("ax", "longitudinal acc. ax"), ("ay", "lateral acc. ay")]):
        ax[i, 0].plot(t, a[name], label=name)
        ax[i, 0].set_ylabel(_label(name, text))
        ax[i, 0].grid(True, alpha=0.3)
        ax[i, 0].legend()
    ax[1, 0].set_xlabel(_label("time"))
    save_figure(fig, out_dir, "acceleration.png", sub("body-frame acceleration at the CG"), paths)

    for name, text in _PER_WHEEL_TITLES.items():
        fig, ax = figure()
        ax = ax[0, 0]
        for i, w in enumerate(WHEELS):
            ax.plot(t, a[name][:, i], _WHEEL_STYLE[w], label=w)
        ax.set_xlabel(_label("time"))
        ax.set_ylabel(_label(name, text.lower()))
        ax.grid(True, alpha=0.3)
        ax.legend(ncols=4)
        save_figure(fig, out_dir, f"{name}.png", sub(text), paths)
    return paths


def batch_summary(traj) -> dict[str, np.ndarray]:
    """Per-run statistics of a batch of trajectories.

    Args:
      traj: a batched :class:`~evjax.trajectory.Trajectory` (leading axes
        (B, T)) or a mapping of its fields.

    Returns:
      A dict of (B,) arrays:
        ``peak_abs_ay``: max_t |ay| [m/s^2];
        ``peak_abs_ax``: max_t |ax| [m/s^2];
        ``max_abs_slip_ratio``: max over t and wheels of |slip ratio| [-];
        ``max_abs_slip_angle``: max over t and wheels of |slip angle| [rad];
        ``final_speed``: sqrt(vx^2 + vy^2) at the last sample [m/s];
        ``reached_limit``: bool, any wheel past :data:`SLIP_RATIO_LIMIT` or
        :data:`SLIP_ANGLE_LIMIT` at any sample;
        ``finite``: bool, every value of the run is finite.
      Statistics of a non-finite run are NaN (``reached_limit`` False).

    Raises:
      ValueError: for a single run.
    """
    a = trajectory_arrays(traj)
    if a["time"].ndim != 2:
        raise ValueError(f"traj: batch_summary expects leading axes (B, T), got {a['time'].shape}")
    b = a["time"].shape[0]
    finite = np.ones(b, bool)
    for v in a.values():
        finite &= np.isfinite(v.reshape(b, -1)).all(axis=1)

    def peak(x):
        out = np.abs(x.reshape(b, -1)).max(axis=1).astype(np.float64)
        return np.where(finite, out, np.nan)

    speed = np.hypot(a["vx"][:, -1].astype(np.float64), a["vy"][:, -1].astype(np.float64))
    out = dict(
        peak_abs_ay=peak(a["ay"]),
        peak_abs_ax=peak(a["ax"]),
        max_abs_slip_ratio=peak(a["slip_ratio"]),
        max_abs_slip_angle=peak(a["slip_angle"]),
        final_speed=np.where(finite, speed, np.nan),
    )
    out["reached_limit"] = finite & (
        (out["max_abs_slip_ratio"] > SLIP_RATIO_LIMIT) | (out["max_abs_slip_angle"] > SLIP_ANGLE_LIMIT)
    )
    out["finite"] = finite
    return out


_HISTOGRAMS = (
    ("peak_abs_ay", "peak |ay| [m/s^2]", None),
    ("max_abs_slip_ratio", "max |slip ratio| [-]", SLIP_RATIO_LIMIT),
    ("final_speed", "final speed [m/s]", None),
    ("max_abs_slip_angle", "max |slip angle| [rad]", SLIP_ANGLE_LIMIT),
)


def plot_batch_summary(batch, out_dir, *, title: str | None = None, max_paths: int = 50) -> list[str]:
    """Histograms of per-run statistics over a batch, as PNG files.

    Files: ``batch_histograms.png`` (peak |ay|, max |slip ratio|, final
    speed, max |slip angle|; the friction-limit thresholds of
    :func:`batch_summary` drawn as dashed lines) and, when a trajectory is
    given, ``batch_paths.png`` (the X-Y paths of the first ``max_paths``
    runs).

    Args:
      batch: a batched :class:`~evjax.trajectory.Trajectory`, a mapping of its
        fields, or the dict returned by :func:`batch_summary`.
      out_dir: folder, created if missing.
      title: optional title prefix.
      max_paths: how many paths to overlay in ``batch_paths.png``.

    Returns:
      The paths written.
    """
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    is_summary = isinstance(batch, dict) and all(k in batch for k, _, _ in _HISTOGRAMS)
    summary = batch if is_summary else batch_summary(batch)
    paths: list[str] = []
    sub = lambda s: f"{title}: {s}" if title else s  # noqa: E731
    n = len(np.asarray(summary["final_speed"]))

    fig, axes = figure(2, 2, figsize=(10.0, 7.0))
    for axis, (key, label, limit) in zip(axes.ravel(), _HISTOGRAMS, strict=True):
        x = np.asarray(summary[key], dtype=np.float64)
        x = x[np.isfinite(x)]
        axis.hist(x, bins=min(40, max(5, int(np.sqrt(max(len(x), 1))) * 2)), color="C0", alpha=0.8)
        if limit is not None:
            axis.axvline(limit, color="C3", ls="--", label=f"friction-limit threshold {limit:g}")
            axis.legend()
        axis.set_xlabel(label)
        axis.set_ylabel("runs")
        axis.grid(True, alpha=0.3)
    save_figure(fig, out_dir, "batch_histograms.png", sub(f"statistics over {n} runs"), paths)

    if not is_summary:
        paths += plot_batch_paths(batch, out_dir, title=title, max_paths=max_paths)
    return paths


def plot_batch_paths(batch, out_dir, *, title: str | None = None, max_paths: int = 50) -> list[str]:
    """``batch_paths.png``: the X-Y paths of the first ``max_paths`` runs of a batch.

    Args:
      batch: a batched trajectory or a mapping with at least ``X`` and ``Y`` (B, T).

    Returns:
      The paths written.
    """
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    paths: list[str] = []
    a = {k: np.asarray(batch[k] if isinstance(batch, dict) else getattr(batch, k)) for k in ("X", "Y")}
    fig, ax = figure(figsize=(7.0, 6.0))
    ax = ax[0, 0]
    k = min(max_paths, a["X"].shape[0])
    for i in range(k):
        ax.plot(a["X"][i], a["Y"][i], lw=0.8, alpha=0.7)
    ax.set_xlabel(_label("X", "X (earth)"))
    ax.set_ylabel(_label("Y", "Y (earth)"))
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    text = f"CG paths of the first {k} runs"
    save_figure(fig, out_dir, "batch_paths.png", f"{title}: {text}" if title else text, paths)
    return paths


#: The statistics a sweep's plot shows: key, label.
SWEEP_STATISTICS = (
    ("peak_abs_ay", "peak |ay| [m/s^2]"),
    ("max_abs_slip_angle", "max |slip angle| [rad]"),
    ("max_abs_slip_ratio", "max |slip ratio| [-]"),
    ("final_speed", "final speed [m/s]"),
)


def _ticks(axis, which: str, values) -> None:
    """At most 8 labelled ticks of a heat map's index axis, labelled with the values."""
    n = len(values)
    idx = np.unique(np.linspace(0, n - 1, min(n, 8)).round().astype(int))
    labels = [f"{values[i]:.4g}" for i in idx]
    if which == "x":
        axis.set_xticks(idx, labels, rotation=45 if n > 4 else 0)
    else:
        axis.set_yticks(idx, labels)


def plot_sweep(names, units, values, summary, out_dir, *, shape=None, title: str | None = None) -> list[str]:
    """The main statistics over the swept or drawn parameters, as one PNG file.

    * ``sweep_lines.png``: one swept parameter: each statistic against it;
    * ``sweep_heatmaps.png``: two swept parameters (``shape`` of length 2):
      each statistic as a heat map over the grid (cells at the grid's
      values, in the order given: lists need not be evenly spaced);
    * ``sweep_scatter.png``: more than two, or a Monte Carlo set
      (``shape`` None): each statistic against each parameter.

    Statistics: :data:`SWEEP_STATISTICS` (evjax.summary; non-finite runs are
    NaN and left out).

    Args:
      names, units: the parameters' names and units, one per column of ``values``.
      values: (B, S) the members' values.
      summary: ``{statistic: (B,) array}`` (:func:`evjax.sweep.run_sweep`).
      out_dir: folder, created if missing.
      shape: the grid's shape of a sweep (first parameter slowest), or None.
      title: optional title prefix.

    Returns:
      The paths written.
    """
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    values = np.asarray(values, np.float64)
    paths: list[str] = []
    label = lambda s: f"{names[s]} [{units[s]}]"  # noqa: E731
    stats = [(k, text, np.asarray(summary[k], np.float64)) for k, text in SWEEP_STATISTICS]
    b = values.shape[0]
    if shape is not None and len(shape) == 1:
        order = np.argsort(values[:, 0], kind="stable")
        fig, axes = figure(2, 2, figsize=(10.0, 7.0))
        for axis, (_, text, y) in zip(axes.ravel(), stats, strict=True):
            axis.plot(values[order, 0], y[order], "o-", ms=3)
            axis.set_xlabel(label(0))
            axis.set_ylabel(text)
            axis.grid(True, alpha=0.3)
        name, what = "sweep_lines.png", f"{b} runs over {names[0]}"
    elif shape is not None and len(shape) == 2:
        n1, n2 = shape
        xs, ys = values.reshape(n1, n2, 2)[:, 0, 0], values.reshape(n1, n2, 2)[0, :, 1]
        fig, axes = figure(2, 2, figsize=(11.0, 8.0))
        for axis, (_, text, z) in zip(axes.ravel(), stats, strict=True):
            im = axis.imshow(z.reshape(n1, n2).T, origin="lower", aspect="auto", cmap="viridis")
            fig.colorbar(im, ax=axis, label=text)
            _ticks(axis, "x", xs)
            _ticks(axis, "y", ys)
            axis.set_xlabel(label(0))
            axis.set_ylabel(label(1))
            axis.set_title(text)
        name, what = "sweep_heatmaps.png", f"{n1} x {n2} grid of {names[0]} and {names[1]}"
    else:
        s_count = values.shape[1]
        fig, axes = figure(len(stats), s_count, figsize=(3.2 * s_count + 1.5, 9.0))
        for r, (_, text, y) in enumerate(stats):
            for s in range(s_count):
                axis = axes[r, s]
                axis.plot(values[:, s], y, ".", ms=3, alpha=0.6)
                axis.grid(True, alpha=0.3)
                if r == len(stats) - 1:
                    axis.set_xlabel(label(s))
                if s == 0:
                    axis.set_ylabel(text)
        name = "sweep_scatter.png"
        what = f"{b} runs" + (" (Monte Carlo)" if shape is None else "")
    save_figure(fig, out_dir, name, f"{title}: {what}" if title else what, paths)
    return paths
