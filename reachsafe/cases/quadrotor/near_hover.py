"""The near-hover quadrotor in a room: x'' = g tan(theta), y'' = -g tan(phi), z'' = k u - g, three 2-D subsystems
that share no state and no input, so its 6-D safe sets come from three 2-D solves
(``reachsafe.decomposition``)."""

import dataclasses
import functools

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.decomposition import ProductSystem
from reachsafe.errors import ReachsafeError, check_finite
from reachsafe.systems import System

from .dynamics import VerticalQuadrotor

TILT_MAX = 0.35
"""The largest commanded roll and pitch, rad (about 20 degrees, as in the shared NanoBench flights)."""
ROOM = ((0.5, 0.5, 0.5), (3.5, 3.5, 3.5))
"""The room's keep-in box of (x, y, z), m: walls, floor and ceiling."""


class _AxisDynamics(hj.ControlAndDisturbanceAffineDynamics):
    """p' = v, v' = gain w with w = tan(tilt) in [-tan(tilt_max), tan(tilt_max)]; the controller maximises."""

    def __init__(self, gain: float, w_max: float):
        self.gain = gain
        super().__init__("max", "min", hj.sets.Box(-w_max * jnp.ones(1), w_max * jnp.ones(1)),
                         hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))

    def open_loop_dynamics(self, state, time):
        return jnp.array([state[1], 0.0])

    def control_jacobian(self, state, time):
        return jnp.array([[0.0], [self.gain]])

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((2, 1))


@functools.lru_cache(maxsize=64)
def _axis_dynamics(gain: float, w_max: float) -> _AxisDynamics:
    with jax.ensure_compile_time_eval():  # see reachsafe.cases.quadrotor.dynamics: one concrete instance per value
        return _AxisDynamics(gain, w_max)


@dataclasses.dataclass(frozen=True)
class HorizontalAxis(System):
    """One horizontal axis near hover: state (p, v), control w = tan(tilt) in [-tan(tilt_max), tan(tilt_max)],
    output p; v' = gain w (gain = g for x under pitch, -g for y under roll). The step is the exact zero-order
    hold of the double integrator.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.cases.quadrotor.near_hover import HorizontalAxis
    >>> HorizontalAxis().step(jnp.array([1.0, 0.5]), jnp.array([0.1]), 0).round(6)
    Array([1.005049, 0.5098  ], dtype=float64)
    """

    gain: float = 9.8
    tilt_max: float = TILT_MAX
    dt: float = 0.01

    def __post_init__(self):
        for name in ("gain", "tilt_max", "dt"):
            check_finite(f"horizontal axis {name}", getattr(self, name))
        if self.gain == 0 or not 0 < self.tilt_max < np.pi / 2 or self.dt <= 0:
            raise ReachsafeError(f"a horizontal axis needs a non-zero gain, a tilt limit in (0, pi/2) and a positive "
                                 f"dt, got gain={self.gain!r}, tilt_max={self.tilt_max!r}, dt={self.dt!r}")

    def step(self, x, u, t):
        a = self.gain * u[0]
        return jnp.stack([x[0] + self.dt * x[1] + 0.5 * self.dt ** 2 * a, x[1] + self.dt * a])

    def output(self, x):
        return x[:1]

    @property
    def dynamics(self):
        return _axis_dynamics(float(self.gain), float(np.tan(self.tilt_max)))


def near_hover_quadrotor(k: float = 12.0, g: float = 9.8, tilt_max: float = TILT_MAX,
                         dt: float = 0.01) -> ProductSystem:
    """The 6-D near-hover quadrotor: state (x, v_x, y, v_y, z, v_z), controls (tan(theta), tan(phi), u) with
    |theta|, |phi| <= ``tilt_max`` and u in [0, 1], output (x, y, z).

    Examples
    --------
    >>> from reachsafe.cases.quadrotor.near_hover import near_hover_quadrotor
    >>> quadrotor = near_hover_quadrotor()
    >>> quadrotor.state_sizes, quadrotor.control_sizes
    ((2, 2, 2), (1, 1, 1))
    """
    return ProductSystem((HorizontalAxis(g, tilt_max, dt), HorizontalAxis(-g, tilt_max, dt),
                          VerticalQuadrotor(k=k, g=-g, dt=dt)), (2, 2, 2))
