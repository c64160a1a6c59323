"""The motor table and the dq torque of MODEL.md section 6, typed here for the powertrain tests.

Independent of the code under test: tests/powertrain/test_pmsm.py and
tests/powertrain/test_dtc.py compare the library against these values.
"""

import math

GEAR, RADIUS = 3.0, 0.294  # MODEL.md: G, and the wheel radius of Table 1
KMH = 1.0 / 3.6

MOTOR_TABLE = dict(
    p=3.0, rs=0.018, ld=0.37e-3, lq=1.2e-3, psi_f=0.066, j_rotor=0.0388, i_nom=240.0, i_max=400.0,
    n_max=4000.0 * 2.0 * math.pi / 60.0, vdc=400.0, flux_band=0.01, torque_band=3.2,
)


def torque_dq(m, i_d, i_q):
    """MODEL.md: Tm = 1.5 p (psi_f i_q + (Ld - Lq) i_d i_q), typed independently."""
    return 1.5 * m["p"] * (m["psi_f"] * i_q + (m["ld"] - m["lq"]) * i_d * i_q)
