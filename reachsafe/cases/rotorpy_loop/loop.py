"""The whole loop against RotorPy: SPEC of the base model, flight logs, identification, the extended model,
SPEC again, and an empirical check of each certified set (mission item 6).

(a) The base model is the double integrator z' = v_z, v_z' = k u - 9.81 with k from RotorPy's parameters, on
the quadrotor spec of Figures 2-3 (X0 = [0.5, 2.5] x [-3, 4], avoid z < 0.5 or z > 2.5 over H = 100 steps of
T = 0.01 s); the system is RotorPy, a black box on the executors. d^a, d^a2, d^b by Algorithm 1, E_spec(0)
and E_spec(d^b) by re-solving, and since nobody knows RotorPy's safe set, an empirical check: start RotorPy
from states drawn from the grid nodes of E_spec(d^b) under controllers drawn from U_phi(e; d^b) (the model's
safety filter for the spec tightened by d^b) and count violations (Proposition 3 says they are rare); the
same from E_spec(0) under U_phi(e), the set a user would certify without SPEC.
(b) Closed-loop flight logs recorded from RotorPy (``vehicle.record_flights``), identified.
(c) The extended model built from what identification names (``to_dynamics`` of the grey-box model: with a lag, a
3-D state (z, v_z, w) whose thrust state w the system reports from its rotor speeds, starting at hover), and
(a) again with it: a study of its own (``extended_study``), run as a stage of the base model's.
(d) The gain, base to extended.

Each is a ``Stage`` of the base model's study, so results.json holds the base model's numbers at the top, and
``empirical_check``, ``certification``, ``identification``, ``extended`` (the extended model's results, laid
out the same way) and ``gain`` under their names.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reachsafe.grids import GridSpec
from reachsafe.levelset import SolverSettings
from reachsafe.falsification import boundary_points, search_size
from reachsafe.metrics import violations
from reachsafe.safe_sets import ModelSafeSets, solve_concurrently
from reachsafe.sampling import EnvironmentDistribution, Environment, Problem, UniformInitialStates
from reachsafe.study import Stage, StageOutput, Study
from reachsafe.systems import DiscretizedSystem

from reachsafe.cases.quadrotor import (HORIZON, X0_HI, X0_LO, VerticalFlight, VerticalQuadrotor,
                                       quadrotor_problem, quadrotor_spec)
from reachsafe.identification import identify_log
from reachsafe.identification.dynamics import to_dynamics

from .vehicle import DT, GRAVITY, RotorPyVertical, VehicleConstants, record_flights

DEFAULT_SEED = 2021
GRID = GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(101, 101), names=("z", "v_z"))
LAG_STEP, LAG_CELLS = 0.1, 8
"""The thrust-state axis of the extended grid: nodes every 0.1 from hover - 0.8 to hover + 0.8 (hover a node)."""
EMPIRICAL_STATES = 500
FLIGHTS, FLIGHT_SECONDS = 40, 3.0


@struct.dataclass
class GridStates(EnvironmentDistribution):
    """x0 drawn uniformly from a finite set of states (the grid nodes of a certified set)."""

    states: jax.Array
    spec: object

    def sample(self, key):
        return Environment(x0=self.states[jax.random.randint(key, (), 0, self.states.shape[0])], spec=self.spec)


@dataclasses.dataclass(frozen=True)
class Side:
    """One model of the loop, as its study sees it: its level sets and sampling problem."""

    sets: ModelSafeSets
    problem: Problem

    @classmethod
    def of(cls, context) -> "Side":
        return cls(context.study.model_sets, context.problem)

    def states_in(self, d: float) -> np.ndarray:
        """Grid nodes of E_spec(d) over X0 (on the extended grid: the slice of the hidden start)."""
        nodes = np.stack(np.meshgrid(*self.sets.grid_spec.axes(), indexing="ij"), -1)
        return nodes[self.sets.safe_set(d)]



def empirical_check(side: Side, system, d: float, n: int, seed: int, context, name: str) -> dict:
    """Start ``system`` from ``n`` states drawn from the grid nodes of E_spec(d) under controllers drawn from
    U_phi(e; d) and count violations of phi(e) (failed executions count as violations)."""
    states = side.states_in(d)
    if len(states) == 0:
        return {"states": 0, "executed": 0, "violations": 0, "oracle_failures": 0, "violating_x0": []}
    problem = dataclasses.replace(side.problem, environments=GridStates(jnp.asarray(states), quadrotor_spec(HORIZON)))
    oracle = context.oracle(system)
    check = violations(problem, oracle, d, n=n, seed=seed, checkpoint=context.checkpoint(name, seed, oracle))
    return {"states": int(len(states)), **check, "violating_x0": [x0[:2] for x0 in check["violating_x0"]]}


CERTIFY_ROUNDS = 3
"""Rounds of certification by falsification at most (``certified_check``)."""


def certified_check(side: Side, system, n: int, context) -> dict:
    """E_spec(d) of ``side`` certified against the falsifier, from d = max(d^b, d^f) (the study's d^b and its
    falsification): the falsifier is restarted inside E_spec(d) (environments and controllers of U_phi(e; d)
    only, from the nodes on its boundary with the worst pair's controller). A violation there is a pair of the
    class at a distance above d, so d rises to the largest found and the set is solved and searched again, at
    most ``CERTIFY_ROUNDS`` times; ``certified`` says whether the last search found no violation. Then ``n``
    states drawn from the final set's grid nodes are run on the system."""
    falsification = context.falsification
    d, best, rounds = max(context.estimates["d_b"].value, falsification.value), falsification.best, []
    for k in range(CERTIFY_ROUNDS):
        solve_concurrently([(side.sets, d)])
        starts = None
        if best is not None:
            n_env = search_size(side.problem)[0]
            starts = boundary_points(side.problem, side.sets, d, 5, np.array(best.point)[n_env:])
        restart = context.falsify("falsification_restart" + (f"_{k}" if k else ""), system, side.problem, d=d,
                                  starts=starts, seed=context.seed + 2 + k)
        rounds.append({"d": d, "area": side.sets.area(d), "executions": restart.executions,
                       "violations": restart.violations, "oracle_failures": restart.oracle_failures,
                       "d_f": restart.value})
        if not restart.violations or restart.value <= d:
            break
        d, best = restart.value, restart.best
    solve_concurrently([(side.sets, d)])  # the set at the largest distance found (searched unless not certified)
    check = empirical_check(side, system, d, n, context.seed + 1, context, "empirical_d_f")
    return {"d": d, "area": side.sets.area(d), "certified": rounds[-1]["violations"] == 0,
            "d_f_restarted": max(r["d_f"] for r in rounds), "rounds": rounds, "empirical_check": check}


def side_stages(system, empirical: int) -> tuple:
    """The stages both models' studies run after their estimates: the empirical checks of E_spec(d^b) and
    E_spec(0), and, where the run falsifies, the certification of E_spec(d) against the falsifier."""
    def checks(context):
        side, d_b = Side.of(context), context.estimates["d_b"].value
        return {"E_spec_d_b": empirical_check(side, system, d_b, empirical, context.seed + 1, context, "empirical"),
                "E_spec_0": empirical_check(side, system, 0.0, empirical, context.seed + 1, context, "empirical_0")}

    def certification(context):
        return None if context.falsification is None else certified_check(Side.of(context), system, empirical,
                                                                          context)
    return Stage("empirical_check", checks), Stage("certification", certification)


def extended_study(details, settings: dict, system, constants: VehicleConstants, grid2: GridSpec,
                   solver: SolverSettings, empirical: int) -> Study:
    """The extended model from the identified fit (``details`` of ``identify_log``) as a study of its own: its
    level sets on ``grid2`` (with a lag, a thrust axis with hover as a node), the same metrics and stages as
    the base model's. Its checkpoints are keyed by the named effects with their coefficients."""
    dynamics = to_dynamics(details["identifier"], details["fit"])
    model = DiscretizedSystem(dynamics, DT, output_dims=(0,), substeps=2)
    spec = quadrotor_spec(HORIZON)
    if dynamics.n > dynamics.n_measured:  # a hidden state (the lag's thrust w)
        w0 = constants.hover
        grid = GridSpec(lo=(*grid2.lo, w0 - LAG_STEP * LAG_CELLS), hi=(*grid2.hi, w0 + LAG_STEP * LAG_CELLS),
                        shape=(*grid2.shape, 2 * LAG_CELLS + 1), names=(*grid2.names, "w"))
        region = ((*X0_LO, w0 - 1e-6), (*X0_HI, w0 + 1e-6))
        environments = UniformInitialStates(jnp.array([*X0_LO, w0]), jnp.array([*X0_HI, w0]), spec)
    else:
        grid, region = grid2, (X0_LO, X0_HI)
        environments = UniformInitialStates(jnp.array(X0_LO), jnp.array(X0_HI), spec)
    sets = ModelSafeSets(model, grid, spec, HORIZON, region, solver=solver)
    return Study(name="rotorpy-loop-extended", system=system,
                 problem=lambda: quadrotor_problem(model, sets, environments=environments),
                 metrics=("d_a", "d_a2", "d_b"), model_sets=sets, safe_sets_at=("d_b",),
                 guarantee_check=False, settings={**settings, "model": "extended", "grid": dataclasses.asdict(grid)},
                 stages=side_stages(system, empirical))


def relative(before: float, after: float) -> float:
    return (after - before) / before if before else (0.0 if after == before else float("inf"))


def loop_stages(params: str, flights: int, flight_seconds: float, empirical: int, grid: GridSpec,
                solver: SolverSettings, settings: dict) -> tuple:
    """The base model's stages (``side_stages``), then the flight logs and their identification, the extended
    model's study, and the gain with the loop's figure."""
    system = RotorPyVertical(params)
    constants = system.constants

    def identification(context):
        log = record_flights(params, n_flights=flights, duration=flight_seconds, seed=context.seed)
        report, details = identify_log(log, VerticalFlight(k=constants.k, g=-GRAVITY), seed=context.seed)
        kept = ("effects", "rejected", "shape_only", "unexplained", "whiteness", "gain", "noise_std", "flights",
                "seconds")
        return StageOutput({k: getattr(report, k) for k in kept}, data=details)

    def extended(context):
        identified = context.outputs["identification"]
        return context.run(extended_study(identified.data, {**settings, "effects": identified.json["effects"]},
                                          system, constants, grid, solver, empirical))

    def gain(context):
        from .figures import loop_figure
        ext, sets = context.outputs["extended"], context.study.model_sets
        d_b, ext_d_b = context.estimates["d_b"].value, ext["d_b"]
        checks, ext_checks = context.outputs["empirical_check"], ext.stages["empirical_check"]
        context.files["rotorpy-loop.png"] = loop_figure(
            [(sets.safe_set(0.0), sets.safe_set(d_b), d_b, checks["E_spec_0"], checks["E_spec_d_b"]),
             (plane(ext.masks["E_spec_0"]), plane(ext.masks["E_spec_d_b"]), ext_d_b, ext_checks["E_spec_0"],
              ext_checks["E_spec_d_b"])], grid, params,
            (None, None) if context.falsification is None else (context.falsification.best, ext.falsification.best))
        return {"d_b": relative(d_b, ext_d_b), "area_E_spec_d_b": relative(sets.area(d_b), ext.areas["E_spec_d_b"]),
                "empirical_failures": relative(checks["E_spec_d_b"]["violations"],
                                               ext_checks["E_spec_d_b"]["violations"]),
                "empirical_failures_in_E_spec_0": relative(checks["E_spec_0"]["violations"],
                                                           ext_checks["E_spec_0"]["violations"])}
    return (*side_stages(system, empirical), Stage("identification", identification), Stage("extended", extended),
            Stage("gain", gain))


def plane(mask: np.ndarray) -> np.ndarray:
    """A mask over the (z, v_z) plane of X0 (on the extended grid: the hidden start's slice)."""
    return mask if mask.ndim == 2 else mask[:, :, LAG_CELLS]


def rotorpy_loop_study(params: str = "crazyflie", *, flights: int = FLIGHTS, flight_seconds: float = FLIGHT_SECONDS,
                       empirical: int = EMPIRICAL_STATES, grid: GridSpec = GRID,
                       solver: SolverSettings = SolverSettings()) -> Study:
    """The loop as a ``Study`` (see the module) of the base model, run with ``run_study`` or ``reachsafe
    rotorpy-loop``: its stages are the empirical checks (and certification), the identification, the extended
    model's own study and the gain. ``grid``: the (z, v_z) grid of both models' level sets."""
    system = RotorPyVertical(params)
    constants = system.constants
    model = VerticalQuadrotor(k=constants.k, g=-GRAVITY, dt=DT)
    sets = ModelSafeSets(model, grid, quadrotor_spec(HORIZON), HORIZON, (X0_LO, X0_HI), solver=solver)
    settings = {"params": params, "vehicle": dataclasses.asdict(constants), "k_model": constants.k,
                "g_model": -GRAVITY, "flights": flights, "flight_seconds": flight_seconds,
                "empirical_states": empirical, **dataclasses.asdict(solver), "grid": dataclasses.asdict(grid)}
    return Study(name="rotorpy-loop", problem=lambda: quadrotor_problem(model, sets), system=system,
                 metrics=("d_a", "d_a2", "d_b"), model_sets=sets, safe_sets_at=("d_b",), guarantee_check=False,
                 settings=settings, stages=loop_stages(params, flights, flight_seconds, empirical, grid, solver,
                                                       settings))
