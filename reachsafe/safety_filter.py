"""Least-restrictive safety controller of the abstraction (paper, Section 7.1).

Any nominal control is applied while it keeps the abstraction safe; otherwise the value-gradient optimal
control u*(x) = argmax_u grad V_j(x) . (f(x) + G(x) u) takes over. In discrete time a plain
``V_j(x) > margin`` switch leaks (one sampled step under the wrong control costs about T k |dV/dv_z|), so
the switch looks one step ahead: keep u_nom iff V_{j-1}(x+(u_nom)) > margin, with x+ the model's exact
zero-order-hold step. Off the grid V is -inf, so the optimal control is used there.
"""

import functools

import jax
import jax.numpy as jnp
from flax import struct

from reachsafe.levelset import ValueTube
from reachsafe.systems import System, rollout


@struct.dataclass
class SafetyFilter:
    """One-step look-ahead least-restrictive filter on the model's value tube: ``filter(x, t, u_nominal, d)``
    keeps the nominal control where the model's next state stays d-robustly safe by ``margin``, and takes the
    value's optimal control u* otherwise.

    Parameters
    ----------
    tube : ValueTube
        Value tube of the model for the spec, H+1 slices.
    model : System
        The abstraction M whose ``step`` predicts x+ and whose ``dynamics`` gives u*.
    margin : float
        Look-ahead threshold on V (same units as the spec's signed distances).

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe import SafetyFilter
    >>> from reachsafe.cases.examples import quadrotor_level_sets
    >>> model_sets = quadrotor_level_sets()
    >>> model = model_sets.system
    >>> safety_filter = SafetyFilter(model_sets.tube(0.0), model)
    >>> safety_filter(jnp.array([0.8, -3.0]), 0, jnp.array([0.0]), 0.0)   # falling at the floor: full thrust
    Array([1.], dtype=float64)
    >>> safety_filter(jnp.array([2.0, 0.0]), 0, jnp.array([0.3]), 0.0)    # mid-air: the nominal stands
    Array([0.3], dtype=float64)
    """

    tube: ValueTube
    model: System = struct.field(pytree_node=False)
    margin: float = struct.field(pytree_node=False, default=0.01)

    def __call__(self, x, t, u_nominal, d=0.0):
        """Filtered control at state ``x`` and step ``t`` (H - t steps to go) for the spec tightened by ``d``
        (whose tube is V - d, see ``ValueTube.shifted``)."""
        steps_to_go = self.tube.horizon - t
        x_next = self.model.step(x, u_nominal, t)
        keep = self.tube.value(steps_to_go - 1, x_next) - d > self.margin
        gradient = self.tube.gradient(steps_to_go, x)
        u_star = self.model.dynamics.optimal_control(x, t * self.tube.dt, gradient)  # forward time
        return jnp.where(keep, u_nominal, u_star)

    def safe_at_start(self, x0, d=0.0):
        """True iff x0 lies in the model's safe set of phi(e; d), V_H(x0) - d >= 0."""
        return self.tube.value(self.tube.horizon, x0) - d >= 0

    def off_domain(self, x):
        """True where ``x`` lies off the tube's grid (its value is -inf there)."""
        return ~self.tube._onto_domain(x)[1]

    def largest_tightening(self) -> float:
        """The largest d with U_phi(e; d) non-empty somewhere on the grid (max of V_H)."""
        final = self.tube.values[self.tube.horizon]
        return float(jnp.max(jnp.where(jnp.isfinite(final), final, 0.0)))


@functools.partial(jax.jit, static_argnames=("horizon",))
def overrides(safety_filter: SafetyFilter, horizon: int, x0s, nominal, controls):
    """Where the filter overrode the nominal control on the model's trajectories, and where it did so because
    the look-ahead state left the grid's domain (its value is -inf there: the edge acts as a wall, not the
    spec). ``safety_filter``: a ``SafetyFilter`` or anything with its ``model`` and ``off_domain`` (a
    ``reachsafe.decomposition.DecomposedFilter``). ``x0s`` (N, n_x), ``nominal`` and ``controls`` (N, H, n_u);
    returns two (N, H) bool arrays."""
    model = safety_filter.model

    def one(x0, u_nominal, u):
        xs, _ = rollout(model, lambda x, t: u[t], x0, horizon)
        steps = jnp.arange(horizon)
        x_next = jax.vmap(model.step)(xs[:-1], u_nominal, steps)
        off_domain = jax.vmap(safety_filter.off_domain)(x_next)
        overridden = jnp.any(u != u_nominal, axis=-1)
        return overridden, overridden & off_domain

    return jax.vmap(one)(x0s, nominal, controls)
