"""Reproduce the paper's Figures 2 and 3 (quadrotor, Section 7.1) for both cases.

    python experiments/quadrotor_figures.py [--grid PATH] [--samples N] [--out DIR]

Writes DIR/{conservative,optimistic}/{results.json,figure.png,area-curve.png,report.html} through the same
library calls as ``reachsafe quadrotor``, then prints our numbers beside the paper's and writes them to
DIR/paper-table.json.
"""

import argparse
import sys
from pathlib import Path

from reachsafe.cases import quadrotor
from reachsafe.grids import load_grid
from reachsafe.files import write_json
from reachsafe.report import write_study
from reachsafe.provenance import Run
from reachsafe.study import RunSettings, run_study
from reachsafe.runtime import configure

PAPER = {"conservative": {"d_a": 0.30, "d_a2": 0.5, "d_b": 0.0},
         "optimistic": {"d_a": 0.30, "d_a2": 0.49, "d_b": 0.1}}


def main(argv=None) -> int:
    run = Run()
    configure(plotting="Agg")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=Path)
    parser.add_argument("--samples", type=int)
    parser.add_argument("--out", type=Path, default=Path("results"))
    args = parser.parse_args(argv)
    grid = quadrotor.DEFAULT_GRID if args.grid is None else load_grid(args.grid)
    rows = []
    for case in ("conservative", "optimistic"):
        study = quadrotor.quadrotor_study(case, grid)
        result = run_study(study, args.samples, RunSettings(seed=quadrotor.DEFAULT_SEED))
        write_study(study, result, args.out / case, provenance=run.finish())
        rows.append((case, result))
    print(f"{'case':<13}{'metric':<8}{'paper':>7}{'ours':>8}")
    table = []
    for case, result in rows:
        for key in ("d_a", "d_a2", "d_b"):
            print(f"{case:<13}{key:<8}{PAPER[case][key]:>7.2f}{result[key]:>8.3f}")
            table.append({"case": case, "metric": key, "paper": PAPER[case][key], "ours": result[key]})
    write_json(args.out / "paper-table.json", {"rows": table, "provenance": run.finish()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
