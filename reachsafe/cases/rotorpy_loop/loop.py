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
(c) The extended model built from what identification names (``ExtendedQuadrotorDynamics``: with a lag, a
3-D state (z, v_z, w) whose thrust state w the system reports from its rotor speeds, starting at hover), and
(a) again with it.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reachsafe.grids import GridSpec
from reachsafe.levelset import SolverSettings
from reachsafe.distances import SpecDistance, SsmDistance
from reachsafe.falsify import boundary_points, search_size, starts_for
from reachsafe.metric import violations
from reachsafe.oracles import as_oracle
from reachsafe.resolve import Resolver, solve_concurrently
from reachsafe.sampling import EnvironmentDistribution, Environment, Problem, UniformInitialStates
from reachsafe.study import Study
from reachsafe.systems import DiscretizedSystem

from reachsafe.cases.quadrotor import (HORIZON, X0_HI, X0_LO, VerticalFlight, VerticalQuadrotor,
                                       quadrotor_problem, quadrotor_spec)
from reachsafe.cases.quadrotor.extended_model import ExtendedQuadrotorDynamics
from reachsafe.identification import identify_log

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


@dataclasses.dataclass
class Side:
    """One model of the loop: its system for sampling, level sets and sampling problem."""

    model: object
    sets: Resolver
    problem: Problem

    def states_in(self, d: float) -> np.ndarray:
        """Grid nodes of E_spec(d) over X0 (on the extended grid: the slice of the hidden start)."""
        nodes = np.stack(np.meshgrid(*self.sets.grid_spec.axes(), indexing="ij"), -1)
        return nodes[self.sets.safe_set(d)]

    def plane_mask(self, d: float) -> np.ndarray:
        """E_spec(d) over the (z, v_z) plane of X0 (the hidden start's slice on the extended grid)."""
        mask = self.sets.safe_set(d)
        return mask if mask.ndim == 2 else mask[:, :, LAG_CELLS]

    def areas(self, d_b: float) -> dict:
        return {"E_spec_0": self.sets.area(0.0), "E_spec_d_b": self.sets.area(d_b)}


def empirical_check(side: Side, system, d: float, n: int, seed: int, context, name: str) -> dict:
    """Start ``system`` from ``n`` states drawn from the grid nodes of E_spec(d) under controllers drawn from
    U_phi(e; d) and count violations of phi(e) (failed executions count as violations)."""
    states = side.states_in(d)
    if len(states) == 0:
        return {"states": 0, "executed": 0, "violations": 0, "oracle_failures": 0, "violating_x0": []}
    problem = dataclasses.replace(side.problem, environments=GridStates(jnp.asarray(states), quadrotor_spec(HORIZON)))
    oracle = as_oracle(system, **context.oracle_options)
    check = violations(problem, oracle, d, n=n, seed=seed, checkpoint=context.checkpoint(name, seed, oracle))
    return {"states": int(len(states)), **check, "violating_x0": [x0[:2] for x0 in check["violating_x0"]]}


CERTIFY_ROUNDS = 3
"""Rounds of certification by falsification at most (``certified_check``)."""


def certified_check(side: Side, system, found, n: int, context, name: str) -> dict:
    """E_spec(d) of ``side`` certified against the falsifier, from d = max(d^b, d^f) (``found``: its d^b and its
    ``Falsification``): the falsifier is restarted inside E_spec(d) (environments and controllers of U_phi(e; d)
    only, from the nodes on its boundary with the worst pair's controller). A violation there is a pair of the
    class at a distance above d, so d rises to the largest found and the set is solved and searched again, at
    most ``CERTIFY_ROUNDS`` times; ``certified`` says whether the last search found no violation. Then ``n``
    states drawn from the final set's grid nodes are run on the system."""
    d_b, falsification = found
    d, best, rounds = max(d_b, falsification.value), falsification.best, []
    for k in range(CERTIFY_ROUNDS):
        solve_concurrently([(side.sets, d)])
        starts = None
        if best is not None:
            n_env = search_size(side.problem)[0]
            starts = boundary_points(side.problem, side.sets, d, 5, np.array(best.point)[n_env:])
        restart = context.falsify(f"falsification_restart_{name}" + (f"_{k}" if k else ""), system, side.problem,
                                  d=d, starts=starts, seed=context.seed + 2 + k)
        rounds.append({"d": d, "area": side.sets.area(d), "executions": restart.executions,
                       "violations": restart.violations, "oracle_failures": restart.oracle_failures,
                       "d_f": restart.value})
        if not restart.violations or restart.value <= d:
            break
        d, best = restart.value, restart.best
    certified = rounds[-1]["violations"] == 0
    solve_concurrently([(side.sets, d)])  # the set at the largest distance found (searched unless not certified)
    check = empirical_check(side, system, d, n, context.seed + 1, context, f"empirical_{name}_d_f")
    return {"d_f": falsification.value, "d_f_restarted": max(r["d_f"] for r in rounds), "E_spec_d_f_at": d,
            "area": side.sets.area(d), "certified": certified, "certification": rounds,
            "falsifier_in_E_spec_d_f": {k: rounds[0][k] for k in ("executions", "violations", "oracle_failures",
                                                                  "d_f")},
            "empirical_failures_in_E_spec_d_f": check["violations"], "empirical_check_E_spec_d_f": check}


def extended_side(details, constants: VehicleConstants, grid2: GridSpec, solver: SolverSettings) -> Side:
    """The extended model from the identified fit, its level sets (on ``grid2``, and with a lag a thrust axis
    with hover as a node) and sampling problem."""
    dynamics = ExtendedQuadrotorDynamics(details["identifier"], details["fit"])
    model = DiscretizedSystem(dynamics, DT, output_dims=(0,), substeps=2)
    spec = quadrotor_spec(HORIZON)
    if dynamics.lag:
        w0 = constants.hover
        grid = GridSpec(lo=(*grid2.lo, w0 - LAG_STEP * LAG_CELLS), hi=(*grid2.hi, w0 + LAG_STEP * LAG_CELLS),
                        shape=(*grid2.shape, 2 * LAG_CELLS + 1), names=(*grid2.names, "w"))
        region = ((*X0_LO, w0 - 1e-6), (*X0_HI, w0 + 1e-6))
        environments = UniformInitialStates(jnp.array([*X0_LO, w0]), jnp.array([*X0_HI, w0]), spec)
    else:
        grid, region = grid2, (X0_LO, X0_HI)
        environments = UniformInitialStates(jnp.array(X0_LO), jnp.array(X0_HI), spec)
    sets = Resolver(model, grid, spec, HORIZON, region, solver=solver)
    solve_concurrently([(sets, 0.0)])
    return Side(model, sets, quadrotor_problem(model, sets, environments=environments))


def loop_extras(params: str, flights: int, flight_seconds: float, empirical: int, grid: GridSpec,
                solver: SolverSettings):
    system = RotorPyVertical(params)
    constants = system.constants

    def extras(study, estimates, context):
        from .figures import loop_figure
        d_b = estimates["d_b"].value
        base = Side(study.model_sets.system, study.model_sets, context.problem)
        with context.stage("empirical_check_base"):
            base_check = empirical_check(base, system, d_b, empirical, context.seed + 1, context, "empirical_base")
            base_check_0 = empirical_check(base, system, 0.0, empirical, context.seed + 1, context,
                                           "empirical_base_0")
        with context.stage("flight_logs"):
            log = record_flights(params, n_flights=flights, duration=flight_seconds, seed=context.seed)
        with context.stage("identification"):
            report, details = identify_log(log, VerticalFlight(k=constants.k, g=-GRAVITY), seed=context.seed)
        with context.stage("extended_level_sets"):
            extended = extended_side(details, constants, grid, solver)
        ext = {}
        for metric, distance in (("d_a", SsmDistance()), ("d_a2", SsmDistance(feasible_only=True)),
                                 ("d_b", SpecDistance())):
            with context.stage(f"extended_{metric}"):
                ext[metric] = context.estimate(f"extended_{metric}", system, extended.problem, distance)
        ext_d_b = ext["d_b"].value
        with context.stage("extended_resolve"):
            solve_concurrently([(extended.sets, ext_d_b)])
        with context.stage("empirical_check_extended"):
            ext_check = empirical_check(extended, system, ext_d_b, empirical, context.seed + 1, context,
                                        "empirical_extended")
            ext_check_0 = empirical_check(extended, system, 0.0, empirical, context.seed + 1, context,
                                          "empirical_extended_0")

        falsified = {}
        if context.falsification is not None:
            with context.stage("falsification_extended"):
                ext_f = context.falsify("falsification_extended", system, extended.problem,
                                        starts=starts_for(extended.problem, ext["d_b"], extended.sets))
            for name, one, d, found in (("base", base, d_b, context.falsification), ("extended", extended, ext_d_b,
                                                                                      ext_f)):
                with context.stage(f"falsification_check_{name}"):
                    falsified[name] = certified_check(one, system, (d, found), empirical, context, name)

        def side(values, areas, check, check_0, estimates_):
            return {**values, "area": areas, "empirical_failures_in_E_spec_d_b": check["violations"],
                    "empirical_check": check, "empirical_failures_in_E_spec_0": check_0["violations"],
                    "empirical_check_E_spec_0": check_0,
                    "system_violations": {m: e.system_violations for m, e in estimates_.items()}}

        base_out = side({m: estimates[m].value for m in ("d_a", "d_a2", "d_b")}, base.areas(d_b), base_check,
                        base_check_0, estimates)
        ext_out = side({m: ext[m].value for m in ("d_a", "d_a2", "d_b")}, extended.areas(ext_d_b), ext_check,
                       ext_check_0, ext)
        ext_out["grid"] = " x ".join(str(s) for s in extended.sets.grid_spec.shape)
        for out, name in ((base_out, "base"), (ext_out, "extended")):
            if name in falsified:
                found = falsified[name]
                out["area"]["E_spec_d_f"] = found.pop("area")
                out.update(found)
        if falsified:
            ext_out["falsification"] = ext_f.summary()

        def relative(before, after):
            return (after - before) / before if before else (0.0 if after == before else float("inf"))

        gain = {"d_b": relative(base_out["d_b"], ext_out["d_b"]),
                "area_E_spec_d_b": relative(base_out["area"]["E_spec_d_b"], ext_out["area"]["E_spec_d_b"]),
                "empirical_failures": relative(base_check["violations"], ext_check["violations"]),
                "empirical_failures_in_E_spec_0": relative(base_check_0["violations"], ext_check_0["violations"])}
        context.files["rotorpy-loop.png"] = loop_figure(
            [(base.plane_mask(0.0), base.plane_mask(d_b), d_b, base_check_0, base_check),
             (extended.plane_mask(0.0), extended.plane_mask(ext_d_b), ext_d_b, ext_check_0, ext_check)], grid, params,
            (context.falsification.best, ext_f.best) if falsified else (None, None))
        return {"vehicle": {"params": params, **dataclasses.asdict(constants)}, "base": base_out,
                "extended": ext_out, "effects": report["effects"], "gain": gain,
                "identification": {k: report[k] for k in ("rejected", "shape_only", "unexplained", "whiteness",
                                                          "gain", "noise_std", "flights", "seconds")}}
    return extras


def rotorpy_loop_study(params: str = "crazyflie", *, flights: int = FLIGHTS, flight_seconds: float = FLIGHT_SECONDS,
                       empirical: int = EMPIRICAL_STATES, grid: GridSpec = GRID,
                       solver: SolverSettings = SolverSettings()) -> Study:
    """The loop as a ``Study`` (see the module): run it with ``run_study`` or ``reachsafe rotorpy-loop``; the
    base model's results are the study's own, the rest its ``extras``. ``grid``: the (z, v_z) grid of both
    models' level sets."""
    system = RotorPyVertical(params)
    constants = system.constants
    model = VerticalQuadrotor(k=constants.k, g=-GRAVITY, dt=DT)
    sets = Resolver(model, grid, quadrotor_spec(HORIZON), HORIZON, (X0_LO, X0_HI), solver=solver)
    return Study(name="rotorpy-loop", problem=lambda: quadrotor_problem(model, sets), system=system,
                 metrics=("d_a", "d_a2", "d_b"), model_sets=sets, safe_sets_at=("d_b",), guarantee_check=False,
                 settings={"params": params, "k_model": constants.k, "g_model": -GRAVITY, "flights": flights,
                           "flight_seconds": flight_seconds, "empirical_states": empirical,
                           **dataclasses.asdict(solver), "grid": dataclasses.asdict(grid)},
                 extras=loop_extras(params, flights, flight_seconds, empirical, grid, solver))
