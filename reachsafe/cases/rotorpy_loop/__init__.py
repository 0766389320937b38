"""The whole loop on RotorPy's multirotor (a simulator nobody here wrote): SPEC of the base model, flight
logs, identification, the extended model, SPEC again (``reachsafe rotorpy-loop``)."""

from pathlib import Path

from reachsafe.errors import ReachsafeError, check_positive_int
from reachsafe.grids import load_grid
from reachsafe.levelset import SolverSettings
from reachsafe.plugins import CaseEntry

from .loop import DEFAULT_SEED, EMPIRICAL_STATES, FLIGHT_SECONDS, FLIGHTS, GRID, rotorpy_loop_study
from .vehicle import PARAMETER_SETS, RotorPyVertical, VehicleConstants, quad_params, record_flights

__all__ = ["PARAMETER_SETS", "RotorPyVertical", "VehicleConstants", "quad_params", "record_flights",
           "rotorpy_loop_study"]


def _arguments(parser):
    parser.add_argument("--params", default="crazyflie", choices=PARAMETER_SETS,
                        help="RotorPy parameter set (default crazyflie)")
    parser.add_argument("--flights", type=int, default=FLIGHTS, help=f"flight logs recorded (default {FLIGHTS})")
    parser.add_argument("--flight-seconds", type=float, default=FLIGHT_SECONDS,
                        help=f"length of each flight log (default {FLIGHT_SECONDS:g} s)")
    parser.add_argument("--empirical", type=int, default=EMPIRICAL_STATES,
                        help=f"RotorPy runs of each empirical check of E_spec(d_b) (default {EMPIRICAL_STATES})")
    parser.add_argument("--grid", type=Path, help="grid file over (z, v_z) for both models' level sets (default "
                        f"{' x '.join(map(str, GRID.shape))} over [0, 3] x [-5, 6]; a lag adds a thrust axis)")


def _build(args):
    quad_params(args.params)  # a clear error without RotorPy
    check_positive_int("--flights", args.flights)
    check_positive_int("--empirical", args.empirical)
    if not args.flight_seconds >= 1.0:
        raise ReachsafeError(f"--flight-seconds must be at least 1 (the prediction window), got {args.flight_seconds}")
    grid = GRID if args.grid is None else load_grid(args.grid)
    if grid.ndim != 2:
        raise ReachsafeError(f"--grid must be a grid over (z, v_z), got {grid.ndim} dimensions")
    return rotorpy_loop_study(args.params, flights=args.flights, flight_seconds=args.flight_seconds,
                              empirical=args.empirical, grid=grid, solver=SolverSettings(args.accuracy))


def _summary(result) -> str:
    extended, g = result.stages["extended"], result.stages["gain"]
    named = ", ".join(f"{f['name']}" + (f" [{f['form']}]" if "form" in f else "") + " (" +
                      ", ".join(f"{k} = {v:.4g}" for k, v in f["coefficients"].items()) + ")"
                      for f in result.stages["identification"].json["effects"])

    def row(name, side):
        c, c0 = side.stages["empirical_check"]["E_spec_d_b"], side.stages["empirical_check"]["E_spec_0"]
        text = (f"  {name}: d_a {side['d_a']:.3f}, d_a2 {side['d_a2']:.3f}, d_b {side['d_b']:.3f}; area E_spec(0) "
                f"{side.areas['E_spec_0']:.3f}, E_spec(d_b) {side.areas['E_spec_d_b']:.3f}; RotorPy failures in "
                f"E_spec(0) {c0['violations']} of {c0['executed']}, in E_spec(d_b) {c['violations']} of "
                f"{c['executed']}")
        found = side.stages["certification"]
        if found is not None:
            f = found["empirical_check"]
            rounds = "; ".join(f"in E_spec({r['d']:.3f}) {r['violations']} violations in {r['executions']} "
                               f"executions (worst {r['d_f']:.3f})" for r in found["rounds"])
            text += (f"\n            d_f {side['d_f']:.3f}; falsifier restarted {rounds}: E_spec({found['d']:.3f}) "
                     f"{'certified' if found['certified'] else 'NOT certified'}, area {found['area']:.3f}, "
                     f"RotorPy failures from random starts in it {f['violations']} of {f['executed']}")
        return text
    return (f"RotorPy {result.settings['params']} (N = {result.n_samples}): identified {named or 'nothing'}\n"
            f"{row('base    ', result)}\n{row('extended', extended)}\n"
            f"  gain: d_b {100 * g['d_b']:+.0f} %, area of E_spec(d_b) {100 * g['area_E_spec_d_b']:+.0f} %; "
            f"total {sum(result.timings.values()):.0f} s")


def _out_name(args) -> str:
    return f"rotorpy-loop-{args.params}"


CASE = CaseEntry(name="rotorpy-loop", help="the whole loop against RotorPy: SPEC, identify, extend, SPEC",
                 build=_build, add_arguments=_arguments, default_seed=DEFAULT_SEED, out_name=_out_name,
                 summary=_summary)
"""The case study, offered to the command line through the ``reachsafe.cases`` entry point."""
