"""Backward reachable tubes of a failure set on hj_reachability, kept one slice per control step.

For a time-invariant spec phi with margin l(x) = min(h(Cx, A), -h(Cx, R)) (see ``reachsafe.spec``),
the value with j steps to go is V_j(x) = max_u min_{s in [0, jT]} l(x(s)), computed by hj_reachability
with the backward-reachable-tube Hamiltonian min(H, 0) and the controller maximising. The set of initial
states from which the abstraction can satisfy phi over H steps is {x0 : V_H(x0) >= 0} (paper, Section 7.1,
where the Level Set Toolbox plays this role).

Interpolation: ``hj.Grid.interpolate`` returns NaN off the domain; here a value off the (non-periodic)
domain is -inf (unsafe, so no NaN reaches a decision: the safety filter treats the domain edge as a wall)
and gradients are taken at the state clipped onto the domain. Periodic dimensions are wrapped, never clipped.

Conventions, checked when a model's level sets are set up (``check_model``): the controller maximises the
value (hj ``control_mode="max"``); the model has no disturbance (the sampler and the oracles have no
disturbance policy, so a disturbance adversarial in the solve would be 0 in every rollout), unless its dynamics
declare ``nominal_disturbance``, the point of the disturbance box every rollout holds (an extended model's logged
signal: adversarial over its range in the solve, at its reference in the rollouts); time is forward
time, seconds since the start of the horizon, in the solve exactly as in ``System.step`` (hj's solve runs
backward from 0 to -H T; ``solve_tube`` shifts it).
"""

import collections
import dataclasses
import functools
import json
import threading

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax import monitoring
from scipy import ndimage

from reachsafe.errors import ReachsafeError
from reachsafe.fingerprint import describe
from reachsafe.grids import GridSpec
from reachsafe.runtime import require_x64
from reachsafe.spec import Spec
from reachsafe.systems import System

ACCURACIES = ("low", "medium", "high", "very_high")
"""hj_reachability's presets, from first order in space and time to WENO5 with third-order TVD Runge-Kutta."""


@dataclasses.dataclass(frozen=True)
class SolverSettings:
    """How the level-set solves run (hj_reachability's ``SolverSettings.with_accuracy``): one object passed to
    ``solve_tube``, ``ModelSafeSets`` and every case study.

    Parameters
    ----------
    accuracy : str
        hj_reachability's preset (``ACCURACIES``); the default, ``very_high``, is WENO5 in space and
        third-order TVD Runge-Kutta in time.
    cfl_number : float
        The Courant number in (0, 1] by which hj chooses its internal time steps (hj's default 0.75).

    Raises
    ------
    ReachsafeError
        An unknown preset or a CFL number outside (0, 1].

    Examples
    --------
    >>> from reachsafe import SolverSettings
    >>> SolverSettings().accuracy
    'very_high'
    >>> SolverSettings(accuracy="fast")
    Traceback (most recent call last):
    reachsafe.errors.ReachsafeError: accuracy must be one of low, medium, high, very_high, got 'fast'
    """

    accuracy: str = "very_high"
    cfl_number: float = 0.75

    def __post_init__(self):
        if self.accuracy not in ACCURACIES:
            raise ReachsafeError(f"accuracy must be one of {', '.join(ACCURACIES)}, got {self.accuracy!r}")
        if isinstance(self.cfl_number, bool) or not isinstance(self.cfl_number, (int, float)) or \
                not 0 < self.cfl_number <= 1:
            raise ReachsafeError(f"the CFL number must lie in (0, 1], got {self.cfl_number!r}")

    def hj(self, **kwargs) -> hj.SolverSettings:
        """hj_reachability's settings for these (``kwargs``: hj's other fields, e.g. the postprocessor)."""
        return hj.SolverSettings.with_accuracy(self.accuracy, CFL_number=float(self.cfl_number), **kwargs)


@struct.dataclass
class ValueTube:
    """Value slices V[j] (j steps to go, j = 0..H) on a grid, with their spatial gradients (``solve_tube``).

    Parameters
    ----------
    grid : hj_reachability.Grid
    values : array (H+1, *grid.shape)
    gradients : array (H+1, *grid.shape, n_x)
    dt : float
        Sample period T of the control steps.

    Examples
    --------
    >>> from reachsafe.cases.examples import quadrotor_level_sets
    >>> model_sets = quadrotor_level_sets()
    >>> tube = model_sets.tube(0.0)
    >>> tube.horizon, tube.values.shape, tube.gradients.shape, tube.dt
    (10, (11, 41, 41), (11, 41, 41, 2), 0.01)
    """

    grid: hj.Grid
    values: jax.Array
    gradients: jax.Array
    dt: float = struct.field(pytree_node=False)

    @property
    def horizon(self) -> int:
        return self.values.shape[0] - 1

    @property
    def periodic(self) -> np.ndarray:
        """(n_x,) True for the grid's periodic dimensions."""
        return np.array([bc is hj.boundary_conditions.periodic for bc in self.grid.boundary_conditions])

    def _onto_domain(self, x):
        """``x`` clipped onto the domain in non-periodic dimensions (periodic ones wrap in the interpolation),
        and whether it was inside."""
        lo, hi, periodic = self.grid.domain.lo, self.grid.domain.hi, self.periodic
        inside = jnp.all(periodic | ((x >= lo) & (x <= hi)))
        return jnp.where(periodic, x, jnp.clip(x, lo, hi)), inside

    def value(self, j, x):
        """V_j(x) by multilinear interpolation; -inf off the domain (periodic dimensions wrap)."""
        x, inside = self._onto_domain(x)
        return jnp.where(inside, self.grid.interpolate(self.values[j], x), -jnp.inf)

    def gradient(self, j, x):
        """grad V_j at ``x`` clipped onto the domain (n_x,; periodic dimensions wrap)."""
        return self.grid.interpolate(self.gradients[j], self._onto_domain(x)[0])

    def shifted(self, d) -> "ValueTube":
        """The tube of phi(e; d) when phi's sets are inflated/contracted by ``d``: V - d.

        Exact for the PDE: inflating every set by d lowers the margin l by d, and both the min over time and
        the max over controls commute with a constant shift. Numerically, hj's extrapolate-away-from-zero
        boundary condition depends on the sign of the values at the domain edge, so a re-solve differs from
        V - d near the edges; over X0 the two agree to about 1e-12 (``ModelSafeSets.shift_error``)."""
        return self.replace(values=self.values - d)


def check_model(system: System, grid_spec) -> None:
    """Raise unless ``system`` can have level sets on ``grid_spec``: see the conventions in the module docstring;
    the model's periodic coordinates (which its steps wrap) are the grid's periodic dimensions, over the same
    range."""
    grid_ndim = grid_spec.ndim
    dynamics = system.dynamics
    if dynamics.control_mode != "max":
        raise ReachsafeError(f"the model's dynamics have control_mode={dynamics.control_mode!r}: reachsafe's "
                             "controller keeps the abstraction safe, so it maximises the value (control_mode='max')")
    lo, hi = np.asarray(dynamics.disturbance_space.lo), np.asarray(dynamics.disturbance_space.hi)
    nominal = getattr(dynamics, "nominal_disturbance", None)
    if nominal is not None:
        nominal = np.asarray(nominal, dtype=float)
        if nominal.shape != lo.shape or not np.all((lo <= nominal) & (nominal <= hi)):
            raise ReachsafeError(f"the model's nominal disturbance {nominal.tolist()} is not a point of its "
                                 f"disturbance box [{lo.tolist()}, {hi.tolist()}]")
    elif np.any(lo != hi):
        raise ReachsafeError("the model has a disturbance (a non-degenerate disturbance_space): the level sets "
                             "would make it adversarial while the sampler and oracles have no disturbance policy; "
                             "model it as part of the system, or fix it to a point")
    output_dims = getattr(system, "output_dims", None)
    if output_dims is not None and any(not 0 <= d < grid_ndim for d in output_dims):
        raise ReachsafeError(f"output_dims {output_dims} must lie in 0..{grid_ndim - 1} for a {grid_ndim}-D grid")
    wrapped = {int(d): (float(lo), float(hi)) for d, lo, hi in getattr(system, "periodic", ())}
    if set(wrapped) != set(grid_spec.periodic):
        raise ReachsafeError(f"the model wraps state dimension(s) {sorted(wrapped)} but the grid is periodic in "
                             f"{sorted(grid_spec.periodic)}: an angle must be periodic in both, or the sets and the "
                             "rollouts describe different state spaces")
    for d, (lo, hi) in wrapped.items():
        if not np.isclose([lo, hi], [grid_spec.lo[d], grid_spec.hi[d]]).all():
            raise ReachsafeError(f"the model wraps dimension {d} into [{lo:g}, {hi:g}) but the grid spans "
                                 f"[{grid_spec.lo[d]:g}, {grid_spec.hi[d]:g}]: the wrap must be the grid's range")


class _ForwardTime(hj.Dynamics):
    """``inner`` seen by hj with time shifted by ``offset``: hj's solve time s in [-H T, 0] becomes forward
    time s + H T in [0, H T], the time ``System.step`` uses."""

    def __init__(self, inner: hj.Dynamics, offset: float):
        self.inner, self.offset = inner, offset
        super().__init__(inner.control_mode, inner.disturbance_mode, inner.control_space, inner.disturbance_space)

    def __call__(self, state, control, disturbance, time):
        return self.inner(state, control, disturbance, time + self.offset)

    def optimal_control_and_disturbance(self, state, time, grad_value):
        return self.inner.optimal_control_and_disturbance(state, time + self.offset, grad_value)

    def partial_max_magnitudes(self, state, time, value, grad_value_box):
        return self.inner.partial_max_magnitudes(state, time + self.offset, value, grad_value_box)


@functools.lru_cache(maxsize=64)
def _forward_time(dynamics: hj.Dynamics, offset: float) -> _ForwardTime:
    # one wrapper per (dynamics, horizon): hj hashes dynamics by identity, so a new wrapper would recompile
    return _ForwardTime(dynamics, offset)


_CANONICAL: collections.OrderedDict = collections.OrderedDict()
_CANONICAL_LOCK = threading.Lock()
CANONICAL_KEPT = 64
"""Distinct models whose canonical instance is kept (the least recently used one beyond it is forgotten: an equal
model made later compiles its solver again)."""


def canonical_dynamics(dynamics: hj.Dynamics) -> hj.Dynamics:
    """The first instance seen that is provably the same model as ``dynamics``: models equal by value
    (``reachsafe.fingerprint.describe`` with ``local=True``: attributes, functions by code and closure, classes
    and hidden-state objects by identity) share one compiled solver (hj hashes dynamics by identity); the
    first instance is kept, so the identities in its key stay taken. A model class can define ``cache_key()``
    (any value made of numbers, strings, arrays and tuples) to say by which values its instances are equal."""
    key = json.dumps(describe(dynamics, local=True))
    with _CANONICAL_LOCK:
        canonical = _CANONICAL.setdefault(key, dynamics)
        _CANONICAL.move_to_end(key)
        while len(_CANONICAL) > CANONICAL_KEPT:
            _CANONICAL.popitem(last=False)
    return canonical


def margin_on_grid(spec: Spec, system: System, grid: hj.Grid):
    """The spec margin l(x, t) = min(h(Cx, A(t)), -h(Cx, R(t))) at every grid node: one array of
    ``grid.shape`` for a time-invariant spec, else (H+1, *grid.shape) for t = 0..H (+inf where no set applies).
    A NaN margin (a set that cannot be evaluated) is an error."""
    flat = grid.states.reshape(-1, grid.ndim)
    ys = jax.vmap(system.output)(flat)
    steps = [0] if spec.time_invariant else range(spec.horizon + 1)
    margins = jnp.stack([jax.vmap(lambda y: spec.margin(y, t))(ys).reshape(grid.shape) for t in steps])
    if bool(jnp.any(jnp.isnan(margins))):
        raise ReachsafeError("the spec's signed distances are NaN at some grid nodes")
    return margins[0] if spec.time_invariant else margins


_SOLVING = threading.local()
_COMPILATIONS = {"count": 0, "listening": False}
_LOCK = threading.Lock()


def _count_compilation(event, duration, **kwargs):
    if event == "/jax/core/compile/backend_compile_duration" and getattr(_SOLVING, "active", False):
        with _LOCK:
            _COMPILATIONS["count"] += 1


def _listen_for_compilations() -> None:
    """Register the compile-event listener with ``jax.monitoring`` at the first solve (not at import)."""
    with _LOCK:
        if not _COMPILATIONS["listening"]:
            monitoring.register_event_duration_secs_listener(_count_compilation)
            _COMPILATIONS["listening"] = True


def solver_compilations() -> int:
    """How many XLA compilations the hj solves of this process have needed so far (``jax.monitoring`` compile
    events raised inside ``solve_tube``'s call of ``hj.solve``): a re-solve that reuses the compiled solver
    leaves it unchanged.

    Returns
    -------
    int

    Examples
    --------
    >>> from reachsafe.cases.examples import quadrotor_level_sets
    >>> from reachsafe.levelset import solver_compilations
    >>> model_sets = quadrotor_level_sets()
    >>> before = solver_compilations()
    >>> _ = model_sets.tube(0.35)   # a re-solve at a new d
    >>> solver_compilations() - before
    0
    """
    return _COMPILATIONS["count"]


def solve_tube(system: System, grid: hj.Grid, target, horizon: int, progress: bool = False,
               solver: SolverSettings = SolverSettings()) -> ValueTube:
    """Value tube of the spec whose margin on the grid is ``target`` (``margin_on_grid``) for
    ``system.dynamics`` over ``horizon`` steps of ``system.dt`` (``ModelSafeSets`` calls it for every d).

    A time-invariant margin (``grid.shape``) gives the backward reachable tube of {l < 0} (hj's
    ``backwards_reachable_tube``: the margin is checked continuously). A time-varying one ((H+1, *grid.shape):
    moving sets, reach or avoid windows, a reach target at t = H) is solved step by step as the paper's
    discrete-time spec reads: V_0 = l(., H), and V_j = min(S(V_{j-1}), l(., H - j)) with S one control period
    of the max-control HJ equation, so the margin is checked at the control instants. Margins where no set
    applies (+inf) are capped just above the largest finite one.

    The hj solver is jitted with the dynamics as a static argument hashed by identity: calls with the same
    system and grid but a new ``target`` reuse the compiled solver.

    Parameters
    ----------
    system : System
        Its ``dynamics`` (control-affine, no disturbance) are solved.
    grid : hj_reachability.Grid
    target : array
        The margin on the grid: ``grid.shape`` (time-invariant) or (H+1, *grid.shape).
    horizon : int
    progress : bool
    solver : SolverSettings

    Returns
    -------
    ValueTube

    Raises
    ------
    ReachsafeError
        Non-finite values from the solve, a spec of another horizon, a spec that constrains nothing.

    Examples
    --------
    >>> from reachsafe.cases.examples import quadrotor_level_sets
    >>> from reachsafe.levelset import solve_tube, solver_compilations
    >>> model_sets = quadrotor_level_sets()
    >>> model = model_sets.system
    >>> from reachsafe.levelset import margin_on_grid
    >>> target = margin_on_grid(model_sets.spec, model, model_sets.grid)
    >>> before = solver_compilations()
    >>> solve_tube(model, model_sets.grid, target, 10).values.shape, solver_compilations() - before
    ((11, 41, 41), 0)
    """
    require_x64("a level-set solve")
    _listen_for_compilations()
    target = jnp.asarray(target, dtype=float)
    dynamics = _forward_time(canonical_dynamics(system.dynamics), float(horizon * system.dt))
    _SOLVING.active = True
    try:
        if target.ndim == grid.ndim:
            settings = solver.hj(hamiltonian_postprocessor=hj.solver.backwards_reachable_tube)
            times = -system.dt * jnp.arange(horizon + 1, dtype=float)
            values = hj.solve(settings, dynamics, grid, times, target, progress_bar=progress)
        else:
            values = _solve_stepwise(dynamics, grid, target, horizon, system.dt, solver)
    finally:
        _SOLVING.active = False
    if not bool(jnp.all(jnp.isfinite(values))):
        raise ReachsafeError("the level-set solve produced non-finite values; check the target and the grid")
    return ValueTube(grid=grid, values=values, gradients=_gradients(grid, values), dt=system.dt)


def _solve_stepwise(dynamics, grid, margins, horizon: int, dt: float, solver: SolverSettings):
    """V_j = min(S(V_{j-1}), l_{H-j}) for j = 1..H from V_0 = l_H (see ``solve_tube``)."""
    if margins.shape[0] != horizon + 1:
        raise ReachsafeError(f"the spec has {margins.shape[0] - 1} steps, the level sets {horizon}")
    finite = margins[jnp.isfinite(margins)]
    if finite.size == 0:
        raise ReachsafeError("the spec constrains nothing on the grid: no avoid or reach set applies anywhere")
    margins = jnp.clip(margins, float(finite.min()) - 1.0, float(finite.max()) + 1.0)
    settings = solver.hj()
    values = [margins[horizon]]
    for j in range(1, horizon + 1):
        step = hj.solve(settings, dynamics, grid, jnp.array([-(j - 1) * dt, -j * dt]), values[-1], progress_bar=False)
        values.append(jnp.minimum(step[-1], margins[horizon - j]))
    return jnp.stack(values)


@jax.jit
def _gradients(grid, values):
    return jax.vmap(grid.grad_values)(values)


def box_mask(grid_spec: GridSpec, lo, hi) -> np.ndarray:
    """Boolean mask of the grid nodes inside the box [lo, hi] (e.g. X0); in periodic dimensions the box wraps.

    Parameters
    ----------
    grid_spec : GridSpec
    lo, hi : sequences of float

    Returns
    -------
    array of bool, ``grid_spec.shape``

    Examples
    --------
    >>> from reachsafe import GridSpec
    >>> from reachsafe.levelset import box_mask
    >>> box_mask(GridSpec(lo=(0.0,), hi=(1.0,), shape=(5,)), (0.25,), (0.75,))
    array([False,  True,  True,  True, False])
    """
    mesh = np.stack(np.meshgrid(*grid_spec.axes(), indexing="ij"), -1)
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    tol = 1e-9 * np.maximum(1.0, np.abs(mesh))
    inside = (mesh >= lo - tol) & (mesh <= hi + tol)
    for i in grid_spec.periodic:
        period = grid_spec.hi[i] - grid_spec.lo[i]
        offset = np.mod(mesh[..., i] - lo[i], period)
        inside[..., i] = (offset <= hi[i] - lo[i] + tol[..., i]) | (offset >= period - tol[..., i])
    return np.all(inside, axis=-1)


def safe_mask(tube: ValueTube, region: np.ndarray) -> np.ndarray:
    """E = {x0 in region : V_H(x0) >= 0} as a grid mask.

    Parameters
    ----------
    tube : ValueTube
    region : array of bool
        X0's nodes (``box_mask``).

    Returns
    -------
    array of bool

    Examples
    --------
    >>> from reachsafe.cases.examples import quadrotor_level_sets
    >>> from reachsafe.levelset import safe_mask
    >>> model_sets = quadrotor_level_sets()
    >>> tube = model_sets.tube(0.0)
    >>> int(safe_mask(tube, model_sets.region).sum()), int(model_sets.region.sum())
    (542, 575)
    """
    return np.asarray(tube.values[-1] >= 0) & region


def area_fraction(mask: np.ndarray, region: np.ndarray) -> float:
    """Fraction of the region's grid nodes that lie in ``mask``.

    Parameters
    ----------
    mask, region : arrays of bool

    Returns
    -------
    float

    Examples
    --------
    >>> import numpy as np
    >>> from reachsafe.levelset import area_fraction
    >>> area_fraction(np.array([True, False, True, True]), np.array([True, True, True, False]))
    0.6666666666666666
    """
    return float(np.count_nonzero(mask & region) / np.count_nonzero(region))


def contained(inner: np.ndarray, outer: np.ndarray, cells: int = 1) -> bool:
    """True iff every node of ``inner`` lies within ``cells`` grid cells (Chebyshev) of a node of ``outer``.

    Parameters
    ----------
    inner, outer : arrays of bool of one shape
    cells : int
        The tolerance, in grid cells.

    Returns
    -------
    bool

    Examples
    --------
    >>> from reachsafe.cases.examples import quadrotor_level_sets
    >>> from reachsafe.levelset import contained
    >>> model_sets = quadrotor_level_sets()
    >>> contained(model_sets.safe_set(0.2), model_sets.safe_set(0.0))   # tightening only shrinks E_spec
    True
    """
    structure = np.ones((2 * cells + 1,) * inner.ndim, dtype=bool)
    return bool(np.all(~inner | ndimage.binary_dilation(outer, structure=structure)))
