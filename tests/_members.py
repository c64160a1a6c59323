"""A member of a batched sweep against its single run, for tests/test_sweep.py and tests/cli/test_sweep.py.

Both are float32 rollouts of the same equations compiled as different
programs (vmapped and not), so they differ by rounding only. The bound is
relative to each field's physical scale, since some fields are small
differences of large ones (the slip ratio is (R omega - vx) / vx at 22 m/s,
ax the drive force less the drag): accelerations g, slips 1, tire forces
the largest load, torques that load times the wheel radius, any other field
its largest magnitude. Seen over the CLI's 2 x 3 sweep (2.5 s step steer):
at most 3.4e-6 of the scale (Fx 3.4e-6, vy 3.3e-6, ax 3.2e-6, slip ratio
6e-7). :data:`RTOL_FIELD` = 2e-5 leaves a factor of six and is far below
what a wrong parameter does (the yaw rate's gain moves 14 % from one mass
of that grid to the other).
"""

import numpy as np

from evjax import default_params
from evjax.trajectory import TRAJECTORY_FIELDS

RTOL_FIELD = 2e-5
G = 9.81  # [m/s^2], the scale of a car's accelerations
RADIUS = float(default_params().vehicle.radius)  # [m]


def field_scale(f: str, traj) -> float:
    """The physical scale of field ``f`` of the single run ``traj``."""
    fz = float(np.abs(np.asarray(traj.Fz)).max())
    families = dict(ax=G, ay=G, slip_ratio=1.0, slip_angle=1.0, Fx=fz, Fy=fz, Fz=fz, torque=fz * RADIUS)
    return families.get(f, max(float(np.abs(np.asarray(getattr(traj, f))).max()), 1e-12))


def assert_member_equals(data, i: int, single, what: str) -> None:
    """Member ``i`` of ``data`` ({field: (B, T, ...)}) equals ``single``, field by field."""
    for f in TRAJECTORY_FIELDS:
        want = np.asarray(getattr(single, f))
        np.testing.assert_allclose(
            data[f][i], want, rtol=0, atol=RTOL_FIELD * field_scale(f, single), err_msg=f"{what}, {f}"
        )
