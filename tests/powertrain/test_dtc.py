"""Tests of :mod:`evjax.powertrain.dtc`: the PMSM under Direct Torque Control, one motor at a time.

References are independent of the code under test:

* MODEL.md section 6 typed here (and in tests/powertrain/_motor_table.py):
  the motor table, the switch states of V0..V7, Takahashi's table (row by
  row as MODEL.md states it), the sector definition and the dq torque
  equation;
* geometry: every vector the table picks must move the flux the way its
  row says, at every flux angle of its sector;
* the energy balance DC power = mechanical power + copper losses + change
  of magnetic energy, with each term computed here from the phase
  currents and switch states (not from the library's power outputs);
* gym-electric-motor (its default PMSM is MODEL.md's motor), fed the same
  switching sequence at the same constant speed.

Compilation dominates: the steady-state grid runs through one compiled
``simulate_motor`` (speed and torque are traced values).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from evjax.powertrain import dtc as M
from evjax.powertrain.pmsm import default_motor_params
from tests.powertrain._motor_table import GEAR, KMH, MOTOR_TABLE, RADIUS, torque_dq

TS = 25e-6

# MODEL.md section 6: the switch states (phases a b c) of V1..V6, V0, V7.
MODEL_SWITCHES = {0: "000", 1: "100", 2: "110", 3: "010", 4: "011", 5: "001", 6: "101", 7: "111"}


def _bits(vector):
    return [int(c) for c in MODEL_SWITCHES[vector]]


# --------------------------------------------------------------------------
# The inverter and Takahashi's table


def test_inverter_vectors_match_model():
    """V_j = (2/3) Vdc exp(i (j - 1) pi / 3) for MODEL.md's switch states; 0 for V0, V7.

    Independently: the Clarke transform of the phase-to-neutral voltages
    Vdc (S_x - mean(S)) of a star-connected motor.
    """
    vdc = 400.0
    for j, text in MODEL_SWITCHES.items():
        sa, sb, sc = _bits(j)
        state = jnp.asarray(4 * sa + 2 * sb + sc, jnp.int32)
        assert int(M.VECTOR_SWITCHES[j]) == int(state)
        assert int(M.SWITCHES_VECTOR[int(state)]) == j
        v_alpha, v_beta = (float(x) for x in M.inverter_voltage(jnp.asarray(vdc), state))
        phase = vdc * (np.array([sa, sb, sc]) - (sa + sb + sc) / 3.0)
        clarke = (2.0 / 3.0) * np.array(
            [phase[0] - phase[1] / 2 - phase[2] / 2, (phase[1] - phase[2]) * math.sqrt(3) / 2]
        )
        np.testing.assert_allclose([v_alpha, v_beta], clarke, atol=1e-4, err_msg=text)
        expected = 0.0 if j in (0, 7) else (2.0 / 3.0) * vdc * np.exp(1j * (j - 1) * math.pi / 3)
        np.testing.assert_allclose(v_alpha + 1j * v_beta, expected, atol=1e-4, err_msg=text)


def test_switching_table_equals_model():
    """The 6 x 6 table, row by row as MODEL.md states it (indices mod 6, zero -> 0)."""
    rule = {  # (flux, torque) -> offset from sector k, None for a zero vector
        (1, 1): +1,
        (1, 0): None,
        (1, -1): -1,
        (0, 1): +2,
        (0, 0): None,
        (0, -1): -2,
    }
    expected = np.zeros((6, 6), int)
    for flux, torque in rule:
        row = int(M.table_row(np.asarray(flux), np.asarray(torque)))
        for k in range(1, 7):
            off = rule[(flux, torque)]
            expected[row, k - 1] = 0 if off is None else (k - 1 + off) % 6 + 1
    assert expected.tolist() == M.SWITCHING_TABLE.tolist()
    # The literal table of the textbooks (Takahashi and Noguchi 1986), rows
    # (up, up), (up, hold), (up, down), (down, up), (down, hold), (down, down).
    literal = [
        [2, 3, 4, 5, 6, 1],
        [0] * 6,
        [6, 1, 2, 3, 4, 5],
        [3, 4, 5, 6, 1, 2],
        [0] * 6,
        [5, 6, 1, 2, 3, 4],
    ]
    assert M.SWITCHING_TABLE.tolist() == literal
    assert M.SWITCHING_TABLE.shape == (6, 6) and M.SWITCHING_TABLE.dtype.kind == "i"


def test_selected_vectors_move_the_flux_as_the_row_demands():
    """Every flux angle strictly inside each sector: the chosen vector's
    radial component has the sign of the flux demand, its tangential
    component (counter-clockwise, which raises the torque at any speed)
    the sign of the torque demand; hold gives a zero vector."""
    angles = np.deg2rad(np.arange(-179.5, 180.0, 1.0))
    psi_a, psi_b = jnp.asarray(0.2 * np.cos(angles)), jnp.asarray(0.2 * np.sin(angles))
    sector = M.flux_sector(psi_a, psi_b)
    expected_sector = (np.floor((np.rad2deg(angles) + 30.0) / 60.0) % 6 + 1).astype(int)
    assert np.asarray(sector).tolist() == expected_sector.tolist()
    for flux in (1, 0):
        for torque in (1, 0, -1):
            for previous in range(8):
                prev = jnp.full(angles.shape, previous, jnp.int32)
                sw = M.select_switches(
                    jnp.full(angles.shape, flux), jnp.full(angles.shape, torque), sector, prev
                )
                v_a, v_b = (np.asarray(x) for x in M.inverter_voltage(jnp.asarray(400.0), sw))
                radial = v_a * np.cos(angles) + v_b * np.sin(angles)
                tangential = -v_a * np.sin(angles) + v_b * np.cos(angles)
                if torque == 0:
                    assert np.all(np.hypot(v_a, v_b) < 1e-3)
                    # the zero vector needing fewer commutations
                    commutations = np.asarray(M.commutations(prev, sw))
                    assert np.all(commutations == min(bin(previous).count("1"), 3 - bin(previous).count("1")))
                else:
                    assert np.all(np.sign(radial) == (1 if flux else -1))
                    assert np.all(np.sign(tangential) == torque)


def test_comparators_have_memory():
    band = 1.0
    errors = [0.0, 0.9, 1.0, 0.5, 0.0, -0.5, -1.0, -0.2, 0.1, 2.0, -2.0]
    flux_expected = [0, 0, 1, 1, 1, 1, 0, 0, 0, 1, 0]
    torque_expected = [0, 0, 1, 1, 0, 0, -1, -1, 0, 1, -1]
    f, t = jnp.asarray(0), jnp.asarray(0)
    flux_out, torque_out = [], []
    for e in errors:
        f = M.flux_comparator(f, jnp.asarray(e), band)
        t = M.torque_comparator(t, jnp.asarray(e), band)
        flux_out.append(int(f))
        torque_out.append(int(t))
    assert flux_out == flux_expected
    assert torque_out == torque_expected


# --------------------------------------------------------------------------
# Steady state under DTC: a grid of speeds and torques


def _envelope(wheel_speed, fraction):
    """MODEL.md's envelope at the motor: min(Tm_max, P_max / (G |omega|)), times fraction."""
    return fraction * min(385.0, 80e3 / (GEAR * max(abs(wheel_speed), 1e-3)))


SPEEDS_KMH = (0.5, 30.0, 72.0, 120.0, 147.0)  # near 0 to top speed (4000 rpm is 148 km/h)
FRACTIONS = (1.0, 0.5, -0.5, -1.0)  # of the envelope: both signs, up to peak
STEADY = slice(-800, None)  # the last 20 ms of 40 ms


@pytest.fixture(scope="module")
def steady_runs():
    m = default_motor_params()
    runs = {}
    for kmh in SPEEDS_KMH:
        wheel = kmh * KMH / RADIUS
        for frac in FRACTIONS:
            torque = _envelope(wheel, frac)
            _, s = M.simulate_motor(m, GEAR * wheel, torque, duration=0.04)
            runs[kmh, frac] = (torque, jax.tree_util.tree_map(np.asarray, s))
    return m, runs


def _flux_bounds(m, s):
    """(band + one sample's change, resistive droop over the longest zero-vector run) [Wb].

    One sample of an active vector moves |psi| by up to (2/3) Vdc Ts plus
    the resistive drop Rs |i| Ts. Zero vectors do not regulate the flux:
    over a run of them it droops by up to Rs |i| per second.
    """
    ref = s.flux_ref[STEADY]
    i_max = np.hypot(s.i_d[STEADY], s.i_q[STEADY]).max()
    per_sample = (2.0 / 3.0) * 400.0 * TS + 0.018 * i_max * TS
    zero = (s.vector[STEADY] == 0) | (s.vector[STEADY] == 7)
    longest = max((len(r) for r in "".join("1" if z else "0" for z in zero).split("0")), default=0)
    return float(m.flux_band) * ref.max() + per_sample, 0.018 * i_max * TS * longest


@pytest.mark.parametrize("kmh", SPEEDS_KMH)
@pytest.mark.parametrize("frac", FRACTIONS)
def test_steady_state_torque_flux_and_ripple(steady_runs, kmh, frac):
    """Mean torque within 3 % of the request; flux within its band plus one
    sample's change; torque ripple of the order of the band plus one sample's change.

    Measured (float32): mean torque within 0.08 % of the request; flux
    error at most 0.95 of its bound (band + one sample's change, 8.4 to
    10.5 mWb); peak-to-peak ripple 13 to 59 N m against one-sample changes
    of 8 to 35 N m (the 0.37 mH d axis: one active vector moves i_d by
    18 A) and the 3.2 N m band; switching 6 to 20 kHz per leg.
    """
    m, runs = steady_runs
    torque_ref, s = runs[kmh, frac]
    tq, flux, ref = s.torque[STEADY], s.flux[STEADY], s.flux_ref[STEADY]
    assert abs(tq.mean() / torque_ref - 1.0) < 0.03, f"mean {tq.mean():.2f} vs request {torque_ref:.2f}"
    bound, _ = _flux_bounds(m, s)
    err = np.abs(flux - ref).max()
    assert err <= bound, f"flux error {err * 1e3:.2f} mWb > {bound * 1e3:.2f} mWb"
    band = float(m.torque_band)
    step = np.abs(np.diff(s.torque))[STEADY].max()
    ripple = np.ptp(tq)
    assert band <= ripple <= 2.0 * (band + step), f"ripple {ripple:.1f}, band {band}, one sample {step:.1f}"
    # Switching: every leg switches, at a few kHz to 20 kHz (at most Ts^-1 / 2).
    f_sw = s.commutations[STEADY].sum() / 3.0 / (800 * TS)
    assert 50.0 < f_sw <= 0.5 / TS


def test_flux_droops_under_long_zero_vector_runs_near_standstill(steady_runs):
    """Near standstill at a small torque a zero vector barely changes the
    torque, so the table holds zero vectors for many samples, and there the
    flux is not regulated (Takahashi's table has zero vectors in both flux
    rows): it droops with the resistive drop, d|psi|/dt = -Rs i.psi / |psi|,
    and the flux error exceeds the band plus one sample (measured 17 mWb
    against 7.8 mWb at 0.5 km/h and -38.5 N m after 80 ms). The torque is
    still held."""
    m, _ = steady_runs
    _, s = M.simulate_motor(m, GEAR * 0.5 * KMH / RADIUS, -38.5, duration=0.08)
    s = jax.tree_util.tree_map(np.asarray, s)
    bound, _ = _flux_bounds(m, s)
    assert np.abs(s.flux - s.flux_ref)[STEADY].max() > 1.5 * bound
    zero = np.flatnonzero((s.vector[:-1] == 0) | (s.vector[:-1] == 7))
    assert zero.size > 0.9 * (s.vector.size - 1)
    droop = np.diff(s.flux)[zero]
    drop = -0.018 * (s.i_alpha * s.psi_alpha + s.i_beta * s.psi_beta) / s.flux * TS
    np.testing.assert_allclose(droop, drop[zero], rtol=0.02, atol=2e-8)
    assert abs(np.mean(s.torque[STEADY]) / -38.5 - 1.0) < 0.03


def test_plain_takahashi_is_biased_by_the_sampling(steady_runs):
    """Without the torque trim (trim_rate = 0, Takahashi's plain DTC) the
    mean torque sits below the request: half a band from the comparator,
    more from one sample's rise and fall being unequal at speed; measured
    -2.9 % at 60 km/h and peak torque. The trim removes it (above)."""
    m, _ = steady_runs
    plain = m._replace(trim_rate=jnp.asarray(0.0, m.p.dtype))
    wheel = 60.0 * KMH / RADIUS
    _, s = M.simulate_motor(plain, GEAR * wheel, 385.0, duration=0.04)
    bias = float(np.mean(np.asarray(s.torque)[STEADY])) / 385.0 - 1.0
    assert -0.04 < bias < -0.01
    _, s = M.simulate_motor(m, GEAR * wheel, 385.0, duration=0.04)
    assert abs(float(np.mean(np.asarray(s.torque)[STEADY])) / 385.0 - 1.0) < 0.003


# --------------------------------------------------------------------------
# Energy balance


def _energy_terms(s, dc_link=400.0, omega_m=0.0):
    """Energies over the window from phase currents and switch states only.

    Within sample n the switch state is constant and the currents nearly
    linear, so every integral is the trapezoid between t_n and t_{n+1}.
    """
    p, rs, ld, lq, psi_f = (MOTOR_TABLE[k] for k in ("p", "rs", "ld", "lq", "psi_f"))
    sw = s.switches[:-1]
    sa, sb, sc = (sw >> 2) & 1, (sw >> 1) & 1, sw & 1
    ia, ib, ic = s.i_a, s.i_b, s.i_c
    i_dc0 = sa * ia[:-1] + sb * ib[:-1] + sc * ic[:-1]
    i_dc1 = sa * ia[1:] + sb * ib[1:] + sc * ic[1:]
    e_dc = np.sum(TS * dc_link * 0.5 * (i_dc0 + i_dc1))
    loss = rs * (ia**2 + ib**2 + ic**2)
    e_cu = np.sum(TS * 0.5 * (loss[:-1] + loss[1:]))
    torque = 1.5 * p * (psi_f * s.i_q + (ld - lq) * s.i_d * s.i_q)
    e_mech = np.sum(TS * omega_m * 0.5 * (torque[:-1] + torque[1:]))
    w = 1.5 * 0.5 * (ld * s.i_d**2 + lq * s.i_q**2)
    return e_dc, e_mech, e_cu, w[-1] - w[0]


@pytest.mark.parametrize("kmh,torque_to", [(30.0, 385.0), (120.0, -235.0)])
def test_energy_balance(x64, kmh, torque_to):
    """DC energy in = mechanical energy + copper losses + change of magnetic
    energy over a 50 ms window that includes a torque step from 0 (so that
    the magnetic energy changes), within 1 %; measured 8e-6 and 1.2e-4."""
    m = default_motor_params()
    omega_m = GEAR * kmh * KMH / RADIUS
    ref = np.where(np.arange(2000) < 400, 0.0, torque_to)
    _, s = M.simulate_motor(m, omega_m, ref, duration=0.05)
    s = jax.tree_util.tree_map(np.asarray, s)
    e_dc, e_mech, e_cu, d_w = _energy_terms(s, omega_m=omega_m)
    assert abs(d_w) > 0.5 and abs(e_mech) > 100.0  # each term matters
    err = abs(e_dc - (e_mech + e_cu + d_w)) / abs(e_dc)
    assert err < 0.01, (e_dc, e_mech, e_cu, d_w, err)
    assert err < 1e-3
    # The library's own per-sample powers agree with these energies.
    np.testing.assert_allclose(np.sum(s.dc_power[:-1]) * TS, e_dc, rtol=1e-6)
    np.testing.assert_allclose(np.sum(s.copper_loss[:-1]) * TS, e_cu, rtol=1e-6)
    # ... and its alpha-beta torque equals the dq formula.
    np.testing.assert_allclose(s.torque, torque_dq(MOTOR_TABLE, s.i_d, s.i_q), rtol=1e-9, atol=1e-9)


# --------------------------------------------------------------------------
# Cross-check against gym-electric-motor


def _gem_run(switches, omega_m, substeps):
    """gym-electric-motor's PMSM + finite B6 bridge + constant speed, fed ``switches``.

    Its step holds u_dq (computed at the step's start angle) constant, not
    the stator-frame voltage the inverter actually holds; the difference
    is first order in its step, so it is run at Ts / substeps.
    """
    from gym_electric_motor.physical_systems import (
        ConstantSpeedLoad,
        FiniteB6BridgeConverter,
        IdealVoltageSupply,
        PermanentMagnetSynchronousMotor,
        SynchronousMotorSystem,
    )
    from gym_electric_motor.physical_systems.solvers import ScipyOdeSolver

    limits = dict(i=1e4, u=400.0, omega=1e4)
    system = SynchronousMotorSystem(
        converter=FiniteB6BridgeConverter(),
        motor=PermanentMagnetSynchronousMotor(limit_values=limits, nominal_values=limits),
        load=ConstantSpeedLoad(omega_fixed=omega_m),
        supply=IdealVoltageSupply(400.0),
        ode_solver=ScipyOdeSolver(integrator="dopri5", rtol=1e-10, atol=1e-10),
        tau=TS / substeps,
    )
    system.reset()
    names, scale = system.state_names, system.limits
    rows = np.empty((len(switches), len(names)))
    for k, action in enumerate(switches):
        for _ in range(substeps):
            state = system.simulate(int(action))
        rows[k] = state * scale
    return {name: rows[:, names.index(name)] for name in ("i_a", "i_b", "i_c", "i_sd", "i_sq", "torque")}


def _rel_rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2)))


@pytest.mark.parametrize("omega_m,torque", [(100.0, 300.0), (400.0, -150.0)])
def test_matches_gym_electric_motor(x64, omega_m, torque):
    """Our DTC's switching sequence over 0.1 s (4000 samples) at constant
    speed, fed to gym-electric-motor from the same initial state: phase
    currents, d/q currents and torque within 1 % RMS. Measured with GEM at
    Ts / 10: 0.007 % (i_q) to 0.15 % (i_d) at 100 rad/s, 0.02 % to 0.34 %
    at 400 rad/s; the residual halves when GEM's step halves (its u_dq
    hold), checked below at Ts / 5 against Ts / 10. At GEM's step = Ts it
    is 0.07 % to 3.5 %, all of it that hold."""
    pytest.importorskip("gym_electric_motor")
    m = default_motor_params()
    _, s = M.simulate_motor(m, omega_m, torque, duration=0.1)
    s = jax.tree_util.tree_map(np.asarray, s)
    ours = dict(i_a=s.i_a, i_b=s.i_b, i_c=s.i_c, i_sd=s.i_d, i_sq=s.i_q, torque=s.torque)
    # Ours at t_n is before switch state n is applied, GEM's row n after it.
    ours = {k: v[1:] for k, v in ours.items()}
    errors = {}
    for sub in (5, 10):
        gem = _gem_run(s.switches, omega_m, sub)
        errors[sub] = {k: _rel_rms(ours[k], gem[k][:-1]) for k in ours}
    assert max(errors[10].values()) < 0.01, errors[10]
    # The remaining difference is GEM's first-order u_dq hold: it halves with GEM's step.
    for k in ("i_a", "i_sd", "torque"):
        assert 1.6 < errors[5][k] / errors[10][k] < 2.4, (k, errors)


# --------------------------------------------------------------------------
# Gradients, dtype


def test_gradient_through_dtc_is_finite(x64):
    """AD does not see switching instants move, so this gradient is not a
    meaningful sensitivity, but it must be finite (no NaN from the switching)."""
    m = default_motor_params()

    def loss(psi_f, torque):
        _, s = M.simulate_motor(m._replace(psi_f=psi_f), 200.0, torque, duration=2e-3)
        return jnp.mean(s.torque) + jnp.mean(s.flux)

    g = jax.grad(loss, argnums=(0, 1))(jnp.asarray(0.066), jnp.asarray(200.0))
    assert all(np.isfinite(float(x)) for x in g)


def test_float32_in_float32_out():
    m = default_motor_params(dtype=jnp.float32)
    _, s = M.simulate_motor(m, 100.0, 100.0, duration=1e-3)
    assert s.torque.dtype == jnp.float32 and s.i_a.dtype == jnp.float32
    assert s.vector.dtype == jnp.int32
