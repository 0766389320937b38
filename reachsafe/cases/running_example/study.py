"""The paper's running example (Sections 4 and 6): a linear system with an LQR control scheme.

S: x(t+1) = [[2, 0], [0, 0.1]] x(t) + [1, 0]^T u(t); the abstraction M has B = [1, 0.1]^T. From x0 = 0, reach
the ball ||x(H) - x*|| < gamma = 0.5 at H = 20, with x* = [x1*, 0], x1* ~ Uniform[-4, 4] (R(t) is the whole
plane before H; no avoid set). Pi(e) = {LQR(q, x*) : 0.1 <= q <= 100}, designed on M with Q = q I, R = 1.

Design choices (the paper leaves them open):
- Finite-horizon LQR over H with terminal weight Q: x* is not an equilibrium of M (holding x1* needs
  u = -x1*, which drives x2 to -x1*/9), so the regulator needs an affine term; the finite-horizon tracking
  Riccati recursion gives the exact optimum u(t) = -K(t) x - k(t) of the quadratic cost, no equilibrium
  needed, and honours the horizon the spec is written on.
- q ~ Uniform[0.1, 100]. For the extreme targets |x1*| near 4 only q >~ 10 brings M within gamma (holding
  x1* drives x2 to about -x1*/9, which a soft regulator does not fight), so a uniform q finds a feasible
  controller within a few draws, as the paper reports (within 3); a log-uniform q would spend two thirds of
  its draws below 10 and needs many more tries at the extremes.
- The controller u is the control sequence LQR(q) produces on M, replayed open loop on S (the paper applies
  one sequence u to both). Run as feedback on S's own state (x2 = 0 on S) it would be a different input.
"""

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reachsafe.controllers import ControlScheme
from reachsafe.distances import SsmDistance
from reachsafe.sampling import Environment, EnvironmentDistribution, Problem
from reachsafe.sets import Ball
from reachsafe.spec import Spec
from reachsafe.study import Stage, Study
from reachsafe.systems import LinearSystem, rollout

A = np.array([[2.0, 0.0], [0.0, 0.1]])
B_SYSTEM = np.array([[1.0], [0.0]])
B_MODEL = np.array([[1.0], [0.1]])
HORIZON = 20
GAMMA = 0.5
Q_RANGE = (0.1, 100.0)
TARGET_RANGE = (-4.0, 4.0)


@struct.dataclass
class TargetEnvironments(EnvironmentDistribution):
    """e = x* = [x1*, 0] with x1* ~ Uniform[lo, hi]; x0 = 0; reach ||x(H) - x*|| < gamma at t = H only."""

    lo: float
    hi: float
    gamma: float
    horizon: int = struct.field(pytree_node=False)

    def sample(self, key):
        return target_environment(jax.random.uniform(key, minval=self.lo, maxval=self.hi), self.gamma,
                                  self.horizon)

    def search_size(self) -> int:
        """One coordinate for ``reachsafe.falsify``: the target x1*, [lo, hi] as the unit interval."""
        return 1

    def at(self, z) -> Environment:
        return target_environment(self.lo + jnp.ravel(z)[0] * (self.hi - self.lo), self.gamma, self.horizon)

    def unit(self, env: Environment):
        return jnp.reshape((env.spec.reach.center[0] - self.lo) / (self.hi - self.lo), (1,))


def target_environment(x1_target, gamma=GAMMA, horizon=HORIZON) -> Environment:
    center = jnp.stack([x1_target, jnp.zeros_like(x1_target)])
    return Environment(x0=jnp.zeros(2), spec=Spec.make(horizon, reach=Ball(center, jnp.asarray(gamma)),
                                                       reach_times=[horizon]))


def tracking_lqr(A, B, q, target, horizon):
    """Finite-horizon LQR to a target that need not be an equilibrium: minimises
    sum_{t<H} (x-x*)' qI (x-x*) + u' u + (x_H-x*)' qI (x_H-x*) for x+ = A x + B u.

    Backward recursion on V_t(x) = x' P x + 2 s' x + c: K = (R + B'PB)^-1 B'PA, k = (R + B'PB)^-1 B's,
    P <- Q + A'P(A - BK), s <- -Q x* + (A - BK)' s. Returns gains K (H, n_u, n_x), k (H, n_u) with
    u(t) = -(K(t) x + k(t))."""
    n_x, n_u = B.shape
    Q, R = q * jnp.eye(n_x), jnp.eye(n_u)

    def back(carry, _):
        P, s = carry
        S = R + B.T @ P @ B
        K = jnp.linalg.solve(S, B.T @ P @ A)
        k = jnp.linalg.solve(S, B.T @ s)
        closed = A - B @ K
        return (Q + A.T @ P @ closed, -Q @ target + closed.T @ s), (K, k)

    _, (K, k) = jax.lax.scan(back, (Q, -Q @ target), None, length=horizon)
    return K[::-1], k[::-1]


@struct.dataclass
class LQRScheme(ControlScheme):
    """Pi(e) = {LQR(q, x*)}: q ~ Uniform[q_lo, q_hi], gains designed on the model (A, B) for the
    environment's target x* (the center of its reach ball). Parameters: (K, k, q)."""

    A: jax.Array
    B: jax.Array
    q_lo: float
    q_hi: float
    horizon: int = struct.field(pytree_node=False)

    def draw(self, key, env, d):
        q = jax.random.uniform(key, minval=self.q_lo, maxval=self.q_hi)
        return self.gains(q, env.spec.reach.center) + (q,)

    def gains(self, q, target):
        return tracking_lqr(self.A, self.B, q, target, self.horizon)

    def search_size(self, knots: int | None = None) -> int:
        """One coordinate for ``reachsafe.falsify``: the weight q, [q_lo, q_hi] as the unit interval."""
        return 1

    def params_at(self, z, knots: int | None = None, env=None):
        """LQR(q) for ``env``'s target, q at point ``z`` of the unit interval."""
        q = self.q_lo + jnp.ravel(z)[0] * (self.q_hi - self.q_lo)
        return self.gains(q, env.spec.reach.center) + (q,)

    def unit(self, params, knots: int | None = None):
        return jnp.reshape((params[2] - self.q_lo) / (self.q_hi - self.q_lo), (1,))

    def control(self, params, x, t, d):
        K, k, _ = params
        return -(K[t] @ x + k[t])


def running_example_problem(B_model=B_MODEL, feedback: bool = False, max_tries: int = 50) -> Problem:
    model = LinearSystem(A, B_model)
    scheme = LQRScheme(jnp.asarray(A), jnp.asarray(B_model, dtype=float), *Q_RANGE, horizon=HORIZON)
    return Problem(model=model, environments=TargetEnvironments(*TARGET_RANGE, GAMMA, horizon=HORIZON),
                   scheme=scheme, horizon=HORIZON, feedback=feedback, max_tries=max_tries)


def terminal_errors(problem: Problem, system: LinearSystem, targets, qs):
    """||x(H) - x*|| for model and system, for every target x1* (T,) and every q (Q,): two (T, Q) arrays.
    The system gets the model's control sequence (or, with ``problem.feedback``, the same feedback law)."""
    model, scheme, horizon = problem.model, problem.scheme, problem.horizon

    def one(x1, q):
        env = target_environment(x1, GAMMA, horizon)
        center = env.spec.reach.center
        params = scheme.gains(q, center) + (q,)
        xs_m, us = rollout(model, lambda x, t: scheme.control(params, x, t, 0.0), env.x0, horizon)
        law = (lambda x, t: scheme.control(params, x, t, 0.0)) if problem.feedback else (lambda x, t: us[t])
        xs_s, _ = rollout(system, law, env.x0, horizon)
        return jnp.linalg.norm(xs_m[-1] - center), jnp.linalg.norm(xs_s[-1] - center)

    grid = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, 0)), in_axes=(0, None)))
    err_m, err_s = grid(jnp.asarray(targets), jnp.asarray(qs))
    return np.asarray(err_m), np.asarray(err_s)


class TargetSets:
    """E_spec(d) of the running example over a grid of targets x1*: a target is in it iff some q on a dense
    grid satisfies phi(e; d) on the model, ||x_M(H) - x*|| < gamma - d (the reach ball contracted by d). With
    ``errors`` from the system it is E_S (d = 0). Brute force over (x1*, q): the scheme has one parameter."""

    def __init__(self, errors: np.ndarray, gamma: float = GAMMA):
        self.errors, self.gamma = errors, gamma
        self.region = np.ones(errors.shape[0], dtype=bool)

    def safe_set(self, d: float = 0.0) -> np.ndarray:
        return np.any(self.errors < self.gamma - d, axis=1)

    def area(self, d: float = 0.0) -> float:
        return float(np.mean(self.safe_set(d)))

    def area_curve(self, ds) -> np.ndarray:
        return np.array([self.area(d) for d in np.asarray(ds)])


def running_example_study(*, B_system=B_SYSTEM, n_targets: int = 801, n_q: int = 400) -> Study:
    """d^a and d^b of the running example with E_spec(d) over a target grid, the model's reach radius gamma - d
    at each, and (a stage) the same metrics with the LQR run as feedback on S's own state, for comparison."""
    system = LinearSystem(A, B_system)
    problem = running_example_problem()
    targets = np.linspace(*TARGET_RANGE, n_targets)
    qs = np.geomspace(*Q_RANGE, n_q)
    err_m, err_s = terminal_errors(problem, system, targets, qs)

    def reach_radius(context):
        return {metric: GAMMA - context.estimates[metric].value for metric in ("d_a", "d_b")}

    def closed_loop(context):
        feedback = running_example_problem(feedback=True)
        return {"d_a": context.estimate("closed_loop_d_a", system, feedback, SsmDistance()).value,
                "d_b": context.estimate("closed_loop_d_b", system, feedback).value}

    from reachsafe.plot import area_curve_figure
    return Study(name="running-example", problem=problem, system=system, metrics=("d_a", "d_b"),
                 model_sets=TargetSets(err_m), system_sets=TargetSets(err_s), safe_sets_at=("d_a", "d_b"),
                 guarantee_check=False, shift_exact=False,
                 settings={"horizon": HORIZON, "gamma": GAMMA, "q_distribution": "uniform on [0.1, 100]",
                           "controller_on_system": "open-loop replay", "B_system": np.asarray(B_system).tolist(),
                           "fraction_grid": {"targets": n_targets, "q_values": n_q}},
                 stages=(Stage("reach_radius_for_model", reach_radius), Stage("closed_loop_on_system", closed_loop)),
                 figure=lambda study, result: area_curve_figure(result))
