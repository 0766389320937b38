"""Safe sets of subsystems that share no state, from the subsystems' solves: equal to a direct 4-D solve for a
box room, inside it for a room with a pillar, and a filter that never leaves the room on 6-D rollouts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reachsafe as rs
from reachsafe.cases.quadrotor import VerticalQuadrotor
from reachsafe.cases.quadrotor.near_hover import ROOM, HorizontalAxis, near_hover_quadrotor
from reachsafe.decomposition import DecomposedSafeSets, ProductSystem, direct_sets, keep_in, pieces
from reachsafe.levelset import area_fraction, contained
from reachsafe.sets import Ball, Box, Complement, UnionOf
from reachsafe.systems import rollout

AXIS = rs.GridSpec(lo=(-0.5, -5.0), hi=(4.5, 5.0), shape=(21, 21))
HORIZON = 20
SQUARE = ((0.5, 0.5), (3.5, 3.5))
REGION_4D = ((0.6, -3.0, 0.6, -3.0), (3.4, 3.0, 3.4, 3.0))
PILLAR = (jnp.array([2.0, 2.0]), 0.3)
PILLAR_BOX = ((1.7, 1.7), (2.3, 2.3))


def pillar_spec(horizon):
    room = Complement(Box(jnp.array(SQUARE[0]), jnp.array(SQUARE[1])))
    return rs.Spec.make(horizon, avoid=UnionOf((room, Ball(*PILLAR))))


def test_two_axes_equal_a_direct_4d_solve_within_grid_error():
    """(x, v_x) under pitch and (z, v_z) under thrust in a square room: min(V_x, V_z) and the direct 4-D solve
    of the same spec on the product grid give the same kernel (each within one cell of the other, membership
    differing on under 0.5 % of X0), at d = 0 and at a tightened d."""
    system = ProductSystem((HorizontalAxis(), VerticalQuadrotor()), (2, 2))
    sets = DecomposedSafeSets(system, [AXIS, AXIS], SQUARE, HORIZON, REGION_4D)
    direct = direct_sets(sets, keep_in(*SQUARE, HORIZON))
    assert sets.exact and np.array_equal(sets.region, direct.region)
    for d in (0.0, 0.3):
        mine, reference = sets.safe_set(d), direct.safe_set(d)
        assert contained(mine, reference) and contained(reference, mine)
        assert area_fraction(mine != reference, sets.region) < 0.005
        assert sets.area(d) == pytest.approx(area_fraction(mine, sets.region), abs=1e-12)  # counted part by part
    assert 0.5 < sets.area(0.3) < sets.area(0.0) < 1.0
    assert sets.area_curve([0.0, 0.3]) == pytest.approx([sets.area(0.0), sets.area(0.3)], abs=0.003)


def test_a_pillar_gives_an_inner_approximation_of_the_direct_4d_solve():
    """A round pillar in the middle of the room: the union of the pieces' product kernels (the room cut beside
    the pillar's bounding box) lies inside the direct 4-D kernel of the true spec, and loses little of it."""
    system = ProductSystem((HorizontalAxis(), HorizontalAxis(gain=-9.8)), (2, 2))
    sets = DecomposedSafeSets(system, [AXIS, AXIS], SQUARE, HORIZON, REGION_4D, obstacles=[PILLAR_BOX])
    assert not sets.exact and len(sets.pieces) == 4
    direct = direct_sets(sets, pillar_spec(HORIZON))
    inner, reference = sets.safe_set(0.0), direct.safe_set(0.0)
    assert contained(inner, reference)
    assert area_fraction(inner & ~reference, sets.region) < 0.002  # grid error only
    assert 0.9 * area_fraction(reference, sets.region) < sets.area(0.0) < area_fraction(reference, sets.region)
    assert sets.area(0.0) == pytest.approx(area_fraction(inner, sets.region), abs=1e-12)


def test_pieces_cover_the_room_outside_the_obstacle_box_and_nothing_else():
    room = ((0.0, 0.0, 0.0), (4.0, 4.0, 3.0))
    pillar = ((1.0, 1.0, -np.inf), (2.0, 2.0, np.inf))
    found = pieces(room, [pillar])
    assert len(found) == 4
    rng = np.random.default_rng(0)
    points = rng.uniform(room[0], room[1], (20_000, 3))
    outside = ~np.all((points > pillar[0]) & (points < pillar[1]), axis=1)
    covered = np.zeros(len(points), dtype=bool)
    for lo, hi in found:
        covered |= np.all((points >= lo) & (points <= hi), axis=1)
    assert np.array_equal(covered, outside)
    for bad in [((np.nan, 1.0, 0.0), (2.0, 2.0, 1.0)), ((1.0, 1.0), (2.0, 2.0)), ((2.0, 1.0, 0.0), (1.0, 2.0, 1.0))]:
        with pytest.raises(rs.ReachsafeError, match="an obstacle needs 3 bounds"):  # never dropped as free space
            pieces(room, [bad])
    with pytest.raises(rs.ReachsafeError, match="finite corners"):
        pieces(((0.0, np.nan, 0.0), room[1]))
    with pytest.raises(rs.ReachsafeError, match="no part of the room free"):
        DecomposedSafeSets(ProductSystem((HorizontalAxis(),), (2,)), [AXIS], ((0.5,), (3.5,)), HORIZON,
                           ((0.6, -3.0), (3.4, 3.0)), obstacles=[((0.0,), (4.0,))])


@pytest.mark.parametrize("obstacles", [(), [((1.7, 1.7, -np.inf), (2.3, 2.3, np.inf))]], ids=["room", "pillar"])
def test_the_decomposed_filter_never_leaves_the_room_on_6d_rollouts(obstacles):
    """The 6-D near-hover quadrotor from 1,500 states inside E_spec(0) with uniformly random nominal tilts and
    thrusts: the filter keeps every trajectory in the room (and off the true round pillar) at every step."""
    quadrotor = near_hover_quadrotor()
    axis = rs.GridSpec(lo=(-0.5, -5.0), hi=(4.5, 5.0), shape=(31, 31))
    horizon = 40
    sets = DecomposedSafeSets(quadrotor, [axis] * 3, ROOM, horizon, ((0.6, -3.0) * 3, (3.4, 3.0) * 3),
                              obstacles=obstacles)
    safety_filter = sets.safety_filter(margin=0.01)
    rng = np.random.default_rng(5)
    x0s = rng.uniform((0.6, -3.0) * 3, (3.4, 3.0) * 3, (6000, 6))
    x0s = x0s[sets.value(x0s) > 0.01][:1500]
    assert len(x0s) == 1500
    w = np.tan(0.35)
    nominal = rng.uniform((-w, -w, 0.0), (w, w, 1.0), (len(x0s), horizon, 3))

    @jax.jit
    def outputs(x0s, nominal):
        def one(x0, u):
            xs, us = rollout(quadrotor, lambda x, t: safety_filter(x, t, u[t]), x0, horizon)
            return jax.vmap(quadrotor.output)(xs), us
        return jax.vmap(one)(x0s, nominal)

    ys, us = (np.asarray(a) for a in outputs(jnp.asarray(x0s), jnp.asarray(nominal)))
    assert np.all((ys >= np.array(ROOM[0])) & (ys <= np.array(ROOM[1])))
    if obstacles:
        assert np.min(np.hypot(ys[..., 0] - 2.0, ys[..., 1] - 2.0)) >= 0.3
    kept = np.isclose(us, nominal)
    assert 0.5 < kept.mean() < 1.0  # least restrictive: each axis keeps its nominal control away from the walls


def test_product_system_refuses_mismatched_parts():
    with pytest.raises(rs.ReachsafeError, match="one state size per part"):
        ProductSystem((HorizontalAxis(),), (2, 2))
    with pytest.raises(rs.ReachsafeError, match="one control period"):
        ProductSystem((HorizontalAxis(dt=0.01), VerticalQuadrotor(dt=0.02)), (2, 2))
    with pytest.raises(rs.ReachsafeError, match=r"one grid per part with \(2, 2\)"):
        DecomposedSafeSets(ProductSystem((HorizontalAxis(), VerticalQuadrotor()), (2, 2)), [AXIS], SQUARE,
                           HORIZON, REGION_4D)
