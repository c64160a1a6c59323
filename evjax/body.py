"""3-DOF body dynamics, resistive forces and planar kinematics.

MODEL.md section 3. Body frame at the CG, ISO 8855 (x forward, y left,
z up, yaw rate r > 0 turning left); earth frame X, Y with heading psi.
Wheels ordered (FL, FR, RL, RR); tire forces are given in each wheel's
own frame (turned by its steer angle). Per-wheel arrays have the wheel axis
first ((4,), or (4, B) in the batched rollout).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from evjax._math import materialize, sincos
from evjax.params import VehicleParams

# Speed scale of the smooth sign in the rolling resistance tanh(vx / 0.1)
# [m/s] (MODEL.md section 3, paper eq. 9 made smooth through vx = 0).
ROLLING_SPEED_SCALE = 0.1


class BodyAccelerations(NamedTuple):
    """Time derivatives of the body velocities and what an IMU reads.

    Attributes:
      dvx, dvy: d vx/dt, d vy/dt [m/s^2].
      dyaw_rate: d r/dt [rad/s^2].
      ax, ay: body-frame accelerations at the CG [m/s^2]
        (ax = dvx/dt - r vy, ay = dvy/dt + r vx).
    """

    dvx: jax.Array
    dvy: jax.Array
    dyaw_rate: jax.Array
    ax: jax.Array
    ay: jax.Array


def resistive_force(vehicle: VehicleParams, vx, sin_slope):
    """Drag, grade and rolling resistance along x [N] (paper eq. 9).

        F_res = 0.5 rho S Cd vx |vx| + m g sin(slope) + Crr m g tanh(vx / 0.1)

    Args:
      vehicle: vehicle parameters.
      vx: longitudinal speed [m/s].
      sin_slope: sine of the road grade angle [-], > 0 uphill (the grade is
        held over a step, so its sine is taken once a step, not per stage).
    """
    drag = 0.5 * vehicle.rho * vehicle.area * vehicle.cd * vx * jnp.abs(vx)
    weight = vehicle.m * vehicle.g
    return drag + weight * sin_slope + vehicle.crr * weight * jnp.tanh(vx / ROLLING_SPEED_SCALE)


class Resultant(NamedTuple):
    """Sum of the four tire forces in the body frame, and their yaw moment.

    Attributes:
      fx, fy: sum Fxb_i, sum Fyb_i [N].
      mz: sum (x_i Fyb_i - y_i Fxb_i) about the CG [N m].
    """

    fx: jax.Array
    fy: jax.Array
    mz: jax.Array


def tire_resultant(vehicle: VehicleParams, fx, fy, cos_steer, sin_steer) -> Resultant:
    """The tire forces' resultant on the body (MODEL.md section 3).

        Fxb_i = Fx_i cos(delta_i) - Fy_i sin(delta_i)
        Fyb_i = Fx_i sin(delta_i) + Fy_i cos(delta_i)
        Fx = sum Fxb_i,  Fy = sum Fyb_i,  Mz = sum (x_i Fyb_i - y_i Fxb_i)

    with delta_i = (delta, delta, 0, 0), computed per axle: the front pair's
    sums and differences are turned by delta once,

        Fx = (S_x c - S_y s) + (Fx3 + Fx4),   Fy = (S_x s + S_y c) + (Fy3 + Fy4)
        Mz = lF (S_x s + S_y c) - (bF / 2)(D_x c - D_y s)
             - lR (Fy3 + Fy4) - (bR / 2)(Fx3 - Fx4)

    (S = F1 + F2, D = F1 - F2, c = cos delta, s = sin delta). Why per
    axle: the rear wheels do not steer, so the per-wheel formula (the
    tests' reference) turned them by cos 0 and sin 0; this form compiles
    to fewer element operations (``python -m benchmarks.op_breakdown``).

    Args:
      vehicle: vehicle parameters.
      fx, fy: tire forces in the wheel frames [N], each (4,) (or (4, B));
        ``fy`` None for no lateral force (the momentum correction's impulse).
      cos_steer, sin_steer: cos and sin of the front road-wheel angle
        (per vehicle).
    """
    c, s = cos_steer, sin_steer
    sx_f, dx_f = fx[0] + fx[1], fx[0] - fx[1]
    sx_r, dx_r = fx[2] + fx[3], fx[2] - fx[3]
    # The front pair turned by delta (Fxb_1 + Fxb_2, Fyb_1 + Fyb_2, Fxb_1 - Fxb_2).
    fx_f, fy_f, dfx_f = sx_f * c, sx_f * s, dx_f * c
    if fy is not None:
        sy_f, dy_f = fy[0] + fy[1], fy[0] - fy[1]
        fx_f, fy_f, dfx_f = fx_f - sy_f * s, fy_f + sy_f * c, dfx_f - dy_f * s
    mz = vehicle.lf * fy_f - (vehicle.bf / 2) * dfx_f - (vehicle.br / 2) * dx_r
    if fy is None:
        return Resultant(fx=fx_f + sx_r, fy=fy_f, mz=mz)
    fy_r = fy[2] + fy[3]
    return Resultant(fx=fx_f + sx_r, fy=fy_f + fy_r, mz=mz - vehicle.lr * fy_r)


def body_accelerations(vehicle: VehicleParams, vx, vy, yaw_rate, fx, fy, cos_steer, sin_steer, sin_slope):
    """Body dynamics (MODEL.md section 3; paper eqs. 6-8 corrected).

        m (dvx/dt - r vy) = sum Fxb_i - F_res
        m (dvy/dt + r vx) = sum Fyb_i
        Jz dr/dt = sum (x_i Fyb_i - y_i Fxb_i)

    (the sums: :func:`tire_resultant`).

    Args:
      vehicle: vehicle parameters.
      vx, vy, yaw_rate: body velocities [m/s, m/s, rad/s].
      fx, fy: tire forces in the wheel frames [N], each (4,).
      cos_steer, sin_steer: cos, sin of the front road-wheel angle.
      sin_slope: sine of the road grade [-].
    """
    with jax.named_scope("body"):
        f = tire_resultant(vehicle, fx, fy, cos_steer, sin_steer)
        ax = (f.fx - resistive_force(vehicle, vx, sin_slope)) / vehicle.m
        ay = f.fy / vehicle.m
        dyaw = f.mz / vehicle.jz
        return BodyAccelerations(
            dvx=ax + yaw_rate * vy, dvy=ay - yaw_rate * vx, dyaw_rate=dyaw, ax=ax, ay=ay
        )


def planar_kinematics(vx, vy, psi, relative: bool = False):
    """Velocity (dX/dt, dY/dt) [m/s] of the CG in the earth frame.

        dX/dt = vx cos(psi) - vy sin(psi),  dY/dt = vx sin(psi) + vy cos(psi)

    Args:
      vx, vy: body velocities [m/s].
      psi: heading [rad].
      relative: (static) ``psi`` is instead the heading's change d since the
        step start (a stage of the integrator, :func:`evjax.vehicle.step_frame`),
        and the velocity is returned in the frame of the step start's
        heading, turned by d, with

            cos d = 1 - d^2/2 + d^4/24,  sin d = d - d^3/6 + d^5/120

        truncated after O(d^6) (1.4e-9 at d = 0.1 rad; at a stage d = c h r,
        0.002 rad for h = 1 ms and r = 2 rad/s).
        :func:`pose_from_step_frame` turns the step's displacement into the
        earth frame once, where the stages would each turn their velocity
        by a full :func:`evjax._math.sincos` (a sixth of the step's
        compiled element operations).
    """
    if not relative:
        s, c = sincos(psi)
        return vx * c - vy * s, vx * s + vy * c
    d2 = psi * psi
    # Stored (evjax._math.materialize): the loops of dX/dt and dY/dt each
    # recomputed both polynomials.
    c, s = materialize((1.0 - 0.5 * d2 * (1.0 - d2 * (1.0 / 12.0)),
                        psi * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0)))))
    return vx * c - vy * s, vx * s + vy * c


def pose_from_step_frame(x0, y0, psi0, cos0, sin0, dx, dy, dpsi):
    """The earth-frame pose after a step, from its displacement in the step frame.

        X = X0 + cos(psi0) dx - sin(psi0) dy,  Y = Y0 + sin(psi0) dx + cos(psi0) dy,
        psi = psi0 + dpsi

    Args:
      x0, y0, psi0: pose at the step start [m, m, rad].
      cos0, sin0: cos psi0, sin psi0.
      dx, dy, dpsi: displacement and heading change over the step in the
        frame of heading psi0 at the start position [m, m, rad].
    """
    return x0 + (cos0 * dx - sin0 * dy), y0 + (sin0 * dx + cos0 * dy), psi0 + dpsi
