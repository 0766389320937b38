"""The system S as a black-box simulator: the pybullet car with its camera, lane detector and compass in the
loop, run per worker by the study pipeline's executors.

Each control step (T = 0.03 s) the controller receives the perceived state (x_hat, y_hat, v, theta_hat, lane):
x_hat and the ``lane`` flag from the detector on the latest camera frame (a new frame every
``camera.period`` steps, held in between), theta_hat from the compass (true heading plus Gaussian noise),
v and y_hat from the wheel encoders. ``perception="ground-truth"`` bypasses the camera: x_hat is the true
lateral offset at the same frame times (the compass stays), which separates what perception costs from
what the dynamics (slip, actuators) cost.
"""

import dataclasses
import hashlib
import time

import numpy as np

from reachsafe.errors import ReachsafeError, check_finite
from reachsafe.oracles import Simulator

from .perception import DETECTORS, Detection
from .world import Camera, World

PERCEPTION = ("baseline", "fixed", "ground-truth")
COMPASS_NOISE = 0.005
"""Compass noise (rad, standard deviation): 0.3 degrees."""
STAGES = ("physics", "rendering", "perception", "controller")


@dataclasses.dataclass
class Trace:
    """One closed-loop execution in detail: true states (H+1, 4), the controller's observations (H, 5), and
    the camera frames with their detections (``frames`` only when asked for)."""

    states: np.ndarray
    observations: np.ndarray
    frame_times: list
    detections: list
    frames: list
    seconds: dict


@dataclasses.dataclass(frozen=True)
class LaneSimulator(Simulator):
    """The car in pybullet with perception in the loop (see the module's docstring).

    Parameters
    ----------
    perception
        "baseline" (the paper's simple detector), "fixed" (the corrected one) or "ground-truth".
    camera
        the camera (resolution, field of view, pose, frame period in control steps).
    physics_substeps
        Bullet steps per control step (3: 100 Hz, the rate of pybullet's own racecar
        environment; the lateral trajectory moves by at most 4.5 cm against 533 Hz, 2-3 cm at 133-267 Hz,
        the contact solver's step-size sensitivity, far below the 0.5 m spec; ``experiments/benchmark.py``).
    compass_noise
        standard deviation of the compass (rad).
    """

    perception: str = "baseline"
    camera: Camera = Camera()
    physics_substeps: int = 3
    compass_noise: float = COMPASS_NOISE

    def __post_init__(self):
        if self.perception not in PERCEPTION:
            raise ReachsafeError(f"unknown perception {self.perception!r}; choose one of {', '.join(PERCEPTION)}")
        if isinstance(self.physics_substeps, bool) or not isinstance(self.physics_substeps, int) \
                or self.physics_substeps < 1:
            raise ReachsafeError(f"physics substeps must be a positive integer, got {self.physics_substeps!r}")
        if check_finite("compass noise", self.compass_noise) < 0:
            raise ReachsafeError(f"compass noise must be >= 0, got {self.compass_noise!r}")

    def open(self):
        world = World(self.physics_substeps)
        detector = None if self.perception == "ground-truth" else DETECTORS[self.perception](self.camera)
        return world, detector

    def run(self, state, x0, policy, horizon, **scenario):
        return self.trace(state, x0, policy, horizon, **scenario).states[:, :2]

    def trace(self, state, x0, policy, horizon, *, x_e, y_e, keep_frames: bool = False) -> Trace:
        """Run one scenario from the model state ``x0`` (x, y, v, theta; y0 = v0 = 0) with the environment car
        starting at (x_e, y_e)."""
        world, detector = state
        x0 = np.asarray(x0, dtype=float)
        x_e, y_e = float(x_e), float(y_e)
        seconds = dict.fromkeys(STAGES, 0.0)
        clock = time.perf_counter()
        world.reset(x0[0], x0[3], x_e, y_e)
        if detector is not None:
            detector.reset()
        rng = np.random.default_rng(_scenario_seed(x0, x_e, y_e))
        states, observations = [world.state()], []
        frame_times, detections, frames = [], [], []
        detection, distance = None, 0.0
        seconds["physics"] += time.perf_counter() - clock
        for t in range(horizon):
            clock = time.perf_counter()
            true = states[-1]
            heading = true[3] + self.compass_noise * rng.standard_normal()
            speed = world.odometry()
            if t % self.camera.period == 0:
                if detector is None:
                    detection = Detection(float(true[0]), True, ())
                else:
                    image = world.render(self.camera)
                    now = time.perf_counter()
                    seconds["rendering"] += now - clock
                    clock = now
                    detection = detector(image, heading)
                    if keep_frames:
                        frames.append(image)
                frame_times.append(t)
                detections.append(detection)
            now = time.perf_counter()
            seconds["perception"] += now - clock
            observation = np.array([detection.offset, distance, speed, heading, float(detection.detected)])
            u = np.asarray(policy(observation, t), dtype=float)
            clock = time.perf_counter()
            seconds["controller"] += clock - now
            if u.shape != (2,) or not np.all(np.isfinite(u)):
                raise ReachsafeError(f"the controller returned {u!r} at step {t}; expected two finite numbers")
            world.apply(u[0], u[1], t)
            distance += speed * world.dt
            observations.append(observation)
            states.append(world.state())
            seconds["physics"] += time.perf_counter() - clock
        return Trace(np.array(states), np.array(observations), frame_times, detections, frames, seconds)


def _scenario_seed(x0, x_e, y_e) -> int:
    """The compass noise's seed, from the scenario itself: the same on every worker and every path."""
    data = np.concatenate([np.asarray(x0, dtype=float), [x_e, y_e]]).tobytes()
    return int.from_bytes(hashlib.sha256(data).digest()[:8], "little")
