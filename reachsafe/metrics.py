"""Estimators of the simulation metrics by scenario optimisation (paper, Sections 5 and 6).

``estimate(problem, system, distance=..., sampler=..., size=...)`` is the one entry point; its strategies are
objects:

- distances (``reachsafe.distances``): ``SpecDistance()`` gives SPEC d^b (Algorithm 1, eqs. (9)-(10));
  ``SsmDistance()`` the standard simulation metric d^a (eq. (7)), ``SsmDistance(feasible_only=True)`` d^a2;
- samplers: ``IidSampler()`` draws N independent pairs (Algorithm 1); ``RunningMaxSampler()`` is the running-max variant
  described after Algorithm 1 (sample i+1's controller from U_phi(e; d_(i)));
- sizes (``reachsafe.scenario``): ``Scenario(eps, beta)`` or a plain N.

With N >= (2/eps)(ln(1/beta) + 1) samples (eq. (13)) Proposition 3 holds: with confidence 1 - beta, the
probability of an (e, u) pair whose distance exceeds the estimate is at most eps. It is not a worst-case bound:
the estimate can sit below the true supremum (``reachsafe.falsify`` searches for it).

The namespace holds the parts of ``estimate``: ``Distance``, ``SpecDistance``, ``SsmDistance``
(``reachsafe.distances``), ``IidSampler``, ``RunningMaxSampler``, ``Scenario``, ``sample_count`` (eq. (13)) and
``eps_for`` (``reachsafe.scenario``), and ``exceedance``, the fresh-sample check of Proposition 3, and
``replay``, a witness run again.

Examples
--------
>>> from reachsafe import metrics
>>> metrics.sample_count(0.01, 1e-6), metrics.SsmDistance(feasible_only=True).name
(2964, 'ssm_feasible')
"""

import dataclasses
import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.checkpoint import Checkpoint
from reachsafe.controllers import Replay
from reachsafe.distances import Distance, SpecDistance, SsmDistance
from reachsafe.errors import ReachsafeError, check_positive_int
from reachsafe.fingerprint import fingerprint, reachsafe_identity
from reachsafe.oracles import Batch, CallableOracle, OracleRun, as_oracle
from reachsafe.sampling import Draws, Problem, draw
from reachsafe.scenario import Scenario, eps_for, sample_count

__all__ = ["Distance", "Estimate", "IidSampler", "RunningMaxSampler", "Scenario", "SpecDistance", "SsmDistance",
           "Witness", "eps_for", "exceedance", "replay", "sample_count"]

EDGE_SHARE = 0.1
"""Share of safety-filter overrides caused by the grid's domain edge above which an estimate warns."""


class GridEdgeWarning(UserWarning):
    """Many safety-filter overrides came from the grid's domain edge rather than the spec."""


@dataclasses.dataclass(frozen=True)
class Witness:
    """A sample that contributes to an estimate: where to look to see why the system fails.

    ``index`` with the estimate's ``seed`` and ``drawn_for`` reproduces the sample (``reachsafe.sampling.draw``,
    ``replay``).

    Parameters
    ----------
    index : int
        The sample's index i (its key is ``fold_in(PRNGKey(seed), i)``).
    x0 : tuple
        Its initial state.
    distance : float
        Its d_i.
    violation_time : int
        The first step at which the system violated phi(e) (-1: none).
    model_robustness : float
        The model trajectory's robustness.
    oracle_failure : str, optional
        Why the execution failed, if it did.
    scenario : dict
        The environment's scenario parameters.
    drawn_for : float
        The tightening its controller was drawn for (0 except in the running-max variant).
    model_outputs, system_outputs : arrays (H+1, n_y), optional
        Both trajectories (NaN where the execution failed).

    Examples
    --------
    >>> from reachsafe import estimate
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> problem, system = drifting_integrator()
    >>> d_b = estimate(problem, system, size=200, seed=0)
    >>> worst = d_b.witnesses[0]
    >>> worst.index, worst.violation_time, round(worst.distance, 4), worst.system_outputs.shape
    (126, 9, 0.0955, (11, 1))
    """

    index: int
    x0: tuple
    distance: float
    violation_time: int
    model_robustness: float
    oracle_failure: str | None = None
    scenario: dict = dataclasses.field(default_factory=dict)
    drawn_for: float = 0.0
    model_outputs: np.ndarray | None = dataclasses.field(default=None, repr=False, compare=False)
    system_outputs: np.ndarray | None = dataclasses.field(default=None, repr=False, compare=False)
    """The model's and the system's outputs (H+1, n_y) of the sample (NaN where the execution failed)."""

    def summary(self) -> dict:
        """JSON-ready, without the trajectories."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name not in ("model_outputs", "system_outputs")}


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A metric estimate with its provenance and its per-sample record.

    Attributes
    ----------
    metric : str
        The distance's name, with "_informative" for the running-max sampler: "ssm" (d^a), "ssm_feasible"
        (d^a2), "spec" (d^b) or "spec_informative".
    value : float
        The estimate, max_i d_i (inf if an oracle failure leaves a sup-norm distance unknown).
    n_samples, eps, beta, seed
        The scenario size, its guarantee (Proposition 3) and the seed.
    distances : (N,) array
        The d_i.
    accepted, violating, failed : (N,) bool arrays
        Samples that got a controller (the others the null controller, d_i = 0); accepted samples whose system
        run violated phi(e) (failed executions included); accepted samples whose execution failed.
    drawn_for : (N,) array
        The tightening each sample's controller was drawn for (0 except for the running-max sampler).
    null_controllers, rejections, max_tries
        Samples with the null controller; controllers rejected on the model in total; most tries for one
        environment.
    system_violations, oracle_failures : int
        The counts of ``violating`` and ``failed``; failure_messages: the failures' reasons.
    witnesses : tuple of Witness
        The samples behind the estimate, largest distance first (which ones is the distance's choice: every
        violation for SPEC, the largest distances for SSM).
    filter_overrides, edge_overrides : int
        For controllers that filter a nominal control: the model steps where the filter overrode it, and those
        where it did so because the look-ahead left the grid.
    system_final : (N, n_y) array
        The system's outputs at t = H (NaN where it was not executed or failed), to see what "safe" meant (a car
        that stopped in its lane satisfies a lane spec).

    Examples
    --------
    >>> from reachsafe import estimate
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> problem, system = drifting_integrator()
    >>> d_b = estimate(problem, system, size=200, seed=0)
    >>> d_b
    Estimate(spec=0.0954808, N=200, eps=0.148, beta=1e-06, seed=0, violations=10, null_controllers=0, ...)
    >>> int(d_b.violating.sum()), float(d_b.distances.max()) == d_b.value
    (10, True)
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
    accepted: np.ndarray | None = dataclasses.field(default=None, repr=False)
    violating: np.ndarray | None = dataclasses.field(default=None, repr=False)
    failed: np.ndarray | None = dataclasses.field(default=None, repr=False)
    drawn_for: np.ndarray | None = dataclasses.field(default=None, repr=False)
    feasible: bool = True
    """Whether its controllers were drawn from U_phi(e) (the distance's ``feasible``) or from Pi."""

    def __repr__(self) -> str:
        return (f"Estimate({self.metric}={self.value:.6g}, N={self.n_samples}, eps={self.eps:.3g}, "
                f"beta={self.beta:.3g}, seed={self.seed}, violations={self.system_violations}, "
                f"null_controllers={self.null_controllers}, oracle_failures={self.oracle_failures}, "
                f"witnesses={len(self.witnesses)})")

    def _repr_html_(self) -> str:
        from reachsafe.html import captioned_table
        return captioned_table(f"{self.metric} = {self.value:.6g}", {
            "N, eps, beta": f"{self.n_samples}, {self.eps:.3g}, {self.beta:.3g}", "seed": self.seed,
            "system violations": self.system_violations, "null controllers": self.null_controllers,
            "oracle failures": self.oracle_failures, "rejections (max tries)": f"{self.rejections} ({self.max_tries})",
            "largest witnesses": ", ".join(f"#{w.index} d={w.distance:.4g}" for w in self.witnesses[:5]) or "none"})

    def summary(self, max_witnesses: int = 50) -> dict:
        """JSON-ready description (witnesses truncated to ``max_witnesses``)."""
        return {
            "metric": self.metric, "value": self.value, "n_samples": self.n_samples, "eps": self.eps,
            "beta": self.beta, "seed": self.seed, "null_controllers": self.null_controllers,
            "rejections": self.rejections, "max_tries": self.max_tries,
            "system_violations": self.system_violations, "oracle_failures": self.oracle_failures,
            "failure_messages": list(self.failure_messages[:10]), "n_witnesses": len(self.witnesses),
            "filter_overrides": self.filter_overrides, "edge_overrides": self.edge_overrides,
            "witnesses": [w.summary() for w in self.witnesses[:max_witnesses]],
        }


@dataclasses.dataclass(frozen=True)
class IidSampler:
    """Algorithm 1's sampling: N independent (e, u) pairs, each controller drawn for the untightened spec
    (``estimate``'s default sampler).

    Examples
    --------
    >>> from reachsafe import estimate
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> from reachsafe.metrics import IidSampler
    >>> problem, system = drifting_integrator()
    >>> estimate(problem, system, sampler=IidSampler(), size=200, seed=0).metric
    'spec'
    """

    suffix = ""

    def parts(self, execute, n: int) -> list:
        """The executed samples, as ``Part``s: ``execute(indices, d)`` draws, runs and scores samples."""
        return [execute(np.arange(n), 0.0)]


@dataclasses.dataclass(frozen=True)
class RunningMaxSampler:
    """The running-max variant described after Algorithm 1: sample i+1 draws its controller from
    U_phi(e; d_(i)), d_(i) the largest distance so far, so every violation it finds raises the estimate.

    Samples are drawn ``block`` at a time; a block is cut after the first sample that raises the running max and
    the rest is redrawn with the new max, so the result equals a one-by-one loop and does not depend on
    ``block``.

    Parameters
    ----------
    block : int
        Samples drawn at once (a positive integer; the result does not depend on it).

    Examples
    --------
    >>> from reachsafe import estimate
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> from reachsafe.metrics import RunningMaxSampler
    >>> problem, system = drifting_integrator()
    >>> running = estimate(problem, system, sampler=RunningMaxSampler(block=64), size=200, seed=0)
    >>> running.metric, round(running.value, 4)
    ('spec_informative', 0.0955)
    """

    block: int = 256
    suffix = "_informative"

    def __post_init__(self):
        check_positive_int("the running max's block", self.block)

    def parts(self, execute, n: int) -> list:
        parts, start, running = [], 0, 0.0
        while start < n:
            part = execute(np.arange(start, start + self.block), running)
            d_block = np.where(np.asarray(part.draws.accepted), part.scores.distance, 0.0)
            keep = min(n - start, self.block)
            raised = np.flatnonzero(d_block[:keep] > running)
            if raised.size:
                keep = int(raised[0]) + 1
                running = float(d_block[raised[0]])
            parts.append(part.take(keep))
            start += keep
        return parts


@dataclasses.dataclass(frozen=True)
class Scores:
    """Per-sample scores of a batch (arrays of shape (N,)): the distance's d_i, whether the system satisfied
    phi(e), its first violation time and the model trajectory's robustness."""

    distance: np.ndarray
    system_ok: np.ndarray
    violation_time: np.ndarray
    model_robustness: np.ndarray

    def take(self, k: int) -> "Scores":
        return Scores(*(getattr(self, f.name)[:k] for f in dataclasses.fields(self)))

    @staticmethod
    def concatenate(parts) -> "Scores":
        return Scores(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(Scores)))


@functools.partial(jax.jit, static_argnums=0)
def _scores(distance, envs, y_model, y_system):
    def one(env, ym, ys):
        return (distance(env.spec, ym, ys), env.spec.satisfied(ys), env.spec.first_violation(ys),
                env.spec.robustness(ym))
    return jax.vmap(one)(envs, y_model, y_system)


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


def _execute(problem: Problem, oracle, seed, indices, d, distance: Distance,
             checkpoint: Checkpoint | None = None) -> Part:
    """Draw samples ``indices``, run them on the system (skipping those a checkpoint has, bound to this run's
    ``run_identity`` by the public estimator that called it, once per run), and score them (once, all together,
    when the batch has run)."""
    feasible = distance.feasible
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
            checkpoint.append(index=indices[i], d=d, x0=x0s[i], scenario=batch.scenario(i), seed=seed,
                              outputs=outputs, failure=failure)

    run = oracle.run(batch, problem.horizon, n_outputs, todo, on_result)
    if resumed:
        outputs, failures = run.outputs.copy(), list(run.failures)
        for i, (y, failure) in resumed.items():
            outputs[i] = np.nan if y is None else y
            failures[i] = failure
        run = OracleRun(outputs, tuple(failures))
    scores = _scores(distance, draws.envs, draws.model_outputs, jnp.asarray(run.outputs))
    return Part(np.asarray(indices), draws, run, Scores(*(np.asarray(s) for s in scores)))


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


def estimate(problem: Problem, system, *, distance: Distance = SpecDistance(), sampler=IidSampler(), size=Scenario(),
             seed: int = 0, executor=None, checkpoint: Checkpoint | None = None) -> Estimate:
    """A simulation-metric estimate by scenario optimisation (Algorithm 1 and its variants).

    Parameters
    ----------
    problem : Problem
        The model, its controller classes, the environment distribution and the horizon.
    system : System, callable, Simulator or Oracle
        The system: a JAX ``System`` (vectorised) or a black box (``reachsafe.oracles``).
    distance : Distance
        How a sample is scored and which controllers it draws: ``SpecDistance()`` (d^b, the default),
        ``SsmDistance()`` (d^a), ``SsmDistance(feasible_only=True)`` (d^a2), or your own.
    sampler : IidSampler or RunningMaxSampler
        Independent samples (Algorithm 1) or the running-max variant.
    size : Scenario or int
        ``Scenario(eps, beta)`` (N from eq. (13)), or N (eps then follows at beta = 1e-6).
    seed : int
        Sample i is drawn from ``fold_in(seed, i)``: the same seed gives the same samples on every path.
    executor : optional
        Where a black-box system runs (``reachsafe.executors``: ``Workers(n)``, a Dask client); ignored for a
        JAX ``System`` or an ``Oracle``.
    checkpoint : Checkpoint, optional
        Record of finished executions: an interrupted run resumes from it to the same result.

    Returns
    -------
    Estimate
        The value max_i d_i, its guarantee (eps, beta), per-sample arrays and the witnesses.

    Raises
    ------
    ReachsafeError
        On a bad size, seed or system, a checkpoint made for something else, or ``RunningMaxSampler`` with a distance
        that does not draw from U_phi(e).

    Examples
    --------
    With ``problem`` and ``system`` of ``Problem``'s example:

    >>> from reachsafe import Scenario, estimate
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> from reachsafe.metrics import SsmDistance
    >>> problem, system = drifting_integrator()
    >>> d_b = estimate(problem, system, size=Scenario(eps=0.05, beta=1e-6), seed=2020)
    >>> d_b.n_samples, round(d_b.value, 4)
    (593, 0.0609)
    >>> round(estimate(problem, system, distance=SsmDistance(), size=500).value, 4)
    0.1722
    """
    size = Scenario.of(size)
    _check_strategy(distance, sampler)
    oracle = as_oracle(system) if executor is None else as_oracle(system, executor=executor)
    if checkpoint is not None:
        checkpoint.bind(run_identity(problem, oracle))
    parts = sampler.parts(lambda idx, d: _execute(problem, oracle, seed, idx, d, distance, checkpoint), size.n)
    joined = Joined.of(parts)
    s, accepted = joined.scores, joined.accepted
    failed = np.array([f is not None for f in joined.failures]) & accepted
    distances = np.where(accepted, s.distance, 0.0)
    if np.isnan(distances).any():  # never a number that reads as small: say which samples
        bad = joined.indices[np.isnan(distances)]
        raise ReachsafeError(f"distance {distance.name!r} is NaN for {bad.size} sample(s), e.g. {bad[:5].tolist()}: "
                             "a distance must be a number (SSM gives inf for an unknown outcome)")
    violating = accepted & ~s.system_ok
    filtered, at_edge = _overrides(problem.candidates if distance.feasible else problem.scheme, problem.horizon,
                                   parts, joined.x0s, accepted)
    return Estimate(
        metric=distance.name + sampler.suffix, value=float(distances.max(initial=0.0)), n_samples=size.n,
        eps=size.eps, beta=size.beta, seed=int(seed), distances=distances,
        null_controllers=int(np.count_nonzero(~accepted)),
        rejections=int(np.sum(np.maximum(joined.tries - accepted, 0))), max_tries=int(joined.tries.max(initial=0)),
        system_violations=int(np.count_nonzero(violating)), oracle_failures=int(np.count_nonzero(failed)),
        failure_messages=tuple(f for f, a in zip(joined.failures, accepted) if f is not None and a),
        witnesses=joined.witnesses(distance.witnesses(distances, violating), distances), filter_overrides=filtered,
        edge_overrides=at_edge, system_final=joined.y_system[:, -1], accepted=accepted, violating=violating,
        failed=failed, drawn_for=joined.drawn_for, feasible=distance.feasible)


def _check_strategy(distance, sampler) -> None:
    if not isinstance(distance, Distance):
        raise ReachsafeError(f"the distance must be a reachsafe Distance (SpecDistance(), SsmDistance() or a "
                             f"subclass), got {distance!r}")
    if not isinstance(sampler, (IidSampler, RunningMaxSampler)):
        raise ReachsafeError(f"the sampler must be IidSampler() or RunningMaxSampler(), got {sampler!r}")
    if isinstance(sampler, RunningMaxSampler) and not distance.feasible:
        raise ReachsafeError(f"the running max draws controllers from U_phi(e; d); {type(distance).__name__} "
                             f"({distance.name}) draws from the controller class: use IidSampler()")


@dataclasses.dataclass(frozen=True)
class Joined:
    """The ``Part``s of an estimate as one array per quantity, in sample order."""

    indices: np.ndarray
    accepted: np.ndarray
    tries: np.ndarray
    x0s: np.ndarray
    scenarios: dict
    drawn_for: np.ndarray
    failures: tuple
    scores: "Scores"
    y_model: np.ndarray
    y_system: np.ndarray

    @classmethod
    def of(cls, parts) -> "Joined":
        names = sorted(parts[0].draws.envs.params)
        return cls(indices=np.concatenate([p.indices for p in parts]),
                   accepted=np.concatenate([np.asarray(p.draws.accepted) for p in parts]),
                   tries=np.concatenate([np.asarray(p.draws.tries) for p in parts]),
                   x0s=np.concatenate([np.asarray(p.draws.envs.x0) for p in parts]),
                   scenarios={k: np.concatenate([np.asarray(p.draws.envs.params[k]) for p in parts]) for k in names},
                   drawn_for=np.concatenate([np.full(len(p.indices), float(p.draws.d)) for p in parts]),
                   failures=sum((p.run.failures for p in parts), ()),
                   scores=Scores.concatenate([p.scores for p in parts]),
                   y_model=np.concatenate([np.asarray(p.draws.model_outputs) for p in parts]),
                   y_system=np.concatenate([p.run.outputs for p in parts]))

    def witnesses(self, chosen, distances) -> tuple:
        """The ``Witness`` of each of the ``chosen`` positions."""
        s = self.scores
        return tuple(Witness(index=int(self.indices[i]), x0=tuple(float(v) for v in self.x0s[i]),
                             distance=float(distances[i]), violation_time=int(s.violation_time[i]),
                             model_robustness=float(s.model_robustness[i]), oracle_failure=self.failures[i],
                             scenario={k: np.asarray(v[i]).tolist() for k, v in self.scenarios.items()},
                             drawn_for=float(self.drawn_for[i]), model_outputs=self.y_model[i],
                             system_outputs=self.y_system[i]) for i in chosen)


def _overrides(scheme, horizon, parts, x0s, accepted) -> tuple[int, int]:
    """The scheme's overrides of its nominal control over the accepted samples (all parts at once: one
    compilation for N samples), with a warning when the grid's edge caused many of them."""
    params = jax.tree_util.tree_map(lambda *leaves: jnp.concatenate(leaves), *[p.draws.params for p in parts])
    controls = jnp.concatenate([jnp.asarray(p.draws.model_controls) for p in parts])
    found = scheme.overrides(horizon, jnp.asarray(x0s), params, controls)
    if found is None:
        return 0, 0
    filtered, at_edge = (int(np.count_nonzero(np.asarray(mask)[accepted])) for mask in found)
    if at_edge > EDGE_SHARE * filtered:
        warnings.warn(f"{at_edge} of {filtered} safety-filter overrides were caused by the grid's domain edge "
                      "(values off the grid are -inf), not by the spec: extend the grid", GridEdgeWarning,
                      stacklevel=3)
    return filtered, at_edge


def exceedance(problem: Problem, system, threshold: float, *, n: int, seed: int,
               checkpoint: Checkpoint | None = None) -> float:
    """Empirical check of Proposition 3: the fraction of n fresh, independent (e, u) samples from D whose
    SPEC distance exceeds ``threshold`` (compare with eps).

    Parameters
    ----------
    problem : Problem
    system : System, callable, Simulator or Oracle
    threshold : float
        Usually an estimate's d^b.
    n : int
    seed : int
        A seed other than the estimate's (fresh samples).
    checkpoint : Checkpoint, optional

    Returns
    -------
    float

    Examples
    --------
    >>> from reachsafe import estimate
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> from reachsafe.metrics import exceedance
    >>> problem, system = drifting_integrator()
    >>> d_b = estimate(problem, system, size=200, seed=0)
    >>> exceedance(problem, system, d_b.value, n=400, seed=1) <= d_b.eps
    True
    """
    fresh = estimate(problem, system, size=n, seed=seed, checkpoint=checkpoint)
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
    part = _execute(problem, oracle, seed, np.arange(n), float(d), SpecDistance(), checkpoint)
    accepted = np.asarray(part.draws.accepted)
    failed = np.array([f is not None for f in part.run.failures]) & accepted
    violating = accepted & (~part.scores.system_ok | failed)
    return {"executed": int(accepted.sum()), "violations": int(violating.sum()),
            "oracle_failures": int(failed.sum()), "violating_x0": np.asarray(part.draws.envs.x0)[violating].tolist()}


def replay(problem: Problem, system, estimate: Estimate, index: int, d: float = 0.0):
    """Re-run sample ``index`` of ``estimate``: the same environment and controller, on the model and on
    ``system``, from the estimate's seed (a witness examined again).

    Parameters
    ----------
    problem : Problem
        The problem ``estimate`` was made on.
    system
        The system (or oracle) it was made against.
    estimate : Estimate
    index : int
        The sample's index (``Witness.index``).
    d : float
        The tightening it was drawn under (0 except for the running-max variant).

    Returns
    -------
    tuple
        (model outputs, system outputs, accepted): the outputs (H+1, n_y) of that one sample, and whether its
        controller was accepted.

    Examples
    --------
    >>> import numpy as np
    >>> from reachsafe import estimate
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> from reachsafe.metrics import replay
    >>> problem, system = drifting_integrator()
    >>> d_b = estimate(problem, system, size=200, seed=0)
    >>> worst = d_b.witnesses[0]
    >>> model_outputs, system_outputs, accepted = replay(problem, system, d_b, worst.index)
    >>> bool(np.allclose(system_outputs, worst.system_outputs)), accepted
    (True, True)
    """
    drawn_like = SpecDistance() if estimate.feasible else SsmDistance()  # only which controllers it drew matters
    part = _execute(problem, as_oracle(system), estimate.seed, np.array([index]), d, drawn_like)
    return np.asarray(part.draws.model_outputs[0]), part.run.outputs[0], bool(part.draws.accepted[0])
