"""The regions a specification is made of (``reachsafe.spec``): sets over the outputs as signed distances,
their inflation and contraction by a distance d (phi(e; d), eq. (8)), and sets that move.

Examples
--------
>>> import jax.numpy as jnp
>>> from reachsafe import sets
>>> floor_and_ceiling = sets.UnionOf((sets.Box(jnp.array([-jnp.inf]), jnp.array([0.5])),
...                                   sets.Box(jnp.array([2.5]), jnp.array([jnp.inf]))))
>>> float(floor_and_ceiling.signed_distance(jnp.array([1.0])))
0.5
"""

from reachsafe.spec import Ball, Box, Complement, Empty, Moving, Region, UnionOf, Whole, contract, inflate

__all__ = ["Ball", "Box", "Complement", "Empty", "Moving", "Region", "UnionOf", "Whole", "contract", "inflate"]
