"""Falsification: an active search for the (environment, controller) pair with the largest SPEC distance.

SPEC's d^b (Algorithm 1) carries a scenario guarantee for pairs drawn as the sampler draws them (Proposition
3); E_spec(d) is defined by the *existence* of a controller, so what matters for a certified set is the tail of
the controller class. ``falsify`` searches D = {(e, u): u in U_phi(e; d)} (the class Algorithm 1 samples: the
nominal signal's knots through the model's safety filter, e in the support of p(e)) for the pair that
maximises the distance of eq. (10): the model trajectory's robustness where the system run
violates phi(e). Where no pair violates yet the search climbs a surrogate, min(model robustness, -system
robustness): how close the system comes to violating.

Its value d^f is a *lower bound on the worst-case distance* over the class: a pair at distance d^f exists, so no
d below it can make E_spec(d) contain only controllers that are safe on the system. It is not a sampled
estimate and carries no probability: report it next to d^b, never mixed with it.

The search runs in the unit cube of a search space that the environment distribution and the control scheme
declare (``search_size``, ``at``/``params_at`` and their inverses ``unit``; ``params_at(z, knots, env)`` is
given the environment, for schemes whose controllers are designed for it, such as an LQR for e's target):
CMA-ES (the ``cma`` package, bounded to the cube, restarts with a doubled population when it converges) or the
cross-entropy method.
Both are seeded, rank candidates only, and count their budget in system executions: a candidate that the
model already rejects (u not in U_phi(e; d)) costs no execution. Black-box systems run each population on
the run's executor, and every execution is checkpointed, so a search that is interrupted resumes and gives
the same result.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reachsafe.checkpoint import Checkpoint
from reachsafe.controllers import ControlScheme, Replay
from reachsafe.errors import ReachsafeError, check_finite, check_positive_int, check_seed
from reachsafe.fingerprint import fingerprint
from reachsafe.metrics import run_identity
from reachsafe.oracles import Batch, OracleRun, as_oracle
from reachsafe.runtime import require_x64
from reachsafe.sampling import Problem, draw
from reachsafe.systems import rollout

METHODS = ("cma", "cross_entropy")
DEFAULT_KNOTS = 10
"""Knots of a nominal control signal the search moves (held constant between knots)."""
SIGMA0 = 0.3
"""CMA-ES's initial step size in the unit cube (a third of each coordinate's range)."""
ELITE = 0.2
"""Share of a cross-entropy population that sets the next sampling distribution."""
SMOOTHING = 0.7
"""Weight of the elite in each cross-entropy update (the rest keeps the previous distribution)."""
MIN_STD = 0.02
"""Floor of a cross-entropy coordinate's standard deviation (keeps the search from collapsing onto a point)."""
_TIER = 1e6
"""Separates the tiers of a candidate's key (robustness values are far smaller in any unit)."""
IDLE_GENERATIONS = 20
"""Populations in a row without a candidate the model accepts after which a search stops (nothing to run)."""


@dataclasses.dataclass(frozen=True)
class FalsificationWitness:
    """The worst pair found: its search ``point`` (unit cube), initial state, scenario parameters, SPEC
    ``distance`` (0 if the system did not violate phi(e)), the model's and the system's robustness, the first
    violation step (-1: none), the controller parameters (with a ``Tightened`` scheme: the scheme's and the
    tightening d' its filter ran for) and both output trajectories (H+1, n_y)."""

    point: tuple
    x0: tuple
    scenario: dict
    distance: float
    model_robustness: float
    system_robustness: float
    violation_time: int
    params: object
    model_outputs: list
    system_outputs: list
    oracle_failure: str | None = None


@dataclasses.dataclass(frozen=True)
class Falsification:
    """What a search found.

    Attributes
    ----------
    value
        d^f, the largest SPEC distance of a pair in D found (0 if the system never violated phi(e)).
    best
        The pair behind it (or, with no violation, the one closest to violating); None if no candidate
        had a controller in U_phi(e; d).
    method, seed, budget, d, knots
        How the search ran (d: the tightening of U_phi(e; d) searched).
    executions
        System executions used; evaluations: candidates scored (model rejections included).
    violations
        Executed pairs whose system run violated phi(e); oracle_failures: executions that failed
        (counted as violations, as in SPEC).
    trace
        Per generation: executions so far, the best distance so far and the generation's best surrogate.

    Examples
    --------
    >>> from reachsafe import falsify
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> problem, system = drifting_integrator()
    >>> found = falsify(problem, system, budget=60, seed=0)
    >>> round(found.value, 4), found.executions, found.best.violation_time
    (0.0936, 60, 9)
    """

    value: float
    best: FalsificationWitness | None
    method: str
    seed: int
    budget: int
    d: float
    knots: int | None
    executions: int
    evaluations: int
    violations: int
    oracle_failures: int
    trace: tuple

    def summary(self) -> dict:
        """JSON-ready description."""
        return {"d_f": self.value, "method": self.method, "seed": self.seed, "budget": self.budget, "d": self.d,
                "knots": self.knots,
                "executions": self.executions, "evaluations": self.evaluations, "violations": self.violations,
                "oracle_failures": self.oracle_failures, "trace": list(self.trace),
                "best": None if self.best is None else dataclasses.asdict(self.best)}


def search_size(problem: Problem, knots: int | None = DEFAULT_KNOTS) -> tuple[int, int]:
    """(environment, controller) coordinates of ``problem``'s search space with ``knots`` knots per control
    signal; a clear error where the environment distribution or the control scheme declares none."""
    for part, what in ((problem.environments, "environment distribution"), (problem.candidates, "control scheme")):
        if not callable(getattr(part, "search_size", None)):
            raise ReachsafeError(f"the {what} {type(part).__name__} has no search space to falsify over: give it "
                                 "`search_size` and the maps `at`/`params_at` and `unit` (see "
                                 "reachsafe.sampling.UniformInitialStates, reachsafe.controllers.OpenLoopUniform)")
    return int(problem.environments.search_size()), int(problem.candidates.search_size(knots))


def point_of(problem: Problem, env, params, knots: int | None = DEFAULT_KNOTS) -> np.ndarray:
    """The search point (unit cube) nearest to one environment and controller parameters (e.g. a SPEC
    witness's: with fewer knots than steps its signal is averaged over each knot)."""
    return np.clip(np.concatenate([np.ravel(problem.environments.unit(env)),
                                   np.ravel(problem.candidates.unit(params, knots))]), 0.0, 1.0)


def witness_points(problem: Problem, estimate, count: int, knots: int | None = DEFAULT_KNOTS) -> np.ndarray:
    """Search points of the ``count`` largest-distance witnesses of a SPEC estimate (where the search starts:
    the pairs Algorithm 1 already found to violate)."""
    points = []
    for w in estimate.witnesses[:count]:
        draws = draw(problem, estimate.seed, np.array([w.index]), w.drawn_for)
        first = jax.tree_util.tree_map(lambda leaf: leaf[0], (draws.envs, draws.params))
        points.append(point_of(problem, *first, knots))
    dims = sum(search_size(problem, knots))
    points = np.array(points).reshape(len(points), dims)
    return np.concatenate([points, np.zeros((len(points), 1))], axis=1) if _scheme(problem)[1] > 0 else points


def boundary_points(problem: Problem, sets, d: float, count: int, controller) -> np.ndarray:
    """Search points whose initial states are nodes on the boundary of E_spec(d) in X0 (in the set, with a
    neighbour outside it; ``sets`` a ``ModelSafeSets``), ``count`` of them spread along it, each with the controller
    coordinates ``controller``: the worst pairs start there (the paper's Figure 3 witnesses sit on it). None
    where the grid's states are not the environments' initial states."""
    mask = np.asarray(sets.safe_set(d))
    inner = mask.copy()
    for axis in range(mask.ndim):
        inner &= np.roll(mask, 1, axis) & np.roll(mask, -1, axis)
    edge = np.argwhere(mask & ~inner)
    n_env = search_size(problem)[0]
    probe = problem.environments.at(jnp.full(n_env, 0.5))
    if not len(edge) or np.shape(probe.x0) != (mask.ndim,):
        return None
    axes = sets.grid_spec.axes()
    picked = edge[np.linspace(0, len(edge) - 1, min(count, len(edge))).round().astype(int)]
    states = [jnp.asarray([axes[k][node[k]] for k in range(mask.ndim)]) for node in picked]
    envs = [np.ravel(problem.environments.unit(probe.replace(x0=state))) for state in states]
    return np.clip(np.concatenate([np.array(envs), np.tile(np.ravel(controller), (len(envs), 1))], axis=1), 0, 1)


def starts_for(problem: Problem, estimate, sets=None, count: int = 5, knots: int | None = DEFAULT_KNOTS):
    """Where a search starts: the ``count`` largest SPEC witnesses of ``estimate`` and, where ``sets`` (a
    ``ModelSafeSets``) has a grid of the initial states, as many nodes on the boundary of E_spec(d^b) with the largest
    witness's controller (paper, Figure 3: the witnesses sit there)."""
    starts = witness_points(problem, estimate, count, knots)
    if sets is not None and getattr(sets, "writes_masks", True) and hasattr(sets, "grid_spec") and len(starts):
        n_env = search_size(problem, knots)[0]
        edge = boundary_points(problem, sets, estimate.value, count, starts[0, n_env:])
        starts = starts if edge is None else np.concatenate([starts, edge])
    return starts


@jax.jit
def _system_scores(envs, ys_system):
    """The system's robustness (-inf for non-finite outputs: an unknown outcome counts as a violation) and
    first violation step of each candidate."""
    def one(env, ys):
        robustness = env.spec.robustness(ys)
        return jnp.where(jnp.isnan(robustness), -jnp.inf, robustness), env.spec.first_violation(ys)
    return jax.vmap(one)(envs, ys_system)


def _model_runs(problem: Problem, points, d, knots, span):
    """Environments, controller parameters, model outputs, controls, model robustness and availability
    (U_phi(e; d) not known to be empty) of the search ``points``."""
    n_env, _ = search_size(problem, knots)
    return _candidates(problem.model, problem.horizon, problem.environments, problem.candidates,
                       jnp.asarray(points), jnp.asarray(d, dtype=float), n_env, knots, span)


@struct.dataclass
class Tightened(ControlScheme):
    """The controllers of ``scheme`` run for a tightening d' >= d of the spec: each keeps phi(e; d') on the
    model where it can, so those that pass the model check are in U_phi(e; d), and a filter at d' reaches
    pairs with a margin that the filter at d alone never keeps. Parameters: (the scheme's, d')."""

    scheme: ControlScheme

    def draw(self, key, env, d):
        raise NotImplementedError("Tightened schemes are searched (reachsafe.falsify), not drawn")

    def control(self, params, x, t, d):
        inner, level = params
        return self.scheme.control(inner, x, t, jnp.maximum(d, level))

    def available(self, env, d):
        return self.scheme.available(env, d)


def _scheme(problem: Problem):
    """The scheme the search runs and the range of tightenings it adds (0: none; see ``Tightened``)."""
    scheme = problem.candidates
    span = float(scheme.largest_tightening()) if callable(getattr(scheme, "largest_tightening", None)) else 0.0
    return (Tightened(scheme), span) if span > 0 else (scheme, 0.0)


@functools.partial(jax.jit, static_argnames=("model", "horizon", "n_env", "knots", "span"))
def _candidates(model, horizon, environments, scheme, points, d, n_env, knots, span):
    def one(z):
        env = environments.at(z[:n_env])
        params = scheme.params_at(z[n_env:-1] if span else z[n_env:], knots, env)
        if span:
            params, scheme_run = (params, d + z[-1] * span), Tightened(scheme)
        else:
            scheme_run = scheme
        xs, us = rollout(model, lambda x, t: scheme_run.control(params, x, t, d), env.x0, horizon)
        ys = jax.vmap(model.output)(xs)
        return env, params, ys, us, env.spec.robustness(ys), scheme.available(env, d)
    return jax.vmap(one)(points)


def _witness(i, points, x0s, scenarios, violated: bool, model_rob, system_rob, first, params, ys_model,
             run) -> "FalsificationWitness":
    """Candidate ``i`` of a population as the search's best pair so far."""
    return FalsificationWitness(
        point=tuple(float(v) for v in points[i]), x0=tuple(float(v) for v in x0s[i]),
        scenario={k: v[i].tolist() for k, v in scenarios.items()},
        distance=float(model_rob[i]) if violated else 0.0, model_robustness=float(model_rob[i]),
        system_robustness=float(system_rob[i]), violation_time=int(first[i]) if violated else -1,
        params=jax.tree_util.tree_map(lambda leaf: np.asarray(leaf[i]).tolist(), params),
        model_outputs=np.asarray(ys_model[i]).tolist(), system_outputs=np.asarray(run.outputs[i]).tolist(),
        oracle_failure=run.failures[i])


class _Evaluator:
    """Scores populations of search points: model check, system executions (checkpointed), SPEC distance and
    the surrogate; keeps the count, the best pair and the trace."""

    def __init__(self, problem: Problem, oracle, d: float, knots, scheme, budget: int,
                 checkpoint: Checkpoint | None, seed: int):
        self.problem, self.oracle, self.d, self.budget, self.checkpoint = problem, oracle, d, budget, checkpoint
        self.knots = knots
        self.scheme, self.span = scheme
        self.seed, self.executions, self.evaluations, self.violations, self.failures = seed, 0, 0, 0, 0
        self.best, self.best_key, self.trace, self.idle = None, None, [], 0

    @property
    def left(self) -> int:
        return self.budget - self.executions

    @property
    def stalled(self) -> bool:
        """``IDLE_GENERATIONS`` populations in a row had no candidate the model accepts: nowhere to go."""
        return self.idle >= IDLE_GENERATIONS

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Keys to maximise for ``points`` (P, D): (tier, value) as one float per point, tier 0 where the model
        rejects the controller (value: its robustness below d), 1 where the system satisfies phi(e) (value:
        min(model robustness, -system robustness)), 2 where it violates (value: the SPEC distance); -inf for
        candidates the budget left unexecuted."""
        envs, params, ys_model, us, model_rob, available = _model_runs(self.problem, points, self.d, self.knots,
                                                                       self.span)
        model_rob = np.asarray(model_rob)
        model_ok = np.asarray(available) & (model_rob >= self.d)
        todo = [int(i) for i in np.flatnonzero(model_ok)][:max(self.left, 0)]
        indices = self.evaluations + np.arange(len(points))
        x0s = np.asarray(envs.x0)
        scenarios = {k: np.asarray(v) for k, v in envs.params.items()}
        scheme, run_params = (self.scheme, params) if self.problem.feedback else (Replay(), us)
        batch = Batch(scheme, run_params, float(self.d), x0s, scenarios, indices, self.problem.model.periodic,
                      self.problem.horizon)
        run = self._run(batch, ys_model, todo, x0s)
        system_rob, first = (np.asarray(a) for a in _system_scores(envs, jnp.asarray(run.outputs)))
        executed = np.zeros(len(points), bool)
        executed[todo] = True
        failed = np.array([f is not None for f in run.failures]) & executed
        violated = executed & ((system_rob < 0) | failed)
        tier = np.where(~model_ok, 0, np.where(violated, 2, 1))
        value = np.where(tier == 0, model_rob - self.d, np.where(tier == 2, model_rob,
                                                                    np.minimum(model_rob, -system_rob)))
        value = np.where(np.isfinite(value), value, -np.inf)
        skipped = model_ok & ~executed  # the budget ran out within this population: not scored
        self.executions += len(todo)
        self.evaluations += len(points)
        self.idle = 0 if todo else self.idle + 1
        self.violations += int(violated.sum())
        self.failures += int(failed.sum())
        for i in np.flatnonzero(~skipped):
            key = (int(tier[i]), float(value[i]))
            if self.best_key is None or key > self.best_key:
                self.best_key = key
                self.best = _witness(i, points, x0s, scenarios, bool(violated[i]), model_rob, system_rob, first,
                                     params, ys_model, run)
        generation_best = max(((int(tier[i]), float(value[i])) for i in np.flatnonzero(~skipped)), default=None)
        self.trace.append({"executions": self.executions, "d_f": self.value,
                           "generation_best": None if generation_best is None else list(generation_best)})
        return np.where(skipped, -np.inf, tier * _TIER + np.clip(value, -_TIER / 4, _TIER / 4))

    @property
    def value(self) -> float:
        return self.best.distance if self.best is not None else 0.0

    def _run(self, batch: Batch, ys_model, todo, x0s):
        if self.checkpoint is None:
            return self.oracle.run(batch, self.problem.horizon, ys_model.shape[-1], todo)
        resumed, fresh = {}, []
        for i in todo:
            done = self.checkpoint.get(batch.indices[i], self.d)
            if done is None:
                fresh.append(i)
                continue
            if not np.allclose(np.asarray(done[2], dtype=float), x0s[i], rtol=0, atol=0):
                raise ReachsafeError(f"checkpoint {str(self.checkpoint.path)!r} holds candidate {batch.indices[i]} "
                                     "with another initial state: it was made by another search; remove it")
            resumed[i] = done

        def on_result(i, outputs, failure):
            self.checkpoint.append(index=batch.indices[i], d=self.d, x0=x0s[i], scenario=batch.scenario(i),
                                   seed=self.seed, outputs=outputs, failure=failure)
        run = self.oracle.run(batch, self.problem.horizon, ys_model.shape[-1], fresh, on_result)
        outputs, failures = run.outputs.copy(), list(run.failures)
        for i, (y, failure, _) in resumed.items():
            outputs[i] = np.nan if y is None else y
            failures[i] = failure
        return OracleRun(outputs, tuple(failures))


def falsify(problem: Problem, system, *, budget: int, method: str = "cma", population: int | None = None,
            seed: int = 0, d: float = 0.0, knots: int | None = DEFAULT_KNOTS, starts=None,
            checkpoint: Checkpoint | None = None) -> Falsification:
    """Search D for the pair with the largest SPEC distance (module docstring).

    Parameters
    ----------
    problem
        The sampling problem; its environment distribution and feasible control scheme must declare
        a search space (``search_size``).
    system
        As for ``estimate`` (a JAX ``System``, a callable, a ``Simulator`` or an ``Oracle``).
    budget
        System executions at most.
    method
        "cma" (CMA-ES) or "cross_entropy".
    population
        Candidates per generation (default: CMA-ES's 4 + 3 ln D, at least 8).
    seed
        The search's seed; the same seed gives the same search on every executor.
    d
        Search U_phi(e; d) (0: the class Algorithm 1 samples).
    knots
        Knots of each nominal signal (held constant between them; None: one per step). The search then
        runs over a subset of the class, so what it finds is still a pair of D, in a space where a search
        converges within a few hundred executions.
    starts
        Search points (K, D) to start from (``witness_points``, ``point_of``): the first generation
        holds them, and the search distribution is centred on the best.
    checkpoint
        Resume a search that was interrupted (bound to the problem, the system and these settings).

    Returns
    -------
    Falsification
        d^f (``value``), a lower bound on the worst-case distance over the class: no d below it can make
        E_spec(d) hold only controllers that are safe on the system. It carries no probability; report it next
        to d^b, never mixed with it.

    Raises
    ------
    ReachsafeError
        A non-positive budget, an unknown method, a problem whose environments or controllers declare no search
        space, starts of the wrong shape, a checkpoint made for another search.

    Examples
    --------
    >>> from reachsafe import estimate, falsify
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> problem, system = drifting_integrator()
    >>> found = falsify(problem, system, budget=60, seed=0)
    >>> d_b = estimate(problem, system, size=60, seed=0)      # the same number of executions, sampled
    >>> found.value > d_b.value
    True
    """
    require_x64("falsification")
    budget = check_positive_int("falsification budget", budget)
    seed = check_seed(seed)
    if method not in METHODS:
        raise ReachsafeError(f"unknown falsification method {method!r}; choose one of {list(METHODS)}")
    d = check_finite("d", d)
    if d < 0:
        raise ReachsafeError(f"the tightening d must be >= 0, got {d!r}")
    scheme = _scheme(problem)  # the filter's range of tightenings: one pass over its value tube
    dims = sum(search_size(problem, knots)) + (scheme[1] > 0)
    population = max(8, 4 + int(3 * np.log(dims))) if population is None else check_positive_int(
        "population", population)
    starts = np.zeros((0, dims)) if starts is None else np.asarray(starts, dtype=float).reshape(-1, dims)
    if starts.size and not (np.all(np.isfinite(starts)) and np.all((starts >= 0) & (starts <= 1))):
        raise ReachsafeError("falsification starts must be points of the unit cube (finite, in [0, 1])")
    oracle = as_oracle(system)
    if checkpoint is not None:
        checkpoint.bind({**run_identity(problem, oracle), "search": fingerprint(
            (method, budget, population, seed, float(d), knots, starts))})
    evaluate = _Evaluator(problem, oracle, d, knots, scheme, budget, checkpoint, seed)
    search = _cma if method == "cma" else _cross_entropy
    search(evaluate, dims, population, seed, starts)
    return Falsification(value=evaluate.value, best=evaluate.best, method=method, seed=seed, budget=budget,
                         d=float(d), knots=knots, executions=evaluate.executions, evaluations=evaluate.evaluations,
                         violations=evaluate.violations, oracle_failures=evaluate.failures,
                         trace=tuple(evaluate.trace))


def _first(evaluate, starts, rng, population, dims):
    """The first generation: the starts, then uniform points; returns (points, keys)."""
    points = np.concatenate([starts, rng.uniform(size=(max(population - len(starts), 0), dims))])
    return points, evaluate(points)


def _cma(evaluate, dims, population, seed, starts):
    """CMA-ES (``cma``) in the unit cube, from the best start; restarts with a doubled population when it
    converges, from the best point so far."""
    import cma

    rng = np.random.default_rng(seed)
    points, keys = _first(evaluate, starts, rng, population, dims)
    centre = points[int(np.argmax(keys))]
    while evaluate.left > 0 and not evaluate.stalled:
        options = {"bounds": [0.0, 1.0], "popsize": population, "seed": int(rng.integers(1, 2 ** 31 - 1)),
                   "verbose": -9, "tolfun": 1e-9, "tolx": 1e-6}
        state = np.random.get_state()  # cma draws from NumPy's global generator: keep the user's untouched
        try:
            es = cma.CMAEvolutionStrategy(list(np.clip(centre, 0.0, 1.0)), SIGMA0, options)
            local = np.random.get_state()
        finally:
            np.random.set_state(state)
        while evaluate.left > 0 and not evaluate.stalled and not es.stop():
            state = np.random.get_state()
            np.random.set_state(local)
            try:
                asked = es.ask()
                local = np.random.get_state()
            finally:
                np.random.set_state(state)
            keys = evaluate(np.clip(np.array(asked), 0.0, 1.0))
            es.tell(asked, list(-np.where(np.isfinite(keys), keys, -4 * _TIER)))
        centre = np.array(evaluate.best.point) if evaluate.best is not None else rng.uniform(size=dims)
        population *= 2


def _cross_entropy(evaluate, dims, population, seed, starts):
    """The cross-entropy method: a diagonal Gaussian in the unit cube refitted to the best ``ELITE`` share of
    each population (smoothed by ``SMOOTHING``)."""
    rng = np.random.default_rng(seed)
    points, keys = _first(evaluate, starts, rng, population, dims)
    elite = max(2, int(round(ELITE * population)))
    best = points[np.argsort(-keys, kind="stable")[:elite]]
    mean, std = best.mean(axis=0), np.maximum(best.std(axis=0), SIGMA0)
    while evaluate.left > 0 and not evaluate.stalled:
        points = np.clip(mean + std * rng.standard_normal((population, dims)), 0.0, 1.0)
        keys = evaluate(points)
        best = points[np.argsort(-keys, kind="stable")[:elite]]
        mean = SMOOTHING * best.mean(axis=0) + (1 - SMOOTHING) * mean
        std = np.maximum(SMOOTHING * best.std(axis=0) + (1 - SMOOTHING) * std, MIN_STD)
