"""Black-box systems on executors: the same numbers on every path, checkpoints that resume, and failures of
every kind (timeouts, dead workers) recorded, never safe."""

import dataclasses
import multiprocessing
import os
import pickle
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import problem
from flax import struct

import reachsafe as rs
from reachsafe.cases import quadrotor as q

N, SEED = 40, 4
HANG_BELOW, KILL_ABOVE = 0.55, 2.47
"""Altitudes of x0 below which a misbehaving system hangs and above which it kills its worker: one sample each of
the draw of ``SEED`` (every failure costs a new process pool)."""


@pytest.fixture(scope="module")
def reference():
    return rs.estimate(problem(13.2), q.VerticalQuadrotor(k=12.0), size=N, seed=SEED)


def assert_same(estimate, reference):
    assert estimate.system_violations == reference.system_violations > 0
    np.testing.assert_array_equal(estimate.distances, reference.distances)
    assert [w.index for w in estimate.witnesses] == [w.index for w in reference.witnesses]


@pytest.mark.parametrize("make", [lambda: None, lambda: rs.Workers.threads(1), lambda: rs.Workers.threads(4),
                                  lambda: rs.Workers.processes(2)], ids=["inline", "1-thread", "4-threads",
                                                                         "2-processes"])
def test_same_estimate_on_every_executor(make, reference):
    workers = make()
    try:
        estimate = rs.estimate(problem(13.2), rs.oracles.CallableOracle(q.PythonQuadrotor(12.0), executor=workers),
                               size=N, seed=SEED)
    finally:
        if workers is not None:
            workers.close()
    assert_same(estimate, reference)


def test_same_estimate_on_a_dask_cluster(reference):
    with rs.Workers.local_cluster(2) as workers:
        estimate = rs.estimate(problem(13.2), rs.oracles.CallableOracle(q.PythonQuadrotor(12.0), executor=workers),
                               size=N, seed=SEED)
        plain = rs.estimate(problem(13.2), rs.oracles.CallableOracle(q.PythonQuadrotor(12.0),
                                                                     executor=workers.executor), size=N, seed=SEED)
    assert_same(estimate, reference)
    assert_same(plain, reference)  # any concurrent.futures.Executor works, Dask's own included


def test_policy_pickles_and_acts_alike(reference):
    draws = rs.sampling.draw(problem(13.2), SEED, np.arange(3))
    batch_params = jax.tree_util.tree_map(lambda leaf: np.asarray(leaf[1]), draws.params)
    policy = rs.oracles.Policy(problem(13.2).candidates, batch_params, 0.0)
    clone = pickle.loads(pickle.dumps(policy))
    x = np.array([1.0, -2.5])
    np.testing.assert_array_equal(policy(x, 7), clone(x, 7))


@dataclasses.dataclass(frozen=True)
class Interrupting:
    """Raises KeyboardInterrupt (as Ctrl-C would) on its ``after``-th call; the same system whatever ``after``
    (fields with compare=False are not part of a dataclass's value, nor of a checkpoint's identity)."""

    after: int = dataclasses.field(compare=False)
    calls: list = dataclasses.field(default_factory=list, compare=False)

    def __call__(self, x0, policy, horizon):
        self.calls.append(1)
        if len(self.calls) == self.after:
            raise KeyboardInterrupt
        return q.PythonQuadrotor(12.0)(x0, policy, horizon)


def test_interrupted_run_resumes_to_the_identical_result(tmp_path, reference):
    settings = {"case": "test", "n": N}
    interrupting = Interrupting(after=16)
    with pytest.raises(KeyboardInterrupt):
        rs.estimate(problem(13.2), interrupting, size=N, seed=SEED,
                    checkpoint=rs.checkpoint.Checkpoint(tmp_path / "spec.jsonl", settings))
    checkpoint = rs.checkpoint.Checkpoint(tmp_path / "spec.jsonl", settings)
    assert len(checkpoint) == 15
    counting = Interrupting(after=-1)
    resumed = rs.estimate(problem(13.2), counting, size=N, seed=SEED, checkpoint=checkpoint)
    assert_same(resumed, reference)
    assert len(counting.calls) == N - resumed.null_controllers - 15  # finished samples were not run again
    record = rs.checkpoint.Checkpoint(tmp_path / "spec.jsonl", settings).records[(0, 0.0)]
    assert set(record) >= {"index", "x0", "seed", "failure", "outputs"}
    with pytest.raises(rs.ReachsafeError, match="other settings"):
        rs.checkpoint.Checkpoint(tmp_path / "spec.jsonl", {**settings, "n": N + 1})


def test_a_line_cut_short_by_a_crash_is_run_again(tmp_path, reference):
    path = tmp_path / "spec.jsonl"
    rs.estimate(problem(13.2), q.PythonQuadrotor(12.0), size=N, seed=SEED,
                checkpoint=rs.checkpoint.Checkpoint(path, {}))
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-1] + [lines[-1][:20]]) + "\n")
    checkpoint = rs.checkpoint.Checkpoint(path, {})
    assert len(checkpoint) == len(lines) - 2
    assert_same(rs.estimate(problem(13.2), q.PythonQuadrotor(12.0), size=N, seed=SEED, checkpoint=checkpoint),
                reference)


@dataclasses.dataclass(frozen=True)
class Misbehaving:
    """Hangs on x0 with z < HANG_BELOW and kills its worker process on x0 with z > KILL_ABOVE; otherwise the
    quadrotor."""

    def __call__(self, x0, policy, horizon):
        if x0[0] < HANG_BELOW:
            time.sleep(30)
        if x0[0] > KILL_ABOVE:
            os._exit(3)
        return q.PythonQuadrotor(12.0)(x0, policy, horizon)


def test_hung_calls_and_dead_workers_are_recorded_failures(reference):
    with rs.Workers.processes(2) as workers:
        estimate = rs.estimate(problem(13.2), rs.oracles.CallableOracle(Misbehaving(), executor=workers,
                                                                     sample_timeout=5.0, chunk=4), size=N, seed=SEED)
    x0 = np.asarray(rs.sampling.draw(problem(13.2), SEED, np.arange(N)).envs.x0)
    accepted = reference.distances > 0
    hung, killed = (x0[:, 0] < HANG_BELOW), (x0[:, 0] > KILL_ABOVE)
    assert hung.sum() == killed.sum() == 1
    messages = " ".join(estimate.failure_messages)
    assert estimate.oracle_failures >= 2 and "did not return within 5 s" in messages and "failed twice" in messages
    normal = ~hung & ~killed
    np.testing.assert_array_equal(estimate.distances[normal], reference.distances[normal])
    # a failure is a violation: its distance is the model's robustness, never below the true one
    assert np.all(estimate.distances[~normal] >= reference.distances[~normal])
    assert accepted.any()


@struct.dataclass
class SlowToCompile(rs.ControlScheme):
    """``inner``'s controllers, whose first call in a worker process takes 8 s more: ``control`` sleeps while it
    is traced there (once per process), as a large controller's compilation does on a loaded machine."""

    inner: rs.ControlScheme

    def draw(self, key, env, d):
        return self.inner.draw(key, env, d)

    def control(self, params, x, t, d):
        if multiprocessing.parent_process() is not None:
            time.sleep(8.0)  # at trace time only
        return self.inner.control(params, x, t, d)

    def available(self, env, d):
        return self.inner.available(env, d)


def test_a_sample_timeout_does_not_count_the_controllers_compilation(reference):
    """The controller is compiled before a sample's clock starts: a 5-s timeout with a controller that takes 8 s
    to compile fails no sample (each worker's first sample would time out if its clock counted reachsafe's
    compilation), and every result is the reference's. The margins are wide: a sample of this quadrotor takes
    milliseconds, well below the timeout however loaded the machine."""
    base = problem(13.2)
    slow = dataclasses.replace(base, scheme=SlowToCompile(base.scheme), feasible_scheme=SlowToCompile(base.candidates))
    with rs.Workers.processes(2) as workers:
        estimate = rs.estimate(slow, rs.oracles.CallableOracle(q.PythonQuadrotor(12.0), executor=workers,
                                                            sample_timeout=5.0), size=N, seed=SEED)
    assert estimate.oracle_failures == 0, estimate.failure_messages
    assert_same(estimate, reference)


@dataclasses.dataclass(frozen=True)
class Hanging:
    """Writes its process id to ``folder`` and hangs (forever) on x0 with z < HANG_BELOW; otherwise the quadrotor."""

    folder: str

    def __call__(self, x0, policy, horizon):
        if x0[0] < HANG_BELOW:
            (Path(self.folder) / f"{os.getpid()}-{time.monotonic_ns()}").write_text("")
            while True:
                time.sleep(0.05)
        return q.PythonQuadrotor(12.0)(x0, policy, horizon)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_hung_sample_ends_its_worker_process(tmp_path, reference):
    """A timed-out sample in a worker process is not left running in an abandoned thread for the rest of the
    run: its process ends itself at its next task (the pool is replaced, that task's samples run again), and
    the other samples' results are unchanged."""
    with rs.Workers.processes(2) as workers:
        oracle = rs.oracles.CallableOracle(Hanging(str(tmp_path)), executor=workers, sample_timeout=3.0, chunk=4)
        estimate = rs.estimate(problem(13.2), oracle, size=N, seed=SEED)
        hung = {int(p.name.split("-")[0]) for p in tmp_path.iterdir()}
        again = rs.estimate(problem(13.2), rs.oracles.CallableOracle(q.PythonQuadrotor(12.0),
                                                                                  executor=workers,
                                                                  chunk=1), size=8, seed=SEED)  # more tasks
        np.testing.assert_array_equal(again.distances, reference.distances[:8])
        assert hung and not any(_alive(pid) for pid in hung)
    x0 = np.asarray(rs.sampling.draw(problem(13.2), SEED, np.arange(N)).envs.x0)
    normal = x0[:, 0] >= HANG_BELOW
    np.testing.assert_array_equal(estimate.distances[normal], reference.distances[normal])
    assert "did not return within 3 s" in " ".join(estimate.failure_messages)


@struct.dataclass
class WindyStarts(rs.sampling.EnvironmentDistribution):
    """x0 ~ U(X0) and a wind acceleration ~ U[-2, 0] that only the system sees."""

    inner: rs.UniformInitialStates

    def sample(self, key):
        env = self.inner.sample(jax.random.fold_in(key, 0))
        wind = jax.random.uniform(jax.random.fold_in(key, 1), minval=-2.0, maxval=0.0)
        return env.replace(params={"wind": wind})


@dataclasses.dataclass(frozen=True)
class WindyQuadrotor:
    def __call__(self, x0, policy, horizon, *, wind):
        return q.PythonQuadrotor(12.0, g=-9.8 + float(wind))(x0, policy, horizon)


def test_scenario_parameters_reach_the_system_and_the_witnesses(tmp_path):
    base = problem(12.0)
    windy = dataclasses.replace(base, environments=WindyStarts(base.environments))
    path = tmp_path / "spec.jsonl"
    estimate = rs.estimate(windy, WindyQuadrotor(), size=60, seed=1, checkpoint=rs.checkpoint.Checkpoint(path, {}))
    assert estimate.system_violations > 0  # the model (no wind) is safe; pushed down, the system is not
    assert all(-2.0 <= w.scenario["wind"] <= 0.0 for w in estimate.witnesses)
    record = next(iter(rs.checkpoint.Checkpoint(path, {}).records.values()))
    assert -2.0 <= record["scenario"]["wind"] <= 0.0
    calm = rs.estimate(base, q.PythonQuadrotor(12.0), size=60, seed=1)
    assert calm.system_violations == 0


def test_library_modules_never_import_a_case_study():
    """The architecture in one invariant: reachsafe/ (but cases/ and the command line) is a library that knows
    no case study."""
    import ast
    from conftest import ROOT
    offenders = []
    for path in sorted((ROOT / "reachsafe").rglob("*.py")):
        relative = path.relative_to(ROOT / "reachsafe").as_posix()
        if relative.startswith("cases/") or relative in ("cli.py", "__main__.py"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{relative}: {n}" for n in names if n.startswith("reachsafe.cases")]
    assert offenders == []


def test_no_two_modules_import_each_other():
    """Dependencies point one way: no module imports a module that imports it back (a package importing its own
    submodules is not a cycle; a submodule importing its package is)."""
    import ast
    from conftest import ROOT
    modules = {}
    for path in (ROOT / "reachsafe").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    imported = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = package.split(".")[:len(package.split(".")) - max(node.level - 1, 0)] if node.level else []
                module = ".".join(base + ([node.module] if node.module else []))
                found |= {module, *(f"{module}.{a.name}" for a in node.names)}
            elif isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
        imported[name] = {m for m in found if m in modules and m != name}
    mutual = sorted(f"{a} <-> {b}" for a in imported for b in imported[a] if a < b and a in imported[b])
    assert mutual == []


def test_bad_executor_and_timeout_are_rejected():
    with pytest.raises(rs.ReachsafeError, match="concurrent.futures.Executor"):
        rs.estimate(problem(12.0), rs.oracles.CallableOracle(q.PythonQuadrotor(), executor="four"), size=3)
    with pytest.raises(rs.ReachsafeError, match="sample timeout must be positive"):
        rs.oracles.CallableOracle(q.PythonQuadrotor(), sample_timeout=0)
    with pytest.raises(rs.ReachsafeError, match="number of workers"):
        rs.Workers.make(workers=0)




@dataclasses.dataclass(frozen=True)
class CountingSimulator(rs.Simulator):
    """Records every ``open`` (per-worker state) in ``opened``."""

    opened: list = dataclasses.field(default_factory=list, compare=False, hash=False)

    def open(self):
        self.opened.append(1)
        return q.PythonQuadrotor(12.0)

    def run(self, state, x0, policy, horizon):
        return state(x0, policy, horizon)


def test_worker_state_is_opened_once_per_worker(reference):
    simulator = CountingSimulator()
    with rs.Workers.threads(2) as workers:
        estimate = rs.estimate(problem(13.2), rs.oracles.CallableOracle(simulator, executor=workers), size=N, seed=SEED)
    assert_same(estimate, reference)
    assert 1 <= len(simulator.opened) <= 2


def _gusty(gust):
    def system(x0, policy, horizon):
        return q.PythonQuadrotor(12.0 - gust)(x0, policy, horizon)
    return system


@pytest.mark.parametrize("first, then, named", [
    (lambda: (problem(13.2), q.PythonQuadrotor(12.0)), lambda: (problem(13.2), q.PythonQuadrotor(11.0)), "system"),
    (lambda: (problem(13.2), _gusty(0.0)), lambda: (problem(13.2), _gusty(0.5)), "system"),
    (lambda: (problem(13.2), q.PythonQuadrotor(12.0)), lambda: (problem(12.0), q.PythonQuadrotor(12.0)), "model"),
], ids=["system parameter", "closure value", "model"])
def test_a_checkpoint_resumes_only_what_it_was_made_for(tmp_path, first, then, named):
    """The checkpoint's header holds the digest of the model, spec, environments, controllers, system and
    reachsafe: a rerun with the same settings dict but another system or model is refused, naming the part
    (x0 alone, the old check, depends only on the seed and the environment distribution)."""
    path = tmp_path / "spec.jsonl"
    rs.estimate(*first(), size=20, seed=SEED, checkpoint=rs.checkpoint.Checkpoint(path, {}))
    again = rs.checkpoint.Checkpoint(path, {})
    assert len(again) > 0
    rs.estimate(*first(), size=20, seed=SEED, checkpoint=again)  # the same run resumes
    with pytest.raises(rs.ReachsafeError, match=f"was made for another .*{named}"):
        rs.estimate(*then(), size=20, seed=SEED, checkpoint=rs.checkpoint.Checkpoint(path, {}))


def test_fingerprints_see_values_not_names():
    from reachsafe.fingerprint import fingerprint
    assert fingerprint(_gusty(0.5)) == fingerprint(_gusty(0.5)) != fingerprint(_gusty(0.25))
    assert fingerprint(q.PythonQuadrotor(12.0)) == fingerprint(q.PythonQuadrotor(12.0))
    assert fingerprint(np.arange(3.0)) != fingerprint(np.arange(3.0) + 1e-12)
    assert fingerprint(Interrupting(after=3)) == fingerprint(Interrupting(after=9))  # compare=False fields


def _system_class(gain):
    def simulate(self, x0, controls):
        return x0 + gain * controls.sum()
    return type("EditedSystem", (), {"__module__": __name__, "simulate": simulate, "version": 1})


def test_a_users_class_is_known_by_its_code_an_installed_one_by_its_version():
    """Two user classes with one name whose methods differ (a method edited between two runs) are different
    systems; an installed package's class counts by the package's version, not by walking its code, and its
    functions by their own code (two lambdas of one module are two functions)."""
    from reachsafe.fingerprint import describe, fingerprint
    assert fingerprint(_system_class(1.0)()) == fingerprint(_system_class(1.0)())
    assert fingerprint(_system_class(1.0)()) != fingerprint(_system_class(2.0)())
    from reachsafe.cases.quadrotor.greybox import CATALOG
    terms = [CATALOG[name].term for name in ("gravity_bias", "quadratic_drag")]  # two lambdas of one module
    assert describe(terms[0]) != describe(terms[1]) and describe(terms[0], local=True) != describe(terms[1], local=True)
    library = describe(np.random.Generator)
    assert library[:3] == ["type", "numpy.random._generator", "Generator"] and "numpy" in library[3][0][1]


def test_a_checkpoint_of_an_older_format_is_refused(tmp_path):
    path = tmp_path / "spec.jsonl"
    path.write_text('{"reachsafe_checkpoint": 1, "settings": {}}\n')
    with pytest.raises(rs.ReachsafeError, match="written by another version of reachsafe"):
        rs.checkpoint.Checkpoint(path, {})
