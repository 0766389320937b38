"""reachsafe: safe environments and controllers for systems with unknown dynamics, by the
specification-centric simulation metric SPEC (Ghosh, Bansal et al.) on Hamilton-Jacobi reachability.

The top level holds what a study needs: the model and its grid, the specification, the model's safe sets,
the controllers, the sampling problem, the estimate, falsification, workers and studies. The rest is in
namespaces: ``reachsafe.sets`` (the regions of a specification), ``reachsafe.metrics`` (distances, samplers,
sizes and the usual settings of ``estimate``), ``reachsafe.plot`` (figures), ``reachsafe.levelset`` (value
tubes), ``reachsafe.oracles`` (black boxes, policies), ``reachsafe.sampling`` (environments, draws),
``reachsafe.study`` (stages, contexts, results, case entries) and ``reachsafe.identification``.

Importing reachsafe changes nothing in the process: call ``reachsafe.configure()`` once, before creating JAX
arrays, for JAX's 64-bit mode (required) and the persistent compilation cache (``reachsafe.runtime``).
"""

import importlib
import warnings

from reachsafe import metrics, plot, sets
from reachsafe.controllers import ControlScheme, FilteredNominal, OpenLoopUniform
from reachsafe.errors import ReachsafeError, SystemFailure
from reachsafe.executors import Workers
from reachsafe.falsify import Falsification, falsify
from reachsafe.grids import GridSpec, load_grid
from reachsafe.levelset import SolverSettings
from reachsafe.metric import Estimate, estimate
from reachsafe.oracles import Simulator
from reachsafe.resolve import ModelSafeSets
from reachsafe.runtime import configure
from reachsafe.safety_filter import SafetyFilter
from reachsafe.sampling import Problem, UniformInitialStates
from reachsafe.scenario import Scenario
from reachsafe.spec import Spec
from reachsafe.study import Stage, Study, run_study
from reachsafe.systems import DiscretizedSystem, LinearSystem, System

__all__ = [
    "ControlScheme", "DiscretizedSystem", "Estimate", "Falsification", "FilteredNominal", "GridSpec", "LinearSystem",
    "ModelSafeSets", "OpenLoopUniform", "Problem", "ReachsafeError", "SafetyFilter", "Scenario", "Simulator",
    "SolverSettings", "Spec", "Stage", "Study", "System", "SystemFailure", "UniformInitialStates", "Workers",
    "configure", "estimate", "falsify", "load_grid", "metrics", "plot", "run_study", "sets",
]

_MOVED = {
    "Ball": "reachsafe.sets", "Box": "reachsafe.sets", "Complement": "reachsafe.sets", "Empty": "reachsafe.sets",
    "Moving": "reachsafe.sets", "Whole": "reachsafe.sets", "contract": "reachsafe.sets", "inflate": "reachsafe.sets",
    "Set": ("reachsafe.sets", "Region"), "Union": ("reachsafe.sets", "UnionOf"),
    "Distance": "reachsafe.metrics", "SpecDistance": "reachsafe.metrics", "SsmDistance": "reachsafe.metrics",
    "Iid": ("reachsafe.metrics", "IidSampler"), "RunningMax": ("reachsafe.metrics", "RunningMaxSampler"),
    "Witness": "reachsafe.metrics", "estimate_spec": "reachsafe.metrics", "estimate_ssm": "reachsafe.metrics",
    "estimate_spec_informative": "reachsafe.metrics", "exceedance": "reachsafe.metrics",
    "sample_count": "reachsafe.metrics", "eps_for": "reachsafe.metrics",
    "spec_distance": ("reachsafe.spec", "spec_distance"), "output_distance": "reachsafe.spec",
    "Resolver": ("reachsafe.resolve", "ModelSafeSets"), "SafeSets": "reachsafe.safe_sets",
    "ValueTube": "reachsafe.levelset", "solve_tube": "reachsafe.levelset", "safe_mask": "reachsafe.levelset",
    "box_mask": "reachsafe.levelset", "area_fraction": "reachsafe.levelset", "contained": "reachsafe.levelset",
    "solver_compilations": "reachsafe.levelset", "Replay": "reachsafe.controllers",
    "Environment": "reachsafe.sampling", "EnvironmentDistribution": "reachsafe.sampling", "draw": "reachsafe.sampling",
    "Oracle": "reachsafe.oracles", "JaxOracle": "reachsafe.oracles", "CallableOracle": "reachsafe.oracles",
    "Policy": "reachsafe.oracles", "Batch": "reachsafe.oracles", "as_oracle": "reachsafe.oracles",
    "Checkpoint": "reachsafe.checkpoint", "HarnessError": "reachsafe.errors", "rk4": "reachsafe.systems",
    "rollout": "reachsafe.systems", "slice_figure": "reachsafe.plot", "area_curve_figure": "reachsafe.plot",
    "CaseEntry": "reachsafe.study", "StageOutput": "reachsafe.study", "StudyContext": "reachsafe.study",
    "StudyResult": "reachsafe.study", "register_case": ("reachsafe.plugins", "register_case"),
}
"""Names the top level had before the namespaces: each still works, with a ``DeprecationWarning`` naming
where it lives now."""


def __getattr__(name):
    if name not in _MOVED:
        raise AttributeError(f"module 'reachsafe' has no attribute {name!r}")
    module, new = _MOVED[name] if isinstance(_MOVED[name], tuple) else (_MOVED[name], name)
    warnings.warn(f"reachsafe.{name} is deprecated: use {module}.{new}", DeprecationWarning, stacklevel=2)
    return getattr(importlib.import_module(module), new)
