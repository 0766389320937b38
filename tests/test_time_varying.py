"""Level sets for the paper's whole spec class: reach targets at the final time, moving sets, windows; checked
against closed forms and grid refinement, and used by the safety filter."""

import dataclasses

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reachsafe as rs


class Affine(hj.ControlAndDisturbanceAffineDynamics):
    """x' = drift + B u with u in [-1, 1]^m (time-invariant)."""

    def __init__(self, drift, B):
        self.drift, self.B = jnp.asarray(drift, dtype=float), jnp.asarray(B, dtype=float)
        m = self.B.shape[1]
        super().__init__("max", "min", hj.sets.Box(-jnp.ones(m), jnp.ones(m)), hj.sets.Box(jnp.zeros(1),
                                                                                             jnp.zeros(1)))

    def open_loop_dynamics(self, state, time):
        return self.drift @ jnp.concatenate([state, jnp.ones(1)])

    def control_jacobian(self, state, time):
        return self.B

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((len(state), 1))


def test_reach_a_moving_target_at_the_final_time_matches_the_closed_form():
    """x' = u, |u| <= 1, reach |x - c(H)| < 0.2 at t = H = 1 s with the target moving at 0.5 m/s: the set is
    |x0 - 0.5| < 1.2 exactly."""
    dt, H = 0.02, 50
    system = rs.DiscretizedSystem(Affine([[0.0, 0.0]], [[1.0]]), dt, (0,), substeps=1)
    target = rs.sets.Moving(rs.sets.Ball(jnp.zeros(1), jnp.asarray(0.2)), jnp.array([0.5 * dt]))
    spec = rs.Spec.make(H, reach=target, reach_times=[H])
    grid = rs.GridSpec(lo=(-3.0,), hi=(4.0,), shape=(281,))
    sets = rs.ModelSafeSets(system, grid, spec, H, ((-2.0,), (3.0,)))
    x = grid.axes()[0]
    safe = sets.safe_set(0.0)
    exact = np.abs(x - 0.5) < 1.2
    region = sets.region
    assert np.all(safe[region & (np.abs(x - 0.5) < 1.2 - 0.03)]) and not np.any(safe[np.abs(x - 0.5) > 1.2 + 0.03])
    assert rs.levelset.area_fraction(safe, region) == pytest.approx(rs.levelset.area_fraction(exact, region), abs=0.01)
    shrunk = sets.safe_set(0.1)  # the target contracted by d = 0.1
    assert rs.levelset.area_fraction(shrunk, region) == pytest.approx(rs.levelset.area_fraction(np.abs(x - 0.5) < 1.1,
                                                                                                region),
                                                             abs=0.01)


def min_time_to_origin(x, v):
    """Double integrator x'' = u, |u| <= 1: minimum time to the origin (bang-bang, one switch)."""
    above = x + v * np.abs(v) / 2 > 0
    return np.where(above, v + 2 * np.sqrt(np.maximum(v ** 2 / 2 + x, 0)),
                    -v + 2 * np.sqrt(np.maximum(v ** 2 / 2 - x, 0)))


def reach_at_time(X, V, T, half, directions=720):
    """Exact reference: (x0, v0) from which x'' = u, |u| <= 1 can be in the box |x|, |v| <= half at time T.
    x(T) = x0 + v0 T + int (T - s) u ds, v(T) = v0 + int u ds, and the set K of (int (T - s) u, int u) is
    convex with support function h_K(a, b) = int_0^T |a tau + b| dtau; the shifted box meets K iff no
    direction separates them."""
    angles = np.linspace(0, 2 * np.pi, directions, endpoint=False)
    a, b = np.cos(angles), np.sin(angles)

    def F(tau):
        return a * tau ** 2 / 2 + b * tau
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.where(a != 0, -b / a, -1.0)
    r = np.clip(root, 0, T)
    support = np.where((root > 0) & (root < T), np.abs(F(r)) + np.abs(F(T) - F(r)), np.abs(F(T)))
    lowest = a * -(X + V * T)[..., None] + b * -V[..., None] - half * (np.abs(a) + np.abs(b))
    return np.all(support >= lowest, axis=-1)


def test_double_integrator_reach_set_converges_to_the_exact_one_from_inside():
    """Reach a 0.05-box around the origin (in x and v) at t = H = 1 s. Against the exact set: the HJ set lies
    inside it (within one cell: numerical dissipation errs on the safe side), contains every state with
    minimum time to the origin <= 1 s, and its area converges to the exact one under refinement."""
    dt, H = 0.02, 50
    system = rs.DiscretizedSystem(Affine([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]], [[0.0], [1.0]]), dt, (0, 1),
                                  substeps=1)
    spec = rs.Spec.make(H, reach=rs.sets.Box(jnp.array([-0.05, -0.05]), jnp.array([0.05, 0.05])), reach_times=[H])
    errors = []
    for n in (61, 121):
        grid = rs.GridSpec(lo=(-1.5, -1.8), hi=(1.5, 1.8), shape=(n, n))
        sets = rs.ModelSafeSets(system, grid, spec, H, ((-1.0, -1.2), (1.0, 1.2)))
        X, V = np.meshgrid(*grid.axes(), indexing="ij")
        exact = reach_at_time(X, V, 1.0, 0.05) & sets.region
        safe = sets.safe_set(0.0)
        assert rs.levelset.contained(safe, exact)
        assert rs.levelset.contained(sets.region & (min_time_to_origin(X, V) <= 1.0), safe)
        errors.append(rs.levelset.area_fraction(exact, sets.region) - rs.levelset.area_fraction(safe, sets.region))
    assert 0 <= errors[1] < errors[0] and errors[1] < 0.03


def corridor(shape, moving: bool):
    """x' = 1, y' = 0.6 u: drive through x while dodging a ball of radius 0.5 that starts at (1, 0) and moves
    up at 0.5 m/s (or stands still)."""
    dt, H = 0.02, 50
    system = rs.DiscretizedSystem(Affine([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]], [[0.0], [0.6]]), dt, (0, 1),
                                  substeps=1)
    obstacle = rs.sets.Ball(jnp.array([1.0, 0.0]), jnp.asarray(0.5))
    avoid = rs.sets.Moving(obstacle, jnp.array([0.0, 0.5 * dt])) if moving else obstacle
    spec = rs.Spec.make(H, avoid=avoid)
    grid = rs.GridSpec(lo=(-1.0, -2.0), hi=(2.5, 2.0), shape=shape)
    return system, spec, rs.ModelSafeSets(system, grid, spec, H, ((-0.5, -1.0), (0.5, 1.0)))


def test_a_moving_obstacle_converges_under_grid_refinement():
    areas = [rs.levelset.area_fraction(s.safe_set(0.0), s.region) for s in (corridor((36, 41), True)[2],
                                                                    corridor((71, 81), True)[2],
                                                                    corridor((106, 121), True)[2])]
    assert abs(areas[1] - areas[2]) < 0.005 and abs(areas[0] - areas[2]) < 0.01
    still = corridor((71, 81), False)[2]  # the motion matters: a standing obstacle leaves another set
    assert rs.levelset.area_fraction(still.safe_set(0.0), still.region) > areas[1] + 0.01


def test_the_safety_filter_follows_the_moving_obstacle():
    system, spec, sets = corridor((71, 81), True)
    tube = sets.tube(0.0)
    nominal = rs.OpenLoopUniform(lo=-jnp.ones(1), hi=jnp.ones(1), horizon=spec.horizon)
    safety_filter = rs.SafetyFilter(tube=tube, model=system, margin=0.02)
    problem = rs.Problem(model=system, environments=rs.UniformInitialStates(jnp.array([-0.5, -1.0]),
                                                                            jnp.array([0.5, 1.0]), spec),
                         scheme=nominal, feasible_scheme=rs.FilteredNominal(safety_filter, nominal),
                         horizon=spec.horizon)
    draws = rs.sampling.draw(problem, seed=0, indices=np.arange(400))
    start = np.asarray(jax.vmap(lambda x: tube.value(spec.horizon, x))(draws.envs.x0))
    comfortable = start > 0.02
    assert comfortable.sum() > 100
    assert np.all(np.asarray(draws.accepted)[comfortable]) and np.all(np.asarray(draws.tries)[comfortable] == 1)
    est = rs.estimate(problem, system, size=200, seed=0)
    assert est.value == 0.0 and est.system_violations == 0


def test_the_spec_horizon_must_match_the_level_sets():
    system, spec, _ = corridor((36, 41), True)
    with pytest.raises(rs.ReachsafeError, match="horizon of 50 steps, the level sets 40"):
        rs.ModelSafeSets(system, rs.GridSpec(lo=(-1.0, -2.0), hi=(2.5, 2.0), shape=(36, 41)), spec, 40,
                    ((-0.5, -1.0), (0.5, 1.0)))


def test_an_avoid_window_only_constrains_its_steps():
    """x' = 1 with no control: avoid x > 1 only during steps 0..20 (the first 0.4 s). From x0 the car passes 1
    at t = 1 - x0, so x0 is safe iff 1 - x0 > 0.4 (x0 < 0.6); with the window open all horizon, iff x0 < 0."""
    dt, H = 0.02, 50
    system = rs.DiscretizedSystem(Affine([[0.0, 1.0]], [[0.0]]), dt, (0,), substeps=1)
    wall = rs.sets.Complement(rs.sets.Box(jnp.array([-10.0]), jnp.array([1.0])))
    grid = rs.GridSpec(lo=(-2.0,), hi=(3.0,), shape=(251,))
    x = grid.axes()[0]
    for times, edge in ((range(21), 0.6), (None, 0.0)):
        sets = rs.ModelSafeSets(system, grid, rs.Spec.make(H, avoid=wall, avoid_times=times), H, ((-1.0,), (1.0,)))
        safe = sets.safe_set(0.0) & sets.region
        assert np.all(safe[sets.region & (x < edge - 0.03)]) and not np.any(safe[x > edge + 0.03])


def test_a_set_that_does_not_move_is_the_same_set_however_it_is_written():
    """rs.sets.Moving(S, 0) is S: the same spec class (checked continuously), the same safe set, the same
    estimate (not a moving spec solved step by step and checked only at the control instants: another set)."""
    from conftest import problem as quadrotor_problem
    from reachsafe.cases import quadrotor as q
    walls = q.quadrotor_spec()
    still = rs.Spec.make(walls.horizon, avoid=rs.sets.Moving(walls.avoid, jnp.zeros(1)))
    moving = rs.Spec.make(walls.horizon, avoid=rs.sets.Moving(walls.avoid, jnp.array([1e-3])))
    assert still.time_invariant and not moving.time_invariant
    grid = rs.GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(41, 41))
    sets = [rs.ModelSafeSets(q.VerticalQuadrotor(k=13.2), grid, spec, q.HORIZON, (q.X0_LO, q.X0_HI))
            for spec in (walls, still)]
    np.testing.assert_array_equal(np.asarray(sets[0].tube(0.0).values), np.asarray(sets[1].tube(0.0).values))
    base = quadrotor_problem(13.2)
    estimates = [rs.estimate(dataclasses.replace(base, environments=dataclasses.replace(
        base.environments, spec=spec)), q.VerticalQuadrotor(k=12.0), size=100, seed=3) for spec in (walls, still)]
    np.testing.assert_array_equal(estimates[0].distances, estimates[1].distances)


def test_the_boundary_is_inside_for_trajectories_and_sets_alike():
    """One convention: a margin of exactly 0 is safe (avoid sets are open). A trajectory that touches the
    wall z = 0.5 satisfies the spec, the level set holds the boundary node, a NaN satisfies nothing."""
    from reachsafe.cases import quadrotor as q
    spec = q.quadrotor_spec()
    touching = jnp.concatenate([jnp.full((spec.horizon, 1), 1.0), jnp.full((1, 1), 0.5)])
    assert float(spec.robustness(touching)) == 0.0
    assert bool(spec.satisfied(touching)) and int(spec.first_violation(touching)) == -1
    assert not bool(spec.satisfied(touching.at[3, 0].set(jnp.nan)))
    assert not bool(spec.satisfied(touching.at[-1, 0].set(0.5 - 1e-9)))
    grid = rs.GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(61, 45))
    sets = rs.ModelSafeSets(q.VerticalQuadrotor(k=13.2), grid, spec, q.HORIZON, (q.X0_LO, q.X0_HI))
    values = np.asarray(sets.tube(0.0).values[-1])
    wall = (np.abs(np.asarray(grid.to_hj().states[..., 0]) - 0.5) < 1e-12) & (values == 0.0)
    assert wall.any() and np.all(sets.safe_set(0.0)[wall & sets.region])
