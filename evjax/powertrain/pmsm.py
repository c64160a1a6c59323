"""The in-wheel PMSM: its parameters, its equations and its torque references (MODEL.md section 6).

Each wheel has a permanent-magnet synchronous motor (the motor table of
MODEL.md section 6: the default PMSM of gym-electric-motor), fed by a
two-level voltage inverter and run under Direct Torque Control
(:mod:`evjax.powertrain.dtc`).

Frames and signs. Stator quantities are space vectors in the stationary
alpha-beta frame, alpha along phase a, with the amplitude-invariant Clarke
transform

    x_alpha = (2/3) (x_a - x_b / 2 - x_c / 2),   x_beta = (x_b - x_c) / sqrt(3)

so that a vector's length is the phase amplitude and the power into the
motor is 1.5 (v_alpha i_alpha + v_beta i_beta). The rotor (d) axis is at the
electrical angle theta_e from alpha, d theta_e / dt = omega_el = p G omega
(omega the wheel speed, G omega the motor's mechanical speed), and Park's
transform is x_d = cos(theta_e) x_alpha + sin(theta_e) x_beta,
x_q = -sin(theta_e) x_alpha + cos(theta_e) x_beta. Torques here are motor
torques (the wheel gets G times them), positive driving the car forward,
like the wheel torques of :mod:`evjax.powertrain.envelope`. SI units throughout (V, A, Wb,
ohm, H, N m, rad, s).

Model (MODEL.md section 6), per motor:

    d psi_s / dt = v_s - Rs i_s                       (stator frame)
    psi_d = psi_f + Ld i_d,  psi_q = Lq i_q           (rotor frame)
    Tm = 1.5 p (psi_alpha i_beta - psi_beta i_alpha) = 1.5 p (psi_f i_q + (Ld - Lq) i_d i_q)

Numerics. Over one sample the inverter holds its switches, so the stator
voltage is constant in the stator frame; the flux is integrated there with
Heun's method (the trapezoidal rule on the resistive drop; the voltage
itself is integrated exactly), the rotor angle exactly at constant speed.
The local error is about Ts^3 Rs |d^2 i/dt^2| / 12, far below the flux
band (Rs Ts / L is about 1e-3). Per-sample power means use the same
trapezoid, so the DC energy equals the mechanical energy, copper losses and
change of magnetic energy to the scheme's accuracy (tested to 1e-4).

Shapes. Every kernel is elementwise: one motor takes scalars; the simulator
passes the four wheels as (4,) arrays (or (4, B) for a batch, wheel axis
first, see :func:`evjax._math.wheelwise`). The sampling period ``ts`` and
the number of samples are static (Python floats and ints): they set the
loop length, like the vehicle step ``dt``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evjax._math import safe_norm, sincos

_SQRT3 = math.sqrt(3.0)

# Below this electrical speed [rad/s] the voltage cap Vdc / (sqrt(3) |omega_el|)
# on the flux reference is not evaluated (it would be above 1e5 Wb, far above
# any MTPA flux); it keeps the quotient finite at standstill.
_OMEGA_EL_FLOOR = 1e-3

# Newton iterations of the MTPA solve. From the asymptotic (large-current)
# guess the iteration converges from above after the first step; 6 reach
# float64 round-off over 0..2 Tm_max (tested against a bracketing solve).
_MTPA_ITERATIONS = 6


class MotorParams(NamedTuple):
    """Parameters of one in-wheel PMSM, its inverter and its DTC (MODEL.md section 6).

    The motor is gym-electric-motor's default PMSM (MODEL.md's motor table,
    *assumed*: the paper's Table 2 is missing); the DC bus voltage and the
    bands are MODEL.md's assumptions. The gear ratio G is
    :attr:`evjax.params.DriveParams.gear`; the DTC sampling period Ts is
    static (:class:`evjax.SimConfig` ``dtc_ts``, default 25 us), not a leaf,
    because it sets the number of samples per vehicle step.

    Attributes (all scalars):
      p: pole pairs [-] (3).
      rs: stator resistance Rs [ohm] (0.018).
      ld: d-axis inductance Ld [H] (0.37e-3).
      lq: q-axis inductance Lq [H] (1.2e-3; interior magnets, Lq > Ld).
      psi_f: magnet flux linkage [Wb] (0.066).
      j_rotor: rotor inertia [kg m^2] (0.0388; already inside the wheel's Jw
        through G^2, kept for reference and for gym-electric-motor).
      i_nom: nominal phase current amplitude [A] (240).
      i_max: peak phase current amplitude [A] (400).
      n_max: top motor speed [rad/s] (4000 rpm = 418.9 rad/s).
      vdc: DC bus voltage Vdc [V] (400, assumed).
      flux_band: half-width of the flux comparator, as a fraction of the
        flux reference [-] (0.01, MODEL.md: 1 % of the flux reference).
      torque_band: half-width of the torque comparator [N m] (3.2: 2 % of
        the rated torque of 160 N m).
      voltage_margin: fraction of the inverter's round-voltage limit
        Vdc / sqrt(3) that the flux reference may use in field weakening
        [-] (0.9; see :func:`flux_reference`).
      trim_rate: gain of the torque trim, the integral of the torque error
        added to the comparator's reference [1/s] (500: a 2 ms time
        constant; 0 gives Takahashi's plain DTC; see :func:`dtc_sample`).
      trim_limit: largest magnitude of the torque trim [N m] (16: 10 % of
        the rated torque).
    """

    p: jax.Array
    rs: jax.Array
    ld: jax.Array
    lq: jax.Array
    psi_f: jax.Array
    j_rotor: jax.Array
    i_nom: jax.Array
    i_max: jax.Array
    n_max: jax.Array
    vdc: jax.Array
    flux_band: jax.Array
    torque_band: jax.Array
    voltage_margin: jax.Array
    trim_rate: jax.Array
    trim_limit: jax.Array


def default_motor_params(*, dtype=None) -> MotorParams:
    """The motor table of MODEL.md section 6 as :class:`MotorParams`.

    Args:
      dtype: floating dtype of the leaves; default JAX's default float.
    """
    if dtype is None:
        dtype = jnp.asarray(0.0).dtype
    values = dict(
        p=3.0, rs=0.018, ld=0.37e-3, lq=1.2e-3, psi_f=0.066, j_rotor=0.0388, i_nom=240.0, i_max=400.0,
        n_max=4000.0 * 2.0 * math.pi / 60.0, vdc=400.0, flux_band=0.01, torque_band=0.02 * 160.0,
        voltage_margin=0.9, trim_rate=500.0, trim_limit=16.0,
    )
    return MotorParams(**{k: jnp.asarray(v, dtype=dtype) for k, v in values.items()})


#: Range rules of :func:`evjax.params.validate_params` for ``params.motor``:
#: field -> (lower bound, strict?); the relations between fields are checked
#: by :func:`check_motor_relations`.
MOTOR_RULES = dict(
    p=(0.0, True), rs=(0.0, True), ld=(0.0, True), lq=(0.0, True), psi_f=(0.0, True),
    j_rotor=(0.0, False), i_nom=(0.0, True), i_max=(0.0, True), n_max=(0.0, True), vdc=(0.0, True),
    flux_band=(0.0, True), torque_band=(0.0, True), voltage_margin=(0.0, True), trim_rate=(0.0, False),
    trim_limit=(0.0, False),
)


def check_motor_relations(motor: MotorParams) -> None:
    """Raise ``ValueError`` naming the field if the motor's values contradict each other.

    Requires concrete values (called by :func:`evjax.params.validate_params`
    after the range rules): Lq >= Ld (the MTPA formula of MODEL.md is for
    interior or surface magnets, Ld <= Lq), i_nom <= i_max, flux_band < 1,
    voltage_margin <= 1.
    """
    ld, lq = np.asarray(motor.ld), np.asarray(motor.lq)
    if np.any(lq < ld):
        raise ValueError(f"motor.lq: must be >= motor.ld ({ld.tolist()}), got {lq.tolist()}")
    i_nom, i_max = np.asarray(motor.i_nom), np.asarray(motor.i_max)
    if np.any(i_nom > i_max):
        raise ValueError(f"motor.i_nom: must be <= motor.i_max ({i_max.tolist()}), got {i_nom.tolist()}")
    band = np.asarray(motor.flux_band)
    if np.any(band >= 1.0):
        raise ValueError(f"motor.flux_band: must be < 1, got {band.tolist()}")
    margin = np.asarray(motor.voltage_margin)
    if np.any(margin > 1.0):
        raise ValueError(f"motor.voltage_margin: must be <= 1, got {margin.tolist()}")



# ----------------------------------------------------------------------------
# The PMSM


def park(x_alpha, x_beta, cos_t, sin_t):
    """Stator frame -> rotor frame: (x_d, x_q) for the rotor angle's cos and sin."""
    return cos_t * x_alpha + sin_t * x_beta, -sin_t * x_alpha + cos_t * x_beta


def inverse_park(x_d, x_q, cos_t, sin_t):
    """Rotor frame -> stator frame: (x_alpha, x_beta)."""
    return cos_t * x_d - sin_t * x_q, sin_t * x_d + cos_t * x_q


def phase_values(x_alpha, x_beta):
    """Inverse Clarke transform (amplitude-invariant, no zero sequence): (x_a, x_b, x_c)."""
    half, root = -0.5 * x_alpha, 0.5 * _SQRT3 * x_beta
    return x_alpha, half + root, half - root


def currents_from_flux(motor: MotorParams, psi_alpha, psi_beta, cos_t, sin_t):
    """Stator current from stator flux and rotor angle (MODEL.md section 6).

        (psi_d, psi_q) = park(psi_s, theta_e),
        i_d = (psi_d - psi_f) / Ld,  i_q = psi_q / Lq

    Returns:
      (i_alpha, i_beta, i_d, i_q) [A].
    """
    psi_d, psi_q = park(psi_alpha, psi_beta, cos_t, sin_t)
    i_d = (psi_d - motor.psi_f) / motor.ld
    i_q = psi_q / motor.lq
    i_alpha, i_beta = inverse_park(i_d, i_q, cos_t, sin_t)
    return i_alpha, i_beta, i_d, i_q


def electromagnetic_torque(motor: MotorParams, psi_alpha, psi_beta, i_alpha, i_beta):
    """Motor torque Tm = 1.5 p (psi_alpha i_beta - psi_beta i_alpha) [N m]."""
    return 1.5 * motor.p * (psi_alpha * i_beta - psi_beta * i_alpha)


def magnetic_energy(motor: MotorParams, i_d, i_q):
    """Energy stored in the stator inductances, 1.5 (Ld i_d^2 + Lq i_q^2) / 2 [J].

    With it, power balance reads 1.5 v.i = 1.5 Rs |i|^2 + dW/dt + Tm omega_m
    (the magnet's flux stores no energy that the currents can change).
    """
    return 0.75 * (motor.ld * i_d * i_d + motor.lq * i_q * i_q)


def wrap_angle(theta):
    """theta wrapped to [-pi, pi) (keeps float32 resolution over long runs)."""
    return theta - (2.0 * math.pi) * jnp.floor((theta + math.pi) / (2.0 * math.pi))


def pmsm_step(motor: MotorParams, psi_alpha, psi_beta, i_alpha, i_beta, theta, v_alpha, v_beta, omega_el, ts):
    """Advance one motor by one sample at a constant stator voltage and speed.

    Heun's method on d psi_s/dt = v_s - Rs i_s(psi_s, theta_e) in the
    stator frame, where v_s is constant over the sample; theta_e advances
    exactly, theta_e + omega_el ts:

        psi* = psi_n + ts (v - Rs i_n),  i* = i(psi*, theta_{n+1})
        psi_{n+1} = psi_n + ts (v - Rs (i_n + i*) / 2),  i_{n+1} = i(psi_{n+1}, theta_{n+1})

    Args:
      motor: motor parameters.
      psi_alpha, psi_beta: stator flux at t_n [Wb].
      i_alpha, i_beta: stator current at t_n [A] (consistent with the flux).
      theta: electrical rotor angle at t_n [rad].
      v_alpha, v_beta: stator voltage held over the sample [V].
      omega_el: electrical rotor speed p G omega [rad/s], held.
      ts: sample period [s].

    Returns:
      (psi_alpha, psi_beta, i_alpha, i_beta, theta, i_d, i_q) at t_n + ts,
      theta wrapped to [-pi, pi).
    """
    theta1 = wrap_angle(theta + omega_el * ts)
    s1, c1 = sincos(theta1)
    pa_pred = psi_alpha + ts * (v_alpha - motor.rs * i_alpha)
    pb_pred = psi_beta + ts * (v_beta - motor.rs * i_beta)
    ia_pred, ib_pred, _, _ = currents_from_flux(motor, pa_pred, pb_pred, c1, s1)
    pa1 = psi_alpha + ts * (v_alpha - 0.5 * motor.rs * (i_alpha + ia_pred))
    pb1 = psi_beta + ts * (v_beta - 0.5 * motor.rs * (i_beta + ib_pred))
    ia1, ib1, id1, iq1 = currents_from_flux(motor, pa1, pb1, c1, s1)
    return pa1, pb1, ia1, ib1, theta1, id1, iq1


# ----------------------------------------------------------------------------
# References


def mtpa_currents(motor: MotorParams, torque):
    """The maximum-torque-per-ampere currents of a motor torque (MODEL.md section 6).

        i_d = psi_f / (2 (Lq - Ld)) - sqrt(psi_f^2 / (4 (Lq - Ld)^2) + i_q^2)
        Tm = 1.5 p (psi_f + (Ld - Lq) i_d) i_q

    i_d is written in the equivalent form -b i_q^2 / (1 + sqrt(1 + b^2 i_q^2)),
    b = 2 (Lq - Ld) / psi_f, which stays finite for a surface magnet
    (Ld = Lq: i_d = 0). i_q solves the torque equation by Newton's method
    from the large-current asymptote Tm = 1.5 p (psi_f + (Lq - Ld) |i_q|) i_q.

    Args:
      motor: motor parameters.
      torque: motor torque [N m], either sign.

    Returns:
      (i_d, i_q) [A]; i_d <= 0, i_q of the torque's sign.
    """
    c = motor.lq - motor.ld
    b = 2.0 * c / motor.psi_f
    tau = torque / (1.5 * motor.p)  # = (psi_f - c i_d) i_q

    def i_d_of(i_q):
        return -b * i_q * i_q / (1.0 + jnp.sqrt(1.0 + (b * i_q) ** 2))

    i_q = 2.0 * tau / (motor.psi_f + jnp.sqrt(motor.psi_f**2 + 4.0 * c * jnp.abs(tau)))
    for _ in range(_MTPA_ITERATIONS):
        root = jnp.sqrt(1.0 + (b * i_q) ** 2)
        i_d = -b * i_q * i_q / (1.0 + root)
        # d i_d / d i_q = -b i_q / root, so d[(psi_f - c i_d) i_q]/d i_q:
        slope = motor.psi_f - c * i_d + c * b * i_q * i_q / root
        i_q = i_q - ((motor.psi_f - c * i_d) * i_q - tau) / slope
    return i_d_of(i_q), i_q


def flux_reference(motor: MotorParams, torque, omega_el):
    """Stator flux reference: the MTPA flux, capped by the voltage (MODEL.md section 6).

        psi_mtpa = sqrt((psi_f + Ld i_d)^2 + (Lq i_q)^2)   at the MTPA currents of ``torque``
        psi_ref = min(psi_mtpa, Vdc / (sqrt(3) |omega_el|))

    Vdc / sqrt(3) is the largest voltage the two-level inverter holds in
    every direction (the circle inscribed in its hexagon), so above that
    speed the flux is weakened to it.

    Args:
      motor: motor parameters.
      torque: motor torque reference [N m].
      omega_el: electrical rotor speed p G omega [rad/s].

    Returns:
      psi_ref [Wb].
    """
    i_d, i_q = mtpa_currents(motor, torque)
    psi_mtpa = safe_norm(motor.psi_f + motor.ld * i_d, motor.lq * i_q)
    cap = motor.voltage_margin * motor.vdc / (_SQRT3 * jnp.maximum(jnp.abs(omega_el), _OMEGA_EL_FLOOR))
    return jnp.minimum(psi_mtpa, cap)
