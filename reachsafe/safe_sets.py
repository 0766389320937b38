"""A model's safe sets E_spec(d) (paper, eq. (6), Corollary 1 and Section 7): the ``SafeSets`` protocol a study
needs, and ``ModelSafeSets``, E_spec(d) by re-solving the abstraction's level sets for tightened specs.

E_spec(d) is the set of environments (initial states in X0, or a case's own parameters) for which some
controller keeps the model d-robustly safe. ``ModelSafeSets`` gives it as {x0 in X0 : V^d_H(x0) >= 0}, where
V^d is the value tube of phi(e; d) (avoid set inflated by d, reach set contracted by d, ``reachsafe.sets``) for
the model; every re-solve reuses one compiled hj solver (the dynamics instance and grid stay the same and only
the target changes). The cases' own brute-force sets implement the protocol too (the running example's
targets, lane keeping's fixed controller over (x0, theta0)). ``run_study`` refuses an object that lacks a part,
naming it.
"""

import concurrent.futures
from typing import Protocol, runtime_checkable

import numpy as np

from reachsafe.errors import ReachsafeError
from reachsafe.grids import GridSpec
from reachsafe.levelset import (SolverSettings, ValueTube, area_fraction, box_mask, check_model,
                                margin_on_grid, safe_mask, solve_tube)
from reachsafe.runtime import require_x64
from reachsafe.spec import Spec
from reachsafe.systems import System

PARTS = ("region", "safe_set", "area", "area_curve")


@runtime_checkable
class SafeSets(Protocol):
    """E_spec(d) of a model, as masks over a fixed grid of environments.

    Attributes
    ----------
    region : bool array
        The grid nodes of the environments of interest (X0), where areas are measured.

    Methods
    -------
    safe_set(d)
        E_spec(d) as a bool mask of ``region``'s shape.
    area(d)
        The fraction of ``region`` in E_spec(d).
    area_curve(ds)
        ``area(d)`` for many d (from one solve where the case's sets allow it).

    Examples
    --------
    >>> import numpy as np, reachsafe as rs
    >>> class Interval:                      # E_spec(d) = {x in [0, 1] : x <= 0.5 - d}
    ...     region = np.ones(101, dtype=bool)
    ...     def safe_set(self, d=0.0): return np.linspace(0, 1, 101) <= 0.5 - d
    ...     def area(self, d=0.0): return float(np.mean(self.safe_set(d)))
    ...     def area_curve(self, ds): return np.array([self.area(d) for d in ds])
    >>> isinstance(Interval(), rs.safe_sets.SafeSets)
    True
    """

    region: np.ndarray

    def safe_set(self, d: float = 0.0) -> np.ndarray: ...

    def area(self, d: float = 0.0) -> float: ...

    def area_curve(self, ds) -> np.ndarray: ...


def check_safe_sets(sets, what: str):
    """Return ``sets``, or raise naming the parts of the ``SafeSets`` protocol it lacks."""
    missing = [part for part in PARTS if not hasattr(type(sets), part) and not hasattr(sets, part)]
    if missing:
        raise ReachsafeError(f"{what} ({type(sets).__name__}) lacks {', '.join(missing)}: safe sets need "
                             f"{', '.join(PARTS)} (reachsafe.safe_sets.SafeSets)")
    return sets


class ModelSafeSets:
    """Level sets of ``system`` for ``spec`` tightened by any d >= 0, cached per d: E_spec(d) of eq. (6), the
    re-solve with avoid sets inflated by d (a ``SafeSets``).

    Parameters
    ----------
    system : System
        The model (or, in experiments, the system with known dynamics); it needs ``dynamics``.
    grid_spec : GridSpec
        The grid; it must cover the region of interest ``[lo, hi]`` (X0) with margin.
    spec : Spec
        phi (time-invariant, or with moving sets and reach/avoid windows).
    horizon : int
        H control steps of ``system.dt``.
    region : (lo, hi)
        The box X0, where areas are measured.
    progress : bool
        Show hj_reachability's progress bar.
    solver : SolverSettings
        How its solves run.

    Raises
    ------
    ReachsafeError
        A grid that does not cover the region, a model without level-set dynamics or whose periodic
        coordinates differ from the grid's, a spec of another horizon, NaN margins.

    Examples
    --------
    The level sets the other examples use (a vertical quadrotor z'' = 12 u - 9.8 between walls at 0.5 and 3.5):

    >>> import jax.numpy as jnp
    >>> from reachsafe import GridSpec, ModelSafeSets, Spec, sets
    >>> from reachsafe.cases.quadrotor import VerticalQuadrotor
    >>> model = VerticalQuadrotor(k=12.0)
    >>> walls = sets.UnionOf((sets.Box(jnp.array([-jnp.inf]), jnp.array([0.5])),
    ...                       sets.Box(jnp.array([3.5]), jnp.array([jnp.inf]))))
    >>> grid = GridSpec(lo=(-0.5, -8.0), hi=(4.5, 8.0), shape=(41, 41), names=("z", "vz"))
    >>> model_sets = ModelSafeSets(model, grid, Spec.make(10, avoid=walls), 10, region=((0.6, -5.0), (3.4, 5.0)))
    >>> round(model_sets.area(0.0), 3), round(model_sets.area(0.2), 3), model_sets.safe_set(0.2).shape
    (0.943, 0.83, (41, 41))
    """

    def __init__(self, system: System, grid_spec: GridSpec, spec: Spec, horizon: int, region, progress=False,
                 solver: SolverSettings = SolverSettings()):
        require_x64("level sets")
        grid_spec.check_covers(*region)
        check_model(system, grid_spec)
        if spec.horizon != horizon:
            raise ReachsafeError(f"the spec has a horizon of {spec.horizon} steps, the level sets {horizon}")
        self.system, self.grid_spec, self.spec, self.horizon = system, grid_spec, spec, horizon
        self.grid = grid_spec.to_hj()
        self.region = box_mask(grid_spec, *region)
        self.region_box = tuple(tuple(float(v) for v in corner) for corner in region)  # (lo, hi) of X0
        self.progress, self.solver = progress, solver
        self._target = margin_on_grid(spec, system, self.grid)  # the spec is checked here, not at the solve
        self._tubes: dict[float, ValueTube] = {}

    def tube(self, d: float = 0.0) -> ValueTube:
        """The value tube of phi(e; d): the avoid set inflated by d, re-solved."""
        d = float(d)
        if d not in self._tubes:
            target = self._target if d == 0.0 else margin_on_grid(self.spec.tighten(d), self.system, self.grid)
            self._tubes[d] = solve_tube(self.system, self.grid, target, self.horizon, self.progress, self.solver)
        return self._tubes[d]

    def safe_set(self, d: float = 0.0) -> np.ndarray:
        """E_spec(d) as a grid mask over X0, re-solved."""
        return safe_mask(self.tube(d), self.region)

    def area(self, d: float = 0.0) -> float:
        """Area of the re-solved E_spec(d) as a fraction of X0."""
        return area_fraction(self.safe_set(d), self.region)

    def area_curve(self, ds) -> np.ndarray:
        """Areas of E_spec(d) for many d from the one solve at d = 0, by V^d = V^0 - d (exact for the PDE when
        every set is inflated or contracted uniformly; re-solve at a reported d to check, ``shift_error``)."""
        final = np.asarray(self.tube(0.0).values[-1])
        return np.array([area_fraction((final - d >= 0) & self.region, self.region) for d in np.asarray(ds)])

    def shift_error(self, d: float) -> dict:
        """How far the shortcut V^0 - d is from the re-solve at d over X0: the largest value difference and the
        fraction of X0 whose membership differs."""
        shifted = np.asarray(self.tube(0.0).values[-1]) - d
        solved = np.asarray(self.tube(d).values[-1])
        r = self.region
        return {"d": float(d), "max_value_difference": float(np.max(np.abs(shifted - solved)[r])),
                "membership_differs": area_fraction((shifted >= 0) != (solved >= 0), r)}


def solve_concurrently(requests, workers: int = 2) -> None:
    """Solve the sets of ``requests`` (pairs ``(sets, d)``, ``sets`` a ``ModelSafeSets``, anything with a cached
    ``safe_set(d)``, or sets that name their own solves, ``solves(d)``: a ``DecomposedSafeSets``, its parts') in a
    thread pool.

    One hj solve keeps about one and a half of two cores busy, so two at a time finish sooner; results are
    the same as solving one by one."""
    expanded = [pair for sets, d in requests for pair in (sets.solves(d) if hasattr(sets, "solves") else [(sets, d)])]
    pending = {(id(sets), float(d)): (sets, float(d)) for sets, d in expanded}
    with concurrent.futures.ThreadPoolExecutor(max(1, workers)) as pool:
        for future in [pool.submit(sets.safe_set, d) for sets, d in pending.values()]:
            future.result()
