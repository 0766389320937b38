"""The system S as an oracle (paper, Assumption 1): given an initial state and a control policy, it returns
the output trajectory.

``JaxOracle`` wraps a JAX-traceable ``System`` and runs a whole batch vectorised (vmap + lax.scan).
``CallableOracle`` wraps any Python callable (e.g. a third-party simulator)
``fn(x0, policy, horizon) -> outputs (H+1, n_y)``, where ``policy(x, t) -> u`` is the controller acting on
the simulator's own state; it runs sample by sample, looped or in a thread pool, with identical results.
A call that raises, or returns the wrong shape or non-finite numbers, is a failure: its outputs become NaN,
which the metric counts and treats as a violation (never as safe).
"""

import abc
import concurrent.futures
import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.controllers import ControlScheme
from reachsafe.errors import ReachsafeError
from reachsafe.systems import System, rollout


@dataclasses.dataclass(frozen=True)
class OracleRun:
    """Outputs of a batch of executions: (N, H+1, n_y) with NaN rows for failures, and per-sample failure
    messages (None where the execution succeeded)."""

    outputs: np.ndarray
    failures: tuple

    @property
    def failed(self) -> np.ndarray:
        return np.array([f is not None for f in self.failures], dtype=bool)


class Oracle(abc.ABC):
    @abc.abstractmethod
    def run(self, scheme: ControlScheme, params, x0s, horizon: int, n_outputs: int, active=None) -> OracleRun:
        """Execute controller ``i`` (``scheme`` with the i-th entry of ``params``) from ``x0s[i]``, for every i
        where ``active`` (default: all) is True; the others (null controllers) need no execution."""


@dataclasses.dataclass(frozen=True)
class JaxOracle(Oracle):
    system: System

    def run(self, scheme, params, x0s, horizon, n_outputs, active=None):
        # the whole batch in one vectorised call: cheaper than skipping the inactive samples
        outputs = np.asarray(_run_batch(self.system, horizon, scheme, params, jnp.asarray(x0s)))
        finite = np.all(np.isfinite(outputs), axis=(1, 2))
        failures = tuple(None if ok else "the system returned non-finite outputs" for ok in finite)
        return OracleRun(np.where(finite[:, None, None], outputs, np.nan), failures)


@functools.partial(jax.jit, static_argnames=("system", "horizon"))
def _run_batch(system, horizon, scheme, params, x0s):
    def one(p, x0):
        xs, _ = rollout(system, functools.partial(scheme.control, p), x0, horizon)
        return jax.vmap(system.output)(xs)
    return jax.vmap(one)(params, x0s)


@jax.jit
def _control(scheme, params, x, t):
    return scheme.control(params, x, t)


@dataclasses.dataclass(frozen=True)
class CallableOracle(Oracle):
    """A Python callable ``fn(x0, policy, horizon) -> outputs`` as the system; ``workers > 1`` runs samples in
    a thread pool (the results do not depend on it)."""

    fn: Callable
    workers: int = 1

    def run(self, scheme, params, x0s, horizon, n_outputs, active=None):
        x0s = np.asarray(x0s)
        todo = [i for i in range(len(x0s)) if active is None or active[i]]

        def one(i):
            p = jax.tree_util.tree_map(lambda leaf: leaf[i], params)

            def policy(x, t):
                return np.asarray(_control(scheme, p, jnp.asarray(x, dtype=float), t))

            try:
                y = np.asarray(self.fn(x0s[i].copy(), policy, horizon), dtype=float)
            except Exception as err:  # a failed execution is recorded, never taken as safe
                return None, f"sample {i}: the oracle raised {type(err).__name__}: {err}"
            if y.shape != (horizon + 1, n_outputs):
                return None, f"sample {i}: the oracle returned shape {y.shape}, expected {(horizon + 1, n_outputs)}"
            if not np.all(np.isfinite(y)):
                return None, f"sample {i}: the oracle returned non-finite outputs"
            return y, None

        if self.workers > 1:
            with concurrent.futures.ThreadPoolExecutor(self.workers) as pool:
                results = dict(zip(todo, pool.map(one, todo)))
        else:
            results = {i: one(i) for i in todo}
        outputs = np.full((len(x0s), horizon + 1, n_outputs), np.nan)
        for i, (y, _) in results.items():
            if y is not None:
                outputs[i] = y
        return OracleRun(outputs, tuple(results[i][1] if i in results else None for i in range(len(x0s))))


def as_oracle(system) -> Oracle:
    """An ``Oracle`` for a JAX ``System``, a Python callable, or an ``Oracle`` (returned as is)."""
    if isinstance(system, Oracle):
        return system
    if isinstance(system, System):
        return JaxOracle(system)
    if callable(system):
        return CallableOracle(system)
    raise ReachsafeError(f"the system must be a reachsafe System, an Oracle or a callable, got {type(system).__name__}")
