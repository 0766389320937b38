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
from reachsafe.safety_filter import SafetyFilter


class ControlScheme(abc.ABC):
    """A control scheme Pi with a distribution over it, conditioned on the environment."""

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


@struct.dataclass
class OpenLoopUniform(ControlScheme):
    """Control sequences with i.i.d. uniform entries in the box [lo, hi] at each step (the whole control
    space, as the standard simulation metric samples it). Parameters: the sequence (H, n_u)."""

    lo: jax.Array
    hi: jax.Array
    horizon: int = struct.field(pytree_node=False)

    def draw(self, key, env, d):
        return jax.random.uniform(key, (self.horizon,) + self.lo.shape, minval=self.lo, maxval=self.hi)

    def control(self, params, x, t, d):
        return params[t]


@struct.dataclass
class Replay(ControlScheme):
    """Open-loop replay of a recorded control sequence (H, n_u); it draws nothing."""

    def draw(self, key, env, d):
        raise NotImplementedError("Replay schemes replay recorded sequences and draw nothing")

    def control(self, params, x, t, d):
        return params[t]


@struct.dataclass
class FilteredNominal(ControlScheme):
    """A random nominal signal passed through the model's least-restrictive safety filter: a sampler of
    U_phi(e) for an unrestricted scheme Pi = U (paper, Section 7.1). Parameters: ``(nominal (H, n_u), d)``.

    Run on a system it acts on that system's own state (feedback): the filter's decisions follow what the
    system does, not what the model predicted."""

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
