import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import resolver

import reachsafe as rs
from reachsafe.cases import quadrotor as q


def test_safe_set_agrees_with_closed_form():
    """The HJ safe set of the double integrator against its closed form (brake when falling, coast when
    rising): areas within 0.005 of X0, and each mask inside the other up to one grid cell."""
    for k in (10.8, 12.0, 13.2):
        sets = resolver(k)
        hj_mask = sets.safe_set(0.0)
        closed = q.closed_form_safe_mask(sets.grid_spec, k) & sets.region
        assert rs.levelset.area_fraction(hj_mask, sets.region) == pytest.approx(rs.levelset.area_fraction(closed,
                                                                                                          sets.region),
                                                                       abs=0.005)
        assert rs.levelset.contained(hj_mask, closed) and rs.levelset.contained(closed, hj_mask)


def test_more_thrust_means_a_larger_safe_set():
    masks = [resolver(k).safe_set(0.0) for k in (10.8, 12.0, 13.2)]
    assert np.all(masks[0] <= masks[1]) and np.all(masks[1] <= masks[2])
    assert masks[0].sum() < masks[1].sum() < masks[2].sum()


def test_resolve_equals_shift_and_does_not_recompile():
    """Inflating the avoid set by d and re-solving gives V - d over X0 (the identity ValueTube.shifted relies
    on; near the domain edges hj's sign-dependent boundary extrapolation breaks it), and a re-solve at a new d
    reuses the compiled solver."""
    sets = resolver(13.2)
    base = sets.tube(0.0)
    compiled = None
    for d in (0.07, 0.21, 0.33):
        tube = sets.tube(d)
        # the first re-solve may compile: compiled programs are released after each test module (conftest)
        assert compiled is None or rs.levelset.solver_compilations() == compiled
        compiled = rs.levelset.solver_compilations()
        shifted = np.asarray(base.shifted(d).values)
        np.testing.assert_allclose(np.asarray(tube.values)[:, sets.region], shifted[:, sets.region], atol=1e-5)
        assert np.array_equal(sets.safe_set(d), (shifted[-1] >= 0) & sets.region)


def test_safe_sets_shrink_monotonically_with_d():
    sets = resolver(13.2)
    masks = [sets.safe_set(d) for d in (0.0, 0.07, 0.21, 0.4)]
    for larger, smaller in zip(masks, masks[1:]):
        assert np.all(smaller <= larger) and smaller.sum() < larger.sum()


def test_interpolation_never_returns_nan():
    tube = resolver(12.0).tube(0.0)
    off_grid = jnp.array([[-1.0, 0.0], [1.0, 9.0], [5.0, -8.0]])
    values = jax.vmap(lambda x: tube.value(tube.horizon, x))(off_grid)
    assert np.all(np.asarray(values) == -np.inf)
    gradients = jax.vmap(lambda x: tube.gradient(tube.horizon, x))(off_grid)
    assert np.all(np.isfinite(np.asarray(gradients)))
    inside = tube.value(tube.horizon, jnp.array([1.5, 0.0]))
    # hover at mid-height keeps 1 m from both walls; the coarse grid's numerical dissipation costs a few cm
    assert float(inside) == pytest.approx(1.0, abs=0.05)


def test_grid_must_cover_x0_with_margin(tmp_path):
    narrow = rs.GridSpec(lo=(0.45, -5.0), hi=(3.0, 6.0), shape=(61, 61), names=("z", "v_z"))
    with pytest.raises(rs.ReachsafeError, match="does not cover X0 with margin in z"):
        rs.ModelSafeSets(q.VerticalQuadrotor(k=12.0), narrow, q.quadrotor_spec(), 100, (q.X0_LO, q.X0_HI))
    with pytest.raises(rs.ReachsafeError, match="cannot read grid file"):
        rs.load_grid(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("lo = [0.0]\nhi = [1.0]\nshape = [3]\n")
    with pytest.raises(rs.ReachsafeError, match="shape"):
        rs.load_grid(bad)
    bad.write_text("lo = [0.0, nan]\nhi = [1.0, 1.0]\nshape = [11, 11]\n")
    with pytest.raises(rs.ReachsafeError, match="finite"):
        rs.load_grid(bad)


def test_default_grid_file_matches_the_built_in_default():
    from conftest import ROOT
    assert rs.load_grid(ROOT / "grids" / "quadrotor_vertical.toml") == q.DEFAULT_GRID
