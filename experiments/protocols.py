"""Identification on recording protocols nobody tuned on: logs recorded under protocols drawn at
random (``reachsafe.cases.quadrotor.protocols.draw_protocol``: excitation 5-50 % of hover, PD gains, set-point
changes, flights of 3-120 s, mid-flight starts, clock jitter, lost samples, 50-500 Hz), each identified as
``reachsafe identify`` does, against the truth it was recorded from:

- ``--truths rotorpy``: RotorPy logs of two vehicles, against what RotorPy's source has: a first-order lag on
  rotor speed (tau_m) and rotor drag (n k_z omega_max / m);
- ``--truths catalog``: synthetic logs of each catalog effect (``protocols.CATALOG_TRUTHS``: the grey-box
  model itself with one effect switched on, both non-default lag forms included; a ground effect's protocol
  hovers low, 0.1-0.8 m, and is judged by the extra thrust it predicts at 0.15-0.4 m, moved into the heights
  the log flew: the report's ``state_range``).

    python experiments/protocols.py [--truths rotorpy catalog] [--effects NAME ...] [--protocols 20]
        [--indices I ...] [--samples 6000] [--seed 160] [--out results/protocols]

``--effects`` keeps only those of the catalog truths, ``--indices`` only those of the drawn protocols (the
others are still drawn, so protocol i is the same with or without it).

Each finished (protocol, truth) is kept in OUT/rows.jsonl, keyed by the protocol, seed, sample count and
reachsafe's version and source, so a rerun of the same code resumes; OUT/results.json holds every row, the
counts and the run's provenance (the documentation's tables are rendered from it). A row passes when, with
excitation >= 15 % of hover, exactly the true effects are named (names and forms, or a form the report says the
data cannot resolve with the true one among the tied forms) with coefficients within 10 %, and in every case
nothing else is named; a row is "reported unresolved" when nothing
false is named and the report says the data cannot resolve a true effect (confounded with another, or below
the smallest size these data would name) (``protocols.judge``).
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from reachsafe.cases.quadrotor import VerticalFlight
from reachsafe.cases.quadrotor import protocols as p
from reachsafe.cases.rotorpy_loop import vehicle
from reachsafe.fingerprint import reachsafe_identity
from reachsafe.identification import from_columns, identify_log
from reachsafe.files import write_json
from reachsafe.provenance import Run
from reachsafe.runtime import configure, make_room_for_programs

VEHICLES = ("crazyflie", "crazyfliebrushless")


def subjects(truths, effects=None) -> list:
    """(label, model, record(protocol, seed) -> log columns, truth, probes, the protocol as recorded) per truth
    (of the catalog's, those named in ``effects``; default all)."""
    out = []
    if "rotorpy" in truths:
        for name in VEHICLES:
            constants = vehicle.RotorPyVertical(name).constants
            out.append((name, VerticalFlight(k=constants.k, g=-9.81),
                        lambda protocol, seed, name=name: vehicle.record(name, protocol, seed),
                        vehicle.true_effects(constants), {}, lambda protocol: protocol))
    if "catalog" in truths:
        model = VerticalFlight(k=12.0, g=-9.81)
        for name, truth in p.CATALOG_TRUTHS.items():
            if effects is not None and name not in effects:
                continue
            out.append((name, model, lambda protocol, seed, truth=truth: p.record(
                p.GreyBoxTruth(model, truth.effects), protocol, seed), truth.effects, truth.probes, truth.protocol))
    return out


def main(argv=None) -> int:
    run = Run()
    configure(plotting="Agg")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--truths", nargs="+", choices=("rotorpy", "catalog"), default=["rotorpy"])
    parser.add_argument("--effects", nargs="+", choices=tuple(p.CATALOG_TRUTHS), default=None,
                        help="only these catalog truths")
    parser.add_argument("--protocols", type=int, default=20)
    parser.add_argument("--indices", type=int, nargs="+", default=None, help="only these protocols (0-based)")
    parser.add_argument("--samples", type=int, default=6000, help="logged samples per log (all flights)")
    parser.add_argument("--seed", type=int, default=160)
    parser.add_argument("--out", type=Path, default=Path("results") / "protocols")
    args = parser.parse_args(argv)
    if args.indices is not None and not all(0 <= i < args.protocols for i in args.indices):
        parser.error(f"--indices {args.indices}: each must be in 0..{args.protocols - 1} (of --protocols)")
    args.out.mkdir(parents=True, exist_ok=True)
    rows_path = args.out / "rows.jsonl"
    done = {}
    if rows_path.exists():
        for line in rows_path.read_text().splitlines():
            row = json.loads(line)
            done[(row["protocol_index"], row["vehicle"], row["key"])] = row
    rng = np.random.default_rng(args.seed)
    protocols = [p.draw_protocol(rng, args.samples) for _ in range(args.protocols)]
    rows = []
    for i, drawn in enumerate(protocols):
        if args.indices is not None and i not in args.indices:
            continue
        for label, model, record, truth, probes, as_recorded in subjects(args.truths, args.effects):
            protocol = as_recorded(drawn)
            key = json.dumps([dataclasses.asdict(protocol), args.seed, args.samples, reachsafe_identity()])
            if (i, label, key) in done:
                rows.append(done[(i, label, key)])
                continue
            make_room_for_programs()  # a new log shape compiles new programs: keep below the memory-map limit
            start = time.perf_counter()
            log = from_columns(record(protocol, 1000 + i), model, saturated="use")  # the recorder's actuator
            # delivers the clipped command exactly
            recorded = time.perf_counter() - start
            report, _ = identify_log(log, model)
            row = {"protocol_index": i, "vehicle": label, "key": key, "protocol": dataclasses.asdict(protocol),
                   "truth": list(truth), **p.judge(report.to_json(), truth, protocol, probes),
                   "reading": report.reading, "state_range": report.state_range, "unexplained": report.unexplained,
                   "gain": report.gain["multi_step_rmse"],
                   "seconds": {"record": round(recorded, 1), "identify": report.seconds}}
            with rows_path.open("a") as f:
                f.write(json.dumps(row) + "\n")
            rows.append(row)
            print(f"protocol {i:2d} {label:18s} {row['verdict']:30s} {row['named']} "
                  f"({row['seconds']['record']:.0f} + {row['seconds']['identify']:.0f} s)", flush=True)
    lines = [p.table(rows)]
    passed = sum(row["verdict"] == "pass" for row in rows)
    reported = sum(row["verdict"].startswith("reported unresolved") for row in rows)
    lines.append(f"\n{passed} of {len(rows)} logs pass; {reported} name nothing false and report the true effect as "
                 f"one these data cannot resolve; {len(rows) - passed - reported} fail.")
    write_json(args.out / "results.json", {"rows": rows, "passed": passed, "reported_unresolved": reported,
                                           "failed": len(rows) - passed - reported, "provenance": run.finish()})
    print("\n".join(lines))
    return 0 if passed + reported == len(rows) else 1  # 1: some log named a false effect or missed a true one


if __name__ == "__main__":
    raise SystemExit(main())
