"""Tests of :mod:`identification.reference`: the bundled example log is small and physically consistent.

References: the physics of rolling wheels (R omega near vx, with slips of a
few per cent) and of a turn (ay near r vx), checked on the log's own
columns; its size against the 300 kB a bundled file may take.
"""

import numpy as np

from evjax.estimation.log import read_log
from identification.reference import EXAMPLE_LOG_PATH

R = 0.294  # wheel radius of the default vehicle [m]


def test_example_log_is_small_and_consistent():
    import os

    assert os.path.getsize(EXAMPLE_LOG_PATH) < 300e3
    log = read_log(EXAMPLE_LOG_PATH)
    assert log.has_wheels and log.vx is not None and log.vy is not None
    assert log.dt == 0.01 and log.num_samples >= 500
    # Independent checks on the physics: wheels roll at vx (R = 0.294 m,
    # slips of a few per cent) and ay is near r vx in the turns.
    moving = log.vx > 5.0
    ratio = np.median(R * log.wheel_speed.mean(axis=1)[moving] / log.vx[moving])
    assert abs(ratio - 1.0) < 0.03
    turning = np.abs(log.yaw_rate * log.vx) > 2.0
    k = np.median(log.ay[turning] / (log.yaw_rate * log.vx)[turning])
    assert 0.8 < k < 1.2
