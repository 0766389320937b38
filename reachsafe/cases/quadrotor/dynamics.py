"""Vertical quadrotor dynamics (paper, eq. (14)): the JAX model/system, a plain Python simulator of
the same physics, and the closed-form safe set used as an independent reference."""

import dataclasses
import functools

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.errors import ReachsafeError, check_finite
from reachsafe.systems import System

SAFE_Z = (0.5, 2.5)
"""The walls: the failure set is z < 0.5 or z > 2.5."""


class _QuadrotorDynamics(hj.ControlAndDisturbanceAffineDynamics):
    """z' = v_z, v_z' = k u + g with u in [0, 1]; the controller maximises the value (stays safe)."""

    def __init__(self, k: float, g: float):
        self.k, self.g = k, g
        super().__init__("max", "min", hj.sets.Box(jnp.zeros(1), jnp.ones(1)),
                         hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))

    def open_loop_dynamics(self, state, time):
        return jnp.array([state[1], self.g])

    def control_jacobian(self, state, time):
        return jnp.array([[0.0], [self.k]])

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((2, 1))


@functools.lru_cache(maxsize=64)
def _quadrotor_dynamics(k: float, g: float) -> _QuadrotorDynamics:
    # hj_reachability hashes dynamics by identity: one instance per parameter value avoids recompiles. Its
    # control space is built concretely even when the first call comes from inside a traced function (a worker
    # process's first controller call): a cached instance holding that trace's values would leak them into
    # every later trace (UnexpectedTracerError).
    with jax.ensure_compile_time_eval():
        return _QuadrotorDynamics(k, g)


@dataclasses.dataclass(frozen=True)
class VerticalQuadrotor(System):
    """Vertical quadrotor: state (z, v_z), thrust command u in [0, 1], output y = z.

    The step is the exact zero-order-hold discretisation of z' = v_z, v_z' = k u + g:
    z+ = z + T v_z + T^2 (k u + g) / 2, v_z+ = v_z + T (k u + g). (The paper writes the Euler step; the
    exact one is what the continuous-time level sets describe, and Euler leaks about 2 cm through a filter.)
    """

    k: float = 12.0
    g: float = -9.8
    dt: float = 0.01

    def __post_init__(self):
        for name in ("k", "g", "dt"):
            check_finite(f"quadrotor {name}", getattr(self, name))
        if self.k <= 0 or self.dt <= 0:
            raise ReachsafeError(f"quadrotor k and dt must be positive, got k={self.k!r}, dt={self.dt!r}")

    def step(self, x, u, t):
        a = self.k * u[0] + self.g
        return jnp.stack([x[0] + self.dt * x[1] + 0.5 * self.dt ** 2 * a, x[1] + self.dt * a])

    def output(self, x):
        return x[:1]

    @property
    def dynamics(self):
        return _quadrotor_dynamics(float(self.k), float(self.g))


@dataclasses.dataclass(frozen=True)
class PythonQuadrotor:
    """The vertical quadrotor as a plain Python/NumPy oracle ``fn(x0, policy, horizon) -> z (H+1, 1)``, the way
    a third-party simulator enters reachsafe (``CallableOracle``); same exact zero-order-hold step. A frozen
    dataclass, so it pickles to process pools and Dask workers."""

    k: float = 12.0
    g: float = -9.8
    dt: float = 0.01

    def __call__(self, x0, policy, horizon):
        z, v = float(x0[0]), float(x0[1])
        out = [z]
        for t in range(horizon):
            a = self.k * float(policy(np.array([z, v]), t)[0]) + self.g
            z, v = z + self.dt * v + 0.5 * self.dt ** 2 * a, v + self.dt * a
            out.append(z)
        return np.array(out)[:, None]


def closed_form_safe_mask(grid_spec, k: float, g: float = -9.8, duration: float = 1.0):
    """Independent reference for the safe set of the double integrator over ``duration`` seconds: falling,
    brake with full thrust (a = k + g) and then hover; rising, coast (a = g) and then hover. Safe iff the
    extreme altitude stays in [0.5, 2.5]. Returns a mask over the grid nodes."""
    if not g < 0 < k + g:
        raise ReachsafeError(f"the closed form needs g < 0 < k + g, got k={k}, g={g}")
    z, v = np.meshgrid(*grid_spec.axes(), indexing="ij")

    def extreme(a):  # extreme altitude while decelerating with a (opposite sign to v) for at most `duration`
        t_stop = np.minimum(-v / a, duration)
        return z + v * t_stop + 0.5 * a * t_stop ** 2

    lowest = np.where(v < 0, extreme(k + g), z)
    highest = np.where(v > 0, extreme(g), z)
    return (lowest >= SAFE_Z[0]) & (highest <= SAFE_Z[1])
