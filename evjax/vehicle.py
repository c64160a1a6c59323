"""The vehicle as a continuous-time system: state and its time derivative.

Assembles MODEL.md sections 3 to 6: body (:mod:`evjax.body`), wheels and
slips (:mod:`evjax.wheel`), loads (:mod:`evjax.loads`), tires
(:mod:`evjax.tire`) and the drives (:mod:`evjax.powertrain.drives`).
Frames and signs as in MODEL.md section 1: body frame ISO 8855 at the CG,
earth frame (X, Y, psi); wheels ordered (FL, FR, RL, RR).

Shapes: per-vehicle quantities are scalars and per-wheel ones (4,) for one
vehicle; the batched rollout passes (B,) and (4, B) (wheel axis first, batch
minor, see :func:`evjax._math.wheelwise`) through the same functions.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from evjax._math import materialize
from evjax.body import body_accelerations, planar_kinematics, pose_from_step_frame, tire_resultant
from evjax.loads import wheel_loads
from evjax.params import Params
from evjax.powertrain.drives import Drive, get_drive
from evjax.tire import tire_forces, tire_forces_and_slope
from evjax.wheel import axle_torque, contact_velocities, held_brake_torque, slips, wheel_spin_rate


class VehicleState(NamedTuple):
    """Continuous state of the vehicle.

    Attributes:
      x, y: CG position in the earth frame [m].
      psi: heading [rad].
      vx, vy: body-frame CG velocity [m/s].
      yaw_rate: r [rad/s].
      omega: (4,) wheel speeds [rad/s].
      torque: (4,) drive torque at the wheels [N m] (the 'lag' drive's state;
        the 'ideal' drive leaves it unused).
      ax_lt, ay_lt: lagged body accelerations that set the load transfer
        [m/s^2] (first-order lag tau_lt, MODEL.md section 4).
    """

    x: jax.Array
    y: jax.Array
    psi: jax.Array
    vx: jax.Array
    vy: jax.Array
    yaw_rate: jax.Array
    omega: jax.Array
    torque: jax.Array
    ax_lt: jax.Array
    ay_lt: jax.Array


class WheelInputs(NamedTuple):
    """Inputs held constant over one vehicle step (after the driver).

    Attributes:
      cos_steer, sin_steer: cos and sin of the front road-wheel angle delta
        (per vehicle; the rear wheels do not steer, MODEL.md section 1).
      torque_request: (4,) wheel torque requests [N m].
      brake: (4,) friction brake torques [N m], or None: no friction brake
        (the manoeuvre has none; the brake model is left out).
      mu: (4,) road friction under each wheel [-].
      sin_slope: sine of the road grade [-] (> 0 uphill; the grade is held
        over the step, so its sine is taken once a step).
      heading: None (the state's pose is the earth frame's), or
        ``(cos psi0, sin psi0)`` of the step start's heading psi0: the
        state's pose is then in the step frame (:func:`step_frame`), and so
        are the derivative's dX/dt, dY/dt
        (:func:`evjax.body.planar_kinematics` with ``relative``).
      torque_ref: drive 'lag' only: None, or the (4,) requests already
        clamped to the torque-speed envelope at the step start's wheel
        speeds (held over the step, as the 'dtc' drive holds its
        reference); None clamps at every stage's wheel speeds.
      brake_held: None (the brake acts as Tb tanh(omega / 0.1) at every
        stage), or the (4,) brake torques held over the step [N m]
        (:func:`hold_brakes`).
    """

    cos_steer: jax.Array
    sin_steer: jax.Array
    torque_request: jax.Array
    brake: jax.Array | None
    mu: jax.Array
    sin_slope: jax.Array
    heading: tuple | None = None
    torque_ref: jax.Array | None = None
    brake_held: jax.Array | None = None


class Forces(NamedTuple):
    """What the derivative computes on the way, per wheel unless noted.

    Attributes:
      fx, fy: (4,) tire forces in the wheel frames [N].
      fz: (4,) vertical loads [N].
      slip: (4,) slip ratios [-].
      tan_alpha: (4,) tangents of the slip angles [-].
      torque: (4,) drive torque applied at the wheels [N m].
      ax, ay: body accelerations at the CG [m/s^2] (scalars).
      axle_torque: (4,) torque on each wheel other than the tire's,
        T - Tb tanh(omega / 0.1) [N m].
      spin_rate: (4,) decay rate of each wheel's spin mode [1/s]
        (:func:`evjax.wheel.wheel_spin_rate`), or None when not asked for.
    """

    fx: jax.Array
    fy: jax.Array
    fz: jax.Array
    slip: jax.Array
    tan_alpha: jax.Array
    torque: jax.Array
    ax: jax.Array
    ay: jax.Array
    axle_torque: jax.Array
    spin_rate: jax.Array | None = None


class TireState(NamedTuple):
    """The tires at a state (per wheel): see :func:`tire_state`.

    Attributes:
      u, w: contact-point velocities along and across each wheel [m/s].
      slip: slip ratios lambda [-].
      tan_alpha: tangents of the slip angles [-].
      fx, fy: tire forces in the wheel frames [N].
      dfx_dslip: d Fx / d lambda [N], or None (not asked for).
    """

    u: jax.Array
    w: jax.Array
    slip: jax.Array
    tan_alpha: jax.Array
    fx: jax.Array
    fy: jax.Array
    dfx_dslip: jax.Array | None = None


def _identity(x):
    return x


def tire_state(v, tire_wheels, vx, vy, yaw_rate, cos_steer, sin_steer, omega, fz, mu, *,
               slope: bool = False, store=_identity) -> TireState:
    """Contact velocities, slips and tire forces at a state (MODEL.md sections 4 and 5).

    The one path from a state to the tire forces: the vehicle's derivative,
    the observer's tire model (paper eqs. 21-24) and through it the lateral
    fit all take it.

    Args:
      v: :class:`~evjax.params.VehicleParams`.
      tire_wheels: the tire parameters per wheel (leading axis 4).
      vx, vy, yaw_rate: body velocities [m/s, m/s, rad/s].
      cos_steer, sin_steer: of the front road-wheel angle.
      omega: (4,) wheel speeds [rad/s], or None: free rolling (lambda = 0).
      fz: (4,) vertical loads [N].
      mu: road friction [-].
      slope: also d Fx / d lambda (:func:`evjax.tire.tire_forces_and_slope`; static).
      store: applied to each stage's results (the vehicle passes
        :func:`evjax._math.materialize`, so that the stages' consumers read
        stored values).
    """
    with jax.named_scope("contact"):
        u, w = store(contact_velocities(v, vx, vy, yaw_rate, cos_steer, sin_steer))
    with jax.named_scope("slips"):
        if omega is None:
            slip, tan_alpha = slips(v, u / v.radius, u, w)
            slip = jnp.zeros_like(slip)
        else:
            slip, tan_alpha = store(slips(v, omega, u, w))
    # The tire kernels are elementwise, so they apply to the (4,) or (4, B)
    # wheel arrays directly (same result as a vmap over the wheel axis).
    with jax.named_scope("tire"):
        if slope:
            fx, fy, dfx_dslip = store(tire_forces_and_slope(tire_wheels, slip, tan_alpha, fz, mu, u))
        else:
            (fx, fy), dfx_dslip = store(tire_forces(tire_wheels, slip, tan_alpha, fz, mu, u)), None
    return TireState(u=u, w=w, slip=slip, tan_alpha=tan_alpha, fx=fx, fy=fy, dfx_dslip=dfx_dslip)


def vehicle_derivative(
    params: Params, tire_wheels, drive: Drive | str, state: VehicleState, u: WheelInputs,
    spin_rate: bool = False,
):
    """d state / dt of the vehicle, and the forces behind it.

    Args:
      params: model parameters.
      tire_wheels: the tire parameters expanded per wheel
        (:func:`evjax.tire.per_wheel`, shaped by :func:`evjax._math.wheelwise`),
        passed in so that the expansion is done once per step rather than
        once per stage.
      drive: a :class:`~evjax.powertrain.drives.Drive` or its name (static;
        its ``torque`` gives the stage's torque and rate: for 'dtc'
        ``state.torque``, the motor scan's step mean, held).
      state: current state.
      u: inputs held over the step.
      spin_rate: also return the wheel-spin decay rates (static; the stiff
        integrators ask for it once a step), from the tire's slope
        dFx/dlambda (:func:`evjax.tire.tire_forces_and_slope`).

    Returns:
      (derivative as a :class:`VehicleState`, :class:`Forces`).
    """
    v = params.vehicle
    # Stage states, slips, loads, tire forces and the derivative are stored
    # rather than recomputed inside every consumer's loop
    # (evjax._math.materialize: the gradient became several times cheaper
    # on CPU, and the rollout itself no slower).
    # The named scopes (metadata only) label each part's operations in the
    # compiled program: benchmarks/op_breakdown.py counts them by part.
    state = materialize(state)
    with jax.named_scope("loads"):
        fz = materialize(wheel_loads(v, state.ax_lt, state.ay_lt))
    tires = tire_state(v, tire_wheels, state.vx, state.vy, state.yaw_rate, u.cos_steer, u.sin_steer,
                       state.omega, fz, u.mu, slope=spin_rate, store=materialize)
    uu, slip, tan_alpha, fx, fy, dfx_dslip = (
        tires.u, tires.slip, tires.tan_alpha, tires.fx, tires.fy, tires.dfx_dslip)
    with jax.named_scope("drive"):
        torque, dtorque = get_drive(drive).torque(
            params, state.torque, u.torque_request, u.torque_ref, state.omega)
    with jax.named_scope("wheel"):
        if u.brake_held is None:
            wheel_torque = axle_torque(state.omega, torque, u.brake)
        else:  # the step's brake torque, found implicitly (evjax.wheel.held_brake_torque)
            wheel_torque = torque - u.brake_held
        domega = (wheel_torque - v.radius * fx) / v.jw
    with jax.named_scope("body_dynamics"):
        acc = body_accelerations(
            v, state.vx, state.vy, state.yaw_rate, fx, fy, u.cos_steer, u.sin_steer, u.sin_slope)
    with jax.named_scope("kinematics"):
        dx, dy = planar_kinematics(state.vx, state.vy, state.psi, relative=u.heading is not None)
    with jax.named_scope("spin_rate"):
        # The tire's part only: with friction brakes the step finds their
        # torque implicitly and holds it (hold_brakes), so they take no part
        # in the wheel mode.
        spin = wheel_spin_rate(v, state.omega, uu, dfx_dslip) if spin_rate else None
    deriv = VehicleState(
        x=dx, y=dy, psi=state.yaw_rate, vx=acc.dvx, vy=acc.dvy, yaw_rate=acc.dyaw_rate,
        omega=domega, torque=dtorque,
        ax_lt=(acc.ax - state.ax_lt) / v.tau_lt, ay_lt=(acc.ay - state.ay_lt) / v.tau_lt,
    )
    forces = Forces(
        fx=fx,
        fy=fy,
        fz=fz,
        slip=slip,
        tan_alpha=tan_alpha,
        torque=torque,
        ax=acc.ax,
        ay=acc.ay,
        axle_torque=wheel_torque,
        spin_rate=spin,
    )
    return materialize((deriv, forces))


def step_frame(state: VehicleState) -> VehicleState:
    """``state`` with its pose moved to the step frame: the origin at the CG
    and the x axis along the heading, so x = y = psi = 0.

    An integrator step in this frame (with ``WheelInputs.heading`` set)
    integrates the displacement and heading change over the step, and
    :func:`from_step_frame` turns them into the earth frame once. The heading
    change d of a stage is then exactly c h r, not the difference of two
    headings (which in float32 loses d's digits to a large psi), and the
    displacement is rotated once, not every stage's velocity.
    """
    zero = jnp.zeros_like(state.x)
    return state._replace(x=zero, y=zero, psi=zero)


def from_step_frame(start: VehicleState, moved: VehicleState, heading) -> VehicleState:
    """``moved`` (a state in the step frame of ``start``) in the earth frame.

    Args:
      start: the state at the step start (earth frame).
      moved: the state after the step, its pose in the step frame.
      heading: ``(cos psi0, sin psi0)`` of ``start.psi``.
    """
    x, y, psi = pose_from_step_frame(start.x, start.y, start.psi, *heading, moved.x, moved.y, moved.psi)
    return moved._replace(x=x, y=y, psi=psi)


def conserve_wheel_momentum(
    params: Params, u: WheelInputs, y0: VehicleState, y1: VehicleState, mean_domega, *, h
):
    """Make the body feel the tire impulse that the wheel update implies.

    Any Runge-Kutta method conserves linear invariants, such as the momentum
    exchanged between a wheel and the body through the tire force. The
    exponential wheel update of :mod:`evjax.integrators` does not use the
    stage tire forces with RK4's weights, so without this correction the
    body would receive a different impulse than the wheel gave (measured:
    2.5 % extra momentum in a 1 s launch from rest at dt = 1 ms). With
    the scheme's weighted means over the stages (the same weights the body
    uses), Jw mean(domega/dt) = mean(T') - R mean(Fx) (T' the axle torque),
    while the wheel's update implies Jw (omega_1 - omega_0) / h =
    mean(T') - R Fx_eff. So the tire force the wheel actually felt differs
    from the one the body felt by

        Fx_eff - mean(Fx) = (Jw / R) (mean(domega/dt) - (omega_1 - omega_0) / h)

    and, since the body equations are linear in Fx with coefficients fixed
    over the step (the steer is held), the body state is corrected by h
    times its response to that difference. For the classical scheme the
    difference is 0; where the wheel mode is not stiff it is O(h^4), so the
    order of the method is kept.

    Args:
      params: model parameters.
      u: the inputs held over the step.
      y0, y1: state at the start of the step and after the integrator.
      mean_domega: (4,) the scheme's weighted mean of the stage wheel
        accelerations [rad/s^2].
      h: step [s].

    Returns:
      ``y1`` with vx, vy, yaw_rate and the lagged accelerations corrected.
    """
    with jax.named_scope("conserve"):
        v = params.vehicle
        # Stored: each of the resultant's three sums read it, recomputing it.
        dfx = materialize((v.jw / v.radius) * (mean_domega - (y1.omega - y0.omega) / h))
        f = tire_resultant(v, dfx, None, u.cos_steer, u.sin_steer)
        dax = f.fx / v.m
        day = f.fy / v.m
        dr = f.mz / v.jz
        return y1._replace(
            vx=y1.vx + h * dax,
            vy=y1.vy + h * day,
            yaw_rate=y1.yaw_rate + h * dr,
            ax_lt=y1.ax_lt + h * dax / v.tau_lt,
            ay_lt=y1.ay_lt + h * day / v.tau_lt,
        )


def hold_brakes(params: Params, derivative, u: WheelInputs, h):
    """The integrators' ``hold`` for a step with friction brakes.

    Given the step start's state, first-stage derivative, forces and tire
    spin rate, it finds the brake torque to hold over the step
    (:func:`evjax.wheel.held_brake_torque`) and returns the derivative with
    that torque in place of Tb tanh(omega / 0.1), and the first stage's
    derivative and forces with it.

    Args:
      params: model parameters.
      derivative: ``derivative(u)``: the vehicle derivative for inputs ``u``
        (:func:`vehicle_derivative` with the rest bound).
      u: the step's inputs, ``brake`` the brake capacity.
      h: step [s].
    """
    v = params.vehicle

    def hold(y, f1, aux, k_tire):
        held = aux.torque - v.radius * aux.fx
        tb = held_brake_torque(v, y.omega, held, k_tire, u.brake, h)
        f1 = f1._replace(omega=(held - tb) / v.jw)
        aux = aux._replace(axle_torque=aux.torque - tb)
        return derivative(u._replace(brake=None, brake_held=tb)), f1, aux

    return hold
