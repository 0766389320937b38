"""One horizontal axis of the near-hover quadrotor as a grey-box model: p' = v, v' = g w, with w the tangent of
the tilt towards +p (tan(pitch) for x, -tan(roll) for y, in the world frame), and the effects that near-hover
flight shows along it (``reachsafe identify --model quadrotor-horizontal``).

- ``attitude_gain``: the horizontal acceleration at a tilt is g (1 + delta) w: the thrust does not balance the
  weight exactly (T = m g (1 + delta) / cos(tilt) while the vehicle holds its height with a mis-set hover
  thrust, or a tilt estimate off by a scale).
- ``attitude_offset``: g b: the attitude estimate is tilted against gravity by atan(b) (an IMU mounted
  askew, an estimator's bias), a constant acceleration at "level".
- ``linear_drag``: -c v, the rotors' H-force and induced drag, linear in airspeed near hover.
- ``quadratic_drag``: -c v |v|, the body's parasitic drag.
- ``attitude_lag``: the tilt follows the commanded one through a first-order lag tau (where w is the command
  the attitude controller was given, not the measured attitude).

The safe-set gain (``safe_set_gain``) is the area of E_spec(d) of one axis between walls at 0.5 and 3.5 m,
for the base axis (``HorizontalAxis``) and the extended one; the extended axis is a part of the 6-D near-hover
model's decomposition like any other (``reachsafe.decomposition``).
"""

import dataclasses

import jax.numpy as jnp
import numpy as np

from reachsafe.errors import ReachsafeError, check_finite
from reachsafe.grids import GridSpec
from reachsafe.identification.dynamics import to_dynamics
from reachsafe.identification.greybox import Effect, EffectCatalog, GreyBoxModel, switched
from reachsafe.levelset import area_fraction
from reachsafe.safe_sets import ModelSafeSets, solve_concurrently
from reachsafe.systems import DiscretizedSystem

from reachsafe.decomposition import keep_in

from .near_hover import HorizontalAxis

INF = float("inf")
TILT_LIMIT = float(np.pi / 4)
"""The largest tilt the model's control range covers: w = tan(tilt) in [-1, 1]."""
WALLS = (0.5, 3.5)
"""The walls of the safe-set gain's spec, m."""
HORIZON = 100
X0 = ((0.6, -2.0), (3.4, 2.0))
"""X0 of the safe-set gain: (p, v)."""


@dataclasses.dataclass(frozen=True)
class HorizontalFlight(GreyBoxModel):
    """p' = v, v' = g w + the effects' terms; w the tilt tangent, or the lag state.

    Parameters
    ----------
    g
        gravity [m/s^2] (positive: the acceleration per unit of tilt tangent).
    """

    g: float = 9.81
    name = "quadrotor-horizontal"
    states = ("p", "v")
    controls = ("w",)
    control_bounds = ((-1.0, 1.0),)
    output = 0
    n_hidden = 1

    def __post_init__(self):
        check_finite("g", self.g)
        if self.g <= 0:
            raise ReachsafeError(f"the horizontal model's g must be positive (the acceleration per unit of tilt "
                                 f"tangent), got {self.g!r}")

    @property
    def catalog(self) -> dict:
        return dict(CATALOG)

    def derivative(self, s, u, t, effects):
        p, v, w = s
        lag = effects.hidden
        lag_on = effects.on(lag[0]) if lag else False
        tilt = jnp.where(lag_on, w, u[0])
        a = effects.add_terms(self.g * tilt, p, v, tilt, t, self.g)
        rate = switched(lag_on, lambda: (u[0] - w) / effects.params(lag[0])[0], w) if lag else jnp.zeros_like(w)
        return jnp.stack([v, a, rate])

    def hidden_start(self, u0):
        """The log starts with the tilt settled on the first command."""
        return u0[..., :1]

    def describe(self) -> dict:
        return {"g": self.g}


# term(p, pos, v, tilt, t, g) -> the added acceleration [m/s^2]; named functions so that models pickle.

def attitude_gain_term(p, pos, v, tilt, t, g):
    return p[0] * g * tilt


def attitude_offset_term(p, pos, v, tilt, t, g):
    return p[0] * g + 0.0 * v


def linear_drag_term(p, pos, v, tilt, t, g):
    return -p[0] * v


def quadratic_drag_term(p, pos, v, tilt, t, g):
    return -p[0] * v * jnp.abs(v)


def tilt_curve(p, w, model, form):
    """The horizontal acceleration at a settled tilt tangent w: g w plus the attitude_gain term."""
    return model.g * w + attitude_gain_term(p, 0.0, 0.0, w, 0.0, model.g)


def offset_curve(p, w, model, form):
    """The horizontal acceleration at a settled tilt tangent w with an attitude offset: g (w + b)."""
    return model.g * (w + p[0])


BUILT_IN = (
    Effect("attitude_gain", ("delta",), ((0.0,),), ((-1.0, 1.0),), ("1",), attitude_gain_term,
           "the horizontal acceleration at a tilt is g (1 + delta) tan(tilt): a thrust that does not balance the "
           "weight exactly, or a tilt estimate off by a scale", physical=((-1.0, INF),), null=(0.0,),
           excitation="tilts over a wider range (a gain error grows with the tilt)",
           curve=tilt_curve, curve_of="w", curve_label="horizontal acceleration [m/s^2]"),
    Effect("attitude_offset", ("b",), ((0.0,),), ((-0.3, 0.3),), ("1",), attitude_offset_term,
           "the attitude estimate is tilted against gravity by atan(b): a constant acceleration g b at level",
           physical=((-INF, INF),), null=(0.0,),
           excitation="tilts to both sides (an offset does not change with the tilt)",
           curve=offset_curve, curve_of="w", curve_label="horizontal acceleration [m/s^2]"),
    Effect("linear_drag", ("c",), ((0.0,),), ((-5.0, 5.0),), ("1/s",), linear_drag_term,
           "the rotors' H-force and induced drag: acceleration -c v", physical=((0.0, INF),), null=(0.0,),
           excitation="flight at several horizontal speeds"),
    Effect("quadratic_drag", ("c",), ((0.0,),), ((-2.0, 2.0),), ("1/m",), quadratic_drag_term,
           "the body's parasitic drag: acceleration -c v |v|", physical=((0.0, INF),), null=(0.0,),
           excitation="fast horizontal flight (quadratic drag grows with v^2)"),
    Effect("attitude_lag", ("tau",), ((0.05,), (0.2,)), ((0.005, 1.0),), ("s",), None,
           "the tilt follows the commanded tilt through a first-order lag of time constant tau", hidden=True,
           physical=((0.0, INF),), null=(0.0,), excitation="fast changes of the commanded tilt"),
)
"""The horizontal axis's own effects."""
CATALOG = EffectCatalog(BUILT_IN)


def safe_set_gain(identifier, fit, d_base: float, d_extended: float, points: int = 81,
                  lag_points: int | None = None, signals: dict | None = None) -> dict:
    """Solve "stay between the walls at 0.5 and 3.5 m over H = 100 steps" for the base axis (g, exact ZOH, the
    model's tilt range) and the extended one, and report the area of E_spec(0) and E_spec(d) over X0 (with a lag,
    on the slice of the tilt state at level)."""
    lag_points = max(9, (points // 5) | 1) if lag_points is None else lag_points
    dt, spec = 0.01, keep_in((WALLS[0],), (WALLS[1],), HORIZON)
    grid2 = GridSpec(lo=(-0.5, -4.0), hi=(4.5, 4.0), shape=(points, points), names=("p", "v"))
    model = identifier.model
    base = ModelSafeSets(HorizontalAxis(model.g, TILT_LIMIT, dt), grid2, spec, HORIZON, X0)
    dynamics = to_dynamics(identifier, fit, signals=signals)
    extended_system = DiscretizedSystem(dynamics, dt, output_dims=(0,), substeps=2)
    if dynamics.n > dynamics.n_measured:  # the lag's tilt state
        grid = GridSpec(lo=(-0.5, -4.0, -1.5), hi=(4.5, 4.0, 1.5), shape=(points, points, lag_points),
                        names=("p", "v", "w"))
        level = float(grid.axes()[2][np.argmin(np.abs(grid.axes()[2]))])
        region = ((*X0[0], level), (*X0[1], level))
    else:
        grid, region = grid2, X0
    extended = ModelSafeSets(extended_system, grid, spec, HORIZON, region)
    solve_concurrently([(base, 0.0), (base, d_base), (extended, 0.0), (extended, d_extended)])

    def areas(sets, d):
        masks, region_mask = {"E_spec_0": sets.safe_set(0.0), "E_spec_d": sets.safe_set(d)}, sets.region
        if sets.grid_spec.ndim == 3:
            j = int(np.argmin(np.abs(sets.grid_spec.axes()[2])))
            masks, region_mask = {k: m[:, :, j] for k, m in masks.items()}, region_mask[:, :, j]
        return {"d": d, **{k: area_fraction(m, region_mask) for k, m in masks.items()}}

    return {"base": areas(base, d_base), "extended": areas(extended, d_extended),
            "grid": " x ".join(str(s) for s in grid.shape)}
