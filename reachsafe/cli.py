"""Command line: one subcommand per registered case study (``reachsafe quadrotor``, ``reachsafe
running-example``, ...) and ``reachsafe identify``.

Bad input ends with one line ``reachsafe: error: ...`` on stderr and exit status 2, never a traceback; Ctrl-C
during a run leaves a valid checkpoint, says how to resume and exits with status 130.
"""

import argparse
import sys
from pathlib import Path

from reachsafe import plugins
from reachsafe.errors import ReachsafeError, check_finite, check_positive_int, check_seed
from reachsafe.falsification import METHODS
from reachsafe.levelset import ACCURACIES, SolverSettings
from reachsafe.scenario import MAX_SAMPLES, Scenario, scenario_size
from reachsafe.files import locked, prepare_folder
from reachsafe.provenance import Run
from reachsafe.report import write_identification, write_report, write_study
from reachsafe.runtime import configure, make_room_for_programs


SAFE_SET_GRIDS = {"coarse": 41, "fine": 81}
"""Grid nodes per axis of the identify command's safe-set stage (the lag axis gets about a fifth)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        sys.stderr.write(f"reachsafe: error: {message}\n")
        sys.exit(2)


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
    p.add_argument("--accuracy", default=SolverSettings.accuracy, choices=ACCURACIES,
                   help=f"hj_reachability solver accuracy (default {SolverSettings.accuracy})")
    p.add_argument("--allow-large-n", action="store_true", help=f"accept more than {MAX_SAMPLES} scenarios")
    p.add_argument("--falsify", type=int, metavar="BUDGET",
                   help="also search for the worst (environment, controller) pair with BUDGET system executions: "
                        "adds d_f (a lower bound on the worst case) and E_spec(max(d_b, d_f))")
    p.add_argument("--falsify-method", default="cma", choices=METHODS,
                   help="the search of --falsify: CMA-ES (default) or the cross-entropy method")


def _check_common(args) -> None:
    """Validate the common options before anything is built or computed."""
    scenario_size(args.samples, args.eps, args.beta, args.allow_large_n)
    check_seed(args.seed)
    if args.workers is not None:
        check_positive_int("number of workers", args.workers)
    if args.sample_timeout is not None and not check_finite("sample timeout", args.sample_timeout) > 0:
        raise ReachsafeError(f"sample timeout must be positive, got {args.sample_timeout!r}")
    if args.falsify is not None:
        check_positive_int("falsification budget", args.falsify)
    if args.workers is not None and args.scheduler is not None:
        raise ReachsafeError("give either --workers or --scheduler, not both")


def _done_in(folder: Path) -> int:
    """Samples recorded in the checkpoints of ``folder``."""
    return sum(max(0, len(f.read_text().splitlines()) - 1) for f in folder.glob("*.jsonl"))


class Interrupted(Exception):
    """Ctrl-C during a run: the checkpoint is valid and the command can be rerun to resume."""


def _prepare_case(entry, args):
    """The case's options checked, its output folder writable and its study built (bad input fails here)."""
    _check_common(args)
    out = prepare_folder(args.out or Path("results") / entry.folder(args))
    study = entry.build(args)
    return lambda: _run_case(entry, args, study, out)


def _run_case(entry, args, study, out: Path) -> None:
    with locked(out):
        result = _run_study(study, args, out / "checkpoint")
        printed = None if entry.summary is None else entry.summary(result)
        write_study(study, result, out, provenance=args.provenance.finish(), summary=printed)
    for warning in result.warnings():
        sys.stderr.write(f"reachsafe: warning: {warning}\n")
    if not args.quiet and printed is not None:
        print(printed)


def _run_study(study, args, checkpoints: Path):
    """``run_study`` with the common options, its workers closed however it ends (Ctrl-C: the checkpoints kept)."""
    from reachsafe.executors import Workers
    from reachsafe.study import RunSettings, run_study
    workers = None
    try:
        workers = Workers.make(args.workers, args.scheduler)
        size = Scenario(args.eps, args.beta, n=args.samples, allow_large=args.allow_large_n)
        return run_study(study, size, RunSettings(seed=args.seed, executor=workers, sample_timeout=args.sample_timeout,
                                                  checkpoint_dir=checkpoints, progress=not args.quiet,
                                                  falsify=args.falsify, falsify_method=args.falsify_method))
    except KeyboardInterrupt:
        done = _done_in(checkpoints) if checkpoints.exists() else 0
        raise Interrupted(f"interrupted: {done} finished samples are kept in {str(checkpoints)!r}; "
                          "run the same command again to resume") from None
    finally:
        if workers is not None:
            workers.close()


def _pairs(items, what: str, example: str) -> dict:
    pairs = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not (sep and key and value):
            raise ReachsafeError(f"{what} expects NAME=VALUE, e.g. {example}, got {item!r}")
        pairs[key] = value
    return pairs


def _numbers(items, what: str, example: str) -> dict:
    """``NAME=VALUE`` options (``--param``, ``--signal-at``) as {name: float}."""
    numbers = {}
    for name, value in _pairs(items, what, example).items():
        try:
            numbers[name] = float(value)
        except ValueError:
            raise ReachsafeError(f"{what} {name} must be a number, got {value!r}") from None
    return numbers


def _settings(items) -> dict:
    """``--setting NAME=VALUE`` as ``SelectionSettings`` keywords, each value of its field's type."""
    import dataclasses

    from reachsafe.identification import SelectionSettings
    types = {f.name: f.type for f in dataclasses.fields(SelectionSettings)}
    settings = {}
    for name, value in _pairs(items, "--setting", "bic_threshold=20").items():
        if name not in types:
            raise ReachsafeError(f"--setting {name!r} is not a selection setting (reachsafe.identification."
                                 "SelectionSettings: bic_threshold, min_reduction, form_evidence, ...)")
        try:
            settings[name] = types[name](value)
        except ValueError:
            raise ReachsafeError(f"--setting {name} must be {'an integer' if types[name] is int else 'a number'}, "
                                 f"got {value!r}") from None
    SelectionSettings(**settings)  # a bad value is refused before any log is read
    return settings


def _prepare_identify(args):
    """The model, its parameters, the column mapping and settings checked and the logs read (bad input fails
    here); returns the identification."""
    from reachsafe.identification import read_logs
    from reachsafe.identification.expressions import assignment

    models = plugins.models()
    if args.model not in models:
        raise ReachsafeError(f"unknown model {args.model!r}; available: {', '.join(sorted(models))}")
    entry = models[args.model]
    params = _numbers(args.param, "--param", "k=12")
    try:
        model = entry.make(**params)
    except TypeError:
        raise ReachsafeError(f"model {args.model!r} has no parameter among {sorted(params)}") from None
    unknown = sorted(set(args.candidates or ()) - set(model.catalog))
    if unknown:
        raise ReachsafeError(f"--candidates names {', '.join(map(repr, unknown))}, not an effect of model "
                             f"{args.model!r} (its catalog: {', '.join(sorted(model.catalog))})")
    columns = _pairs(args.column, "--column", "vz=climb_rate")
    for text in args.control or []:
        name, expression = assignment(text, "--control")
        if name not in model.controls:
            raise ReachsafeError(f"--control names {name!r}, which is not a control of model {args.model!r} "
                                 f"({', '.join(model.controls)})")
        columns[name] = expression.text.strip()
    for name, value in (("--window", args.window), ("--horizon", args.horizon)):
        if value is not None and not check_finite(name, value) > 0:
            raise ReachsafeError(f"{name} must be positive, got {value!r}")
    if not check_finite("--gap", args.gap) > 1:
        raise ReachsafeError(f"--gap must be above 1 (times the median step), got {args.gap!r}")
    signals = dict(assignment(text, "--signal") for text in args.signal or [])
    held = _numbers(args.signal_at, "--signal-at", "vbat=3.7")
    for name, value in held.items():
        if name not in signals:
            raise ReachsafeError(f"--signal-at names {name!r}, which no --signal defines"
                                 f"{' (signals: ' + ', '.join(signals) + ')' if signals else ''}")
        check_finite(f"--signal-at {name}", value)
    settings = _settings(args.setting)
    out = prepare_folder(args.out or Path("results") / "identify")
    log = read_logs(args.data, model, column_map=columns or None, keep=args.keep, gap=args.gap,
                    saturated=args.saturated, signals={name: e.text.strip() for name, e in signals.items()})
    return lambda: _identify_into(out, args, entry, model, log, settings, held)


def _identify_into(out: Path, args, entry, model, log, settings: dict, held: dict) -> None:
    from reachsafe.identification import identify_log, summary
    from reachsafe.plot import identification_figure
    level = "off" if args.no_safe_sets else args.safe_sets
    safe_sets = None if level == "off" else entry.safe_sets
    points = SAFE_SET_GRIDS.get(level, 0) if args.grid_points is None else args.grid_points
    with locked(out):
        report, details = identify_log(log, model, n_boot=args.boot, seed=check_seed(args.seed),
                                       safe_sets=safe_sets, grid_points=points, refuse_glitches=args.refuse_glitches,
                                       source=", ".join(str(p) for p in args.data), window=args.window,
                                       horizon=args.horizon, signals_at=held, candidates=args.candidates,
                                       **settings)
        write_identification(report, (entry.figure or identification_figure)(report, details), out,
                             provenance=args.provenance.finish())
    if not args.quiet:
        print(summary(report))


def _cache(args) -> None:
    from reachsafe.runtime import cache_usage, clear_cache
    usage = clear_cache() if args.action == "clear" else cache_usage()
    if usage["folder"] is None:
        print("no compilation cache (REACHSAFE_JAX_CACHE is empty)")
        return
    held = ", ".join(f"{usage[k]['files']} {k} programs ({usage[k]['bytes'] / 2 ** 20:.1f} MiB)"
                     for k in ("compiled", "traced"))
    print(f"{'removed from' if args.action == 'clear' else 'in'} {usage['folder']}: {held}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="reachsafe", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for entry in plugins.cases().values():
        p = sub.add_parser(entry.name, help=entry.help)
        entry.add_arguments(p)
        _add_common(p, seed=entry.default_seed)
        p.set_defaults(prepare=lambda args, entry=entry: _prepare_case(entry, args))
    _add_identify(sub.add_parser("identify", help="from flight logs: what the model gets wrong, why, and the gain"))
    c = sub.add_parser("cache", help="show the compilation cache's folder and size, or clear it")
    c.add_argument("action", nargs="?", choices=("show", "clear"), default="show",
                   help="show (default) or clear: remove the compiled and traced programs (later runs compile again)")
    c.set_defaults(prepare=lambda args: lambda: _cache(args))
    r = sub.add_parser("report", help="rebuild report.html of a finished run's output folder")
    r.add_argument("folder", type=Path, help="a study's or identify's output folder (results.json or report.json)")
    r.set_defaults(prepare=lambda args: lambda: print(write_report(args.folder)))
    return parser


def _add_identify(i: argparse.ArgumentParser) -> None:
    from reachsafe.identification.selector import FIT_WINDOW
    from reachsafe.identification.logs import GAP

    i.add_argument("data", type=Path, nargs="+", help="CSV, NPZ or Crazyflie micro-SD logs, long format: t, the "
                   "model's states and controls (quadrotor-vertical: z, vz, u), optionally trajectory; several files "
                   "= several flights")
    i.add_argument("--model", default="quadrotor-vertical",
                   help=f"grey-box model: {', '.join(sorted(plugins.models()))} (default quadrotor-vertical)")
    i.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="a parameter of the base model, e.g. --param k=19.17 (quadrotor-vertical: k, default 12)")
    i.add_argument("--column", action="append", metavar="OURS=THEIRS",
                   help="map a column name or an expression of columns, in the names the vehicle logs, e.g. "
                   "--column vz=climb_rate, --column 'z=stateEstimate.z / 1000', --column t=timestamp/1000 "
                   "(repeatable)")
    i.add_argument("--control", action="append", metavar="'U = EXPR'",
                   help="a control from the log's columns in physical units, e.g. --control 'u = thrust_cmd_N * R33 "
                   "/ 0.6' (repeatable)")
    i.add_argument("--signal", action="append", metavar="'NAME = EXPR'",
                   help="a logged signal effects may read besides the states and controls, e.g. --signal "
                   "vbat=pwr_pm_vbat, --signal 'vh = sqrt(vx**2 + vy**2)' (quadrotor-vertical: vbat for "
                   "battery_voltage, vh for translational_lift and translational_drag; repeatable)")
    i.add_argument("--signal-at", action="append", metavar="NAME=VALUE",
                   help="hold a signal at VALUE in the extended model's safe sets (default: a disturbance over the "
                   "range logged), e.g. --signal-at vbat=3.7 (repeatable)")
    i.add_argument("--keep", metavar="CONDITION",
                   help="use only rows where CONDITION holds, e.g. --keep 'airborne == 1 and z_m > 0.047'; a flight "
                   "is split where it fails")
    i.add_argument("--gap", type=float, default=GAP,
                   help=f"a step longer than GAP times the median step cuts the flight (default {GAP:g}); any "
                   "shorter step is clock jitter, simulated exactly")
    i.add_argument("--saturated", choices=("drop", "use"), default="drop",
                   help="rows whose control sits at a bound of the model's range (a command pinned at its limit): "
                   "left out (default) or used (a simulator that applies the clipped command exactly)")
    i.add_argument("--window", type=float, default=FIT_WINDOW,
                   help=f"seconds per fit window (multiple shooting, default {FIT_WINDOW:g})")
    i.add_argument("--horizon", type=float,
                   help="seconds of the held-out prediction windows (default: the model's spec horizon, 1 s for "
                   "quadrotor-vertical)")
    i.add_argument("--candidates", nargs="+", metavar="EFFECT",
                   help="the catalog effects that may be named (default: all of the model's catalog), e.g. "
                   "--candidates thrust_gain linear_drag")
    i.add_argument("--setting", action="append", metavar="NAME=VALUE",
                   help="a selection hyperparameter (SelectionSettings), e.g. --setting bic_threshold=20 (repeatable; "
                   "recorded in report.json's settings)")
    i.add_argument("--boot", type=int, default=0,
                   help="bootstrap resamples over flights for the intervals (default 0: the sandwich covariance)")
    i.add_argument("--safe-sets", choices=("off", *SAFE_SET_GRIDS), default="coarse",
                   help="the safe-set stage (E_spec(d) of both models; a 3-D solve when a lag is named): off, "
                   f"coarse ({SAFE_SET_GRIDS['coarse']} nodes per axis, default) or fine "
                   f"({SAFE_SET_GRIDS['fine']})")
    i.add_argument("--grid-points", type=int, help="grid nodes per axis for the safe sets (overrides --safe-sets)")
    i.add_argument("--no-safe-sets", action="store_true", help="the same as --safe-sets off")
    i.add_argument("--refuse-glitches", action="store_true",
                   help="stop with an error naming glitch rows instead of excluding and reporting them")
    i.add_argument("--seed", type=int, default=0)
    i.add_argument("--out", type=Path, help="output folder (default results/identify)")
    i.add_argument("--quiet", action="store_true")
    i.set_defaults(prepare=_prepare_identify)


def prepare(argv=None, provenance: Run | None = None):
    """The command ``argv`` checked and made ready, without computing: the arguments parsed, every option
    checked, the case's study built or the logs read. Returns the call that computes and writes.

    Raises
    ------
    ReachsafeError
        Bad input, in one sentence (``SystemExit`` for arguments the parser refuses).

    Examples
    --------
    >>> import tempfile
    >>> from reachsafe.cli import prepare
    >>> job = prepare(["running-example", "--samples", "20", "--out", tempfile.mkdtemp()])   # nothing computed
    >>> prepare(["running-example", "--samples", "0"])
    Traceback (most recent call last):
    reachsafe.errors.ReachsafeError: number of samples must be a positive integer, got 0
    """
    args = build_parser().parse_args(argv)
    args.provenance = Run(sys.argv if argv is None else ["reachsafe", *argv]) if provenance is None else provenance
    return args.prepare(args)


def main(argv=None, provenance=None) -> int:
    """Run the command line ``argv`` (default ``sys.argv``); ``provenance``: the ``Run`` its result files record
    (a script that calls the command records its own command line). Returns the exit status."""
    run = Run(sys.argv if argv is None else ["reachsafe", *argv]) if provenance is None else provenance
    configure(plotting="Agg")
    make_room_for_programs()  # the command owns its process: a long-lived caller's programs may be dropped
    try:
        prepare(argv, run)()
    except ReachsafeError as err:
        sys.stderr.write(f"reachsafe: error: {err}\n")
        return 2
    except Interrupted as err:
        sys.stderr.write(f"reachsafe: {err}\n")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
