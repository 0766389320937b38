"""The running example's worst pair, found by brute force and by the falsifier (paper, Sections 4 and 6).

    python experiments/running_example_search.py [--systems 0.8 1.1] [--seeds 0 1 2] [--grid 801 400]
        [--out results/running-example-search]

The class has two numbers, the target x1* and the LQR weight q, so the worst pair of a system S whose B is
[b, 0]^T is the largest model robustness among the (x1*, q) pairs of a dense grid where S leaves the ball; the
searches (CMA-ES with 400 executions, the cross-entropy method with 400 and 1000) are run from each seed and
compared with it. Writes OUT/results.json.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

import reachsafe as rs
from reachsafe.cases import running_example as rex
from reachsafe.files import prepare_folder, write_json
from reachsafe.provenance import Run

SEARCHES = (("cma", 400), ("cross_entropy", 400), ("cross_entropy", 1000))


def main(argv=None) -> int:
    run = Run()
    rs.configure(plotting="Agg")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--systems", type=float, nargs="+", default=[0.8, 1.1], help="S's B[0] (the model has 1)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--grid", type=int, nargs=2, default=[801, 400], metavar=("TARGETS", "WEIGHTS"))
    parser.add_argument("--budget-scale", type=float, default=1.0, help="multiply every search budget (tests)")
    parser.add_argument("--out", type=Path, default=Path("results") / "running-example-search")
    args = parser.parse_args(argv)
    out = prepare_folder(args.out)
    problem = rex.running_example_problem()
    targets, qs = np.linspace(-4, 4, args.grid[0]), np.linspace(0.1, 100, args.grid[1])
    rows = []
    for b in args.systems:
        system = rs.LinearSystem(rex.A, np.array([[b], [0.0]]))
        err_m, err_s = rex.terminal_errors(problem, system, targets, qs)
        robustness = rex.GAMMA - err_m
        worst = float(np.max(np.where((err_s >= rex.GAMMA) & (robustness > 0), robustness, 0.0)))
        searches = []
        for method, budget in SEARCHES:
            budget = max(2, int(round(budget * args.budget_scale)))
            values = [rs.falsify(problem, system, budget=budget, method=method, seed=seed).value
                      for seed in args.seeds]
            searches.append({"method": method, "budget": budget, "seeds": args.seeds, "d_f": values})
            print(f"B = [{b}, 0]: brute force {worst:.4f}; {method} ({budget} executions): "
                  + ", ".join(f"{v:.4f}" for v in values), flush=True)
        rows.append({"b": b, "brute_force": worst, "grid": args.grid, "searches": searches})
    write_json(out / "results.json", {"rows": rows, "provenance": run.finish()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
