"""SPEC in three dimensions (``reachsafe quadrotor-3d``): RotorPy's full multirotor in a box room (walls, floor
and ceiling) against the near-hover model, whose 6-D safe sets come from three 2-D solves
(``reachsafe.decomposition``), and the whole loop: identify, extend, SPEC again.

(a) The model is x'' = g tan(theta), y'' = -g tan(phi), z'' = k u - g with k from RotorPy's parameters; the
spec keeps (x, y, z) in the room ``ROOM`` over H = 100 steps of T = 0.01 s; X0 is the box ``X0_LO``-``X0_HI``
of the six states. Controllers: a random nominal (tilt tangents uniform in +-tan(TILT_MAX) and u uniform in
[0, 1], new each step) through the model's decomposed least-restrictive filter, flown on RotorPy by
``vehicle.RotorPyRoom``. d^a (SSM) and d^b (SPEC, Algorithm 1) on the 3-D position output, E_spec(0) and
E_spec(d^b) by re-solving the three axes, and since nobody knows RotorPy's safe set, an empirical check:
RotorPy started from random states of E_spec(d) under controllers of U_phi(e; d).
(b) Flight logs of RotorPy in the room, each axis identified (``loop``).
(c) The extended model from what they name, and (a) again with it: a study of its own, run as a stage.
(d) The gain, base to extended, and the figure: x-z and y-z slices of both models' sets.
"""

import jax.numpy as jnp
import numpy as np

from reachsafe.cases.quadrotor.near_hover import ROOM, TILT_MAX, near_hover_quadrotor
from reachsafe.cases.quadrotor.study import FILTER_MARGIN
from reachsafe.cases.rotorpy_loop.loop import GridStates
from reachsafe.cases.rotorpy_loop.vehicle import DT, GRAVITY
from reachsafe.controllers import FilteredNominal, OpenLoopUniform
from reachsafe.decomposition import DecomposedSafeSets, keep_in
from reachsafe.grids import GridSpec
from reachsafe.levelset import SolverSettings
from reachsafe.metrics import violations
from reachsafe.sampling import Problem, UniformInitialStates
from reachsafe.study import Stage, Study

from .loop import FLIGHT_SECONDS, FLIGHTS, loop_stages
from .vehicle import RotorPyRoom

DEFAULT_SEED = 2021
HORIZON = 100
X0_LO, X0_HI = (0.6, -2.5) * 3, (3.4, 2.5) * 3
"""X0: each position in [0.6, 3.4] m, each velocity in [-2.5, 2.5] m/s, in the order (x, v_x, y, v_y, z, v_z)."""
AXIS_POINTS = 101
MIN_AXIS_POINTS = 25
"""The coarsest axis grid with three cells between X0 and its edge."""
EMPIRICAL_STATES = 500
CANDIDATES = 40
"""Random states of X0 drawn per state wanted when an empirical check looks for states in E_spec(d)."""


def axis_grids(points: int = AXIS_POINTS) -> tuple:
    """The three axes' (p, v) grids: [0, 4] m x [-5, 5] m/s, ``points`` nodes a side."""
    return tuple(GridSpec(lo=(0.0, -5.0), hi=(4.0, 5.0), shape=(points, points), names=(p, f"v_{p}"))
                 for p in "xyz")


def room_problem(model, sets: DecomposedSafeSets, environments=None) -> Problem:
    """The sampling problem: x0 ~ U(X0) (or ``environments``), Pi = i.i.d. uniform commands, U_phi(e) by the
    decomposed filter on E_spec(0)."""
    w = float(np.tan(TILT_MAX))
    nominal = OpenLoopUniform(lo=jnp.array([-w, -w, 0.0]), hi=jnp.array([w, w, 1.0]), horizon=HORIZON)
    if environments is None:
        environments = UniformInitialStates(jnp.array(X0_LO), jnp.array(X0_HI), keep_in(*ROOM, HORIZON))
    return Problem(model=model, environments=environments, scheme=nominal,
                   feasible_scheme=FilteredNominal(sets.safety_filter(0.0, FILTER_MARGIN), nominal),
                   horizon=HORIZON, feedback=True)


def states_in(sets: DecomposedSafeSets, d: float, n: int, seed: int) -> np.ndarray:
    """Random states of the sets' X0 in E_spec(d): ``CANDIDATES`` n uniform draws, those with value >= 0."""
    rng = np.random.default_rng(seed)
    lo, hi = sets.region_box
    drawn = rng.uniform(lo, hi, size=(CANDIDATES * n, len(lo)))
    return drawn[sets.value(drawn, d) >= 0]


def empirical_check(context, system, d: float, n: int, name: str) -> dict:
    """RotorPy started from ``n`` states drawn from random states of E_spec(d) under controllers drawn from
    U_phi(e; d): the violations of phi(e) (failed executions count as violations)."""
    sets = context.study.model_sets
    states = states_in(sets, d, n, context.seed + 1)
    if len(states) == 0:
        return {"states": 0, "executed": 0, "violations": 0, "oracle_failures": 0, "violating_x0": []}
    problem = room_problem(sets.system, sets, GridStates(jnp.asarray(states), keep_in(*ROOM, HORIZON)))
    oracle = context.oracle(system)
    check = violations(problem, oracle, d, n=n, seed=context.seed + 1,
                       checkpoint=context.checkpoint(name, context.seed + 1, oracle))
    return {"states": int(len(states)), **check}


def side_stages(empirical: int):
    """The stages both models' studies run after their estimates: the empirical checks of E_spec(d^b) and
    E_spec(0) on ``system`` (``fn(system) -> stages``, as the extended study asks)."""
    def stages(system):
        def checks(context):
            d_b = context.estimates["d_b"].value
            return {"E_spec_d_b": empirical_check(context, system, d_b, empirical, "empirical"),
                    "E_spec_0": empirical_check(context, system, 0.0, empirical, "empirical_0")}
        return (Stage("empirical_check", checks),)
    return stages


def quadrotor_3d_study(params: str = "crazyflie", *, empirical: int = EMPIRICAL_STATES,
                       axis_points: int = AXIS_POINTS, flights: int = FLIGHTS, flight_seconds: float = FLIGHT_SECONDS,
                       solver: SolverSettings = SolverSettings()) -> Study:
    """The 3-D case as a ``Study`` (see the module), run with ``run_study`` or ``reachsafe quadrotor-3d``: its
    stages are the empirical checks, the identification of the three axes, the extended model's own study, the
    gain and the slices' figure."""
    system = RotorPyRoom(params)
    constants = system.constants
    model = near_hover_quadrotor(k=constants.k, g=GRAVITY, tilt_max=TILT_MAX, dt=DT)
    grids = axis_grids(axis_points)
    sets = DecomposedSafeSets(model, grids, ROOM, HORIZON, (X0_LO, X0_HI), solver=solver)
    sides = side_stages(empirical)

    def slices(context):
        from .figures import slices_figure
        extended = context.outputs["extended"]
        at = {"E_spec_0": 0.0, "E_spec_d_b": context.estimates["d_b"].value}
        context.files["quadrotor-3d.png"] = slices_figure(
            [(sets, at, context.outputs["empirical_check"], context.falsification),
             (extended.model_sets, {"E_spec_0": 0.0, "E_spec_d_b": extended["d_b"]},
              extended.stages["empirical_check"], extended.falsification)], params)
        return {"exact": sets.exact, "axis_solves": len(sets.solves()), "nodes_per_axis": axis_points}

    settings = {"params": params, "vehicle": {"k": constants.k, "hover": constants.hover, "tau": constants.tau,
                                              "rotor_drag": constants.rotor_drag, **system.horizontal_truths},
                "k_model": constants.k, "g_model": GRAVITY, "tilt_max": TILT_MAX, "room": ROOM,
                "x0": [X0_LO, X0_HI], "empirical_states": empirical, "axis_points": axis_points, "flights": flights,
                "flight_seconds": flight_seconds, "accuracy": solver.accuracy, "cfl_number": solver.cfl_number}
    return Study(name="quadrotor-3d", problem=lambda: room_problem(model, sets), system=system,
                 metrics=("d_a", "d_b"), model_sets=sets, safe_sets_at=("d_b",), guarantee_check=False,
                 shift_exact=False, settings=settings,
                 stages=(*sides(system), *loop_stages(system, grids, (X0_LO, X0_HI), solver, settings, flights,
                                                      flight_seconds, sides, room_problem),
                         Stage("slices", slices)))

