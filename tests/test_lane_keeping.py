"""The lane-keeping case (paper, Section 7.2): perception accuracy on rendered frames, occlusion, the model
under the controller, determinism across workers, the command line and its bad input."""

import ast
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import check_report_in_browser

import reachsafe as rs
from reachsafe import cli
from reachsafe.errors import ReachsafeError
from reachsafe.cases.lane_keeping import (X0_BOX, BaselineDetector, Camera, FixedDetector, HybridLQR, LaneSimulator,
                                          TrajectorySets, lane_problem, lane_spec, marking_offsets)
from reachsafe.cases.lane_keeping.model import model_trajectories
from reachsafe.cases.lane_keeping.world import World
from reachsafe.executors import Workers
from reachsafe.metrics import estimate
from reachsafe.falsification import witness_points
from reachsafe.oracles import CallableOracle, Policy

COARSE_GRID = Path(__file__).parent.parent / "grids" / "lane_keeping_viability_coarse.toml"


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def test_rendered_points_land_where_the_camera_model_projects_them():
    """The intrinsics and pixel convention perception uses match TinyRenderer's raster (to half a pixel)."""
    import pybullet as pb
    camera = Camera()
    client = pb.connect(pb.DIRECT)
    try:
        position, forward, _, up = camera.axes()
        view = pb.computeViewMatrix(position, position + forward, up, physicsClientId=client)
        projection = pb.computeProjectionMatrixFOV(camera.fov_deg, camera.width / camera.height, 0.1, 80.0,
                                                   physicsClientId=client)
        for point in ((5.0, 2.0), (8.0, -1.0), (6.0, 0.0)):
            pb.resetSimulation(physicsClientId=client)
            ground = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[50, 50, 0.001], rgbaColor=[0.2, 0.2, 0.2, 1],
                                          physicsClientId=client)
            pb.createMultiBody(0, -1, ground, [0, 0, -0.001], physicsClientId=client)
            square = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.2, 0.2, 0.001], rgbaColor=[1, 1, 1, 1],
                                          physicsClientId=client)
            pb.createMultiBody(0, -1, square, [point[0], point[1], 0.001], physicsClientId=client)
            image = np.reshape(np.asarray(pb.getCameraImage(camera.width, camera.height, view, projection,
                                                            renderer=pb.ER_TINY_RENDERER, shadow=0,
                                                            physicsClientId=client)[2], dtype=np.uint8),
                               (camera.height, camera.width, 4))
            rows, cols = np.nonzero((image[..., 0] > 200) & (np.arange(camera.height) > camera.height / 2)[:, None])
            corners = [(point[0] + a, point[1] + b, 0.0) for a in (-0.2, 0.2) for b in (-0.2, 0.2)]
            u, v = camera.project(np.array(corners))
            assert abs(cols.mean() - u.mean()) < 0.75 and abs(rows.mean() - v.mean()) < 0.75
    finally:
        pb.disconnect(client)


def test_perception_accuracy_on_unoccluded_frames(world):
    """60 rendered frames, the car anywhere within 0.4 m of the lane centre, headed within 20 degrees, the
    other car out of sight. With the true heading both detectors read the offset within 2 cm (measured: below
    1.6 cm, a third of a bird's-eye cell); with a compass error delta the de-rotated markings slant, so the
    bound adds delta times the farthest cell's distance (16 m)."""
    rng = np.random.default_rng(3)
    camera = Camera()
    detectors = [BaselineDetector(camera), FixedDetector(camera)]
    for noise in (0.0, 0.005):
        for _ in range(30):
            x, theta = rng.uniform(-0.4, 0.4), rng.uniform(-0.35, 0.35)
            world.reset(x, theta, 3.0, 80.0)
            image = world.render(camera)
            truth = world.state()
            delta = noise * rng.standard_normal()
            for detector in detectors:
                detector.reset()
                detection = detector(image, truth[3] + delta)
                assert detection.detected
                assert abs(detection.offset - truth[0]) < 0.02 + 16.0 * abs(delta)


def test_environment_car_covering_a_marking_confuses_the_baseline_detector(world):
    """The car on the centre line, straight; the other car 7 m ahead on the right marking hides its near dash:
    the baseline takes the right lane's far edge for the ego lane's bound. Without the other car the same
    view is read correctly; the fixed detector reads it correctly with the car there."""
    camera = Camera()
    world.reset(0.0, 0.0, 1.3, 7.0)
    occluded = world.render(camera)
    world.reset(0.0, 0.0, 30.0, 7.0)
    free = world.render(camera)
    baseline, fixed = BaselineDetector(camera), FixedDetector(camera)
    wrong = baseline(occluded, 0.0)
    assert not wrong.detected or abs(wrong.offset) > 1.0
    assert abs(baseline(free, 0.0).offset) < 0.05
    assert abs(fixed(occluded, 0.0).offset) < 0.05


def test_large_heading_hides_the_far_marking_and_the_baseline_takes_the_wrong_lane(world):
    """The paper's failure: turned left by 40 degrees, the right marking leaves the view and the two nearest
    markings are both on the left; the fixed detector uses the lane width instead."""
    camera = Camera()
    theta = -math.radians(40)
    world.reset(0.0, theta, 30.0, 7.0)
    image = world.render(camera)
    assert np.all(marking_offsets(image, theta, BaselineDetector(camera).projection) < 0)
    assert BaselineDetector(camera)(image, theta).offset > 2.0
    assert abs(FixedDetector(camera)(image, theta).offset) < 0.05


def test_perception_sees_only_the_image_and_the_compass(world):
    """The detector takes (image, heading), holds no simulator, imports no simulator, and works on a frame
    after the simulation that rendered it is gone."""
    import inspect

    from reachsafe.cases.lane_keeping import perception
    tree = ast.parse(inspect.getsource(perception))
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {f"{n.module}:{a.name}" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
    assert not any("pybullet" in name for name in imported)
    assert imported & {"world:World", "simulator:LaneSimulator"} == set()
    assert list(inspect.signature(BaselineDetector.__call__).parameters) == ["self", "image", "heading"]
    camera = Camera()
    other = World()
    other.reset(0.2, 0.1, 3.0, 80.0)
    image = other.render(camera)
    other.close()
    assert abs(BaselineDetector(camera)(image, 0.1).offset - 0.2) < 0.05


def test_model_under_the_controller_stays_in_the_lane():
    """From the lane centre (any heading within 20 degrees) the model stays in |x| <= 0.5 and converges; the
    controller's E_spec(0) is most of X0 and shrinks as d grows."""
    problem = lane_problem()
    x0s = np.array([[0.0, 0, 0, th] for th in np.radians([-20, -10, 0, 10, 20])])
    states = model_trajectories(problem.model, problem.scheme, x0s)
    assert np.all(np.abs(states[:, :, 0]) < 0.5) and np.all(np.abs(states[:, -1, 0]) < 0.02)
    assert np.allclose(states[2, :, 0], 0.0) and np.all(states[:, -1, 2] > 2.7)
    sets = TrajectorySets(problem.model, problem.scheme, lane_spec(), points=21)
    areas = sets.area_curve([0.0, 0.1, 0.3, 0.5])
    assert isinstance(sets, rs.safe_sets.SafeSets) and sets.area(0.3) == areas[2]
    # at d = 0.5 the contracted lane is the centre line: only the node x0 = 0, theta0 = 0 stays exactly on it
    assert areas[0] > 0.9 and np.all(np.diff(areas) <= 0) and areas[-1] == pytest.approx(1 / 21 ** 2)


def test_controller_modes_follow_the_paper():
    scheme = HybridLQR.make()
    params = np.zeros(0)
    accelerate = scheme.control(params, np.array([0.1, 0, 1.0, 0.0, 1.0]), 0, 0.0)
    hold = scheme.control(params, np.array([0.1, 0, 2.8, 0.0, 1.0]), 0, 0.0)
    brake = scheme.control(params, np.array([0.1, 0, 1.0, 0.0, 0.0]), 0, 0.0)
    stopped = scheme.control(params, np.array([0.1, 0, 0.0, 0.3, 0.0]), 0, 0.0)
    assert accelerate[0] > 0 and hold[0] == 0 and brake[0] < 0 and stopped[0] == 0
    assert accelerate[1] < 0 and brake[1] == 0 and stopped[1] == 0  # steer back left; lane lost: no offset
    assert np.array_equal(scheme.control(params, np.array([0.1, 0, 1.0, 0.0]), 0, 0.0), accelerate)


def test_same_seed_same_distances_with_one_and_two_workers():
    problem = lane_problem()
    system = LaneSimulator("baseline")
    inline = estimate(problem, system, size=3, seed=8)
    workers = Workers.processes(2)
    try:
        parallel = estimate(problem, CallableOracle(system, executor=workers), size=3, seed=8)
    finally:
        workers.close()
    assert inline.system_violations == 2  # seed 8: two of the three scenarios leave the lane
    assert np.array_equal(inline.distances, parallel.distances) and np.count_nonzero(inline.distances) == 2
    assert inline.system_violations == parallel.system_violations


def test_falsification_searches_the_lane_scenarios_from_a_witness():
    """The scenarios declare a search space (x0, theta0, the car's offset; one controller): the search starts
    from SPEC's witness and can only match or beat it; what it finds is a scenario of the distribution's box."""
    problem = lane_problem()
    envs = problem.environments
    z = np.random.default_rng(0).uniform(size=(5, 4))
    assert np.allclose([np.asarray(envs.unit(envs.at(jnp.asarray(p)))) for p in z], z, atol=1e-12)
    system = LaneSimulator("baseline")
    d_b = estimate(problem, system, size=3, seed=8)
    found = rs.falsify(problem, system, budget=6, seed=1, starts=witness_points(problem, d_b, 1))
    assert 0 < found.executions <= 6 and found.violations >= 1
    assert found.value >= d_b.witnesses[0].distance - 1e-9 and found.best.distance == found.value
    lo, hi = np.array(X0_BOX)
    x0, theta0 = found.best.x0[0], found.best.x0[3]
    assert lo[0] <= x0 <= hi[0] and lo[1] <= theta0 <= hi[1] and set(found.best.scenario) == {"x_e", "y_e"}


def test_simulator_refuses_a_controller_output_of_the_wrong_shape():
    simulator = LaneSimulator("ground-truth")
    state = simulator.open()
    try:
        with pytest.raises(ReachsafeError, match="expected two finite numbers"):
            simulator.run(state, np.zeros(4), lambda obs, t: np.array([np.nan, 0.0]), 5, x_e=1.0, y_e=7.0)
        y = simulator.run(state, np.zeros(4), Policy(HybridLQR.make(), np.zeros(0), 0.0), 5, x_e=1.0, y_e=7.0)
        assert y.shape == (6, 2) and np.all(np.isfinite(y))
    finally:
        state[0].close()


def test_cli_small_run_writes_results(tmp_path, capsys):
    out = tmp_path / "lane"
    code = cli.main(["lane-keeping", "--samples", "4", "--seed", "8", "--out", str(out), "--grid", str(COARSE_GRID),
                     "--witness-frames", "1", "--quiet", "--falsify", "4"])
    assert code == 0
    r = json.loads((out / "results.json").read_text())
    for key in ("n_samples", "eps", "beta", "d_b", "baseline", "ground_truth_perception", "area", "viability_kernel",
                "fixed", "witnesses", "witness_frames", "timings", "failure_rule", "references"):
        assert key in r, key
    # recounted from the system outputs the run stored (its checkpoints), by the spec, not from the counts' sums
    spec = lane_spec()

    def records(name):
        lines = [json.loads(line) for line in (out / "checkpoint" / f"{name}.jsonl").read_text().splitlines()[1:]]
        return {r["index"]: r["outputs"] is None or not bool(spec.satisfied(np.asarray(r["outputs"]))) for r in lines}
    baseline, truth = records("d_b"), records("spec_ground_truth")
    violating = {i for i, v in baseline.items() if v}
    b = r["baseline"]
    assert r["n_samples"] == 4 and b["violating"] == len(violating) == 2  # seed 8: samples 0 and 1 leave the lane
    assert b["safe"] == len(baseline) - len(violating) and b["model_unsafe"] == 4 - len(baseline)
    assert b["cause"] == {"perception": len({i for i in violating if not truth.get(i)}),
                          "dynamics": len({i for i in violating if truth.get(i)})}
    assert r["ground_truth_perception"]["violating"] == len({i for i in violating if truth.get(i)})
    assert set(r["area"]) == {"E_spec_0", "E_spec_d_b", "E_spec_d_f"}
    assert r["falsification"]["executions"] <= 4 and r["d_f"] >= 0  # the search over the lane scenarios
    assert r["area"]["E_spec_d_f"] <= r["area"]["E_spec_d_b"] <= r["area"]["E_spec_0"]
    assert r["viability_kernel"]["area_d_b"] <= r["viability_kernel"]["area_0"]
    assert {"d_b", "safe", "violating", "area"} <= set(r["fixed"])
    assert len(r["witnesses"]) == 2 and len(r["witness_frames"]["witnesses"]) == 1  # --witness-frames 1
    for w in r["witness_frames"]["witnesses"]:
        assert {"index", "x0", "theta0", "x_e", "y_e", "distance", "violation_time", "cause", "frame"} <= set(w)
        assert w["index"] in violating and w["cause"] == ("dynamics" if truth.get(w["index"]) else "perception")
        assert (out / w["frame"]).is_file()
    assert (out / "figure.png").is_file()
    assert set(r["timings"]) >= {"spec_d_b", "ground_truth_perception", "fixed", "viability_kernel", "witness_frames"}
    figures = [p for p in out.glob("*.png") if p.name != "report-screenshot.png"]
    seen = check_report_in_browser(out)  # the replayed witness's card shows its camera frame: one image more
    assert len(seen["cards"]) == 2 and len(seen["images"]) == len(figures) + 1


@pytest.mark.parametrize("args, message", [
    (["--samples", "0"], "number of samples"),
    (["--x0-box", "0.2", "-0.5", "-0.2", "0.5"], "X0 is empty or inverted"),
    (["--env-car-box", "-2", "8", "2", "8"], "empty or inverted"),
    (["--frame-rate", "0"], "frame rate"),
    (["--frame-rate", "-5"], "frame rate"),
    (["--resolution", "0", "96"], "camera width"),
])
def test_bad_input_gets_one_clear_error(tmp_path, capsys, args, message):
    code = cli.main(["lane-keeping", "--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o" / "results.json").exists()
