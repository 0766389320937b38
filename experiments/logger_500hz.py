"""500-Hz logs as a Crazyflie's on-board logger writes them, identified as recorded: a vehicle with quadratic
drag (c = 0.1 1/m) that the model lacks flies random set points; each logged step is uniform within +-10 % of
2 ms, and the file holds the logger's names (``timestamp`` in microseconds,
``stateEstimate.z``, ``stateEstimate.vz``, ``ctrl.thrust`` in PWM counts). Then, as a user types it:

    reachsafe identify OUT/log.csv --column "t=timestamp / 1e6" --column z=stateEstimate.z \\
        --column vz=stateEstimate.vz --control "u = ctrl.thrust / 65535" --saturated use --out OUT

(``--saturated use``: the simulated actuator applies the clipped command exactly.)

    python experiments/logger_500hz.py [--flights 10] [--seconds 15] [--out results/logger-500hz]
"""

import argparse
import sys
from pathlib import Path

from reachsafe import cli
from reachsafe.cases.quadrotor import VerticalFlight, protocols
from reachsafe.files import prepare_folder
from reachsafe.provenance import Run
from reachsafe.runtime import configure

COLUMNS = ["--column", "t=timestamp / 1e6", "--column", "z=stateEstimate.z", "--column", "vz=stateEstimate.vz",
           "--control", "u = ctrl.thrust / 65535", "--saturated", "use"]
"""The identify command's mapping of the logger's names."""


def write_log(path: Path, flights: int, seconds: float, seed: int = 23) -> int:
    """Write the log (module docstring) to ``path``; returns its number of rows."""
    truth = protocols.GreyBoxTruth(VerticalFlight(12.0), {"quadratic_drag": (None, {"c": 0.1})})
    protocol = protocols.Protocol(flights=flights, duration=seconds, rate=500.0, jitter=0.1,
                                  excitation=0.3)
    log = protocols.record(truth, protocol, seed=seed)
    with open(path, "w") as f:
        f.write("trajectory,timestamp,stateEstimate.z,stateEstimate.vz,ctrl.thrust\n")
        for row in zip(*(log[k] for k in ("trajectory", "t", "z", "vz", "u"))):
            f.write(f"{row[0]:.0f},{row[1] * 1e6:.0f},{float(row[2])!r},{float(row[3])!r},{row[4] * 65535:.0f}\n")
    return len(log["t"])


def main(argv=None) -> int:
    run = Run()
    configure(plotting="Agg")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=10)
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--grid-points", type=int, default=None, help="the identify command's --grid-points")
    parser.add_argument("--out", type=Path, default=Path("results") / "logger-500hz")
    args = parser.parse_args(argv)
    out = prepare_folder(args.out)
    rows = write_log(out / "log.csv", args.flights, args.seconds)
    print(f"{out / 'log.csv'}: {rows} rows", flush=True)
    grid = [] if args.grid_points is None else ["--grid-points", str(args.grid_points)]
    return cli.main(["identify", str(out / "log.csv"), *COLUMNS, *grid, "--out", str(out)], provenance=run)


if __name__ == "__main__":
    sys.exit(main())
