"""RotorPy's full multirotor in a room as a black-box system: the near-hover model's commands (the tangents of
pitch and roll, and the vertical thrust fraction) flown through RotorPy's collective-thrust-and-attitude
abstraction (``cmd_ctatt``), whose attitude loop is that of its SE3 controller with the same gains.

A command (w_theta, w_phi, u) asks for the body z-axis along (w_theta, -w_phi, 1), zero yaw, and the collective
thrust m k u sqrt(1 + w_theta^2 + w_phi^2), so the thrust's vertical part is the model's k u and its horizontal
parts k u w_theta and -k u w_phi: the model's g w_theta and -g w_phi at hover (k u = g) only. RotorPy adds what
the near-hover model leaves out: the attitude loop's lag, the rotors' first-order lag (``tau_m``), rotor drag
and translational lift (``aero=True``), and the rotors' speed limits.
"""

import dataclasses

import numpy as np

from reachsafe.cases.rotorpy_loop.vehicle import DT, VehicleConstants, quad_params
from reachsafe.errors import ReachsafeError
from reachsafe.oracles import Simulator


def attitude_command(w_theta: float, w_phi: float) -> np.ndarray:
    """The quaternion (x, y, z, w; RotorPy's order) of zero yaw whose body z-axis points along
    (w_theta, -w_phi, 1), built as RotorPy's SE3 controller builds its desired attitude."""
    from scipy.spatial.transform import Rotation
    b3 = np.array([w_theta, -w_phi, 1.0])
    b3 /= np.linalg.norm(b3)
    b2 = np.cross(b3, [1.0, 0.0, 0.0])
    b2 /= np.linalg.norm(b2)
    return Rotation.from_matrix(np.stack([np.cross(b2, b3), b2, b3]).T).as_quat()


@dataclasses.dataclass(frozen=True)
class RotorPyRoom(Simulator):
    """RotorPy's multirotor flying the near-hover model's commands, one ``Multirotor`` per worker.

    ``run`` starts from x0 = (x, v_x, y, v_y, z, v_z), level, at rest in rotation, rotors at hover speed; the
    controller observes the same six states of RotorPy's vehicle at each step and returns
    (tan(theta), tan(phi), u); the outputs are the positions (x, y, z).
    """

    params: str = "crazyflie"
    dt: float = DT

    def __post_init__(self):
        quad_params(self.params)

    @property
    def constants(self) -> VehicleConstants:
        return VehicleConstants.of(quad_params(self.params))

    def open(self):
        from rotorpy.vehicles.multirotor import Multirotor
        return Multirotor(quad_params(self.params), control_abstraction="cmd_ctatt", aero=True)

    def start(self, vehicle, x0) -> dict:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (6,):
            raise ReachsafeError(f"a start in the room needs (x, v_x, y, v_y, z, v_z), got shape {x0.shape}")
        hover = vehicle.rotor_speed_max * np.sqrt(self.constants.hover)
        return {"x": x0[0::2].copy(), "v": x0[1::2].copy(), "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3),
                "wind": np.zeros(3), "rotor_speeds": np.full(vehicle.num_rotors, hover)}

    def command(self, vehicle, control) -> dict:
        """RotorPy's ``cmd_ctatt`` control for the model's command (w_theta, w_phi, u)."""
        w_theta, w_phi, u = (float(c) for c in np.asarray(control, dtype=float).reshape(-1)[:3])
        if not np.all(np.isfinite((w_theta, w_phi, u))):
            raise ReachsafeError(f"the controller returned a non-finite command {(w_theta, w_phi, u)!r}")
        thrust = vehicle.mass * self.constants.k * np.clip(u, 0.0, 1.0) * np.sqrt(1 + w_theta ** 2 + w_phi ** 2)
        return {"cmd_thrust": thrust, "cmd_q": attitude_command(w_theta, w_phi)}

    @staticmethod
    def observe(state: dict) -> np.ndarray:
        return np.stack([state["x"], state["v"]], axis=1).reshape(-1)

    def run(self, vehicle, x0, policy, horizon, **scenario):
        state = self.start(vehicle, x0)
        out = [state["x"].copy()]
        for t in range(horizon):
            state = vehicle.step(state, self.command(vehicle, policy(self.observe(state), t)), self.dt)
            out.append(state["x"].copy())
        return np.array(out)
