"""Identification on recording protocols nobody tuned on (issue 16): RotorPy logs of two vehicles under
protocols drawn at random (``reachsafe.cases.rotorpy_loop.draw_protocol``: excitation 5-50 % of hover, PD
gains, set-point changes, flights of 3-120 s, mid-flight starts, clock jitter, lost samples, 50-500 Hz),
each identified as ``reachsafe identify`` does, against what RotorPy's source has: a first-order lag on rotor
speed (tau_m) and rotor drag (n k_z omega_max / m).

    python experiments/protocols.py [--protocols 20] [--samples 6000] [--seed 160] [--out results/protocols]

Each finished (protocol, vehicle) is kept in OUT/rows.jsonl, keyed by the protocol, seed, sample count and
reachsafe's version and source, so a rerun of the same code resumes; OUT/table.md is the README's
table. A row passes when, with excitation >= 15 % of hover, exactly the true effects are named (names and
forms, or a form the report says the data cannot resolve with the true one among the tied forms) with
coefficients within 10 %, and in every case nothing else is named.
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from reachsafe.cases.quadrotor import VerticalFlight
from reachsafe.cases.rotorpy_loop.vehicle import TRUE_EFFECTS, RotorPyVertical, draw_protocol, judge, record
from reachsafe.fingerprint import reachsafe_identity
from reachsafe.identification import from_columns, identify_log
from reachsafe.runtime import configure

VEHICLES = ("crazyflie", "crazyfliebrushless")


def main(argv=None) -> int:
    configure(plotting="Agg")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocols", type=int, default=20)
    parser.add_argument("--samples", type=int, default=6000, help="logged samples per log (all flights)")
    parser.add_argument("--seed", type=int, default=160)
    parser.add_argument("--out", type=Path, default=Path("results") / "protocols")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows_path = args.out / "rows.jsonl"
    done = {}
    if rows_path.exists():
        for line in rows_path.read_text().splitlines():
            row = json.loads(line)
            done[(row["protocol_index"], row["vehicle"], row["key"])] = row
    rng = np.random.default_rng(args.seed)
    protocols = [draw_protocol(rng, args.samples) for _ in range(args.protocols)]
    rows = []
    for i, protocol in enumerate(protocols):
        for vehicle in VEHICLES:
            key = json.dumps([dataclasses.asdict(protocol), args.seed, args.samples, reachsafe_identity()])
            if (i, vehicle, key) in done:
                rows.append(done[(i, vehicle, key)])
                continue
            start = time.perf_counter()
            constants = RotorPyVertical(vehicle).constants
            model = VerticalFlight(k=constants.k, g=-9.81)
            log = from_columns(record(vehicle, protocol, seed=1000 + i), model)
            recorded = time.perf_counter() - start
            report, _ = identify_log(log, model)
            row = {"protocol_index": i, "vehicle": vehicle, "key": key, "protocol": dataclasses.asdict(protocol),
                   **judge(report, constants, protocol), "reading": report["reading"],
                   "unexplained": report["unexplained"], "gain": report["gain"]["multi_step_rmse"],
                   "seconds": {"record": round(recorded, 1), "identify": report["seconds"]}}
            with rows_path.open("a") as f:
                f.write(json.dumps(row) + "\n")
            rows.append(row)
            print(f"protocol {i:2d} {vehicle:18s} {row['verdict']:30s} {row['named']} "
                  f"({row['seconds']['record']:.0f} + {row['seconds']['identify']:.0f} s)", flush=True)
    lines = ["| # | vehicle | rate Hz | flights x s | excitation | jitter | lost | settled | named (form) | "
             "tau / c error | verdict |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        p = row["protocol"]
        errors = " / ".join(f"{100 * row['errors'][n]:+.1f} %" if n in row["errors"] else "-" for n in TRUE_EFFECTS)
        named = ", ".join(f"{n} ({f})" if f else n for n, f in row["named"].items()) or "nothing"
        lines.append(f"| {row['protocol_index']} | {row['vehicle']} | {p['rate']:.0f} | {p['flights']} x "
                     f"{p['duration']:.1f} | {100 * p['excitation']:.0f} % | {100 * p['jitter']:.1f} % | "
                     f"{100 * p['drop']:.2f} % | {'yes' if p['settled'] else 'no'} | {named} | {errors} | "
                     f"{row['verdict']} |")
    passed = sum(row["verdict"] == "pass" for row in rows)
    lines.append(f"\n{passed} of {len(rows)} logs pass.")
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0 if passed == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
