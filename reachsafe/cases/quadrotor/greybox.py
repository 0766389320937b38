"""The vertical quadrotor as a grey-box model: the base model z' = v_z, v_z' = k u + g and a catalog of named
physical effects, the hypotheses about what it is missing.

Each effect but the lag adds a term ``term(p, z, vz, thrust, t, k)`` to v_z' (affine in the thrust, so that
the extended model stays control-affine for level sets); ``actuator_lag`` instead filters the command through
the hidden thrust state w, w' = (u - w) / tau, and the thrust follows w. Users can add their own effects with
``register_effect``.
"""

import dataclasses

import jax.numpy as jnp

from reachsafe.errors import ReachsafeError, check_finite
from reachsafe.identification.greybox import Effect, GreyBoxModel
from reachsafe.registry import Registry

INF = float("inf")
CATALOG = Registry("effect")
register_effect = CATALOG.register
"""Add an effect to the catalog (a new name; the catalog's own names are reserved)."""


def unregister_effect(name: str) -> None:
    CATALOG.pop(name, None)


@dataclasses.dataclass(frozen=True)
class VerticalFlight(GreyBoxModel):
    """z' = v_z, v_z' = k thrust + g + sum of active effect terms; thrust = u, or the lag state w.

    Args:
        k: the thrust gain the user's model assumes [m/s^2 at u = 1]; g: gravity [m/s^2].
    """

    k: float = 12.0
    g: float = -9.8
    name = "quadrotor-vertical"
    states = ("z", "vz")
    controls = ("u",)
    control_bounds = ((0.0, 1.0),)
    output = 0
    n_hidden = 1

    def __post_init__(self):
        check_finite("k", self.k)
        check_finite("g", self.g)
        if self.k <= 0:
            raise ReachsafeError(f"the model's thrust gain k must be positive, got {self.k!r}")

    @property
    def catalog(self) -> dict:
        return dict(CATALOG)

    def derivative(self, s, u, t, theta, active, effects, slices):
        z, v, w = s
        lag = [i for i, e in enumerate(effects) if e.hidden]
        lag_on = active[lag[0]] > 0 if lag else False
        tau = theta[slices[lag[0]]][0] if lag else 1.0
        thrust = jnp.where(lag_on, w, u[0])
        a = self.k * thrust + self.g
        for e, sl, on in zip(effects, slices, active):
            if not e.hidden:
                a = a + on * e.term(theta[sl], z, v, thrust, t, self.k)
        return jnp.stack([v, a, jnp.where(lag_on, (u[0] - w) / tau, 0.0)])

    def hidden_start(self, u0):
        """The log starts with the thrust settled on the first command: w = u."""
        return u0[..., :1]

    def describe(self) -> dict:
        return {"k": self.k}


for _effect in (
    Effect("thrust_gain", ("delta_k",), ((0.0,),), ((-20.0, 20.0),), ("m/s^2",),
           lambda p, z, vz, thrust, t, k: p[0] * thrust,
           "the thrust gain k is wrong: true gain k + delta_k", physical=((-INF, INF),)),
    Effect("gravity_bias", ("b",), ((0.0,),), ((-5.0, 5.0),), ("m/s^2",),
           lambda p, z, vz, thrust, t, k: p[0] + 0.0 * z,
           "a constant acceleration offset (mass or gravity error, a trim bias)", physical=((-INF, INF),)),
    Effect("linear_drag", ("c",), ((0.0,),), ((-5.0, 5.0),), ("1/s",),
           lambda p, z, vz, thrust, t, k: -p[0] * vz,
           "drag proportional to v_z: acceleration -c v_z", physical=((0.0, INF),)),
    Effect("quadratic_drag", ("c",), ((0.0,),), ((-2.0, 2.0),), ("1/m",),
           lambda p, z, vz, thrust, t, k: -p[0] * vz * jnp.abs(vz),
           "aerodynamic drag: acceleration -c v_z |v_z|", physical=((0.0, INF),)),
    # p = 80 is the exponential limit of the power law within the search: reaching it is a shape, not a cut-off
    Effect("ground_effect", ("a", "h", "p"), ((0.0, 0.05, 2.0), (0.0, 2.0, 20.0)),
           ((-2.0, 2.0), (0.01, 10.0), (1.0, 80.0)), ("1", "m", "1"),
           lambda p, z, vz, thrust, t, k: p[0] * k * thrust * (1.0 + jnp.maximum(z, 0.0) / p[1]) ** -p[2],
           "extra thrust near the floor: k u a (1 + z / h)^-p (p = 2: the inverse-square decay of rotor theory, "
           "large p: an exponential decay)", physical=((0.0, INF), (0.0, INF), (1.0, 80.0))),
    Effect("actuator_lag", ("tau",), ((0.03,), (0.1,)), ((0.005, 0.5),), ("s",), None,
           "the thrust follows the command through a first-order lag of time constant tau", hidden=True,
           physical=((0.0, INF),)),
    Effect("thrust_decay", ("rate",), ((0.0,),), ((-1.0, 1.0),), ("1/s",),
           lambda p, z, vz, thrust, t, k: -p[0] * k * thrust * t,
           "the thrust gain drifts during a flight (battery sag): k (1 - rate t)", physical=((0.0, INF),)),
):
    register_effect(_effect)
