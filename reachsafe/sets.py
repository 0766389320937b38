"""The regions a specification is made of: sets over the outputs y = C x as signed-distance functions h
(paper, Section 5: positive outside the set, negative inside), their inflation and contraction by a distance d
(phi(e; d), eq. (8)), and sets that move (``reachsafe.spec`` builds a specification from them).

For any set K and a point y outside K + B(d), dist(y, K + B(d)) = dist(y, K) - d, and y lies in R - B(d) iff
dist(y, R^c) >= d: a trajectory satisfies the tightened specification exactly when its robustness is at least d.

Examples
--------
>>> import jax.numpy as jnp
>>> from reachsafe import sets
>>> floor_and_ceiling = sets.UnionOf((sets.Box(jnp.array([-jnp.inf]), jnp.array([0.5])),
...                                   sets.Box(jnp.array([2.5]), jnp.array([jnp.inf]))))
>>> float(floor_and_ceiling.signed_distance(jnp.array([1.0])))
0.5
"""

import abc

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reachsafe.errors import ReachsafeError, check_finite

__all__ = ["Ball", "Box", "Complement", "Empty", "Moving", "Region", "UnionOf", "Whole", "contract", "inflate"]


class Region(abc.ABC):
    """A subset of the output space, possibly moving with time, given by its signed distance function.

    Subclass it with ``signed_distance(y, t)`` (positive outside, negative inside; jittable) and, for a set that
    moves, ``time_varying`` True. reachsafe's sets: ``Box``, ``Ball``, ``Complement``, ``UnionOf``, ``Empty``,
    ``Whole``, ``Moving``, and ``inflate`` / ``contract`` of any of them.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.sets import Region
    >>> class HalfPlane(Region):                      # y_0 >= 1
    ...     def signed_distance(self, y, t=0):
    ...         return 1.0 - y[0]
    >>> float(HalfPlane().signed_distance(jnp.array([3.0])))
    -2.0
    """

    @abc.abstractmethod
    def signed_distance(self, y, t=0):
        """h(y, K(t)) for one output ``y`` of shape (n_y,) at step index ``t``: positive outside K(t), negative
        inside."""

    @property
    def time_varying(self) -> bool:
        """True if the set moves with t."""
        return False


@struct.dataclass
class Box(Region):
    """The axis-aligned box ``lo <= y <= hi`` (exact Euclidean signed distance).

    Parameters
    ----------
    lo, hi : array (n_y,)
        Its corners (an infinite entry leaves that side open).

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.sets import Box
    >>> box = Box(jnp.array([0.0, 0.0]), jnp.array([1.0, 1.0]))
    >>> float(box.signed_distance(jnp.array([4.0, 5.0]))), float(box.signed_distance(jnp.array([0.5, 0.25])))
    (5.0, -0.25)
    """

    lo: jax.Array
    hi: jax.Array

    def signed_distance(self, y, t=0):
        excess = jnp.maximum(self.lo - y, y - self.hi)
        outside = jnp.sqrt(jnp.sum(jnp.maximum(excess, 0.0) ** 2))
        return jnp.where(jnp.any(excess > 0), outside, jnp.max(excess))


@struct.dataclass
class Ball(Region):
    """The Euclidean ball ``||y - center|| < radius``.

    Parameters
    ----------
    center : array (n_y,)
    radius : float or array ()

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.sets import Ball
    >>> float(Ball(jnp.zeros(2), jnp.asarray(0.8)).signed_distance(jnp.array([3.0, 4.0])))
    4.2
    """

    center: jax.Array
    radius: jax.Array

    def signed_distance(self, y, t=0):
        return jnp.linalg.norm(y - self.center) - self.radius


@struct.dataclass
class Complement(Region):
    """The complement of ``inner``: h(y, K^c) = -h(y, K) (exact); e.g. "stay inside the box" as an avoid set.

    Parameters
    ----------
    inner : Region

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.sets import Box, Complement
    >>> outside = Complement(Box(jnp.zeros(1), jnp.ones(1)))
    >>> float(outside.signed_distance(jnp.array([0.25])))
    0.25
    """

    inner: Region

    def signed_distance(self, y, t=0):
        return -self.inner.signed_distance(y, t)

    @property
    def time_varying(self) -> bool:
        return self.inner.time_varying


@struct.dataclass
class UnionOf(Region):
    """The union of ``members``: min of their signed distances, exact outside the union and an upper bound
    inside it (which only makes the inside look shallower).

    Parameters
    ----------
    members : tuple of Region

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.sets import Box, UnionOf
    >>> walls = UnionOf((Box(jnp.array([-jnp.inf]), jnp.array([0.5])), Box(jnp.array([3.5]), jnp.array([jnp.inf]))))
    >>> float(walls.signed_distance(jnp.array([1.0])))
    0.5
    """

    members: tuple

    def signed_distance(self, y, t=0):
        return jnp.min(jnp.stack([m.signed_distance(y, t) for m in self.members]))

    @property
    def time_varying(self) -> bool:
        return any(m.time_varying for m in self.members)


@struct.dataclass
class Empty(Region):
    """The empty set: h = +inf everywhere (``Spec.make``'s avoid set when none is given).

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.sets import Empty
    >>> float(Empty().signed_distance(jnp.zeros(2)))
    inf
    """

    def signed_distance(self, y, t=0):
        return jnp.asarray(jnp.inf)


@struct.dataclass
class Whole(Region):
    """The whole output space: h = -inf everywhere (``Spec.make``'s reach set when none is given).

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.sets import Whole
    >>> float(Whole().signed_distance(jnp.zeros(2)))
    -inf
    """

    def signed_distance(self, y, t=0):
        return jnp.asarray(-jnp.inf)


@struct.dataclass
class Inflated(Region):
    """Minkowski sum K + B(d): h - d, exact outside K + B(d) (where satisfaction is decided)."""

    inner: Region
    d: jax.Array

    def signed_distance(self, y, t=0):
        return self.inner.signed_distance(y, t) - self.d

    @property
    def time_varying(self) -> bool:
        return self.inner.time_varying


@struct.dataclass
class Contracted(Region):
    """Minkowski difference K - B(d) = {y : y + B(d) in K}: h + d, exact inside K - B(d)."""

    inner: Region
    d: jax.Array

    def signed_distance(self, y, t=0):
        return self.inner.signed_distance(y, t) + self.d

    @property
    def time_varying(self) -> bool:
        return self.inner.time_varying


@struct.dataclass
class Moving(Region):
    """``inner`` translated by ``velocity`` per step: K(t) = inner + t * velocity (a moving obstacle or target).

    Parameters
    ----------
    inner : Region
        The set at t = 0.
    velocity : array (n_y,)
        Output units per control step.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.sets import Ball, Moving
    >>> obstacle = Moving(Ball(jnp.zeros(2), jnp.asarray(0.4)), jnp.array([0.03, 0.0]))
    >>> float(obstacle.signed_distance(jnp.array([0.3, 0.0]), t=10)), obstacle.time_varying
    (-0.4, True)
    """

    inner: Region
    velocity: jax.Array

    def signed_distance(self, y, t=0):
        return self.inner.signed_distance(y - t * self.velocity, t)

    @property
    def time_varying(self) -> bool:
        """True unless the velocity is zero (then K(t) is ``inner`` at every t: the same set, checked the same
        way); a velocity that is not a concrete array (traced) counts as moving."""
        try:
            still = not np.any(np.asarray(self.velocity))
        except jax.errors.ConcretizationTypeError:
            return True
        return self.inner.time_varying or not still


def inflate(avoid: Region, d) -> Region:
    """A ⊕ d, the avoid set inflated by the distance ``d >= 0`` (paper, Section 5.1).

    Parameters
    ----------
    avoid : Region
    d : float
        A finite distance >= 0.

    Returns
    -------
    Region
        Its signed distance is h - d, exact outside A ⊕ d (where satisfaction is decided).

    Raises
    ------
    ReachsafeError
        ``d`` negative, NaN or infinite.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.sets import Ball, inflate
    >>> float(inflate(Ball(jnp.zeros(1), jnp.asarray(1.0)), 0.5).signed_distance(jnp.array([2.0])))
    0.5
    """
    return Inflated(avoid, jnp.asarray(_check_distance(d)))


def contract(reach: Region, d) -> Region:
    """R ⊖ d, the reach set contracted by the distance ``d >= 0`` (paper, Section 5.1).

    Parameters
    ----------
    reach : Region
    d : float
        A finite distance >= 0.

    Returns
    -------
    Region
        R ⊖ d = {y : y + B(d) in R}: its signed distance is h + d, exact inside it.

    Raises
    ------
    ReachsafeError
        ``d`` negative, NaN or infinite.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.sets import Box, contract
    >>> float(contract(Box(jnp.zeros(1), jnp.ones(1)), 0.25).signed_distance(jnp.array([0.5])))
    -0.25
    """
    return Contracted(reach, jnp.asarray(_check_distance(d)))


def _check_distance(d) -> float:
    d = check_finite("distance d", float(d) if isinstance(d, (np.floating, np.integer)) else d)
    if d < 0:
        raise ReachsafeError(f"distance d must be >= 0, got {d!r}")
    return d
