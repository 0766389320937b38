"""Worked example of ``reachsafe identify``: synthesise closed-loop flight logs of a quadrotor whose real
physics has quadratic drag (c = 0.1 1/m) and an actuator lag (tau = 50 ms) that the model (k = 12) lacks,
write them as CSV, and run the identification on them.

    python experiments/identify_example.py [--flights 40] [--out results/identify-example]
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from reachsafe import cli
from reachsafe.flightdata import synthesize_flights


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=40)
    parser.add_argument("--boot", type=int, default=20)
    parser.add_argument("--grid-points", type=int, default=81)
    parser.add_argument("--out", type=Path, default=Path("results") / "identify-example")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    log = synthesize_flights(n_flights=args.flights, seed=21, lag_tau=0.05,
                             extra_acceleration=lambda z, v, t: -0.1 * v * np.abs(v))
    data = args.out / "flights.csv"
    log.write_csv(data)
    return cli.main(["identify", str(data), "--boot", str(args.boot), "--grid-points", str(args.grid_points),
                     "--out", str(args.out)])


if __name__ == "__main__":
    sys.exit(main())
