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

from reachsafe.errors import ReachsafeError
from reachsafe.identification.identify import SelectionSettings
from reachsafe.identification.logs import FlightLog
from reachsafe.oracles import Simulator

PARAMETER_SETS = ("crazyflie", "crazyfliebrushless", "hummingbird")
GRAVITY = 9.81
DT = 0.01
TRUE_EFFECTS = {"actuator_lag": ("rotor_speed", "tau", "tau"), "linear_drag": ("rotor_drag", "c", "rotor_drag")}
"""What RotorPy's source has in vertical flight, as catalog effects: name -> (form, coefficient, the
``VehicleConstants`` attribute that is its true value)."""
RESOLVED_EXCITATION = 0.15
"""Command excitation (fraction of hover) from which a log must resolve every true effect (``judge``)."""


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

    def step(self, vehicle, state: dict, u: float) -> dict:
        if not np.isfinite(u):
            raise ReachsafeError(f"the controller returned a non-finite thrust {u!r}")
        command = vehicle.rotor_speed_max * np.sqrt(np.clip(u, 0.0, 1.0))
        return vehicle.step(state, {"cmd_motor_speeds": np.full(vehicle.num_rotors, command)}, self.dt)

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


@dataclasses.dataclass(frozen=True)
class Protocol:
    """How flight logs are recorded: the experiment design and the logger, for logs on protocols that
    identification was not written on.

    Attributes:
        flights, duration: number of flights and seconds each.
        rate: logger and controller rate [Hz]; ``jitter``: relative clock jitter (each step uniform within
            +-jitter of 1 / rate, passed to RotorPy as the step); ``drop``: probability that the logger loses a
            sample (the vehicle flies on; the log has a gap).
        excitation: amplitude of the random piecewise-constant command excitation, as a fraction of the hover
            command, changed every ``excitation_period`` s.
        kp, kd: PD gains of the altitude controller, u = hover (1 + kp (z_ref - z) - kd v_z) + excitation, on
            the noisy measured state; the set point changes every ``setpoint_every`` s (a range) within
            ``setpoints`` [m].
        settled: True: the rotors start settled on the first command; False: at hover speed whatever the first
            command (a log that starts mid-flight).
        noise: std of the white noise on z [m] and v_z [m/s].
    """

    flights: int = 12
    duration: float = 2.0
    rate: float = 100.0
    jitter: float = 0.0
    drop: float = 0.0
    excitation: float = 0.25
    excitation_period: float = 0.1
    kp: float = 0.6
    kd: float = 0.4
    setpoint_every: tuple = (0.4, 1.0)
    setpoints: tuple = (0.5, 2.5)
    settled: bool = True
    noise: tuple = (0.003, 0.02)


def record(params: str, protocol: Protocol, seed: int = 0) -> dict:
    """Long-format log columns (``trajectory``, ``t`` as logged, ``z``, ``vz``, ``u`` as commanded, clipped to
    [0, 1]) of RotorPy's vehicle flown under ``protocol``: read them with
    ``reachsafe.identification.from_columns`` as any logger's output."""
    from rotorpy.vehicles.multirotor import Multirotor
    system = RotorPyVertical(params)
    vehicle = Multirotor(quad_params(params), control_abstraction="cmd_motor_speeds", aero=True)
    c, p = system.constants, protocol
    rng = np.random.default_rng(seed)
    steps = int(round(p.duration * p.rate))
    rows = {"trajectory": [], "t": [], "z": [], "vz": [], "u": []}
    for flight in range(p.flights):
        state = system.start(vehicle, rng.uniform(*p.setpoints), 0.0)
        target, next_target, next_excitation = rng.uniform(*p.setpoints), rng.uniform(*p.setpoint_every), 0.0
        excitation, t, first = 0.0, 0.0, True
        for _ in range(steps):
            if t >= next_target:
                target, next_target = rng.uniform(*p.setpoints), t + rng.uniform(*p.setpoint_every)
            if t >= next_excitation - 1e-12:
                excitation, next_excitation = rng.uniform(-1, 1) * p.excitation * c.hover, t + p.excitation_period
            z = state["x"][2] + p.noise[0] * rng.standard_normal()
            v = state["v"][2] + p.noise[1] * rng.standard_normal()
            u = float(np.clip(c.hover * (1 + p.kp * (target - z) - p.kd * v) + excitation, 0.0, 1.0))
            if rng.uniform() >= p.drop:
                for key, value in zip(rows, (flight, t, z, v, u)):
                    rows[key].append(value)
            if first and p.settled:
                state = system.start(vehicle, state["x"][2], state["v"][2], u)
            first = False
            dt = (1 + p.jitter * rng.uniform(-1, 1)) / p.rate
            command = vehicle.rotor_speed_max * np.sqrt(u)
            state = vehicle.step(state, {"cmd_motor_speeds": np.full(vehicle.num_rotors, command)}, dt)
            t += dt
    return {key: np.asarray(values, float) for key, values in rows.items()}


def draw_protocol(rng, samples: int = 4000) -> Protocol:
    """A recording protocol drawn at random over what real logs show (for tests and experiments on protocols
    nobody tuned on): excitation 5-50 % of hover, PD gains, set points changed every 0.3-3 s, flights of 3-120 s
    (shortened to fit ``samples`` logged samples in all, at least two flights), half of them starting
    mid-flight with the rotors not settled, clock jitter up to 2 %, up to 1 % of samples lost by the logger,
    50-500 Hz (log-uniform)."""
    rate = float(np.exp(rng.uniform(np.log(50.0), np.log(500.0))))
    seconds = samples / rate
    duration = float(min(rng.uniform(3.0, 120.0), max(3.0, seconds / 2)))
    return Protocol(flights=max(2, int(round(seconds / duration))), duration=duration, rate=rate,
                    jitter=float(rng.uniform(0.0, 0.02)), drop=float(rng.choice([0.0, rng.uniform(0.0, 0.01)])),
                    excitation=float(rng.uniform(0.05, 0.5)), excitation_period=float(rng.uniform(0.05, 0.3)),
                    kp=float(rng.uniform(0.3, 1.2)), kd=float(rng.uniform(0.2, 0.8)),
                    setpoint_every=(float(rng.uniform(0.3, 1.0)), float(rng.uniform(1.0, 3.0))),
                    settled=bool(rng.uniform() < 0.5), noise=(float(rng.uniform(0.001, 0.005)),
                                                             float(rng.uniform(0.01, 0.03))))


def judge(report: dict, constants: VehicleConstants, protocol: Protocol) -> dict:
    """An identification report of a RotorPy log against what RotorPy's source has (``TRUE_EFFECTS``):
    ``verdict`` "pass" when nothing false is named and, with excitation of at least ``RESOLVED_EXCITATION``,
    exactly the true effects are, coefficients within 10 %. An effect whose form the report says the data cannot
    resolve counts in its true form when that is one of the tied forms (its coefficient is then that form's).
    Returns the named effects (form, or the tied forms joined by " ~ "), relative coefficient errors and the
    verdict."""
    tie = report.get("settings", {}).get("form_evidence", SelectionSettings.form_evidence)

    def in_true_form(effect):
        form = TRUE_EFFECTS[effect["name"]][0]
        if effect.get("form") == form:
            return effect["coefficients"]
        tied = effect.get("other_forms", {}).get(form)
        if not effect.get("form_resolved", True) and tied and tied["bic_difference"] < tie:
            return tied["coefficients"]
        return None
    named = {e["name"]: e for e in report["effects"]}
    false = [n for n, e in named.items() if n not in TRUE_EFFECTS or in_true_form(e) is None]
    errors = {n: in_true_form(e)[TRUE_EFFECTS[n][1]] / getattr(constants, TRUE_EFFECTS[n][2]) - 1
              for n, e in named.items() if n not in false}
    if false:
        verdict = f"false: {', '.join(false)}"
    elif protocol.excitation >= RESOLVED_EXCITATION and set(named) != set(TRUE_EFFECTS):
        verdict = f"missing: {', '.join(sorted(set(TRUE_EFFECTS) - set(named)))}"
    elif any(abs(e) > 0.10 for e in errors.values()):
        verdict = "coefficient off by more than 10 %"
    else:
        verdict = "pass"
    forms = {n: e.get("form") if e.get("form_resolved", True) else " ~ ".join(
        [e["form"]] + [f for f, v in e["other_forms"].items() if v["bic_difference"] < tie])
        for n, e in named.items()}
    return {"named": forms, "errors": errors, "verdict": verdict}
