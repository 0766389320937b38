"""SPEC in three dimensions: RotorPy's full multirotor in a box room against the near-hover model, whose 6-D
safe sets come from three 2-D solves, and the whole loop: identify each axis, extend, SPEC again
(``reachsafe quadrotor-3d``)."""

from reachsafe.cases.rotorpy_loop.vehicle import PARAMETER_SETS, quad_params
from reachsafe.errors import ReachsafeError, check_positive_int
from reachsafe.levelset import SolverSettings
from reachsafe.plugins import CaseEntry

from .loop import FLIGHT_SECONDS, FLIGHTS, identify_axes
from .study import (AXIS_POINTS, DEFAULT_SEED, EMPIRICAL_STATES, MIN_AXIS_POINTS, X0_HI, X0_LO, axis_grids,
                    quadrotor_3d_study)
from .vehicle import RotorPyRoom, attitude_command, record_room_flights

__all__ = ["RotorPyRoom", "X0_HI", "X0_LO", "attitude_command", "axis_grids", "identify_axes", "quadrotor_3d_study",
           "record_room_flights"]


def _arguments(parser):
    parser.add_argument("--params", default="crazyflie", choices=PARAMETER_SETS,
                        help="RotorPy parameter set (default crazyflie)")
    parser.add_argument("--empirical", type=int, default=EMPIRICAL_STATES,
                        help=f"RotorPy runs of each empirical check (default {EMPIRICAL_STATES})")
    parser.add_argument("--axis-points", type=int, default=AXIS_POINTS,
                        help=f"grid nodes a side of each axis' (p, v) grid (default {AXIS_POINTS})")
    parser.add_argument("--flights", type=int, default=FLIGHTS, help=f"flight logs recorded (default {FLIGHTS})")
    parser.add_argument("--flight-seconds", type=float, default=FLIGHT_SECONDS,
                        help=f"length of each flight log (default {FLIGHT_SECONDS:g} s)")


def _build(args):
    quad_params(args.params)  # a clear error without RotorPy
    check_positive_int("--empirical", args.empirical)
    check_positive_int("--axis-points", args.axis_points)
    check_positive_int("--flights", args.flights)
    if args.axis_points < MIN_AXIS_POINTS:
        raise ReachsafeError(f"--axis-points must be at least {MIN_AXIS_POINTS} (three cells between X0 and the "
                             f"grid's edge), got {args.axis_points}")
    if not args.flight_seconds >= 1.0:
        raise ReachsafeError(f"--flight-seconds must be at least 1 (the prediction window), got {args.flight_seconds}")
    return quadrotor_3d_study(args.params, empirical=args.empirical, axis_points=args.axis_points,
                              flights=args.flights, flight_seconds=args.flight_seconds,
                              solver=SolverSettings(args.accuracy))


def _summary(result) -> str:
    identified = result.stages["identification"].json
    named = "; ".join(f"{axis}: " + (", ".join(f"{e['name']}" + (f" [{e['form']}]" if "form" in e else "") + " (" +
                                               ", ".join(f"{k} = {v:.4g}" for k, v in e["coefficients"].items())
                                               + ")" for e in identified[axis]["effects"]) or "nothing")
                      for axis in "xyz")

    def row(name, side):
        c, c0 = side.stages["empirical_check"]["E_spec_d_b"], side.stages["empirical_check"]["E_spec_0"]
        falsified = "" if side.falsification is None else f", d_f {side['d_f']:.3f}"
        return (f"  {name}: d_a {side['d_a']:.3f} m, d_b {side['d_b']:.3f} m{falsified}; area of X0 in E_spec(0) "
                f"{side.areas['E_spec_0']:.3f}, in E_spec(d_b) {side.areas['E_spec_d_b']:.3f}; RotorPy runs from "
                f"E_spec(0): {c0['violations']} violations of {c0['executed']}, from E_spec(d_b): {c['violations']} of "
                f"{c['executed']}")
    g = result.stages["gain"]
    return (f"RotorPy {result.settings['params']} in a room (N = {result.n_samples}; each model's 6-D sets from "
            f"three solves, exact for the room): identified {named}\n"
            f"{row('base    ', result)}\n{row('extended', result.stages['extended'])}\n"
            f"  gain: d_b {100 * g['d_b']:+.0f} %, area of E_spec(d_b) {100 * g['area_E_spec_d_b']:+.0f} %; "
            f"total {sum(result.timings.values()):.0f} s")


CASE = CaseEntry(name="quadrotor-3d", help="SPEC in 3-D: RotorPy's full multirotor in a room, 6-D safe sets "
                 "by decomposition", build=_build, add_arguments=_arguments, default_seed=DEFAULT_SEED,
                 out_name=lambda args: f"quadrotor-3d-{args.params}", summary=_summary)
"""The case study, offered to the command line through the ``reachsafe.cases`` entry point."""
