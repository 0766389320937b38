"""The lane-keeping case study (paper, Section 7.2): a car with a camera, a lane detector and a compass in the
loop, in pybullet, against the kinematic bicycle model, with the cause of each failure named."""


from pathlib import Path

from reachsafe.errors import ReachsafeError, check_finite
from reachsafe.grids import load_grid
from reachsafe.levelset import SolverSettings
from reachsafe.plugins import CaseEntry

from .model import (DT, ENV_CAR_BOX, VIABILITY_GRID, X0_BOX, Bicycle, HybridLQR, LaneScenarios, TrajectorySets,
                    check_box, lane_spec)
from .perception import BaselineDetector, FixedDetector, marking_offsets
from .simulator import LaneSimulator
from .study import DEFAULT_SEED, WITNESS_FRAMES, lane_keeping_study, lane_problem
from .world import Camera

__all__ = ["BaselineDetector", "Bicycle", "Camera", "FixedDetector", "HybridLQR", "LaneScenarios", "LaneSimulator",
           "TrajectorySets", "lane_keeping_study", "lane_problem", "lane_spec", "marking_offsets"]


def frame_period(rate: float) -> int:
    """Control steps between camera frames for a frame rate in Hz (at most the control rate, 1 / T)."""
    rate = check_finite("camera frame rate", rate)
    if not 0 < rate <= 1 / DT + 1e-9:
        raise ReachsafeError(f"camera frame rate must lie in (0, {1 / DT:.1f}] Hz (the control rate), got {rate!r}")
    return max(1, round(1 / (rate * DT)))


def _arguments(parser):
    parser.add_argument("--frame-rate", type=float, default=1 / (4 * DT),
                        help="camera frames per second (default 8.33: every fourth control step)")
    parser.add_argument("--resolution", type=int, nargs=2, metavar=("WIDTH", "HEIGHT"), default=(128, 96),
                        help="camera resolution in pixels (default 128 96)")
    parser.add_argument("--x0-box", type=float, nargs=4, metavar=("X_LO", "THETA_LO", "X_HI", "THETA_HI"),
                        default=(*X0_BOX[0], *X0_BOX[1]), help="X0 over (x0 m, theta0 rad) (default the paper's)")
    parser.add_argument("--env-car-box", type=float, nargs=4, metavar=("DX_LO", "DY_LO", "DX_HI", "DY_HI"),
                        default=(*ENV_CAR_BOX[0], *ENV_CAR_BOX[1]),
                        help="the environment car's start relative to the ego car (default -2 6.25 2 8)")
    parser.add_argument("--grid", type=Path, help="grid file of the viability kernel over (x, theta, v) (default: "
                        "grids/lane_keeping_viability.toml)")
    parser.add_argument("--witness-frames", type=int, default=WITNESS_FRAMES,
                        help=f"witnesses replayed with their camera frames (default {WITNESS_FRAMES})")


def _build(args):
    try:
        import cv2  # noqa: F401
        import pybullet  # noqa: F401
    except ImportError as err:
        raise ReachsafeError(f"lane keeping needs pybullet and OpenCV ({err.name} is missing): "
                             "pip install -e '.[lane]'") from None
    width, height = args.resolution
    camera = Camera(width=width, height=height, period=frame_period(args.frame_rate))
    if args.witness_frames < 0:
        raise ReachsafeError(f"--witness-frames must be >= 0, got {args.witness_frames}")
    x0_box = check_box("X0", (args.x0_box[:2], args.x0_box[2:]))
    car_box = check_box("the environment car's box", (args.env_car_box[:2], args.env_car_box[2:]))
    grid = VIABILITY_GRID if args.grid is None else load_grid(args.grid)
    return lane_keeping_study(camera, x0_box=x0_box, car_box=car_box, viability_grid=grid,
                              solver=SolverSettings(args.accuracy), witness_frames=args.witness_frames)


def _summary(result) -> str:
    stages = result.stages
    b, f, v = stages["baseline"], stages["fixed"], stages["viability_kernel"]
    a, fa = result.areas, f["area"]
    return (f"lane keeping (N = {result.n_samples}): baseline detector d_b = {result['d_b']:.3f} m, "
            f"{b['safe']} safe / {b['violating']} violating / {b['model_unsafe']} model-unsafe "
            f"(paper: 2519 / 445, d_b = 0.34 m); {b['safe_but_stopped']} of the safe ones stopped (lane lost)\n"
            f"  causes: perception {b['cause']['perception']}, dynamics {b['cause']['dynamics']}; "
            f"d_b with ground-truth perception {stages['ground_truth_perception'].json['d_b']:.3f} m\n"
            f"  {stages['failure_rule'].json['sentence']}\n"
            f"  area of X0: E_spec(0) {a['E_spec_0']:.3f}, E_spec(d_b) {a['E_spec_d_b']:.3f}, viability kernel "
            f"{v['area_0']:.3f} -> {v['area_d_b']:.3f} at d_b\n"
            f"  fixed detector: d_b = {f['d_b']:.3f} m, {f['violating']} violating, {f['safe_but_stopped']} stopped, "
            f"E_spec(d_b) {fa['E_spec_d_b']:.3f}; "
            f"total {sum(result.timings.values()):.0f} s")


CASE = CaseEntry(name="lane-keeping", help="lane keeping with a camera in the loop, pybullet (Section 7.2)",
                 build=_build, add_arguments=_arguments, default_seed=DEFAULT_SEED, summary=_summary)
"""The case study, offered to the command line through the ``reachsafe.cases`` entry point."""
