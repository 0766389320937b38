"""Reach-avoid specifications on outputs y = C x (paper, Section 2) and the distances of Section 5.

Its sets are regions over the outputs (``reachsafe.sets``: signed-distance functions h, positive outside the
set, negative inside, paper Section 5). A specification phi(e) asks that y(t) avoids A(t) and stays in R(t) for every
t in {0, ..., H}. Where A(t) is empty or R(t) is the whole space the corresponding term is +inf,
as the paper states.

The *margin* of an output y at time t is ``min(h(y, A(t)), -h(y, R(t)))`` and the *robustness* of a
trajectory is its minimum over t. A trajectory satisfies the tightened specification phi(e; d)
(avoid sets inflated, reach sets contracted by d, eq. (8)) exactly when its robustness is at
least d: for any set K and point y outside K + B(d), dist(y, K + B(d)) = dist(y, K) - d, and y lies in
R - B(d) iff dist(y, R^c) >= d.

One convention for "inside", everywhere in reachsafe: a margin of exactly 0 is safe. Avoid sets are open
(their boundary is not a failure: "avoid z < 0.5" allows z = 0.5), reach sets closed; satisfaction is
robustness >= d and the level sets' safe sets are V_H - d >= 0 (``reachsafe.levelset``), so a trajectory
and a set agree on the boundary. A NaN output never satisfies anything (NaN >= d is false).

Whether the margin is checked between the control instants too is a property of the spec, not of how its
sets are written: a spec whose sets do not move and apply at every step is checked continuously (the level
sets' backward reachable tube), any other at the control instants (``Spec.time_invariant``); a ``Moving``
set with zero velocity does not move.
"""

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reachsafe.errors import ReachsafeError
from reachsafe.sets import Empty, Region, Whole, contract, inflate


@struct.dataclass
class Spec:
    """A reach-avoid specification phi(e) over t = 0..H (paper, eq. (1)); build one with ``Spec.make``.

    Parameters
    ----------
    avoid : Region
        The avoid set A (``Empty()`` for none).
    reach : Region
        The reach set R (``Whole()`` for none).
    avoid_active : bool array (H+1,)
        Times at which A applies (A(t) is empty elsewhere).
    reach_active : bool array (H+1,)
        Times at which R applies (R(t) is the whole space elsewhere).
    output_periods : array (n_y,)
        The period of each output that is an angle, 0 for the others (output distances use the wrapped
        difference); empty when no output is periodic.

    Raises
    ------
    ReachsafeError
        From ``make``: a horizon that is not a positive integer, times outside 0..H, a negative period.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe import Spec
    >>> from reachsafe.sets import Box, UnionOf
    >>> spec = Spec.make(3, avoid=UnionOf((Box(jnp.array([-jnp.inf]), jnp.array([0.5])),
    ...                                  Box(jnp.array([3.5]), jnp.array([jnp.inf])))))
    >>> ys = jnp.array([[1.0], [0.8], [0.7], [0.9]])
    >>> round(float(spec.robustness(ys)), 6), bool(spec.satisfied(ys, d=0.3)), int(spec.first_violation(ys))
    (0.2, False, -1)
    """

    avoid: Region
    reach: Region
    avoid_active: jax.Array
    reach_active: jax.Array
    output_periods: jax.Array = struct.field(default_factory=lambda: jnp.zeros(0))

    @classmethod
    def make(cls, horizon: int, avoid: Region | None = None, reach: Region | None = None,
             avoid_times=None, reach_times=None, output_periods=None) -> "Spec":
        """Build a spec of ``horizon`` steps; ``avoid_times`` / ``reach_times`` list the times at which each set
        applies (default: all of 0..H); ``output_periods`` gives the period of each output (0: not periodic).

        Raises
        ------
        ReachsafeError
            A horizon that is not a positive integer, times outside 0..H, a negative or non-finite period."""
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ReachsafeError(f"horizon must be a positive integer, got {horizon!r}")

        def active(times, name):
            if times is None:
                return jnp.ones(horizon + 1, dtype=bool)
            times = np.asarray(times, dtype=int).ravel()
            if np.any((times < 0) | (times > horizon)):
                raise ReachsafeError(f"{name} {times.tolist()} must lie in 0..{horizon}")
            return jnp.zeros(horizon + 1, dtype=bool).at[times].set(True)

        if output_periods is None:
            periods = jnp.zeros(0)
        else:
            periods = np.asarray(output_periods, dtype=float).ravel()
            if np.any(~np.isfinite(periods) | (periods < 0)):
                raise ReachsafeError(f"output_periods must be finite and >= 0, got {periods.tolist()}")
            periods = jnp.asarray(periods)
        return cls(avoid=Empty() if avoid is None else avoid, reach=Whole() if reach is None else reach,
                   avoid_active=active(avoid_times, "avoid_times"),
                   reach_active=active(reach_times, "reach_times"), output_periods=periods)

    @property
    def horizon(self) -> int:
        return self.avoid_active.shape[-1] - 1

    def tighten(self, d) -> "Spec":
        """phi(e; d): avoid set inflated and reach set contracted by ``d`` (eq. (8))."""
        return self.replace(avoid=inflate(self.avoid, d), reach=contract(self.reach, d))

    def margin(self, y, t):
        """Margin ``min(h(y, A(t)), -h(y, R(t)))`` of one output ``y`` (n_y,) at time index ``t``."""
        return jnp.minimum(jnp.where(self.avoid_active[t], self.avoid.signed_distance(y, t), jnp.inf),
                           jnp.where(self.reach_active[t], -self.reach.signed_distance(y, t), jnp.inf))

    @property
    def time_invariant(self) -> bool:
        """True if the same sets apply at every step (no window, nothing moving)."""
        return (bool(jnp.all(self.avoid_active)) and bool(jnp.all(self.reach_active))
                and not self.avoid.time_varying and not self.reach.time_varying)

    def margins(self, ys):
        """Per-time margins, shape (H+1,), of the outputs ``ys`` (H+1, n_y)."""
        return jax.vmap(self.margin)(ys, jnp.arange(ys.shape[0]))

    def robustness(self, ys):
        """min over t of the margins; NaN if any output is NaN."""
        margins = self.margins(ys)
        return jnp.where(jnp.any(jnp.isnan(ys)), jnp.nan, jnp.min(margins))

    def satisfied(self, ys, d=0.0):
        """True iff the trajectory satisfies phi(e; d), i.e. robustness >= d (False for NaN outputs)."""
        return self.robustness(ys) >= d

    def first_violation(self, ys):
        """First time index with margin < 0 (or a NaN output), or -1 if the trajectory satisfies phi(e)."""
        bad = (self.margins(ys) < 0) | jnp.any(jnp.isnan(ys), axis=-1)
        return jnp.where(jnp.any(bad), jnp.argmax(bad), -1)


def spec_distance(spec: Spec, y_model, y_system):
    """The paper's distance function (eq. (10)) between one model and one system trajectory:
    the robustness of the model trajectory if the system trajectory violates phi(e), else 0.

    Parameters
    ----------
    spec : Spec
    y_model, y_system : arrays (H+1, n_y)
        The outputs of the model and of the system from the same environment under the same controller.

    Returns
    -------
    jax.Array ()
        The distance; a system trajectory with NaN outputs counts as violating, so an unknown outcome can only
        make it larger.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe import Spec
    >>> from reachsafe.sets import Box
    >>> from reachsafe.spec import spec_distance
    >>> spec = Spec.make(1, avoid=Box(jnp.array([-jnp.inf]), jnp.array([0.5])))
    >>> float(spec_distance(spec, jnp.array([[1.0], [0.75]]), jnp.array([[1.0], [0.25]])))
    0.25
    """
    return jnp.where(spec.satisfied(y_system), 0.0, spec.robustness(y_model))


def output_distance(y_model, y_system, periods=None):
    """Sup-norm output distance max_t ||y_S(t) - y_M(t)||_2 of the standard simulation metric (eq. (7)).

    Parameters
    ----------
    y_model, y_system : arrays (H+1, n_y)
    periods : array (n_y,), optional
        Outputs with a period p > 0 (``Spec.output_periods``) use the wrapped difference, in [-p/2, p/2).

    Returns
    -------
    jax.Array ()
        The distance; NaN if either trajectory has NaN outputs.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.spec import output_distance
    >>> float(output_distance(jnp.array([[0.0], [3.0]]), jnp.array([[0.5], [-3.0]]), jnp.array([6.2])))
    0.5
    """
    difference = y_system - y_model
    if periods is not None and periods.shape[0]:
        wrapped = jnp.mod(difference + periods / 2, jnp.where(periods > 0, periods, 1.0)) - periods / 2
        difference = jnp.where(periods > 0, wrapped, difference)
    return jnp.max(jnp.linalg.norm(difference, axis=-1))
