"""The system S as an oracle (paper, Assumption 1): given an environment and a controller, it returns the output
trajectory.

``JaxOracle`` wraps a JAX-traceable ``System`` and runs a whole batch vectorised (vmap + lax.scan).
``CallableOracle`` wraps a black box: a Python callable ``fn(x0, policy, horizon, **scenario) -> outputs
(H+1, n_y)``, or a ``Simulator`` with per-worker state. ``policy(observation, t) -> u`` is a picklable
``Policy`` acting on what the simulator observes (its own state, or a perception estimate); ``scenario`` are
the environment's parameters (none for most cases). Samples run in the calling thread or on ``Workers``
(threads, processes, a Dask cluster); results are stored by sample index, so they do not depend on the path.

A call that raises, times out, returns the wrong shape or non-finite numbers, or whose worker dies twice, is a
failure: its outputs become NaN, which the metric counts and treats as a violation (never as safe).
"""

import abc
import concurrent.futures
import dataclasses
import functools
import hashlib
import multiprocessing
import os
import pickle
import threading
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import tqdm

from reachsafe.controllers import ControlScheme
from reachsafe.errors import HarnessError, ReachsafeError, SystemFailure, brief, check_finite
from reachsafe.executors import Workers, resolve
from reachsafe.runtime import require_x64
from reachsafe.systems import System, rollout


@dataclasses.dataclass(frozen=True)
class OracleRun:
    """Outputs of a batch of executions: (N, H+1, n_y) with NaN rows for failures, and per-sample failure
    messages (None where the execution succeeded or was not needed)."""

    outputs: np.ndarray
    failures: tuple

    @property
    def failed(self) -> np.ndarray:
        return np.array([f is not None for f in self.failures], dtype=bool)


@dataclasses.dataclass(frozen=True)
class Batch:
    """What an oracle executes: controller i is ``scheme`` with the i-th entry of ``params`` for the spec
    tightened by ``d``, from ``x0s[i]`` in scenario ``scenarios`` (dict of arrays with leading axis N).

    Parameters
    ----------
    scheme : ControlScheme
    params : pytree of arrays with leading axis N
    d : float
    x0s : array (N, n_x)
    scenarios : dict of arrays (N, ...)
    indices : array (N,)
        Sample indices, for messages and checkpoints.
    periodic : tuple of (dimension, lo, hi)
        The model's periodic state coordinates: policies wrap observations into them.
    horizon : int, optional
        H: the steps 0..H-1 at which a policy may be called (None: not checked).

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> import numpy as np
    >>> from reachsafe import OpenLoopUniform
    >>> from reachsafe.oracles import Batch
    >>> nominal = OpenLoopUniform(lo=-jnp.ones(1), hi=jnp.ones(1), horizon=3)
    >>> batch = Batch(nominal, jnp.zeros((2, 3, 1)), 0.0, np.zeros((2, 2)), {}, np.arange(2), horizon=3)
    >>> batch.policy(1)(np.zeros(2), 0)
    array([0.])
    """

    scheme: ControlScheme
    params: object
    d: float
    x0s: np.ndarray
    scenarios: dict
    indices: np.ndarray
    """Sample indices, for messages and checkpoints."""
    periodic: tuple = ()
    """The model's periodic state coordinates ``(dimension, lo, hi)``: policies wrap observations into them."""
    horizon: int | None = None
    """H: the steps 0..H-1 at which a policy may be called (None: not checked)."""

    def policy(self, i: int) -> "Policy":
        return Policy(self.scheme, jax.tree_util.tree_map(lambda leaf: np.asarray(leaf[i]), self.params), self.d,
                      self.periodic, self.horizon)

    def scenario(self, i: int) -> dict:
        return {k: np.asarray(v[i]) for k, v in self.scenarios.items()}


class Oracle(abc.ABC):
    """The system under test, as the estimators call it: ``run`` executes a ``Batch`` of controllers.

    Make one with ``as_oracle`` (a JAX ``System`` becomes a ``JaxOracle``, a callable or ``Simulator`` a
    ``CallableOracle``); subclass it only for a new way of executing whole batches.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe import LinearSystem
    >>> from reachsafe.oracles import as_oracle
    >>> type(as_oracle(LinearSystem(jnp.eye(1), jnp.eye(1), 0.1))).__name__
    'JaxOracle'
    """

    @abc.abstractmethod
    def run(self, batch: Batch, horizon: int, n_outputs: int, todo, on_result=None) -> OracleRun:
        """Execute the samples at the positions ``todo`` of ``batch`` (the others need no execution: null
        controllers, or samples already in a checkpoint). ``on_result(position, outputs, failure)`` is called in
        the calling thread as each sample finishes."""


@dataclasses.dataclass(frozen=True)
class Policy:
    """One controller as plain data: ``policy(observation, t) -> u`` (NumPy, (n_u,)).

    It holds no closures, so it pickles to process pools and Dask workers; a perception-in-the-loop simulator
    calls it with its own estimate of the state. Angles in the observation are wrapped into the model's range
    first (a simulator may let a heading grow).

    Parameters
    ----------
    scheme : ControlScheme
    params : pytree of NumPy arrays
        One sample's controller parameters.
    d : float
        The tightening of the spec the controller keeps (for a safety filter).
    periodic : tuple of (dimension, lo, hi)
        The model's periodic state coordinates.
    horizon : int, optional
        H: calls at t outside 0..H-1 are refused.

    Raises
    ------
    HarnessError
        A call at a step outside 0..H-1, or a controller that fails on the observation: reachsafe's side of the
        loop, never counted as the system's violation.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> import numpy as np
    >>> from reachsafe import OpenLoopUniform
    >>> from reachsafe.oracles import Policy
    >>> policy = Policy(OpenLoopUniform(lo=-jnp.ones(1), hi=jnp.ones(1), horizon=2), np.array([[0.5], [-0.5]]),
    ...                 0.0, horizon=2)
    >>> policy(np.zeros(2), 1)
    array([-0.5])
    >>> policy(np.zeros(2), 2)
    Traceback (most recent call last):
    reachsafe.errors.HarnessError: the policy was called at step t = 2, outside 0..1: ...
    """

    scheme: ControlScheme
    params: object
    d: float
    periodic: tuple = ()
    horizon: int | None = None

    def __call__(self, observation, t):
        if self.horizon is not None and not (np.ndim(t) == 0 and float(t) == int(t) and 0 <= t < self.horizon):
            raise HarnessError(f"the policy was called at step t = {t!r}, outside 0..{self.horizon - 1}: a "
                               f"controller of an H = {self.horizon} step spec has no control there (a simulator "
                               "that runs longer than the horizon, or passes time in seconds, would reuse the last "
                               "control without a word)")
        try:
            x = np.array(observation, dtype=float)
            for dim, lo, hi in self.periodic:
                x[dim] = lo + np.mod(x[dim] - lo, hi - lo)
            return np.asarray(_control(self.scheme, self.params, jnp.asarray(x), t, self.d))
        except Exception as err:  # reachsafe's side of the loop failed: not something the system did
            raise HarnessError(f"the controller failed at step t = {t!r} on an observation of shape "
                               f"{np.shape(observation)} ({type(err).__name__}: {str(err)[:200]}): a bug in the "
                               "simulator's call of the policy or in reachsafe, not the system") from None


@jax.jit
def _control(scheme, params, x, t, d):
    return scheme.control(params, x, t, d)


@dataclasses.dataclass(frozen=True)
class JaxOracle(Oracle):
    """A JAX-traceable system, run on the whole batch at once (it does not see scenario parameters);
    non-finite outputs are failures.

    Parameters
    ----------
    system : System

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe import LinearSystem
    >>> from reachsafe.oracles import JaxOracle
    >>> JaxOracle(LinearSystem(jnp.eye(2), jnp.eye(2), 0.1)).system.dt
    0.1
    """

    system: System

    def run(self, batch, horizon, n_outputs, todo, on_result=None):
        # the whole batch in one vectorised call: cheaper than skipping the samples that need no execution
        outputs = np.asarray(_run_batch(self.system, horizon, batch.scheme, batch.params, jnp.asarray(batch.d),
                                        jnp.asarray(batch.x0s)))
        finite = np.all(np.isfinite(outputs), axis=(1, 2))
        failures = [None] * len(outputs)
        for i in todo:
            failures[i] = None if finite[i] else f"sample {batch.indices[i]}: the system returned non-finite outputs"
            if on_result is not None:
                on_result(i, outputs[i] if finite[i] else None, failures[i])
        return OracleRun(np.where(finite[:, None, None], outputs, np.nan), tuple(failures))


@functools.partial(jax.jit, static_argnames=("system", "horizon"))
def _run_batch(system, horizon, scheme, params, d, x0s):
    def one(p, x0):
        xs, _ = rollout(system, lambda x, t: scheme.control(p, x, t, d), x0, horizon)
        return jax.vmap(system.output)(xs)
    return jax.vmap(one)(params, x0s)


class Simulator(abc.ABC):
    """A black-box system whose workers hold state that cannot be pickled (a physics client, a simulator
    instance). ``open()`` runs once per worker (thread or process) and its result is passed to every ``run``
    on that worker; the ``Simulator`` itself must pickle. Raise ``SystemFailure`` from ``run`` for a failure of
    the system itself (any other exception is a failure too, and one on every sample stops the run as a
    ``HarnessError``).

    Examples
    --------
    >>> import numpy as np
    >>> from reachsafe import Simulator
    >>> class Drifting(Simulator):
    ...     def open(self):
    ...         return {"runs": 0}                      # e.g. a physics client, one per worker
    ...     def run(self, state, x0, policy, horizon, **scenario):
    ...         state["runs"] += 1
    ...         return np.array([x0 + 0.1 * t for t in range(horizon + 1)])
    >>> Drifting().run(Drifting().open(), np.zeros(1), None, 2)[:, 0]
    array([0. , 0.1, 0.2])
    """

    def open(self):
        """Create this worker's state (default: none)."""
        return None

    @abc.abstractmethod
    def run(self, state, x0, policy, horizon: int, **scenario):
        """Outputs (H+1, n_y) of one execution from ``x0`` under ``policy`` in ``scenario``."""


@dataclasses.dataclass(frozen=True)
class _Function(Simulator):
    fn: Callable

    def run(self, state, x0, policy, horizon, **scenario):
        return self.fn(x0, policy, horizon, **scenario)


@dataclasses.dataclass(frozen=True)
class CallableOracle(Oracle):
    """A black-box system: a callable ``fn(x0, policy, horizon, **scenario) -> outputs (H+1, n_y)`` or a
    ``Simulator``. A call that raises, times out, returns the wrong shape or non-finite numbers is an oracle
    failure and counts as a violation.

    Parameters
    ----------
    fn : callable or Simulator
        The system.
    executor : optional
        None (the calling thread), a ``Workers``, or any ``concurrent.futures.Executor`` (a thread or process
        pool, ``distributed.Client(...).get_executor()``).
    workers : int
        Shorthand for ``executor=Workers.threads(workers)``.
    sample_timeout : float, optional
        Seconds after which one execution is recorded as a failure (None: no limit); its clock starts once the
        controller is compiled.
    chunk : int, optional
        Samples per task (default: about eight tasks per worker, at most 16 samples each).
    progress : bool
        Show a progress bar (samples done, rate, time left).

    Raises
    ------
    ReachsafeError
        ``fn`` neither callable nor a ``Simulator``, a non-positive ``sample_timeout``.

    Examples
    --------
    >>> import numpy as np
    >>> from reachsafe.oracles import CallableOracle
    >>> def real(x0, policy, horizon):
    ...     return np.array([x0[:1] + 0.1 * float(policy(x0, t)[0]) * t for t in range(horizon)] + [x0[:1]])
    >>> CallableOracle(real, sample_timeout=5.0).simulator.fn is real
    True
    """

    fn: Callable | Simulator
    executor: object = None
    workers: int = 1
    sample_timeout: float | None = None
    chunk: int | None = None
    progress: bool = False

    def __post_init__(self):
        if not callable(self.fn) and not isinstance(self.fn, Simulator):
            raise ReachsafeError(f"the system must be callable or a Simulator, got {type(self.fn).__name__}")
        if self.sample_timeout is not None and check_finite("sample timeout", self.sample_timeout) <= 0:
            raise ReachsafeError(f"sample timeout must be positive, got {self.sample_timeout!r}")

    @property
    def simulator(self) -> Simulator:
        return self.fn if isinstance(self.fn, Simulator) else _Function(self.fn)

    def run(self, batch, horizon, n_outputs, todo, on_result=None):
        todo = [int(i) for i in todo]
        outputs = np.full((len(batch.x0s), horizon + 1, n_outputs), np.nan)
        failures = [None] * len(batch.x0s)

        first, kinds = sorted(todo)[:HARNESS_SAMPLES], {}

        def record(i, y, failure):
            if i in first:
                kinds[i] = _harness_kind(failure)
                if len(kinds) == HARNESS_SAMPLES and None not in kinds.values() and len(set(kinds.values())) == 1:
                    raise HarnessError(
                        f"the first {HARNESS_SAMPLES} samples all failed the same way ({kinds[i]}): that looks like "
                        "a bug in the simulator's wrapper or in reachsafe, not something the system did, so the run "
                        "stops; fix it, or raise reachsafe.SystemFailure in the simulator to record a failure of "
                        "the system itself (counted as a violation)")
            if y is not None:
                outputs[i] = y
            failures[i] = failure
            if on_result is not None:
                on_result(i, y, failure)
            bar.update()

        simulator = self.simulator
        key = _key(simulator)
        bar = tqdm.tqdm(total=len(todo), desc="system executions", unit="sample", disable=not self.progress,
                        leave=False, smoothing=0.05)
        try:
            if self.executor is None and self.workers == 1:
                for i in todo:
                    record(i, *_execute(simulator, key, batch.policy(i), batch.x0s[i], batch.scenario(i), horizon,
                                        n_outputs, self.sample_timeout, batch.indices[i]))
            else:
                own = self.executor is None
                workers = Workers.threads(self.workers) if own else Workers.wrap(self.executor)
                try:
                    _run_on(workers, simulator, key, batch, horizon, n_outputs, todo, self.sample_timeout,
                            self.chunk, record)
                finally:
                    if own:
                        workers.close()
        finally:
            bar.close()
        return OracleRun(outputs, tuple(failures))


HARNESS_SAMPLES = 3
"""A run whose first this-many samples (by index) all raise the same exception with the same message, or all
return the same wrong shape, stops as a harness bug."""


def _harness_kind(failure: str | None) -> str | None:
    """The part of a failure message that a harness bug repeats on every sample (None: not that kind)."""
    if failure is None:
        return None
    _, _, what = failure.partition(": ")
    return what if what.startswith(("the oracle raised", "the oracle returned shape")) else None


def _run_on(workers: Workers, simulator, key, batch, horizon, n_outputs, todo, timeout, chunk, record):
    """Run ``todo`` on the workers in chunks; a chunk whose worker died is retried sample by sample once."""
    dispatch = _Dispatch(workers, simulator, key, batch, horizon, n_outputs, timeout)
    retry, ending = dispatch.in_chunks(todo, chunk or max(1, min(16, len(todo) // (8 * workers.size) or 1)), record)
    dispatch.one_at_a_time(retry, ending, record)


class _Dispatch:
    """One oracle run's samples on the workers: the simulator and the scheme shared once, the samples sent in
    chunks, and the samples of a chunk whose worker died sent again one at a time."""

    def __init__(self, workers: Workers, simulator, key, batch, horizon, n_outputs, timeout):
        self.workers, self.simulator, self.key, self.batch = workers, simulator, key, batch
        self.horizon, self.n_outputs, self.timeout = horizon, n_outputs, timeout
        try:
            self.shared = self.share()
        except Exception as err:  # pickling for other processes failed: say so before any sample runs
            raise ReachsafeError(f"the system or controller cannot be sent to the workers ({brief(err)}); define "
                                 "the simulator at module level, or use threads") from None

    def share(self):
        """The simulator and the scheme, sent to each worker once for all estimates that use them."""
        return self.workers.share((self.simulator, self.batch.scheme), key=(self.key, id(self.batch.scheme)))

    def submit(self, positions):
        batch = self.batch
        items = [(i, int(batch.indices[i]), jax.tree_util.tree_map(lambda leaf: np.asarray(leaf[i]), batch.params),
                  np.asarray(batch.x0s[i]), batch.scenario(i)) for i in positions]
        return self.workers.executor.submit(_run_chunk, self.shared, self.key, float(batch.d), batch.periodic,
                                            items, self.horizon, self.n_outputs, self.timeout)

    def in_chunks(self, todo, size: int, record) -> tuple[list, bool]:
        """Every chunk of ``size`` samples submitted and recorded as it finishes. Returns the samples to retry
        (with the error of their chunk) and whether a worker process is to end at its next task (a sample hung
        there)."""
        pending, ending, retry = {}, False, []
        try:
            for start in range(0, len(todo), size):
                positions = todo[start:start + size]
                pending[self.submit(positions)] = positions
            for future in concurrent.futures.as_completed(list(pending)):
                positions = pending.pop(future)
                try:
                    results, hung = future.result()
                    ending |= hung
                except HarnessError:
                    raise
                except Exception as err:  # the worker died or the task could not run: retry these samples once
                    retry.extend((i, err) for i in positions)
                    continue
                for i, y, failure in results:
                    record(i, y, failure)
        finally:
            for future in pending:
                future.cancel()
        return retry, ending

    def one_at_a_time(self, retry, ending: bool, record) -> None:
        """The samples of failed chunks, one at a time (a sample that kills its worker takes no other with it),
        the pool restarted where it broke; a sample that fails again is recorded as a failure."""
        broken = ending or any(isinstance(err, concurrent.futures.BrokenExecutor) for _, err in retry)
        for i, first in retry:
            if broken and self.workers.restart():
                self.shared = self.share()
            try:
                [(_, y, failure)], broken = self.submit([i]).result()
            except HarnessError:
                raise
            except Exception as err:
                broken = isinstance(err, concurrent.futures.BrokenExecutor)
                y, failure = None, (f"sample {self.batch.indices[i]}: the worker failed twice "
                                    f"({brief(first, innermost=False)}; then {brief(err, innermost=False)})")
            record(i, y, failure)


def _key(simulator) -> str:
    """Identifies a simulator's per-worker state: its pickled content (the same on every worker), or its id for
    one that does not pickle (threads only)."""
    try:
        return hashlib.sha256(pickle.dumps(simulator)).hexdigest()
    except Exception:
        return f"id-{id(simulator)}"


_LOCAL = threading.local()


def _worker_state(simulator: Simulator, key: str):
    """This worker thread's state for ``simulator`` (opened on first use)."""
    states = getattr(_LOCAL, "states", None)
    if states is None:
        states = _LOCAL.states = {}
    if key not in states:
        states[key] = simulator.open()
    return states[key]


def _forget_state(key: str) -> None:
    getattr(_LOCAL, "states", {}).pop(key, None)


_HUNG = {"in_this_process": False}


def _run_chunk(shared, key, d, periodic, items, horizon, n_outputs, timeout):
    """A task: run the samples ``items`` (position, sample index, params, x0, scenario) on this worker.

    A worker *process* in which a sample hung (its thread cannot be stopped) ends itself when its next task
    arrives -- after taking the task off the queue, never while it holds the queue's lock -- so the hung
    computation does not keep a core busy for the rest of the run; that task fails like a dead worker's and
    its samples are run again elsewhere. Returns (results, whether this worker process is now to end)."""
    if _HUNG["in_this_process"] and multiprocessing.parent_process() is not None:
        os._exit(75)
    require_x64("running samples on a worker")
    simulator, scheme = resolve(shared)
    results = [(i, *_execute(simulator, key, Policy(scheme, params, d, periodic, horizon), x0, scenario, horizon,
                             n_outputs, timeout, index)) for i, index, params, x0, scenario in items]
    return results, _HUNG["in_this_process"] and multiprocessing.parent_process() is not None


def _execute(simulator, key, policy, x0, scenario, horizon, n_outputs, timeout, index):
    """One execution with its checks: (outputs, None) or (None, failure message)."""
    state = _worker_state(simulator, key)

    def call():
        return simulator.run(state, np.array(x0, dtype=float), policy, horizon, **scenario)

    try:
        if timeout is None:
            y = call()
        else:
            _warm(policy, x0)
            y = _with_timeout(call, timeout)
        y = np.asarray(y, dtype=float)
    except _Timeout:
        _forget_state(key)  # the hung call may still hold this worker's simulator: open a fresh one
        _HUNG["in_this_process"] = True
        return None, f"sample {index}: the oracle did not return within {timeout:g} s"
    except HarnessError:
        raise
    except SystemFailure as err:
        return None, f"sample {index}: the system failed: {brief(err, 240, innermost=False).partition(': ')[2]}"
    except Exception as err:  # a failed execution is recorded, never taken as safe
        return None, f"sample {index}: the oracle raised {brief(err, 240, innermost=False)}"
    if y.shape != (horizon + 1, n_outputs):
        return None, f"sample {index}: the oracle returned shape {y.shape}, expected {(horizon + 1, n_outputs)}"
    if not np.all(np.isfinite(y)):
        return None, f"sample {index}: the oracle returned non-finite outputs"
    return y, None


class _Timeout(Exception):
    pass


def _warm(policy, x0):
    """Call ``policy`` once on ``x0`` before a sample's clock starts: the controller's first call in a worker
    compiles it (seconds on a loaded machine), which is reachsafe's time, not the oracle's. A simulator that
    observes something other than the state compiles it in its own first call instead."""
    try:
        policy(np.array(x0, dtype=float), 0)
    except HarnessError:
        pass


def _with_timeout(call, seconds):
    """Run ``call`` in a daemon thread and give up after ``seconds`` (the thread is abandoned, not killed)."""
    box = {}

    def target():
        try:
            box["value"] = call()
        except BaseException as err:  # re-raised in the caller
            box["error"] = err

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        raise _Timeout
    if "error" in box:
        raise box["error"]
    return box["value"]


def as_oracle(system, **options) -> Oracle:
    """An ``Oracle`` for a JAX ``System``, a Python callable or ``Simulator``, or an ``Oracle``.

    Parameters
    ----------
    system : System, callable, Simulator or Oracle
    **options
        ``CallableOracle``'s options for a callable or ``Simulator`` (``executor``, ``sample_timeout``, ...).

    Returns
    -------
    Oracle
        A ``JaxOracle`` for a ``System``, a ``CallableOracle`` for a callable or ``Simulator``, an ``Oracle`` as
        it is.

    Raises
    ------
    ReachsafeError
        Anything else.

    Examples
    --------
    >>> import numpy as np
    >>> from reachsafe.oracles import as_oracle
    >>> as_oracle(lambda x0, policy, horizon: np.zeros((horizon + 1, 1)), sample_timeout=2.0).sample_timeout
    2.0
    >>> as_oracle(42)
    Traceback (most recent call last):
    reachsafe.errors.ReachsafeError: the system must be a reachsafe System, an Oracle, a Simulator or a callable, ...
    """
    if isinstance(system, Oracle):
        return system
    if isinstance(system, System):
        return JaxOracle(system)
    if isinstance(system, Simulator) or callable(system):
        return CallableOracle(system, **options)
    raise ReachsafeError(f"the system must be a reachsafe System, an Oracle, a Simulator or a callable, "
                         f"got {type(system).__name__}")
