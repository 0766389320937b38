import jax
import numpy as np
from conftest import problem, resolver

import reachsafe as rs
from reachsafe.cases import quadrotor as q


def test_filter_has_zero_violations_on_the_abstraction():
    """From every sampled state with V_H > margin, thousands of i.i.d. uniform nominal signals through the
    one-step look-ahead filter keep the abstraction itself safe: zero violations, no rejection."""
    for k in (10.8, 13.2):
        p = problem(k)
        draws = rs.sampling.draw(p, seed=11, indices=np.arange(4000))
        tube = resolver(k).tube(0.0)
        start_value = np.asarray(jax.vmap(lambda x: tube.value(tube.horizon, x))(draws.envs.x0))
        satisfied = np.asarray(jax.vmap(lambda e, y: e.spec.satisfied(y))(draws.envs, draws.model_outputs))
        starts = start_value > q.FILTER_MARGIN
        assert starts.sum() > 2500
        assert np.count_nonzero(starts & ~satisfied) == 0
        assert np.all(np.asarray(draws.tries)[starts] == 1)


def test_filter_is_least_restrictive_far_from_the_boundary():
    p = problem(12.0)
    draws = rs.sampling.draw(p, seed=3, indices=np.arange(200))
    controls, nominal = np.asarray(draws.model_controls), np.asarray(draws.params)
    kept = np.mean(np.isclose(controls, nominal))
    assert 0.3 < kept < 1.0  # the nominal signal passes most of the time, and is overridden near the walls
    assert set(np.unique(controls[~np.isclose(controls, nominal)])) <= {0.0, 1.0}  # u* is bang-bang


def test_states_outside_the_safe_set_get_the_null_controller():
    p = problem(12.0)
    draws = rs.sampling.draw(p, seed=5, indices=np.arange(500))
    tube = resolver(12.0).tube(0.0)
    start_value = np.asarray(jax.vmap(lambda x: tube.value(tube.horizon, x))(draws.envs.x0))
    accepted, tries = np.asarray(draws.accepted), np.asarray(draws.tries)
    assert np.all(~accepted[start_value < 0]) and np.all(tries[start_value < 0] == 0)
