"""The small problems the docstrings' examples build, each in one call, so that an example pasted into a fresh
session gives the numbers it shows (after ``reachsafe.configure()``).

Examples
--------
>>> import reachsafe as rs
>>> from reachsafe.cases.examples import drifting_integrator
>>> problem, system = drifting_integrator()
>>> round(rs.estimate(problem, system, size=200, seed=0).value, 4)
0.0955
"""

import jax.numpy as jnp

from reachsafe import sets
from reachsafe.cases.quadrotor import VerticalQuadrotor
from reachsafe.controllers import FilteredNominal, OpenLoopUniform
from reachsafe.grids import GridSpec
from reachsafe.safe_sets import ModelSafeSets
from reachsafe.safety_filter import SafetyFilter
from reachsafe.sampling import Problem, UniformInitialStates
from reachsafe.spec import Spec
from reachsafe.study import Study
from reachsafe.systems import LinearSystem


def drifting_integrator() -> tuple[Problem, LinearSystem]:
    """A one-dimensional integrator x+ = x + 0.1 u, u in [-1, 1] open loop over 10 steps from x0 in [0.2, 1],
    that must avoid x < 0, and a system whose input gain is 30 % larger (0.13): ``(problem, system)``."""
    system = LinearSystem(jnp.eye(1), jnp.array([[0.13]]), 0.1)
    problem = Problem(LinearSystem(jnp.eye(1), jnp.array([[0.1]]), 0.1),
                      UniformInitialStates(jnp.array([0.2]), jnp.array([1.0]),
                                           Spec.make(10, avoid=sets.Box(jnp.array([-jnp.inf]), jnp.array([0.0])))),
                      OpenLoopUniform(lo=-jnp.ones(1), hi=jnp.ones(1), horizon=10), horizon=10)
    return problem, system


def quadrotor_level_sets() -> ModelSafeSets:
    """The paper's vertical quadrotor (k = 12) between a floor at 0.5 m and a ceiling at 3.5 m over 10 steps, on
    a 41 x 41 grid of (z, vz), X0 = [0.6, 3.4] x [-5, 5]: its level sets (``model_sets.system`` is the model)."""
    walls = sets.UnionOf((sets.Box(jnp.array([-jnp.inf]), jnp.array([0.5])),
                          sets.Box(jnp.array([3.5]), jnp.array([jnp.inf]))))
    grid = GridSpec(lo=(-0.5, -8.0), hi=(4.5, 8.0), shape=(41, 41), names=("z", "vz"))
    return ModelSafeSets(VerticalQuadrotor(k=12.0), grid, Spec.make(10, avoid=walls), 10,
                         region=((0.6, -5.0), (3.4, 5.0)))


def quadrotor_study() -> Study:
    """``quadrotor_level_sets`` as a study: open-loop thrust in [0, 1] behind the least-restrictive safety filter,
    against a weaker vehicle (k = 10.8), estimating d^a and d^b and E_spec(d^b)."""
    model_sets = quadrotor_level_sets()
    model = model_sets.system
    nominal = OpenLoopUniform(lo=jnp.zeros(1), hi=jnp.ones(1), horizon=10)
    falling = Problem(model, UniformInitialStates(jnp.array([0.6, -5.0]), jnp.array([3.4, 5.0]), model_sets.spec),
                      nominal, 10, feasible_scheme=FilteredNominal(SafetyFilter(model_sets.tube(0.0), model), nominal))
    return Study("weaker", falling, VerticalQuadrotor(k=10.8), metrics=("d_a", "d_b"), model_sets=model_sets,
                 safe_sets_at=("d_b",), guarantee_check=False)
