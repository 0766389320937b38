"""Identification is a library over any grey-box model: a pendulum with its own catalog, and a hidden damping
found by name, with its size, on closed-loop logs."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import reachsafe as rs
from reachsafe.identification import Effect, FlightLog, GreyBoxModel, identify_log

G_OVER_L, GAIN = 9.81, 2.0


@dataclasses.dataclass(frozen=True)
class Pendulum(GreyBoxModel):
    """theta' = omega, omega' = -(g/l) sin(theta) + b u + effects; torque command u in [-1, 1]."""

    name = "pendulum"
    states = ("theta", "omega")
    controls = ("u",)
    control_bounds = ((-1.0, 1.0),)
    output = 0
    n_hidden = 0

    @property
    def catalog(self):
        return {e.name: e for e in (
            Effect("viscous_friction", ("c",), ((0.0,),), ((-5.0, 5.0),), ("1/s",),
                   lambda p, th, om, u: -p[0] * om, "torque -c omega"),
            Effect("coulomb_friction", ("f",), ((0.0,),), ((-5.0, 5.0),), ("rad/s^2",),
                   lambda p, th, om, u: -p[0] * jnp.tanh(om / 0.05), "dry friction -f sign(omega)"),
            Effect("torque_gain", ("delta_b",), ((0.0,),), ((-2.0, 2.0),), ("rad/s^2",),
                   lambda p, th, om, u: p[0] * u, "the actuator gain is b + delta_b"),
        )}

    def derivative(self, s, u, t, effects):
        th, om = s
        return jnp.stack([om, effects.add_terms(-G_OVER_L * jnp.sin(th) + GAIN * u[0], th, om, u[0])])


def pendulum_logs(damping: float, n: int = 16, steps: int = 200, dt: float = 0.02, seed: int = 0) -> FlightLog:
    """Closed-loop swings: a PD law on noisy measurements tracks random angles, plus excitation; the true
    pendulum has viscous damping ``damping`` [1/s]."""
    rng = np.random.default_rng(seed)
    x = np.stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)])
    target = rng.uniform(-1, 1, n)
    xs, us = np.empty((steps, n, 2)), np.empty((steps, n))

    def f(state, time, u):
        th, om = state
        return np.stack([om, -G_OVER_L * np.sin(th) + GAIN * u - damping * om])

    for k in range(steps):
        if k % 50 == 0:
            target = rng.uniform(-1, 1, n)
        measured = x + np.array([[0.002], [0.01]]) * rng.standard_normal((2, n))
        u = np.clip(G_OVER_L / GAIN * np.sin(measured[0]) + 1.5 * (target - measured[0]) - 0.4 * measured[1]
                    + rng.uniform(-0.2, 0.2, n), -1, 1)
        xs[k], us[k] = measured.T, u
        for j in range(10):
            x = rs.systems.rk4(lambda s, time: f(s, time, u), x, k * dt + j * dt / 10, dt / 10)
    t = np.arange(steps) * dt
    return FlightLog(tuple(range(n)), tuple(t for _ in range(n)), tuple(xs[:, i] for i in range(n)),
                     tuple(us[:, i, None] for i in range(n)), dt, Pendulum.states, Pendulum.controls)


def test_hidden_damping_is_named_with_its_size():
    report, _ = identify_log(pendulum_logs(damping=0.5), Pendulum(), n_boot=3)
    assert [e["name"] for e in report.effects] == ["viscous_friction"]
    assert report.effects[0]["coefficients"]["c"] == pytest.approx(0.5, rel=0.1)
    assert report.gain["multi_step_rmse"] > 0.5 and report.model == "pendulum"


def test_the_pendulum_itself_names_nothing():
    report, _ = identify_log(pendulum_logs(damping=0.0, seed=1), Pendulum(), n_boot=3)
    assert report.effects == [] and not report.unexplained


def test_the_identified_pendulum_gets_level_sets_through_the_generic_extended_model():
    """``to_dynamics`` turns the pendulum's grey-box model and a fit into level-set dynamics: with no effect it is
    the base pendulum, with the fitted viscous friction the damped one, each giving the same value tube as a
    hand-written hj model of that pendulum (and the two tubes differ)."""
    import hj_reachability as hj

    from reachsafe.identification import Fit, Identifier
    from reachsafe.identification.dynamics import to_dynamics

    class Damped(hj.ControlAndDisturbanceAffineDynamics):
        def __init__(self, c):
            self.c = c
            super().__init__("max", "min", hj.sets.Box(-jnp.ones(1), jnp.ones(1)),
                             hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))

        def open_loop_dynamics(self, x, t):
            return jnp.array([x[1], -G_OVER_L * jnp.sin(x[0]) - self.c * x[1]])

        def control_jacobian(self, x, t):
            return jnp.array([[0.0], [GAIN]])

        def disturbance_jacobian(self, x, t):
            return jnp.zeros((2, 1))

    identifier = Identifier(Pendulum())
    grid = rs.GridSpec(lo=(-2.0, -6.0), hi=(2.0, 6.0), shape=(41, 41), names=("theta", "omega"))
    spec = rs.Spec.make(20, avoid=rs.sets.Complement(rs.sets.Box(jnp.array([-1.0]), jnp.array([1.0]))))
    probes = np.random.default_rng(0).uniform(-1, 1, (16, 2))
    areas = []
    for c in (0.0, 0.5):
        theta = identifier._initial_theta()
        theta[identifier.slices[identifier.index("viscous_friction")]] = c
        fit = Fit(("viscous_friction",) if c else (), theta, probes, 1.0, 1, 1)
        generic = to_dynamics(identifier, fit)
        assert generic.affine and generic.states == ("theta", "omega")
        tubes = [rs.ModelSafeSets(rs.DiscretizedSystem(d, 0.05, output_dims=(0,)), grid, spec, 20,
                             ((-0.95, -5.0), (0.95, 5.0))).tube(0.0) for d in (generic, Damped(c))]
        np.testing.assert_allclose(tubes[0].values, tubes[1].values, atol=1e-9)
        region = rs.levelset.box_mask(grid, (-0.95, -5.0), (0.95, 5.0))
        areas.append(rs.levelset.area_fraction(rs.levelset.safe_mask(tubes[0], region), region))
    assert 0 < areas[0] < 1 and areas[0] != areas[1]
