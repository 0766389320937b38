"""reachsafe: safe environments and controllers for systems with unknown dynamics, by the
specification-centric simulation metric SPEC (Ghosh, Bansal et al.) on Hamilton-Jacobi reachability.

Importing reachsafe changes nothing in the process: call ``reachsafe.configure()`` once, before creating JAX
arrays, for JAX's 64-bit mode (required) and the persistent compilation cache (``reachsafe.runtime``).
"""

from reachsafe.controllers import ControlScheme, FilteredNominal, OpenLoopUniform, Replay
from reachsafe.errors import HarnessError, ReachsafeError, SystemFailure
from reachsafe.grids import GridSpec, load_grid
from reachsafe.levelset import (SolverSettings, ValueTube, area_fraction, box_mask, contained, safe_mask,
                                solve_tube, solver_compilations)
from reachsafe.distances import Distance, SpecDistance, SsmDistance
from reachsafe.metric import (Estimate, Iid, RunningMax, Witness, estimate, estimate_spec, estimate_spec_informative,
                              estimate_ssm, exceedance)
from reachsafe.scenario import Scenario, eps_for, sample_count
from reachsafe.checkpoint import Checkpoint
from reachsafe.executors import Workers
from reachsafe.falsify import Falsification, falsify
from reachsafe.plotting import area_curve_figure, slice_figure
from reachsafe.oracles import Batch, CallableOracle, JaxOracle, Oracle, Policy, Simulator, as_oracle
from reachsafe.resolve import Resolver
from reachsafe.safe_sets import SafeSets
from reachsafe.runtime import configure
from reachsafe.safety_filter import SafetyFilter
from reachsafe.sampling import Environment, EnvironmentDistribution, Problem, UniformInitialStates, draw
from reachsafe.spec import (Ball, Box, Complement, Empty, Moving, Set, Spec, Union, Whole, contract, inflate,
                            output_distance, spec_distance)
from reachsafe.study import CaseEntry, Stage, StageOutput, Study, StudyContext, StudyResult, register_case, run_study
from reachsafe.systems import DiscretizedSystem, LinearSystem, System, rk4, rollout

__all__ = [
    "Ball", "Batch", "Box", "CallableOracle", "CaseEntry", "Checkpoint", "Complement", "ControlScheme",
    "DiscretizedSystem", "Distance", "Empty", "Environment", "EnvironmentDistribution", "Estimate", "Falsification",
    "FilteredNominal", "GridSpec", "HarnessError", "Iid", "JaxOracle", "LinearSystem", "Moving", "OpenLoopUniform",
    "Oracle", "Policy", "Problem", "ReachsafeError", "Replay", "Resolver", "RunningMax", "SafeSets", "SafetyFilter",
    "Scenario", "Set", "Simulator", "SolverSettings", "Spec", "SpecDistance", "SsmDistance", "Stage", "StageOutput",
    "Study", "StudyContext", "StudyResult",
    "System", "SystemFailure", "UniformInitialStates", "Union", "ValueTube", "Whole", "Witness", "Workers",
    "area_curve_figure", "area_fraction", "as_oracle", "box_mask", "configure", "contained", "contract", "draw",
    "eps_for", "estimate", "estimate_spec", "estimate_spec_informative", "estimate_ssm", "exceedance", "falsify",
    "inflate", "load_grid", "output_distance", "register_case", "rk4", "rollout", "run_study", "safe_mask",
    "sample_count", "slice_figure", "solve_tube", "solver_compilations", "spec_distance",
]
