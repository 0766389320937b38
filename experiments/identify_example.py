"""Worked example of ``reachsafe identify``: synthesise closed-loop flight logs of a quadrotor whose real
physics has quadratic drag (c = 0.1 1/m) and an actuator lag (tau = 50 ms) that the model (k = 12) lacks,
write them as CSV, read them back and run the identification on them, as the command does.

    python experiments/identify_example.py [--flights 40] [--out results/identify-example]
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from reachsafe.cases.quadrotor import VerticalFlight, safe_set_gain, synthesize_flights
from reachsafe.identification import identify_log, read_log, summary
from reachsafe.files import prepare_folder
from reachsafe.report import write_identification
from reachsafe.plot import identification_figure
from reachsafe.provenance import Run
from reachsafe.runtime import configure


def main(argv=None) -> int:
    run = Run()
    configure(plotting="Agg")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=40)
    parser.add_argument("--boot", type=int, default=0, help="bootstrap resamples (default 0: sandwich intervals)")
    parser.add_argument("--grid-points", type=int, default=81)
    parser.add_argument("--out", type=Path, default=Path("results") / "identify-example")
    args = parser.parse_args(argv)
    out = prepare_folder(args.out)
    synthesize_flights(n_flights=args.flights, seed=21, lag_tau=0.05,
                       extra_acceleration=lambda z, v, t: -0.1 * v * np.abs(v)).write_csv(out / "flights.csv")
    model = VerticalFlight(k=12.0)
    report, details = identify_log(read_log(out / "flights.csv", model, saturated="use"), model, n_boot=args.boot,
                                   safe_sets=safe_set_gain, grid_points=args.grid_points)
    write_identification(report, identification_figure(report, details), out, provenance=run.finish())
    print(summary(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
