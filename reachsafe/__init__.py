"""reachsafe: safe environments and controllers for systems with unknown dynamics, by the
specification-centric simulation metric SPEC (Ghosh, Bansal et al.) on Hamilton-Jacobi reachability.

reachsafe enables JAX's 64-bit mode on import: threshold decisions (safe or not) must not depend on float32
rounding, and a float64 Python simulator must see the same numbers as the vectorised path.
"""

import jax

jax.config.update("jax_enable_x64", True)

from reachsafe.controllers import ControlScheme, FilteredNominal, OpenLoopUniform, Replay  # noqa: E402
from reachsafe.errors import ReachsafeError  # noqa: E402
from reachsafe.grids import GridSpec, load_grid  # noqa: E402
from reachsafe.levelset import ValueTube, area_fraction, box_mask, contained, safe_mask, solve_tube  # noqa: E402
from reachsafe.metric import (Estimate, Witness, eps_for, estimate_spec, estimate_spec_informative,  # noqa: E402
                              estimate_ssm, exceedance, sample_count)
from reachsafe.oracles import CallableOracle, JaxOracle, Oracle, as_oracle  # noqa: E402
from reachsafe.resolve import Resolver, solver_compilations  # noqa: E402
from reachsafe.safety_filter import SafetyFilter  # noqa: E402
from reachsafe.sampling import Environment, EnvironmentDistribution, Problem, UniformInitialStates, draw  # noqa: E402
from reachsafe.spec import (Ball, Box, Complement, Empty, Set, Spec, Union, Whole, contract, inflate,  # noqa: E402
                            output_distance, spec_distance)
from reachsafe.systems import DiscretizedSystem, LinearSystem, System, VerticalQuadrotor, rollout  # noqa: E402

__all__ = [
    "Ball", "Box", "CallableOracle", "Complement", "ControlScheme", "DiscretizedSystem", "Empty", "Environment",
    "EnvironmentDistribution", "Estimate", "FilteredNominal", "GridSpec", "JaxOracle", "LinearSystem",
    "OpenLoopUniform", "Oracle", "Problem", "ReachsafeError", "Replay", "Resolver", "SafetyFilter", "Set",
    "Spec", "System", "UniformInitialStates", "Union", "ValueTube", "VerticalQuadrotor", "Whole", "Witness",
    "area_fraction", "as_oracle", "box_mask", "contained", "contract", "draw", "eps_for", "estimate_spec",
    "estimate_spec_informative", "estimate_ssm", "exceedance", "inflate", "load_grid", "output_distance",
    "rollout", "safe_mask", "sample_count", "solve_tube", "solver_compilations", "spec_distance",
]
