"""Write the example log shipped in identification/data/example_log.csv.

The log is simulated with the known truth of
identification.reference.EXAMPLE_TRUTH (a Magic Formula tire with
non-default stiffnesses and mu = 0.8, the identification manoeuvre of
identification.reference.excitation_maneuver, production-car sensor noise,
INS velocities) and written with 7 significant digits (float32's
resolution), 8 s at 100 Hz in under 100 kB.

Run:  python experiments/make_example_log.py [--out PATH]
"""

from __future__ import annotations

import argparse
import os


def main():
    from identification.reference import EXAMPLE_LOG_PATH, write_example_log

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=EXAMPLE_LOG_PATH)
    args = ap.parse_args()
    path = write_example_log(args.out)
    print(f"wrote {path} ({os.path.getsize(path) / 1024:.0f} kB)")


if __name__ == "__main__":
    main()
