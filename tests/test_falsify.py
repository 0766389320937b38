"""Falsification (reachsafe.falsify): an active search for the worst (environment, controller) pair."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import problem

import reachsafe as rs
from reachsafe.cases import quadrotor as q
from reachsafe.falsification import Tightened, witness_points

SYSTEM = q.VerticalQuadrotor(k=12.0)


def replayed(p: rs.Problem, witness):
    """The witness's pair run again from its parameters on the model and on the JAX system: (model outputs,
    system outputs)."""
    inner, level = witness.params
    params = (jnp.asarray(inner), jnp.asarray(level))
    scheme = Tightened(p.candidates)

    def run(system):
        xs, _ = rs.systems.rollout(system, lambda x, t: scheme.control(params, x, t, 0.0), jnp.asarray(witness.x0),
                           p.horizon)
        return np.asarray(jax.vmap(system.output)(xs))
    return run(p.model), run(SYSTEM)


@pytest.mark.parametrize("method", ["cma", "cross_entropy"])
def test_the_search_finds_pairs_far_worse_than_the_sampled_estimate(method):
    """Optimistic quadrotor (model k = 13.2, system 12): SPEC's d^b from 300 samples is about 0.19 (0.266 at
    N = 2964), the running max 0.449; by the closed form about 0.5 is needed for E_spec(d) to contain only
    safe states. With 600 executions both searches pass 0.4, and the witness is real: its pair run again keeps
    the model d^f-robustly safe while the system violates the spec."""
    p = problem(13.2)
    d_b = rs.estimate(p, SYSTEM, size=300, seed=1)
    found = rs.falsify(p, SYSTEM, budget=600, method=method, seed=0, starts=witness_points(p, d_b, 3))
    assert found.value > 0.4 > d_b.value
    assert found.executions == 600 and found.violations > 0
    assert [t["d_f"] for t in found.trace] == sorted(t["d_f"] for t in found.trace)  # the best never falls
    assert found.value <= p.candidates.largest_tightening()  # no pair keeps a larger margin on the model
    model, system = replayed(p, found.best)
    spec = q.quadrotor_spec()
    assert float(spec.robustness(model)) == pytest.approx(found.value, abs=1e-9)
    assert float(spec.robustness(system)) < 0 and found.best.violation_time >= 0
    np.testing.assert_allclose(system, np.asarray(found.best.system_outputs), atol=1e-9)


@pytest.mark.parametrize("k_model", [12.0, 10.8], ids=["system equals model", "conservative model"])
def test_no_violation_is_found_where_none_exists(k_model):
    """Where the model's safe controllers are safe on the system (the same dynamics, or a model with less
    thrust than the system: whatever keeps it safe keeps the stronger system safe) d^f is 0, and the best
    pair reported is the one that came closest to violating."""
    found = rs.falsify(problem(k_model), SYSTEM, budget=200, seed=3)
    assert found.value == 0.0 and found.violations == 0
    assert found.best is not None and found.best.distance == 0.0 and found.best.system_robustness >= 0


def test_the_same_seed_gives_the_same_search_on_every_execution_path():
    """The vectorised JAX system, a plain Python simulator of the same dynamics looped one sample at a time, and
    the same on two threads: the same candidates, the same d^f and witness. The user's NumPy global generator
    is untouched (CMA-ES draws from it)."""
    p = problem(13.2)
    np.random.seed(5)
    before = np.random.get_state()[1].copy()
    vectorised = rs.falsify(p, SYSTEM, budget=60, seed=11, population=12)
    assert np.array_equal(np.random.get_state()[1], before)
    for system in (q.PythonQuadrotor(12.0), rs.oracles.CallableOracle(q.PythonQuadrotor(12.0), workers=2)):
        looped = rs.falsify(p, system, budget=60, seed=11, population=12)
        assert looped.value == pytest.approx(vectorised.value, abs=1e-9)
        assert looped.best.point == pytest.approx(vectorised.best.point, abs=1e-12)
        assert [t["executions"] for t in looped.trace] == [t["executions"] for t in vectorised.trace]


def test_a_search_on_worker_processes_after_an_estimate_gives_the_same_result():
    """Worker processes first build the model's cached dynamics inside a traced controller call (the estimate);
    the search's controllers trace anew on the same workers. That once leaked the first trace's arrays
    (UnexpectedTracerError in every worker, the run stopped); now the same d^f as in this process."""
    p = problem(13.2)
    here = rs.falsify(p, q.PythonQuadrotor(12.0), budget=20, seed=3)
    with rs.Workers.processes(2) as workers:
        oracle = rs.oracles.CallableOracle(q.PythonQuadrotor(12.0), executor=workers)
        assert rs.estimate(p, oracle, size=20, seed=0).oracle_failures == 0
        found = rs.falsify(p, oracle, budget=20, seed=3)
    assert found.oracle_failures == 0 and found.executions == here.executions
    assert found.value == pytest.approx(here.value, abs=1e-9)


def test_an_interrupted_search_resumes_from_its_checkpoint(tmp_path):
    """Every execution is checkpointed (one line each): a second search with the same settings runs nothing
    again (the file is unchanged) and gives the same result; another search is refused."""
    p, simulate = problem(13.2), q.PythonQuadrotor(12.0)
    path, settings = tmp_path / "f.jsonl", {"study": "falsify-test"}
    first = rs.falsify(p, simulate, budget=24, seed=2, population=8, checkpoint=rs.checkpoint.Checkpoint(path,
                                                                                                         settings))
    written = path.read_bytes()
    assert first.executions == 24 and len(written.splitlines()) == 1 + 24
    again = rs.falsify(p, simulate, budget=24, seed=2, population=8, checkpoint=rs.checkpoint.Checkpoint(path,
                                                                                                         settings))
    assert path.read_bytes() == written
    assert again.value == first.value and again.best.point == first.best.point
    with pytest.raises(rs.ReachsafeError, match="another search"):
        rs.falsify(p, simulate, budget=24, seed=3, population=8, checkpoint=rs.checkpoint.Checkpoint(path, settings))


def test_a_failed_execution_counts_as_a_violation_never_as_safe():
    """A simulator that crashes on every other call, on a system equal to the model (so no run that finishes
    violates): the crashes are violations at the model's robustness, and d^f is not 0."""
    simulate, calls = q.PythonQuadrotor(12.0), []

    def flaky(x0, policy, horizon):
        calls.append(1)
        if len(calls) % 2 == 0:
            raise RuntimeError("simulator crashed")
        return simulate(x0, policy, horizon)
    found = rs.falsify(problem(12.0), flaky, budget=16, seed=0, population=8)
    assert found.oracle_failures == found.violations == 8
    assert found.value > 0 and "simulator crashed" in found.best.oracle_failure


@pytest.mark.parametrize("kwargs, message", [
    (dict(budget=0), "falsification budget"), (dict(budget=10, method="bayes"), "unknown falsification method"),
    (dict(budget=10, knots=0), "knots must be"), (dict(budget=10, d=float("nan")), "d must be a finite number"),
    (dict(budget=10, d=-0.1), "tightening d must be >= 0"),
    (dict(budget=10, starts=np.full((1, 13), 2.0)), "unit cube"),
])
def test_bad_settings_are_refused(kwargs, message):
    with pytest.raises(rs.ReachsafeError, match=message):
        rs.falsify(problem(13.2), SYSTEM, **kwargs)


def test_a_problem_without_a_search_space_is_refused_naming_it():
    class Drawn(rs.sampling.EnvironmentDistribution):
        def sample(self, key):
            raise AssertionError("not drawn")
    p = problem(13.2)
    other = rs.Problem(model=p.model, environments=Drawn(), scheme=p.scheme, feasible_scheme=p.feasible_scheme,
                       horizon=p.horizon)
    with pytest.raises(rs.ReachsafeError, match="environment distribution Drawn has no search space"):
        rs.falsify(other, SYSTEM, budget=10)
