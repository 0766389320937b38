"""Control schemes Pi(e) with their sampling distributions p(u | e) (paper, Sections 2 and 6).

A scheme draws controller parameters from a key and an environment (``draw``) and turns parameters into a
feedback law (``control``). The tightening d of the spec a controller is meant to satisfy is an explicit
argument of both, never hidden in the parameters. Everything is JAX-traceable, so controllers are drawn and
run vectorised; ``reachsafe.oracles.Policy`` carries one controller to a black-box system.
"""

import abc

import jax
import jax.numpy as jnp
from flax import struct

from reachsafe.errors import ReachsafeError
from reachsafe.safety_filter import SafetyFilter, overrides as safety_filter_overrides


class ControlScheme(abc.ABC):
    """A control scheme Pi with a distribution over it, conditioned on the environment.

    Subclass it (a flax ``struct.dataclass``, so that it is a pytree) with ``draw(key, env, d)`` (one
    controller's parameters) and ``control(params, x, t, d)``; ``available`` and ``overrides`` are optional.

    Examples
    --------
    >>> import jax
    >>> import jax.numpy as jnp
    >>> from reachsafe import ControlScheme
    >>> from flax import struct
    >>> @struct.dataclass
    ... class ConstantGain(ControlScheme):          # u = -k x, k ~ Uniform(0, 2)
    ...     def draw(self, key, env, d):
    ...         return jax.random.uniform(key, (), minval=0.0, maxval=2.0)
    ...     def control(self, params, x, t, d):
    ...         return -params * x
    >>> scheme = ConstantGain()
    >>> scheme.control(scheme.draw(jax.random.PRNGKey(0), None, 0.0), jnp.ones(1), 0, 0.0).shape
    (1,)
    """

    @abc.abstractmethod
    def draw(self, key, env, d):
        """Parameters of one controller for environment ``env``; ``d`` is the tightening of the spec the
        controller is meant to satisfy on the model (schemes that cannot use it ignore it)."""

    @abc.abstractmethod
    def control(self, params, x, t, d):
        """Control (n_u,) at observation ``x`` (the state, for a model or a fully observed system) and step ``t``,
        for the spec tightened by ``d``."""

    def available(self, env, d):
        """False where the scheme knows that no controller satisfies phi(e; d) on the model, so Algorithm 1
        takes the null controller without rejection sampling."""
        return jnp.asarray(True)

    def overrides(self, horizon: int, x0s, params, controls):
        """For a scheme that modifies a nominal control (a safety filter): two (N, H) bool arrays, the model steps
        where it overrode the nominal control and those where it did so because of the grid's edge, for the
        drawn ``params`` and the ``controls`` they gave from ``x0s``; None for a scheme without a nominal."""
        return None


@struct.dataclass
class OpenLoopUniform(ControlScheme):
    """Control sequences with i.i.d. uniform entries in the box [lo, hi] at each step (the whole control
    space, as the standard simulation metric samples it). A controller's parameters: the sequence (H, n_u).

    Parameters
    ----------
    lo, hi : arrays (n_u,)
    horizon : int
        H.

    Examples
    --------
    >>> import jax
    >>> import jax.numpy as jnp
    >>> from reachsafe import OpenLoopUniform
    >>> nominal = OpenLoopUniform(lo=jnp.zeros(1), hi=jnp.ones(1), horizon=10)
    >>> nominal.draw(jax.random.PRNGKey(0), None, 0.0).shape, nominal.search_size(knots=5)
    ((10, 1), 5)
    """

    lo: jax.Array
    hi: jax.Array
    horizon: int = struct.field(pytree_node=False)

    def draw(self, key, env, d):
        return jax.random.uniform(key, (self.horizon,) + self.lo.shape, minval=self.lo, maxval=self.hi)

    def control(self, params, x, t, d):
        return params[t]

    def search_size(self, knots: int | None = None) -> int:
        """Coordinates of the search space of ``reachsafe.falsify``: one per knot and control, the sequence
        held constant between ``knots`` knots spread over the horizon (default: one per step)."""
        return _knots(knots, self.horizon) * int(self.lo.size)

    def params_at(self, z, knots: int | None = None, env=None):
        """The control sequence at point ``z`` of the unit cube: each knot mapped onto [lo, hi] and held over
        its share of the steps (for any environment ``env``)."""
        k = _knots(knots, self.horizon)
        values = self.lo + jnp.reshape(z, (k,) + self.lo.shape) * (self.hi - self.lo)
        return values[(jnp.arange(self.horizon) * k) // self.horizon]

    def unit(self, params, knots: int | None = None):
        """The point of the unit cube nearest to a control sequence (inverse of ``params_at``: each knot the
        mean over its steps)."""
        k = _knots(knots, self.horizon)
        span = self.hi - self.lo
        z = jnp.where(span > 0, (params - self.lo) / jnp.where(span > 0, span, 1.0), 0.0)
        owner = (jnp.arange(self.horizon) * k) // self.horizon
        sums = jax.ops.segment_sum(z, owner, num_segments=k)
        return jnp.ravel(sums / jnp.bincount(owner, length=k).reshape((k,) + (1,) * (z.ndim - 1)))


def _knots(knots: int | None, horizon: int) -> int:
    if knots is None:
        return horizon
    if isinstance(knots, bool) or not isinstance(knots, int) or not 1 <= knots <= horizon:
        raise ReachsafeError(f"knots must be an integer from 1 to the horizon {horizon}, got {knots!r}")
    return knots


@struct.dataclass
class Replay(ControlScheme):
    """Open-loop replay of a recorded control sequence (H, n_u); it draws nothing.

    Raises
    ------
    NotImplementedError
        ``draw``: a replay has nothing to draw.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.controllers import Replay
    >>> Replay().control(jnp.array([[0.2], [0.7]]), jnp.zeros(2), 1, 0.0)
    Array([0.7], dtype=float64)
    """

    def draw(self, key, env, d):
        raise NotImplementedError("Replay schemes replay recorded sequences and draw nothing")

    def control(self, params, x, t, d):
        return params[t]


@struct.dataclass
class FilteredNominal(ControlScheme):
    """A random nominal signal passed through the model's least-restrictive safety filter: a sampler of
    U_phi(e) for an unrestricted scheme Pi = U (paper, Section 7.1). Parameters: ``(nominal (H, n_u), d)``.

    Run on a system it acts on that system's own state (feedback): the filter's decisions follow what the
    system does, not what the model predicted.

    Parameters
    ----------
    safety_filter : SafetyFilter
        Or a ``reachsafe.decomposition.DecomposedFilter`` (a system of subsystems).
    nominal : OpenLoopUniform

    Raises
    ------
    ReachsafeError
        Nominal controls of another shape than the model's control space.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe import FilteredNominal, OpenLoopUniform, SafetyFilter
    >>> from reachsafe.cases.examples import quadrotor_level_sets
    >>> model_sets = quadrotor_level_sets()
    >>> model = model_sets.system
    >>> nominal = OpenLoopUniform(lo=jnp.zeros(1), hi=jnp.ones(1), horizon=10)
    >>> filtered = FilteredNominal(SafetyFilter(model_sets.tube(0.0), model), nominal)
    >>> round(filtered.largest_tightening(), 3)
    1.491
    """

    safety_filter: SafetyFilter
    nominal: OpenLoopUniform

    def __post_init__(self):
        dynamics = self.safety_filter.model.dynamics
        if self.nominal.lo.shape != dynamics.control_space.lo.shape:
            raise ReachsafeError(f"the nominal controls have shape {self.nominal.lo.shape}, the model's control "
                                 f"space {dynamics.control_space.lo.shape}")

    def draw(self, key, env, d):
        return self.nominal.draw(key, env, d)

    def control(self, params, x, t, d):
        return self.safety_filter(x, t, params[t], d)

    def available(self, env, d):
        return self.safety_filter.safe_at_start(env.x0, d)

    def overrides(self, horizon, x0s, params, controls):
        return safety_filter_overrides(self.safety_filter, horizon, x0s, params, controls)

    def largest_tightening(self) -> float:
        """The largest d with U_phi(e; d) non-empty somewhere on the grid (max of V_H): the range of
        tightenings ``reachsafe.falsify`` gives the filter."""
        return self.safety_filter.largest_tightening()

    def search_size(self, knots: int | None = None) -> int:
        """The nominal signal's search space (``reachsafe.falsify``): every filtered signal is in U_phi(e)."""
        return self.nominal.search_size(knots)

    def params_at(self, z, knots: int | None = None, env=None):
        return self.nominal.params_at(z, knots, env)

    def unit(self, params, knots: int | None = None):
        return self.nominal.unit(params, knots)
