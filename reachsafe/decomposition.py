"""Safe sets of a system made of subsystems that share no state and no input, from the subsystems' own solves
(Chen, Herbert and Tomlin, "Decomposition of reachable sets and tubes for a class of nonlinear systems", IEEE
TAC 2018).

For a keep-in box of the outputs (a room: walls, floor and ceiling) whose sides each constrain one subsystem,
the margin is l(x) = min_i l_i(x_i) and the controls of the subsystems are independent, so
V(x) = max_u min_t min_i l_i(x_i(t)) = min_i V_i(x_i): the viability kernel, E_spec(d) (each wall moved in by
d), and the least-restrictive filter (one per subsystem) are exact products. An obstacle inside the room is
replaced by the product of its projections (its bounding box); the room outside that box is a union of boxes
("pieces"), and the union of the pieces' kernels is an inner approximation of the kernel: conservative, never
optimistic. ``DecomposedSafeSets.exact`` says which of the two a result is.
"""

import dataclasses
import functools
import itertools

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reachsafe.errors import ReachsafeError
from reachsafe.grids import MAX_NODES, GridSpec
from reachsafe.levelset import SolverSettings, box_mask
from reachsafe.safe_sets import ModelSafeSets
from reachsafe.safety_filter import SafetyFilter
from reachsafe.sets import Box, Complement
from reachsafe.spec import Spec
from reachsafe.systems import System

MAX_MASK_NODES = MAX_NODES
"""The largest product grid ``DecomposedSafeSets.safe_set`` writes out as one mask (a ``GridSpec``'s limit)."""


@dataclasses.dataclass(frozen=True)
class ProductSystem(System):
    """Subsystems side by side: the state, the control and the output are the parts' own, concatenated.

    Parameters
    ----------
    parts : tuple of System
        The subsystems, one control period ``dt`` for all.
    state_sizes : tuple of int
        Each part's number of states.

    Raises
    ------
    ReachsafeError
        No parts, sizes that do not match them, parts of different control periods.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.cases.quadrotor import VerticalQuadrotor
    >>> from reachsafe.decomposition import ProductSystem
    >>> two = ProductSystem((VerticalQuadrotor(k=12.0), VerticalQuadrotor(k=14.0)), (2, 2))
    >>> two.output(two.step(jnp.array([1.0, 0.0, 2.0, 0.0]), jnp.array([1.0, 0.0]), 0)).round(5)
    Array([1.00011, 1.99951], dtype=float64)
    """

    parts: tuple
    state_sizes: tuple

    def __post_init__(self):
        if not self.parts or len(self.parts) != len(self.state_sizes):
            raise ReachsafeError(f"a product system needs one state size per part, got {len(self.parts)} parts and "
                                 f"sizes {self.state_sizes!r}")
        if any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in self.state_sizes):
            raise ReachsafeError(f"state sizes must be positive integers, got {self.state_sizes!r}")
        periods = {float(part.dt) for part in self.parts}
        if len(periods) != 1:
            raise ReachsafeError(f"the parts of a product system share one control period, got {sorted(periods)}")

    @property
    def dt(self) -> float:
        return float(self.parts[0].dt)

    @property
    def periodic(self) -> tuple:
        return tuple((int(d) + offset, lo, hi) for part, offset in zip(self.parts, self.state_offsets)
                     for d, lo, hi in getattr(part, "periodic", ()))

    @property
    def state_offsets(self) -> tuple:
        return tuple(int(o) for o in np.cumsum((0,) + tuple(self.state_sizes))[:-1])

    @property
    def control_sizes(self) -> tuple:
        return tuple(int(part.dynamics.control_space.lo.shape[0]) for part in self.parts)

    def split(self, x, sizes=None) -> list:
        """``x`` cut into the parts' pieces (states by default, or any ``sizes``)."""
        bounds = np.cumsum((0,) + tuple(self.state_sizes if sizes is None else sizes))
        return [x[a:b] for a, b in zip(bounds[:-1], bounds[1:])]

    def step(self, x, u, t):
        return jnp.concatenate([part.step(xi, ui, t) for part, xi, ui in
                                zip(self.parts, self.split(x), self.split(u, self.control_sizes))])

    def output(self, x):
        return jnp.concatenate([part.output(xi) for part, xi in zip(self.parts, self.split(x))])

    @property
    def dynamics(self):
        return _product_dynamics(self)


class _ProductDynamics(hj.Dynamics):
    """The parts' dynamics side by side. The Hamiltonian is the sum of the parts' (each part's optimal control
    and disturbance depend on its own states and gradient only), so each part keeps its own optimum, affine in
    its control or not."""

    def __init__(self, system: ProductSystem):
        self.system = system
        self.parts = tuple(part.dynamics for part in system.parts)
        self.control_sizes = system.control_sizes
        self.disturbance_sizes = tuple(int(p.disturbance_space.lo.shape[0]) for p in self.parts)
        modes = {(p.control_mode, p.disturbance_mode) for p in self.parts}
        if len(modes) != 1:
            raise ReachsafeError(f"the parts' dynamics have different control and disturbance modes {sorted(modes)}")
        controls = hj.sets.Box(jnp.concatenate([p.control_space.lo for p in self.parts]),
                               jnp.concatenate([p.control_space.hi for p in self.parts]))
        disturbances = hj.sets.Box(jnp.concatenate([p.disturbance_space.lo for p in self.parts]),
                                   jnp.concatenate([p.disturbance_space.hi for p in self.parts]))
        super().__init__(*modes.pop(), controls, disturbances)
        nominal = [getattr(p, "nominal_disturbance", None) for p in self.parts]
        if any(n is not None for n in nominal):
            self.nominal_disturbance = np.concatenate([np.asarray(p.disturbance_space.lo) if n is None else
                                                       np.asarray(n) for p, n in zip(self.parts, nominal)])

    def cache_key(self):
        return ("product", tuple(id(p) for p in self.parts))

    def _split(self, state, control=None, disturbance=None):
        split = self.system.split
        return zip(self.parts, split(state), *(() if control is None else
                                               (split(control, self.control_sizes),
                                                split(disturbance, self.disturbance_sizes))))

    def __call__(self, state, control, disturbance, time):
        return jnp.concatenate([p(x, u, d, time) for p, x, u, d in self._split(state, control, disturbance)])

    def optimal_control_and_disturbance(self, state, time, grad_value):
        found = [p.optimal_control_and_disturbance(x, time, g)
                 for (p, x), g in zip(self._split(state), self.system.split(grad_value))]
        return jnp.concatenate([u for u, _ in found]), jnp.concatenate([d for _, d in found])

    def partial_max_magnitudes(self, state, time, value, grad_value_box):
        boxes = zip(self.system.split(grad_value_box.lo), self.system.split(grad_value_box.hi))
        return jnp.concatenate([p.partial_max_magnitudes(x, time, value, hj.sets.Box(lo, hi))
                                for (p, x), (lo, hi) in zip(self._split(state), boxes)])


@functools.lru_cache(maxsize=64)
def _product_dynamics(system: ProductSystem) -> _ProductDynamics:
    # one instance per product system: hj hashes dynamics by identity (see reachsafe.levelset)
    with jax.ensure_compile_time_eval():
        return _ProductDynamics(system)


def product_grid(grids) -> GridSpec:
    """The grid of the whole state from the parts' grids (for a direct solve or a full mask).

    Parameters
    ----------
    grids : sequence of GridSpec
        One per part, in the parts' order.

    Returns
    -------
    GridSpec

    Examples
    --------
    >>> from reachsafe import GridSpec
    >>> from reachsafe.decomposition import product_grid
    >>> axis = GridSpec(lo=(0.0, -1.0), hi=(1.0, 1.0), shape=(11, 21), names=("p", "v"))
    >>> product_grid([axis, axis]).shape
    (11, 21, 11, 21)
    """
    offsets = np.cumsum([0] + [g.ndim for g in grids])[:-1]
    return GridSpec(lo=tuple(v for g in grids for v in g.lo), hi=tuple(v for g in grids for v in g.hi),
                    shape=tuple(v for g in grids for v in g.shape),
                    periodic=tuple(int(p + o) for g, o in zip(grids, offsets) for p in g.periodic),
                    names=tuple(n for g in grids for n in g.names) if all(g.names for g in grids) else ())


def keep_in(lo, hi, horizon: int) -> Spec:
    """The spec "the output stays in the box [lo, hi]" (the box's complement avoided) over ``horizon`` steps.

    Parameters
    ----------
    lo, hi : sequences of float
        The box's corners in the outputs.
    horizon : int

    Returns
    -------
    Spec

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.decomposition import keep_in
    >>> float(keep_in((0.5,), (3.5,), 10).margin(jnp.array([1.0]), 0))   # 0.5 m from the nearest wall
    0.5
    """
    return Spec.make(horizon, avoid=Complement(Box(jnp.asarray(lo, dtype=float), jnp.asarray(hi, dtype=float))))


def pieces(room, obstacles=()) -> list:
    """The room outside the obstacles' boxes as a union of boxes, each the room cut to one side of each obstacle
    (empty pieces dropped). With no obstacle, the room itself.

    Parameters
    ----------
    room : (lo, hi)
        The keep-in box of the outputs.
    obstacles : sequence of (lo, hi)
        Boxes to avoid; an infinite side leaves the box open on that side.

    Returns
    -------
    list of (lo, hi)
        Boxes whose union is the room outside the obstacles (closed at the obstacles' faces).

    Examples
    --------
    >>> from reachsafe.decomposition import pieces
    >>> [(lo, hi) for lo, hi in pieces(((0.0, 0.0), (4.0, 4.0)), [((1.0, 1.0), (2.0, 2.0))])][:2]
    [((0.0, 0.0), (1.0, 4.0)), ((2.0, 0.0), (4.0, 4.0))]
    """
    room_lo, room_hi = (tuple(float(v) for v in corner) for corner in room)
    if not (np.all(np.isfinite(room_lo + room_hi)) and np.all(np.array(room_lo) < np.array(room_hi))):
        raise ReachsafeError(f"the room must have finite corners with lo < hi, got {room_lo} and {room_hi}")
    found = [(room_lo, room_hi)]
    for ob_lo, ob_hi in obstacles:
        ob_lo, ob_hi = np.asarray(ob_lo, dtype=float), np.asarray(ob_hi, dtype=float)
        if ob_lo.shape != (len(room_lo),) or ob_hi.shape != ob_lo.shape or np.any(np.isnan(ob_lo) | np.isnan(ob_hi)) \
                or np.any(ob_lo >= ob_hi):
            raise ReachsafeError(f"an obstacle needs {len(room_lo)} bounds per corner, none NaN, with lo < hi, got "
                                 f"{ob_lo.tolist()} and {ob_hi.tolist()}")
        sides = []
        for i, (a, b) in enumerate(zip(ob_lo, ob_hi)):
            if np.isfinite(a):
                sides.append((i, None, float(a)))    # below the obstacle in output i
            if np.isfinite(b):
                sides.append((i, float(b), None))    # above it
        cut = []
        for (lo, hi), (i, above, below) in itertools.product(found, sides):
            lo, hi = list(lo), list(hi)
            if above is not None:
                lo[i] = max(lo[i], above)
            if below is not None:
                hi[i] = min(hi[i], below)
            if lo[i] < hi[i]:
                cut.append((tuple(lo), tuple(hi)))
        found = cut
    return found


class DecomposedSafeSets:
    """E_spec(d) of a ``ProductSystem`` in a box room (with box obstacles) from one level-set solve per
    subsystem and side interval, for every d >= 0 (each wall and each obstacle face moved by d, as the sup-norm
    inflation of eq. (6) does for boxes).

    Exact (``exact``) for a room with no obstacle: V = min_i V_i. With obstacles, E_spec(d) is the union over
    the pieces of the room outside them (``pieces``) of each piece's exact product kernel: an inner
    approximation, conservative by construction (a state is counted safe only if it can stay in one piece).

    Parameters
    ----------
    system : ProductSystem
    grids : sequence of GridSpec
        One per part, over that part's states.
    room : (lo, hi)
        The keep-in box of the outputs (the parts' outputs, concatenated); each output dimension belongs to one
        part.
    horizon : int
        H control steps.
    region : (lo, hi)
        The box X0 of the whole state, where areas are measured.
    obstacles : sequence of (lo, hi)
        Output boxes to avoid (an infinite side leaves it open: a pillar is a box infinite in height); a round
        obstacle enters by its bounding box.
    solver : SolverSettings

    Raises
    ------
    ReachsafeError
        Grids, room or region of the wrong size; anything ``ModelSafeSets`` refuses for a part.

    Examples
    --------
    >>> from reachsafe.cases.quadrotor.near_hover import near_hover_quadrotor, ROOM
    >>> from reachsafe.decomposition import DecomposedSafeSets
    >>> from reachsafe import GridSpec
    >>> axis = GridSpec(lo=(-0.5, -4.0), hi=(4.5, 4.0), shape=(31, 31))
    >>> sets = DecomposedSafeSets(near_hover_quadrotor(), [axis, axis, axis], ROOM, 100,
    ...                           region=((0.6, -2.0) * 3, (3.4, 2.0) * 3))
    >>> sets.exact, round(sets.area(0.0), 3), round(sets.area(0.2), 3)   # three 2-D solves for a 6-D set
    (True, 0.883, 0.567)
    """

    def __init__(self, system: ProductSystem, grids, room, horizon: int, region, obstacles=(),
                 solver: SolverSettings = SolverSettings()):
        if not isinstance(system, ProductSystem):
            raise ReachsafeError(f"decomposed safe sets need a ProductSystem, got {type(system).__name__}")
        grids = tuple(grids)
        if len(grids) != len(system.parts) or any(g.ndim != n for g, n in zip(grids, system.state_sizes)):
            raise ReachsafeError(f"need one grid per part with {system.state_sizes} dimensions, got "
                                 f"{[g.ndim for g in grids]}")
        self.output_sizes = tuple(int(part.output(jnp.zeros(n)).shape[0])
                                  for part, n in zip(system.parts, system.state_sizes))
        n_y, n_x = sum(self.output_sizes), sum(system.state_sizes)
        room = tuple(tuple(float(v) for v in corner) for corner in room)
        region = tuple(tuple(float(v) for v in corner) for corner in region)
        if any(len(c) != n_y for c in room) or any(len(c) != n_x for c in region):
            raise ReachsafeError(f"the room needs {n_y} output bounds per corner and the region {n_x} state bounds, "
                                 f"got {[len(c) for c in room]} and {[len(c) for c in region]}")
        self.system, self.grids, self.horizon, self.solver = system, grids, horizon, solver
        self.room, self.obstacles = room, tuple(obstacles)
        self.regions = [(tuple(system.split(np.array(region[0]))[i]), tuple(system.split(np.array(region[1]))[i]))
                        for i in range(len(grids))]
        self.region_box = region
        self.pieces = [self._intervals(lo, hi) for lo, hi in pieces(room, self.obstacles)]
        if not self.pieces:
            raise ReachsafeError("the obstacles leave no part of the room free")
        self._sets: dict = {}
        self.part_regions = [box_mask(g, *r) for g, r in zip(grids, self.regions)]

    @property
    def exact(self) -> bool:
        """True where E_spec(d) is the exact kernel (a room without obstacles), False for the inner
        approximation."""
        return not self.obstacles

    def _intervals(self, lo, hi) -> tuple:
        """The piece [lo, hi] of the outputs as one (lo, hi) per part."""
        bounds = np.cumsum((0,) + self.output_sizes)
        return tuple((tuple(lo[a:b]), tuple(hi[a:b])) for a, b in zip(bounds[:-1], bounds[1:]))

    def part_sets(self, part: int, interval) -> ModelSafeSets:
        """The level sets of part ``part`` for its output staying in ``interval``, solved once and shared by every
        piece that needs them."""
        key = (part, interval)
        if key not in self._sets:
            self._sets[key] = ModelSafeSets(self.system.parts[part], self.grids[part],
                                            keep_in(*interval, self.horizon), self.horizon, self.regions[part],
                                            solver=self.solver)
        return self._sets[key]

    def piece_sets(self) -> list:
        """For each piece, the parts' ``ModelSafeSets``."""
        return [[self.part_sets(i, interval) for i, interval in enumerate(piece)] for piece in self.pieces]

    def tubes(self, d: float = 0.0) -> list:
        """For each piece, the parts' value tubes of the spec tightened by d."""
        return [[sets.tube(d) for sets in piece] for piece in self.piece_sets()]

    def value(self, x0s, d: float = 0.0) -> np.ndarray:
        """max over pieces of min over parts of V_i,H(x0_i) at each state of ``x0s`` (N, n_x): >= 0 on E_spec(d)
        (-inf off a part's grid)."""
        x0s = jnp.atleast_2d(jnp.asarray(x0s, dtype=float))
        parts = self.system.split(x0s.T)
        best = jnp.full(x0s.shape[0], -jnp.inf)
        for piece in self.tubes(d):
            worst = jnp.full(x0s.shape[0], jnp.inf)
            for tube, xi in zip(piece, parts):
                worst = jnp.minimum(worst, jax.vmap(lambda x: tube.value(tube.horizon, x))(xi.T))
            best = jnp.maximum(best, worst)
        return np.asarray(best)

    def _part_masks(self, d: float, shift: bool = False) -> list:
        """For each piece, each part's safe mask over its own grid (``shift``: from V^0 - d)."""
        if shift:
            return [[(np.asarray(sets.tube(0.0).values[-1]) - d >= 0) & sets.region for sets in piece]
                    for piece in self.piece_sets()]
        return [[sets.safe_set(d) for sets in piece] for piece in self.piece_sets()]

    def _union_fraction(self, masks: list) -> float:
        """The fraction of the product region in the union of the pieces' product masks, counted exactly part by
        part: each node of a part's region is classed by the pieces it is safe in (a bit per piece), and a
        combination of classes is in the union where their bits share a piece (no full-dimensional mask)."""
        combined, total = {(1 << len(masks)) - 1: 1}, 1
        for i, region in enumerate(self.part_regions):
            bits = sum(masks[p][i][region].astype(object) << p for p in range(len(masks)))
            classes, counts = np.unique(np.asarray(bits, dtype=object), return_counts=True)
            merged: dict = {}
            for mask, count in combined.items():
                for cls, n in zip(classes, counts):
                    merged[mask & int(cls)] = merged.get(mask & int(cls), 0) + count * int(n)
            combined, total = merged, total * int(np.count_nonzero(region))
        return sum(count for mask, count in combined.items() if mask) / total

    def area(self, d: float = 0.0) -> float:
        """The fraction of X0 in E_spec(d), counted on the product of the parts' grids."""
        return self._union_fraction(self._part_masks(float(d)))

    def area_curve(self, ds) -> np.ndarray:
        """``area(d)`` for many d from the solves at d = 0, by V^d = V^0 - d (see ``ModelSafeSets.area_curve``)."""
        return np.array([self._union_fraction(self._part_masks(float(d), shift=True)) for d in np.asarray(ds)])

    @property
    def grid_spec(self) -> GridSpec:
        return product_grid(self.grids)

    @property
    def writes_masks(self) -> bool:
        """Whether the product grid is small enough for ``safe_set`` and ``region`` (``MAX_MASK_NODES``)."""
        return int(np.prod([s for g in self.grids for s in g.shape], dtype=object)) <= MAX_MASK_NODES

    def solves(self, d: float = 0.0) -> list:
        """The parts' solves E_spec(d) needs, as ``(ModelSafeSets, d)`` pairs for ``solve_concurrently``."""
        return [(sets, float(d)) for sets in {id(s): s for piece in self.piece_sets() for s in piece}.values()]

    @property
    def region(self) -> np.ndarray:
        """X0's nodes on the product grid (up to ``MAX_MASK_NODES`` nodes)."""
        self._check_size()
        return box_mask(self.grid_spec, *self.region_box)

    def safe_set(self, d: float = 0.0) -> np.ndarray:
        """E_spec(d) as a mask over the product grid (up to ``MAX_MASK_NODES`` nodes; ``value`` at any states)."""
        self._check_size()
        union = np.zeros(self.grid_spec.shape, dtype=bool)
        for piece in self._part_masks(float(d)):
            product = np.ones((1,) * union.ndim, dtype=bool)
            for i, mask in enumerate(piece):
                product = product & mask.reshape(tuple(n for j, g in enumerate(self.grids)
                                                       for n in (g.shape if j == i else (1,) * g.ndim)))
            union |= product
        return union

    def _check_size(self) -> None:
        if not self.writes_masks:
            nodes = int(np.prod([s for g in self.grids for s in g.shape], dtype=object))
            raise ReachsafeError(f"the product grid has {nodes} nodes, more than {MAX_MASK_NODES} for one mask: "
                                 "use value(states), area(d) or one part's sets")

    def safety_filter(self, d: float = 0.0, margin: float = 0.01) -> "DecomposedFilter":
        """The least-restrictive filter of E_spec(d): per piece, one ``SafetyFilter`` per part."""
        tubes = self.tubes(d)
        return DecomposedFilter(tuple(tuple(SafetyFilter(tube, part, margin) for tube, part in
                                            zip(piece, self.system.parts)) for piece in tubes), self.system)


@struct.dataclass
class DecomposedFilter:
    """Least-restrictive filter of a ``ProductSystem`` from the parts' filters: at each step, the piece whose
    kernel the state is deepest in (max over pieces of min over parts of V_i), then each part's own one-step
    look-ahead filter (``SafetyFilter``) on that piece's tubes. The chosen piece's filter keeps the state in its
    kernel, so the best piece's value never drops below zero: no leak, with one piece or many.

    Parameters
    ----------
    filters : tuple of tuples of SafetyFilter
        Per piece, one per part.
    system : ProductSystem

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> from reachsafe.cases.quadrotor.near_hover import near_hover_quadrotor, ROOM
    >>> from reachsafe.decomposition import DecomposedSafeSets
    >>> from reachsafe import GridSpec
    >>> axis = GridSpec(lo=(-0.5, -4.0), hi=(4.5, 4.0), shape=(31, 31))
    >>> sets = DecomposedSafeSets(near_hover_quadrotor(), [axis, axis, axis], ROOM, 100,
    ...                           region=((0.6, -2.0) * 3, (3.4, 2.0) * 3))
    >>> safety_filter = sets.safety_filter()
    >>> x = jnp.array([1.4, -2.5, 2.0, 0.0, 2.0, 0.0])   # 0.9 m from the wall x = 0.5 at 2.5 m/s: must brake now
    >>> bool(safety_filter.safe_at_start(x)), safety_filter(x, 0, jnp.array([0.0, 0.1, 0.8])).round(3)
    (True, Array([0.365, 0.1  , 0.8  ], dtype=float64))
    """

    filters: tuple
    system: ProductSystem = struct.field(pytree_node=False)

    def piece_values(self, x, t, d=0.0):
        """Per piece, min over parts of V_{H-t}(x_i) - d."""
        steps_to_go = self.filters[0][0].tube.horizon - t
        parts = self.system.split(x)
        return jnp.stack([jnp.min(jnp.stack([f.tube.value(steps_to_go, xi) for f, xi in zip(piece, parts)])) - d
                          for piece in self.filters])

    def __call__(self, x, t, u_nominal, d=0.0):
        best = jnp.argmax(self.piece_values(x, t, d))
        parts = self.system.split(x)
        nominal = self.system.split(u_nominal, self.system.control_sizes)
        controls = jnp.stack([jnp.concatenate([f(xi, t, ui, d) for f, xi, ui in zip(piece, parts, nominal)])
                              for piece in self.filters])
        return controls[best]

    def safe_at_start(self, x0, d=0.0):
        """True iff x0 lies in E_spec(d)."""
        return jnp.max(self.piece_values(x0, 0, d)) >= 0

    @property
    def model(self) -> ProductSystem:
        return self.system

    def off_domain(self, x):
        """True where a part of ``x`` lies off that part's grid."""
        return jnp.any(jnp.stack([f.off_domain(xi) for f, xi in zip(self.filters[0], self.system.split(x))]))

    def largest_tightening(self) -> float:
        """The largest d with U_phi(e; d) non-empty somewhere: max over pieces of min over parts of max V_i,H."""
        return max(min(f.largest_tightening() for f in piece) for piece in self.filters)


def direct_sets(sets: DecomposedSafeSets, spec: Spec, grid_spec: GridSpec | None = None) -> ModelSafeSets:
    """The same system's level sets solved directly on the product grid for ``spec`` (a reference for the
    decomposition, feasible up to about 4 dimensions).

    Parameters
    ----------
    sets : DecomposedSafeSets
        Its system, horizon, region and solver settings are used.
    spec : Spec
        The spec over the whole output (for a room, ``keep_in(*room, horizon)``).
    grid_spec : GridSpec, optional
        The grid (default: the product of the parts' grids).

    Returns
    -------
    ModelSafeSets

    Examples
    --------
    >>> from reachsafe import GridSpec
    >>> from reachsafe.cases.quadrotor import VerticalQuadrotor
    >>> from reachsafe.decomposition import DecomposedSafeSets, ProductSystem, direct_sets, keep_in
    >>> axis = GridSpec(lo=(-0.5, -5.0), hi=(4.5, 5.0), shape=(13, 13))
    >>> two = ProductSystem((VerticalQuadrotor(), VerticalQuadrotor()), (2, 2))
    >>> sets = DecomposedSafeSets(two, [axis, axis], ((0.5, 0.5), (3.5, 3.5)), 10, ((1.0, -1.0) * 2, (3.0, 1.0) * 2))
    >>> direct = direct_sets(sets, keep_in((0.5, 0.5), (3.5, 3.5), 10))
    >>> bool((direct.safe_set(0.0) == sets.safe_set(0.0)).all())
    True
    """
    grid_spec = sets.grid_spec if grid_spec is None else grid_spec
    return ModelSafeSets(sets.system, grid_spec, spec, sets.horizon, sets.region_box, solver=sets.solver)

