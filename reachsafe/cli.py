"""Command line: one subcommand per registered case study (``reachsafe quadrotor``, ``reachsafe
running-example``, ...) and ``reachsafe identify``.

Bad input ends with one line ``reachsafe: error: ...`` on stderr and exit status 2, never a traceback; Ctrl-C
during a run leaves a valid checkpoint, says how to resume and exits with status 130.
"""

import argparse
import json
import math
import os
import sys
from pathlib import Path

from reachsafe.errors import ReachsafeError
from reachsafe.levelset import ACCURACIES, ACCURACY


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        sys.stderr.write(f"reachsafe: error: {message}\n")
        sys.exit(2)


def _jsonable(value):
    """Results with non-finite floats written as strings ("inf", "nan"): JSON has no such numbers."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def _prepare(out_dir: Path) -> Path:
    """Create the output folder and check that it takes files, before any computation."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".reachsafe-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise ReachsafeError(f"cannot write results to {str(out_dir)!r}: {err.strerror}") from None
    return out_dir


def _write_json(path: Path, data: dict) -> None:
    """Write ``path`` atomically: a reader sees the old file or the complete new one."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(_jsonable(data), indent=2, allow_nan=False) + "\n")
        os.replace(tmp, path)
    except OSError as err:
        raise ReachsafeError(f"cannot write {str(path)!r}: {err.strerror}") from None


def _save_figure(fig, path: Path, dpi: int = 130) -> None:
    import matplotlib.pyplot as plt
    try:
        fig.savefig(path, dpi=dpi)
    except OSError as err:
        raise ReachsafeError(f"cannot write {str(path)!r}: {err.strerror}") from None
    finally:
        plt.close(fig)


def _add_common(p, seed):
    p.add_argument("--eps", type=float, help="violation parameter of Proposition 3 (default 0.01)")
    p.add_argument("--beta", type=float, help="confidence parameter (default 1e-6)")
    p.add_argument("--samples", type=int, help="number of scenarios N instead of --eps")
    p.add_argument("--seed", type=int, default=seed, help=f"random seed (default {seed})")
    p.add_argument("--out", type=Path, required=False, help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    p.add_argument("--workers", type=int, help="run black-box executions on a local Dask cluster of N "
                   "single-threaded processes (a process pool without reachsafe[dask])")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run black-box executions on an existing Dask cluster")
    p.add_argument("--sample-timeout", type=float, metavar="S",
                   help="record a black-box execution that takes longer than S seconds as a failure")
    p.add_argument("--accuracy", default=ACCURACY, choices=ACCURACIES,
                   help=f"hj_reachability solver accuracy (default {ACCURACY})")


def _done_in(folder: Path) -> int:
    """Samples recorded in the checkpoints of ``folder``."""
    return sum(max(0, len(f.read_text().splitlines()) - 1) for f in folder.glob("*.jsonl"))


class Interrupted(Exception):
    """Ctrl-C during a run: the checkpoint is valid and the command can be rerun to resume."""


def _run_case(entry, args) -> None:
    from reachsafe.executors import Workers
    from reachsafe.plotting import area_curve_figure
    from reachsafe.study import run_study

    out = _prepare(args.out or Path("results") / entry.out_name(args))
    study = entry.build(args)
    checkpoints = out / "checkpoint"
    workers = None
    try:
        workers = Workers.make(args.workers, args.scheduler)
        result = run_study(study, n=args.samples, eps=args.eps, beta=args.beta, seed=args.seed, executor=workers,
                           sample_timeout=args.sample_timeout, checkpoint_dir=checkpoints, progress=not args.quiet)
    except KeyboardInterrupt:
        done = _done_in(checkpoints) if checkpoints.exists() else 0
        raise Interrupted(f"interrupted: {done} finished samples are kept in {str(checkpoints)!r}; "
                          "run the same command again to resume") from None
    finally:
        if workers is not None:
            workers.close()
    if study.figure is not None:
        _save_figure(study.figure(study, result), out / "figure.png")
    if result.area_curve:
        _save_figure(area_curve_figure(result), out / "area-curve.png")
    _write_json(out / "results.json", result.to_json())
    for warning in result.warnings():
        sys.stderr.write(f"reachsafe: warning: {warning}\n")
    if not args.quiet and entry.summary is not None:
        print(entry.summary(result))


def summary_line(report: dict) -> str:
    """One human sentence: what is wrong, the cause, the gain."""
    if not report["effects"]:
        cause = "no catalog effect needed"
    else:
        parts = []
        for e in report["effects"]:
            coefficients = ", ".join(f"{p} = {v:.4g} [{e['ci95'][p][0]:.4g}, {e['ci95'][p][1]:.4g}] {e['units'][p]}"
                                     for p, v in e["coefficients"].items())
            parts.append(f"{e['name']} ({coefficients})")
        cause = "cause: " + "; ".join(parts)
    g = report["gain"]
    text = (f"{cause}; held-out 1-s prediction RMSE {report['baseline']['multi_step_rmse'] * 100:.2f} -> "
            f"{report['extended']['multi_step_rmse'] * 100:.2f} cm ({-100 * g['multi_step_rmse']:+.0f} %), "
            f"one-step v_z RMSE {-100 * g['one_step_rmse']['vz']:+.1f} %")
    if report["unexplained"]:
        text += "; residual structure remains that no catalog effect explains (unexplained)"
    if "safe_set_area" in report:
        s = report["safe_set_area"]
        text += (f"; safe-set area E_spec(d) {s['base']['E_spec_d']:.3f} (d = {s['base']['d']:.3f}) -> "
                 f"{s['extended']['E_spec_d']:.3f} (d = {s['extended']['d']:.3f})")
    return text


def _identify(args) -> None:
    from reachsafe.flightdata import read_log
    from reachsafe.identify import identify_log
    from reachsafe.plotting import identification_figure

    if args.model != "quadrotor-vertical":
        raise ReachsafeError(f"unknown model {args.model!r}; available: quadrotor-vertical")
    mapping = {}
    for item in args.column or []:
        ours, sep, theirs = item.partition("=")
        if not (sep and ours and theirs):
            raise ReachsafeError(f"--column expects OURS=THEIRS, e.g. vz=climb_rate, got {item!r}")
        mapping[ours] = theirs
    out = _prepare(args.out or Path("results") / "identify")
    log = read_log(args.data, column_map=mapping or None)
    report, details = identify_log(log, k=args.k, n_boot=args.boot, seed=args.seed,
                                   safe_sets=not args.no_safe_sets, grid_points=args.grid_points)
    _save_figure(identification_figure(report, details), out / "figure.png", dpi=120)
    _write_json(out / "report.json", report)
    if not args.quiet:
        print(summary_line(report))


def build_parser() -> argparse.ArgumentParser:
    from reachsafe.cases import load_all
    from reachsafe.study import CASES

    load_all()
    parser = _Parser(prog="reachsafe", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for entry in CASES.values():
        p = sub.add_parser(entry.name, help=entry.help)
        entry.add_arguments(p)
        _add_common(p, seed=entry.default_seed)
        p.set_defaults(run=lambda args, entry=entry: _run_case(entry, args))
    i = sub.add_parser("identify", help="from flight logs: what the model gets wrong, why, and the gain")
    i.add_argument("data", type=Path, help="CSV or NPZ, long format: trajectory, t, z, vz, u")
    i.add_argument("--model", default="quadrotor-vertical")
    i.add_argument("--k", type=float, default=12.0, help="thrust gain the model assumes (default 12)")
    i.add_argument("--column", action="append", metavar="OURS=THEIRS",
                   help="map a column name, e.g. --column vz=climb_rate (repeatable)")
    i.add_argument("--boot", type=int, default=20, help="bootstrap resamples over flights (default 20)")
    i.add_argument("--grid-points", type=int, default=81, help="grid nodes per axis for the safe sets")
    i.add_argument("--no-safe-sets", action="store_true", help="skip the safe-set areas")
    i.add_argument("--seed", type=int, default=0)
    i.add_argument("--out", type=Path, help="output folder (default results/identify)")
    i.add_argument("--quiet", action="store_true")
    i.set_defaults(run=_identify)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.run(args)
    except ReachsafeError as err:
        sys.stderr.write(f"reachsafe: error: {err}\n")
        return 2
    except Interrupted as err:
        sys.stderr.write(f"reachsafe: {err}\n")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
