"""Reproduce the paper's Figures 2 and 3 (quadrotor, Section 7.1) for both cases.

    python experiments/quadrotor_figures.py [--grid PATH] [--samples N] [--out DIR]

Writes DIR/{conservative,optimistic}/{results.json,figure.png} through the same library calls as
``reachsafe quadrotor``, then prints our numbers beside the paper's.
"""

import argparse
import json
import sys
from pathlib import Path

from reachsafe import cli

PAPER = {"conservative": {"d_a": 0.30, "d_a2": 0.5, "d_b": 0.0},
         "optimistic": {"d_a": 0.30, "d_a2": 0.49, "d_b": 0.1}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=Path)
    parser.add_argument("--samples", type=int)
    parser.add_argument("--out", type=Path, default=Path("results"))
    args = parser.parse_args(argv)
    rows = []
    for case in ("conservative", "optimistic"):
        out = args.out / case
        argv_case = ["quadrotor", "--case", case, "--out", str(out), "--quiet"]
        argv_case += ["--grid", str(args.grid)] if args.grid else []
        argv_case += ["--samples", str(args.samples)] if args.samples else []
        if cli.main(argv_case) != 0:
            return 2
        r = json.loads((out / "results.json").read_text())
        rows.append((case, r))
    print(f"{'case':<13}{'metric':<8}{'paper':>7}{'ours':>8}")
    for case, r in rows:
        for key in ("d_a", "d_a2", "d_b"):
            print(f"{case:<13}{key:<8}{PAPER[case][key]:>7.2f}{r[key]:>8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
