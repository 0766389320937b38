"""Everything a run sends to worker processes pickles: every case's system and controllers, the RotorPy loop's
extended model, and a user's grey-box model built from catalog effects, by cloudpickle (as Dask sends them) and
by pickle (as a process pool reads its shared objects), and what comes back computes what was sent."""

import dataclasses
import pickle

import cloudpickle
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import COARSE_GRID, ROOT

from reachsafe import cli, plugins
from reachsafe.cases.quadrotor import VerticalFlight
from reachsafe.cases.quadrotor.greybox import CATALOG
from reachsafe.errors import brief
from reachsafe.identification import Fit, Identifier
from reachsafe.identification.greybox import Effect, GreyBoxModel
from reachsafe.safe_sets import solve_concurrently

CASE_ARGUMENTS = {
    "quadrotor": ["--case", "optimistic", "--grid", str(COARSE_GRID), "--black-box"],
    "running-example": [],
    "lane-keeping": ["--grid", str(ROOT / "grids" / "lane_keeping_viability_coarse.toml")],
    "rotorpy-loop": ["--grid", str(COARSE_GRID)],
    "quadrotor-3d": ["--axis-points", "25"],
}


def round_trips(obj):
    """``obj`` through cloudpickle and through pickle; returns the cloudpickled copy."""
    copy = cloudpickle.loads(cloudpickle.dumps(obj))
    pickle.loads(pickle.dumps(obj))
    return copy


def same_controls(scheme, copy, problem):
    """The copy draws the same parameters and gives the same control as the original at a drawn state."""
    env = problem.environments.sample(jax.random.PRNGKey(3))
    params = scheme.draw(jax.random.PRNGKey(4), env, 0.0)
    copied = copy.draw(jax.random.PRNGKey(4), env, 0.0)
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(copied)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    x = jnp.asarray(env.x0)
    np.testing.assert_array_equal(np.asarray(scheme.control(params, x, 0, 0.0)),
                                  np.asarray(copy.control(copied, x, 0, 0.0)))


def test_every_case_is_covered():
    assert set(plugins.cases()) == set(CASE_ARGUMENTS)


@pytest.mark.parametrize("case", sorted(CASE_ARGUMENTS))
def test_a_case_s_system_and_controllers_pickle(case):
    args = cli.build_parser().parse_args([case, *CASE_ARGUMENTS[case]])
    study = plugins.cases()[case].build(args)
    solve_concurrently([(s, 0.0) for s in (study.model_sets, study.system_sets) if s is not None])
    problem = study.get_problem()
    round_trips(study.system)
    for scheme in (problem.scheme, problem.feasible_scheme):
        if scheme is not None:
            same_controls(scheme, round_trips(scheme), problem)


def test_the_rotorpy_loop_s_extended_model_pickles():
    """The extended model's controller holds the grey-box dynamics of the fit (with its identifier): it goes to
    the workers of the loop's second study (``reachsafe rotorpy-loop --workers 2``)."""
    from reachsafe.cases.rotorpy_loop import RotorPyVertical
    from reachsafe.cases.rotorpy_loop.loop import extended_study
    from reachsafe.grids import GridSpec
    from reachsafe.levelset import SolverSettings
    system = RotorPyVertical("crazyflie")
    c = system.constants
    identifier = Identifier(VerticalFlight(k=c.k, g=-9.81))
    theta = identifier._initial_theta()
    theta[identifier.slices[identifier.index("actuator_lag")]] = (c.tau, c.tau)
    theta[identifier.slices[identifier.index("linear_drag")]] = (c.rotor_drag,)
    forms = {"actuator_lag": 1, "linear_drag": 1}
    fit = Fit(("actuator_lag", "linear_drag"), theta, np.array([[1.0, 0.5, c.hover]]), 1.0, 1, 2, forms=forms)
    grid = GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(21, 21), names=("z", "v_z"))
    study = extended_study({"identifier": identifier, "fit": fit}, {}, system, c, grid, SolverSettings(), 4)
    study.model_sets.tube(0.0)
    problem = study.get_problem()
    copy = round_trips(problem.feasible_scheme)
    same_controls(problem.feasible_scheme, copy, problem)
    dynamics = problem.feasible_scheme.safety_filter.model.dynamics
    state, u = jnp.array([1.0, 0.5, c.hover]), jnp.array([0.7])
    np.testing.assert_array_equal(np.asarray(dynamics.field(state, u, 0.0)),
                                  np.asarray(copy.safety_filter.model.dynamics.field(state, u, 0.0)))


def user_term(p, z, vz, thrust, t, k):
    return -p[0] * jnp.sin(z)


@dataclasses.dataclass(frozen=True)
class UsersModel(GreyBoxModel):
    """A user's model: the quadrotor's base dynamics with two catalog effects and one of the user's own."""

    k: float = 12.0
    name = "users-vertical"
    states = ("z", "vz")
    controls = ("u",)
    control_bounds = ((0.0, 1.0),)

    @property
    def catalog(self) -> dict:
        own = Effect("wobble", ("a",), ((0.0,),), ((-1.0, 1.0),), ("m/s^2",), user_term, "a user's term")
        return {"thrust_gain": CATALOG["thrust_gain"], "quadratic_drag": CATALOG["quadratic_drag"], "wobble": own}

    def derivative(self, s, u, t, effects):
        z, v = s
        return jnp.stack([v, effects.add_terms(self.k * u[0] - 9.81, z, v, u[0], t, self.k)])


def test_a_user_s_grey_box_model_and_its_extended_dynamics_pickle():
    from reachsafe.identification.dynamics import to_dynamics
    identifier = Identifier(UsersModel())
    theta = identifier._initial_theta()
    theta[identifier.slices[identifier.index("wobble")]] = (0.3,)
    theta[identifier.slices[identifier.index("quadratic_drag")]] = (0.1,)
    fit = Fit(("wobble", "quadratic_drag"), theta, np.array([[1.0, 0.5]]), 1.0, 1, 2)
    dynamics = to_dynamics(identifier, fit)
    copy = round_trips(dynamics)
    state, u = jnp.array([1.0, 0.5]), jnp.array([0.6])
    np.testing.assert_array_equal(np.asarray(dynamics.field(state, u, 0.0)), np.asarray(copy.field(state, u, 0.0)))
    assert round_trips(identifier).candidates == identifier.candidates


def test_an_error_that_wraps_a_pickling_error_is_one_short_sentence():
    """Dask wraps pickle's error in one whose message holds the repr of the whole object (20 KB of arrays for a
    safety filter); the message says what failed underneath, in a line."""
    try:
        try:
            pickle.dumps(lambda: None)
        except Exception as inner:
            raise TypeError(("Could not serialize object of type FilteredNominal", repr(np.zeros((200, 200))))) \
                from inner
    except TypeError as err:
        text = brief(err)
    assert len(text) <= 200 and "array" not in text and text.startswith(("PicklingError", "AttributeError"))
