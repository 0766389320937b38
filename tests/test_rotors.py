"""Logged rotor speeds: the lag from the thrust command to the measured rotor speed, fitted to it directly, is the
lag a reference integration put there (in each of its forms), and RotorPy's own rotor time constant under random
protocols nobody tuned on; bad rotor speeds are refused with the values named."""

import numpy as np
import pytest

from reachsafe.cases.quadrotor import VerticalFlight
from reachsafe.cases.quadrotor.protocols import draw_protocol
from reachsafe.cases.rotorpy_loop.vehicle import RotorPyVertical, quad_params, record
from reachsafe.errors import ReachsafeError
from reachsafe.identification import FlightLog, from_columns
from reachsafe.identification.rotors import rotor_lag

TRUTHS = {"command": {"tau": 0.04}, "rotor_speed": {"tau": 0.06}, "asymmetric": {"tau": 0.03, "tau_down": 0.09}}


def integrated(form: str, tau: float, tau_down: float | None = None, flights: int = 6, seed: int = 0,
               noise: float = 0.004) -> FlightLog:
    """Flights at 100 Hz with 10 % clock jitter under random command steps, the rotor speed integrated with RK4 in
    20 substeps per sample (not the fitter's exact solution), logged with white noise."""
    rng = np.random.default_rng(seed)
    ts, xs, us, speeds = [], [], [], []

    def rate(w, u):  # d/dt of the thrust state w = omega^2 (command forms) or of omega (rotor_speed)
        if form == "rotor_speed":
            return (np.sqrt(u) - w) / tau
        return (u - w) / (tau_down if form == "asymmetric" and u < w else tau)

    for _ in range(flights):
        n = 400
        t = np.concatenate([[0.0], np.cumsum(0.01 * (1 + 0.1 * rng.uniform(-1, 1, n - 1)))])
        u = np.clip(0.45 + 0.25 * np.repeat(rng.uniform(-1, 1, n // 8 + 1), 8)[:n], 0.02, 1.0)
        state = np.sqrt(u[0]) if form == "rotor_speed" else u[0]
        omega = np.empty(n)
        for k in range(n):
            omega[k] = state if form == "rotor_speed" else np.sqrt(state)
            if k + 1 < n:
                h = (t[k + 1] - t[k]) / 20
                for _ in range(20):
                    k1 = rate(state, u[k])
                    k2 = rate(state + h / 2 * k1, u[k])
                    k3 = rate(state + h / 2 * k2, u[k])
                    k4 = rate(state + h * k3, u[k])
                    state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ts.append(t)
        xs.append(np.zeros((n, 2)))
        us.append(u[:, None])
        speeds.append((omega + noise * rng.standard_normal(n))[:, None])
    return FlightLog(tuple(range(flights)), tuple(ts), tuple(xs), tuple(us), 0.01, ("z", "vz"), ("u",),
                     signal_names=("omega",), signals=tuple(speeds), signal_references=(0.6,))


@pytest.mark.parametrize("form", list(TRUTHS))
def test_each_form_of_the_lag_is_found_with_intervals_that_hold_its_values(form):
    truth = TRUTHS[form]
    found = rotor_lag(integrated(form, **truth), "omega")
    assert found["form"] == form and found["form_resolved"], found
    for name, value in truth.items():
        lo, hi = found["ci95"][name]
        assert lo <= value <= hi and abs(found[name] / value - 1) < 0.05, (name, found)
    assert abs(found["scale"] - 1) < 0.01 and found["rmse"] < 1.5 * 0.004 < found["instant_rmse"], found


SEED = 5303
PROTOCOLS = [draw_protocol(np.random.default_rng([SEED, i]), samples=3000) for i in range(4)]


@pytest.mark.parametrize("index", range(len(PROTOCOLS)))
def test_rotorpy_s_logged_rotor_speeds_give_its_rotor_time_constant_under_a_protocol_nobody_tuned_on(index):
    """Protocol i on vehicle i mod 2, each rotor's speed logged in rad/s with noise of 1 % of full speed, read as a
    logger's columns with the signal a user would write: their mean over the motors as a fraction of full speed."""
    vehicle = ("crazyflie", "crazyfliebrushless")[index % 2]
    constants = RotorPyVertical(vehicle).constants
    model = VerticalFlight(k=constants.k, g=-9.81)
    columns = record(vehicle, PROTOCOLS[index], seed=SEED + index, rotor_noise=0.01)
    columns["omega"] = sum(columns[f"w{i}"] for i in range(1, 5)) / 4 / quad_params(vehicle)["rotor_speed_max"]
    found = rotor_lag(from_columns(columns, model, signals=("omega",)), "omega")
    assert found["form"] == "rotor_speed", (PROTOCOLS[index], found)
    assert abs(found["tau"] / constants.tau - 1) < 0.05 and abs(found["scale"] - 1) < 0.01, (PROTOCOLS[index], found)


def test_rotor_speeds_that_are_no_fraction_of_full_speed_or_too_few_are_refused_with_the_values_named():
    log = integrated("command", 0.04, flights=2)
    in_rad_s = FlightLog(log.ids, log.t, log.x, log.u, log.dt, log.state_names, log.control_names,
                         signal_names=("omega",), signals=tuple(s * 2500 for s in log.signals), signal_references=(0,))
    with pytest.raises(ReachsafeError, match=r"'omega' must be finite and a fraction of full speed.*divide by the "
                                             r"rotors' full speed.*to 2\d{3}"):
        rotor_lag(in_rad_s, "omega")
    with pytest.raises(ReachsafeError, match="names no signal 'rpm'"):
        rotor_lag(log, "rpm")
    short = log.subset([0])
    short = FlightLog(short.ids, tuple(t[:15] for t in short.t), tuple(x[:15] for x in short.x),
                      tuple(u[:15] for u in short.u), log.dt, log.state_names, log.control_names,
                      signal_names=("omega",), signals=tuple(s[:15] for s in short.signals), signal_references=(0,))
    with pytest.raises(ReachsafeError, match="at least two 1-s blocks"):
        rotor_lag(short, "omega")
