import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import reachsafe as rs

coords = st.floats(-5, 5, allow_nan=False)


def brute_force_box_sd(lo, hi, y, n=401):
    """Signed distance to a 2-D box from a dense sampling of its boundary."""
    s = np.linspace(0, 1, n)
    xs, ys = lo[0] + s * (hi[0] - lo[0]), lo[1] + s * (hi[1] - lo[1])
    boundary = np.concatenate([np.stack([xs, np.full(n, lo[1])], 1), np.stack([xs, np.full(n, hi[1])], 1),
                               np.stack([np.full(n, lo[0]), ys], 1), np.stack([np.full(n, hi[0]), ys], 1)])
    dist = np.min(np.linalg.norm(boundary - y, axis=1))
    inside = np.all((y >= lo) & (y <= hi))
    return -dist if inside else dist


@settings(max_examples=60, deadline=None, derandomize=True)
@given(coords, coords, st.floats(0.1, 3), st.floats(0.1, 3), coords, coords)
def test_box_signed_distance_matches_brute_force(x, y, w, h, px, py):
    lo, hi = np.array([x, y]), np.array([x + w, y + h])
    point = np.array([px, py])
    exact = float(rs.sets.Box(jnp.array(lo), jnp.array(hi)).signed_distance(jnp.array(point)))
    assert exact == pytest.approx(brute_force_box_sd(lo, hi, point), abs=0.02)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(coords, coords, st.floats(0.1, 3), st.floats(0.0, 2), coords, coords)
def test_inflation_is_exact_outside_the_minkowski_sum(x, y, w, d, px, py):
    """dist(y, K + B(d)) from the union of balls of radius d around dense points of K equals h - d outside."""
    box = rs.sets.Box(jnp.array([x, y]), jnp.array([x + w, y + w]))
    point = jnp.array([px, py])
    s = np.linspace(0, 1, 101)
    dense = np.stack(np.meshgrid(x + s * w, y + s * w), -1).reshape(-1, 2)
    brute = np.min(np.linalg.norm(dense - np.asarray(point), axis=1)) - d
    inflated = float(rs.sets.inflate(box, d).signed_distance(point))
    spacing = w / 100  # the dense sampling resolves distances to within one spacing
    if brute > spacing:
        assert inflated == pytest.approx(brute, abs=spacing)
    assert (inflated > 0) == (brute > 0) or abs(brute) <= spacing


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.floats(0.0, 1.0), st.lists(st.floats(-1, 4, allow_nan=False), min_size=6, max_size=6))
def test_tightened_spec_is_robustness_above_d(d, zs):
    spec = rs.Spec.make(5, avoid=rs.sets.Complement(rs.sets.Box(jnp.array([0.5]), jnp.array([2.5]))))
    ys = jnp.array(zs)[:, None]
    assert bool(spec.tighten(d).satisfied(ys)) == bool(spec.satisfied(ys, d))
    assert float(spec.tighten(d).robustness(ys)) == pytest.approx(float(spec.robustness(ys)) - d)


def test_contraction_shrinks_the_reach_ball():
    ball = rs.sets.Ball(jnp.array([1.0, 0.0]), jnp.asarray(0.5))
    inside = jnp.array([1.3, 0.0])  # 0.2 from the boundary
    assert float(ball.signed_distance(inside)) == pytest.approx(-0.2)
    assert float(rs.sets.contract(ball, 0.1).signed_distance(inside)) < 0
    assert float(rs.sets.contract(ball, 0.3).signed_distance(inside)) > 0


def test_conventions_for_missing_sets():
    """No avoid set and R = whole space give +inf margins (paper, Section 5): nothing can violate."""
    spec = rs.Spec.make(3)
    ys = jnp.zeros((4, 2))
    assert np.all(np.isinf(np.asarray(spec.margins(ys))))
    assert bool(spec.satisfied(ys, 100.0))
    assert float(rs.sets.Empty().signed_distance(ys[0])) == np.inf
    assert float(rs.sets.Whole().signed_distance(ys[0])) == -np.inf


def test_reach_set_only_at_final_time():
    ball = rs.sets.Ball(jnp.array([2.0]), jnp.asarray(0.5))
    spec = rs.Spec.make(3, reach=ball, reach_times=[3])
    far_then_close = jnp.array([[0.0], [9.0], [-3.0], [2.1]])
    assert bool(spec.satisfied(far_then_close))
    assert float(spec.robustness(far_then_close)) == pytest.approx(0.4)
    assert int(spec.first_violation(far_then_close)) == -1
    assert int(spec.first_violation(jnp.array([[0.0], [9.0], [-3.0], [3.1]]))) == 3


def test_union_and_complement():
    union = rs.sets.UnionOf((rs.sets.Box(jnp.array([0.0]), jnp.array([1.0])), rs.sets.Box(jnp.array([3.0]),
                                                                                          jnp.array([4.0]))))
    assert float(union.signed_distance(jnp.array([2.0]))) == pytest.approx(1.0)
    assert float(rs.sets.Complement(union).signed_distance(jnp.array([2.0]))) == pytest.approx(-1.0)


def test_spec_distance_follows_the_paper():
    """d = robustness of the model trajectory when the system violates, 0 otherwise; NaN counts as violation."""
    spec = rs.Spec.make(2, avoid=rs.sets.Complement(rs.sets.Box(jnp.array([0.5]), jnp.array([2.5]))))
    y_model = jnp.array([[1.0], [1.2], [0.8]])  # robustness 0.3
    safe_system, unsafe_system = jnp.array([[1.0], [1.1], [0.7]]), jnp.array([[1.0], [0.9], [0.4]])
    assert float(rs.spec.spec_distance(spec, y_model, safe_system)) == 0.0
    assert float(rs.spec.spec_distance(spec, y_model, unsafe_system)) == pytest.approx(0.3)
    assert float(rs.spec.spec_distance(spec, y_model, jnp.full((3, 1), jnp.nan))) == pytest.approx(0.3)
    assert float(rs.spec.output_distance(y_model, unsafe_system)) == pytest.approx(0.4)
    assert not bool(spec.satisfied(jnp.array([[1.0], [jnp.nan], [1.0]])))


def test_bad_distances_and_horizons_are_rejected():
    box = rs.sets.Box(jnp.array([0.0]), jnp.array([1.0]))
    with pytest.raises(rs.ReachsafeError, match="-1"):
        rs.sets.inflate(box, -1.0)
    with pytest.raises(rs.ReachsafeError, match="nan"):
        rs.sets.contract(box, float("nan"))
    with pytest.raises(rs.ReachsafeError, match="horizon"):
        rs.Spec.make(0)
    with pytest.raises(rs.ReachsafeError, match="reach_times"):
        rs.Spec.make(3, reach=box, reach_times=[7])


def test_spec_is_vectorisable_over_environments():
    centers = jnp.linspace(-1, 1, 5)[:, None]
    specs = jax.vmap(lambda c: rs.Spec.make(1, reach=rs.sets.Ball(c, jnp.asarray(0.5)), reach_times=[1]))(centers)
    ys = jnp.zeros((5, 2, 1))
    sat = jax.vmap(lambda s, y: s.satisfied(y))(specs, ys)
    # reach sets are closed (a margin of exactly 0 is inside): 0.5 away from the centre is on the boundary
    assert np.asarray(sat).tolist() == [False, True, True, True, False]
