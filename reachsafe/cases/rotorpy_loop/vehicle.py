"""RotorPy's multirotor in vertical flight as a black-box system (PyPI ``rotorpy``, its ``Multirotor`` with its
own parameter sets), and closed-loop flight logs recorded from it.

The controller commands normalised collective thrust u in [0, 1]; every rotor gets omega_c = omega_max sqrt(u)
(thrust k_eta omega^2 per rotor, so u = 1 is full thrust). RotorPy integrates its full rigid-body model with
motor dynamics and rotor aerodynamics; in vertical flight what acts (its ``compute_body_wrench``) is thrust,
a first-order lag on rotor speed (``tau_m``), rotor drag -omega k_z v_z per rotor, parasitic drag
-c_Dz |v| v_z and gravity 9.81 m/s^2. The model's gain is k = n k_eta omega_max^2 / m.
"""

import dataclasses
import importlib

import numpy as np

from reachsafe.cases.quadrotor import protocols
from reachsafe.cases.quadrotor.protocols import Protocol
from reachsafe.errors import ReachsafeError
from reachsafe.identification.logs import FlightLog
from reachsafe.oracles import Simulator

PARAMETER_SETS = ("crazyflie", "crazyfliebrushless", "hummingbird")
GRAVITY = 9.81
DT = 0.01


def quad_params(name: str) -> dict:
    """RotorPy's parameter set ``name`` (``rotorpy.vehicles.<name>_params``)."""
    if name not in PARAMETER_SETS:
        raise ReachsafeError(f"unknown RotorPy parameter set {name!r}; choose one of {', '.join(PARAMETER_SETS)}")
    try:
        return importlib.import_module(f"rotorpy.vehicles.{name}_params").quad_params
    except ImportError:
        raise ReachsafeError("the RotorPy loop needs RotorPy: pip install -e '.[rotorpy]'") from None


@dataclasses.dataclass(frozen=True)
class VehicleConstants:
    """What RotorPy's parameters imply in vertical flight, for the model and for checking identification.

    Attributes: k (model gain, m/s^2 at u = 1), hover (u at hover), tau (rotor-speed time constant, s),
    rotor_drag (c of the rotor-drag form at full rotor speed, 1/s: n k_z omega_max / m), parasitic (c_Dz / m,
    1/m: the quadratic drag)."""

    k: float
    hover: float
    tau: float
    rotor_drag: float
    parasitic: float

    @classmethod
    def of(cls, params: dict) -> "VehicleConstants":
        n, m, w_max = params["num_rotors"], params["mass"], params["rotor_speed_max"]
        k = n * params["k_eta"] * w_max ** 2 / m
        return cls(k=k, hover=GRAVITY / k, tau=params["tau_m"], rotor_drag=n * params.get("k_z", 0.0) * w_max / m,
                   parasitic=params.get("c_Dz", 0.0) / m)


@dataclasses.dataclass(frozen=True)
class RotorPyVertical(Simulator):
    """RotorPy in vertical flight, one ``Multirotor`` per worker.

    ``run`` starts from x0 = (z, v_z) with the rotors at hover speed, or from (z, v_z, w) with the rotors at
    omega_max sqrt(w); the controller observes (z, v_z), or (z, v_z, w) with w = mean (omega / omega_max)^2
    (the thrust state, from the rotor speeds RotorPy reports) when x0 has three entries. Outputs z.
    """

    params: str = "crazyflie"
    dt: float = DT

    def __post_init__(self):
        quad_params(self.params)

    def open(self):
        from rotorpy.vehicles.multirotor import Multirotor
        return Multirotor(quad_params(self.params), control_abstraction="cmd_motor_speeds", aero=True)

    @property
    def constants(self) -> VehicleConstants:
        return VehicleConstants.of(quad_params(self.params))

    def start(self, vehicle, z, vz, w=None) -> dict:
        w_max = vehicle.rotor_speed_max
        thrust = self.constants.hover if w is None else float(np.clip(w, 0.0, 1.0))
        return {"x": np.array([0.0, 0.0, float(z)]), "v": np.array([0.0, 0.0, float(vz)]),
                "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3), "wind": np.zeros(3),
                "rotor_speeds": np.full(vehicle.num_rotors, w_max * np.sqrt(thrust))}

    def step(self, vehicle, state: dict, u: float, dt: float | None = None) -> dict:
        """RotorPy advanced by ``dt`` (default the system's step) under the thrust command u."""
        if not np.isfinite(u):
            raise ReachsafeError(f"the controller returned a non-finite thrust {u!r}")
        command = vehicle.rotor_speed_max * np.sqrt(np.clip(u, 0.0, 1.0))
        return vehicle.step(state, {"cmd_motor_speeds": np.full(vehicle.num_rotors, command)},
                            self.dt if dt is None else dt)

    @staticmethod
    def thrust_state(vehicle, state) -> float:
        return float(np.mean((state["rotor_speeds"] / vehicle.rotor_speed_max) ** 2))

    def run(self, vehicle, x0, policy, horizon, **scenario):
        x0 = np.asarray(x0, dtype=float)
        state = self.start(vehicle, x0[0], x0[1], x0[2] if len(x0) > 2 else None)
        out = [state["x"][2]]
        for t in range(horizon):
            observation = np.array([state["x"][2], state["v"][2]])
            if len(x0) > 2:
                observation = np.append(observation, self.thrust_state(vehicle, state))
            state = self.step(vehicle, state, float(np.asarray(policy(observation, t)).reshape(-1)[0]))
            out.append(state["x"][2])
        return np.array(out)[:, None]


def record_flights(params: str = "crazyflie", *, n_flights: int = 40, duration: float = 3.0,
                   noise=(0.003, 0.02), setpoints=(0.5, 2.5), seed: int = 0) -> FlightLog:
    """Closed-loop flight logs of RotorPy's vehicle: each flight tracks random altitude set points (a new one
    every 0.4 to 1 s) with a PD law on the *noisy measured* state around hover, plus a random
    piecewise-constant excitation of +-0.25 u_hover every 0.1 s; z and v_z are logged with white noise of std
    ``noise`` at 100 Hz, u as commanded (clipped to [0, 1]). Flights start at rest between the set points with
    the rotors settled on the first command (the log convention of ``reachsafe identify``)."""
    from rotorpy.vehicles.multirotor import Multirotor
    system = RotorPyVertical(params)
    vehicle = Multirotor(quad_params(params), control_abstraction="cmd_motor_speeds", aero=True)
    c = system.constants
    rng = np.random.default_rng(seed)
    steps = int(round(duration / DT))
    ids, ts, xs, us = [], [], [], []
    for flight in range(n_flights):
        state = system.start(vehicle, rng.uniform(*setpoints), 0.0)
        target, next_target = rng.uniform(*setpoints), rng.uniform(0.4, 1.0)
        settled = False
        excitation, x_log, u_log = 0.0, np.empty((steps, 2)), np.empty(steps)
        for step in range(steps):
            t = step * DT
            if t >= next_target:
                target, next_target = rng.uniform(*setpoints), t + rng.uniform(0.4, 1.0)
            if step % 10 == 0:
                excitation = rng.uniform(-0.25, 0.25) * c.hover
            z = state["x"][2] + noise[0] * rng.standard_normal()
            v = state["v"][2] + noise[1] * rng.standard_normal()
            u = float(np.clip(c.hover * (1 + 0.6 * (target - z) - 0.4 * v) + excitation, 0.0, 1.0))
            x_log[step], u_log[step] = (z, v), u
            if not settled:
                state, settled = system.start(vehicle, state["x"][2], state["v"][2], u), True
            state = system.step(vehicle, state, u)
        ids.append(flight)
        ts.append(np.arange(steps) * DT)
        xs.append(x_log)
        us.append(u_log[:, None])
    return FlightLog(tuple(ids), tuple(ts), tuple(xs), tuple(us), DT, ("z", "vz"), ("u",))


class Flying:
    """RotorPy's multirotor as a vehicle for ``protocols.record`` (and its wrappers, ``protocols.OnBattery``): the
    command u becomes omega_max sqrt(u) on every rotor, RotorPy is advanced by each logged step.

    ``rotor_noise``: where given, each rotor's speed is logged too (``w1``, ``w2``, ... in rad/s, as an rpm deck
    or an ESC's telemetry reports it), with white noise of that standard deviation as a fraction of full speed
    (drawn from its own generator, seeded by ``seed``, so the flights are those of a log without them)."""

    def __init__(self, params: str, rotor_noise: float | None = None, seed: int = 0):
        from rotorpy.vehicles.multirotor import Multirotor
        self.system = RotorPyVertical(params)
        self.vehicle = Multirotor(quad_params(params), control_abstraction="cmd_motor_speeds", aero=True)
        self.hover = self.system.constants.hover
        self.rotor_noise, self.rng = rotor_noise, np.random.default_rng([seed, 1])

    def start(self, z, vz, thrust=None) -> dict:
        return self.system.start(self.vehicle, z, vz, thrust)

    def advance(self, state: dict, u: float, dt: float) -> dict:
        return self.system.step(self.vehicle, state, u, dt)

    @staticmethod
    def measured(state: dict):
        return state["x"][2], state["v"][2]

    def logged(self, state: dict, u: float) -> dict:
        if self.rotor_noise is None:
            return {}
        noise = self.rotor_noise * self.vehicle.rotor_speed_max * self.rng.standard_normal(len(state["rotor_speeds"]))
        return {f"w{i + 1}": float(w) for i, w in enumerate(state["rotor_speeds"] + noise)}


def record(params: str, protocol: Protocol, seed: int = 0, rotor_noise: float | None = None) -> dict:
    """Long-format log columns (``trajectory``, ``t`` as logged, ``z``, ``vz``, ``u`` as commanded, clipped to
    [0, 1]; with ``rotor_noise``, each rotor's speed ``w1``... in rad/s, see ``Flying``) of RotorPy's vehicle
    flown under ``protocol`` (``protocols.record``): read them with ``reachsafe.identification.from_columns`` as
    any logger's output."""
    return protocols.record(Flying(params, rotor_noise, seed), protocol, seed)


def true_effects(constants: VehicleConstants) -> dict:
    """What RotorPy's source has in vertical flight, as catalog effects in their forms with their true values:
    a first-order lag on rotor speed (tau_m) and rotor drag (n k_z omega_max / m); for ``protocols.judge``."""
    return {"actuator_lag": ("rotor_speed", {"tau": constants.tau}),
            "linear_drag": ("rotor_drag", {"c": constants.rotor_drag})}
