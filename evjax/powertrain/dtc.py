"""Direct Torque Control of the in-wheel PMSMs: the 'dtc' drive of MODEL.md section 6.

The two-level voltage inverter and Takahashi's DTC, sampled every Ts
(25 us by default), over the motor model of :mod:`evjax.powertrain.pmsm`.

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

Gradients. The switching is discrete: automatic differentiation sees
the flux and currents respond to a *fixed* sequence of voltage vectors and
not the switching instants move, so gradients through the 'dtc' drive are
finite but not meaningful as sensitivities of the mean torque. Fitting and
observer tuning use the 'ideal' or 'lag' drive, or measured torques;
'dtc' is for realistic simulation and for generating reference logs.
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
from evjax.powertrain.pmsm import (
    MotorParams,
    electromagnetic_torque,
    flux_reference,
    park,
    phase_values,
    pmsm_step,
    wrap_angle,
)

_SQRT3 = math.sqrt(3.0)

#: Default DTC sampling period Ts [s] (MODEL.md motor table: 25 us).
DEFAULT_TS = 25e-6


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
        theta=wrap_angle(theta), trim=zero, flux_cmp=izero + FLUX_INCREASE, torque_cmp=izero + TORQUE_HOLD,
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
    (:func:`evjax.powertrain.envelope.clamp_torque`).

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
