"""The quadrotor abstraction extended by identified effects, as dynamics the level-set module can solve, and
the safe-set area it gains.

Terms without thrust (biases, drags) go to the drift, terms with it (gain error, ground effect, decay) to the
control Jacobian; thrust decay makes them time-varying (time in flight = ``flight_time`` at the start of the
horizon plus the forward time); an actuator lag adds the thrust state w and a 3-D grid (see
``ExtendedQuadrotorDynamics`` for the forms that are not affine in u).
"""

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.grids import GridSpec
from reachsafe.levelset import area_fraction
from reachsafe.resolve import Resolver, solve_concurrently
from reachsafe.systems import DiscretizedSystem

from .dynamics import VerticalQuadrotor
from .greybox import lag_rate, root
from .study import HORIZON, X0_HI, X0_LO, quadrotor_spec


class ExtendedQuadrotorDynamics(hj.ControlAndDisturbanceAffineDynamics):
    """z' = v, v' = a(z, v, thrust, t), thrust = u or the lag state w.

    Control-affine as hj_reachability needs it: without a lag, a is affine in u for every catalog term but the
    rotor-drag form (-c sqrt(u) v_z); with a command lag w' = (u - w) / tau is affine in u; with a rotor-speed
    lag w' = 2 sqrt(w) (sqrt(u) - sqrt(w)) / tau is affine in c = sqrt(u), a bijection of [0, 1] that keeps the
    bang-bang optimum, so the control is u everywhere outside (``__call__`` takes u, the optimal control is
    returned as u = c^2). The forms that are not affine in either (rotor drag without a lag, the asymmetric
    lag: one time constant up, another down) have their Hamiltonian maximised over ``CONTROL_CANDIDATES``
    commands instead."""

    CONTROL_CANDIDATES = 65

    def __init__(self, identifier, fit, flight_time: float = 0.0):
        self.identifier, self.fit, self.model = identifier, fit, identifier.model
        self.theta = jnp.asarray(fit.theta)
        self.lag = "actuator_lag" in fit.active
        lag = fit.theta[identifier.slices[identifier.index("actuator_lag")]] if self.lag else None
        self.tau, self.lag_params = (float(lag[0]), jnp.asarray(lag)) if self.lag else (None, None)
        lag_form = identifier.form(fit, "actuator_lag") if self.lag else None
        self.rotor_lag = lag_form == "rotor_speed"
        rotor_drag = "linear_drag" in fit.active and identifier.form(fit, "linear_drag") == "rotor_drag"
        self.affine = lag_form in ("command", "rotor_speed") or not (self.lag or rotor_drag)
        self.flight_time = flight_time
        n = 3 if self.lag else 2
        super().__init__("max", "min", hj.sets.Box(jnp.zeros(1), jnp.ones(1)),
                         hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))
        self.n = n

    def __call__(self, state, control, disturbance, time):
        if not self.affine and self.lag:
            return jnp.array([state[1], self._acceleration(state, state[2], time),
                              lag_rate(state[2], control[0], *self.lag_params)])
        if not self.affine:
            return jnp.array([state[1], self._acceleration(state, control[0], time)])
        c = jnp.sqrt(jnp.clip(control, 0.0, 1.0)) if self.rotor_lag else control
        return super().__call__(state, c, disturbance, time)

    def optimal_control_and_disturbance(self, state, time, grad_value):
        if not self.affine:
            u = jnp.linspace(0.0, 1.0, self.CONTROL_CANDIDATES)
            values = jax.vmap(lambda ui: grad_value @ self(state, ui[None], None, time))(u)
            return u[jnp.argmax(values)][None], jnp.zeros(1)
        control, disturbance = super().optimal_control_and_disturbance(state, time, grad_value)
        return (control ** 2 if self.rotor_lag else control), disturbance

    def partial_max_magnitudes(self, state, time, value, grad_value_box):
        if not self.affine:
            u = jnp.linspace(0.0, 1.0, self.CONTROL_CANDIDATES)
            return jnp.max(jax.vmap(lambda ui: jnp.abs(self(state, ui[None], None, time)))(u), axis=0)
        return super().partial_max_magnitudes(state, time, value, grad_value_box)

    def _acceleration(self, state, thrust, time):
        t_flight = self.flight_time + time  # forward time since the start of the horizon
        a = self.model.k * thrust + self.model.g
        for effect, sl in zip(self.identifier.effects, self.identifier.slices):
            if effect.name in self.fit.active and not effect.hidden:
                a = a + effect.term(self.theta[sl], state[0], state[1], thrust, t_flight, self.model.k)
        return a

    def open_loop_dynamics(self, state, time):
        if self.lag:
            a = self._acceleration(state, state[2], time)
            decay = 2.0 * jnp.maximum(state[2], 0.0) if self.rotor_lag else state[2]
            return jnp.array([state[1], a, -decay / self.tau])
        return jnp.array([state[1], self._acceleration(state, 0.0, time)])

    def control_jacobian(self, state, time):
        if self.lag:
            gain = 2.0 * root(state[2]) if self.rotor_lag else 1.0
            return jnp.array([[0.0], [0.0], [gain / self.tau]])
        gain = self._acceleration(state, 1.0, time) - self._acceleration(state, 0.0, time)
        return jnp.array([[0.0], [gain]])

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((self.n, 1))


def safe_set_gain(identifier, fit, d_base: float, d_extended: float, points: int = 81,
                  lag_points: int | None = None) -> dict:
    """Solve the quadrotor spec of Figures 2-3 (avoid z < 0.5 or z > 2.5 over H = 100 steps) for the base model
    (k, exact ZOH) and the extended one, and report the area of E_spec(0) and E_spec(d) over X0. With a lag the
    extended grid is 3-D (``lag_points`` on the thrust axis [-0.35, 1.35], default about points / 5, at least
    9) and the area is taken on the slice of thrust state nearest the hover command."""
    lag_points = max(9, (points // 5) | 1) if lag_points is None else lag_points
    dt, horizon = 0.01, HORIZON
    spec = quadrotor_spec(horizon)
    grid2 = GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(points, points), names=("z", "v_z"))
    model = identifier.model
    base = Resolver(VerticalQuadrotor(k=model.k, g=model.g, dt=dt), grid2, spec, horizon, (X0_LO, X0_HI))
    dynamics = ExtendedQuadrotorDynamics(identifier, fit)
    extended_system = DiscretizedSystem(dynamics, dt, output_dims=(0,), substeps=2)
    if dynamics.lag:
        grid = GridSpec(lo=(0.0, -5.0, -0.35), hi=(3.0, 6.0, 1.35), shape=(points, points, lag_points),
                        names=("z", "v_z", "w"))
        hover = grid.axes()[2][np.argmin(np.abs(grid.axes()[2] + model.g / model.k))]
        region = ((*X0_LO, hover), (*X0_HI, hover))  # areas are read on this slice
    else:
        grid, region = grid2, (X0_LO, X0_HI)
    extended = Resolver(extended_system, grid, spec, horizon, region)
    solve_concurrently([(base, 0.0), (base, d_base), (extended, 0.0), (extended, d_extended)])

    def areas(resolver, d):
        masks = {"E_spec_0": resolver.safe_set(0.0), "E_spec_d": resolver.safe_set(d)}
        region_mask = resolver.region
        if resolver.grid_spec.ndim == 3:  # the thrust-state slice nearest hover
            w_axis = resolver.grid_spec.axes()[2]
            j = int(np.argmin(np.abs(w_axis + model.g / model.k)))
            masks = {k: m[:, :, j] for k, m in masks.items()}
            region_mask = region_mask[:, :, j]
        return {"d": d, **{k: area_fraction(m, region_mask) for k, m in masks.items()}}

    return {"base": areas(base, d_base), "extended": areas(extended, d_extended),
            "grid": " x ".join(str(s) for s in grid.shape)}
