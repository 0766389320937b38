"""Re-solving the abstraction's level sets for tightened specs: E_spec(d) (paper, Section 7.1, Figures 2-3).

E_spec(d) = {x0 in X0 : V^d_H(x0) >= 0}, where V^d is the value tube of phi(e; d) (avoid set inflated by d,
reach set contracted by d) for the model. Every re-solve reuses one compiled hj solver: the dynamics
instance and grid stay the same and only the target changes.
"""

import concurrent.futures

import hj_reachability as hj
import numpy as np

from reachsafe.grids import GridSpec
from reachsafe.levelset import ValueTube, box_mask, margin_on_grid, safe_mask, solve_tube
from reachsafe.spec import Spec
from reachsafe.systems import System


def solver_compilations() -> int:
    """How many versions of hj_reachability's jitted ``solve`` are compiled so far."""
    return hj.solver.solve._cache_size()


class Resolver:
    """Level sets of ``system`` for ``spec`` tightened by any d >= 0, cached per d.

    Args:
        system: the model (or, in experiments, the system with known dynamics).
        grid_spec: the grid; it must cover the region of interest ``[lo, hi]`` (X0) with margin.
        spec: the time-invariant spec phi.
        horizon: H control steps of ``system.dt``.
        region: (lo, hi) of X0, where areas are measured.
        progress: show hj_reachability's progress bar.
    """

    def __init__(self, system: System, grid_spec: GridSpec, spec: Spec, horizon: int, region, progress=False):
        grid_spec.check_covers(*region)
        self.system, self.grid_spec, self.spec, self.horizon = system, grid_spec, spec, horizon
        self.grid = grid_spec.to_hj()
        self.region = box_mask(grid_spec, *region)
        self.progress = progress
        self._tubes: dict[float, ValueTube] = {}

    def tube(self, d: float = 0.0) -> ValueTube:
        """The value tube of phi(e; d): the avoid set inflated by d, re-solved."""
        d = float(d)
        if d not in self._tubes:
            target = margin_on_grid(self.spec.tighten(d), self.system, self.grid)
            self._tubes[d] = solve_tube(self.system, self.grid, target, self.horizon, self.progress)
        return self._tubes[d]

    def safe_set(self, d: float = 0.0) -> np.ndarray:
        """E_spec(d) as a grid mask over X0."""
        return safe_mask(self.tube(d), self.region)


def solve_concurrently(requests, workers: int = 2) -> None:
    """Solve the tubes of ``requests`` (pairs ``(resolver, d)``) in a thread pool.

    One hj solve keeps about one and a half of two cores busy, so two at a time finish sooner; results are
    the same as solving one by one."""
    pending = {(id(r), float(d)): (r, float(d)) for r, d in requests if float(d) not in r._tubes}
    with concurrent.futures.ThreadPoolExecutor(max(1, workers)) as pool:
        for future in [pool.submit(r.tube, d) for r, d in pending.values()]:
            future.result()
