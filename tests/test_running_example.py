import jax.numpy as jnp
import numpy as np
import pytest

import reachsafe as rs
from reachsafe.oracles import Batch
from reachsafe.cases import running_example as rex

SYSTEM = rs.LinearSystem(rex.A, rex.B_SYSTEM)


def brute_force_lqr_controls(A, B, q, target, horizon):
    """The optimal open-loop sequence of the same quadratic cost, by linear least squares over u."""
    n_x, n_u = B.shape
    # x_t = sum_{s<t} A^{t-1-s} B u_s (x0 = 0): stack the maps u -> x_t, t = 1..H
    rows = []
    for t in range(1, horizon + 1):
        rows.append(np.hstack([np.linalg.matrix_power(A, t - 1 - s) @ B if s < t else np.zeros((n_x, n_u))
                               for s in range(horizon)]))
    G = np.vstack(rows)
    sq = np.sqrt(q)
    lhs = np.vstack([sq * G, np.eye(horizon * n_u)])
    rhs = np.concatenate([sq * np.tile(target, horizon), np.zeros(horizon * n_u)])
    return np.linalg.lstsq(lhs, rhs, rcond=None)[0]


@pytest.mark.parametrize("q, x1", [(0.1, 3.7), (2.0, -1.5), (100.0, 4.0)])
def test_tracking_lqr_is_the_optimum_of_its_cost(q, x1):
    target = np.array([x1, 0.0])
    K, k = rex.tracking_lqr(jnp.asarray(rex.A), jnp.asarray(rex.B_MODEL), q, jnp.asarray(target), rex.HORIZON)
    model = rs.LinearSystem(rex.A, rex.B_MODEL)
    _, us = rs.systems.rollout(model, lambda x, t: -(K[t] @ x + k[t]), jnp.zeros(2), rex.HORIZON)
    expected = brute_force_lqr_controls(rex.A, rex.B_MODEL, q, target, rex.HORIZON)
    np.testing.assert_allclose(np.asarray(us)[:, 0], expected, atol=1e-6 * max(1.0, np.abs(expected).max()))


def test_paper_setting_gives_zero_spec_distance_and_ssm_near_0_43():
    """d^b = 0 exactly: x1 evolves identically on S and M under the same input, and S's x2 stays 0, so
    ||x_S(H) - x*|| = |x1(H) - x1*| <= ||x_M(H) - x*||. d^a is the largest |x2| that M's input drives, about
    0.1 * 4 / 0.9 = 0.44 for the extreme targets x1* = +-4 and stiff q; 2964 random (x1*, q) pairs land within
    0.02 of it (the paper reports 0.43)."""
    p = rex.running_example_problem()
    d_b = rs.estimate(p, SYSTEM, size=2964, seed=0)
    d_a = rs.estimate(p, SYSTEM, distance=rs.metrics.SsmDistance(), size=2964, seed=0)
    assert d_b.value == 0.0 and d_b.system_violations == 0
    assert d_a.value == pytest.approx(0.43, abs=0.025)
    assert d_b.max_tries <= 6 and d_b.null_controllers == 0


def test_metrics_vanish_when_system_equals_model():
    p = rex.running_example_problem()
    model = rs.LinearSystem(rex.A, rex.B_MODEL)
    assert rs.estimate(p, model, size=500).value == 0.0
    assert rs.estimate(p, model, distance=rs.metrics.SsmDistance(), size=500).value == 0.0


def test_mismatch_in_x1_gives_positive_spec_distance_that_protects_the_system():
    """With S's B = [0.8, 0]^T the x1 dynamics differ (x1_S(H) = 0.8 x1_M(H), so far targets fail; with 0.9
    the 10 % shortfall stays below gamma = 0.5 for every target): d^b > 0.

    Proposition 2 is deterministic for the true d^b, here found by brute force on a dense (x1*, q) grid: every
    controller accepted for the reach ball shrunk by it keeps S in the original ball. The sampled estimate
    sits (slightly) below the supremum, so with it Proposition 3 only bounds the violating fraction by eps."""
    mismatched = rs.LinearSystem(rex.A, np.array([[0.8], [0.0]]))
    p = rex.running_example_problem()
    estimate = rs.estimate(p, mismatched, size=2964, seed=0)
    assert estimate.value > 0 and estimate.system_violations > 0
    err_m, err_s = rex.terminal_errors(p, mismatched, np.linspace(-4, 4, 801), np.linspace(0.1, 100, 400))
    robustness = rex.GAMMA - err_m
    supremum = np.max(np.where((err_s >= rex.GAMMA) & (robustness > 0), robustness, 0.0))
    assert estimate.value <= supremum + 1e-9 and estimate.value > 0.95 * supremum

    def violating_fraction(d):
        fresh = rs.sampling.draw(p, seed=1, indices=np.arange(1000), d=d)
        accepted = np.asarray(fresh.accepted)
        batch = Batch(rs.controllers.Replay(), fresh.model_controls, 0.0, np.asarray(fresh.envs.x0), {},
                      np.arange(1000))
        run = rs.oracles.JaxOracle(mismatched).run(batch, rex.HORIZON, 2, todo=range(1000))
        centers = np.asarray(fresh.envs.spec.reach.center)
        violated = np.linalg.norm(run.outputs[:, -1] - centers, axis=1) >= rex.GAMMA
        assert accepted.sum() > 500
        return np.count_nonzero(violated & accepted) / accepted.sum()

    assert violating_fraction(supremum) == 0.0
    assert violating_fraction(estimate.value) <= estimate.eps


def test_study_reports_fractions():
    study = rex.running_example_study(n_targets=161, n_q=60)
    result = rs.run_study(study, 400)
    a = result.areas
    assert result["d_b"] == 0.0 and a["E_spec_d_b"] > a["E_spec_d_a"]
    assert a["E_spec_d_b"] <= a["E_S"] + 1e-12  # E_spec(0) is inside E_S here
    assert np.all(np.diff(result.area_curve["area"]) <= 0)  # E_spec(d) shrinks with d
    assert set(a) == {"E_spec_0", "E_spec_d_a", "E_spec_d_b", "E_S"}
    r = result.to_json()
    assert r["closed_loop_on_system"]["d_b"] == 0.0 and r["leak"]["E_spec_d_b"] == 0.0
    assert r["reach_radius_for_model"]["d_b"] == rex.GAMMA - result["d_b"]  # each stage's output under its name
    assert set(r["timings"]) >= {"level_sets", "spec_d_b", "reach_radius_for_model", "closed_loop_on_system"}
    assert "d_b=0" in repr(result) and "area E_spec_d_b" in result._repr_html_()  # terminal and Jupyter
    assert "spec_informative" not in repr(result.estimates["d_b"]) and "spec=0" in repr(result.estimates["d_b"])
    for sets in (study.model_sets, study.system_sets):  # the SafeSets protocol, whole
        assert isinstance(sets, rs.safe_sets.SafeSets) and sets.area(0.1) == sets.area_curve([0.1])[0]


def test_a_study_refuses_safe_sets_that_lack_a_part():
    class MaskOnly:
        region = np.ones(5, dtype=bool)

        def safe_set(self, d=0.0):
            return self.region

    with pytest.raises(rs.ReachsafeError, match=r"model_sets \(MaskOnly\) lacks area, area_curve"):
        rs.Study(name="incomplete", problem=rex.running_example_problem(), system=None, metrics=("d_b",),
                 safe_sets_at=("d_b",), guarantee_check=False, model_sets=MaskOnly())


@pytest.mark.parametrize("b, method, budget", [(0.8, "cma", 400), (1.1, "cma", 400), (1.1, "cross_entropy", 1000)],
                         ids=["short of far targets", "overshoot", "overshoot, cross-entropy"])
def test_the_falsifier_finds_the_worst_pair_a_brute_force_search_finds(b, method, budget):
    """The running example's class has two numbers, the target x1* and the weight q, so its worst pair
    is found by brute force on a dense grid; the search's d^f must come within 5 % of it (from below or, between
    grid nodes, slightly above), and its witness must be what it says: the model inside the ball by d^f, the
    system outside, recomputed from the witness's (x1*, q). With S's B = [0.8, 0] the system falls short of far
    targets, with [1.1, 0] it overshoots (the cross-entropy method needs more executions there: with 400 its
    seed 0 settles on a lesser ridge, d^f 0.098)."""
    system = rs.LinearSystem(rex.A, np.array([[b], [0.0]]))
    p = rex.running_example_problem()
    targets, qs = np.linspace(-4, 4, 801), np.linspace(0.1, 100, 400)
    err_m, err_s = rex.terminal_errors(p, system, targets, qs)
    robustness = rex.GAMMA - err_m
    worst = np.max(np.where((err_s >= rex.GAMMA) & (robustness > 0), robustness, 0.0))
    found = rs.falsify(p, system, budget=budget, method=method, seed=0)
    assert worst > 0.1 and found.value == pytest.approx(worst, rel=0.05) and found.executions <= budget
    target, q = rex.TARGET_RANGE[0] + 8.0 * found.best.point[0], 0.1 + 99.9 * found.best.point[1]
    (m,), (s,) = rex.terminal_errors(p, system, [target], [q])
    assert rex.GAMMA - m[0] == pytest.approx(found.value, abs=1e-9) and s[0] >= rex.GAMMA


def test_the_paper_s_running_example_has_no_violating_pair_and_the_search_invents_none():
    """With the paper's S (B = [1, 0]) no (x1*, q) pair on the dense grid keeps the model in the ball while S
    leaves it, and a study with falsification reports d^f = 0 with its budget (``--falsify`` on the case)."""
    p = rex.running_example_problem()
    err_m, err_s = rex.terminal_errors(p, SYSTEM, np.linspace(-4, 4, 801), np.linspace(0.1, 100, 400))
    assert not np.any((err_s >= rex.GAMMA) & (err_m < rex.GAMMA))
    result = rs.run_study(rex.running_example_study(n_targets=161, n_q=60), 200, rs.RunSettings(falsify=300))
    assert result["d_f"] == 0.0 and result.falsification.executions == 300 and result.falsification.violations == 0
    assert result.areas["E_spec_d_f"] == result.areas["E_spec_d_b"]
