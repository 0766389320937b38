"""reachsafe: safe environments and controllers for systems with unknown dynamics, by the
specification-centric simulation metric SPEC (Ghosh, Bansal et al.) on Hamilton-Jacobi reachability.

The top level holds what a study needs: the model and its grid, the specification, the model's safe sets,
the controllers, the sampling problem, the estimate, falsification, workers and studies. The rest is in
namespaces: ``reachsafe.sets`` (the regions of a specification), ``reachsafe.metrics`` (the estimate's
distances, samplers and sizes), ``reachsafe.plot`` (figures), ``reachsafe.levelset`` (value
tubes), ``reachsafe.oracles`` (black boxes, policies), ``reachsafe.sampling`` (environments, draws),
``reachsafe.study`` (stages, contexts, results), ``reachsafe.plugins`` (case and model entries) and
``reachsafe.identification``.

Importing reachsafe changes nothing in the process: call ``reachsafe.configure()`` once, before creating JAX
arrays, for JAX's 64-bit mode (required) and the persistent compilation cache (``reachsafe.runtime``).
"""

from reachsafe import metrics, plot, sets
from reachsafe.controllers import ControlScheme, FilteredNominal, OpenLoopUniform
from reachsafe.errors import ReachsafeError, SystemFailure
from reachsafe.executors import Workers
from reachsafe.falsification import falsify
from reachsafe.grids import GridSpec, load_grid
from reachsafe.levelset import SolverSettings
from reachsafe.metrics import Estimate, estimate
from reachsafe.oracles import Simulator
from reachsafe.safe_sets import ModelSafeSets
from reachsafe.runtime import configure
from reachsafe.safety_filter import SafetyFilter
from reachsafe.sampling import Problem, UniformInitialStates
from reachsafe.scenario import Scenario
from reachsafe.spec import Spec
from reachsafe.study import RunSettings, Stage, Study, run_study
from reachsafe.systems import DiscretizedSystem, LinearSystem, System

__all__ = [
    "ControlScheme", "DiscretizedSystem", "Estimate", "FilteredNominal", "GridSpec", "LinearSystem", "ModelSafeSets",
    "OpenLoopUniform", "Problem", "ReachsafeError", "RunSettings", "SafetyFilter", "Scenario", "Simulator",
    "SolverSettings", "Spec", "Stage", "Study", "System", "SystemFailure", "UniformInitialStates", "Workers",
    "configure", "estimate", "falsify", "load_grid", "metrics", "plot", "run_study", "sets",
]
