"""SPEC in three dimensions: RotorPy's full multirotor in a box room against the near-hover model, whose 6-D
safe sets come from three 2-D solves (``reachsafe quadrotor-3d``)."""

from reachsafe.cases.rotorpy_loop.vehicle import PARAMETER_SETS, quad_params
from reachsafe.errors import ReachsafeError, check_positive_int
from reachsafe.levelset import SolverSettings
from reachsafe.plugins import CaseEntry

from .study import AXIS_POINTS, DEFAULT_SEED, EMPIRICAL_STATES, X0_HI, X0_LO, axis_grids, quadrotor_3d_study
from .vehicle import RotorPyRoom, attitude_command

__all__ = ["RotorPyRoom", "X0_HI", "X0_LO", "attitude_command", "axis_grids", "quadrotor_3d_study"]


def _arguments(parser):
    parser.add_argument("--params", default="crazyflie", choices=PARAMETER_SETS,
                        help="RotorPy parameter set (default crazyflie)")
    parser.add_argument("--empirical", type=int, default=EMPIRICAL_STATES,
                        help=f"RotorPy runs of each empirical check (default {EMPIRICAL_STATES})")
    parser.add_argument("--axis-points", type=int, default=AXIS_POINTS,
                        help=f"grid nodes a side of each axis' (p, v) grid (default {AXIS_POINTS})")


def _build(args):
    quad_params(args.params)  # a clear error without RotorPy
    check_positive_int("--empirical", args.empirical)
    check_positive_int("--axis-points", args.axis_points)
    if args.axis_points < 11:
        raise ReachsafeError(f"--axis-points must be at least 11 (a cell under 0.4 m), got {args.axis_points}")
    return quadrotor_3d_study(args.params, empirical=args.empirical, axis_points=args.axis_points,
                              solver=SolverSettings(args.accuracy))


def _summary(result) -> str:
    checks = result.stages["empirical_check"]
    lines = [f"RotorPy {result.settings['params']} in a room (N = {result.n_samples}): d_a {result['d_a']:.3f} m, "
             f"d_b {result['d_b']:.3f} m on the 3-D position; area of X0 in E_spec(0) {result.areas['E_spec_0']:.3f}"
             f", in E_spec(d_b) {result.areas['E_spec_d_b']:.3f} (three 2-D solves, exact for the room)"]
    for key, label in (("E_spec_0", "E_spec(0) under U_phi(e)"), ("E_spec_d_b", "E_spec(d_b) under U_phi(e; d_b)")):
        c = checks[key]
        lines.append(f"  RotorPy runs from {label}: {c['violations']} violations of {c['executed']}")
    return "\n".join(lines)


CASE = CaseEntry(name="quadrotor-3d", help="SPEC in 3-D: RotorPy's full multirotor in a room, 6-D safe sets "
                 "by decomposition", build=_build, add_arguments=_arguments, default_seed=DEFAULT_SEED,
                 out_name=lambda args: f"quadrotor-3d-{args.params}", summary=_summary)
"""The case study, offered to the command line through the ``reachsafe.cases`` entry point."""
