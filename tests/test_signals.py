"""Effects driven by logged signals: a battery's voltage and the horizontal speed, hidden in logs recorded under
random protocols (from a vehicle integrated here, and from RotorPy on a battery), are found with their laws;
logs that carry the signals without their effects name none of them; the extended model's safe sets take a
signal as a disturbance over the range logged, or fixed at a value given, and say which."""

import json

import numpy as np
import pytest

from reachsafe import cli
from reachsafe.cases.quadrotor import VerticalFlight
from reachsafe.cases.quadrotor.protocols import RESOLVED_EXCITATION, TOLERANCE, OnBattery, draw_protocol, record
from reachsafe.cases.quadrotor.study import HORIZON, X0_HI, X0_LO, quadrotor_spec
from reachsafe.cases.rotorpy_loop.vehicle import Flying, RotorPyVertical, true_effects
from reachsafe.errors import ReachsafeError
from reachsafe.grids import GridSpec
from reachsafe.identification import (Fit, IdentificationReport, Identifier, TrajectoryData, from_columns, identify_log,
                                      read_logs)
from reachsafe.identification.dynamics import to_dynamics
from reachsafe.safe_sets import ModelSafeSets
from reachsafe.systems import DiscretizedSystem

G, K = 9.81, 20.0
MODEL = VerticalFlight(k=K, g=-G)


class Edgewise:
    """z'' = k u (1 + lift vh^2) - drag sqrt(vh^2 + v_z^2) v_z - g while flying edgewise at a horizontal speed vh
    that follows a new random target (0 to 1.5 m/s, every 1 to 3 s) through a 0.5-s first-order response;
    integrated here (RK4), not by the catalog's model; vh is logged."""

    hover = G / K

    def __init__(self, lift: float = 0.0, drag: float = 0.0, seed: int = 0):
        self.lift, self.drag, self.rng = lift, drag, np.random.default_rng(seed)
        self._speed = None

    def start(self, z, vz, thrust=None):
        if thrust is None or self._speed is None:  # a new flight (not the settling restart of its first step)
            self._speed = (float(self.rng.uniform(0.0, 1.5)), float(self.rng.uniform(0.0, 1.5)), 0.0)
        vh, target, _ = self._speed
        return np.array([z, vz, vh]), target, float(self.rng.uniform(1.0, 3.0)), 0.0

    def advance(self, state, u, dt):
        s, target, change, t = state
        if t >= change:
            target, change = float(self.rng.uniform(0.0, 1.5)), t + float(self.rng.uniform(1.0, 3.0))

        def f(x):
            z, vz, vh = x
            return np.array([vz, K * u * (1 + self.lift * vh ** 2) - self.drag * np.hypot(vh, vz) * vz - G,
                             (target - vh) / 0.5])
        k1 = f(s)
        k2 = f(s + dt / 2 * k1)
        k3 = f(s + dt / 2 * k2)
        k4 = f(s + dt * k3)
        return s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), target, change, t + dt

    @staticmethod
    def measured(state):
        return float(state[0][0]), float(state[0][1])

    @staticmethod
    def logged(state, u) -> dict:
        return {"vh": float(state[0][2])}


def excited(seed: int, samples: int = 3000):
    """A random protocol (``draw_protocol``) whose excitation resolves every true effect."""
    rng = np.random.default_rng(seed)
    while True:
        protocol = draw_protocol(rng, samples=samples)
        if protocol.excitation >= RESOLVED_EXCITATION:
            return protocol


def named(report) -> dict:
    return {e["name"]: e for e in report.effects}


@pytest.mark.parametrize("effect, vehicle, value", [
    ("translational_lift", dict(lift=0.05), 0.05), ("translational_drag", dict(drag=0.4), 0.4)])
def test_a_horizontal_speed_effect_is_found_where_it_is_hidden(effect, vehicle, value):
    log = from_columns(record(Edgewise(**vehicle, seed=3), excited(61), seed=5), MODEL, signals=("vh",))
    found = named(identify_log(log, MODEL)[0])
    assert set(found) == {effect}, found
    assert abs(found[effect]["coefficients"]["c"] / value - 1) <= TOLERANCE, found[effect]


def battery_log(exponent: float, seed: int):
    vehicle = OnBattery(Edgewise(seed=seed), exponent=exponent, seed=seed)
    return from_columns(record(vehicle, excited(70 + seed), seed=seed), MODEL, signals=("vbat", "vh"))


def test_a_log_with_its_signals_but_none_of_their_effects_names_none_of_them():
    """The battery sags and the vehicle flies edgewise, but neither changes its thrust or drag."""
    report, _ = identify_log(battery_log(exponent=0.0, seed=1), MODEL)
    assert named(report) == {} and not report.unexplained, report
    assert report.signals["vbat"]["read_by"] == [] and report.signals["vh"]["read_by"] == []


def battery_gain(effect: dict, reference: float, voltage):
    """The thrust multiplier a named battery_voltage effect predicts at ``voltage``."""
    ratio, c = np.asarray(voltage) / reference, effect["coefficients"]
    return ratio ** c["n"] if effect["form"] == "power" else 1 + c["a"] * (ratio - 1)


def test_a_battery_law_is_found_where_it_is_hidden_and_the_cli_says_how_its_safe_sets_take_it(tmp_path):
    """Thrust ~ (V / 3.9)^2 with V the pack's sagging voltage; against the log's median voltage that is the
    battery law and a thrust gain error. Through the command line, with the voltage held at a value given in
    the safe sets."""
    log = battery_log(exponent=2.0, seed=2)
    path = tmp_path / "battery.csv"
    log.write_csv(path)
    out = tmp_path / "out"
    assert cli.main(["identify", str(path), "--signal", "vbat=vbat", "--signal", "vh = vh", "--param", "g=-9.81",
                     "--param", "k=20", "--grid-points", "21", "--signal-at", "vbat=3.8", "--out", str(out),
                     "--quiet"]) == 0
    report = IdentificationReport.from_json(json.loads((out / "report.json").read_text()))
    found = named(report)
    assert "battery_voltage" in found and set(found) <= {"battery_voltage", "thrust_gain"}, found
    reference, (lo, hi) = report.signals["vbat"]["reference"], report.signals["vbat"]["range"]
    delta_k = found.get("thrust_gain", {"coefficients": {"delta_k": 0.0}})["coefficients"]["delta_k"]
    for voltage in np.linspace(lo, hi, 5):  # the thrust at each voltage logged, within 1 %
        fitted = (K + delta_k) / K * battery_gain(found["battery_voltage"], reference, voltage)
        assert fitted == pytest.approx((voltage / 3.9) ** 2, rel=0.01), voltage
    assert report.signals["vbat"]["in_safe_sets"] == {"value": 3.8, "source": "given"}
    assert report.safe_set_area["signals"] == {"vbat": {"value": 3.8}}


def test_rotorpy_on_a_battery_names_the_battery_law_besides_what_rotorpy_has():
    """RotorPy's crazyflie with its commands scaled by a sagging battery (rotor speed ~ voltage, so thrust ~ V^2
    through RotorPy's own rotor model): the lag and rotor drag RotorPy has, and the battery law."""
    constants = RotorPyVertical("crazyflie").constants
    model = VerticalFlight(k=constants.k, g=-G)
    log = from_columns(record(OnBattery(Flying("crazyflie"), seed=4), excited(7, samples=4000), seed=2), model,
                       signals=("vbat",))
    found = named(identify_log(log, model)[0])
    assert {"battery_voltage", "actuator_lag", "linear_drag"} <= set(found) <= {
        "battery_voltage", "actuator_lag", "linear_drag", "thrust_gain"}, found
    for name, (form, values) in true_effects(constants).items():
        assert found[name]["form"] == form
        for param, value in values.items():
            assert abs(found[name]["coefficients"][param] / value - 1) <= TOLERANCE, (name, found[name])
    battery = found["battery_voltage"]
    assert abs(battery["coefficients"]["n" if battery["form"] == "power" else "a"] / 2 - 1) <= TOLERANCE, battery


def _columns(T: int = 200):
    t = np.arange(T) * 0.01
    return {"t": t, "z": 1 + 0.1 * np.sin(t), "vz": 0.1 * np.cos(t), "u": np.full(T, 0.8)}


def battery_fit(n: float = 2.0):
    identifier = Identifier(MODEL, ("battery_voltage",), signals=("vbat",), references=(3.9,))
    theta = identifier._initial_theta()
    theta[identifier.slices[0]] = (0.0, n)
    return identifier, Fit(("battery_voltage",), theta, np.array([[1.0, 0.0, 0.8]]), 1.0, 1, 1,
                           forms={"battery_voltage": 1})


def test_a_signal_that_is_a_disturbance_gives_a_safe_set_inside_each_fixed_value_s():
    """E_spec(0) with the voltage a disturbance over [3.5, 4.1] V lies inside E_spec(0) at every voltage of the
    range held fixed (the controller cannot choose it), and is smaller than at the reference."""
    identifier, fit = battery_fit()
    grid = GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(31, 31), names=("z", "v_z"))

    def safe(signals):
        dynamics = to_dynamics(identifier, fit, signals=signals)
        system = DiscretizedSystem(dynamics, 0.01, output_dims=(0,), substeps=2)
        return dynamics, ModelSafeSets(system, grid, quadrotor_spec(HORIZON), HORIZON, (X0_LO, X0_HI)).safe_set(0.0)

    dynamics, disturbed = safe({"vbat": (3.5, 4.1)})
    assert dynamics.signals == {"vbat": {"range": [3.5, 4.1]}} and not dynamics.affine
    fixed = {v: safe({"vbat": v})[1] for v in (3.5, 3.9, 4.1)}
    for v, mask in fixed.items():
        assert not np.any(disturbed & ~mask), v
    assert disturbed.sum() < fixed[3.9].sum()


def test_signals_are_checked_where_they_enter(tmp_path):
    identifier, fit = battery_fit()
    with pytest.raises(ReachsafeError, match=r"read the logged signal\(s\) \['vbat'\]: give each a value"):
        to_dynamics(identifier, fit)
    with pytest.raises(ReachsafeError, match="signal 'vbat' needs a finite value or a range"):
        to_dynamics(identifier, fit, signals={"vbat": (4.1, 3.5)})
    with pytest.raises(ReachsafeError, match=r"reads the logged signal\(s\) \['vbat'\], which the log does not"):
        Identifier(MODEL, ("battery_voltage",))
    assert "battery_voltage" not in Identifier(MODEL).candidates  # a log without the signal: not a candidate
    flat = TrajectoryData.of(from_columns(_columns(), MODEL))
    with pytest.raises(ReachsafeError, match=r"the data carry 1 inputs per sample; .* the signals \['vbat'\]"):
        identifier.fit(flat, np.ones(2), ("battery_voltage",))
    rows = {**_columns(), "pm.vbat": 4 - np.arange(200) / 1000}
    rows["pm.vbat"][50] = np.nan
    path = tmp_path / "log.csv"

    def write():
        lines = [",".join(rows)] + [",".join(repr(float(v)) for v in row) for row in zip(*rows.values())]
        path.write_text("\n".join(lines))
    write()
    gapped = read_logs([path], MODEL, signals={"vbat": "`pm.vbat`"})  # a row without the signal is not used,
    assert gapped.reading["missing_values"] == 1 and len(gapped) == 2  # counted, and cuts its flight
    with pytest.raises(ReachsafeError, match="are the model's own columns"):
        read_logs([path], MODEL, signals={"u": "`pm.vbat`"})
    with pytest.raises(ReachsafeError, match=r"lacks column\(s\) \['vbatt'\]"):
        read_logs([path], MODEL, signals={"vbat": "vbatt"})
    rows["pm.vbat"][50] = 3.0
    write()
    log = read_logs([path], MODEL, signals={"vbat": "`pm.vbat` * 1"})
    assert log.signal_names == ("vbat",) and log.signals[0][50, 0] == 3.0
    assert log.signal_references == (pytest.approx(np.median(rows["pm.vbat"])),)
    assert cli.main(["identify", str(path), "--signal-at", "vbat=3.7", "--out", str(tmp_path / "o")]) == 2
