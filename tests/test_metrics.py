import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import problem

import reachsafe as rs
from reachsafe import metrics
from reachsafe.cases import quadrotor as q

SYSTEM = q.VerticalQuadrotor(k=12.0)


def test_sample_count_matches_the_paper():
    assert rs.metrics.sample_count(0.01, 1e-6) == 2964
    assert rs.metrics.sample_count(0.1, 0.5) == 34
    assert rs.metrics.eps_for(2964, 1e-6) == pytest.approx(0.01, rel=1e-3)


@pytest.mark.parametrize("eps, beta, bad", [(0.0, 1e-6, "eps"), (1.0, 1e-6, "eps"), (0.01, 1.5, "beta"),
                                            (float("nan"), 1e-6, "eps"), (0.01, float("inf"), "beta")])
def test_bad_eps_beta(eps, beta, bad):
    with pytest.raises(rs.ReachsafeError, match=f"{bad} must"):
        rs.metrics.sample_count(eps, beta)


def test_samples_and_eps_are_exclusive():
    with pytest.raises(rs.ReachsafeError, match="either"):
        rs.Scenario(0.1, n=10)


def test_all_metrics_vanish_when_system_equals_model():
    p = problem(12.0)
    for settings in ({"distance": rs.metrics.SsmDistance()}, {"distance": rs.metrics.SsmDistance(feasible_only=True)},
                     {}, {"sampler": rs.metrics.RunningMaxSampler()}):
        est = rs.estimate(p, SYSTEM, size=300, **settings)
        assert est.value == 0.0, est.metric
    assert rs.estimate(p, SYSTEM, size=300).system_violations == 0


def test_conservative_abstraction_has_zero_spec_distance():
    est = rs.estimate(problem(10.8), SYSTEM, size=1000, seed=1)
    assert est.value == 0.0 and est.system_violations == 0 and est.witnesses == ()
    assert est.null_controllers > 0  # x0 outside the model's safe set


def test_optimistic_abstraction_has_positive_spec_distance_below_ssm():
    p = problem(13.2)
    d_b = rs.estimate(p, SYSTEM, size=1000, seed=1)
    d_a2 = rs.estimate(p, SYSTEM, distance=rs.metrics.SsmDistance(feasible_only=True), size=1000, seed=1)
    assert 0.1 < d_b.value < d_a2.value
    assert d_b.system_violations == len(d_b.witnesses) > 0
    top = d_b.witnesses[0]
    assert top.distance == d_b.value and top.violation_time >= 0 and top.model_robustness == top.distance
    # every witness is a violation with 0 < d_i = robustness of the model trajectory
    assert all(0 < w.distance == w.model_robustness for w in d_b.witnesses)


def test_ssm_matches_the_paper_order_of_magnitude():
    """i.i.d. uniform controls: |dz| grows like dk E[u] t^2 / 2 = 1.2 * 0.5 / 2 = 0.3 m after 1 s."""
    est = rs.estimate(problem(13.2), SYSTEM, distance=rs.metrics.SsmDistance(), size=500)
    assert 0.28 < est.value < 0.4


def test_python_oracle_gives_the_same_estimate_as_the_vectorised_system():
    p = problem(13.2)
    vectorised = rs.estimate(p, SYSTEM, size=60, seed=4)
    looped = rs.estimate(p, q.PythonQuadrotor(12.0), size=60, seed=4)
    threaded = rs.estimate(p, rs.oracles.CallableOracle(q.PythonQuadrotor(12.0), workers=2), size=60, seed=4)
    assert vectorised.system_violations > 0
    for other in (looped, threaded):
        assert other.value == vectorised.value
        np.testing.assert_array_equal(other.distances, vectorised.distances)
        assert [w.index for w in other.witnesses] == [w.index for w in vectorised.witnesses]
    ssm_vectorised = rs.estimate(p, SYSTEM, distance=rs.metrics.SsmDistance(), size=60, seed=4)
    ssm_looped = rs.estimate(p, q.PythonQuadrotor(12.0), distance=rs.metrics.SsmDistance(), size=60, seed=4)
    np.testing.assert_allclose(ssm_looped.distances, ssm_vectorised.distances, rtol=0, atol=1e-12)


def test_samples_do_not_depend_on_n():
    p = problem(13.2)
    small, large = rs.estimate(p, SYSTEM, size=100, seed=9), rs.estimate(p, SYSTEM, size=300, seed=9)
    np.testing.assert_array_equal(small.distances, large.distances[:100])


def test_failed_oracle_calls_are_counted_and_never_safe():
    simulate = q.PythonQuadrotor(12.0)
    calls = {"n": 0}

    def flaky(x0, policy, horizon):
        calls["n"] += 1
        if calls["n"] % 3 == 0:
            raise RuntimeError("simulator crashed")
        if calls["n"] % 3 == 1:
            return np.full((horizon + 1, 1), np.nan)
        return simulate(x0, policy, horizon)

    p = problem(12.0)
    est = rs.estimate(p, flaky, size=30, seed=2)
    accepted = 30 - est.null_controllers
    assert est.oracle_failures == est.system_violations > 0
    assert est.oracle_failures >= accepted * 2 // 3 - 1
    assert est.value > 0  # unknown outcomes count as violations: the model's robustness becomes the distance
    assert any("RuntimeError: simulator crashed" in m for m in est.failure_messages)
    assert all(w.oracle_failure is not None for w in est.witnesses)
    ssm = rs.estimate(p, flaky, distance=rs.metrics.SsmDistance(), size=30, seed=2)
    assert ssm.value == np.inf


def test_wrong_oracle_output_shape_is_a_failure():
    """A wrong output shape on some samples is their failure (a violation); on every one of the first samples
    it is the wrapper's bug, and the run stops."""
    def sometimes(x0, policy, horizon):
        return np.zeros(3) if x0[0] > 2.0 else q.PythonQuadrotor(12.0)(x0, policy, horizon)
    est = rs.estimate(problem(12.0), sometimes, size=40, seed=0)
    draws = rs.sampling.draw(problem(12.0), 0, np.arange(40))
    executed = np.asarray(draws.accepted)
    assert est.oracle_failures == np.count_nonzero((np.asarray(draws.envs.x0)[:, 0] > 2.0) & executed) > 0
    assert all("shape" in m for m in est.failure_messages)
    with pytest.raises(rs.errors.HarnessError, match="returned shape"):
        rs.estimate(problem(12.0), lambda x0, policy, horizon: np.zeros(3), size=5, seed=0)


def test_informative_variant_is_independent_of_block_size():
    p = problem(13.2)
    reference = rs.estimate(p, SYSTEM, sampler=rs.metrics.RunningMaxSampler(), size=400, seed=3)
    small_blocks = rs.estimate(p, SYSTEM, sampler=rs.metrics.RunningMaxSampler(block=7), size=400, seed=3)
    assert small_blocks.metric == reference.metric == "spec_informative"
    np.testing.assert_array_equal(reference.distances, small_blocks.distances)
    # each violation raises the running max, so violating distances increase with the sample index
    violating = [w for w in sorted(reference.witnesses, key=lambda w: w.index)]
    assert len(violating) > 1
    assert all(a.distance < b.distance for a, b in zip(violating, violating[1:]))
    assert reference.value >= rs.estimate(p, SYSTEM, size=400, seed=3).value


def test_exceedance_of_fresh_samples_is_within_eps():
    p = problem(13.2)
    est = rs.estimate(p, SYSTEM, size=600, seed=0)
    assert rs.metrics.exceedance(p, SYSTEM, est.value, n=600, seed=1) <= est.eps
    assert rs.metrics.exceedance(p, SYSTEM, 0.0, n=600, seed=1) > 0.1


def test_replay_reproduces_a_witness():
    p = problem(13.2)
    est = rs.estimate(p, SYSTEM, size=200, seed=0)
    w = est.witnesses[0]
    y_model, y_system, accepted = metrics.replay(p, SYSTEM, est, w.index)
    assert accepted and np.min(y_system) <= 0.5 and np.min(y_model) - 0.5 == pytest.approx(w.distance)


@dataclasses.dataclass(frozen=True)
class TerminalSpec(rs.metrics.Distance):
    """SPEC on the terminal step only: the model's terminal robustness where the system ends unsafe."""

    name = "terminal_spec"

    def __call__(self, spec, y_model, y_system):
        end = spec.horizon
        return jnp.where(spec.margin(y_system[-1], end) >= 0, 0.0, spec.margin(y_model[-1], end))


def test_estimate_composes_a_distance_of_ones_own_checked_by_brute_force():
    """A new distance plugged into ``estimate`` scores every sample as a loop over replays says it should."""
    p = problem(13.2)
    est = rs.estimate(p, SYSTEM, distance=TerminalSpec(), size=40, seed=5)
    assert est.metric == "terminal_spec" and est.n_samples == 40
    by_hand = []
    for i in range(40):
        y_model, y_system, accepted = metrics.replay(p, SYSTEM, est, i)
        spec = p.environments.spec
        unsafe = not float(spec.margin(jnp.asarray(y_system[-1]), q.HORIZON)) >= 0
        by_hand.append(float(spec.margin(jnp.asarray(y_model[-1]), q.HORIZON)) if accepted and unsafe else 0.0)
    np.testing.assert_array_equal(est.distances, by_hand)
    assert est.value == max(by_hand) > 0


def test_estimate_reports_per_sample_masks_and_the_size_it_was_given():
    p = problem(13.2)
    est = rs.estimate(p, SYSTEM, size=rs.Scenario(n=300, beta=1e-3), seed=1)
    assert (est.n_samples, est.beta) == (300, 1e-3) and est.eps == pytest.approx(rs.metrics.eps_for(300, 1e-3))
    assert est.accepted.shape == est.violating.shape == est.failed.shape == (300,)
    assert np.count_nonzero(est.violating) == est.system_violations > 0
    assert np.count_nonzero(~est.accepted) == est.null_controllers and not est.failed.any()
    assert sorted(w.index for w in est.witnesses) == np.flatnonzero(est.violating).tolist()
    assert np.all(est.distances[~est.violating] == 0.0) and np.all(est.distances[est.violating] > 0)
    assert est.filter_overrides > 0  # asked of the controller scheme (a safety filter), not of the metric
    same = rs.estimate(p, SYSTEM, size=rs.Scenario(n=300, beta=1e-3), seed=1)
    np.testing.assert_array_equal(same.distances, est.distances)
    assert rs.Scenario(eps=0.01, beta=1e-6).n == 2964


def test_estimate_refuses_a_running_max_over_the_controller_class_and_a_bad_size():
    with pytest.raises(rs.ReachsafeError, match="running max"):
        rs.estimate(problem(13.2), SYSTEM, distance=rs.metrics.SsmDistance(), sampler=rs.metrics.RunningMaxSampler(),
                    size=10)
    with pytest.raises(rs.ReachsafeError, match="size must be"):
        rs.estimate(problem(13.2), SYSTEM, size=10.5)
    with pytest.raises(rs.ReachsafeError, match="block must be a positive integer, got 0"):
        rs.metrics.RunningMaxSampler(block=0)
    with pytest.raises(rs.ReachsafeError, match="must be a reachsafe Distance"):
        rs.estimate(problem(13.2), SYSTEM, distance="spec", size=10)
    with pytest.raises(rs.ReachsafeError, match="sampler must be"):
        rs.estimate(problem(13.2), SYSTEM, sampler="iid", size=10)


@dataclasses.dataclass(frozen=True)
class Undefined(rs.metrics.Distance):
    name = "undefined"

    def __call__(self, spec, y_model, y_system):
        return jnp.nan


def test_a_nan_distance_is_refused_never_read_as_small():
    with pytest.raises(rs.ReachsafeError, match="'undefined' is NaN for .* sample"):
        rs.estimate(problem(13.2), SYSTEM, distance=Undefined(), size=10)
