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

from reachsafe.cases.quadrotor.near_hover import TILT_MAX
from reachsafe.cases.rotorpy_loop.vehicle import DT, VehicleConstants, quad_params
from reachsafe.errors import ReachsafeError
from reachsafe.identification.logs import FlightLog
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
    (tan(theta), tan(phi), u); the outputs are the positions (x, y, z). Where ``hidden`` says an axis of the
    model has a third state, the state of that axis is (p, v, w) in x0 and in what the controller observes: the
    tilt tangent towards +p of RotorPy's body z-axis (b3_x / b3_z, b3_y / b3_z), or the thrust state
    mean((omega / omega_max)^2) b3_z, the vertical thrust fraction the rotors give; a run starts level with the
    rotors at hover speed whatever x0 says of them.
    """

    params: str = "crazyflie"
    dt: float = DT
    hidden: tuple = (False, False, False)

    def __post_init__(self):
        quad_params(self.params)
        if len(self.hidden) != 3:
            raise ReachsafeError(f"hidden needs one flag per axis (x, y, z), got {self.hidden!r}")

    @property
    def constants(self) -> VehicleConstants:
        return VehicleConstants.of(quad_params(self.params))

    @property
    def horizontal_truths(self) -> dict:
        """What RotorPy's source implies along a horizontal axis near hover: the rotor drag -omega k_d v per
        rotor as c = n k_d omega_hover / m (1/s), and the attitude loop's slow time constant, 1 / the smaller
        root of s^2 + kd_att s + kp_att (s)."""
        p = quad_params(self.params)
        omega = p["rotor_speed_max"] * np.sqrt(self.constants.hover)
        slow = min(abs(np.roots([1.0, p.get("kd_att", 360.0), p.get("kp_att", 3000.0)])))
        return {"rotor_drag_horizontal": float(p["num_rotors"] * p.get("k_d", 0.0) * omega / p["mass"]),
                "attitude_time_constant": float(1.0 / slow)}

    @property
    def state_size(self) -> int:
        return 6 + sum(bool(h) for h in self.hidden)

    def open(self):
        from rotorpy.vehicles.multirotor import Multirotor
        return Multirotor(quad_params(self.params), control_abstraction="cmd_ctatt", aero=True)

    def start(self, vehicle, x0) -> dict:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (self.state_size,):
            raise ReachsafeError(f"a start in the room needs (x, v_x, y, v_y, z, v_z) with {sum(self.hidden)} hidden "
                                 f"states, {self.state_size} numbers, got shape {x0.shape}")
        axes = np.split(x0, np.cumsum([2 + bool(h) for h in self.hidden])[:-1])
        hover = vehicle.rotor_speed_max * np.sqrt(self.constants.hover)
        return {"x": np.array([a[0] for a in axes]), "v": np.array([a[1] for a in axes]),
                "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3), "wind": np.zeros(3),
                "rotor_speeds": np.full(vehicle.num_rotors, hover)}

    def command(self, vehicle, control) -> dict:
        """RotorPy's ``cmd_ctatt`` control for the model's command (w_theta, w_phi, u)."""
        w_theta, w_phi, u = (float(c) for c in np.asarray(control, dtype=float).reshape(-1)[:3])
        if not np.all(np.isfinite((w_theta, w_phi, u))):
            raise ReachsafeError(f"the controller returned a non-finite command {(w_theta, w_phi, u)!r}")
        thrust = vehicle.mass * self.constants.k * np.clip(u, 0.0, 1.0) * np.sqrt(1 + w_theta ** 2 + w_phi ** 2)
        return {"cmd_thrust": thrust, "cmd_q": attitude_command(w_theta, w_phi)}

    def observe(self, vehicle, state: dict) -> np.ndarray:
        """The model's state of RotorPy's vehicle (six states, and the hidden ones ``hidden`` asks for)."""
        from scipy.spatial.transform import Rotation
        b3 = Rotation.from_quat(state["q"]).as_matrix()[:, 2]
        extra = (b3[0] / b3[2], b3[1] / b3[2],
                 float(np.mean((state["rotor_speeds"] / vehicle.rotor_speed_max) ** 2)) * b3[2])
        return np.array([v for axis in range(3) for v in (state["x"][axis], state["v"][axis],
                                                          *((extra[axis],) if self.hidden[axis] else ()))])

    def run(self, vehicle, x0, policy, horizon, **scenario):
        state = self.start(vehicle, x0)
        out = [state["x"].copy()]
        for t in range(horizon):
            state = vehicle.step(state, self.command(vehicle, policy(self.observe(vehicle, state), t)), self.dt)
            out.append(state["x"].copy())
        return np.array(out)


def record_room_flights(params: str = "crazyflie", *, n_flights: int = 40, duration: float = 3.0,
                        noise=(0.003, 0.02), setpoints=(0.8, 3.2), seed: int = 0) -> dict:
    """Closed-loop flight logs of RotorPy's vehicle in the room, one ``FlightLog`` per axis.

    Each flight tracks random positions in ``setpoints``^3 (a new one every 0.5 to 1.2 s) with PD laws on the
    *noisy measured* state: the tilt tangent towards +p is 0.12 (p_target - p) - 0.15 v plus a random
    excitation of +-0.08 every 0.1 s (clipped to +-tan(TILT_MAX)), the thrust fraction is the vertical loop's
    law (``reachsafe.cases.rotorpy_loop.record_flights``). Positions and velocities are logged with white noise
    of std ``noise`` at 100 Hz; the inputs as commanded: for x the tilt tangent towards +x (tan(theta)), for y
    the one towards +y (-tan(phi)), for z the thrust fraction u. Flights start at rest, the attitude and the
    rotors settled on the first command (the log convention of ``reachsafe identify``).
    """
    system = RotorPyRoom(params)
    vehicle, c = system.open(), system.constants
    rng, steps, w_max = np.random.default_rng(seed), int(round(duration / DT)), float(np.tan(TILT_MAX))
    logged = {axis: ([], []) for axis in "xyz"}
    for _ in range(n_flights):
        start = np.zeros(6)
        start[0::2] = rng.uniform(*setpoints, 3)
        state = system.start(vehicle, start)
        target, next_target = rng.uniform(*setpoints, 3), rng.uniform(0.5, 1.2)
        excitation, xs, us = np.zeros(3), np.empty((steps, 6)), np.empty((steps, 3))
        for step in range(steps):
            t = step * DT
            if t >= next_target:
                target, next_target = rng.uniform(*setpoints, 3), t + rng.uniform(0.5, 1.2)
            if step % 10 == 0:
                excitation = np.append(rng.uniform(-0.08, 0.08, 2), rng.uniform(-0.25, 0.25) * c.hover)
            measured = system.observe(vehicle, state) + np.tile(noise, 3) * rng.standard_normal(6)
            p, v = measured[0::2], measured[1::2]
            towards = np.clip(0.12 * (target[:2] - p[:2]) - 0.15 * v[:2] + excitation[:2], -w_max, w_max)
            u = float(np.clip(c.hover * (1 + 0.6 * (target[2] - p[2]) - 0.4 * v[2]) + excitation[2], 0.0, 1.0))
            command = system.command(vehicle, (towards[0], -towards[1], u))
            xs[step], us[step] = measured, (towards[0], towards[1], u)
            if step == 0:  # settled on the first command
                state["q"] = command["cmd_q"]
                state["rotor_speeds"] = np.full(vehicle.num_rotors, np.sqrt(
                    command["cmd_thrust"] / (vehicle.num_rotors * vehicle.k_eta)))
            state = vehicle.step(state, command, DT)
        for k, axis in enumerate("xyz"):
            logged[axis][0].append(xs[:, 2 * k:2 * k + 2])
            logged[axis][1].append(us[:, k:k + 1])
    t = tuple(np.arange(steps) * DT for _ in range(n_flights))
    return {axis: FlightLog(tuple(range(n_flights)), t, tuple(xs), tuple(us), DT,
                            ("z", "vz") if axis == "z" else ("p", "v"), ("u",) if axis == "z" else ("w",))
            for axis, (xs, us) in logged.items()}
