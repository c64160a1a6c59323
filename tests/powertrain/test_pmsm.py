"""Tests of :mod:`evjax.powertrain.pmsm`: the PMSM's parameters, its torque references and its integrator.

References are independent of the code under test:

* MODEL.md section 6 typed here (tests/powertrain/_motor_table.py): the
  motor table, the MTPA formula and the dq torque equation;
* gym-electric-motor's default PMSM (MODEL.md's motor) for the parameters;
* a bracketing root solve (brentq) of the MTPA condition, and a brute-force
  search over the current angle for the maximum torque per ampere;
* a tight scipy solve of the stator-flux ODE for the integrator's order.

The motor under Direct Torque Control is tested in tests/powertrain/test_dtc.py.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

import evjax
from evjax.powertrain import pmsm as M
from tests.powertrain._motor_table import GEAR, KMH, MOTOR_TABLE, RADIUS, torque_dq

# --------------------------------------------------------------------------
# Parameters


def test_default_motor_params_match_model_table():
    m = M.default_motor_params()
    for name, value in MOTOR_TABLE.items():
        np.testing.assert_allclose(float(getattr(m, name)), value, rtol=1e-6, err_msg=name)
    assert evjax.default_params().motor is not None
    evjax.validate_params(evjax.default_params())


def test_default_motor_is_gym_electric_motors_default_pmsm():
    """MODEL.md: the motor table is gym-electric-motor's default PMSM."""
    gem = pytest.importorskip("gym_electric_motor")
    pmsm = gem.physical_systems.PermanentMagnetSynchronousMotor()
    mp = pmsm.motor_parameter
    m = M.default_motor_params()
    for ours, theirs in (("p", "p"), ("rs", "r_s"), ("ld", "l_d"), ("lq", "l_q"), ("psi_f", "psi_p")):
        np.testing.assert_allclose(float(getattr(m, ours)), mp[theirs], rtol=1e-6, err_msg=ours)
    np.testing.assert_allclose(float(m.j_rotor), mp["j_rotor"], rtol=2e-3)
    np.testing.assert_allclose(float(m.n_max), pmsm.limits["omega"], rtol=1e-6)
    np.testing.assert_allclose(float(m.i_max), pmsm.limits["i"], rtol=1e-6)
    np.testing.assert_allclose(float(m.i_nom), pmsm.nominal_values["i"], rtol=1e-6)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("rs", 0.0, r"^motor\.rs: must be > 0"),
        ("ld", -1e-3, r"^motor\.ld: must be > 0"),
        ("vdc", math.nan, r"^motor\.vdc: must be finite"),
        ("torque_band", 0.0, r"^motor\.torque_band: must be > 0"),
        ("trim_rate", -1.0, r"^motor\.trim_rate: must be >= 0"),
        ("lq", 0.2e-3, r"^motor\.lq: must be >= motor\.ld"),
        ("i_nom", 500.0, r"^motor\.i_nom: must be <= motor\.i_max"),
        ("flux_band", 1.0, r"^motor\.flux_band: must be < 1"),
        ("voltage_margin", 1.2, r"^motor\.voltage_margin: must be <= 1"),
    ],
)
def test_validate_params_names_the_motor_field(field, value, match):
    p = evjax.default_params()
    p = p._replace(motor=p.motor._replace(**{field: jnp.asarray(value, jnp.float32)}))
    with pytest.raises(ValueError, match=match):
        evjax.validate_params(p)


def test_params_without_motor_still_valid():
    p = evjax.default_params()._replace(motor=None)
    evjax.validate_params(p)
    assert len(jax.tree_util.tree_leaves(p)) < len(jax.tree_util.tree_leaves(evjax.default_params()))


# --------------------------------------------------------------------------
# References: MTPA and the flux reference


def _mtpa_reference(m, torque):
    """MODEL.md's MTPA formula, i_q from a bracketing root solve (brentq)."""
    c = m["lq"] - m["ld"]

    def i_d_of(i_q):
        return m["psi_f"] / (2 * c) - math.sqrt(m["psi_f"] ** 2 / (4 * c * c) + i_q * i_q)

    i_q = brentq(lambda iq: torque_dq(m, i_d_of(iq), iq) - torque, -5000.0, 5000.0, xtol=1e-13)
    return i_d_of(i_q), i_q


def test_mtpa_currents_match_model_formula(x64):
    m = M.default_motor_params()
    torques = np.array([-500.0, -385.0, -160.0, -1.0, 0.0, 2.0, 50.0, 160.0, 385.0, 770.0])
    i_d, i_q = (np.asarray(a) for a in M.mtpa_currents(m, jnp.asarray(torques)))
    for t, d, q in zip(torques, i_d, i_q, strict=True):
        d_ref, q_ref = _mtpa_reference(MOTOR_TABLE, t)
        np.testing.assert_allclose([d, q], [d_ref, q_ref], rtol=1e-10, atol=1e-9, err_msg=f"T = {t}")


def test_mtpa_is_maximum_torque_per_ampere_and_model_claims(x64):
    """At a fixed current amplitude the MTPA angle gives the most torque;
    the motor table's claims: 160 N m at i_nom, Tm_max = 385 N m at i_max,
    psi about 0.36 Wb at peak torque, i_d = 0 gives only 119 N m at i_max."""
    m = M.default_motor_params()
    angle = np.linspace(0.0, math.pi, 200001)  # current angle from +d
    for amp, claimed in ((240.0, 160.0), (400.0, 385.0)):
        torque = torque_dq(MOTOR_TABLE, amp * np.cos(angle), amp * np.sin(angle))
        best = torque.max()
        assert abs(best - claimed) < 0.01 * claimed
        i_d, i_q = M.mtpa_currents(m, best)
        np.testing.assert_allclose(math.hypot(float(i_d), float(i_q)), amp, rtol=1e-6)
    np.testing.assert_allclose(float(evjax.default_params().drive.tm_max), 385.0)
    np.testing.assert_allclose(torque_dq(MOTOR_TABLE, 0.0, 400.0), 118.8, atol=0.1)
    psi_peak = float(M.flux_reference(m, 385.0, 0.0))
    assert 0.355 < psi_peak < 0.365
    # 4000 rpm at the motor is about 148 km/h at the wheel.
    np.testing.assert_allclose(float(m.n_max) / GEAR * RADIUS / KMH, 148.0, atol=1.0)


def test_flux_reference_is_mtpa_capped_by_the_voltage(x64):
    m = M.default_motor_params()
    torque = 200.0
    d, q = _mtpa_reference(MOTOR_TABLE, torque)
    psi_mtpa = math.hypot(MOTOR_TABLE["psi_f"] + MOTOR_TABLE["ld"] * d, MOTOR_TABLE["lq"] * q)
    for omega_el in (0.0, 100.0, -300.0, 900.0, -1257.0):
        cap = float(m.voltage_margin) * 400.0 / (math.sqrt(3.0) * abs(omega_el)) if omega_el else math.inf
        psi_ref = float(M.flux_reference(m, torque, omega_el))
        np.testing.assert_allclose(psi_ref, min(psi_mtpa, cap), rtol=1e-12)
    # Field weakening sets in at 900 rad/s (about 29 m/s at 200 N m).
    assert float(M.flux_reference(m, torque, 900.0)) < psi_mtpa


# --------------------------------------------------------------------------
# The PMSM integrator


def _stator_rhs(m, v, omega_el):
    def rhs(t, y):
        theta = omega_el * t
        c, s = math.cos(theta), math.sin(theta)
        psi_d, psi_q = c * y[0] + s * y[1], -s * y[0] + c * y[1]
        i_d, i_q = (psi_d - m["psi_f"]) / m["ld"], psi_q / m["lq"]
        i_a, i_b = c * i_d - s * i_q, s * i_d + c * i_q
        return [v[0] - m["rs"] * i_a, v[1] - m["rs"] * i_b]

    return rhs


def test_pmsm_step_is_second_order(x64):
    """Constant voltage V2 at 1000 rad/s for 1 ms against DOP853 on the
    stator-flux ODE typed from MODEL.md: the error of Heun's method falls
    4-fold per halving of the step."""
    m = M.default_motor_params()
    omega_el, duration = 1000.0, 1e-3
    v = np.array([400.0 / 3.0, 400.0 / math.sqrt(3.0)])
    sol = solve_ivp(
        _stator_rhs(MOTOR_TABLE, v, omega_el),
        (0, duration),
        [0.066, 0.0],
        method="DOP853",
        rtol=1e-13,
        atol=1e-15,
    )
    ref = sol.y[:, -1]
    errors = []
    for n in (40, 80, 160):
        h = duration / n
        pa, pb, ia, ib, th = (
            jnp.asarray(0.066),
            jnp.asarray(0.0),
            jnp.asarray(0.0),
            jnp.asarray(0.0),
            jnp.asarray(0.0),
        )
        for _ in range(n):
            pa, pb, ia, ib, th, _, _ = M.pmsm_step(m, pa, pb, ia, ib, th, v[0], v[1], omega_el, h)
        errors.append(math.hypot(float(pa) - ref[0], float(pb) - ref[1]))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(orders - 2.0) < 0.2), (errors, orders)
    assert errors[0] < 1e-6  # at Ts = 25 us: far below the 0.7-3.6 mWb flux band
