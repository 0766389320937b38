"""Discrete-time systems (models M and JAX-traceable systems S) and closed-loop rollouts.

A ``System`` steps a state under a control held for one sample period (zero-order hold) and maps states to
the outputs y = C x on which specifications live. Systems are small hashable objects (their parameters are
static), so jitted functions that close over them recompile only for a new parameter value.
A ``System`` that also exposes ``dynamics`` (a control-affine ``hj_reachability`` Dynamics of its
continuous-time vector field) can be used by the level-set module.
"""

import abc
import dataclasses

import hj_reachability as hj
import jax
import jax.numpy as jnp

from reachsafe.errors import ReachsafeError, check_finite


class System(abc.ABC):
    """A discrete-time system x(t+1) = step(x(t), u(t), t), y(t) = output(x(t)), JAX-traceable: the abstraction
    M, or a system under test that runs vectorised.

    Subclass it with ``step`` and ``output`` (and ``dynamics``, the continuous-time control-affine vector
    field, for level-set solves); ``dt`` is the control period, ``periodic`` lists ``(dimension, lo, hi)`` of
    state coordinates that are angles: they wrap into [lo, hi).

    Raises
    ------
    ReachsafeError
        ``dynamics`` of a system that has none, at a level-set solve.

    Examples
    --------
    >>> import jax
    >>> import jax.numpy as jnp
    >>> from reachsafe import System
    >>> from reachsafe.systems import rollout
    >>> @jax.tree_util.register_static
    ... class Doubler(System):
    ...     dt = 1.0
    ...     def step(self, x, u, t):
    ...         return 2.0 * x + u
    ...     def output(self, x):
    ...         return x
    >>> rollout(Doubler(), lambda x, t: jnp.ones(1), jnp.zeros(1), 3)[0][:, 0]
    Array([0., 1., 3., 7.], dtype=float64)
    """

    dt: float
    periodic: tuple = ()

    @abc.abstractmethod
    def step(self, x, u, t):
        """Next state from state ``x`` (n_x,) under control ``u`` (n_u,) at step index ``t``."""

    @abc.abstractmethod
    def output(self, x):
        """Output y = C x (n_y,) on which the specification is evaluated."""

    @property
    def dynamics(self) -> hj.ControlAndDisturbanceAffineDynamics:
        """The continuous-time control-affine dynamics for Hamilton-Jacobi solves."""
        raise ReachsafeError(f"{type(self).__name__} has no continuous-time dynamics for level-set solves")


def rk4(f, state, time, h):
    """One classical Runge-Kutta step of x' = f(x, t) from ``state`` at ``time`` over ``h``.

    Plain arithmetic, so the same function integrates NumPy arrays (synthesisers, batch simulators) and JAX
    arrays (models, identification); every integrator in reachsafe is this one.

    Parameters
    ----------
    f : callable
        ``f(state, time) -> derivative``.
    state : array
    time, h : float

    Returns
    -------
    array
        The state at ``time + h``.

    Examples
    --------
    >>> import numpy as np
    >>> from reachsafe.systems import rk4
    >>> float(rk4(lambda x, t: -x, np.array(1.0), 0.0, 0.1))   # exp(-0.1) = 0.904837418...
    0.9048375
    """
    k1 = f(state, time)
    k2 = f(state + 0.5 * h * k1, time + 0.5 * h)
    k3 = f(state + 0.5 * h * k2, time + 0.5 * h)
    k4 = f(state + h * k3, time + h)
    return state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def rollout(system: System, policy, x0, horizon: int):
    """Closed-loop trajectory of ``system`` from ``x0`` under ``policy(x, t) -> u`` (JAX-traceable).

    Parameters
    ----------
    system : System
    policy : callable
        ``policy(x, t) -> u`` (n_u,), traceable.
    x0 : array (n_x,)
    horizon : int
        H.

    Returns
    -------
    states, controls : arrays (H+1, n_x), (H, n_u)

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe import LinearSystem
    >>> from reachsafe.systems import rollout
    >>> xs, us = rollout(LinearSystem(jnp.eye(1), jnp.array([[0.1]]), 0.1), lambda x, t: -jnp.ones(1),
    ...                  jnp.ones(1), 3)
    >>> xs[:, 0], us.shape
    (Array([1. , 0.9, 0.8, 0.7], dtype=float64), (3, 1))
    """
    def advance(x, t):
        u = policy(x, t)
        return system.step(x, u, t), (x, u)

    x_final, (xs, us) = jax.lax.scan(advance, jnp.asarray(x0, dtype=float), jnp.arange(horizon))
    return jnp.concatenate([xs, x_final[None]]), us


@dataclasses.dataclass(frozen=True)
class DiscretizedSystem(System):
    """Any continuous-time hj ``Dynamics`` under zero-order hold, integrated with ``substeps`` RK4 steps per
    sample period; output y = x[output_dims]. This is how a user's own control-affine dynamics enter.

    Time is forward time: step t runs over [t T, (t + 1) T], as the level sets see it. ``periodic`` lists
    ``(dimension, lo, hi)`` of angles that wrap into [lo, hi) after every step (match the grid's periodic
    dimensions). The disturbance is the vector field's ``nominal_disturbance`` where it declares one, else 0
    (level sets reject other models with a disturbance).

    Parameters
    ----------
    vector_field : hj_reachability.Dynamics
        The continuous-time model (control-affine for level sets), e.g. a
        ``hj.ControlAndDisturbanceAffineDynamics`` subclass.
    dt : float
        The control period T.
    output_dims : tuple of int
        The state coordinates that are the output y.
    substeps : int
        RK4 steps per period.
    periodic : tuple of (dimension, lo, hi)

    Raises
    ------
    ReachsafeError
        A vector field that is not an hj ``Dynamics``, a non-positive ``dt``, bad output dimensions, substeps or
        periodic coordinates.

    Examples
    --------
    The own-system tutorial has a Dubins car; the model of the quadrotor case is one:

    >>> import jax.numpy as jnp
    >>> import numpy as np
    >>> from reachsafe import DiscretizedSystem
    >>> from reachsafe.cases.quadrotor import VerticalQuadrotor
    >>> model = DiscretizedSystem(VerticalQuadrotor(k=9.0).dynamics, 0.05, output_dims=(0,))
    >>> np.round(np.asarray(model.step(jnp.array([1.0, 0.0]), jnp.array([1.0]), 0)), 4)
    array([ 0.999, -0.04 ])
    """

    vector_field: hj.Dynamics
    dt: float
    output_dims: tuple[int, ...]
    substeps: int = 10
    periodic: tuple = ()

    def __post_init__(self):
        if not isinstance(self.vector_field, hj.Dynamics):
            raise ReachsafeError(f"vector_field must be an hj_reachability Dynamics, got "
                                 f"{type(self.vector_field).__name__}")
        if check_finite("dt", self.dt) <= 0:
            raise ReachsafeError(f"dt must be positive, got {self.dt!r}")
        dims = self.output_dims
        if isinstance(dims, int) or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0
                                            for d in dims) or not dims:
            raise ReachsafeError(f"output_dims must be a non-empty sequence of state indices, got {dims!r}")
        object.__setattr__(self, "output_dims", tuple(dims))  # a list would not hash (jit needs it static)
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int) or self.substeps < 1:
            raise ReachsafeError(f"substeps must be a positive integer, got {self.substeps!r}")
        periodic = tuple(tuple(p) for p in self.periodic)
        if any(len(p) != 3 or not p[1] < p[2] for p in periodic):
            raise ReachsafeError(f"periodic must list (dimension, lo, hi) with lo < hi, got {self.periodic!r}")
        object.__setattr__(self, "periodic", periodic)

    def step(self, x, u, t):
        h = self.dt / self.substeps
        n_u = self.vector_field.control_space.lo.shape
        if jnp.shape(u) != n_u:
            raise ReachsafeError(f"the control has shape {jnp.shape(u)}, the model's control space {n_u}")
        disturbance = getattr(self.vector_field, "nominal_disturbance", None)
        if disturbance is None:
            disturbance = jnp.zeros(self.vector_field.disturbance_space.lo.shape)

        def f(state, time):
            return self.vector_field(state, u, disturbance, time)

        def substep(i, state):
            return rk4(f, state, (t + i / self.substeps) * self.dt, h)

        x = jax.lax.fori_loop(0, self.substeps, substep, x)
        for d, lo, hi in self.periodic:
            x = x.at[d].set(lo + jnp.mod(x[d] - lo, hi - lo))
        return x

    def output(self, x):
        return x[jnp.array(self.output_dims)]

    @property
    def dynamics(self):
        return self.vector_field


@dataclasses.dataclass(frozen=True, eq=False)
class LinearSystem(System):
    """x(t+1) = A x(t) + B u(t), y = x (the paper's running example, Section 4). Hashed by identity.

    Parameters
    ----------
    A : array (n, n)
    B : array (n, m)
    dt : float
        The step's length in seconds.

    Raises
    ------
    ReachsafeError
        Matrices of the wrong shapes or with non-finite entries.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe import LinearSystem
    >>> LinearSystem(jnp.eye(2), jnp.ones((2, 1))).step(jnp.zeros(2), jnp.ones(1), 0)
    Array([1., 1.], dtype=float64)
    """

    A: jax.Array
    B: jax.Array
    dt: float = 1.0

    def __post_init__(self):
        A, B = jnp.asarray(self.A, dtype=float), jnp.asarray(self.B, dtype=float)
        if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
            raise ReachsafeError(f"linear system needs A (n, n) and B (n, m), got {A.shape} and {B.shape}")
        if not (jnp.all(jnp.isfinite(A)) and jnp.all(jnp.isfinite(B))):
            raise ReachsafeError("linear system matrices A and B must be finite")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)

    def step(self, x, u, t):
        return self.A @ x + self.B @ u

    def output(self, x):
        return x
