"""The quadrotor's extended model as it was written by hand before ``to_dynamics`` replaced it: the reference the
generic model is tested against (the same vector field, optimum, Hamiltonian, dissipation bound and level sets)."""

import hj_reachability as hj
import jax
import jax.numpy as jnp

from reachsafe.cases.quadrotor.greybox import lag_rate, root


class HandWrittenQuadrotorDynamics(hj.ControlAndDisturbanceAffineDynamics):
    """z' = v, v' = a(z, v, thrust, t), thrust = u or the lag state w.

    Control-affine as hj_reachability needs it: without a lag, a is affine in u for every catalog term but the
    rotor-drag form (-c sqrt(u) v_z); with a command lag w' = (u - w) / tau is affine in u; with a rotor-speed
    lag w' = 2 sqrt(w) (sqrt(u) - sqrt(w)) / tau is affine in c = sqrt(u), a bijection of [0, 1] that keeps the
    bang-bang optimum, so the control is u everywhere outside (``__call__`` takes u, the optimal control is
    returned as u = c^2). The forms that are not affine in either (rotor drag or a curved thrust map, quadratic
    or in rotor speed, without a lag; the asymmetric lag: one time constant up, another down) have their
    Hamiltonian maximised over ``CONTROL_CANDIDATES`` commands instead."""

    CONTROL_CANDIDATES = 65

    def __init__(self, identifier, fit, flight_time: float = 0.0):
        self.identifier, self.fit, self.model = identifier, fit, identifier.model
        self.theta = jnp.asarray(fit.theta)
        self.lag = "actuator_lag" in fit.active
        lag = fit.theta[identifier.slices[identifier.index("actuator_lag")]] if self.lag else None
        self.tau = float(lag[0]) if self.lag else None
        self.lag_params = (*jnp.asarray(lag), fit.forms.get("actuator_lag", 0)) if self.lag else None
        lag_form = identifier.form(fit, "actuator_lag") if self.lag else None
        self.rotor_lag = lag_form == "rotor_speed"
        rotor_drag = "linear_drag" in fit.active and identifier.form(fit, "linear_drag") == "rotor_drag"
        self.curved_thrust = not self.lag and "thrust_gain" in fit.active and \
            identifier.form(fit, "thrust_gain") in ("quadratic", "rotor_speed")
        self.affine = lag_form in ("command", "rotor_speed") or not (self.lag or rotor_drag or self.curved_thrust)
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
                form = (self.fit.forms.get(effect.name, 0),) if effect.forms else ()
                a = a + effect.term(self.theta[sl], state[0], state[1], thrust, t_flight, self.model.k, *form)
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
