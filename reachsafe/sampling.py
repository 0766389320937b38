"""Sampling of (environment, controller) pairs from the joint space D (paper, eq. (12)).

Environments e ~ p(e); a controller u ~ p(u | e) over U_phi(e) (or U_phi(e; d)) by rejection sampling on the
model with a limit on the number of tries; the null controller when the scheme knows U_phi(e) is empty or
the limit is reached. Every sample i has its own key ``fold_in(PRNGKey(seed), i)``, so a sample does not
depend on N, on the batch it is drawn in, or on the execution path.
"""

import abc
import dataclasses
import functools

import jax
import jax.numpy as jnp
from flax import struct

from reachsafe.controllers import ControlScheme
from reachsafe.errors import ReachsafeError, check_positive_int, check_seed
from reachsafe.runtime import require_x64
from reachsafe.spec import Spec
from reachsafe.systems import System, rollout


@struct.dataclass
class Environment:
    """A reach-avoid scenario e = (x0, A(.), R(.)) (paper, Section 2).

    Parameters
    ----------
    x0 : array (n_x,)
        The initial state.
    spec : Spec
        phi(e).
    params : dict of arrays
        Scenario parameters (e.g. the initial position of another car) that the system oracle receives as
        keyword arguments; the model does not see them.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe import Spec
    >>> from reachsafe.sampling import Environment
    >>> e = Environment(jnp.array([0.5]), Spec.make(2), {"lead_car": jnp.asarray(3.0)})
    >>> e.spec.horizon, float(e.params["lead_car"])
    (2, 3.0)
    """

    x0: jax.Array
    spec: Spec
    params: dict = struct.field(default_factory=dict)


class EnvironmentDistribution(abc.ABC):
    """p(e), the distribution of environments: ``sample(key) -> Environment``, JAX-traceable. For
    ``reachsafe.falsify`` a distribution also declares a search space: ``search_size()`` coordinates of the unit
    cube, ``at(z)`` the environment at a point, ``unit(env)`` its inverse.

    Examples
    --------
    >>> import jax
    >>> import jax.numpy as jnp
    >>> from reachsafe import Spec
    >>> from reachsafe.sampling import Environment, EnvironmentDistribution
    >>> class Fixed(EnvironmentDistribution):
    ...     def sample(self, key):
    ...         return Environment(jnp.array([0.5]), Spec.make(2))
    >>> Fixed().sample(jax.random.PRNGKey(0)).x0
    Array([0.5], dtype=float64)
    """

    @abc.abstractmethod
    def sample(self, key) -> Environment:
        """One environment (JAX-traceable)."""


@struct.dataclass
class UniformInitialStates(EnvironmentDistribution):
    """x0 ~ Uniform([lo, hi]) with one fixed spec and no scenario parameters.

    Parameters
    ----------
    lo, hi : arrays (n_x,)
        The box of initial states (lo = hi on a coordinate fixes it).
    spec : Spec

    Examples
    --------
    >>> import jax
    >>> import jax.numpy as jnp
    >>> from reachsafe import Spec, UniformInitialStates
    >>> p = UniformInitialStates(jnp.array([0.0, 1.0]), jnp.array([1.0, 1.0]), Spec.make(2))
    >>> x0 = p.sample(jax.random.PRNGKey(0)).x0
    >>> bool(0.0 <= x0[0] <= 1.0), float(x0[1]), p.search_size()
    (True, 1.0, 2)
    """

    lo: jax.Array
    hi: jax.Array
    spec: Spec

    def sample(self, key):
        return Environment(x0=jax.random.uniform(key, self.lo.shape, minval=self.lo, maxval=self.hi),
                           spec=self.spec)

    def search_size(self) -> int:
        """Coordinates of the search space of ``reachsafe.falsify`` (the unit cube mapped onto [lo, hi])."""
        return int(self.lo.size)

    def at(self, z) -> Environment:
        """The environment at point ``z`` of the unit cube."""
        return Environment(x0=self.lo + jnp.reshape(z, self.lo.shape) * (self.hi - self.lo), spec=self.spec)

    def unit(self, env: Environment):
        """The point of the unit cube of ``env`` (inverse of ``at``; 0 on a coordinate with lo = hi)."""
        span = self.hi - self.lo
        return jnp.ravel(jnp.where(span > 0, (env.x0 - self.lo) / jnp.where(span > 0, span, 1.0), 0.0))


@dataclasses.dataclass(frozen=True)
class Problem:
    """What Algorithm 1 needs besides the system: the abstraction and the distributions.

    Parameters
    ----------
    model : System
        The abstraction M (a JAX ``System``).
    environments : EnvironmentDistribution
        p(e).
    scheme : ControlScheme
        The control scheme Pi with p(u | e); the standard metric d^a samples it unconditionally.
    horizon : int
        H, the number of control steps.
    feasible_scheme : ControlScheme, optional
        How candidates for U_phi(e) are drawn before the model check (default ``scheme``); e.g. a
        safety-filtered random signal when Pi is the whole control space.
    feedback : bool
        Run a feedback controller on the system's own state (default); False replays the model's control
        sequence open loop (the paper leaves the choice open).
    max_tries : int
        Rejection-sampling limit per environment.

    Raises
    ------
    ReachsafeError
        A horizon or ``max_tries`` that is not a positive integer, a model that is not a ``System``.

    Examples
    --------
    The problem the other public examples use: a 1-D integrator x' = u, |u| <= 1, that must stay above 0 for
    1 s, modelled with 30 % less control authority than the system has.

    >>> import jax.numpy as jnp
    >>> from reachsafe import LinearSystem, OpenLoopUniform, Problem, Spec, UniformInitialStates, estimate, sets
    >>> model = LinearSystem(jnp.eye(1), jnp.array([[0.1]]), 0.1)
    >>> system = LinearSystem(jnp.eye(1), jnp.array([[0.13]]), 0.1)
    >>> spec = Spec.make(10, avoid=sets.Box(jnp.array([-jnp.inf]), jnp.array([0.0])))
    >>> problem = Problem(model, UniformInitialStates(jnp.array([0.2]), jnp.array([1.0]), spec),
    ...                   OpenLoopUniform(lo=-jnp.ones(1), hi=jnp.ones(1), horizon=10), horizon=10)
    >>> round(estimate(problem, system, size=200, seed=0).value, 4)
    0.0955
    """

    model: System
    environments: EnvironmentDistribution
    scheme: ControlScheme
    horizon: int
    feasible_scheme: ControlScheme | None = None
    feedback: bool = True
    max_tries: int = 20

    def __post_init__(self):
        check_positive_int("horizon", self.horizon)
        check_positive_int("max_tries", self.max_tries)
        if not isinstance(self.model, System):
            raise ReachsafeError(f"the model must be a reachsafe System, got {type(self.model).__name__}")

    @property
    def candidates(self) -> ControlScheme:
        return self.scheme if self.feasible_scheme is None else self.feasible_scheme


@struct.dataclass
class Draws:
    """A batch of N sampled (e, u) pairs with the model's trajectories (leading axis N).

    Attributes
    ----------
    envs
        the environments.
    params
        controller parameters (meaningless where ``accepted`` is False: the null controller).
    d
        the tightening the controllers were drawn for (they satisfy phi(e; d) on the model).
    model_outputs
        (N, H+1, n_y) outputs of the model under each controller.
    model_controls
        (N, H, n_u) controls the model received (for open-loop replay).
    accepted
        (N,) a controller in U_phi(e; d) was found.
    tries
        (N,) rejection-sampling attempts made (0 where the scheme knew U_phi(e; d) is empty).
    """

    envs: Environment
    params: object
    d: jax.Array
    model_outputs: jax.Array
    model_controls: jax.Array
    accepted: jax.Array
    tries: jax.Array


def sample_keys(seed: int, indices):
    """Per-sample keys: (environment key, controller key) for each sample index."""
    return _sample_keys(jnp.asarray(check_seed(seed)), jnp.asarray(indices))


@jax.jit
def _sample_keys(seed, indices):
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(indices)
    return jax.vmap(lambda k: jax.random.fold_in(k, 0))(keys), jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)


def draw(problem: Problem, seed: int, indices, d=0.0, *, feasible: bool = True) -> Draws:
    """Draw the (e, u) pairs of the given sample indices (sample i's key is ``fold_in(PRNGKey(seed), i)``, so a
    sample does not depend on N, on the batch or on the path).

    Parameters
    ----------
    problem : Problem
    seed : int
    indices : array of int
    d : float
        The tightening: controllers are drawn from U_phi(e; d).
    feasible : bool
        Draw from U_phi(e; d) by rejection on the model (paper, Section 6); False: one unconditional draw from
        Pi (``problem.scheme``).

    Returns
    -------
    Draws
        Environments, controller parameters, ``accepted`` (False: the null controller) and the model's outputs.

    Examples
    --------
    >>> import numpy as np
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> from reachsafe.sampling import draw
    >>> problem, system = drifting_integrator()
    >>> draws = draw(problem, 0, np.arange(4))
    >>> draws.model_outputs.shape, bool(draws.accepted.all())
    ((4, 11, 1), True)
    """
    require_x64("drawing samples")
    env_keys, ctrl_keys = sample_keys(seed, indices)
    envs = _environments(problem.environments, env_keys)
    scheme = problem.candidates if feasible else problem.scheme
    return _draw(problem.model, problem.horizon, problem.max_tries if feasible else 0,
                 scheme, ctrl_keys, envs, jnp.asarray(d, dtype=float))


@jax.jit
def _environments(environments, keys):
    return jax.vmap(environments.sample)(keys)


@functools.partial(jax.jit, static_argnames=("model", "horizon", "max_tries"))
def _draw(model, horizon, max_tries, scheme, keys, envs, d):
    def one(key, env):
        def attempt(i):
            params = scheme.draw(jax.random.fold_in(key, i), env, d)
            xs, us = rollout(model, lambda x, t: scheme.control(params, x, t, d), env.x0, horizon)
            ys = jax.vmap(model.output)(xs)
            return params, ys, us, env.spec.satisfied(ys, d)

        if max_tries == 0:  # unconditional draw from Pi
            params, ys, us, _ = attempt(0)
            return params, ys, us, jnp.asarray(True), jnp.asarray(1)

        available = scheme.available(env, d)

        def again(carry):
            tries, (_, _, _, ok) = carry
            return available & ~ok & (tries < max_tries)

        def next_try(carry):
            tries, _ = carry
            return tries + 1, attempt(tries)

        tries, (params, ys, us, ok) = jax.lax.while_loop(again, next_try, (jnp.asarray(1), attempt(0)))
        return params, ys, us, ok & available, jnp.where(available, tries, 0)

    params, ys, us, accepted, tries = jax.vmap(one)(keys, envs)
    return Draws(envs=envs, params=params, d=d, model_outputs=ys, model_controls=us, accepted=accepted, tries=tries)
