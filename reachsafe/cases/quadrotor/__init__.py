"""The quadrotor case study (paper, Section 7.1): vertical flight, Figures 2 and 3, and learning from flight
logs what the model of it gets wrong."""

from pathlib import Path

from reachsafe.grids import load_grid
from reachsafe.levelset import SolverSettings
from reachsafe.plugins import CaseEntry, ModelEntry

from .dynamics import SAFE_Z, PythonQuadrotor, VerticalQuadrotor, closed_form_safe_mask
from .extended_model import safe_set_gain
from .flightlogs import synthesize_flights, synthesize_horizontal_flights
from .greybox import CATALOG, VerticalFlight, register_effect, unregister_effect
from . import horizontal
from .horizontal import HorizontalFlight
from .study import (MODEL_GAIN, DEFAULT_GRID, DEFAULT_GRID_FILE, DEFAULT_SEED, FILTER_MARGIN, HORIZON, K_SYSTEM, X0_HI,
                    X0_LO, quadrotor_problem, quadrotor_spec, quadrotor_study)

__all__ = ["CATALOG", "HorizontalFlight", "VerticalFlight", "register_effect", "safe_set_gain", "synthesize_flights",
           "synthesize_horizontal_flights", "unregister_effect",
           "MODEL_GAIN", "DEFAULT_GRID", "DEFAULT_GRID_FILE", "DEFAULT_SEED", "FILTER_MARGIN", "HORIZON", "K_SYSTEM",
           "PythonQuadrotor", "SAFE_Z", "VerticalQuadrotor", "X0_HI", "X0_LO", "closed_form_safe_mask",
           "quadrotor_problem", "quadrotor_spec", "quadrotor_study"]


def _arguments(parser):
    parser.add_argument("--case", required=True, choices=sorted(MODEL_GAIN))
    parser.add_argument("--grid", type=Path, help=f"grid file (TOML: names, lo, hi, shape, periodic), such as the "
                        f"repository's grids/quadrotor_vertical_coarse.toml (default: the grid of {DEFAULT_GRID_FILE}, "
                        "201 x 201 over [0, 3] x [-5, 6], built in)")
    parser.add_argument("--open-loop", action="store_true",
                        help="replay the model's control sequence on the system instead of running the filter on it")
    parser.add_argument("--black-box", action="store_true",
                        help="run the system as a plain-Python simulator on the workers, as a third-party one runs")


def _build(args):
    grid = DEFAULT_GRID if args.grid is None else load_grid(args.grid)
    return quadrotor_study(args.case, grid, feedback=not args.open_loop, solver=SolverSettings(args.accuracy),
                           system=PythonQuadrotor(K_SYSTEM) if args.black_box else None)


def _summary(result) -> str:
    s, a = result.settings, result.areas
    return (f"quadrotor {s['case']} (k_M = {s['k_model']:.1f}, k_S = {s['k_system']:.1f}, N = {result.n_samples}): "
            f"d_a = {result['d_a']:.3f}, d_a2 = {result['d_a2']:.3f}, d_b = {result['d_b']:.3f} "
            f"(running max {result['d_b_informative']:.3f})\n"
            f"  area of X0: E_S {a['E_S']:.3f}, E_spec(0) {a['E_spec_0']:.3f}, E_spec(d_a2) {a['E_spec_d_a2']:.3f}, "
            f"E_spec(d_b) {a['E_spec_d_b']:.3f}; leak of E_spec(d_b) outside E_S {result.leaks['E_spec_d_b']:.4f}\n"
            f"  fresh samples above d_b: {result.guarantee['exceed_fraction']:.4f} (eps = {result.eps:.4f}); "
            f"{_falsified(result)}total {sum(result.timings.values()):.1f} s")


def _falsified(result) -> str:
    f = result.falsification
    if f is None:
        return ""
    leak = result.leaks.get("E_spec_d_f")
    return (f"falsification ({f.method}, {f.executions} executions): d_f = {f.value:.3f}, E_spec(max(d_b, d_f)) "
            f"{result.areas['E_spec_d_f']:.3f}" + ("" if leak is None else f", leak {leak:.4f}") + "; ")


def _out_name(args) -> str:
    return f"quadrotor-{args.case}"


CASE = CaseEntry(name="quadrotor", help="reproduce the quadrotor Figures 2-3 (paper, Section 7.1)", build=_build,
                 add_arguments=_arguments, default_seed=DEFAULT_SEED, out_name=_out_name, summary=_summary)
"""The case study, offered to the command line through the ``reachsafe.cases`` entry point."""
MODEL = ModelEntry(name=VerticalFlight.name, make=VerticalFlight, safe_sets=safe_set_gain)
"""The grey-box model, offered to ``reachsafe identify`` through the ``reachsafe.models`` entry point."""
HORIZONTAL_MODEL = ModelEntry(name=HorizontalFlight.name, make=HorizontalFlight, safe_sets=horizontal.safe_set_gain)
"""One horizontal axis near hover (``reachsafe identify --model quadrotor-horizontal``)."""
