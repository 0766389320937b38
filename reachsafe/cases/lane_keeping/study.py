"""The lane-keeping case study (paper, Section 7.2) as a ``Study``: SPEC of the camera-in-the-loop car against
the bicycle model, the cause of each violation, E_spec(d), the viability kernel, and the perception fix.

Algorithm 1 with the deterministic hybrid LQR (|Pi| = 1: a scenario's controller is accepted iff the model
satisfies phi(e), otherwise it is the null controller). Besides d^b with the paper's baseline detector, the
same N scenarios (same seed) run twice more on the workers: with ground-truth perception (the camera
bypassed) and with the fixed detector. A violation that disappears with ground-truth perception is caused by
perception; one that stays is caused by the dynamics (slip, actuators).
"""

import dataclasses

import jax
import numpy as np

from reachsafe.explain import decision_rule
from reachsafe.levelset import SolverSettings
from reachsafe.oracles import Policy
from reachsafe.sampling import Problem, draw
from reachsafe.study import Stage, StageOutput, Study

from .figures import annotated_frame, figure6_figure, x0_plane_figure
from .model import (ACCEL, ENV_CAR_BOX, HALF_WIDTH_SPEC, HORIZON, LQR_Q, LQR_R, V_MAX, VIABILITY_GRID, WHEELBASE,
                    X0_BOX, Bicycle, HybridLQR, LaneScenarios, TrajectorySets, lane_spec, viability_sets)
from .simulator import STAGES, LaneSimulator
from .world import Camera

PAPER = {"safe": 2519, "violating": 445, "d_b": 0.34}
DEFAULT_SEED = 72
WITNESS_FRAMES = 30
"""Witnesses replayed with their camera frames (largest distance first)."""
STOPPED = 2.0
"""A safe scenario in which the car travelled less than this (m) in 6 s stopped: the lane was lost (modes 3-4)
and the spec, which only asks to stay in the lane, calls it safe."""
FIGURE6_TRIES = 12
"""Scenarios simulated to find one for Figure 6."""
WRONG = 0.25
"""A frame's estimate is wrong when it misses the true offset by more than this (m), half the spec's margin."""


def lane_problem(x0_box=X0_BOX, car_box=ENV_CAR_BOX) -> Problem:
    spec = lane_spec(HORIZON)
    return Problem(model=Bicycle(), environments=LaneScenarios.make(spec, x0_box, car_box), scheme=HybridLQR.make(),
                   horizon=HORIZON, max_tries=1)


def lane_keeping_study(camera: Camera = Camera(), *, physics_substeps: int = 3, x0_box=X0_BOX, car_box=ENV_CAR_BOX,
                       points: int = 81, viability_grid=VIABILITY_GRID, solver: SolverSettings = SolverSettings(),
                       witness_frames: int = WITNESS_FRAMES) -> Study:
    """d^b of the car with the baseline detector, E_spec(d) of the controller on an (x0, theta0) grid of
    ``points`` per axis, the viability kernel on ``viability_grid``, and (stages) the ground-truth and fixed
    perception runs, causes, the failure rule, witness frames and Figure 6."""
    problem = lane_problem(x0_box, car_box)
    systems = {name: LaneSimulator(name, camera, physics_substeps) for name in ("baseline", "ground-truth", "fixed")}
    sets = TrajectorySets(problem.model, problem.scheme, problem.environments.spec, HORIZON, points, x0_box)
    viability = viability_sets(viability_grid, solver, x0_box)

    def viability_stage(context):
        viability.tube(0.0)
        curve = viability.area_curve([0.0, context.estimates["d_b"].value])
        return {"area_0": float(curve[0]), "area_d_b": float(curve[1])}

    def ground_truth_stage(context):
        truth = context.estimate("spec_ground_truth", systems["ground-truth"])
        return StageOutput({"d_b": truth.value, **_counts(truth, truth.violating)}, data=truth)

    def fixed_stage(context):
        fixed = context.estimate("spec_fixed", systems["fixed"])
        failed_truth = context.outputs["ground_truth_perception"].data.violating
        return {"d_b": fixed.value, **_counts(fixed, failed_truth), "area": _areas(sets, viability, fixed.value)}

    def baseline_stage(context):
        return _counts(context.estimates["d_b"], context.outputs["ground_truth_perception"].data.violating)

    def rule_stage(context):
        draws = draw(problem, context.seed, np.arange(context.n))
        return StageOutput(_rule(draws, context.estimates["d_b"]), data=draws)

    def frames_stage(context):
        return _witness_frames(problem, context.estimates["d_b"], context.outputs["ground_truth_perception"].data,
                               systems["baseline"], camera, witness_frames, context.files)

    def figure6_stage(context):
        baseline = context.estimates["d_b"]
        sample = _figure6_sample(problem, context.outputs["failure_rule"].data, baseline, systems["baseline"])
        if sample is None:
            return {"sample": None}
        context.files["figure-6.png"] = figure6_figure(*sample, baseline.value)
        return {"sample": sample[0]}

    return Study(
        name="lane-keeping", problem=problem, system=systems["baseline"], metrics=("d_b",), model_sets=sets,
        safe_sets_at=("d_b",), guarantee_check=False, shift_exact=False, figure=x0_plane_figure,
        stages=(Stage("references", lambda context: {"paper": PAPER}), Stage("viability_kernel", viability_stage),
                Stage("ground_truth_perception", ground_truth_stage), Stage("fixed", fixed_stage),
                Stage("baseline", baseline_stage), Stage("failure_rule", rule_stage),
                Stage("witness_frames", frames_stage), Stage("figure_6", figure6_stage)),
        settings={"perception": "baseline", "camera": dataclasses.asdict(camera),
                  "physics_hz": round(physics_substeps / problem.model.dt, 1), "compass_noise_rad":
                  systems["baseline"].compass_noise, "x0_box": x0_box, "env_car_box": car_box, "v_max": V_MAX,
                  "accel": ACCEL, "wheelbase": WHEELBASE, "lqr": {"Q": LQR_Q, "R": LQR_R}, "horizon": HORIZON,
                  "grid_points": points, "viability_grid": dataclasses.asdict(viability_grid),
                  **dataclasses.asdict(solver)})


def _policy(problem):
    return Policy(problem.scheme, np.zeros(0), 0.0)


def _counts(estimate, failed_truth) -> dict:
    """The outcomes of an estimate's samples; a violation's cause is "dynamics" where ``failed_truth`` (the
    ground-truth-perception run's violation mask) says the car fails with perfect perception too."""
    violating = estimate.violating
    n_violating = int(np.count_nonzero(violating))
    dynamics = int(np.count_nonzero(violating & failed_truth))
    travelled = estimate.system_final[:, 1]
    safe = np.isfinite(travelled) & ~violating
    return {"safe": estimate.n_samples - estimate.null_controllers - n_violating, "violating": n_violating,
            "safe_but_stopped": int(np.count_nonzero(safe & (travelled < STOPPED))),
            "model_unsafe": estimate.null_controllers, "oracle_failures": estimate.oracle_failures,
            "cause": {"perception": n_violating - dynamics, "dynamics": dynamics}}


def _areas(sets, viability, d) -> dict:
    curve = viability.area_curve([0.0, d])
    return {"E_spec_0": sets.area(0.0), "E_spec_d_b": sets.area(d), "viability_0": float(curve[0]),
            "viability_d_b": float(curve[1])}


def _rule(draws, estimate) -> dict:
    """Where the violations are, over the accepted scenarios, in one sentence."""
    accepted = np.asarray(draws.accepted)
    x0 = np.asarray(draws.envs.x0)
    params = {k: np.asarray(v) for k, v in draws.envs.params.items()}
    violating = estimate.violating
    heading = np.degrees(x0[:, 3])  # the road is symmetric: |theta0| lets a shallow tree say "turned either way"
    features = {"x0 (m)": x0[:, 0], "theta0 (deg)": heading, "|theta0| (deg)": np.abs(heading),
                "x_e - x0 (m)": params["x_e"] - x0[:, 0], "y_e - y0 (m)": params["y_e"]}
    if not accepted.any():
        return {"sentence": "no scenario had a controller", "accuracy": None}
    rule = decision_rule({k: v[accepted] for k, v in features.items()}, violating[accepted])
    return dataclasses.asdict(rule)


def _witness_frames(problem, baseline, truth, simulator, camera, count, files) -> dict:
    """The ``count`` largest witnesses of ``baseline`` replayed with the camera: each one's cause ("dynamics"
    where the car fails with ground-truth perception too, the ``truth`` estimate), the frame at which perception
    went wrong (written to ``files``) and the seconds a scenario spends per simulator stage."""
    state = simulator.open()
    witnesses, traces = [], []
    try:
        for w in baseline.witnesses[:count]:
            trace = simulator.trace(state, np.array(w.x0), _policy(problem), HORIZON, **w.scenario,
                                    keep_frames=True)
            frame, when, why = _wrong_frame(trace, w.violation_time)
            path = f"frames/witness-{w.index:05d}.png"
            files[path] = annotated_frame(trace.frames[frame], trace.detections[frame], trace.observations[when][3],
                                          camera, trace.states[when])
            witnesses.append({"index": w.index, "x0": w.x0[0], "theta0": w.x0[3], "x_e": w.scenario["x_e"],
                              "y_e": w.scenario["y_e"], "distance": w.distance, "violation_time": w.violation_time,
                              "cause": "dynamics" if truth.violating[w.index] else "perception", "frame": path,
                              "frame_time": when, "frame_shows": why})
            traces.append(trace)
    finally:
        state[0].close()
    if witnesses:
        files["failed-frame.png"] = files[witnesses[0]["frame"]]
    seconds = {k: float(np.mean([t.seconds[k] for t in traces])) for k in STAGES} if traces else None
    return {"witnesses": witnesses, "per_scenario_seconds": seconds}


def _wrong_frame(trace, violation_time):
    """The camera frame at which perception went wrong: the first whose estimate misses the true offset by more
    than ``WRONG`` (or that lost the lane), else the last frame before the violation."""
    for k, (t, det) in enumerate(zip(trace.frame_times, trace.detections)):
        if t > violation_time >= 0:
            break
        truth = trace.states[t][0]
        if not det.detected:
            return k, t, "lane lost"
        if abs(det.offset - truth) > WRONG:
            return k, t, f"offset estimate {det.offset:+.2f} m, true {truth:+.2f} m"
    k = max(0, sum(t <= violation_time for t in trace.frame_times) - 1)
    return k, trace.frame_times[k], "the last frame before the violation (no perception error above 0.25 m)"


def _figure6_sample(problem, draws, estimate, simulator):
    """The paper's Figure 6: a scenario whose model trajectory satisfies the contracted spec phi(e; d^b) and
    whose system trajectory leaves the contracted reach set but stays in the lane. Candidates: the safe
    scenarios with model robustness above d^b and the largest |theta0| (the ones that swing most), simulated
    until one leaves the contracted set; None if none does."""
    x0s = np.asarray(draws.envs.x0)
    model = np.asarray(draws.model_outputs)  # (x, y) of the model, drawn with the scenarios
    robustness = np.asarray(jax.vmap(problem.environments.spec.robustness)(draws.model_outputs))
    candidates = [i for i in np.argsort(-np.abs(x0s[:, 3]), kind="stable") if bool(np.asarray(draws.accepted)[i])
                  and not estimate.violating[i] and robustness[i] >= estimate.value]
    best, state = None, simulator.open()
    try:
        for i in candidates[:FIGURE6_TRIES]:
            scenario = {name: float(np.asarray(v)[i]) for name, v in draws.envs.params.items()}
            states = simulator.trace(state, x0s[i], _policy(problem), HORIZON, **scenario).states
            excursion = np.max(np.abs(states[:, 0]))
            if excursion < HALF_WIDTH_SPEC and (best is None or excursion > best[0]):
                best = (excursion, int(i), model[i], states)
    finally:
        state[0].close()
    if best is None or best[0] <= HALF_WIDTH_SPEC - estimate.value:
        return None
    return best[1], best[2], best[3]
