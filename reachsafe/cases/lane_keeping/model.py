"""The abstraction M of the lane-keeping case (paper, Section 7.2): the kinematic bicycle model, the hybrid LQR
controller that runs on M and on S, the environments, and E_spec(d) of the deterministic controller.

State (x, y, v, theta): lateral deviation from the lane centre (positive to the right), position along the
road, speed and heading (positive turned to the right); controls (a, omega) with a in {-a_bar, 0, a_bar} and
the steering angle omega in [-pi/4, pi/4] (eq. (15)):

    x' = v sin(theta),  y' = v cos(theta),  v' = a,  theta' = (v / l) tan(omega).

The reference point is the rear axle, as the kinematic bicycle model has it. T = 0.03 s, H = 200 steps (6 s).
"""

import dataclasses
import functools
import math

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from flax import struct

from reachsafe.controllers import ControlScheme
from reachsafe.errors import ReachsafeError, check_finite
from reachsafe.grids import GridSpec
from reachsafe.levelset import SolverSettings, area_fraction
from reachsafe.safe_sets import ModelSafeSets
from reachsafe.sampling import Environment, EnvironmentDistribution
from reachsafe.sets import Box
from reachsafe.spec import Spec
from reachsafe.systems import DiscretizedSystem, System, rk4, rollout

DT = 0.03
HORIZON = 200
V_MAX = 10.0 / 3.6
"""10 km/h in m/s."""
ACCEL = 1.0
"""a_bar (m/s^2): the paper does not give it; 1 m/s^2 reaches v_max in 2.8 s, half of the horizon."""
WHEELBASE = 1.3
"""l (m): the simulated car's wheelbase (pybullet's racecar at a scale of 4)."""
MAX_STEER = math.pi / 4
LANE_WIDTH = 3.0
HALF_WIDTH_SPEC = 0.5
"""R(t) = {|x| <= 0.5 m}."""
X0_BOX = ((-0.2, -math.pi / 4), (0.2, math.pi / 4))
"""X0 = {|x0| <= 0.2 m, |theta0| <= pi/4} over (x0, theta0); y0 = v0 = 0."""
ENV_CAR_BOX = ((-2.0, 6.25), (2.0, 8.0))
"""The environment car's start relative to the ego car: |x_e - x0| <= 2 m, 6.25 m <= y_e - y0 <= 8 m."""
LQR_Q = (1.0, 1.0)
LQR_R = 2.0


@dataclasses.dataclass(frozen=True)
class Bicycle(System):
    """The kinematic bicycle model under zero-order hold (``substeps`` RK4 steps per sample period); outputs
    (x, y). Controls outside their ranges are saturated, as the car's actuators saturate them."""

    dt: float = DT
    wheelbase: float = WHEELBASE
    max_steer: float = MAX_STEER
    substeps: int = 3

    def step(self, x, u, t):
        a = u[0]
        omega = jnp.clip(u[1], -self.max_steer, self.max_steer)

        def f(s, time):
            return jnp.stack([s[2] * jnp.sin(s[3]), s[2] * jnp.cos(s[3]), a,
                              s[2] / self.wheelbase * jnp.tan(omega)])

        h = self.dt / self.substeps
        return jax.lax.fori_loop(0, self.substeps, lambda i, s: rk4(f, s, 0.0, h), x)

    def output(self, x):
        return x[:2]


def lane_spec(horizon: int = HORIZON, half_width: float = HALF_WIDTH_SPEC) -> Spec:
    """R(t) = {|x| <= half_width} at every step, on the outputs (x, y)."""
    return Spec.make(horizon, reach=Box(jnp.array([-half_width, -jnp.inf]), jnp.array([half_width, jnp.inf])))


def lqr_gain(v: float, dt: float = DT, wheelbase: float = WHEELBASE, q=LQR_Q, r: float = LQR_R) -> np.ndarray:
    """Discrete-time LQR gain (2,) for the lateral dynamics linearised at speed v (theta, omega near 0):
    x+ = x + T v theta, theta+ = theta + T (v / l) omega."""
    a = np.array([[1.0, dt * v], [0.0, 1.0]])
    b = np.array([[0.0], [dt * v / wheelbase]])
    p = scipy.linalg.solve_discrete_are(a, b, np.diag(q), np.array([[r]]))
    return (np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)).ravel()


@struct.dataclass
class HybridLQR(ControlScheme):
    """The paper's hybrid lane-keeping controller (Figure ``hybrid_control``), one deterministic controller
    (|Pi| = 1): mode 1, lane detected and v < v_max: accelerate; mode 2, lane detected at v_max: hold the
    speed; mode 3, lane lost and v > 0: brake; mode 4, lane lost and stopped. Steering is an LQR on the
    lateral dynamics linearised in each mode (modes 1 and 3 at v_max / 2, mode 2 at v_max); in modes 3 and 4
    the lateral offset is unknown and only the heading is regulated.

    The observation is the state (x, y, v, theta) on M, where the lane is always detected, or the perceived
    (x_hat, y, v, theta_hat, lane) on S, where ``lane`` is the detector's flag (1 detected, 0 lost)."""

    gains: jax.Array
    """(3, 2): the LQR gains of modes 1, 2 and 3."""
    accel: float = ACCEL
    v_max: float = V_MAX
    max_steer: float = MAX_STEER
    dt: float = DT

    @classmethod
    def make(cls, **kwargs) -> "HybridLQR":
        gains = np.stack([lqr_gain(V_MAX / 2), lqr_gain(V_MAX), lqr_gain(V_MAX / 2)])
        return cls(gains=jnp.asarray(gains), **kwargs)

    def draw(self, key, env, d):
        return jnp.zeros(0)  # deterministic: nothing to draw

    def search_size(self, knots: int | None = None) -> int:
        """One controller: ``reachsafe.falsify`` searches the environments only."""
        return 0

    def params_at(self, z, knots: int | None = None, env=None):
        return jnp.zeros(0)

    def unit(self, params, knots: int | None = None):
        return jnp.zeros(0)

    def mode(self, x):
        """1..4 as in the paper's figure."""
        lane = x[4] > 0.5 if x.shape[0] > 4 else jnp.asarray(True)
        moving = x[2] > 0.5 * self.accel * self.dt
        fast = x[2] >= self.v_max - 0.5 * self.accel * self.dt
        return jnp.where(lane, jnp.where(fast, 2, 1), jnp.where(moving, 3, 4))

    def control(self, params, x, t, d):
        mode = self.mode(x)
        lane = mode <= 2
        accel = jnp.select([mode == 1, mode == 3], [self.accel, -self.accel], 0.0)
        gain = self.gains[jnp.clip(mode - 1, 0, 2)]
        error = jnp.stack([jnp.where(lane, x[0], 0.0), x[3]])
        steer = jnp.where(mode == 4, 0.0, -gain @ error)
        return jnp.stack([accel, jnp.clip(steer, -self.max_steer, self.max_steer)])


def check_box(name: str, box) -> tuple:
    """A box ((lo...), (hi...)) with finite bounds and lo < hi in every coordinate."""
    lo, hi = (np.asarray(b, dtype=float) for b in box)
    for i, (a, b) in enumerate(zip(lo, hi)):
        check_finite(f"{name} bound", a), check_finite(f"{name} bound", b)
        if not a < b:
            raise ReachsafeError(f"{name} is empty or inverted in coordinate {i}: [{a:g}, {b:g}]")
    return tuple(lo), tuple(hi)


@struct.dataclass
class LaneScenarios(EnvironmentDistribution):
    """(x0, theta0) ~ U(X0) with y0 = v0 = 0, and the environment car's start (x_e, y_e) ~ x0 + U(box): the
    scenario parameters only S sees (paper, Section 7.2)."""

    x0_lo: jax.Array
    x0_hi: jax.Array
    car_lo: jax.Array
    car_hi: jax.Array
    spec: Spec

    @classmethod
    def make(cls, spec: Spec, x0_box=X0_BOX, car_box=ENV_CAR_BOX) -> "LaneScenarios":
        (x0_lo, x0_hi), (car_lo, car_hi) = check_box("X0", x0_box), check_box("the environment car's box", car_box)
        return cls(jnp.array(x0_lo), jnp.array(x0_hi), jnp.array(car_lo), jnp.array(car_hi), spec)

    def sample(self, key):
        k0, k1 = jax.random.split(key)
        x, theta = jax.random.uniform(k0, (2,), minval=self.x0_lo, maxval=self.x0_hi)
        offset = jax.random.uniform(k1, (2,), minval=self.car_lo, maxval=self.car_hi)
        return Environment(x0=jnp.stack([x, 0.0, 0.0, theta]), spec=self.spec,
                           params={"x_e": x + offset[0], "y_e": offset[1]})

    def search_size(self) -> int:
        """Coordinates of ``reachsafe.falsify``'s search space: x0, theta0 and the car's offset (x, y)."""
        return 4

    def at(self, z) -> Environment:
        """The environment at point ``z`` of the unit cube (x0 and theta0 over X0, the offset over its box)."""
        x, theta = self.x0_lo + z[:2] * (self.x0_hi - self.x0_lo)
        offset = self.car_lo + z[2:] * (self.car_hi - self.car_lo)
        return Environment(x0=jnp.stack([x, 0.0, 0.0, theta]), spec=self.spec,
                           params={"x_e": x + offset[0], "y_e": offset[1]})

    def unit(self, env: Environment):
        """The point of the unit cube of ``env`` (inverse of ``at``)."""
        x, theta = env.x0[0], env.x0[3]
        start = (jnp.stack([x, theta]) - self.x0_lo) / (self.x0_hi - self.x0_lo)
        offset = (jnp.stack([env.params["x_e"] - x, env.params["y_e"]]) - self.car_lo) / (self.car_hi - self.car_lo)
        return jnp.concatenate([start, offset])


class TrajectorySets:
    """E_spec(d) of a deterministic controller: the (x0, theta0) in X0 whose model trajectory satisfies
    phi(e; d), i.e. whose robustness exceeds d, on a grid over X0 (one vectorised rollout for every d)."""

    def __init__(self, model: System, scheme: ControlScheme, spec: Spec, horizon: int = HORIZON, points: int = 81,
                 x0_box=X0_BOX):
        (lo, hi) = check_box("X0", x0_box)
        self.axes = (np.linspace(lo[0], hi[0], points), np.linspace(lo[1], hi[1], points))
        self.model, self.scheme, self.spec, self.horizon = model, scheme, spec, horizon
        self.region = np.ones((points, points), dtype=bool)
        self._robustness = None

    @property
    def robustness(self) -> np.ndarray:
        """(P, P) robustness of the model trajectory from each grid node (x0 along axis 0, theta0 along 1)."""
        if self._robustness is None:
            xx, tt = np.meshgrid(*self.axes, indexing="ij")
            x0s = np.stack([xx.ravel(), 0 * xx.ravel(), 0 * xx.ravel(), tt.ravel()], -1)
            r = _robustness(self.model, self.scheme, self.spec, self.horizon, jnp.asarray(x0s))
            self._robustness = np.asarray(r).reshape(xx.shape)
        return self._robustness

    def safe_set(self, d: float = 0.0) -> np.ndarray:
        return self.robustness >= d

    def area(self, d: float = 0.0) -> float:
        return area_fraction(self.safe_set(d), self.region)

    def area_curve(self, ds) -> np.ndarray:
        return np.array([self.area(d) for d in np.asarray(ds)])


def model_trajectories(model: System, scheme: ControlScheme, x0s, horizon: int = HORIZON) -> np.ndarray:
    """(K, H+1, 4) model states from each of ``x0s`` (K, 4) under the controller."""
    return np.asarray(_states(model, scheme, horizon, jnp.asarray(x0s, dtype=float)))


@functools.partial(jax.jit, static_argnames=("model", "horizon"))
def _robustness(model, scheme, spec, horizon, x0s):
    return jax.vmap(lambda x0: spec.robustness(jax.vmap(model.output)(_rollout(model, scheme, horizon, x0))))(x0s)


def _rollout(model, scheme, horizon, x0):
    xs, _ = rollout(model, lambda x, t: scheme.control(jnp.zeros(0), x, t, 0.0), x0, horizon)
    return xs


@functools.partial(jax.jit, static_argnames=("model", "horizon"))
def _states(model, scheme, horizon, x0s):
    return jax.vmap(lambda x0: _rollout(model, scheme, horizon, x0))(x0s)


class _SteeringDynamics(hj.ControlAndDisturbanceAffineDynamics):
    """The bicycle model's lateral state (x, theta, v) on the mission's speed profile (v' = a_bar until v_max,
    then 0, as the controller drives M) with the steering free: x' = v sin(theta), theta' = (v / l) kappa,
    kappa = tan(omega) in [-1, 1] (|omega| <= pi/4; the dynamics are affine in kappa)."""

    def __init__(self, wheelbase: float, accel: float, v_max: float):
        self.wheelbase, self.accel, self.v_max = wheelbase, accel, v_max
        super().__init__("max", "min", hj.sets.Box(-jnp.ones(1), jnp.ones(1)),
                         hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))

    def open_loop_dynamics(self, state, time):
        return jnp.array([state[2] * jnp.sin(state[1]), 0.0, jnp.where(state[2] < self.v_max, self.accel, 0.0)])

    def control_jacobian(self, state, time):
        return jnp.array([[0.0], [state[2] / self.wheelbase], [0.0]])

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((3, 1))


@functools.lru_cache(maxsize=16)
def steering_model(wheelbase: float = WHEELBASE, accel: float = ACCEL, v_max: float = V_MAX) -> DiscretizedSystem:
    """(x, theta, v) under any steering law (``_SteeringDynamics``), output x; one instance per parameter value
    (hj compiles per dynamics instance); built concretely even from inside a trace (see the quadrotor's)."""
    with jax.ensure_compile_time_eval():
        return DiscretizedSystem(_SteeringDynamics(wheelbase, accel, v_max), DT, output_dims=(0,))


VIABILITY_GRID = GridSpec(lo=(-0.75, -1.4, -0.8), hi=(0.75, 1.4, 3.2), shape=(61, 57, 41),
                          names=("x", "theta", "v"))
"""Covers X0 (at v = 0, a node) and the lane |x| <= 0.5 with 0.25 m of margin; v up to v_max + 0.4 m/s."""


def viability_sets(grid_spec: GridSpec = VIABILITY_GRID, solver: SolverSettings = SolverSettings(),
                   x0_box=X0_BOX) -> ModelSafeSets:
    """The viability kernel of the lane |x| <= 0.5 - d over H for the bicycle model with free steering (what
    any steering controller could keep in the lane; level-set module), over X0 at v = 0."""
    (lo, hi) = check_box("X0", x0_box)
    spec = Spec.make(HORIZON, reach=Box(jnp.array([-HALF_WIDTH_SPEC]), jnp.array([HALF_WIDTH_SPEC])))
    return ModelSafeSets(steering_model(), grid_spec, spec, HORIZON, ((lo[0], lo[1], 0.0), (hi[0], hi[1], 0.0)),
                    solver=solver)
