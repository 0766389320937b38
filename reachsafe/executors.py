"""Where black-box executions run: one thread, a thread or process pool, a local Dask cluster, or a remote
Dask scheduler, behind one small ``Workers`` object.

``Workers`` wraps a ``concurrent.futures.Executor`` and adds the two things a simulator that costs a second
per scenario needs: ``share`` (send a large object, such as a safety filter's value tube, to every worker
once instead of with every task) and ``restart`` (replace a pool whose worker process died). Any executor
works, a Dask one included (``distributed.Client(...).get_executor()``); the constructors below build the
common ones. The pools and clusters it starts call ``reachsafe.configure()`` in every worker (64-bit mode, as
in the parent); a user's own executor must do so in its workers (samples refuse to run without it).
"""

import concurrent.futures
import hashlib
import multiprocessing
import os
import pickle
import shutil
import tempfile
import threading
import weakref

import cloudpickle

from reachsafe.errors import ReachsafeError, check_positive_int
from reachsafe.runtime import configure


class Workers:
    """An executor plus how to share data with its workers and how to restart it; make one with ``threads``,
    ``processes``, ``local_cluster`` or ``connect``, and use it as a context manager.

    Parameters
    ----------
    executor : concurrent.futures.Executor
    size : int
        How many tasks it runs at once (the size of chunks of work follows from it).
    factory : callable, optional
        Builds a fresh executor after a worker died (None: the executor cannot be restarted).
    client : distributed.Client, optional
        The client when the executor is Dask's (data is then scattered to workers).
    cluster : optional
        The Dask cluster it started, closed with it.
    owned : bool
        Close the executor (and cluster) on ``close``.
    local_processes : bool
        Its workers are processes of this machine (shared data goes through files).

    Raises
    ------
    ReachsafeError
        A non-positive number of workers; Dask missing for ``local_cluster`` or ``connect``.

    Examples
    --------
    >>> import numpy as np
    >>> from reachsafe import Workers, estimate
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> problem, system = drifting_integrator()
    >>> def real(x0, policy, horizon):          # the problem's system, as a plain Python simulator
    ...     xs = [np.asarray(x0, dtype=float)]
    ...     for t in range(horizon):
    ...         xs.append(xs[-1] + 0.13 * policy(xs[-1], t))
    ...     return np.array(xs)
    >>> with Workers.threads(2) as workers:
    ...     looped = estimate(problem, real, size=50, seed=0, executor=workers)
    >>> looped.value == estimate(problem, system, size=50, seed=0).value     # the same on every path
    True
    """

    def __init__(self, executor, size: int, factory=None, client=None, cluster=None, owned=False,
                 local_processes=False):
        self.executor, self.size, self._factory = executor, size, factory
        self._client, self._cluster, self._owned = client, cluster, owned
        self._local_processes = local_processes
        self._folder: str | None = None  # shared objects' files for local processes, removed on close or exit
        self._shared: dict = {}  # key -> (obj, handle): each object is sent once

    # -- constructors -----------------------------------------------------------------------------------
    @classmethod
    def threads(cls, n: int = 1) -> "Workers":
        check_positive_int("number of workers", n)
        def factory():
            return concurrent.futures.ThreadPoolExecutor(n)
        return cls(factory(), n, factory=factory, owned=True)

    @classmethod
    def processes(cls, n: int) -> "Workers":
        """A pool of ``n`` spawned processes (spawn, not fork: JAX's threads do not survive a fork)."""
        check_positive_int("number of workers", n)

        def factory():
            return concurrent.futures.ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn"),
                                                          initializer=configure)  # 64-bit, like the parent
        return cls(factory(), n, factory=factory, owned=True, local_processes=True)

    @classmethod
    def local_cluster(cls, n: int) -> "Workers":
        """A Dask ``LocalCluster`` of ``n`` single-threaded worker processes (needs ``reachsafe[dask]``)."""
        check_positive_int("number of workers", n)
        distributed = _distributed()
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=":0", silence_logs=40)
        client = distributed.Client(cluster)
        client.register_plugin(_configuring(distributed))
        return cls(client.get_executor(pure=False), n, client=client, cluster=cluster, owned=True)

    @classmethod
    def connect(cls, address: str) -> "Workers":
        """The workers of an existing Dask cluster, through its scheduler at ``address``."""
        distributed = _distributed()
        try:
            client = distributed.Client(address, timeout=20)
        except (OSError, TimeoutError) as err:
            raise ReachsafeError(f"cannot connect to the Dask scheduler at {address!r}: {err}") from None
        client.register_plugin(_configuring(distributed))
        size = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
        return cls(client.get_executor(pure=False), size, client=client, owned=True)

    @classmethod
    def wrap(cls, executor, size: int = 4) -> "Workers":
        """Any user-supplied executor (not closed by reachsafe)."""
        if isinstance(executor, Workers):
            return executor
        if not isinstance(executor, concurrent.futures.Executor):
            raise ReachsafeError(f"executor must be a concurrent.futures.Executor, got {type(executor).__name__}")
        return cls(executor, size)

    @classmethod
    def make(cls, workers: int | None = None, scheduler: str | None = None) -> "Workers | None":
        """What ``--workers N`` and ``--scheduler ADDRESS`` ask for: a Dask cluster of N single-threaded processes
        (a process pool when Dask is not installed), an existing cluster, or None (run in the calling thread)."""
        if workers is not None and scheduler is not None:
            raise ReachsafeError("give either --workers or --scheduler, not both")
        if scheduler is not None:
            return cls.connect(scheduler)
        if workers is None:
            return None
        check_positive_int("number of workers", workers)
        try:
            _distributed()
        except ReachsafeError:
            return cls.processes(workers)
        return cls.local_cluster(workers)

    # -- use --------------------------------------------------------------------------------------------
    def share(self, obj, key=None):
        """A handle to ``obj`` that every task can ``resolve()``: scattered once to each Dask worker, written once
        to a file for local processes, passed as is to threads. Sharing again under the same ``key`` (default:
        the object's identity) reuses the handle."""
        key = id(obj) if key is None else key
        if key in self._shared:
            return self._shared[key][1]
        handle = self._send(obj)
        self._shared[key] = (obj, handle)  # the reference keeps the ids in the key from being reused
        return handle

    def _send(self, obj):
        if self._client is not None:  # a Dask future: as a task argument, Dask puts the object in its place
            return self._client.scatter(obj, broadcast=True, hash=True)
        if self._local_processes:  # cloudpickle, as Dask sends objects: a user's lambda travels by value
            blob = cloudpickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
            if self._folder is None:  # one folder, removed by close, or when the process exits without it
                self._folder = tempfile.mkdtemp(prefix="reachsafe-shared-")
                self._finalizer = weakref.finalize(self, shutil.rmtree, self._folder, ignore_errors=True)
            fd, path = tempfile.mkstemp(dir=self._folder, suffix=".pkl")
            with os.fdopen(fd, "wb") as f:
                f.write(blob)
            return _FileShared(path, hashlib.sha256(blob).hexdigest())
        return _Inline(obj)

    def restart(self) -> bool:
        """Replace a broken executor; False if this one cannot be restarted."""
        if self._factory is None:
            return False
        self.executor.shutdown(wait=False)
        self.executor = self._factory()
        self._shared.clear()
        return True

    def close(self) -> None:
        if self._owned:
            if self._client is None:
                self.executor.shutdown(wait=False, cancel_futures=True)
            else:
                self.executor.shutdown(wait=False)
                self._client.close()
            if self._cluster is not None:
                self._cluster.close()
        if self._folder is not None:
            self._finalizer()  # the shared objects' folder, removed now
            self._folder = None
        self._shared.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ReachsafeError("Dask executors need the optional extra: pip install 'reachsafe[dask]'") from None
    return distributed


def _configuring(distributed):
    """A Dask worker plugin that calls ``configure()`` on every worker (those started later included), so that
    samples run in 64-bit mode there as here."""
    class Configure(distributed.WorkerPlugin):
        def setup(self, worker):
            configure()
    return Configure()


def resolve(shared):
    """The object behind a ``Workers.share`` handle, inside a task."""
    return shared.resolve() if isinstance(shared, _Handle) else shared


class _Handle:
    def resolve(self):
        raise NotImplementedError


class _Inline(_Handle):
    def __init__(self, obj):
        self.obj = obj

    def resolve(self):
        return self.obj


_FILE_CACHE: dict[str, object] = {}
_FILE_LOCK = threading.Lock()


class _FileShared(_Handle):
    def __init__(self, path: str, digest: str):
        self.path, self.digest = path, digest

    def resolve(self):
        with _FILE_LOCK:
            if self.digest not in _FILE_CACHE:
                with open(self.path, "rb") as f:
                    _FILE_CACHE.clear()  # one shared object per worker at a time: the latest study's
                    _FILE_CACHE[self.digest] = pickle.load(f)
            return _FILE_CACHE[self.digest]
