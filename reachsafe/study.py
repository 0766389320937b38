"""A case study, run end to end: level sets, the metrics by Algorithm 1, E_spec(d) at each estimate, leaks
where the ground truth is known, the guarantee check and timings, in one typed result.

A ``Study`` describes a case (the sampling problem, the system oracle, the safe sets of the model and, when
the system's dynamics are known, of the system, which metrics to estimate); ``run_study`` runs it and returns
a frozen ``StudyResult`` with ``to_json()``. Case packages register a ``CaseEntry`` so that the command line
offers them (``reachsafe <case> ...``) without any change to ``reachsafe.cli``.
"""

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np
import tqdm

from reachsafe.checkpoint import Checkpoint
from reachsafe.levelset import area_fraction, contained
from reachsafe.errors import MAX_SEED, HarnessError, ReachsafeError, check_positive_int, check_seed
from reachsafe.falsify import Falsification, falsify as search_worst, search_size, starts_for
from reachsafe.distances import SpecDistance, SsmDistance
from reachsafe.metric import EDGE_SHARE, Estimate, Iid, RunningMax, estimate, exceedance
from reachsafe.oracles import JaxOracle, as_oracle
from reachsafe.output import jsonable
from reachsafe.registry import Registry
from reachsafe.resolve import solve_concurrently
from reachsafe.safe_sets import check_safe_sets
from reachsafe.sampling import Problem
from reachsafe.scenario import Scenario, guarantee_warnings

METRICS = {
    "d_a": ("ssm_d_a", SsmDistance(), Iid()),
    "d_a2": ("ssm_d_a2", SsmDistance(feasible_only=True), Iid()),
    "d_b": ("spec_d_b", SpecDistance(), Iid()),
    "d_b_informative": ("spec_d_b_informative", SpecDistance(), RunningMax()),
}
"""Metric name -> (timing stage, distance, sampler) of ``reachsafe.estimate``: d^a and d^a2 (SSM, eq. (7)), d^b
(SPEC, Algorithm 1) and its running-max variant."""
CURVE_POINTS = 101
FALSIFY_STARTS = 5
"""SPEC witnesses (largest distance first) a study's falsification starts from, and as many initial states on
the boundary of E_spec(d^b) (with the largest witness's controller)."""


@dataclasses.dataclass(frozen=True)
class Study:
    """A case study: the model's level sets, the problem, the system and what to estimate; ``run_study`` runs it
    (and ``reachsafe <case>`` on the command line, through a ``CaseEntry``).

    Parameters
    ----------
    name
        For messages and file names.
    problem
        The sampling problem, or a function returning it (called after the level sets are solved,
        for problems whose safety filter needs the model's tube).
    system
        The system S: a JAX ``System``, a callable, a ``Simulator`` or an ``Oracle``.
    metrics
        Which of ``METRICS`` to estimate.
    model_sets
        E_spec(d) of the model, a ``SafeSets`` (a ``Resolver`` or a case's own); None when the case
        has no safe sets.
    system_sets
        The system's own safe set E_S (``safe_set(0)``, a ``SafeSets``), where its dynamics are
        known.
    safe_sets_at
        The metrics at whose value E_spec(d) is computed (besides d = 0).
    guarantee_check
        Count fresh samples above d^b (Proposition 3, compare with eps).
    settings
        JSON-ready description of the case (written to results and checkpoints).
    references
        ``fn(study) -> dict`` of numbers from independent references (closed forms).
    extras
        ``fn(study, estimates, context) -> dict`` of further case-specific results; ``context`` (a
        ``StudyContext``) runs more estimates on the same workers, with checkpoints.
    figure
        ``fn(study, result) -> matplotlib Figure`` for the case's own figure.
    shift_exact
        V^d = V^0 - d holds for the case's sets, so the area curve comes from one solve.
    replaces
        Keys of results.json that ``extras`` replace on purpose (lane keeping's ``area``, a superset, and its
        ``witnesses`` with camera frames); any other key an extra shares with the results is an error.

    Raises
    ------
    ReachsafeError
        An unknown metric, safe sets at a metric not estimated, a guarantee check without d_b, model sets that
        lack a part of ``SafeSets``.

    Examples
    --------
    >>> from reachsafe.cases.quadrotor import VerticalQuadrotor   # sets, model: Resolver's example
    >>> nominal = OpenLoopUniform(lo=jnp.zeros(1), hi=jnp.ones(1), horizon=10)
    >>> falling = Problem(model, UniformInitialStates(jnp.array([0.6, -5.0]), jnp.array([3.4, 5.0]), sets.spec),
    ...                   nominal, 10, feasible_scheme=FilteredNominal(SafetyFilter(sets.tube(0.0), model), nominal))
    >>> study = Study("weaker", falling, VerticalQuadrotor(k=10.8), metrics=("d_a", "d_b"), model_sets=sets,
    ...               safe_sets_at=("d_b",), guarantee_check=False)
    >>> study.metrics
    ('d_a', 'd_b')
    """

    name: str
    problem: Problem | Callable[[], Problem]
    system: object
    metrics: tuple = ("d_a", "d_a2", "d_b", "d_b_informative")
    model_sets: object = None
    system_sets: object = None
    safe_sets_at: tuple = ("d_a2", "d_b", "d_b_informative")
    guarantee_check: bool = True
    settings: dict = dataclasses.field(default_factory=dict)
    references: Callable | None = None
    extras: Callable | None = None
    figure: Callable | None = None
    shift_exact: bool = True
    replaces: tuple = ()

    def __post_init__(self):
        unknown = [m for m in (*self.metrics, *self.safe_sets_at) if m not in METRICS]
        if unknown:
            raise ReachsafeError(f"study {self.name!r}: unknown metric(s) {unknown}; choose from {sorted(METRICS)}")
        missing = [m for m in self.safe_sets_at if m not in self.metrics]
        if missing:
            raise ReachsafeError(f"study {self.name!r}: safe sets at {missing} need those metrics estimated")
        if self.guarantee_check and "d_b" not in self.metrics:
            raise ReachsafeError(f"study {self.name!r}: the guarantee check needs d_b")
        for role in ("model_sets", "system_sets"):
            if getattr(self, role) is not None:
                check_safe_sets(getattr(self, role), f"study {self.name!r}: {role}")

    def get_problem(self) -> Problem:
        return self.problem() if callable(self.problem) else self.problem


@dataclasses.dataclass(frozen=True)
class StudyContext:
    """What a study's ``extras`` may use: the run's scenario size and seed, its problem, and the workers and
    checkpoints of the run, so that further estimates (another system, another perception) resume and
    parallelise like the main ones."""

    size: Scenario
    seed: int
    problem: Problem
    oracle_options: dict
    checkpoint: Callable
    falsification: Falsification | None = None
    """The run's search for the worst pair of its own problem (``run_study(falsify=...)``), or None."""
    timings: dict = dataclasses.field(default_factory=dict)
    """Seconds per extra stage (merged into the result's timings)."""
    files: dict = dataclasses.field(default_factory=dict)
    """Files the study writes besides results.json: relative path -> a matplotlib Figure or an RGB image."""

    @property
    def n(self) -> int:
        return self.size.n

    def estimate(self, name: str, system, problem: Problem | None = None, distance=SpecDistance()) -> Estimate:
        """``distance`` (d^b by default) of ``system`` for ``problem`` (this run's by default) with this run's size
        and seed (the same scenarios), on this run's workers, checkpointed as ``name``."""
        oracle = as_oracle(system, **self.oracle_options)
        return estimate(self.problem if problem is None else problem, oracle, distance=distance, size=self.size,
                        seed=self.seed, checkpoint=self.checkpoint(name, self.seed, oracle))

    def falsify(self, name: str, system, problem: Problem, *, d: float = 0.0, starts=None, seed: int | None = None):
        """A search like the run's own falsification (its budget and method) of ``system`` for ``problem`` over
        U_phi(e; d), on this run's workers, checkpointed as ``name``; None where the run was not asked to
        falsify."""
        if self.falsification is None:
            return None
        oracle = as_oracle(system, **self.oracle_options)
        seed = self.seed if seed is None else seed
        return search_worst(problem, oracle, budget=self.falsification.budget,
                            method=self.falsification.method,
                            seed=seed, d=d, starts=starts, checkpoint=self.checkpoint(name, seed, oracle))

    @contextlib.contextmanager
    def stage(self, name: str):
        """Time the enclosed block as the stage ``name`` of ``timings``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = round(time.perf_counter() - start, 3)


@dataclasses.dataclass(frozen=True)
class StudyResult:
    """Everything a study computed, with its provenance.

    Attributes
    ----------
    name, settings
        The study.
    n_samples, eps, beta, seed
        The scenario size, its guarantee and the seed.
    estimates
        Metric name -> ``Estimate``.
    distances
        Metric name -> estimated value; "E_spec_0" and every E_spec(d) use these.
    areas
        Set name (``E_S``, ``E_spec_0``, ``E_spec_<metric>``) -> fraction of X0.
    leaks
        Fraction of X0 a set calls safe but E_S does not contain (where E_S is known).
    contained
        ``<set>_in_E_S`` -> containment within one grid cell.
    guarantee
        Fresh samples above d^b (Proposition 3), or None.
    area_curve
        {"d": (K,), "area": (K,)}: area of E_spec(d) against d (from one solve where exact).
    shift_check
        Metric -> disagreement between the one-solve shortcut and the re-solve at its value.
    references, extras
        Case-specific numbers.
    timings
        Seconds per stage.
    masks
        Set name -> grid mask over X0 (not in JSON; for figures).
    files
        Relative path -> Figure or RGB image, written next to results.json (not in JSON).
    falsification
        The search for the worst pair, where asked for (``run_study(falsify=...)``): its d_f is
        in ``distances`` and E_spec(max(d_b, d_f)) is the set ``E_spec_d_f``.

    Examples
    --------
    >>> result = run_study(study, n=200, seed=0)   # study: Study's example
    >>> sorted(result.distances), sorted(result.areas), result.to_json()["n_samples"]
    (['d_a', 'd_b'], ['E_spec_0', 'E_spec_d_b'], 200)
    """

    name: str
    settings: dict
    n_samples: int
    eps: float
    beta: float
    seed: int
    estimates: dict
    distances: dict
    areas: dict
    leaks: dict
    contained: dict
    guarantee: dict | None
    area_curve: dict
    shift_check: dict
    references: dict
    extras: dict
    timings: dict
    masks: dict = dataclasses.field(repr=False, default_factory=dict)
    files: dict = dataclasses.field(repr=False, default_factory=dict)
    falsification: Falsification | None = None
    replaced: tuple = ()
    """Keys of the results that ``extras`` replace on purpose (``Study.replaces``)."""

    def __getitem__(self, metric: str) -> float:
        return self.distances[metric]

    def headline(self) -> dict:
        """The numbers a person reads first: the distances, the areas and leaks of the sets, the counts."""
        rows = {**self.distances, **{f"area {k}": v for k, v in self.areas.items()},
                **{f"leak {k}": v for k, v in self.leaks.items()}}
        for name, est in self.estimates.items():
            rows[f"{name} violations / null controllers / failures"] = (
                f"{est.system_violations} / {est.null_controllers} / {est.oracle_failures}")
        return rows

    def __repr__(self) -> str:
        numbers = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                            for k, v in self.headline().items() if not k.startswith("area") and "/" not in k)
        return (f"StudyResult({self.name!r}, N={self.n_samples}, eps={self.eps:.3g}, beta={self.beta:.3g}, "
                f"seed={self.seed}, {numbers}, areas={ {k: round(v, 4) for k, v in self.areas.items()} })")

    def _repr_html_(self) -> str:
        from reachsafe.html import captioned_table
        return captioned_table(f"{self.name}: N = {self.n_samples}, eps = {self.eps:.3g}, beta = {self.beta:.3g}, "
                               f"seed {self.seed}", self.headline())

    def warnings(self) -> list[str]:
        """Conditions under which the numbers mean less than they seem to."""
        notes = guarantee_warnings(self.n_samples, self.eps, self.beta)
        for name, est in self.estimates.items():
            if est.oracle_failures:
                notes.append(f"{name}: {est.oracle_failures} system executions failed and count as violations")
            if est.edge_overrides > EDGE_SHARE * est.filter_overrides:
                notes.append(f"{name}: {est.edge_overrides} of {est.filter_overrides} safety-filter overrides were "
                             "caused by the grid's domain edge, not the spec: extend the grid")
        return notes

    def to_json(self, max_witnesses: int = 100) -> dict:
        """JSON-ready results (non-finite floats as strings)."""
        counts = {est.metric: {k: v for k, v in est.summary().items() if k not in ("witnesses", "metric")}
                  for est in self.estimates.values()}
        spec = self.estimates.get("d_b")
        return jsonable(merged(
            ("the results", {"study": self.name, "settings": self.settings, "eps": self.eps, "beta": self.beta,
                             "n_samples": self.n_samples, "seed": self.seed}),
            ("the settings", self.settings), ("the distances", self.distances),
            ("the results", {"area": self.areas, "leak": self.leaks, "contained": self.contained,
                             "guarantee": self.guarantee,
                             "area_curve": {k: np.asarray(v).tolist() for k, v in self.area_curve.items()},
                             "shift_check": self.shift_check}),
            ("the references", self.references),
            ("the results", {"counts": counts, "witnesses": [] if spec is None else spec.summary(
                max_witnesses=max_witnesses)["witnesses"],
                **({} if self.falsification is None else {"falsification": self.falsification.summary()})}),
            ("the case's own results", self.extras),
            ("the results", {"warnings": self.warnings(), "timings": self.timings}), replaced=self.replaced))


def merged(*parts, replaced=()) -> dict:
    """One dict of the ``(source, dict)`` parts, in order; a key two parts share is an error naming both (a case's
    setting, reference or result must never silently replace another number of results.json), except the keys
    ``replaced`` on purpose, which the case's own results replace."""
    out, owner = {}, {}
    for source, part in parts:
        for key, value in part.items():
            if key in out and not (key in replaced and source == "the case's own results"):
                raise HarnessError(f"results.json key {key!r} comes from both {owner[key]} and {source}: rename "
                                   "one (no number may replace another)")
            out[key], owner[key] = value, source
    return out


def run_study(study: Study, *, n=None, eps=None, beta=None, seed: int = 0, executor=None, sample_timeout=None,
              checkpoint_dir=None, progress: bool = False, allow_large: bool = False, falsify: int | None = None,
              falsify_method: str = "cma") -> StudyResult:
    """Run ``study``: its level sets, every metric (same seed for all), E_spec(d) at each estimate, leaks,
    containment, the guarantee check and the area curve.

    Parameters
    ----------
    n, eps, beta
        The scenario size: N, or (eps, beta) with N = N(eps, beta) (eq. (13)).
    seed
        Every sample i uses ``fold_in(PRNGKey(seed), i)``; the guarantee check uses seed + 1.
    executor
        Where a black-box system runs (``reachsafe.executors.Workers`` or any Executor).
    sample_timeout
        Seconds after which a black-box execution is a failure.
    checkpoint_dir
        Folder of per-metric checkpoints (black-box systems): a rerun resumes from them.
    progress
        Progress bars.
    allow_large
        Accept N above ``reachsafe.metric.MAX_SAMPLES``.
    falsify
        A budget of system executions for a search of the worst pair (``reachsafe.falsify``, started
        from SPEC's largest witnesses and from the boundary of E_spec(d^b)): adds d_f, E_spec(max(d_b, d_f))
        with its area and leak, and the search's witness and trace. d_f is a lower bound on the worst
        case, not a sampled estimate.
    falsify_method
        "cma" or "cross_entropy".

    Returns
    -------
    StudyResult

    Raises
    ------
    ReachsafeError
        A bad size or seed, falsification without d_b, a non-finite distance where a set is solved at it, any
        error of the estimators.

    Examples
    --------
    >>> result = run_study(study, n=200, seed=0)   # study: Study's example
    >>> result.areas["E_spec_d_b"] <= result.areas["E_spec_0"]    # a tightened spec only shrinks the set
    True
    """
    size = Scenario(eps, beta, n=n, allow_large=allow_large)
    n, eps, beta = size.n, size.eps, size.beta
    seed = check_seed(seed)
    timings, clock = {}, time.perf_counter()
    if falsify is not None:
        check_positive_int("falsification budget", falsify)
        if "d_b" not in study.metrics:
            raise ReachsafeError(f"study {study.name!r}: falsification starts from SPEC's witnesses and needs d_b")
    stages = tqdm.tqdm(total=len(study.metrics) + 3 + bool(study.extras) + (falsify is not None), desc=study.name,
                       disable=not progress, leave=False)

    def lap(stage):
        nonlocal clock
        now = time.perf_counter()
        timings[stage] = round(now - clock, 3)
        clock = now
        stages.set_postfix_str(stage)
        stages.update()

    solve_concurrently([(s, 0.0) for s in (study.model_sets, study.system_sets) if s is not None])
    problem = study.get_problem()
    if falsify is not None:
        search_size(problem)  # a problem without a search space is refused before any system execution
    lap("level_sets")

    options = {"executor": executor, "sample_timeout": sample_timeout, "progress": progress}
    oracle = as_oracle(study.system, **options)

    def checkpoint(name, run_seed, used=oracle):
        if checkpoint_dir is None or isinstance(used, JaxOracle):
            return None
        return Checkpoint(checkpoint_dir / f"{name}.jsonl",
                          {**study.settings, "study": study.name, "estimate": name, "seed": run_seed, "n": n})

    estimates: dict[str, Estimate] = {}
    for name in study.metrics:
        stage, distance, sampler = METRICS[name]
        estimates[name] = estimate(problem, oracle, distance=distance, sampler=sampler, size=size, seed=seed,
                                   checkpoint=checkpoint(name, seed))
        lap(stage)
    guarantee = None
    if study.guarantee_check:
        d_b = estimates["d_b"].value
        fresh = (seed + 1) % (MAX_SEED + 1)
        fraction = exceedance(problem, oracle, d_b, n=n, seed=fresh, checkpoint=checkpoint("guarantee", fresh))
        guarantee = {"fresh_samples": n, "fresh_seed": fresh, "exceed_fraction": fraction, "eps": eps}
    lap("guarantee_check")

    distances = {name: est.value for name, est in estimates.items()}
    falsification = None
    if falsify is not None:
        starts = starts_for(problem, estimates["d_b"], study.model_sets, FALSIFY_STARTS)
        falsification = search_worst(problem, oracle, budget=falsify, method=falsify_method, seed=seed,
                                     starts=starts, checkpoint=checkpoint("falsification", seed))
        distances["d_f"] = falsification.value
        lap("falsification")
    masks, areas, leaks, inside, shift_check, curve = {}, {}, {}, {}, {}, {}
    sets = study.model_sets
    if sets is not None:
        at = {"E_spec_0": 0.0, **{f"E_spec_{m}": distances[m] for m in study.safe_sets_at}}
        if falsification is not None:  # the set certified against the worst pair found as well
            at["E_spec_d_f"] = max(distances["d_b"], distances["d_f"])
        for key, d in at.items():
            if not math.isfinite(d):
                raise ReachsafeError(f"{key}: the distance is not finite ({d}); oracle failures make it unknown")
        solve_concurrently([(sets, d) for d in at.values()])
        masks = {key: sets.safe_set(d) for key, d in at.items()}
        largest = max([d for d in at.values()] + [1e-9])
        ds = np.linspace(0.0, 1.25 * largest, CURVE_POINTS)
        curve = {"d": ds, "area": sets.area_curve(ds)}
        if study.shift_exact:
            shift_check = {m: sets.shift_error(distances[m]) for m in study.safe_sets_at}
        if study.system_sets is not None:
            masks["E_S"] = study.system_sets.safe_set(0.0)
        region = sets.region
        areas = {key: area_fraction(mask, region) for key, mask in masks.items()}
        if "E_S" in masks:
            leaks = {key: area_fraction(mask & ~masks["E_S"], region) for key, mask in masks.items() if key != "E_S"}
            inside = {f"{key}_in_E_S": contained(mask, masks["E_S"]) for key, mask in masks.items() if key != "E_S"}
    lap("resolve")
    references = study.references(study) if study.references else {}
    extras, files = {}, {}
    if study.extras:
        context = StudyContext(size, seed, problem, options, checkpoint, falsification)
        extras = study.extras(study, estimates, context)
        lap("extras")
        timings.update(context.timings)  # the extra stages by name; "extras" keeps only the rest
        timings["extras"] = round(max(0.0, timings["extras"] - sum(context.timings.values())), 3)
        files = context.files
    stages.close()
    return StudyResult(name=study.name, settings=study.settings, n_samples=n, eps=eps, beta=beta, seed=seed,
                       estimates=estimates, distances=distances, areas=areas, leaks=leaks, contained=inside,
                       guarantee=guarantee, area_curve=curve, shift_check=shift_check, references=references,
                       extras=extras, timings=timings, masks=masks, files=files, falsification=falsification,
                       replaced=study.replaces)


@dataclasses.dataclass(frozen=True)
class CaseEntry:
    """A case study as a command: ``reachsafe <name> [its arguments] [the common ones]``.

    Parameters
    ----------
    name
        The subcommand.
    help
        One line for ``reachsafe --help``.
    build
        ``fn(args) -> Study`` from the parsed arguments (the common ones included:
        ``args.accuracy``, hj's preset for ``SolverSettings``).
    add_arguments
        ``fn(parser)`` adding the case's own arguments.
    default_seed
        The seed the case's reported numbers use.
    out_name
        ``fn(args) -> str``, the default folder under ``results/``.
    summary
        ``fn(result) -> str``, the lines printed after a run.

    Examples
    --------
    >>> entry = CaseEntry("my-case", "my own study", build=lambda args: None)   # build: fn(args) -> Study
    >>> entry.default_seed, entry.name
    (0, 'my-case')
    """

    name: str
    help: str
    build: Callable
    add_arguments: Callable = lambda parser: None
    default_seed: int = 0
    out_name: Callable | None = None
    summary: Callable | None = None


CASES = Registry("case")
register_case = CASES.register
"""Offer a case on the command line."""
