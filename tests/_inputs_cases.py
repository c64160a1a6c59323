"""Manoeuvres for the inputs-file tests (tests/maneuvers/test_inputs.py, tests/cli/test_simulate.py).

Built here with :func:`evjax.make_maneuver` from closed-form signals, so
that the tests know their derivatives: the 100 Hz replay's tolerance comes
from them.
"""

import numpy as np

from evjax import maneuvers as mv

#: A left arc of 100 m radius, 60 m long, points 0.5 m apart (every
#: manoeuvre here has it, so that their rollouts share one compilation).
_S = np.arange(0.0, 60.0, 0.5)
ARC = np.stack([100.0 * np.sin(_S / 100.0), 100.0 * (1.0 - np.cos(_S / 100.0))], axis=-1)
#: Steer of :func:`smooth`: amplitude [rad] and frequency [Hz].
STEER_AMPLITUDE, STEER_FREQUENCY = 0.03, 1.0


def busy(dt=1e-3, steps=1000):
    """Every input at work: a steer ramp, per-wheel torques, a rear brake
    pulse, friction varying per wheel and stepping, a grade, speed control
    fading in, pure pursuit on a 100 m radius arc (0.5 m spacing), v0 18 m/s."""
    t = np.arange(steps) * dt
    wheel = np.array([1.0, 0.9, 1.1, 1.2])
    return mv.make_maneuver(
        steps,
        dt,
        steer=0.02 * np.clip(t / 0.3, 0.0, 1.0),
        torque=(120.0 + 80.0 * np.sin(3.0 * t))[:, None] * wheel,
        brake=np.where((t > 0.4) & (t < 0.7), 200.0, 0.0)[:, None] * np.array([0.0, 0.0, 1.0, 1.0]),
        mu=np.where(t < 0.5, 0.9, 0.5)[:, None] * np.array([1.0, 0.95, 1.0, 0.9]),
        slope=0.01 * t,
        v_ref=18.0 + t,
        speed_control=np.clip(t / 0.5, 0.0, 1.0),
        path_follow=0.5,
        path=ARC,
        path_ds=0.5,
        v0=18.0,
    )


def smooth_signals(dt=1e-3, steps=1000):
    """Smooth open-loop signals on t_k = k dt: a 1 Hz steer sine, slower
    torque, friction and grade sines; the arc as path, not followed; v0 20 m/s."""
    t = np.arange(steps) * dt
    return dict(
        steer=STEER_AMPLITUDE * np.sin(2 * np.pi * STEER_FREQUENCY * t),
        torque=(150.0 + 100.0 * np.sin(np.pi * t))[:, None] * np.array([1.0, 1.0, 1.2, 1.2]),
        mu=(0.9 - 0.2 * np.sin(np.pi * t))[:, None] * np.ones(4),
        slope=0.02 * np.sin(np.pi * t),
        path=ARC,
        path_ds=0.5,
        v0=20.0,
    )


def smooth(dt=1e-3, steps=1000, every=1):
    """:func:`smooth_signals` as a manoeuvre, keeping every ``every``-th step
    (the same signals sampled at ``every * dt``)."""
    sig = {k: (v[::every] if np.ndim(v) and k != "path" else v) for k, v in smooth_signals(dt, steps).items()}
    return mv.make_maneuver(steps // every, dt * every, **sig)


def staircase(dt=1e-3, steps=1000, every=10):
    """Inputs constant over each ``every`` steps (changing only at multiples
    of ``every * dt``): steer, torque and friction steps; and the same
    sampled once per ``every`` steps. Returns (fine, coarse)."""
    k = np.arange(steps) // every
    sig = dict(
        steer=0.02 * np.sin(0.7 * k),
        torque=(100.0 + 50.0 * np.cos(0.3 * k))[:, None] * np.ones(4),
        mu=np.where(k % 7 < 3, 0.9, 0.4)[:, None] * np.ones(4),
        v0=15.0,
    )
    fine = mv.make_maneuver(steps, dt, **sig)
    coarse = mv.make_maneuver(
        steps // every, dt * every, **{k_: (v[::every] if np.ndim(v) else v) for k_, v in sig.items()}
    )
    return fine, coarse


# ----------------------------------------------------------------------------
# Bad inputs files: (id, how to spoil a good file, what the message must say)


def small(dt=1e-3, steps=10):
    """A 10-row manoeuvre for the bad-file cases: rows 0..9 on file lines 2..11."""
    return mv.make_maneuver(
        steps, dt, torque=100.0, brake=50.0, mu=0.9, v_ref=10.0, speed_control=1.0, v0=10.0
    )


def _table(path):
    with open(path) as fh:
        rows = [line.rstrip("\n").split(",") for line in fh]
    return rows[0], rows[1:]


def _save(path, header, body):
    with open(path, "w") as fh:
        fh.write("\n".join(",".join(r) for r in [header] + body) + "\n")


def set_cell(column, row, text):
    """An edit that writes ``text`` into ``column`` at data row ``row``."""

    def edit(path):
        header, body = _table(path)
        j = [h.split(" [")[0] for h in header].index(column)
        body[row][j] = text
        _save(path, header, body)

    return edit


def set_time(row, shift_steps):
    """An edit that moves the time of ``row`` by ``shift_steps`` steps of 1 ms from its place."""

    def edit(path):
        header, body = _table(path)
        body[row][0] = repr(row * 1e-3 + shift_steps * 1e-3)
        _save(path, header, body)

    return edit


def drop_column(column):
    def edit(path):
        header, body = _table(path)
        j = [h.split(" [")[0] for h in header].index(column)
        _save(path, header[:j] + header[j + 1 :], [r[:j] + r[j + 1 :] for r in body])

    return edit


def add_column(cell):
    def edit(path):
        header, body = _table(path)
        _save(path, header + [cell], [r + ["1"] for r in body])

    return edit


def set_header(column, cell):
    def edit(path):
        header, body = _table(path)
        header[[h.split(" [")[0] for h in header].index(column)] = cell
        _save(path, header, body)

    return edit


def keep_rows(n):
    def edit(path):
        header, body = _table(path)
        _save(path, header, body[:n])

    return edit


#: (id, edit, regular expression the one-line message must match after the file name).
BAD_CSV = [
    (
        "not-a-number",
        set_cell("brake_FL", 3, "abc"),
        r"column 'brake_FL', row 3 \(line 5 of the file\): cannot read 'abc' as a number",
    ),
    ("empty-cell", set_cell("steer", 5, ""), r"column 'steer', row 5 \(line 7 of the file\): missing value"),
    ("nan", set_cell("mu_FR", 5, "nan"), r"column 'mu_FR', row 5 \(line 7 of the file\): missing value"),
    ("inf", set_cell("torque_RL", 2, "inf"), r"column 'torque_RL', row 2 \(line 4 of the file\): inf"),
    (
        "negative-brake",
        set_cell("brake_FL", 3, "-1"),
        r"column 'brake_FL', row 3 \(line 5 of the file\): -1 N m; must be >= 0",
    ),
    (
        "negative-mu",
        set_cell("mu_RR", 4, "-0.1"),
        r"column 'mu_RR', row 4 \(line 6 of the file\): -0.1 -; must be >= 0",
    ),
    (
        "weight-above-1",
        set_cell("speed_control", 6, "1.5"),
        r"column 'speed_control', row 6 \(line 8 of the file\): 1.5 -; must be in \[0, 1\]",
    ),
    (
        "steer-in-degrees",
        set_cell("steer", 2, "5.7"),
        r"column 'steer', row 2 \(line 4 of the file\): 5.7 rad is out of physical range",
    ),
    (
        "time-not-increasing",
        set_time(4, -1.0),
        r"column 'time', row 4 \(line 6 of the file\): .* \(time must be strictly increasing\)",
    ),
    (
        "time-irregular",
        set_time(4, 0.5),
        r"column 'time', row 4 \(line 6 of the file\): step .* \(irregular time",
    ),
    ("missing-column", drop_column("brake_RR"), r"missing column\(s\) \['brake_RR'\]"),
    (
        "unknown-column",
        add_column("throttle [-]"),
        r"column 'throttle': not a column of the inputs format; its columns are time, steer, torque_FL",
    ),
    (
        "unit",
        set_header("steer", "steer [deg]"),
        r"column 'steer': unit \[deg\] is not the format's SI unit \[rad\]",
    ),
    ("one-row", keep_rows(1), r"column 'time': the file has 1 row\(s\); at least 2 are needed"),
]
