"""Named physical effects: hypotheses about what a model of vertical flight is missing (issue: identify).

Each effect adds a term to the vertical acceleration v_z' of the base model
z' = v_z, v_z' = k u + g, as a JAX-traceable function of its parameters, the state, the thrust input, the
time in flight and the model's k. ``actuator_lag`` instead filters the command: w' = (u - w) / tau, and the
thrust follows w. Users can add their own with ``register_effect``.
"""

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp

from reachsafe.errors import ReachsafeError


@dataclasses.dataclass(frozen=True)
class Effect:
    """A named effect.

    Attributes:
        name: its name in reports.
        params: parameter names; ``initial`` starting values (several rows: starts of a profile over the
            nonlinear ones, the best fit wins); ``bounds`` (lo, hi) per parameter; ``units`` per parameter.
        term: ``term(p, z, vz, thrust, t, k) -> acceleration`` added to v_z' (None for the lag); it must be
            affine in ``thrust`` so that the extended model stays control-affine.
        lag: True for the first-order command lag (parameter ``tau``).
        description: what it means physically.
    """

    name: str
    params: tuple
    initial: tuple
    bounds: tuple
    units: tuple
    term: Callable | None
    description: str
    lag: bool = False

    def __post_init__(self):
        n = len(self.params)
        if not all(len(row) == n for row in self.initial) or len(self.bounds) != n or len(self.units) != n:
            raise ReachsafeError(f"effect {self.name!r}: initial, bounds and units need one entry per parameter")
        if (self.term is None) != self.lag:
            raise ReachsafeError(f"effect {self.name!r}: give a term, or lag=True, not both")


CATALOG: dict[str, Effect] = {}


def register_effect(effect: Effect) -> Effect:
    """Add an effect to the catalog (a new name; the catalog's own names are reserved)."""
    if effect.name in CATALOG:
        raise ReachsafeError(f"an effect named {effect.name!r} is already registered")
    CATALOG[effect.name] = effect
    return effect


def unregister_effect(name: str) -> None:
    CATALOG.pop(name, None)


for _effect in (
    Effect("thrust_gain", ("delta_k",), ((0.0,),), ((-20.0, 20.0),), ("m/s^2",),
           lambda p, z, vz, thrust, t, k: p[0] * thrust,
           "the thrust gain k is wrong: true gain k + delta_k"),
    Effect("gravity_bias", ("b",), ((0.0,),), ((-5.0, 5.0),), ("m/s^2",),
           lambda p, z, vz, thrust, t, k: p[0] + 0.0 * z,
           "a constant acceleration offset (mass or gravity error, a trim bias)"),
    Effect("linear_drag", ("c",), ((0.0,),), ((-5.0, 5.0),), ("1/s",),
           lambda p, z, vz, thrust, t, k: -p[0] * vz,
           "drag proportional to v_z: acceleration -c v_z"),
    Effect("quadratic_drag", ("c",), ((0.0,),), ((-2.0, 2.0),), ("1/m",),
           lambda p, z, vz, thrust, t, k: -p[0] * vz * jnp.abs(vz),
           "aerodynamic drag: acceleration -c v_z |v_z|"),
    Effect("ground_effect", ("a", "h", "p"), ((0.0, 0.05, 2.0), (0.0, 2.0, 20.0)),
           ((-2.0, 2.0), (0.01, 10.0), (1.0, 80.0)), ("1", "m", "1"),
           lambda p, z, vz, thrust, t, k: p[0] * k * thrust * (1.0 + jnp.maximum(z, 0.0) / p[1]) ** -p[2],
           "extra thrust near the floor: k u a (1 + z / h)^-p (p = 2: the inverse-square decay of rotor theory, "
           "large p: an exponential decay)"),
    Effect("actuator_lag", ("tau",), ((0.03,), (0.1,)), ((0.005, 0.5),), ("s",), None,
           "the thrust follows the command through a first-order lag of time constant tau", lag=True),
    Effect("thrust_decay", ("rate",), ((0.0,),), ((-1.0, 1.0),), ("1/s",),
           lambda p, z, vz, thrust, t, k: -p[0] * k * thrust * t,
           "the thrust gain drifts during a flight (battery sag): k (1 - rate t)"),
):
    register_effect(_effect)
