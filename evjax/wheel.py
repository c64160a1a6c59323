"""Wheel kinematics, slips and wheel-spin dynamics (MODEL.md section 4).

Body frame at the CG, ISO 8855 (x forward, y left, z up; yaw rate r > 0
turning left). Wheels (FL, FR, RL, RR) sit at x = (lF, lF, -lR, -lR),
y = (bF/2, -bF/2, bR/2, -bR/2). Each wheel's own frame is the body frame
turned by its steer angle delta_i (delta for the front wheels, 0 rear).
Wheel spin omega > 0 rolls the car forward.

Per-wheel arrays have the wheel axis first: (4,) for one vehicle, (4, B)
when the scalar quantities carry batch axes (B,); see
:func:`evjax._math.wheelwise`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from evjax._math import maximum, sincos, wheelwise
from evjax.params import VehicleParams


def wheel_positions(vehicle: VehicleParams, like=0.0):
    """(x_i, y_i) of the four contact points in the body frame [m].

    Each is (4,), shaped by :func:`evjax._math.wheelwise` to broadcast with
    per-vehicle arrays shaped like ``like``.
    """
    x = jnp.stack([vehicle.lf, vehicle.lf, -vehicle.lr, -vehicle.lr])
    y = jnp.stack([vehicle.bf / 2, -vehicle.bf / 2, vehicle.br / 2, -vehicle.br / 2])
    return wheelwise(x, like), wheelwise(y, like)


def steer_angles(steer):
    """(cos, sin) of the four wheels' steer angles: front delta, rear 0.

    Args:
      steer: front road-wheel angle delta [rad] (scalar, or (B,)).

    Returns:
      (cos_d, sin_d), each (4,) (or (4, B)), wheels (FL, FR, RL, RR).
    """
    s, c = sincos(steer)
    one, zero = jnp.ones_like(c), jnp.zeros_like(s)
    return jnp.stack([c, c, one, one]), jnp.stack([s, s, zero, zero])


def contact_velocities(vehicle: VehicleParams, vx, vy, yaw_rate, cos_steer, sin_steer):
    """Velocities of the four contact points in the wheel frames [m/s].

        vx_i = vx - y_i r,   vy_i = vy + x_i r
        u_i =  vx_i cos(delta_i) + vy_i sin(delta_i)   (rolling direction)
        w_i = -vx_i sin(delta_i) + vy_i cos(delta_i)   (across the wheel)

    with delta_i = (delta, delta, 0, 0) (MODEL.md section 1: the front
    wheels steer, the rear do not), computed per axle: with
    vy_F = vy + lF r and e = r bF / 2,

        u_FL, u_FR = (vx cos delta + vy_F sin delta) -/+ e cos delta
        w_FL, w_FR = (vy_F cos delta - vx sin delta) +/- e sin delta
        u_RL, u_RR = vx -/+ r bR / 2,   w_RL = w_RR = vy - lR r

    Why per axle: the per-wheel formula (the tests' reference) multiplied
    the rear wheels by cos 0 and sin 0; this form compiles to fewer than
    half its element operations (``python -m benchmarks.op_breakdown``).

    Args:
      vehicle: vehicle parameters.
      vx, vy, yaw_rate: body velocities [m/s, m/s, rad/s] (scalars, or (B,)).
      cos_steer, sin_steer: cos and sin of the front road-wheel angle delta
        (shaped like ``vx``).

    Returns:
      (u, w), each (4,) (or (4, B)).
    """
    c, s = cos_steer, sin_steer
    vy_front = vy + vehicle.lf * yaw_rate
    u_front = vx * c + vy_front * s
    w_front = vy_front * c - vx * s
    e_front = (vehicle.bf / 2) * yaw_rate
    ec, es = e_front * c, e_front * s
    e_rear = (vehicle.br / 2) * yaw_rate
    w_rear = vy - vehicle.lr * yaw_rate
    u = jnp.stack([u_front - ec, u_front + ec, vx - e_rear, vx + e_rear])
    w = jnp.stack([w_front + es, w_front - es, w_rear, w_rear])
    return u, w


def slips(vehicle: VehicleParams, omega, u, w):
    """Slip ratio and tangent of the slip angle of one or more wheels.

    Slip ratio (paper eq. 15, with MODEL.md's floor):

        lambda = (R omega - u) / max(|R omega|, |u|, eps_v)

    Slip angle (paper eq. 14, alpha = delta - atan2(vy_i, vx_i) = -atan2(w, u)
    for forward motion), written as its tangent with the rolling speed
    floored:

        tan(alpha) = -w / max(|u|, eps_v)

    The floor keeps the slip-angle dynamics non-stiff at standstill (the
    linearised lateral eigenvalue stays below about sum(Cy) / (m eps_v)
    = 270 1/s) and bounds tan(alpha) where |alpha| would reach pi/2. Using
    |u| makes the lateral force oppose sideways sliding in reverse too.

    The derivatives are written out (:func:`_slips_jvp`).

    Returns:
      (slip, tan_alpha), shaped like ``omega``.
    """
    return _slips(vehicle.radius * omega, u, w, vehicle.eps_v)


def _slip_terms(r_omega, u, w, eps_v):
    """(slip, tan_alpha, |R omega|, |u|, max(|R omega|, |u|), den, floor) of :func:`_slips`."""
    abs_r, abs_u = jnp.abs(r_omega), jnp.abs(u)
    largest = maximum(abs_r, abs_u)
    den = maximum(largest, eps_v)
    floor = maximum(abs_u, eps_v)
    return (r_omega - u) / den, -w / floor, abs_r, abs_u, largest, den, floor


@jax.custom_jvp
def _slips(r_omega, u, w, eps_v):
    """:func:`slips` from R omega [m/s]."""
    return _slip_terms(r_omega, u, w, eps_v)[:2]


@_slips.defjvp
def _slips_jvp(primals, tangents):
    """The derivatives of :func:`_slips`, written out:

        lambda' = ((R omega)' - u' - lambda den') / den
        tan(alpha)' = (-w' - tan(alpha) floor') / floor

    where den' and floor' (floor = max(|u|, eps_v)) are the derivative of
    the term that is the largest, the first of the tied ones as
    :func:`evjax._math.maximum` takes it (|x|' = x' for x >= 0, else -x',
    as JAX's). These are JAX's own derivatives of the formulas (tested against
    them), in a handful of products where JAX's carried each ``abs`` and
    ``max`` as selects through the gradient.
    """
    r_omega, u, w, eps_v = primals
    dr, du, dw, deps = tangents
    slip, tan_alpha, abs_r, abs_u, largest, den, floor = _slip_terms(r_omega, u, w, eps_v)
    d_abs_r = jnp.where(r_omega >= 0.0, dr, -dr)
    d_abs_u = jnp.where(u >= 0.0, du, -du)
    d_floor = jnp.where(abs_u < eps_v, deps, d_abs_u)
    d_den = jnp.where(largest < eps_v, deps, jnp.where(abs_r < abs_u, d_abs_u, d_abs_r))
    dslip = (dr - du - slip * d_den) / den
    dtan = (-dw - tan_alpha * d_floor) / floor
    return (slip, tan_alpha), (dslip, dtan)


# Speed scale of the brake's stiction model tanh(omega / 0.1) [rad/s]
# (MODEL.md section 4).
BRAKE_OMEGA_SCALE = 0.1


def axle_torque(omega, drive_torque, brake_torque):
    """Torque on the wheel other than the tire's, T - Tb tanh(omega / 0.1) [N m].

    ``brake_torque`` None: no friction brake, T (the rollout of a
    manoeuvre without brake torques, :func:`evjax.simulator._uses_brakes`).
    """
    if brake_torque is None:
        return drive_torque
    return drive_torque - brake_torque * jnp.tanh(omega / BRAKE_OMEGA_SCALE)


def wheel_acceleration(vehicle: VehicleParams, omega, drive_torque, fx, brake_torque):
    """Wheel spin equation (MODEL.md section 4), per wheel [rad/s^2].

        Jw domega/dt = T - R Fx - Tb tanh(omega / 0.1)

    Args:
      vehicle: vehicle parameters.
      omega: wheel speed [rad/s].
      drive_torque: drive torque at the wheel T [N m].
      fx: longitudinal tire force [N].
      brake_torque: friction brake torque Tb >= 0 [N m].
    """
    with jax.named_scope("wheel"):
        return (axle_torque(omega, drive_torque, brake_torque) - vehicle.radius * fx) / vehicle.jw


def wheel_spin_rate(vehicle: VehicleParams, omega, u, dfx_dslip):
    """Decay rate of the wheel-spin mode from the tire, k = -d(domega/dt)/d omega >= 0 [1/s].

    From the spin equation and the slip ratio's definition:

        d lambda / d omega = (R / den) (u / (R omega) if |R omega| is the
                             largest term of den, else 1)
        k = R dFx/dlambda d lambda/d omega / Jw

    with den = max(|R omega|, |u|, eps_v), floored at 0 (a tire past its
    peak makes the mode unstable: that is physics, left to the explicit
    part). The drive torque's own dependence on omega (the power limit,
    a decay of P_max / (omega^2 Jw) < 15 1/s where it acts) is not stiff
    and is left out, and so are the friction brakes: the step finds their
    torque implicitly and holds it (:func:`held_brake_torque`).

    Args:
      vehicle: vehicle parameters.
      omega: wheel speed [rad/s].
      u: rolling speed of the wheel centre [m/s].
      dfx_dslip: slope of the tire's Fx with respect to the slip ratio [N].
    """
    r_omega = vehicle.radius * omega
    floor = maximum(jnp.abs(u), vehicle.eps_v)
    wheel_max = jnp.abs(r_omega) >= floor
    den = maximum(jnp.abs(r_omega), floor)
    dslip = (vehicle.radius / den) * jnp.where(wheel_max, u / jnp.where(wheel_max, r_omega, 1.0), 1.0)
    return maximum(vehicle.radius * dfx_dslip * dslip / vehicle.jw, 0.0)


#: Newton iterations of :func:`held_brake_torque` by dtype: from omega = 0
#: they converge to 2e-11 (8) and 1e-15 (10) of Tb at any step up to 10 ms
#: (tests/test_wheel.py against brentq).
HOLD_ITERATIONS = {"float32": 8, "float64": 10}


def held_brake_torque(vehicle: VehicleParams, omega, held_torque, k_tire, brake_torque, h):
    """The friction brake's torque over one step, from a backward-Euler wheel update [N m].

    The brake's stiction model Tb tanh(omega / s), s = 0.1 rad/s (MODEL.md
    section 4), is a Coulomb friction regularised over 0.1 rad/s: its slope
    Tb / (s Jw) is 2e4 1/s at 3 kN m, and it saturates within 0.3 rad/s. A
    step of 1 ms or more therefore crosses the whole tanh, which no explicit
    stage sequence resolves: a wheel braked past the tire's grip chattered
    around its hold point and the tangent map grew without bound. The
    brake torque is instead found implicitly, once per step, and held over
    the step like the drive torque: with A = T - R Fx (drive and tire
    torque at t_n) and the tire's spin rate k_t,

        Jw (1/h + k_t) (w - omega_n) = A - Tb tanh(w / s)

    is solved for w by Newton's method from w = 0, and the torque is
    Tb tanh(w / s). The equation is g(w) = a omega_n + A with
    a = Jw (1/h + k_t) and g(w) = a w + Tb tanh(w / s) odd, strictly
    increasing, concave for w > 0 and convex for w < 0; so the root is
    unique, and Newton's iterates from the inflection point 0 approach it
    monotonically, without overshoot, for any input. A held wheel then
    sits at the stick-slip equilibrium A(w) = Tb tanh(w / s), with the
    step's tangent a / (a + Tb sech^2(w / s) / s) in (0, 1); a brake
    saturated over the step (|w| >> s) is exact.

    The iterations carry no derivative; one last Newton step from their
    root carries it, so the derivatives are the implicit-function
    theorem's: dw = -dF / F'(w).

    Args:
      vehicle: vehicle parameters (``jw``).
      omega: wheel speed at t_n [rad/s].
      held_torque: A = T - R Fx at t_n [N m].
      k_tire: the tire's part of the wheel-spin rate, >= 0 [1/s].
      brake_torque: brake capacity Tb >= 0 [N m].
      h: step [s].

    Returns:
      The brake torque Tb tanh(w / s) to hold over the step [N m], shaped
      like ``omega``.
    """
    s = BRAKE_OMEGA_SCALE
    a = vehicle.jw * (1.0 / h + k_tire)

    def residual(w, a, held, tb, w0):
        th = jnp.tanh(w / s)
        return a * (w - w0) - held + tb * th, a + tb * (1.0 - th * th) / s

    args = jax.lax.stop_gradient((a, held_torque, brake_torque, omega))
    w = jnp.zeros_like(args[3] + args[1] + args[2])
    for _ in range(HOLD_ITERATIONS["float64" if w.dtype == jnp.float64 else "float32"]):
        f, df = residual(w, *args)
        w = w - f / df
    w = jax.lax.stop_gradient(w)
    f, df = residual(w, a, held_torque, brake_torque, omega)
    w = w - f / df  # the derivatives of the root (implicit-function theorem)
    return brake_torque * jnp.tanh(w / s)
