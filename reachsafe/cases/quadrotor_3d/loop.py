"""The whole loop in three dimensions: flight logs of RotorPy's vehicle in the room, each axis identified on its
own (the horizontal ones with ``quadrotor-horizontal``, the vertical one with ``quadrotor-vertical``), the
extended near-hover model from what they name, and SPEC again on it (mission items 6 and 8, issue of the 3-D
case).

Each axis's extended model is ``to_dynamics`` of its fit: with a lag, a third state (the tilt tangent towards
+p, or the thrust state), so the extended 6-D model has up to nine states, still three solves (of 3-D grids).
The y axis is identified with the tilt towards +y as its input, -tan(phi); ``Reversed`` gives its extended
dynamics the product's control tan(phi) back.
"""

import dataclasses

import hj_reachability as hj
import jax.numpy as jnp
import numpy as np

from reachsafe.cases.quadrotor import HorizontalFlight, VerticalFlight
from reachsafe.cases.quadrotor.near_hover import ROOM, TILT_MAX
from reachsafe.cases.rotorpy_loop.vehicle import DT, GRAVITY
from reachsafe.decomposition import DecomposedSafeSets, ProductSystem, keep_in
from reachsafe.grids import GridSpec
from reachsafe.identification import identify_log
from reachsafe.identification.dynamics import to_dynamics
from reachsafe.sampling import UniformInitialStates
from reachsafe.study import Stage, StageOutput, Study
from reachsafe.systems import DiscretizedSystem

from .vehicle import RotorPyRoom, record_room_flights

W_MAX = float(np.tan(TILT_MAX))
TILT_STEP, TILT_CELLS = 0.1, 5
"""The tilt-state axis of an extended horizontal grid: nodes every 0.1 from -0.5 to 0.5 (level a node)."""
THRUST_STEP, THRUST_CELLS = 0.1, 8
"""The thrust-state axis of the extended vertical grid: nodes every 0.1 from hover - 0.8 to hover + 0.8."""
FLIGHTS, FLIGHT_SECONDS = 40, 3.0


@dataclasses.dataclass(frozen=True)
class RoomAxis(HorizontalFlight):
    """A horizontal axis of the room case: ``HorizontalFlight`` with its controllers' tilt range,
    |w| <= tan(TILT_MAX)."""

    control_bounds = ((-W_MAX, W_MAX),)


class Reversed(hj.Dynamics):
    """``inner`` driven by the negative of its control, f(x, u) = inner(x, -u): the y axis fitted in the tilt
    towards +y, flown in tan(phi)."""

    def __init__(self, inner: hj.Dynamics):
        self.inner = inner
        super().__init__(inner.control_mode, inner.disturbance_mode,
                         hj.sets.Box(-inner.control_space.hi, -inner.control_space.lo), inner.disturbance_space)
        if getattr(inner, "nominal_disturbance", None) is not None:
            self.nominal_disturbance = inner.nominal_disturbance

    def __call__(self, state, control, disturbance, time):
        return self.inner(state, -control, disturbance, time)

    def optimal_control_and_disturbance(self, state, time, grad_value):
        control, disturbance = self.inner.optimal_control_and_disturbance(state, time, grad_value)
        return -control, disturbance

    def partial_max_magnitudes(self, state, time, value, grad_value_box):
        return self.inner.partial_max_magnitudes(state, time, value, grad_value_box)


def axis_models(constants) -> dict:
    """The grey-box model each axis's log is identified with."""
    return {"x": RoomAxis(g=GRAVITY), "y": RoomAxis(g=GRAVITY), "z": VerticalFlight(k=constants.k, g=-GRAVITY)}


def identify_axes(logs: dict, constants, seed: int) -> dict:
    """Each axis's log identified on its own: axis -> (report, details) of ``identify_log``."""
    models = axis_models(constants)
    return {axis: identify_log(logs[axis], models[axis], seed=seed) for axis in "xyz"}


def extended_parts(found: dict, constants, grids) -> tuple:
    """The extended model's parts, grids and start values of their hidden states: for each axis,
    ``DiscretizedSystem(to_dynamics(fit))`` (the y axis ``Reversed``), its grid (with a lag, a third axis: the
    tilt tangent, level a node, or the thrust state, hover a node) and the hidden start (level, or hover)."""
    parts, part_grids, starts = [], [], []
    for axis, grid in zip("xyz", grids):
        details = found[axis][1]
        dynamics = to_dynamics(details["identifier"], details["fit"])
        lagged = dynamics.n > 2  # a third state besides the position and the velocity
        parts.append(DiscretizedSystem(Reversed(dynamics) if axis == "y" else dynamics, DT, output_dims=(0,),
                                       substeps=2))
        if lagged:
            centre, step, cells = (constants.hover, THRUST_STEP, THRUST_CELLS) if axis == "z" else \
                (0.0, TILT_STEP, TILT_CELLS)
            part_grids.append(GridSpec(lo=(*grid.lo, centre - step * cells), hi=(*grid.hi, centre + step * cells),
                                       shape=(*grid.shape, 2 * cells + 1), names=(*grid.names, f"w_{axis}")))
            starts.append((centre,))
        else:
            part_grids.append(grid)
            starts.append(())
    return tuple(parts), tuple(part_grids), tuple(starts)


def extended_study(found: dict, settings: dict, system: RotorPyRoom, grids, x0, solver, stages, problem) -> Study:
    """The extended near-hover model as a study of its own: three solves on its parts' grids, X0 the base X0
    with every hidden state at its start (level, hover), the same metrics and stages as the base model's.
    Its checkpoints are keyed by the named effects with their coefficients (``settings``)."""
    parts, part_grids, starts = extended_parts(found, system.constants, grids)
    model = ProductSystem(parts, tuple(g.ndim for g in part_grids))
    lo, hi = [], []
    for i, start in enumerate(starts):
        lo += [*x0[0][2 * i:2 * i + 2], *[s - 1e-6 for s in start]]
        hi += [*x0[1][2 * i:2 * i + 2], *[s + 1e-6 for s in start]]
    sets = DecomposedSafeSets(model, part_grids, ROOM, 100, (tuple(lo), tuple(hi)), solver=solver)
    room = dataclasses.replace(system, hidden=tuple(bool(s) for s in starts))
    environments = UniformInitialStates(jnp.array(lo), jnp.array(hi), keep_in(*ROOM, 100))
    return Study(name="quadrotor-3d-extended", system=room, problem=lambda: problem(model, sets, environments),
                 metrics=("d_a", "d_b"), model_sets=sets, safe_sets_at=("d_b",), guarantee_check=False,
                 shift_exact=False, settings={**settings, "model": "extended",
                                              "grids": [dataclasses.asdict(g) for g in part_grids]},
                 stages=stages(room))


def relative(before: float, after: float) -> float:
    return (after - before) / before if before else (0.0 if after == before else float("inf"))


def loop_stages(system: RotorPyRoom, grids, x0, solver, settings: dict, flights: int, flight_seconds: float,
                side_stages, problem) -> tuple:
    """The identification of the three axes from RotorPy's logs, the extended model's study, and the gain."""
    def identification(context):
        logs = record_room_flights(system.params, n_flights=flights, duration=flight_seconds, seed=context.seed)
        found = identify_axes(logs, system.constants, context.seed)
        kept = ("effects", "rejected", "unexplained", "whiteness", "gain", "noise_std", "flights", "seconds")
        return StageOutput({axis: {k: getattr(report, k) for k in kept} for axis, (report, _) in found.items()},
                           data=found)

    def extended(context):
        identified = context.outputs["identification"]
        effects = {axis: identified.json[axis]["effects"] for axis in "xyz"}
        return context.run(extended_study(identified.data, {**settings, "effects": effects}, system, grids, x0,
                                          solver, side_stages, problem))

    def gain(context):
        ext, areas = context.outputs["extended"], context.study.model_sets
        d_b = context.estimates["d_b"].value
        checks, ext_checks = context.outputs["empirical_check"], ext.stages["empirical_check"]
        return {"d_b": relative(d_b, ext["d_b"]),
                "area_E_spec_d_b": relative(areas.area(d_b), ext.areas["E_spec_d_b"]),
                "empirical_failures": relative(checks["E_spec_d_b"]["violations"],
                                               ext_checks["E_spec_d_b"]["violations"]),
                "empirical_failures_in_E_spec_0": relative(checks["E_spec_0"]["violations"],
                                                           ext_checks["E_spec_0"]["violations"])}
    return Stage("identification", identification), Stage("extended", extended), Stage("gain", gain)
