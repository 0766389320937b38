"""Realistic closed-loop flight logs of a quadrotor's vertical and horizontal axes with hidden effects, for tests and
examples."""

import numpy as np

from reachsafe.identification.logs import FlightLog
from reachsafe.systems import rk4


def synthesize_flights(*, k: float = 12.0, g: float = -9.8, thrust_factor=None, extra_acceleration=None,
                       lag_tau: float | None = None, lag_tau_down: float | None = None, lag_stages: int = 1,
                       delay_steps: int = 0, thrust_map=None,
                       n_flights: int = 60, duration: float = 3.0, dt: float = 0.01, noise=(0.003, 0.02),
                       setpoints=(0.15, 2.2), seed: int = 0, substeps: int = 10) -> FlightLog:
    """Closed-loop flight logs of a vertical quadrotor with hidden effects, for tests and examples.

    True dynamics: z' = v_z, v_z' = k m(w) F(z, t) + g + a(z, v_z, t), with w = u or the command lagged by
    ``lag_tau`` (``lag_stages`` first-order stages of lag_tau / lag_stages each, of ``lag_tau_down`` / lag_stages
    while a stage's input is below its state, default lag_tau; settled on the first command when the log
    starts) and applied ``delay_steps`` samples late, m = ``thrust_map`` (default identity),
    F = ``thrust_factor`` (default 1) and a = ``extra_acceleration`` (default 0; arrays over flights allowed),
    integrated with RK4 at dt / substeps. Each flight tracks random
    altitude set points drawn from ``setpoints`` (a new one every 0.4 to 1 s) with a PD law computed from the
    *noisy measured* state, plus a random piecewise-constant excitation of +-0.12 every 0.1 s: a closed-loop
    log, with regressors correlated with the noise. The command is the recorded u (clipped to [0, 1]); z and
    v_z carry white noise of std ``noise``.
    """
    rng = np.random.default_rng(seed)
    steps, n = int(round(duration / dt)), n_flights
    hover = -g / k
    thrust_factor = thrust_factor or (lambda z, t: np.ones_like(z))
    extra_acceleration = extra_acceleration or (lambda z, v, t: np.zeros_like(z))
    thrust_map = thrust_map or (lambda w: w)
    stages = lag_stages if lag_tau else 0
    z, v = rng.uniform(*setpoints, n), rng.uniform(-0.5, 0.5, n)
    target, next_target = rng.uniform(*setpoints, n), rng.uniform(0.4, 1.0, n)
    excitation, next_excitation = np.zeros(n), np.zeros(n)
    log_x, log_u = np.empty((steps, n, 2)), np.empty((steps, n))

    def f(state, u, time):
        zz, vv, ww = state[0], state[1], state[2:]
        thrust = ww[-1] if stages else u
        a = k * thrust_map(thrust) * thrust_factor(zz, time) + g + extra_acceleration(zz, vv, time)
        inputs = np.concatenate([u[None], ww[:-1]]) if stages else u[None]
        tau = np.where(inputs < ww, lag_tau_down or lag_tau, lag_tau) if stages else 1.0
        lag = (inputs - ww) * stages / tau if stages else np.zeros_like(ww)
        return np.concatenate([np.stack([vv, a]), lag])

    for step in range(steps):
        t = step * dt
        new = t >= next_target
        target = np.where(new, rng.uniform(*setpoints, n), target)
        next_target = np.where(new, t + rng.uniform(0.4, 1.0, n), next_target)
        new = t >= next_excitation - 1e-12
        excitation = np.where(new, rng.uniform(-0.12, 0.12, n), excitation)
        next_excitation = np.where(new, t + 0.1, next_excitation)
        z_meas, v_meas = z + noise[0] * rng.standard_normal(n), v + noise[1] * rng.standard_normal(n)
        u = np.clip(hover + 0.35 * (target - z_meas) - 0.25 * v_meas + excitation, 0.0, 1.0)
        if step == 0:  # the log starts with the thrust settled on the first command
            w, pending = np.repeat(u[None], max(stages, 1), 0), [u] * delay_steps
        log_x[step], log_u[step] = np.stack([z_meas, v_meas], 1), u
        pending.append(u)
        applied = pending.pop(0)
        h, s = dt / substeps, np.concatenate([np.stack([z, v]), w])
        for sub in range(substeps):
            s = rk4(lambda state, time: f(state, applied, time), s, t + sub * h, h)
        z, v, w = s[0], s[1], s[2:]
    t = np.arange(steps) * dt
    return FlightLog(tuple(range(n)), tuple(t for _ in range(n)), tuple(log_x[:, i] for i in range(n)),
                     tuple(log_u[:, i, None] for i in range(n)), dt, ("z", "vz"), ("u",))


def synthesize_horizontal_flights(*, g: float = 9.81, attitude_gain: float = 0.0, attitude_offset: float = 0.0,
                                  linear_drag: float = 0.0, quadratic_drag: float = 0.0,
                                  lag_tau: float | None = None, n_flights: int = 40, duration: float = 3.0,
                                  dt: float = 0.01, noise=(0.003, 0.02), setpoints=(0.8, 3.2), seed: int = 0,
                                  substeps: int = 10) -> FlightLog:
    """Closed-loop logs of one horizontal axis near hover with hidden effects, for tests and examples.

    True dynamics: p' = v, v' = g (1 + ``attitude_gain``) w_a + g ``attitude_offset`` - ``linear_drag`` v -
    ``quadratic_drag`` v |v|, with w_a the commanded tilt tangent w lagged by ``lag_tau`` (settled on the first
    command), integrated with RK4 at dt / substeps. Each flight tracks random positions drawn from
    ``setpoints`` (a new one every 0.5 to 1.2 s) with a PD law on the *noisy measured* state plus a random
    piecewise-constant excitation of +-0.08 every 0.1 s; the recorded control is the command w (clipped to
    [-0.45, 0.45], about 24 degrees), p and v carry white noise of std ``noise``.
    """
    rng = np.random.default_rng(seed)
    steps, n = int(round(duration / dt)), n_flights
    p, v = rng.uniform(*setpoints, n), rng.uniform(-0.5, 0.5, n)
    target, next_target = rng.uniform(*setpoints, n), rng.uniform(0.5, 1.2, n)
    excitation, next_excitation = np.zeros(n), np.zeros(n)
    log_x, log_u = np.empty((steps, n, 2)), np.empty((steps, n))

    def f(state, w, time):
        vv, wa = state[1], state[2]
        tilt = wa if lag_tau else w
        a = g * (1.0 + attitude_gain) * tilt + g * attitude_offset - linear_drag * vv - quadratic_drag * vv * np.abs(vv)
        return np.stack([vv, a, (w - wa) / lag_tau if lag_tau else np.zeros_like(wa)])

    for step in range(steps):
        t = step * dt
        new = t >= next_target
        target = np.where(new, rng.uniform(*setpoints, n), target)
        next_target = np.where(new, t + rng.uniform(0.5, 1.2, n), next_target)
        new = t >= next_excitation - 1e-12
        excitation = np.where(new, rng.uniform(-0.08, 0.08, n), excitation)
        next_excitation = np.where(new, t + 0.1, next_excitation)
        p_meas, v_meas = p + noise[0] * rng.standard_normal(n), v + noise[1] * rng.standard_normal(n)
        w = np.clip(0.12 * (target - p_meas) - 0.15 * v_meas + excitation, -0.45, 0.45)
        if step == 0:
            wa = w.copy()
        log_x[step], log_u[step] = np.stack([p_meas, v_meas], 1), w
        h, s = dt / substeps, np.stack([p, v, wa])
        for sub in range(substeps):
            s = rk4(lambda state, time: f(state, w, time), s, t + sub * h, h)
        p, v, wa = s
    t = np.arange(steps) * dt
    return FlightLog(tuple(range(n)), tuple(t for _ in range(n)), tuple(log_x[:, i] for i in range(n)),
                     tuple(log_u[:, i, None] for i in range(n)), dt, ("p", "v"), ("w",))
