"""The in-wheel PMSM under Direct Torque Control: the 'dtc' drive of MODEL.md section 6.

Each wheel has a permanent-magnet synchronous motor (the motor table of
MODEL.md section 6: the default PMSM of gym-electric-motor), fed by a
two-level voltage inverter from the DC bus and run by Takahashi's Direct
Torque Control, sampled every Ts (25 us by default).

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
like the wheel torques of :mod:`evjax.drive`. SI units throughout (V, A, Wb,
ohm, H, N m, rad, s).

Model (MODEL.md section 6), per motor:

    d psi_s / dt = v_s - Rs i_s                       (stator frame)
    psi_d = psi_f + Ld i_d,  psi_q = Lq i_q           (rotor frame)
    Tm = 1.5 p (psi_alpha i_beta - psi_beta i_alpha) = 1.5 p (psi_f i_q + (Ld - Lq) i_d i_q)

DTC, once per sample: a two-level flux comparator and a three-level torque
comparator, both with memory, and the flux vector's sector k = 1..6 pick the
inverter's voltage vector from Takahashi's table (:data:`SWITCHING_TABLE`).
The comparators switch at +-band, i.e. the bands are half-widths: the flux
band is ``flux_band`` times the flux reference, the torque band
``torque_band`` N m. A comparator acts only once per sample, so the flux
stays within its band plus one sample's change ((2/3) Vdc Ts = 6.7 mWb at
25 us) and the torque within its band plus one sample's change (MODEL.md's
note on bands). The three-level torque comparator holds (zero vector) once
the torque has crossed its reference, so at a steady positive speed the
torque rides between T_ref - band and T_ref (its mean about half a band
below the reference), at a negative speed between T_ref and T_ref + band.
There is no computation delay: the vector chosen from the sample at t_n is
applied on [t_n, t_n + Ts). Of the two zero vectors the one needing fewer
commutations from the present switch state is used (000 after a state with
at most one upper switch on, else 111).

Numerics. Over one sample the inverter holds its switches, so the stator
voltage is constant in the stator frame; the flux is integrated there with
Heun's method (the trapezoidal rule on the resistive drop; the voltage
itself is integrated exactly), the rotor angle exactly at constant speed.
The local error is about Ts^3 Rs |d^2 i/dt^2| / 12, far below the flux
band (Rs Ts / L is about 1e-3). Per-sample power means use the same
trapezoid, so the DC energy equals the mechanical energy, copper losses and
change of magnetic energy to the scheme's accuracy (tested to 1e-4).

Gradients. The switching is discrete: automatic differentiation sees
the flux and currents respond to a *fixed* sequence of voltage vectors and
not the switching instants move, so gradients through the 'dtc' drive are
finite but not meaningful as sensitivities of the mean torque. Fitting and
observer tuning use the 'ideal' or 'lag' drive, or measured torques;
'dtc' is for realistic simulation and for generating reference logs.

Shapes. Every kernel is elementwise: one motor takes scalars; the simulator
passes the four wheels as (4,) arrays (or (4, B) for a batch, wheel axis
first, see :func:`evjax._math.wheelwise`). The sampling period ``ts`` and
the number of samples are static (Python floats and ints): they set the
loop length, like the vehicle step ``dt``.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evjax._jit import jit
from evjax._math import safe_atan2, safe_norm, sincos

_SQRT3 = math.sqrt(3.0)

#: Default DTC sampling period Ts [s] (MODEL.md motor table: 25 us).
DEFAULT_TS = 25e-6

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
# The inverter and Takahashi's table

#: Switch states of the voltage vectors V0..V7 as 3-bit integers
#: 4 Sa + 2 Sb + Sc (MODEL.md: V1 = 100, V2 = 110, V3 = 010, V4 = 011,
#: V5 = 001, V6 = 101; V0 = 000 and V7 = 111 are the zero vectors).
VECTOR_SWITCHES = np.array([0b000, 0b100, 0b110, 0b010, 0b011, 0b001, 0b101, 0b111], dtype=np.int32)

#: The inverse of :data:`VECTOR_SWITCHES`: switch state -> vector number 0..7.
SWITCHES_VECTOR = np.argsort(VECTOR_SWITCHES).astype(np.int32)

#: Takahashi's switching table (MODEL.md section 6), shape (6, 6): rows are
#: the comparator outputs (flux, torque) in the order (increase, increase),
#: (increase, hold), (increase, decrease), (decrease, increase),
#: (decrease, hold), (decrease, decrease); columns the flux sectors k = 1..6;
#: entries the active vector number j = 1..6, or 0 for a zero vector
#: (V0 or V7, chosen by the commutation count). Row by row: V(k+1), zero,
#: V(k-1), V(k+2), zero, V(k-2), indices mod 6.
SWITCHING_TABLE = np.array(
    [
        [2, 3, 4, 5, 6, 1],
        [0, 0, 0, 0, 0, 0],
        [6, 1, 2, 3, 4, 5],
        [3, 4, 5, 6, 1, 2],
        [0, 0, 0, 0, 0, 0],
        [5, 6, 1, 2, 3, 4],
    ],
    dtype=np.int32,
)

FLUX_INCREASE, FLUX_DECREASE = 1, 0
TORQUE_INCREASE, TORQUE_HOLD, TORQUE_DECREASE = 1, 0, -1


def table_row(flux_cmp, torque_cmp):
    """Row of :data:`SWITCHING_TABLE` for the comparator outputs (int arrays)."""
    return 3 * (1 - flux_cmp) + (1 - torque_cmp)


def switch_bits(switches):
    """(Sa, Sb, Sc) in {0, 1} of a 3-bit switch state 4 Sa + 2 Sb + Sc."""
    return (switches >> 2) & 1, (switches >> 1) & 1, switches & 1


def commutations(old, new):
    """Number of inverter legs that switch between two switch states (0..3)."""
    a, b, c = switch_bits(old ^ new)
    return a + b + c


def inverter_voltage(vdc, switches):
    """Stator voltage vector of a switch state [V].

    The phase-to-neutral voltages of a star-connected motor are
    Vdc (S_x - (Sa + Sb + Sc) / 3); their Clarke transform is

        v_alpha = (Vdc / 3) (2 Sa - Sb - Sc),  v_beta = (Vdc / sqrt(3)) (Sb - Sc)

    which puts V_j at (2/3) Vdc exp(i (j - 1) pi / 3) and the zero vectors
    at 0 (MODEL.md section 6).

    Args:
      vdc: DC bus voltage [V].
      switches: int switch state(s) 4 Sa + 2 Sb + Sc.

    Returns:
      (v_alpha, v_beta) [V], in the dtype of ``vdc``.
    """
    sa, sb, sc = switch_bits(switches)
    dtype = jnp.result_type(vdc)
    sa, sb, sc = (x.astype(dtype) for x in (sa, sb, sc))
    return vdc * (2.0 * sa - sb - sc) / 3.0, vdc * (sb - sc) / _SQRT3


def flux_sector(psi_alpha, psi_beta):
    """Sector k = 1..6 of the flux vector; sector k spans (k - 1) 60 deg +- 30 deg.

    The sector is the direction (k - 1) 60 deg onto which the vector has
    the largest projection, found from three projections without an atan2.
    """
    half, root = 0.5 * psi_alpha, 0.5 * _SQRT3 * psi_beta
    p0, p1, p2 = psi_alpha, half + root, root - half  # onto 0, 60 and 120 degrees
    proj = jnp.stack([p0, p1, p2, -p0, -p1, -p2])
    return (jnp.argmax(proj, axis=0) + 1).astype(jnp.int32)


def flux_comparator(previous, error, band):
    """Two-level flux hysteresis comparator with memory.

    Increase (1) once the flux error psi_ref - |psi_s| reaches +band,
    decrease (0) once it reaches -band, otherwise keep the previous output.

    Args:
      previous: int comparator output of the last sample (1 or 0).
      error: psi_ref - |psi_s| [Wb].
      band: half-width [Wb].
    """
    return jnp.where(error >= band, FLUX_INCREASE, jnp.where(error <= -band, FLUX_DECREASE, previous))


def torque_comparator(previous, error, band):
    """Three-level torque hysteresis comparator with memory.

    With the error e = T_ref - Tm: increase (1) once e >= band, decrease
    (-1) once e <= -band; an increase holds (0) once the torque reaches its
    reference (e <= 0), a decrease once e >= 0; otherwise the previous
    output is kept.

    Args:
      previous: int comparator output of the last sample (1, 0 or -1).
      error: T_ref - Tm [N m].
      band: half-width [N m].
    """
    hold = ((previous == TORQUE_INCREASE) & (error <= 0)) | ((previous == TORQUE_DECREASE) & (error >= 0))
    keep = jnp.where(hold, TORQUE_HOLD, previous)
    return jnp.where(error >= band, TORQUE_INCREASE, jnp.where(error <= -band, TORQUE_DECREASE, keep))


def select_switches(flux_cmp, torque_cmp, sector, previous):
    """The inverter's next switch state from Takahashi's table.

    Args:
      flux_cmp: flux comparator output (1 increase, 0 decrease).
      torque_cmp: torque comparator output (1, 0, -1).
      sector: flux sector 1..6.
      previous: the present switch state (3-bit int), which picks the zero
        vector needing fewer commutations.

    Returns:
      The switch state 4 Sa + 2 Sb + Sc (int32).
    """
    table = jnp.asarray(SWITCHING_TABLE.reshape(-1))
    vector = jnp.take(table, table_row(flux_cmp, torque_cmp) * 6 + (sector - 1))
    active = jnp.take(jnp.asarray(VECTOR_SWITCHES), vector)
    upper_on = sum(switch_bits(previous))
    zero = jnp.where(upper_on <= 1, VECTOR_SWITCHES[0], VECTOR_SWITCHES[7])
    return jnp.where(vector == 0, zero, active).astype(jnp.int32)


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


def _wrap_angle(theta):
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
    theta1 = _wrap_angle(theta + omega_el * ts)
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


# ----------------------------------------------------------------------------
# State and one DTC sample


class MotorState(NamedTuple):
    """State of one motor, its inverter and its DTC (per wheel: (4,) arrays).

    Attributes:
      psi_alpha, psi_beta: stator flux linkage in the stator frame [Wb].
      i_alpha, i_beta: stator current [A], carried with the flux (it is
        the function :func:`currents_from_flux` of flux and angle) so that
        each sample evaluates the currents once.
      theta: electrical rotor angle theta_e in [-pi, pi) [rad].
      trim: torque trim added to the comparator's reference [N m].
      flux_cmp: flux comparator output, 1 increase / 0 decrease (int32).
      torque_cmp: torque comparator output, 1 / 0 / -1 (int32).
      switches: inverter switch state 4 Sa + 2 Sb + Sc (int32).
    """

    psi_alpha: jax.Array
    psi_beta: jax.Array
    i_alpha: jax.Array
    i_beta: jax.Array
    theta: jax.Array
    trim: jax.Array
    flux_cmp: jax.Array
    torque_cmp: jax.Array
    switches: jax.Array


def initial_motor_state(motor: MotorParams, shape=(), *, theta=0.0) -> MotorState:
    """A motor at rest electrically: zero current, the flux of the magnet.

    The stator flux is psi_f along the rotor's d axis at angle ``theta``,
    the inverter in state 000, comparators at 'increase flux' and 'hold
    torque'.

    Args:
      motor: motor parameters (their dtype is the state's).
      shape: shape of every field, e.g. (4,) for the four wheels.
      theta: initial electrical rotor angle(s) [rad], broadcast to ``shape``.
    """
    dtype = jnp.result_type(motor.psi_f)
    theta = jnp.broadcast_to(jnp.asarray(theta, dtype), shape)
    psi_f = jnp.broadcast_to(motor.psi_f, shape).astype(dtype)
    zero = jnp.zeros(shape, dtype)
    izero = jnp.zeros(shape, jnp.int32)
    return MotorState(
        psi_alpha=psi_f * jnp.cos(theta), psi_beta=psi_f * jnp.sin(theta), i_alpha=zero, i_beta=zero,
        theta=_wrap_angle(theta), trim=zero, flux_cmp=izero + FLUX_INCREASE, torque_cmp=izero + TORQUE_HOLD,
        switches=izero + VECTOR_SWITCHES[0],
    )


class SampleInfo(NamedTuple):
    """What one DTC sample decides and what the motor does over it.

    Values at the sample start t_n unless noted.

    Attributes:
      torque: Tm at t_n [N m].
      torque_end: Tm at t_n + Ts [N m].
      flux: |psi_s| at t_n [Wb].
      flux_cmp, torque_cmp: comparator outputs at t_n (int32).
      sector: flux sector 1..6 at t_n (int32).
      switches: switch state applied over [t_n, t_n + Ts) (int32).
      commutations: legs switched at t_n (int32, 0..3).
      v_alpha, v_beta: stator voltage over the sample [V].
      dc_power: mean DC-bus power over the sample, 1.5 v.(i_n + i_{n+1}) / 2 [W].
      copper_loss: mean copper loss over the sample,
        1.5 Rs (|i_n|^2 + |i_{n+1}|^2) / 2 [W].
    """

    torque: jax.Array
    torque_end: jax.Array
    flux: jax.Array
    flux_cmp: jax.Array
    torque_cmp: jax.Array
    sector: jax.Array
    switches: jax.Array
    commutations: jax.Array
    v_alpha: jax.Array
    v_beta: jax.Array
    dc_power: jax.Array
    copper_loss: jax.Array


def dtc_sample(motor: MotorParams, state: MotorState, torque_ref, psi_ref, omega_el, ts):
    """One DTC sample: measure, compare, switch, and advance the motor by ``ts``.

    Args:
      motor: motor parameters.
      state: motor state at t_n.
      torque_ref: motor torque reference [N m].
      psi_ref: stator flux reference [Wb] (:func:`flux_reference`).
      omega_el: electrical rotor speed [rad/s], held over the sample.
      ts: sample period [s] (static or traced).

    Returns:
      (state at t_n + ts, :class:`SampleInfo`).
    """
    with jax.named_scope("motor_dtc"):
        pa, pb, ia, ib = state.psi_alpha, state.psi_beta, state.i_alpha, state.i_beta
        torque = electromagnetic_torque(motor, pa, pb, ia, ib)
        flux = safe_norm(pa, pb)
        flux_cmp = flux_comparator(state.flux_cmp, psi_ref - flux, motor.flux_band * psi_ref)
        error = torque_ref - torque
        torque_cmp = torque_comparator(state.torque_cmp, error + state.trim, motor.torque_band)
        trim = jnp.clip(state.trim + (ts * motor.trim_rate) * error, -motor.trim_limit, motor.trim_limit)
        sector = flux_sector(pa, pb)
        switches = select_switches(flux_cmp, torque_cmp, sector, state.switches)
        v_alpha, v_beta = inverter_voltage(motor.vdc, switches)
        pa1, pb1, ia1, ib1, theta1, _, _ = pmsm_step(
            motor, pa, pb, ia, ib, state.theta, v_alpha, v_beta, omega_el, ts
        )
        torque_end = electromagnetic_torque(motor, pa1, pb1, ia1, ib1)
        dc_power = 0.75 * (v_alpha * (ia + ia1) + v_beta * (ib + ib1))
        copper = 0.75 * motor.rs * (ia * ia + ib * ib + ia1 * ia1 + ib1 * ib1)
    new_state = MotorState(
        psi_alpha=pa1, psi_beta=pb1, i_alpha=ia1, i_beta=ib1, theta=theta1, trim=trim,
        flux_cmp=flux_cmp.astype(jnp.int32), torque_cmp=torque_cmp.astype(jnp.int32), switches=switches,
    )
    info = SampleInfo(
        torque=torque, torque_end=torque_end, flux=flux, flux_cmp=new_state.flux_cmp,
        torque_cmp=new_state.torque_cmp, sector=sector, switches=switches,
        commutations=commutations(state.switches, switches), v_alpha=v_alpha, v_beta=v_beta,
        dc_power=dc_power, copper_loss=copper,
    )
    return new_state, info


# ----------------------------------------------------------------------------
# Outputs


class MotorSamples(NamedTuple):
    """Motor-rate outputs: one row per DTC sample t_n = t0 + n Ts.

    Instantaneous values are at the sample start t_n; ``vector``,
    ``switches``, ``v_alpha``, ``v_beta`` are what the inverter applies on
    [t_n, t_n + Ts), and the powers are means over that interval. Shapes:
    (N,) for one motor, (N, 4) per wheel from the simulator.

    Attributes:
      time: t_n [s].
      torque: electromagnetic motor torque Tm [N m].
      torque_ref: motor torque reference [N m].
      flux: stator flux magnitude |psi_s| [Wb].
      flux_angle: stator flux angle in the stator frame [rad].
      flux_ref: stator flux reference [Wb].
      psi_alpha, psi_beta: stator flux [Wb].
      theta: electrical rotor angle [rad].
      i_alpha, i_beta: stator current in the stator frame [A].
      i_d, i_q: stator current in the rotor frame [A].
      i_a, i_b, i_c: phase currents [A].
      flux_cmp, torque_cmp: comparator outputs (int32).
      sector: flux sector 1..6 (int32).
      vector: voltage vector number 0..7 applied (V0, V7 zero) (int32).
      switches: switch state 4 Sa + 2 Sb + Sc applied (int32).
      commutations: legs switched at t_n (int32).
      v_alpha, v_beta: stator voltage applied [V].
      dc_power: mean DC-bus power over the sample [W].
      copper_loss: mean copper loss over the sample [W].
    """

    time: jax.Array
    torque: jax.Array
    torque_ref: jax.Array
    flux: jax.Array
    flux_angle: jax.Array
    flux_ref: jax.Array
    psi_alpha: jax.Array
    psi_beta: jax.Array
    theta: jax.Array
    i_alpha: jax.Array
    i_beta: jax.Array
    i_d: jax.Array
    i_q: jax.Array
    i_a: jax.Array
    i_b: jax.Array
    i_c: jax.Array
    flux_cmp: jax.Array
    torque_cmp: jax.Array
    sector: jax.Array
    vector: jax.Array
    switches: jax.Array
    commutations: jax.Array
    v_alpha: jax.Array
    v_beta: jax.Array
    dc_power: jax.Array
    copper_loss: jax.Array


def _samples(motor, state, info, time, torque_ref, psi_ref):
    """:class:`MotorSamples` row from the state at t_n and the sample's info."""
    s, c = sincos(state.theta)
    i_d, i_q = park(state.i_alpha, state.i_beta, c, s)
    i_a, i_b, i_c = phase_values(state.i_alpha, state.i_beta)
    shape = jnp.shape(info.torque)
    return MotorSamples(
        time=jnp.broadcast_to(time, shape), torque=info.torque,
        torque_ref=jnp.broadcast_to(torque_ref, shape),
        flux=info.flux, flux_angle=safe_atan2(state.psi_beta, state.psi_alpha),
        flux_ref=jnp.broadcast_to(psi_ref, shape), psi_alpha=state.psi_alpha, psi_beta=state.psi_beta,
        theta=state.theta, i_alpha=state.i_alpha, i_beta=state.i_beta, i_d=i_d, i_q=i_q, i_a=i_a, i_b=i_b,
        i_c=i_c, flux_cmp=info.flux_cmp, torque_cmp=info.torque_cmp, sector=info.sector,
        vector=jnp.take(jnp.asarray(SWITCHES_VECTOR), info.switches), switches=info.switches,
        commutations=info.commutations, v_alpha=info.v_alpha, v_beta=info.v_beta, dc_power=info.dc_power,
        copper_loss=info.copper_loss,
    )


class MotorTrajectory(NamedTuple):
    """Vehicle-rate motor outputs of the 'dtc' drive: one row per vehicle step.

    Row k describes the step [t_k, t_k + dt): instantaneous values at t_k
    (like :class:`evjax.Trajectory`), aggregates over the step's dt / Ts
    samples. Per-wheel fields are (T, 4), wheels (FL, FR, RL, RR); a batch
    adds a leading axis. Torques are motor torques (the wheel gets G times).

    Attributes:
      torque: step-mean electromagnetic torque [N m] (G times it is the
        wheel torque the vehicle integrator applies over the step).
      torque_min, torque_max: extremes of the sampled torque over the step [N m].
      torque_ref: motor torque reference (the request clamped to the
        torque-speed envelope, divided by G) [N m].
      flux: stator flux magnitude at t_k [Wb].
      flux_angle: stator flux angle at t_k [rad].
      flux_ref: stator flux reference [Wb].
      i_d, i_q: stator current in the rotor frame at t_k [A].
      i_a, i_b, i_c: phase currents at t_k [A].
      vector: voltage vector number (0..7) applied in the step's first sample.
      v_alpha, v_beta: step-mean stator voltage vector [V].
      switchings: leg commutations in the step, all three legs (int32).
      switching_frequency: average switching frequency per inverter leg over
        the step, switchings / (3 dt) [Hz].
      copper_loss: step-mean copper loss 1.5 Rs |i|^2 [W].
      dc_power: step-mean power drawn from the DC bus [W].
    """

    torque: jax.Array
    torque_min: jax.Array
    torque_max: jax.Array
    torque_ref: jax.Array
    flux: jax.Array
    flux_angle: jax.Array
    flux_ref: jax.Array
    i_d: jax.Array
    i_q: jax.Array
    i_a: jax.Array
    i_b: jax.Array
    i_c: jax.Array
    vector: jax.Array
    v_alpha: jax.Array
    v_beta: jax.Array
    switchings: jax.Array
    switching_frequency: jax.Array
    copper_loss: jax.Array
    dc_power: jax.Array


def num_samples(dt: float, ts: float) -> int:
    """dt / ts as an int; ``ValueError`` unless dt is a whole multiple of ts."""
    if not (isinstance(ts, (int, float)) and ts > 0 and math.isfinite(ts)):
        raise ValueError(f"config.dtc_ts: must be a positive finite float, got {ts!r}")
    n = int(round(dt / ts))
    if n < 1 or abs(n * ts - dt) > 1e-9 * dt:
        raise ValueError(
            f"config.dtc_ts: the vehicle step dt = {dt!r} s must be a whole multiple of the DTC "
            f"sampling period {ts!r} s"
        )
    return n


def dtc_interval(motor: MotorParams, state: MotorState, torque_ref, psi_ref, omega_el, *, ts: float, n: int,
                 t0=0.0, samples: bool = False):
    """``n`` DTC samples at held references and speed (one vehicle step).

    The wheel speed (so omega_el) and the references are held from the
    start of the interval, as the vehicle integrator holds the step-mean
    torque this returns.

    Args:
      motor: motor parameters.
      state: motor state at t0.
      torque_ref: motor torque reference [N m].
      psi_ref: flux reference [Wb].
      omega_el: electrical rotor speed [rad/s].
      ts: sampling period [s] (static).
      n: number of samples (static).
      t0: start time [s] (only for ``samples``' time stamps).
      samples: also return every sample as :class:`MotorSamples` (leading axis n).

    Returns:
      (state at t0 + n ts, :class:`MotorTrajectory` row for the interval,
      :class:`MotorSamples` or None).
    """
    start = state
    shape = jnp.shape(state.psi_alpha)
    dtype = state.psi_alpha.dtype
    acc0 = dict(
        torque=jnp.zeros(shape, dtype), torque_min=jnp.full(shape, jnp.inf, dtype),
        torque_max=jnp.full(shape, -jnp.inf, dtype), v_alpha=jnp.zeros(shape, dtype),
        v_beta=jnp.zeros(shape, dtype), switchings=jnp.zeros(shape, jnp.int32),
        copper_loss=jnp.zeros(shape, dtype), dc_power=jnp.zeros(shape, dtype),
        vector=jnp.zeros(shape, jnp.int32),
    )

    def body(carry, k):
        st, acc = carry
        st1, info = dtc_sample(motor, st, torque_ref, psi_ref, omega_el, ts)
        acc = dict(
            torque=acc["torque"] + 0.5 * (info.torque + info.torque_end),
            torque_min=jnp.minimum(acc["torque_min"], info.torque),
            torque_max=jnp.maximum(acc["torque_max"], info.torque),
            v_alpha=acc["v_alpha"] + info.v_alpha, v_beta=acc["v_beta"] + info.v_beta,
            switchings=acc["switchings"] + info.commutations,
            copper_loss=acc["copper_loss"] + info.copper_loss, dc_power=acc["dc_power"] + info.dc_power,
            vector=jnp.where(k == 0, jnp.take(jnp.asarray(SWITCHES_VECTOR), info.switches), acc["vector"]),
        )
        row = _samples(motor, st, info, t0 + k * ts, torque_ref, psi_ref) if samples else None
        return (st1, acc), row

    (state, acc), rows = jax.lax.scan(body, (state, acc0), jnp.arange(n))
    s, c = sincos(start.theta)
    i_d, i_q = park(start.i_alpha, start.i_beta, c, s)
    i_a, i_b, i_c = phase_values(start.i_alpha, start.i_beta)
    out = MotorTrajectory(
        torque=acc["torque"] / n, torque_min=acc["torque_min"], torque_max=acc["torque_max"],
        torque_ref=jnp.broadcast_to(torque_ref, shape), flux=safe_norm(start.psi_alpha, start.psi_beta),
        flux_angle=safe_atan2(start.psi_beta, start.psi_alpha), flux_ref=jnp.broadcast_to(psi_ref, shape),
        i_d=i_d, i_q=i_q, i_a=i_a, i_b=i_b, i_c=i_c, vector=acc["vector"], v_alpha=acc["v_alpha"] / n,
        v_beta=acc["v_beta"] / n, switchings=acc["switchings"],
        switching_frequency=acc["switchings"].astype(dtype) / (3.0 * n * ts),
        copper_loss=acc["copper_loss"] / n, dc_power=acc["dc_power"] / n,
    )
    return state, out, rows


# ----------------------------------------------------------------------------
# The motor alone, at a given speed


@functools.partial(jit, static_argnames=("n", "ts"))
def _simulate_motor(motor, omega_m, torque_ref, state0, *, n, ts):
    omega_m = jnp.broadcast_to(omega_m, (n,))
    torque_ref = jnp.broadcast_to(torque_ref, (n,))

    def body(st, x):
        k, w_m, t_ref = x
        omega_el = motor.p * w_m
        psi_ref = flux_reference(motor, t_ref, omega_el)
        st1, info = dtc_sample(motor, st, t_ref, psi_ref, omega_el, ts)
        return st1, _samples(motor, st, info, k * ts, t_ref, psi_ref)

    return jax.lax.scan(body, state0, (jnp.arange(n), omega_m, torque_ref))


def simulate_motor(motor: MotorParams, omega_m, torque_ref, *, duration: float, ts: float = DEFAULT_TS,
                   state0: MotorState | None = None):
    """Run one motor under DTC at a prescribed speed, at the motor rate.

    The speed is imposed (a stiff load, as on a test bench); the flux
    reference follows the torque reference each sample
    (:func:`flux_reference`, MTPA capped by the voltage). The torque
    reference is a motor torque and is used as given: clamping a wheel
    request to the drive envelope is the drive's job
    (:func:`evjax.drive.clamp_torque`).

    Args:
      motor: motor parameters (:func:`default_motor_params`).
      omega_m: motor mechanical speed [rad/s] (G times the wheel speed),
        scalar or (N,) per sample.
      torque_ref: motor torque reference [N m], scalar or (N,).
      duration: length [s]; N = round(duration / ts) samples.
      ts: DTC sampling period [s] (static; default 25 us).
      state0: initial state; default :func:`initial_motor_state`.

    Returns:
      (final :class:`MotorState`, :class:`MotorSamples` with leading axis N).
    """
    n = int(round(duration / ts))
    if n < 1:
        raise ValueError(f"duration: {duration!r} s is shorter than one sample ts = {ts!r} s")
    if state0 is None:
        state0 = initial_motor_state(motor)
    dtype = jnp.result_type(motor.psi_f)
    return _simulate_motor(motor, jnp.asarray(omega_m, dtype), jnp.asarray(torque_ref, dtype), state0,
                           n=n, ts=float(ts))
