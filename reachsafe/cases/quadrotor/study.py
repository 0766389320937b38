"""The quadrotor case study (paper, Section 7.1; Figures 2 and 3) as a ``Study``.

Vertical flight z' = v_z, v_z' = k u + g, u in [0, 1], T = 0.01 s, H = 100 steps. Environments are initial
states x0 ~ Uniform(X0), X0 = [0.5, 2.5] x [-3, 4]; the failure set is z < 0.5 or z > 2.5. The system has
k_S = 12; the abstraction k_M = 0.9 k_S (conservative) or 1.1 k_S (optimistic). Pi is the whole control
space (SSM samples i.i.d. uniform sequences); U_phi(e) is sampled by filtering an i.i.d. uniform nominal
signal through the model's least-restrictive safety filter, run in feedback on each system's own state.
"""

import dataclasses

import jax.numpy as jnp

from reachsafe.controllers import FilteredNominal, OpenLoopUniform
from reachsafe.errors import ReachsafeError
from reachsafe.grids import GridSpec
from reachsafe.levelset import SolverSettings, area_fraction
from reachsafe.safe_sets import ModelSafeSets
from reachsafe.safety_filter import SafetyFilter
from reachsafe.sampling import Problem, UniformInitialStates
from reachsafe.sets import Box, Complement
from reachsafe.spec import Spec
from reachsafe.study import Stage, Study

from .dynamics import SAFE_Z, VerticalQuadrotor, closed_form_safe_mask
from .figures import quadrotor_figure

X0_LO, X0_HI = (0.5, -3.0), (2.5, 4.0)
HORIZON = 100
K_SYSTEM = 12.0
MODEL_GAIN = {"conservative": 0.9, "optimistic": 1.1}
"""The model's thrust gain relative to the system's, per case."""
FILTER_MARGIN = 0.01
DEFAULT_GRID = GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(201, 201), names=("z", "v_z"))
DEFAULT_GRID_FILE = "grids/quadrotor_vertical.toml"
DEFAULT_SEED = 2020


def quadrotor_spec(horizon: int = HORIZON) -> Spec:
    """Avoid z < 0.5 or z > 2.5 at every step: A = complement of the box [0.5, 2.5] in the output z."""
    return Spec.make(horizon, avoid=Complement(Box(jnp.array([SAFE_Z[0]]), jnp.array([SAFE_Z[1]]))))


def quadrotor_problem(model, resolver: ModelSafeSets, feedback: bool = True, margin: float = FILTER_MARGIN,
                      environments=None) -> Problem:
    """The sampling problem: x0 ~ U(X0) (or ``environments``), Pi = i.i.d. uniform u in [0, 1], U_phi(e) by
    the safety filter on the model's tube ``resolver.tube(0)``."""
    nominal = OpenLoopUniform(lo=jnp.zeros(1), hi=jnp.ones(1), horizon=resolver.horizon)
    safety_filter = SafetyFilter(tube=resolver.tube(0.0), model=model, margin=margin)
    if environments is None:
        environments = UniformInitialStates(jnp.array(X0_LO), jnp.array(X0_HI), resolver.spec)
    return Problem(model=model, environments=environments, scheme=nominal,
                   feasible_scheme=FilteredNominal(safety_filter, nominal), horizon=resolver.horizon,
                   feedback=feedback)


def quadrotor_study(case: str, grid_spec: GridSpec = DEFAULT_GRID, *, system=None, feedback: bool = True,
                    solver: SolverSettings = SolverSettings()) -> Study:
    """Figure 2 (``conservative``) or 3 (``optimistic``): d^a, d^a2, d^b and its running max, E_spec(d) at each,
    the ground truth E_S of the system (its dynamics are known here), the leaks and the guarantee check.

    ``system`` replaces the JAX system k_S = 12 (e.g. by a black-box ``PythonQuadrotor`` on workers); the
    ground truth stays that of k_S = 12."""
    if case not in MODEL_GAIN:
        raise ReachsafeError(f"unknown case {case!r}; choose one of {sorted(MODEL_GAIN)}")
    true_system = VerticalQuadrotor(k=K_SYSTEM)
    model = VerticalQuadrotor(k=MODEL_GAIN[case] * K_SYSTEM)
    spec = quadrotor_spec(HORIZON)
    model_sets = ModelSafeSets(model, grid_spec, spec, HORIZON, (X0_LO, X0_HI), solver=solver)
    system_sets = ModelSafeSets(true_system, grid_spec, spec, HORIZON, (X0_LO, X0_HI), solver=solver)

    def references(context):
        closed_form = closed_form_safe_mask(grid_spec, K_SYSTEM) & model_sets.region
        return {"area_E_S_closed_form": area_fraction(closed_form, model_sets.region)}

    return Study(
        name=f"quadrotor-{case}", problem=lambda: quadrotor_problem(model, model_sets, feedback),
        system=true_system if system is None else system, model_sets=model_sets, system_sets=system_sets,
        settings={"case": case, "k_system": K_SYSTEM, "k_model": model.k, "feedback": feedback,
                  "filter_margin": FILTER_MARGIN, **dataclasses.asdict(solver), "grid": dataclasses.asdict(grid_spec)},
        stages=(Stage("references", references),), figure=quadrotor_figure)
