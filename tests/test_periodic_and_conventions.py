"""A user's own system: periodic dimensions wrap everywhere (value lookups, steps, X0 boxes), and the
conventions the level sets rely on are checked when the model's sets are set up, not found at the solve."""

import functools
import warnings

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reachsafe as rs
from reachsafe.levelset import canonical_dynamics

H, DT = 20, 0.05
GRID = rs.GridSpec(lo=(-3.0, -3.0, -np.pi), hi=(3.0, 3.0, np.pi), shape=(31, 31, 24), periodic=(2,),
                   names=("x", "y", "theta"))
X0 = ((-2.0, -0.5, -np.pi), (-1.0, 0.5, np.pi))


class Dubins(hj.ControlAndDisturbanceAffineDynamics):
    """x' = v cos(theta), y' = v sin(theta), theta' = 2 u, u in [-1, 1]."""

    def __init__(self, speed=1.0, control_mode="max", disturbance=0.0):
        self.speed = speed
        super().__init__(control_mode, "min", hj.sets.Box(-jnp.ones(1), jnp.ones(1)),
                         hj.sets.Box(-disturbance * jnp.ones(1), disturbance * jnp.ones(1)))

    def open_loop_dynamics(self, state, time):
        return jnp.array([self.speed * jnp.cos(state[2]), self.speed * jnp.sin(state[2]), 0.0])

    def control_jacobian(self, state, time):
        return jnp.array([[0.0], [0.0], [2.0]])

    def disturbance_jacobian(self, state, time):
        return jnp.array([[1.0], [0.0], [0.0]])


MODEL = rs.DiscretizedSystem(Dubins(), DT, output_dims=[0, 1], substeps=2, periodic=((2, -np.pi, np.pi),))
SYSTEM = rs.DiscretizedSystem(Dubins(speed=1.15), DT, output_dims=(0, 1), substeps=2, periodic=((2, -np.pi, np.pi),))
SPEC = rs.Spec.make(H, avoid=rs.sets.Ball(jnp.zeros(2), jnp.asarray(0.5)))


def problem(sets, lo, hi):
    nominal = rs.OpenLoopUniform(lo=-jnp.ones(1), hi=jnp.ones(1), horizon=H)
    safety_filter = rs.SafetyFilter(tube=sets.tube(0.0), model=MODEL, margin=0.01)
    return rs.Problem(model=MODEL, environments=rs.UniformInitialStates(jnp.array(lo), jnp.array(hi), SPEC),
                      scheme=nominal, feasible_scheme=rs.FilteredNominal(safety_filter, nominal), horizon=H)


@pytest.fixture(scope="module")
def sets():
    return rs.ModelSafeSets(MODEL, GRID, SPEC, H, X0)


def test_value_lookups_wrap_a_periodic_heading(sets):
    tube = sets.tube(0.0)
    for theta in (0.3, np.pi - 0.01, -np.pi + 0.01):
        here = float(tube.value(H, jnp.array([1.6, 1.4, theta])))
        assert np.isfinite(here)
        for turns in (-2, 1, 3):
            wrapped = float(tube.value(H, jnp.array([1.6, 1.4, theta + 2 * np.pi * turns])))
            assert wrapped == pytest.approx(here, abs=1e-9)
    assert float(tube.value(H, jnp.array([3.5, 0.0, 0.0]))) == -np.inf  # off a non-periodic edge: unsafe


def test_steps_wrap_the_heading():
    x = jnp.array([0.0, 0.0, np.pi - 0.01])
    for _ in range(5):
        x = MODEL.step(x, jnp.ones(1), 0)
        assert -np.pi <= float(x[2]) < np.pi


def test_a_problem_shifted_by_two_pi_gives_the_same_estimates_and_sets(sets):
    shifted_x0 = ((X0[0][0], X0[0][1], X0[0][2] + 2 * np.pi), (X0[1][0], X0[1][1], X0[1][2] + 2 * np.pi))
    shifted_sets = rs.ModelSafeSets(MODEL, GRID, SPEC, H, shifted_x0)
    assert np.array_equal(shifted_sets.region, sets.region)
    assert np.array_equal(shifted_sets.safe_set(0.0), sets.safe_set(0.0))
    original = rs.estimate(problem(sets, *X0), SYSTEM, size=300, seed=2)
    shifted = rs.estimate(problem(sets, *shifted_x0), SYSTEM, size=300, seed=2)
    assert original.system_violations > 0
    np.testing.assert_allclose(shifted.distances, original.distances, atol=1e-9)
    assert [w.index for w in shifted.witnesses] == [w.index for w in original.witnesses]
    ssm = [rs.estimate(problem(sets, *box), SYSTEM, distance=rs.metrics.SsmDistance(feasible_only=True), size=300,
                       seed=2).value for box in (X0, shifted_x0)]
    assert ssm[0] == pytest.approx(ssm[1], abs=1e-9)


def test_conventions_are_checked_when_the_sets_are_set_up():
    with pytest.raises(rs.ReachsafeError, match="control_mode='min'"):
        rs.ModelSafeSets(rs.DiscretizedSystem(Dubins(control_mode="min"), DT, (0, 1)), GRID, SPEC, H, X0)
    with pytest.raises(rs.ReachsafeError, match="has a disturbance"):
        rs.ModelSafeSets(rs.DiscretizedSystem(Dubins(disturbance=0.2), DT, (0, 1)), GRID, SPEC, H, X0)
    with pytest.raises(rs.ReachsafeError, match=r"output_dims \(0, 5\) must lie in 0..2"):
        rs.ModelSafeSets(rs.DiscretizedSystem(Dubins(), DT, (0, 5)), GRID, SPEC, H, X0)
    assert MODEL.output_dims == (0, 1) and hash(MODEL)  # a list is taken as a tuple: the model stays hashable
    with pytest.raises(rs.ReachsafeError, match="output_dims must be a non-empty sequence"):
        rs.DiscretizedSystem(Dubins(), DT, 0)
    with pytest.raises(rs.ReachsafeError, match="more than one period"):
        rs.ModelSafeSets(MODEL, GRID, SPEC, H, ((-2.0, -0.5, -4.0), (-1.0, 0.5, 4.0)))


def test_the_model_and_the_grid_agree_on_which_dimensions_are_angles():
    """A model that wraps its heading on a grid that does not (or the other way round, or over another range)
    describes another state space than its sets: refused when the sets are set up."""
    flat = rs.GridSpec(lo=GRID.lo, hi=GRID.hi, shape=GRID.shape)
    with pytest.raises(rs.ReachsafeError, match=r"wraps state dimension\(s\) \[2\] but the grid is periodic in \[\]"):
        rs.ModelSafeSets(MODEL, flat, SPEC, H, ((-2.0, -0.5, -1.0), (-1.0, 0.5, 1.0)))
    with pytest.raises(rs.ReachsafeError, match=r"wraps state dimension\(s\) \[\] but the grid is periodic in \[2\]"):
        rs.ModelSafeSets(rs.DiscretizedSystem(Dubins(), DT, (0, 1)), GRID, SPEC, H, X0)
    degrees = rs.DiscretizedSystem(Dubins(), DT, (0, 1), periodic=((2, -180.0, 180.0),))
    with pytest.raises(rs.ReachsafeError, match=r"wraps dimension 2 into \[-180, 180\) but the grid spans"):
        rs.ModelSafeSets(degrees, GRID, SPEC, H, X0)


def test_a_wrongly_sized_nominal_control_is_refused(sets):
    safety_filter = rs.SafetyFilter(tube=sets.tube(0.0), model=MODEL, margin=0.01)
    with pytest.raises(rs.ReachsafeError, match=r"nominal controls have shape \(2,\)"):
        rs.FilteredNominal(safety_filter, rs.OpenLoopUniform(lo=-jnp.ones(2), hi=jnp.ones(2), horizon=H))


class Descent(hj.ControlAndDisturbanceAffineDynamics):
    """x' = -1 for the first 0.5 s of the horizon, +1 after (no control): down first, then up."""

    def __init__(self):
        super().__init__("max", "min", hj.sets.Box(jnp.zeros(1), jnp.zeros(1)), hj.sets.Box(jnp.zeros(1),
                                                                                            jnp.zeros(1)))

    def open_loop_dynamics(self, state, time):
        return jnp.where(time < 0.5, -1.0, 1.0) * jnp.ones(1)

    def control_jacobian(self, state, time):
        return jnp.zeros((1, 1))

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((1, 1))


def test_time_is_forward_time_in_the_solve_and_in_the_step():
    """Avoid x < 0 while x falls for 0.5 s and then rises: in forward time the lowest point is x0 - 0.5, so the
    safe set is x0 >= 0.5 (read backward it would be x0 >= 0), and the model's own steps agree with it."""
    system = rs.DiscretizedSystem(Descent(), 0.01, (0,), substeps=1)
    spec = rs.Spec.make(100, avoid=rs.sets.Complement(rs.sets.Box(jnp.array([0.0]), jnp.array([3.0]))))
    grid = rs.GridSpec(lo=(-2.0,), hi=(4.0,), shape=(241,))
    sets = rs.ModelSafeSets(system, grid, spec, 100, ((-1.0,), (2.5,)))
    tube = sets.tube(0.0)
    for x0 in (0.3, 0.45, 0.55, 0.8):
        states, _ = rs.systems.rollout(system, lambda x, t: jnp.zeros(1), jnp.array([x0]), 100)
        lowest = float(jnp.min(states))
        assert lowest == pytest.approx(x0 - 0.5, abs=0.011)
        assert float(tube.value(100, jnp.array([x0]))) == pytest.approx(lowest, abs=0.02)


def test_jit_of_a_rollout_on_a_user_system():
    ys = jax.jit(lambda x0: rs.systems.rollout(MODEL, lambda x, t: jnp.zeros(1), x0, 3)[0])(jnp.array([0.0, 0.0, 3.1]))
    assert ys.shape == (4, 3) and np.all(np.abs(np.asarray(ys[:, 2])) <= np.pi)


def test_filter_overrides_caused_by_the_domain_edge_are_counted(sets):
    """Off the grid the value is -inf, so near the edge the filter acts although the obstacle is far away:
    on a grid that barely covers X0 many overrides are the edge's, on the roomy one far fewer."""
    tight = rs.GridSpec(lo=(-2.4, -2.4, -np.pi), hi=(2.4, 2.4, np.pi), shape=(41, 41, 24), periodic=(2,))
    tight_sets = rs.ModelSafeSets(MODEL, tight, SPEC, H, X0)
    counts = {}
    for name, s in (("roomy", sets), ("tight", tight_sets)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", rs.metrics.GridEdgeWarning)
            est = rs.estimate(problem(s, *X0), SYSTEM, size=200, seed=1)
        assert 0 <= est.edge_overrides <= est.filter_overrides
        counts[name] = est.edge_overrides / max(est.filter_overrides, 1)
        assert any("caused by the grid's domain edge" in str(w.message) for w in caught) == (counts[name] > 0.1)
    assert counts["tight"] > 0.3 and counts["tight"] > 2 * counts["roomy"]


def test_distances_between_angle_outputs_use_the_wrapped_difference():
    periods = jnp.array([0.0, 2 * np.pi])
    y_model = jnp.array([[0.0, np.pi - 0.05], [1.0, np.pi - 0.01]])
    y_system = jnp.array([[0.0, -np.pi + 0.05], [1.0, -np.pi + 0.01]])
    assert float(rs.spec.output_distance(y_model, y_system, periods)) == pytest.approx(0.1)
    assert float(rs.spec.output_distance(y_model, y_system)) == pytest.approx(2 * np.pi - 0.02)
    spec = rs.Spec.make(1, output_periods=periods)
    assert spec.output_periods.shape == (2,)
    with pytest.raises(rs.ReachsafeError, match="output_periods"):
        rs.Spec.make(1, output_periods=[-1.0])


def test_the_car_example_runs(tmp_path):
    """experiments/car_example.py: periodic heading, a moving obstacle and a goal at the final time, with a
    black-box real car (coarse grid, few samples)."""
    import json
    import subprocess
    import sys
    from conftest import ROOT
    result = subprocess.run([sys.executable, str(ROOT / "experiments" / "car_example.py"), "--samples", "80",
                             "--coarse", "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["d_b"] > 0 and r["system_violations"] > 0 and r["d_a2"] > r["d_b"]
    assert r["area"]["E_spec_0"] >= r["area"]["E_spec_d_b"] >= r["area"]["E_spec_d_a2"]
    assert (tmp_path / "figure.png").stat().st_size > 10_000


def test_models_equal_by_value_share_the_compiled_solver():
    grid = rs.GridSpec(lo=(-3.0, -3.0, -np.pi), hi=(3.0, 3.0, np.pi), shape=(21, 21, 12), periodic=(2,))
    first = rs.DiscretizedSystem(Dubins(speed=0.9), DT, (0, 1), periodic=((2, -np.pi, np.pi),))
    rs.ModelSafeSets(first, grid, SPEC, H, X0).tube(0.0)
    compiled = rs.levelset.solver_compilations()
    twin = rs.DiscretizedSystem(Dubins(speed=0.9), DT, (0, 1), periodic=((2, -np.pi, np.pi),))  # a new instance
    rs.ModelSafeSets(twin, grid, SPEC, H, X0).tube(0.0)
    assert rs.levelset.solver_compilations() == compiled
    other = rs.DiscretizedSystem(Dubins(speed=0.8), DT, (0, 1), periodic=((2, -np.pi, np.pi),))
    rs.ModelSafeSets(other, grid, SPEC, H, X0).tube(0.0)
    assert rs.levelset.solver_compilations() > compiled  # another speed is another model


def test_policies_wrap_the_heading_a_black_box_reports(sets):
    p = problem(sets, *X0)
    draws = rs.sampling.draw(p, 0, np.arange(2))
    policy = rs.oracles.Batch(p.candidates, draws.params, 0.0, np.asarray(draws.envs.x0), {}, np.arange(2),
                      MODEL.periodic).policy(0)
    state = np.array([-1.2, 0.3, 3.0])
    for turns in (1, -3):
        np.testing.assert_allclose(policy(state + np.array([0.0, 0.0, 2 * np.pi * turns]), 5), policy(state, 5),
                                   atol=1e-12)


def test_a_policy_called_past_the_horizon_raises(sets):
    """A simulator that runs longer than H (or passes time in seconds) would silently reuse the last control:
    the policy of an H-step problem refuses any step outside 0..H-1."""
    p = problem(sets, *X0)
    draws = rs.sampling.draw(p, 0, np.arange(2))
    policy = rs.oracles.Batch(p.candidates, draws.params, 0.0, np.asarray(draws.envs.x0), {}, np.arange(2),
                      MODEL.periodic, H).policy(0)
    state = np.array([-1.2, 0.3, 3.0])
    assert np.all(np.isfinite(policy(state, 0))) and np.all(np.isfinite(policy(state, np.int64(H - 1))))
    for t in (H, -1, 2.5):
        with pytest.raises(rs.ReachsafeError, match=f"called at step t = {t!r}, outside 0..{H - 1}"):
            policy(state, t)


def test_a_spec_that_cannot_be_evaluated_is_refused_when_the_sets_are_built():
    broken = rs.Spec.make(H, avoid=rs.sets.Ball(jnp.array([np.nan, 0.0]), jnp.asarray(0.5)))
    with pytest.raises(rs.ReachsafeError, match="NaN"):
        rs.ModelSafeSets(MODEL, GRID, broken, H, X0)


class _Steered(hj.ControlAndDisturbanceAffineDynamics):
    """Dubins with the turn rate a function of the state, held as an attribute (a closure or a partial)."""

    def __init__(self, turn):
        self.turn = turn
        super().__init__("max", "min", hj.sets.Box(-jnp.ones(1), jnp.ones(1)), hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))

    def open_loop_dynamics(self, state, time):
        return jnp.array([jnp.cos(state[2]), jnp.sin(state[2]), 0.0])

    def control_jacobian(self, state, time):
        return jnp.array([[0.0], [0.0], [self.turn(state)]])

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((3, 1))


def _rate(k):
    return lambda state: k


def _scaled(state, k):
    return k


@pytest.mark.parametrize("make", [_rate, lambda k: functools.partial(_scaled, k=k)], ids=["closure", "partial"])
def test_models_that_differ_only_in_a_function_get_their_own_solves(make):
    """Two dynamics whose only attribute is a function (closures or partials of different k) are different
    models: each gets its own solve and its own set (an empty vars() must not make them equal)."""
    grid = rs.GridSpec(lo=(-3.0, -3.0, -np.pi), hi=(3.0, 3.0, np.pi), shape=(21, 21, 12), periodic=(2,))
    areas = []
    for k in (0.2, 3.0):
        system = rs.DiscretizedSystem(_Steered(make(k)), DT, (0, 1), periodic=((2, -np.pi, np.pi),))
        assert canonical_dynamics(system.dynamics) is system.dynamics
        areas.append(rs.ModelSafeSets(system, grid, SPEC, H, X0).area(0.0))
    assert areas[1] > areas[0] + 0.01  # a faster turn avoids the disc from more states


def test_a_model_class_can_say_by_which_values_it_is_equal():
    class Keyed(_Steered):
        def __init__(self, k):
            super().__init__(_rate(k))
            self.k = k

        def cache_key(self):
            return self.k
    assert canonical_dynamics(Keyed(1.5)) is canonical_dynamics(Keyed(1.5))
    assert canonical_dynamics(Keyed(1.5)) is not canonical_dynamics(Keyed(2.5))
