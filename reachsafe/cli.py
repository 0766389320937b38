"""Command line: ``reachsafe quadrotor``, ``reachsafe running-example``, ``reachsafe identify``.

Bad input ends with one line ``reachsafe: error: ...`` on stderr and exit status 2, never a traceback.
"""

import argparse
import json
import math
import sys
from pathlib import Path

from reachsafe.errors import ReachsafeError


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


def _write(out_dir: Path, results: dict, fig) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "results.json").write_text(json.dumps(_jsonable(results), indent=2, allow_nan=False) + "\n")
        fig.savefig(out_dir / "figure.png", dpi=130)
    except OSError as err:
        raise ReachsafeError(f"cannot write results to {str(out_dir)!r}: {err.strerror}") from None


def _add_sampling(p, seed):
    p.add_argument("--eps", type=float, help="violation parameter of Proposition 3 (default 0.01)")
    p.add_argument("--beta", type=float, help="confidence parameter (default 1e-6)")
    p.add_argument("--samples", type=int, help="number of scenarios N instead of --eps")
    p.add_argument("--seed", type=int, default=seed, help=f"random seed (default {seed})")
    p.add_argument("--out", type=Path, required=False, help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary")


def _quadrotor(args) -> None:
    from reachsafe.cases import quadrotor
    from reachsafe.grids import load_grid
    from reachsafe.metric import replay
    from reachsafe.plotting import quadrotor_figure

    grid = quadrotor.DEFAULT_GRID if args.grid is None else load_grid(args.grid)
    out = quadrotor.run_case(args.case, grid, n=args.samples, eps=args.eps, beta=args.beta, seed=args.seed,
                             feedback=not args.open_loop, progress=not args.quiet)
    r = out["results"]
    trajectory = None
    if r["witnesses"]:
        w = r["witnesses"][0]
        y_model, y_system, _ = replay(out["problem"], out["system"], out["estimates"]["d_b"], w["index"])
        trajectory = (y_model, y_system, w)
    _write(args.out or Path("results") / f"quadrotor-{args.case}", r, quadrotor_figure(out, trajectory))
    if not args.quiet:
        print(f"quadrotor {r['case']} (k_M = {r['k_model']:.1f}, k_S = {r['k_system']:.1f}, N = {r['n_samples']}): "
              f"d_a = {r['d_a']:.3f}, d_a2 = {r['d_a2']:.3f}, d_b = {r['d_b']:.3f} "
              f"(running max {r['d_b_informative']:.3f})")
        a = r["area"]
        print(f"  area of X0: E_S {a['E_S']:.3f}, E_spec(0) {a['E_spec_0']:.3f}, E_spec(d_a2) {a['E_spec_d_a2']:.3f}, "
              f"E_spec(d_b) {a['E_spec_d_b']:.3f}; leak of E_spec(d_b) outside E_S {r['leak']['E_spec_d_b']:.4f}")
        print(f"  fresh samples above d_b: {r['guarantee']['exceed_fraction']:.4f} (eps = {r['eps']:.4f}); "
              f"total {sum(r['timings'].values()):.1f} s")


def _running_example(args) -> None:
    from reachsafe.cases import running_example
    from reachsafe.plotting import running_example_figure

    out = running_example.run(n=args.samples, eps=args.eps, beta=args.beta, seed=args.seed)
    r = out["results"]
    _write(args.out or Path("results") / "running-example", r, running_example_figure(r, out["curve"]))
    if not args.quiet:
        f = r["E_spec_fraction"]
        print(f"running example (N = {r['n_samples']}): d_a = {r['d_a']:.3f}, d_b = {r['d_b']:.3f}, "
              f"max tries {r['max_rejections'] + 1}; targets safe: E_spec(d_a) {f['d_a']:.3f}, "
              f"E_spec(d_b) {f['d_b']:.3f}, system {f['system']:.3f}")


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
    log = read_log(args.data, column_map=mapping or None)
    report, details = identify_log(log, k=args.k, n_boot=args.boot, seed=args.seed,
                                   safe_sets=not args.no_safe_sets, grid_points=args.grid_points)
    out = args.out or Path("results") / "identify"
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "report.json").write_text(json.dumps(_jsonable(report), indent=2, allow_nan=False) + "\n")
        identification_figure(report, details).savefig(out / "figure.png", dpi=120)
    except OSError as err:
        raise ReachsafeError(f"cannot write results to {str(out)!r}: {err.strerror}") from None
    if not args.quiet:
        print(summary_line(report))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="reachsafe", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    q = sub.add_parser("quadrotor", help="reproduce the quadrotor Figures 2-3 (paper, Section 7.1)")
    q.add_argument("--case", required=True, choices=["conservative", "optimistic"])
    q.add_argument("--grid", type=Path, help="grid definition file (default: grids/quadrotor_vertical.toml)")
    q.add_argument("--open-loop", action="store_true",
                   help="replay the model's control sequence on the system instead of running the filter on it")
    _add_sampling(q, seed=2020)
    q.set_defaults(run=_quadrotor)
    r = sub.add_parser("running-example", help="the paper's LQR running example (Sections 4 and 6)")
    _add_sampling(r, seed=0)
    r.set_defaults(run=_running_example)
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
