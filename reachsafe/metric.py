"""Estimators of the simulation metrics by scenario optimisation (paper, Sections 5 and 6).

- ``estimate_ssm``: the standard simulation metric d^a (eq. ``sim_metric:naive``), the max over sampled
  (e, u) of the sup-norm output distance, u drawn from Pi; with ``feasible_only`` it is d^a2 (u from U_phi(e)).
- ``estimate_spec``: SPEC d^b by Algorithm 1 (eq. ``sim_metric:proposed`` with ``dist_fn:proposed``).
- ``estimate_spec_informative``: the running-max variant described after Algorithm 1.

With N >= (2/eps)(ln(1/beta) + 1) samples (eq. ``num_samples``) Proposition 3 holds: with confidence
1 - beta, the probability of an (e, u) pair whose distance exceeds the estimate is at most eps. It is not a
worst-case bound: the estimate can sit below the true supremum.
"""

import dataclasses
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.checkpoint import Checkpoint
from reachsafe.controllers import FilteredNominal, Replay
from reachsafe.errors import ReachsafeError, check_positive_int, check_probability
from reachsafe.fingerprint import fingerprint, reachsafe_identity
from reachsafe.oracles import Batch, CallableOracle, OracleRun, as_oracle
from reachsafe.safety_filter import overrides as safety_filter_overrides
from reachsafe.sampling import Draws, Problem, draw
from reachsafe.spec import output_distance, spec_distance

EDGE_SHARE = 0.1
"""Share of safety-filter overrides caused by the grid's domain edge above which an estimate warns."""


class GridEdgeWarning(UserWarning):
    """Many safety-filter overrides came from the grid's domain edge rather than the spec."""


INFORMATIVE_BLOCK = 256
"""Samples drawn at once by the running-max variant; the result does not depend on it."""


MAX_SAMPLES = 1_000_000
"""Largest N accepted unless asked for explicitly (``allow_large``; ``--allow-large-n``): beyond it a typo in
eps (1e-30 for 1e-3) would ask for days of simulation or more memory than the machine has."""


def sample_count(eps, beta) -> int:
    """N(eps, beta) = ceil((2/eps)(ln(1/beta) + 1)) (paper, eq. ``num_samples``); 2964 for (0.01, 1e-6)."""
    eps, beta = check_probability("eps", eps), check_probability("beta", beta)
    n = (2.0 / eps) * (-math.log(beta) + 1.0)
    if not math.isfinite(n):
        raise ReachsafeError(f"eps {eps!r} and beta {beta!r} ask for more samples than can be counted")
    return math.ceil(n)


def eps_for(n: int, beta) -> float:
    """The violation level eps that N samples support at confidence 1 - beta (inverse of ``sample_count``);
    eps >= 1 means the N samples guarantee nothing."""
    beta = check_probability("beta", beta)
    return 2.0 * (-math.log(beta) + 1.0) / check_positive_int("number of samples", n)


@dataclasses.dataclass(frozen=True)
class Witness:
    """A sample that contributes to an estimate: where to look to see why the system fails.

    ``index`` with the estimate's ``seed`` and ``drawn_for`` (the tightening its controller was drawn for: 0
    except in the running-max variant) reproduces the sample (``reachsafe.sampling.draw``, ``replay``)."""

    index: int
    x0: tuple
    distance: float
    violation_time: int
    model_robustness: float
    oracle_failure: str | None = None
    scenario: dict = dataclasses.field(default_factory=dict)
    drawn_for: float = 0.0


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A metric estimate with its provenance.

    Attributes:
        metric: "ssm" (d^a), "ssm_feasible" (d^a2), "spec" (d^b) or "spec_informative".
        value: the estimate, max_i d_i (inf if an oracle failure leaves a sup-norm distance unknown).
        n_samples, eps, beta, seed: scenario size, its guarantee and the seed.
        distances: (N,) the d_i.
        null_controllers: samples that got the null controller (d_i = 0).
        rejections: controllers rejected on the model, in total; max_tries: most tries for one environment.
        system_violations: accepted samples whose system trajectory violates phi(e).
        oracle_failures: executions that failed (counted as violations); failure_messages: their reasons.
        witnesses: the samples behind the estimate, largest distance first.
        filter_overrides, edge_overrides: for safety-filtered controllers, the model steps where the filter
            overrode the nominal control, and those where it did so because the look-ahead left the grid.
        system_final: (N, n_y) the system's outputs at t = H (NaN where it was not executed or failed), to
            see what "safe" meant (a car that stopped in its lane satisfies a lane spec).
    """

    metric: str
    value: float
    n_samples: int
    eps: float
    beta: float
    seed: int
    distances: np.ndarray
    null_controllers: int
    rejections: int
    max_tries: int
    system_violations: int
    oracle_failures: int
    failure_messages: tuple
    witnesses: tuple
    filter_overrides: int = 0
    edge_overrides: int = 0
    system_final: np.ndarray | None = dataclasses.field(default=None, repr=False)

    def summary(self, max_witnesses: int = 50) -> dict:
        """JSON-ready description (witnesses truncated to ``max_witnesses``)."""
        return {
            "metric": self.metric, "value": self.value, "n_samples": self.n_samples, "eps": self.eps,
            "beta": self.beta, "seed": self.seed, "null_controllers": self.null_controllers,
            "rejections": self.rejections, "max_tries": self.max_tries,
            "system_violations": self.system_violations, "oracle_failures": self.oracle_failures,
            "failure_messages": list(self.failure_messages[:10]), "n_witnesses": len(self.witnesses),
            "filter_overrides": self.filter_overrides, "edge_overrides": self.edge_overrides,
            "witnesses": [dataclasses.asdict(w) for w in self.witnesses[:max_witnesses]],
        }


def scenario_size(n=None, eps=None, beta=None, allow_large: bool = False) -> tuple[int, float, float]:
    """(N, eps, beta) from either N alone (eps follows at beta, default 1e-6) or (eps, beta); N above
    ``MAX_SAMPLES`` is refused unless ``allow_large``."""
    if n is not None and eps is not None:
        raise ReachsafeError("give either the number of samples or eps (with beta), not both")
    beta = 1e-6 if beta is None else beta
    if n is not None:
        n, eps = check_positive_int("number of samples", n), eps_for(n, beta)
    else:
        eps = 0.01 if eps is None else eps
        n = sample_count(eps, beta)
    if n > MAX_SAMPLES and not allow_large:
        count = f"{n}" if n < 10 ** 12 else f"about {float(n):.1e}"
        raise ReachsafeError(f"{count} samples (eps {eps:g}, beta {beta:g}) exceed the limit of {MAX_SAMPLES}; ask "
                             "for them explicitly (allow_large, --allow-large-n) if you mean it")
    return n, float(eps), float(beta)


def guarantee_warnings(n: int, eps: float, beta: float) -> list[str]:
    """Sentences for a void (eps >= 1) or weak (eps > 0.1) guarantee of Proposition 3."""
    if eps >= 1:
        return [f"eps = {eps:.3g} >= 1: with N = {n} samples at beta = {beta:g} Proposition 3 guarantees nothing; "
                f"N >= {sample_count(0.1, beta)} gives eps = 0.1"]
    if eps > 0.1:
        return [f"eps = {eps:.3g}: with N = {n} samples the guarantee is weak (more than 10 % of (e, u) pairs may "
                "exceed the estimate)"]
    return []


@dataclasses.dataclass(frozen=True)
class Scores:
    """Per-sample scores of a batch (arrays of shape (N,)): the SPEC distance (eq. ``dist_fn:proposed``), the
    sup-norm output distance, whether the system satisfied phi(e), its first violation time and the model
    trajectory's robustness."""

    spec_distance: np.ndarray
    sup_distance: np.ndarray
    system_ok: np.ndarray
    violation_time: np.ndarray
    model_robustness: np.ndarray

    def take(self, k: int) -> "Scores":
        return Scores(*(getattr(self, f.name)[:k] for f in dataclasses.fields(self)))

    @staticmethod
    def concatenate(parts) -> "Scores":
        return Scores(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(Scores)))


@jax.jit
def _scores(envs, y_model, y_system):
    def one(env, ym, ys):
        return (spec_distance(env.spec, ym, ys), output_distance(ym, ys, env.spec.output_periods),
                env.spec.satisfied(ys), env.spec.first_violation(ys), env.spec.robustness(ym))
    return jax.vmap(one)(envs, y_model, y_system)


@jax.jit
def _score_one(spec, y_model, y_system):
    return spec_distance(spec, y_model, y_system), spec.satisfied(y_system)


@dataclasses.dataclass(frozen=True)
class Part:
    """One batch of executed samples: their indices, draws, system run and scores."""

    indices: np.ndarray
    draws: Draws
    run: OracleRun
    scores: Scores

    def take(self, k: int) -> "Part":
        draws = jax.tree_util.tree_map(lambda leaf: np.asarray(leaf)[:k] if np.ndim(leaf) else leaf, self.draws)
        run = dataclasses.replace(self.run, outputs=self.run.outputs[:k], failures=self.run.failures[:k])
        return Part(self.indices[:k], draws, run, self.scores.take(k))


def _execute(problem: Problem, oracle, seed, indices, d, feasible, checkpoint: Checkpoint | None = None) -> Part:
    """Draw samples ``indices``, run them on the system (skipping those a checkpoint has, bound to this run's
    ``run_identity`` by the public estimator that called it, once per run), and score them."""
    draws = draw(problem, seed, indices, d, feasible=feasible)
    if problem.feedback:
        scheme, params = (problem.candidates if feasible else problem.scheme), draws.params
    else:
        scheme, params = Replay(), draws.model_controls
    x0s = np.asarray(draws.envs.x0)
    scenarios = {k: np.asarray(v) for k, v in draws.envs.params.items()}
    batch = Batch(scheme, params, float(d), x0s, scenarios, np.asarray(indices), problem.model.periodic,
                  problem.horizon)
    n_outputs = draws.model_outputs.shape[-1]
    accepted = np.asarray(draws.accepted)
    todo, resumed = [], {}
    for i in np.flatnonzero(accepted):
        done = None if checkpoint is None else checkpoint.get(indices[i], d)
        if done is None:
            todo.append(int(i))
            continue
        outputs, failure, x0 = done
        if not np.array_equal(np.asarray(x0, dtype=float), x0s[i]):
            raise ReachsafeError(f"checkpoint {str(checkpoint.path)!r} holds sample {int(indices[i])} with another "
                                 "initial state: it was made with other settings; remove it to start again")
        resumed[int(i)] = (outputs, failure)

    on_result = None
    if checkpoint is not None:
        def on_result(i, outputs, failure):
            y_system = np.full(draws.model_outputs.shape[1:], np.nan) if outputs is None else outputs
            spec = jax.tree_util.tree_map(lambda leaf: leaf[i], draws.envs.spec)
            distance, ok = _score_one(spec, draws.model_outputs[i], jnp.asarray(y_system))
            checkpoint.append(index=indices[i], d=d, x0=x0s[i], scenario=batch.scenario(i), seed=seed,
                              outputs=outputs, failure=failure, distance=float(distance), violation=not bool(ok))

    run = oracle.run(batch, problem.horizon, n_outputs, todo, on_result)
    if resumed:
        outputs, failures = run.outputs.copy(), list(run.failures)
        for i, (y, failure) in resumed.items():
            outputs[i] = np.nan if y is None else y
            failures[i] = failure
        run = OracleRun(outputs, tuple(failures))
    scores = Scores(*(np.asarray(s) for s in _scores(draws.envs, draws.model_outputs, jnp.asarray(run.outputs))))
    return Part(np.asarray(indices), draws, run, scores)


def run_identity(problem: Problem, oracle) -> dict:
    """What a checkpointed sample's outputs depend on, each part by its digest (``reachsafe.fingerprint``):
    the model, the spec, the environment distribution, the controllers, the horizon, the system (with its
    timeout: it decides which samples fail) and reachsafe itself."""
    system = (oracle.fn, oracle.sample_timeout) if isinstance(oracle, CallableOracle) else getattr(oracle, "system",
                                                                                                    oracle)
    return {"model": fingerprint(problem.model), "spec": fingerprint(getattr(problem.environments, "spec", None)),
            "environment distribution": fingerprint(problem.environments),
            "controllers": fingerprint((problem.scheme, problem.feasible_scheme, problem.feedback, problem.max_tries)),
            "horizon": fingerprint(problem.horizon), "system": fingerprint(system),
            "reachsafe version": reachsafe_identity()}


def _estimate(metric, problem, system, seed, n, eps, beta, d_schedule=None, checkpoint=None) -> Estimate:
    oracle = as_oracle(system)
    if checkpoint is not None:
        checkpoint.bind(run_identity(problem, oracle))
    feasible = metric != "ssm"
    if d_schedule is None:
        parts = [_execute(problem, oracle, seed, np.arange(n), 0.0, feasible, checkpoint)]
    else:
        parts = d_schedule(lambda idx, d: _execute(problem, oracle, seed, idx, d, True, checkpoint))
    indices = np.concatenate([p.indices for p in parts])
    accepted = np.concatenate([np.asarray(p.draws.accepted) for p in parts])
    tries = np.concatenate([np.asarray(p.draws.tries) for p in parts])
    x0s = np.concatenate([np.asarray(p.draws.envs.x0) for p in parts])
    scenario_names = sorted(parts[0].draws.envs.params)
    scenarios = {k: np.concatenate([np.asarray(p.draws.envs.params[k]) for p in parts]) for k in scenario_names}
    drawn_for = np.concatenate([np.full(len(p.indices), float(p.draws.d)) for p in parts])
    failures = sum((p.run.failures for p in parts), ())
    s = Scores.concatenate([p.scores for p in parts])

    failed = np.array([f is not None for f in failures]) & accepted
    if metric.startswith("ssm"):
        distances = np.where(accepted, np.where(failed, np.inf, s.sup_distance), 0.0)
    else:
        distances = np.where(accepted, s.spec_distance, 0.0)
    violations = accepted & ~s.system_ok
    if metric.startswith("spec"):
        order = [i for i in np.argsort(-distances, kind="stable") if violations[i]]
    else:
        order = list(np.argsort(-distances, kind="stable")[:10])
    witnesses = tuple(Witness(index=int(indices[i]), x0=tuple(float(v) for v in x0s[i]),
                              distance=float(distances[i]), violation_time=int(s.violation_time[i]),
                              model_robustness=float(s.model_robustness[i]), oracle_failure=failures[i],
                              scenario={k: np.asarray(v[i]).tolist() for k, v in scenarios.items()},
                              drawn_for=float(drawn_for[i]))
                      for i in order)
    filtered, at_edge = 0, 0
    scheme = problem.candidates if feasible else problem.scheme
    if isinstance(scheme, FilteredNominal):  # all parts at once: one compilation for N samples
        nominal = np.concatenate([np.asarray(p.draws.params) for p in parts])
        controls = np.concatenate([np.asarray(p.draws.model_controls) for p in parts])
        hit, edge = safety_filter_overrides(scheme.safety_filter, problem.horizon, jnp.asarray(x0s),
                                            jnp.asarray(nominal), jnp.asarray(controls))
        filtered = int(np.count_nonzero(np.asarray(hit)[accepted]))
        at_edge = int(np.count_nonzero(np.asarray(edge)[accepted]))
        if at_edge > EDGE_SHARE * filtered:
            warnings.warn(f"{at_edge} of {filtered} safety-filter overrides were caused by the grid's domain edge "
                          "(values off the grid are -inf), not by the spec: extend the grid", GridEdgeWarning,
                          stacklevel=3)
    return Estimate(
        metric=metric, value=float(distances.max(initial=0.0)), n_samples=int(n), eps=eps, beta=beta,
        seed=int(seed), distances=distances, null_controllers=int(np.count_nonzero(~accepted)),
        rejections=int(np.sum(np.maximum(tries - accepted, 0))), max_tries=int(tries.max(initial=0)),
        system_violations=int(np.count_nonzero(violations)), oracle_failures=int(np.count_nonzero(failed)),
        failure_messages=tuple(f for f, a in zip(failures, accepted) if f is not None and a),
        witnesses=witnesses, filter_overrides=filtered, edge_overrides=at_edge,
        system_final=np.concatenate([p.run.outputs[:, -1] for p in parts]))


def estimate_ssm(problem: Problem, system, *, n=None, eps=None, beta=None, seed: int = 0,
                 feasible_only: bool = False, checkpoint: Checkpoint | None = None) -> Estimate:
    """Standard simulation metric: d^a with controllers from Pi, or d^a2 with ``feasible_only`` (controllers
    from U_phi(e), null controllers giving 0). Distances are sup-norm output distances; a failed execution
    makes its distance (and so the estimate) inf: it is unknown, not small."""
    n, eps, beta = scenario_size(n, eps, beta)
    return _estimate("ssm_feasible" if feasible_only else "ssm", problem, system, seed, n, eps, beta,
                     checkpoint=checkpoint)


def estimate_spec(problem: Problem, system, *, n=None, eps=None, beta=None, seed: int = 0,
                  checkpoint: Checkpoint | None = None) -> Estimate:
    """SPEC d^b by Algorithm 1: N environments, one controller from U_phi(e_i) each (or the null controller),
    d_i from eq. ``dist_fn:proposed``, estimate max_i d_i. A failed execution counts as a violation, which
    gives it the largest distance it could have (the model trajectory's robustness)."""
    n, eps, beta = scenario_size(n, eps, beta)
    return _estimate("spec", problem, system, seed, n, eps, beta, checkpoint=checkpoint)


def estimate_spec_informative(problem: Problem, system, *, n=None, eps=None, beta=None,
                              seed: int = 0, checkpoint: Checkpoint | None = None) -> Estimate:
    """The running-max variant of Algorithm 1: sample i+1 draws its controller from U_phi(e; d_(i)), where
    d_(i) is the largest distance so far, so every violation it finds raises the estimate.

    Samples are drawn in blocks; a block is cut after the first sample that raises the running max and the
    rest is redrawn with the new max, so the result equals a one-by-one loop."""
    n, eps, beta = scenario_size(n, eps, beta)

    def schedule(execute):
        parts, start, running = [], 0, 0.0
        while start < n:
            idx = np.arange(start, start + INFORMATIVE_BLOCK)
            part = execute(idx, running)
            d_block = np.where(np.asarray(part.draws.accepted), part.scores.spec_distance, 0.0)
            keep = min(n - start, INFORMATIVE_BLOCK)
            raised = np.flatnonzero(d_block[:keep] > running)
            if raised.size:
                keep = int(raised[0]) + 1
                running = float(d_block[raised[0]])
            parts.append(part.take(keep))
            start += keep
        return parts

    return _estimate("spec_informative", problem, system, seed, n, eps, beta, d_schedule=schedule,
                     checkpoint=checkpoint)


def exceedance(problem: Problem, system, threshold: float, *, n: int, seed: int,
               checkpoint: Checkpoint | None = None) -> float:
    """Empirical check of Proposition 3: the fraction of n fresh, independent (e, u) samples from D whose
    SPEC distance exceeds ``threshold`` (compare with eps)."""
    fresh = estimate_spec(problem, system, n=n, seed=seed, checkpoint=checkpoint)
    return float(np.mean(fresh.distances > threshold))


def violations(problem: Problem, system, d: float, *, n: int, seed: int,
               checkpoint: Checkpoint | None = None) -> dict:
    """Empirical check of a certified set: n samples whose controllers are drawn from U_phi(e; d) (they keep the
    model d-robustly safe), run on the system; counts the system's violations of phi(e), failed executions
    among them. Returns {executed, violations, oracle_failures, violating_x0}; samples without a controller
    are not executed."""
    oracle = as_oracle(system)
    if checkpoint is not None:
        checkpoint.bind(run_identity(problem, oracle))
    part = _execute(problem, oracle, seed, np.arange(n), float(d), True, checkpoint)
    accepted = np.asarray(part.draws.accepted)
    failed = np.array([f is not None for f in part.run.failures]) & accepted
    violating = accepted & (~part.scores.system_ok | failed)
    return {"executed": int(accepted.sum()), "violations": int(violating.sum()),
            "oracle_failures": int(failed.sum()), "violating_x0": np.asarray(part.draws.envs.x0)[violating].tolist()}


def replay(problem: Problem, system, estimate: Estimate, index: int, d: float = 0.0):
    """Re-run sample ``index`` of ``estimate``: returns (model outputs, system outputs, accepted), each for one
    sample, (H+1, n_y). ``d`` is the tightening it was drawn under (0 except for the running-max variant)."""
    part = _execute(problem, as_oracle(system), estimate.seed, np.array([index]), d, estimate.metric != "ssm")
    return np.asarray(part.draws.model_outputs[0]), part.run.outputs[0], bool(part.draws.accepted[0])
