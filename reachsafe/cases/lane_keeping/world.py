"""The lane-keeping world in pybullet (the system S of the paper's Section 7.2, where Webots plays this role).

A straight three-lane road along the world's +X axis, lanes 3 m wide, the ego lane centred on Y = 0: solid
edge lines at Y = +-4.5 m and dashed separators (3 m dashes, 6 m gaps) at Y = +-1.5 m, painted as thin white
boxes on dark asphalt. The ego car is pybullet's racecar at a scale of 4 (wheelbase 1.3 m, track 0.98 m,
wheel radius 0.2 m): rear-wheel drive by velocity-controlled motors with a force limit, Ackermann steering by
position-controlled hinges with a rate limit, and Bullet's wheel-ground contact with friction and slip. The
environment car is a box-bodied car (1.8 m x 1.1 m, 1.1 m tall) driven kinematically at v_max along the road
(it is only seen, never touched). A camera sits ahead of the ego car's bonnet (``Camera``).

Coordinates: the case's lateral x is -Y (positive to the right), y is X; heading theta is -yaw.
"""

import dataclasses
import functools
import math

import numpy as np

from reachsafe.errors import ReachsafeError, check_finite

from .model import LANE_WIDTH, V_MAX, WHEELBASE

SCALE = 4.0
WHEEL_RADIUS = 0.2
TRACK = 0.98
DRIVEN_WHEELS = (2, 3)
FREE_WHEELS = (5, 7)
STEERING = (4, 6)
"""Joint indices of racecar.urdf (left, right hinges)."""
MOTOR_FORCE = 40.0
STEER_RATE = 3.0
"""Steering actuator rate limit (rad/s)."""
DASH, GAP = 3.0, 6.0
MARKING_WIDTH = 0.15
ROAD_START, ROAD_END = -10.0, 60.0
ENV_CAR_HALF = (0.9, 0.55, 0.3)


@dataclasses.dataclass(frozen=True)
class Camera:
    """A forward camera fixed to the ego car: pose in the car frame (x forward, y left, z up, origin at the
    rear axle on the ground), pitch down, vertical field of view, resolution and frame rate.

    128 x 96 pixels at a 60 degree vertical field of view: a 15 cm marking is about 2 pixels wide 8 m ahead,
    and a frame costs about 3 ms in TinyRenderer (most of it filling the asphalt's pixels). Every ``period``
    control steps (4: 8.3 Hz, below the 33 Hz control rate) a new frame is taken and perception holds its
    estimate in between: at v_max the car moves 33 cm between frames, and a 10 degree heading error drifts
    6 cm sideways, small against the 0.5 m spec. Rendering is about half of a scenario's cost, so the rate
    and the resolution decide whether N = 2964 fits in 30 minutes (``experiments/benchmark.py``)."""

    width: int = 128
    height: int = 96
    fov_deg: float = 60.0
    forward: float = 1.9
    height_m: float = 1.2
    pitch_deg: float = 10.0
    period: int = 4

    def __post_init__(self):
        for name in ("width", "height", "period"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ReachsafeError(f"camera {name} must be a positive integer, got {value!r}")
        if not 1.0 < check_finite("camera field of view", self.fov_deg) < 170.0:
            raise ReachsafeError(f"camera field of view must lie in (1, 170) degrees, got {self.fov_deg!r}")
        if check_finite("camera height", self.height_m) <= 0:
            raise ReachsafeError(f"camera height must be positive, got {self.height_m!r}")

    @property
    def focal(self) -> float:
        """Focal length in pixels (square pixels)."""
        return (self.height / 2) / math.tan(math.radians(self.fov_deg) / 2)

    def axes(self):
        """Camera position and (forward, right, up) unit vectors in the car frame."""
        p = math.radians(self.pitch_deg)
        position = np.array([self.forward, 0.0, self.height_m])
        forward = np.array([math.cos(p), 0.0, -math.sin(p)])
        up = np.array([math.sin(p), 0.0, math.cos(p)])
        return position, forward, np.array([0.0, -1.0, 0.0]), up

    def project(self, points):
        """Pixel coordinates (u, v) of car-frame points (..., 3); NaN behind the camera."""
        position, forward, right, up = self.axes()
        rel = np.asarray(points, dtype=float) - position
        depth = rel @ forward
        depth = np.where(depth > 1e-6, depth, np.nan)
        # TinyRenderer's raster: a pixel's column index is the corner convention, rows are flipped from the
        # bottom (checked against rendered points, tests/test_lane_keeping.py)
        u = self.width / 2 + self.focal * (rel @ right) / depth
        v = self.height / 2 - self.focal * (rel @ up) / depth - 1.0
        return u, v


class World:
    """One pybullet connection holding the road, the ego car and the environment car. ``reset`` rebuilds
    the whole simulation for each scenario, so a scenario's trajectory does not depend on what ran before it
    in the same process."""

    def __init__(self, physics_substeps: int = 3, dt: float = 0.03):
        import pybullet_data

        self.p = _Client()
        self.p.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.substeps, self.dt = physics_substeps, dt

    def reset(self, x0: float, theta0: float, x_e: float, y_e: float) -> None:
        p = self.p
        p.resetSimulation()
        p.setGravity(0, 0, -9.81)
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt / self.substeps, numSubSteps=1)
        ground = p.createCollisionShape(p.GEOM_PLANE)
        asphalt = p.createVisualShape(p.GEOM_BOX, halfExtents=[(ROAD_END - ROAD_START) / 2, 25.0, 0.001],
                                      rgbaColor=[0.3, 0.3, 0.32, 1])
        p.createMultiBody(0, ground, asphalt, [(ROAD_START + ROAD_END) / 2, 0, -0.001])
        for y in (1.5 * LANE_WIDTH, -1.5 * LANE_WIDTH):
            self._marking(ROAD_START, ROAD_END - ROAD_START, y)
        for y in (0.5 * LANE_WIDTH, -0.5 * LANE_WIDTH):
            start = ROAD_START
            while start < ROAD_END:
                self._marking(start, DASH, y)
                start += DASH + GAP
        orientation = p.getQuaternionFromEuler([0, 0, -theta0])
        self.car = p.loadURDF("racecar/racecar.urdf", [0.0, -x0, 0.0], orientation, globalScaling=SCALE,
                              flags=p.URDF_IGNORE_VISUAL_SHAPES)
        for joint in (*FREE_WHEELS, *DRIVEN_WHEELS):
            p.setJointMotorControl2(self.car, joint, p.VELOCITY_CONTROL, targetVelocity=0, force=0)
        body = p.createVisualShape(p.GEOM_BOX, halfExtents=ENV_CAR_HALF, rgbaColor=[0.7, 0.1, 0.1, 1])
        cabin = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.5, 0.5, 0.25], rgbaColor=[0.2, 0.2, 0.25, 1])
        self.env_car = p.createMultiBody(
            0, -1, body, [y_e, -x_e, 0.55], linkMasses=[0], linkCollisionShapeIndices=[-1],
            linkVisualShapeIndices=[cabin], linkPositions=[[-0.2, 0, 0.55]], linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0], linkJointTypes=[p.JOINT_FIXED], linkJointAxis=[[0, 0, 1]])
        self.env_start = (x_e, y_e)
        self.speed_setpoint = 0.0
        for _ in range(10):  # settle the suspension-less car on its wheels before t = 0
            p.stepSimulation()
        p.resetBasePositionAndOrientation(self.car, [0.0, -x0, p.getBasePositionAndOrientation(self.car)[0][2]],
                                          orientation)
        p.resetBaseVelocity(self.car, [0, 0, 0], [0, 0, 0])

    def _marking(self, start: float, length: float, y: float) -> None:
        p = self.p
        shape = p.createVisualShape(p.GEOM_BOX, halfExtents=[length / 2, MARKING_WIDTH / 2, 0.001],
                                    rgbaColor=[0.95, 0.95, 0.95, 1])
        p.createMultiBody(baseMass=0, baseVisualShapeIndex=shape, basePosition=[start + length / 2, y, 0.001])

    def state(self) -> np.ndarray:
        """The ego car's true (x, y, v, theta): rear-axle position, speed along its heading, heading."""
        p = self.p
        position, orientation = p.getBasePositionAndOrientation(self.car)
        yaw = p.getEulerFromQuaternion(orientation)[2]
        velocity, _ = p.getBaseVelocity(self.car)
        speed = velocity[0] * math.cos(yaw) + velocity[1] * math.sin(yaw)
        return np.array([-position[1], position[0], speed, -yaw])

    def odometry(self) -> float:
        """Speed from the driven wheels' encoders (m/s)."""
        rates = [self.p.getJointState(self.car, j)[1] for j in DRIVEN_WHEELS]
        return float(np.mean(rates) * WHEEL_RADIUS)

    def apply(self, accel: float, steer: float, t: int) -> None:
        """One control period: the speed setpoint integrates the commanded acceleration (drive-by-wire), the
        motors track it within their force limit, the hinges follow the Ackermann angles of ``steer`` at the
        actuator's rate limit; the environment car moves on at v_max."""
        p = self.p
        self.speed_setpoint = float(np.clip(self.speed_setpoint + accel * self.dt, 0.0, 1.05 * V_MAX))
        for j in DRIVEN_WHEELS:
            p.setJointMotorControl2(self.car, j, p.VELOCITY_CONTROL, targetVelocity=self.speed_setpoint / WHEEL_RADIUS,
                                    force=MOTOR_FORCE)
        # the model's steering angle is the bicycle's; positive steers right (negative yaw), the hinges' +z left
        curvature = math.tan(-steer) / WHEELBASE
        left = math.atan(WHEELBASE * curvature / (1 - TRACK / 2 * curvature))
        right = math.atan(WHEELBASE * curvature / (1 + TRACK / 2 * curvature))
        for joint, angle in zip(STEERING, (left, right)):
            p.setJointMotorControl2(self.car, joint, p.POSITION_CONTROL, targetPosition=angle, force=50.0,
                                    maxVelocity=STEER_RATE)
        for _ in range(self.substeps):
            p.stepSimulation()
        x_e, y_e = self.env_start
        p.resetBasePositionAndOrientation(self.env_car, [y_e + V_MAX * (t + 1) * self.dt, -x_e, 0.55], [0, 0, 0, 1])

    def render(self, camera: Camera) -> np.ndarray:
        """The camera's RGB image (height, width, 3) uint8, rendered by TinyRenderer without shadows."""
        p = self.p
        position, orientation = p.getBasePositionAndOrientation(self.car)
        rotation = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        offset, forward, _, up = camera.axes()
        eye = np.array(position) + rotation @ offset
        view = p.computeViewMatrix(eye, eye + rotation @ forward, rotation @ up)
        projection = p.computeProjectionMatrixFOV(camera.fov_deg, camera.width / camera.height, 0.1, 80.0)
        image = p.getCameraImage(camera.width, camera.height, view, projection, shadow=0,
                                 renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK)[2]
        return np.reshape(np.asarray(image, dtype=np.uint8), (camera.height, camera.width, 4))[:, :, :3]

    def close(self) -> None:
        self.p.disconnect()


class _Client:
    """pybullet's functions bound to one DIRECT connection (as ``pybullet_utils.BulletClient``, whose
    destructor raises at interpreter exit when a worker's connection was never closed)."""

    def __init__(self):
        import pybullet
        self._pybullet = pybullet
        self.id = pybullet.connect(pybullet.DIRECT)

    def __getattr__(self, name):
        attribute = getattr(self._pybullet, name)
        if callable(attribute):
            return functools.partial(attribute, physicsClientId=self.id)
        return attribute
