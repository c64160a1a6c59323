"""Build the bundled real log, evjax/data/mbds_sideslip.npz, in evjax's log format.

The source is ../shared/data/mbds-sideslip (one .txt column per signal,
55001 samples at 100 Hz; its README gives the units; MIT licence, copied
beside the bundled file as LICENSE-mbds-sideslip). The columns are written
under the log format's names (evjax.estimation.log, README "Log format"),
as float32 (the source's precision), compressed:

    t -> time, delta -> steer, yawRate -> yaw_rate, axCG -> ax, ayCG -> ay,
    vx, vy (the INS velocity) -> vx, vy

and the source's other columns as extras, in SI units:

    beta_true -> sideslip [rad] (the INS sideslip: the estimators' reference)
    yawRateFilt [deg/s] -> yaw_rate_filtered [rad/s] (converted)
    axCGFilt, ayCGFilt -> ax_filtered, ay_filtered [m/s^2]
    yawAngAcc, yawAngAccFilt -> yaw_acceleration, yaw_acceleration_filtered [rad/s^2]
    deltaFL, deltaFR -> steer_FL, steer_FR [rad]

Run:  python experiments/make_real_log.py [--source DIR] [--out FILE]
"""

from __future__ import annotations

import argparse
import os

import numpy as np

#: Source file -> (column, factor to SI).
COLUMNS = {
    "t": ("time", 1.0),
    "delta": ("steer", 1.0),
    "yawRate": ("yaw_rate", 1.0),
    "axCG": ("ax", 1.0),
    "ayCG": ("ay", 1.0),
    "vx": ("vx", 1.0),
    "vy": ("vy", 1.0),
    "beta_true": ("sideslip", 1.0),
    "yawRateFilt": ("yaw_rate_filtered", np.pi / 180.0),
    "axCGFilt": ("ax_filtered", 1.0),
    "ayCGFilt": ("ay_filtered", 1.0),
    "yawAngAcc": ("yaw_acceleration", 1.0),
    "yawAngAccFilt": ("yaw_acceleration_filtered", 1.0),
    "deltaFL": ("steer_FL", 1.0),
    "deltaFR": ("steer_FR", 1.0),
}


def main() -> None:
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", default=os.path.join(here, "..", "..", "shared", "data", "mbds-sideslip"))
    ap.add_argument("--out", default=os.path.join(here, "..", "evjax", "data", "mbds_sideslip.npz"))
    args = ap.parse_args()
    out = {}
    for name, (column, factor) in COLUMNS.items():
        values = np.loadtxt(os.path.join(args.source, name + ".txt"), dtype=np.float64).astype(np.float32)
        # Converted from the float32 value (as a reader of the source's columns would).
        out[column] = values if factor == 1.0 else (values.astype(np.float64) * factor).astype(np.float32)
    np.savez_compressed(args.out, **out)

    from evjax.estimation.log import read_log  # the format's own checks

    log = read_log(args.out, require_wheels=False)
    print(f"wrote {args.out}: {log.num_samples} samples at {log.dt:g} s, columns {', '.join(out)}")


if __name__ == "__main__":
    main()
