"""A case study, run end to end: level sets, the metrics by Algorithm 1, E_spec(d) at each estimate, leaks
where the ground truth is known, the guarantee check and timings, in one typed result.

A ``Study`` describes a case (the sampling problem, the system oracle, the safe sets of the model and, when
the system's dynamics are known, of the system, which metrics to estimate, and the case's own ``Stage``s);
``run_study`` runs it — level sets, estimates, guarantee check, falsification, safe sets, then each stage in
order — and returns a frozen ``StudyResult`` with ``to_json()``, in which every stage's output sits under the
stage's own name. Case packages register a ``CaseEntry`` so that the command line offers them
(``reachsafe <case> ...``) without any change to ``reachsafe.cli``.
"""

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import tqdm

from reachsafe.checkpoint import Checkpoint
from reachsafe.levelset import area_fraction, contained
from reachsafe.errors import MAX_SEED, ReachsafeError, check_positive_int, check_seed
import reachsafe.falsification as falsification
from reachsafe.falsification import Falsification, search_size, starts_for
from reachsafe.distances import SpecDistance
from reachsafe.metrics import EDGE_SHARE, Estimate, estimate, exceedance
from reachsafe.oracles import JaxOracle, as_oracle
from reachsafe.files import jsonable
from reachsafe.safe_sets import check_safe_sets, solve_concurrently
from reachsafe.sampling import Problem
from reachsafe.schema import METRICS, RESULT_KEYS
from reachsafe.scenario import Scenario, guarantee_warnings

CURVE_POINTS = 101
FALSIFY_STARTS = 5
"""SPEC witnesses (largest distance first) a study's falsification starts from, and as many initial states on
the boundary of E_spec(d^b) (with the largest witness's controller)."""




@dataclasses.dataclass(frozen=True)
class Stage:
    """A step of a case study after the study's own ones (level sets, estimates, guarantee check, falsification,
    safe sets), run in order by ``run_study``, which times it as ``timings[name]``.

    Parameters
    ----------
    name
        An identifier; results.json holds the stage's output under it, so no number of a stage can replace
        another (a name ``run_study`` writes itself, a metric's or another stage's is refused).
    run
        ``fn(context) -> output``: ``context`` is the run's ``StudyContext`` (the estimates, the outputs of the
        stages before it by name, the workers and checkpoints, ``context.run`` for a study of its own). The
        output is JSON-ready, or has ``to_json()`` (a ``StageOutput``, a nested ``StudyResult``); later stages
        get it as returned. A JSON output may annotate witnesses: a ``witnesses`` list of dicts with an
        ``index`` adds their entries to that witness's card in report.html.

    Raises
    ------
    ReachsafeError
        A name that is not an identifier.

    Examples
    --------
    >>> from reachsafe import Stage
    >>> twice = Stage("twice", lambda context: {"d_b": 2 * context.estimates["d_b"].value})
    >>> twice.name
    'twice'
    """

    name: str
    run: Callable

    def __post_init__(self):
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise ReachsafeError(f"a stage's name must be an identifier, got {self.name!r}")


@dataclasses.dataclass(frozen=True)
class StageOutput:
    """A stage's output when later stages need more than its JSON.

    Attributes
    ----------
    json
        What results.json holds under the stage's name.
    data
        What the stages after it get (``context.outputs[name].data``): any object.

    Examples
    --------
    >>> from reachsafe.study import StageOutput
    >>> StageOutput({"n": 3}, data=[1, 2, 3]).to_json()
    {'n': 3}
    """

    json: dict
    data: object = None

    def to_json(self) -> dict:
        return self.json


@dataclasses.dataclass(frozen=True)
class Study:
    """A case study: the model's level sets, the problem, the system, what to estimate and the case's own stages;
    ``run_study`` runs it (and ``reachsafe <case>`` on the command line, through a ``CaseEntry``).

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
        E_spec(d) of the model, a ``SafeSets`` (a ``ModelSafeSets`` or a case's own); None when the case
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
    stages
        The case's own ``Stage``s, run in order after the study's own steps: independent references,
        further estimates (another system, another perception) on the same workers, a study of their own
        (``context.run``), replays, comparisons, figures.
    figure
        ``fn(study, result) -> matplotlib Figure`` for the case's own figure.
    shift_exact
        V^d = V^0 - d holds for the case's sets, so the area curve comes from one solve.

    Raises
    ------
    ReachsafeError
        An unknown metric, safe sets at a metric not estimated, a guarantee check without d_b, model sets that
        lack a part of ``SafeSets``, a stage whose name is taken.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe import FilteredNominal, OpenLoopUniform, Problem, SafetyFilter, Study, UniformInitialStates
    >>> from reachsafe.cases.examples import quadrotor_level_sets
    >>> model_sets = quadrotor_level_sets()
    >>> model = model_sets.system
    >>> from reachsafe.cases.quadrotor import VerticalQuadrotor
    >>> nominal = OpenLoopUniform(lo=jnp.zeros(1), hi=jnp.ones(1), horizon=10)
    >>> filtered = FilteredNominal(SafetyFilter(model_sets.tube(0.0), model), nominal)
    >>> falling = Problem(model, UniformInitialStates(jnp.array([0.6, -5.0]), jnp.array([3.4, 5.0]), model_sets.spec),
    ...                   nominal, 10, feasible_scheme=filtered)
    >>> study = Study("weaker", falling, VerticalQuadrotor(k=10.8), metrics=("d_a", "d_b"), model_sets=model_sets,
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
    stages: tuple = ()
    figure: Callable | None = None
    shift_exact: bool = True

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
        taken = set(RESULT_KEYS) | set(METRICS)
        for stage in self.stages:
            if not isinstance(stage, Stage):
                raise ReachsafeError(f"study {self.name!r}: stages must be Stage objects, got {stage!r}")
            if stage.name in taken:
                raise ReachsafeError(f"study {self.name!r}: a stage may not be named {stage.name!r}, a key "
                                     "results.json already has (run_study's own, a metric's or an earlier stage's)")
            taken.add(stage.name)

    def get_problem(self) -> Problem:
        return self.problem() if callable(self.problem) else self.problem


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """How ``run_study`` runs a study: its seed, where a black box executes, its checkpoints, its progress bars
    and its search for the worst pair. Checked when made.

    Parameters
    ----------
    seed
        Every sample i uses ``fold_in(PRNGKey(seed), i)``; the guarantee check uses seed + 1.
    executor
        Where a black-box system runs (``reachsafe.executors.Workers`` or any Executor).
    sample_timeout
        Seconds after which a black-box execution is a failure.
    checkpoint_dir
        Folder of per-metric checkpoints (black-box systems; the stages' executions too, through their
        ``StudyContext``): a rerun resumes from them.
    progress
        Progress bars.
    falsify
        A budget of system executions for a search of the worst pair (``reachsafe.falsification``, started
        from SPEC's largest witnesses and from the boundary of E_spec(d^b)): adds d_f, E_spec(max(d_b, d_f))
        with its area and leak, and the search's witness and trace. d_f is a lower bound on the worst
        case, not a sampled estimate.
    falsify_method
        "cma" or "cross_entropy".

    Raises
    ------
    ReachsafeError
        A bad seed, budget or method.

    Examples
    --------
    >>> from reachsafe import RunSettings
    >>> RunSettings(seed=3, falsify=40).falsify_method
    'cma'
    """

    seed: int = 0
    executor: object = None
    sample_timeout: float | None = None
    checkpoint_dir: Path | None = None
    progress: bool = False
    falsify: int | None = None
    falsify_method: str = "cma"

    def __post_init__(self):
        object.__setattr__(self, "seed", check_seed(self.seed))
        if self.falsify is not None:
            check_positive_int("falsification budget", self.falsify)
        if self.falsify_method not in falsification.METHODS:
            raise ReachsafeError(f"unknown falsification method {self.falsify_method!r}; "
                                 f"choose one of {list(falsification.METHODS)}")
        if self.checkpoint_dir is not None:
            object.__setattr__(self, "checkpoint_dir", Path(self.checkpoint_dir))

    def oracle(self, system):
        """``system`` as an oracle that runs on these workers, with this timeout and these progress bars."""
        return as_oracle(system, executor=self.executor, sample_timeout=self.sample_timeout,
                         progress=self.progress)


@dataclasses.dataclass(frozen=True)
class StudyContext:
    """What a study's stages are given: the run's study, scenario size, seed and problem, its estimates, the
    outputs of the stages run so far, and its workers and checkpoints, so that further estimates (another
    system, another perception), searches and whole studies resume and parallelise like the main ones.

    Attributes
    ----------
    study, size, settings, problem
        The run's (its seed is ``settings.seed``, also ``seed``).
    estimates
        Metric name -> the study's own ``Estimate``.
    falsification
        The run's search for the worst pair of its own problem (``RunSettings(falsify=...)``), or None.
    outputs
        Stage name -> output, for the stages run before this one.
    files
        Files the study writes besides results.json: relative path -> a matplotlib Figure or an RGB image.

    Examples
    --------
    >>> from reachsafe import RunSettings, Stage, run_study
    >>> from reachsafe.cases.examples import quadrotor_study
    >>> study = quadrotor_study()
    >>> import dataclasses
    >>> stage = Stage("counted", lambda context: {"n": context.n, "seed": context.seed})
    >>> run_study(dataclasses.replace(study, stages=(stage,)), 50, RunSettings(seed=1)).stages["counted"]
    {'n': 50, 'seed': 1}
    """

    study: Study
    size: Scenario
    settings: RunSettings
    problem: Problem
    estimates: dict
    falsification: Falsification | None
    outputs: dict = dataclasses.field(default_factory=dict)
    files: dict = dataclasses.field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.size.n

    @property
    def seed(self) -> int:
        return self.settings.seed

    def checkpoint(self, name: str, seed: int, oracle) -> Checkpoint | None:
        """The checkpoint of the run's execution ``name`` (keyed by the study's settings and name, ``name``, the
        seed and N), or None where the run keeps none or ``oracle`` is a JAX system (seconds, vectorised)."""
        folder = self.settings.checkpoint_dir
        if folder is None or isinstance(oracle, JaxOracle):
            return None
        return Checkpoint(folder / f"{name}.jsonl", {**self.study.settings, "study": self.study.name,
                                                    "estimate": name, "seed": seed, "n": self.n})

    def oracle(self, system):
        return self.settings.oracle(system)

    def estimate(self, name: str, system, problem: Problem | None = None, distance=SpecDistance()) -> Estimate:
        """``distance`` (d^b by default) of ``system`` for ``problem`` (this run's by default) with this run's size
        and seed (the same scenarios), on this run's workers, checkpointed as ``name``."""
        oracle = self.oracle(system)
        return estimate(self.problem if problem is None else problem, oracle, distance=distance, size=self.size,
                        seed=self.seed, checkpoint=self.checkpoint(name, self.seed, oracle))

    def falsify(self, name: str, system, problem: Problem, *, d: float = 0.0, starts=None, seed: int | None = None):
        """A search like the run's own falsification (its budget and method) of ``system`` for ``problem`` over
        U_phi(e; d), on this run's workers, checkpointed as ``name``; None where the run was not asked to
        falsify."""
        if self.falsification is None:
            return None
        oracle = self.oracle(system)
        seed = self.seed if seed is None else seed
        return falsification.falsify(problem, oracle, budget=self.falsification.budget,
                                     method=self.settings.falsify_method, seed=seed, d=d, starts=starts,
                                     checkpoint=self.checkpoint(name, seed, oracle))

    def run(self, study: Study) -> "StudyResult":
        """``study`` run like this one (same size, seed, workers and falsification budget), its checkpoints in a
        folder of its own name; its files join this run's under that folder."""
        folder = self.settings.checkpoint_dir
        result = run_study(study, self.size, dataclasses.replace(
            self.settings, checkpoint_dir=None if folder is None else folder / study.name,
            falsify=None if self.falsification is None else self.falsification.budget))
        self.files.update({f"{study.name}/{path}": file for path, file in result.files.items()})
        return result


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
    stages
        Stage name -> its output, as the stage returned it (results.json: its JSON under the same name).
    timings
        Seconds per step: the study's own and one per stage.
    masks
        Set name -> grid mask over X0 (not in JSON; for figures; none where the sets exceed one mask).
    model_sets
        The study's model sets (not in JSON; for figures of sets beyond one mask).
    files
        Relative path -> Figure or RGB image, written next to results.json (not in JSON).
    falsification
        The search for the worst pair, where asked for (``RunSettings(falsify=...)``): its d_f is
        in ``distances`` and E_spec(max(d_b, d_f)) is the set ``E_spec_d_f``.

    Examples
    --------
    >>> from reachsafe import RunSettings, run_study
    >>> from reachsafe.cases.examples import quadrotor_study
    >>> study = quadrotor_study()
    >>> result = run_study(study, 200, RunSettings(seed=0))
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
    stages: dict
    timings: dict
    masks: dict = dataclasses.field(repr=False, default_factory=dict)
    model_sets: object = dataclasses.field(repr=False, default=None)
    files: dict = dataclasses.field(repr=False, default_factory=dict)
    falsification: Falsification | None = None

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
        for name, output in self.stages.items():
            if isinstance(output, StudyResult):
                notes += [f"{name}: {note}" for note in output.warnings()]
        return notes

    def to_json(self, max_witnesses: int = 100) -> dict:
        """JSON-ready results (non-finite floats as strings): the study's own keys (``RESULT_KEYS``), the
        distances by metric, and each stage's output under its name."""
        counts = {est.metric: {k: v for k, v in est.summary().items() if k not in ("witnesses", "metric")}
                  for est in self.estimates.values()}
        spec = self.estimates.get("d_b")
        return jsonable({
            "study": self.name, "settings": self.settings, "eps": self.eps, "beta": self.beta,
            "n_samples": self.n_samples, "seed": self.seed, **self.distances, "area": self.areas, "leak": self.leaks,
            "contained": self.contained, "guarantee": self.guarantee,
            "area_curve": {k: np.asarray(v).tolist() for k, v in self.area_curve.items()},
            "shift_check": self.shift_check, "counts": counts,
            "witnesses": [] if spec is None else spec.summary(max_witnesses=max_witnesses)["witnesses"],
            **({} if self.falsification is None else {"falsification": self.falsification.summary()}),
            **{name: output.to_json() if hasattr(output, "to_json") else output
               for name, output in self.stages.items()},
            "warnings": self.warnings(), "timings": self.timings})


def run_study(study: Study, size=None, settings: RunSettings = RunSettings()) -> StudyResult:
    """Run ``study``: its level sets, every metric (same seed for all), E_spec(d) at each estimate, leaks,
    containment, the guarantee check and the area curve, then the study's stages in order.

    Parameters
    ----------
    size
        The scenario size: a ``Scenario`` (eps, beta, with N = N(eps, beta) of eq. (13)) or N.
    settings
        Seed, workers, checkpoints, progress and falsification (``RunSettings``).

    Returns
    -------
    StudyResult

    Raises
    ------
    ReachsafeError
        A bad size, settings that are not ``RunSettings``, falsification without d_b, a non-finite distance
        where a set is solved at it, any error of the estimators or the stages.

    Examples
    --------
    >>> from reachsafe import RunSettings, run_study
    >>> from reachsafe.cases.examples import quadrotor_study
    >>> study = quadrotor_study()
    >>> result = run_study(study, 200, RunSettings(seed=0))
    >>> result.areas["E_spec_d_b"] <= result.areas["E_spec_0"]    # a tightened spec only shrinks the set
    True
    """
    size = Scenario.of(size)
    if not isinstance(settings, RunSettings):
        raise ReachsafeError(f"run_study's settings must be RunSettings, got {settings!r}")
    falsify = settings.falsify
    if falsify is not None and "d_b" not in study.metrics:
        raise ReachsafeError(f"study {study.name!r}: falsification starts from SPEC's witnesses and needs d_b")
    clock = Clock(tqdm.tqdm(total=len(study.metrics) + 3 + len(study.stages) + (falsify is not None),
                            desc=study.name, disable=not settings.progress, leave=False))
    problem = level_sets(study, falsify is not None)
    clock.lap("level_sets")
    context = StudyContext(study, size, settings, problem, {}, None)
    oracle = context.oracle(study.system)
    estimates(context, oracle, clock)
    guarantee = guarantee_check(context, oracle)
    clock.lap("guarantee_check")
    distances = {name: est.value for name, est in context.estimates.items()}
    if falsify is not None:
        context = worst_pair(context, oracle, falsify)
        distances["d_f"] = context.falsification.value
        clock.lap("falsification")
    sets = safe_sets(study, distances, context.falsification is not None)
    clock.lap("resolve")
    for stage in study.stages:
        context.outputs[stage.name] = stage.run(context)
        clock.lap(stage.name)
    clock.bar.close()
    return StudyResult(name=study.name, settings=study.settings, n_samples=size.n, eps=size.eps, beta=size.beta,
                       seed=settings.seed, estimates=context.estimates, distances=distances, areas=sets.areas,
                       leaks=sets.leaks, contained=sets.contained, guarantee=guarantee, area_curve=sets.curve,
                       shift_check=sets.shift_check, stages=dict(context.outputs), timings=clock.timings,
                       masks=sets.masks, model_sets=study.model_sets, files=context.files,
                       falsification=context.falsification)


@dataclasses.dataclass
class Clock:
    """The seconds of each step of a run (``timings``), and its progress bar."""

    bar: object
    timings: dict = dataclasses.field(default_factory=dict)
    last: float = dataclasses.field(default_factory=time.perf_counter)

    def lap(self, step: str) -> None:
        now = time.perf_counter()
        self.timings[step] = round(now - self.last, 3)
        self.last = now
        self.bar.set_postfix_str(step)
        self.bar.update()


def level_sets(study: Study, falsify: bool) -> Problem:
    """The model's (and the system's) value tubes at d = 0, then the sampling problem (which may need them)."""
    solve_concurrently([(s, 0.0) for s in (study.model_sets, study.system_sets) if s is not None])
    problem = study.get_problem()
    if falsify:
        search_size(problem)  # a problem without a search space is refused before any system execution
    return problem


def estimates(context: StudyContext, oracle, clock: Clock) -> None:
    """Every metric of the study (same seed for all), checkpointed, into ``context.estimates``."""
    for name in context.study.metrics:
        step, distance, sampler = METRICS[name]
        context.estimates[name] = estimate(context.problem, oracle, distance=distance, sampler=sampler,
                                           size=context.size, seed=context.seed,
                                           checkpoint=context.checkpoint(name, context.seed, oracle))
        clock.lap(step)


def guarantee_check(context: StudyContext, oracle) -> dict | None:
    """Proposition 3 checked: the fraction of N fresh samples (seed + 1) whose distance exceeds d^b."""
    if not context.study.guarantee_check:
        return None
    fresh = (context.seed + 1) % (MAX_SEED + 1)
    fraction = exceedance(context.problem, oracle, context.estimates["d_b"].value, n=context.n, seed=fresh,
                          checkpoint=context.checkpoint("guarantee", fresh, oracle))
    return {"fresh_samples": context.n, "fresh_seed": fresh, "exceed_fraction": fraction, "eps": context.size.eps}


def worst_pair(context: StudyContext, oracle, budget: int) -> StudyContext:
    """The search for the worst pair, from SPEC's largest witnesses and the boundary of E_spec(d^b)."""
    study = context.study
    starts = starts_for(context.problem, context.estimates["d_b"], study.model_sets, FALSIFY_STARTS)
    found = falsification.falsify(context.problem, oracle, budget=budget, method=context.settings.falsify_method,
                                  seed=context.seed, starts=starts,
                                  checkpoint=context.checkpoint("falsification", context.seed, oracle))
    return dataclasses.replace(context, falsification=found)


@dataclasses.dataclass(frozen=True)
class SafeSetsFound:
    """E_spec(d) of the model at each estimate (and E_S, where the system's sets are known): masks, areas of X0,
    leaks outside E_S, containment, the area curve and the shift check."""

    masks: dict
    areas: dict
    leaks: dict
    contained: dict
    curve: dict
    shift_check: dict


def safe_sets(study: Study, distances: dict, falsified: bool) -> SafeSetsFound:
    """E_spec(0) and E_spec(d) at every estimate the study asks for (and at max(d^b, d^f) where falsified),
    re-solved; their areas, leaks and containment in E_S where it is known."""
    sets = study.model_sets
    if sets is None:
        return SafeSetsFound({}, {}, {}, {}, {}, {})
    at = _set_distances(study, distances, falsified)
    solve_concurrently([(sets, d) for d in at.values()])
    ds = np.linspace(0.0, 1.25 * max([d for d in at.values()] + [1e-9]), CURVE_POINTS)
    shift_check = {m: sets.shift_error(distances[m]) for m in study.safe_sets_at} if study.shift_exact else {}
    if not getattr(sets, "writes_masks", True):  # sets beyond one mask (a 6-D product): areas only
        return SafeSetsFound({}, {key: sets.area(d) for key, d in at.items()}, {}, {},
                             {"d": ds, "area": sets.area_curve(ds)}, shift_check)
    masks = {key: sets.safe_set(d) for key, d in at.items()}
    if study.system_sets is not None:
        masks["E_S"] = study.system_sets.safe_set(0.0)
    areas = {key: area_fraction(mask, sets.region) for key, mask in masks.items()}
    leaks, inside = {}, {}
    if "E_S" in masks:
        truth = masks["E_S"]
        leaks = {key: area_fraction(mask & ~truth, sets.region) for key, mask in masks.items() if key != "E_S"}
        inside = {f"{key}_in_E_S": contained(mask, truth) for key, mask in masks.items() if key != "E_S"}
    return SafeSetsFound(masks, areas, leaks, inside, {"d": ds, "area": sets.area_curve(ds)}, shift_check)


def _set_distances(study: Study, distances: dict, falsified: bool) -> dict:
    """Set name -> the d it is solved at: 0, each of ``safe_sets_at``, and max(d^b, d^f) where falsified (the set
    certified against the worst pair found as well)."""
    at = {"E_spec_0": 0.0, **{f"E_spec_{m}": distances[m] for m in study.safe_sets_at}}
    if falsified:
        at["E_spec_d_f"] = max(distances["d_b"], distances["d_f"])
    for key, d in at.items():
        if not math.isfinite(d):
            raise ReachsafeError(f"{key}: the distance is not finite ({d}); oracle failures make it unknown")
    return at
