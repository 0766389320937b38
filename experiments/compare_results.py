"""Same numbers before and after a change: capture a fixed set of small runs with one version of the code,
capture them again with another, and compare every result file key by key (timings and provenance aside).

    python experiments/compare_results.py capture OUT [--only NAME ...]
    python experiments/compare_results.py compare BEFORE AFTER

The runs are the documented commands at a small size: both quadrotor cases (the optimistic one with
falsification), the running example, identification of the benchmark's synthetic log and of the shared real
Crazyflie logs, lane keeping and the RotorPy loop (on two worker processes). ``compare`` prints every
difference (a path in the file and both values) and exits with status 1 if there is any.
"""

import argparse
import json
import math
import sys
from pathlib import Path

REAL = sorted(str(p) for p in (Path(__file__).resolve().parents[1] / "tests" / "data" / "crazyswarm2-tools")
              .glob("log2*.csv"))
GRIDS = Path(__file__).resolve().parents[1] / "grids"
TINY = Path(__file__).resolve().parents[1] / "tests" / "data" / "quadrotor_vertical_tiny.toml"
COARSE = ["--grid", str(GRIDS / "quadrotor_vertical_coarse.toml")]
RUNS = {
    "quadrotor-optimistic": ["quadrotor", "--case", "optimistic", "--samples", "200", *COARSE, "--falsify", "20"],
    "quadrotor-conservative": ["quadrotor", "--case", "conservative", "--samples", "200", *COARSE],
    "running-example": ["running-example", "--samples", "200", "--falsify", "40"],
    "identify-benchmark-log": ["identify", "{benchmark_log}", "--saturated", "use", "--grid-points", "21"],
    "identify-real-logs": ["identify", *REAL, "--column", "t=t_s", "--column", "z=z_m", "--column", "vz=vz_mps",
                           "--control", "u = thrust_cmd_N * R33 / 0.6", "--keep", "airborne == 1 and z_m > 0.047",
                           "--param", "k=16.304", "--param", "g=-9.81", "--grid-points", "21"],
    "lane-keeping": ["lane-keeping", "--samples", "6", "--seed", "8", "--grid",
                     str(GRIDS / "lane_keeping_viability_coarse.toml"), "--witness-frames", "1", "--falsify", "4"],
    "rotorpy-loop": ["rotorpy-loop", "--workers", "2", "--samples", "8", "--falsify", "8", "--flights", "6",
                     "--empirical", "8", "--grid", str(TINY)],
}
IGNORED = {"timings", "seconds", "provenance", "wall_seconds", "per_scenario_seconds", "summary"}
"""Keys whose values are times or the run's own record, not results."""


def capture(out: Path, only) -> int:
    import numpy as np

    from reachsafe import cli
    from reachsafe.cases.quadrotor import synthesize_flights
    out.mkdir(parents=True, exist_ok=True)
    log = out / "benchmark-log.csv"
    synthesize_flights(n_flights=100, duration=3.0, seed=0, lag_tau=0.05,
                       extra_acceleration=lambda z, v, t: -0.1 * v * np.abs(v)).write_csv(log)
    for name, argv in RUNS.items():
        if only and name not in only:
            continue
        argv = [a.format(benchmark_log=log) for a in argv] + ["--out", str(out / name), "--quiet"]
        print(f"{name}: reachsafe {' '.join(argv)}", flush=True)
        if cli.main(argv) != 0:
            return 1
    return 0


def differences(a, b, path: str = "") -> list[str]:
    """Every place where the JSON values ``a`` and ``b`` differ (``IGNORED`` keys aside)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            if key in IGNORED:
                continue
            if key not in a or key not in b:
                out.append(f"{path}.{key}: only in {'after' if key not in a else 'before'}")
            else:
                out += differences(a[key], b[key], f"{path}.{key}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} entries before, {len(b)} after"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]")]
    same = a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))
    return [] if same else [f"{path}: {a!r} before, {b!r} after"]


def compare(before: Path, after: Path) -> int:
    found, compared = [], 0
    for path in sorted(before.rglob("*.json")):
        if "checkpoint" in path.parts:
            continue
        other = after / path.relative_to(before)
        if not other.is_file():
            found.append(f"{path.relative_to(before)}: missing after")
            continue
        compared += 1
        found += [f"{path.relative_to(before)}{d}" for d in
                  differences(json.loads(path.read_text()), json.loads(other.read_text()))]
    print("\n".join(found) if found else f"{compared} result files: every number the same")
    return 1 if found or not compared else 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("capture", help="run the small runs into OUT")
    c.add_argument("out", type=Path)
    c.add_argument("--only", nargs="+", choices=sorted(RUNS), help="only these runs")
    d = sub.add_parser("compare", help="compare two captures key by key")
    d.add_argument("before", type=Path)
    d.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    return capture(args.out, args.only) if args.command == "capture" else compare(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
