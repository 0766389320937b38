"""State grids for the level-set solver: definition files in ``grids/`` and coverage checks."""

import dataclasses
import tomllib
from pathlib import Path

import hj_reachability as hj
import jax.numpy as jnp
import numpy as np

from reachsafe.errors import ReachsafeError, check_finite

MAX_NODES = 4_000_000
"""Largest grid accepted: its value tube (H + 1 slices, values and gradients) must fit in memory."""
MIN_MARGIN_CELLS = 3
"""Cells of padding required between the region of interest and a non-periodic domain edge: hj_reachability
pads the domain by extrapolation, so values within a WENO5 stencil (3 cells) of the edge are unreliable."""


@dataclasses.dataclass(frozen=True)
class GridSpec:
    """A uniform Cartesian grid: box ``[lo, hi]`` with ``shape`` nodes, endpoints included.

    Parameters
    ----------
    lo, hi : tuples of float
        Domain corners, one per state dimension.
    shape : tuple of int
        Nodes per dimension (at least 5, for the WENO5 stencil).
    periodic : tuple of int
        Indices of periodic dimensions.
    names : tuple of str
        State names, for plots and messages.

    Raises
    ------
    ReachsafeError
        Mismatched lengths, NaN or infinite corners, lo >= hi, fewer than 5 nodes, more than 4,000,000 nodes,
        bad periodic dimensions.

    Examples
    --------
    >>> import numpy as np
    >>> from reachsafe import GridSpec
    >>> grid = GridSpec(lo=(0.0, -np.pi), hi=(3.0, np.pi), shape=(31, 24), periodic=(1,), names=("z", "theta"))
    >>> grid.axes()[0][:3]
    array([0. , 0.1, 0.2])
    >>> GridSpec(lo=(0.0,), hi=(0.0,), shape=(11,))
    Traceback (most recent call last):
    reachsafe.errors.ReachsafeError: grid dimension 0 has lo 0.0 >= hi 0.0
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    shape: tuple[int, ...]
    periodic: tuple[int, ...] = ()
    names: tuple[str, ...] = ()

    def __post_init__(self):
        n = len(self.shape)
        if n == 0 or len(self.lo) != n or len(self.hi) != n:
            raise ReachsafeError(f"grid lo, hi and shape must have one entry per state dimension, got "
                                 f"{len(self.lo)}, {len(self.hi)} and {n}")
        for i, (lo, hi, size) in enumerate(zip(self.lo, self.hi, self.shape)):
            check_finite(f"grid lo[{i}]", lo)
            check_finite(f"grid hi[{i}]", hi)
            if not lo < hi:
                raise ReachsafeError(f"grid dimension {i} has lo {lo} >= hi {hi}")
            if isinstance(size, bool) or not isinstance(size, int) or size < 5:
                raise ReachsafeError(f"grid shape[{i}] must be an integer >= 5, got {size!r}")
        if int(np.prod(self.shape, dtype=object)) > MAX_NODES:
            raise ReachsafeError(f"grid of shape {self.shape} has more than {MAX_NODES} nodes")
        if any(not 0 <= p < n for p in self.periodic) or len(set(self.periodic)) != len(self.periodic):
            raise ReachsafeError(f"grid periodic dimensions must be distinct and lie in 0..{n - 1}, got "
                                 f"{str(self.periodic)[:60]}")
        if self.names and len(self.names) != n:
            raise ReachsafeError(f"grid names must have {n} entries, got {len(self.names)}")

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def spacings(self) -> np.ndarray:
        """Node spacing per dimension (periodic dimensions exclude the endpoint, as hj does)."""
        return np.array([axis[1] - axis[0] for axis in self.axes()])

    def axes(self) -> list[np.ndarray]:
        """Node coordinates per dimension, as ``hj.Grid.coordinate_vectors`` has them."""
        return [np.linspace(lo, hi, n, endpoint=i not in self.periodic)
                for i, (lo, hi, n) in enumerate(zip(self.lo, self.hi, self.shape))]

    def to_hj(self) -> hj.Grid:
        """The ``hj_reachability.Grid`` of this definition."""
        box = hj.sets.Box(jnp.array(self.lo, dtype=float), jnp.array(self.hi, dtype=float))
        return hj.Grid.from_lattice_parameters_and_boundary_conditions(
            box, self.shape, periodic_dims=self.periodic if self.periodic else None)

    def check_covers(self, lo, hi, what: str = "X0") -> None:
        """Raise unless the box ``[lo, hi]`` lies inside the domain: with ``MIN_MARGIN_CELLS`` cells to spare in
        every non-periodic dimension; at most one period wide in a periodic one (it wraps)."""
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        if lo.shape != (self.ndim,) or hi.shape != (self.ndim,):
            raise ReachsafeError(f"{what} has {lo.size} dimensions, the grid has {self.ndim}")
        need = MIN_MARGIN_CELLS * self.spacings
        for i in range(self.ndim):
            name = self.names[i] if self.names else f"dimension {i}"
            if i in self.periodic:
                if hi[i] - lo[i] > self.hi[i] - self.lo[i]:
                    raise ReachsafeError(
                        f"grid does not cover {what} in the periodic dimension {name}: {what} spans "
                        f"[{lo[i]:g}, {hi[i]:g}], more than one period of the grid [{self.lo[i]:g}, {self.hi[i]:g}]")
                continue
            if lo[i] - self.lo[i] < need[i] or self.hi[i] - hi[i] < need[i]:
                raise ReachsafeError(
                    f"grid does not cover {what} with margin in {name}: {what} spans [{lo[i]:g}, {hi[i]:g}], "
                    f"the grid [{self.lo[i]:g}, {self.hi[i]:g}], and at least {need[i]:.3g} "
                    f"({MIN_MARGIN_CELLS} cells) are needed on each side")


def load_grid(path) -> GridSpec:
    r"""Read a grid definition file (TOML with keys ``lo``, ``hi``, ``shape``, optional ``periodic``, ``names``).

    A grid's values off its (non-periodic) domain count as unsafe (-inf): the safety filter treats the domain
    edge as a wall, so the domain should reach well beyond the states of interest.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    GridSpec

    Raises
    ------
    ReachsafeError
        An unreadable file, not TOML, unknown or missing keys, wrong types, any ``GridSpec`` error.

    Examples
    --------
    >>> from reachsafe import load_grid
    >>> import pathlib, tempfile
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "grid.toml"
    >>> _ = path.write_text('lo = [0.0, -5.0]\nhi = [3.0, 6.0]\nshape = [101, 101]\nnames = ["z", "vz"]\n')
    >>> load_grid(path).shape
    (101, 101)
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except OSError as err:
        raise ReachsafeError(f"cannot read grid file {str(path)!r}: {err.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ReachsafeError(f"grid file {str(path)!r} is not valid TOML: {str(err)[:160]}") from None
    unknown = set(data) - {"lo", "hi", "shape", "periodic", "names"}
    if unknown:
        raise ReachsafeError(f"grid file {str(path)!r} has unknown keys {sorted(unknown)}")
    missing = {"lo", "hi", "shape"} - set(data)
    if missing:
        raise ReachsafeError(f"grid file {str(path)!r} lacks keys {sorted(missing)}")
    for key in ("lo", "hi", "shape", "periodic", "names"):
        if key in data and not isinstance(data[key], list):
            raise ReachsafeError(f"grid file {str(path)!r}: {key} must be a list, got {str(data[key])[:40]!r}")
    for key in ("periodic", "names"):
        kind = int if key == "periodic" else str
        bad = [v for v in data.get(key, []) if isinstance(v, bool) or not isinstance(v, kind)]
        if bad:
            raise ReachsafeError(f"grid file {str(path)!r}: {key} must list {kind.__name__}s, got {str(bad[0])[:40]!r}")
    return GridSpec(lo=tuple(data["lo"]), hi=tuple(data["hi"]), shape=tuple(data["shape"]),
                    periodic=tuple(data.get("periodic", ())), names=tuple(data.get("names", ())))
