"""What a study needs of a model's safe sets E_spec(d) (paper, Corollary 1 and Section 7): the ``SafeSets``
protocol.

E_spec(d) is the set of environments (initial states in X0, or a case's own parameters) for which some
controller keeps the model d-robustly safe. Three kinds implement it: ``reachsafe.ModelSafeSets`` (level sets by
Hamilton-Jacobi reachability), and the cases' own brute-force sets (the running example's targets, lane
keeping's fixed controller over (x0, theta0)). ``run_study`` refuses an object that lacks a part, naming it.
"""

from typing import Protocol, runtime_checkable

import numpy as np

from reachsafe.errors import ReachsafeError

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
    missing = [part for part in PARTS if not hasattr(sets, part)]
    if missing:
        raise ReachsafeError(f"{what} ({type(sets).__name__}) lacks {', '.join(missing)}: safe sets need "
                             f"{', '.join(PARTS)} (reachsafe.safe_sets.SafeSets)")
    return sets
