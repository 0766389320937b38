"""Identification on recording protocols nobody tuned on: a seeded subset of the protocols
``experiments/protocols.py`` sweeps. Each protocol is drawn at random (excitation 5-50 % of hover, PD gains,
set-point changes, flights of 3-120 s cut to the sample budget, mid-flight starts with the rotors not settled,
clock jitter up to 2 %, lost samples, 50-500 Hz, commands clipped to [0, 1]), a RotorPy log of one of two
vehicles is recorded under it, and identified as ``reachsafe identify`` does. Nothing false may be named, and
from 15 % excitation exactly RotorPy's rotor-speed lag and rotor drag, within 10 % (``protocols.judge``).

The same holds for synthetic logs of each catalog effect (``protocols.CATALOG_TRUTHS``: the grey-box model itself
with one effect on), each under a protocol of its own.

The seed is not one the code was written or debugged on: the sweep's 160 was, and so was 4096, whose
protocol 4 (two flights of 4.2 s at 471 Hz) found that a short log gave one fit window (its sandwich
covariance singular, every pair of estimates "confounded") and that a screen merged the non-default forms of a
new effect before converging them (an asymmetric lag stood in for the rotor-speed lag)."""

import numpy as np
import pytest

from reachsafe.cases.quadrotor import VerticalFlight
from reachsafe.cases.quadrotor.protocols import CATALOG_TRUTHS, GreyBoxTruth, Protocol, draw_protocol, judge
from reachsafe.cases.quadrotor.protocols import record as record_truth
from reachsafe.cases.rotorpy_loop.vehicle import RotorPyVertical, quad_params, record, true_effects
from reachsafe.errors import ReachsafeError
from reachsafe.identification import from_columns, identify_log, summary

SEED = 8191
PROTOCOLS = [draw_protocol(np.random.default_rng([SEED, i]), samples=4000) for i in range(5)]


VEHICLES = ("crazyflie", "crazyfliebrushless")


@pytest.mark.parametrize("index", range(len(PROTOCOLS)))
def test_a_protocol_nobody_tuned_on_names_exactly_what_rotorpy_has(index):
    """Protocol i on vehicle i mod 2 (both vehicles under every protocol is the experiment's sweep). The rotors'
    speeds are logged too (a signal no effect reads: the fit of the states is that of a log without them), and the
    lag they show directly is RotorPy's, beside the lag the states show where those name one."""
    protocol, vehicle = PROTOCOLS[index], VEHICLES[index % 2]
    constants = RotorPyVertical(vehicle).constants
    model = VerticalFlight(k=constants.k, g=-9.81)
    columns = record(vehicle, protocol, seed=SEED + index, rotor_noise=0.01)
    columns["omega"] = sum(columns[f"w{i}"] for i in range(1, 5)) / 4 / quad_params(vehicle)["rotor_speed_max"]
    report, _ = identify_log(from_columns(columns, model, signals=("omega",)), model)
    verdict = judge(report.to_json(), true_effects(constants), protocol)
    assert verdict["verdict"] == "pass", (protocol, verdict)
    rotors = report.rotors
    assert rotors["form"] == "rotor_speed" and abs(rotors["tau"] / constants.tau - 1) < 0.05, rotors
    named = "actuator_lag" in [e["name"] for e in report.effects]
    assert ("the two agree" if named else "the fit of the states names no lag") in summary(report), summary(report)


CATALOG = list(CATALOG_TRUTHS.items())
CATALOG_PROTOCOLS = [draw_protocol(np.random.default_rng([SEED, 100 + j]), samples=4000) for j in range(len(CATALOG))]
SYNTHETIC = VerticalFlight(k=12.0, g=-9.81)


def identified(truth, protocol, seed):
    log = from_columns(record_truth(GreyBoxTruth(SYNTHETIC, truth), protocol, seed=seed), SYNTHETIC)
    return identify_log(log, SYNTHETIC)[0].to_json()


@pytest.mark.parametrize("index", range(len(CATALOG)), ids=[name for name, _ in CATALOG])
def test_synthetic_logs_of_each_catalog_effect_under_a_protocol_nobody_tuned_on(index):
    name, truth = CATALOG[index]
    protocol = truth.protocol(CATALOG_PROTOCOLS[index])
    verdict = judge(identified(truth.effects, protocol, SEED + index), truth.effects, protocol, truth.probes)
    assert verdict["verdict"] == "pass", (name, protocol, verdict)


def test_a_battery_sag_is_counted_in_time_in_flight_across_the_windows_of_a_long_flight():
    """Multiple shooting cuts these 20-s flights into windows of about 2.5 s: time in flight must go on from
    the flight's start in each (restarted at every window, a sag of 0.4 % a second is named as a gravity bias
    and a drag)."""
    truth = {"thrust_decay": (None, {"rate": 0.004})}
    protocol = Protocol(flights=2, duration=20.0, rate=100.0, jitter=0.01, excitation=0.2)
    report = identified(truth, protocol, 3)
    verdict = judge(report, truth, protocol)
    assert verdict["verdict"] == "pass", verdict
    assert abs(verdict["errors"]["thrust_decay"]) < 0.05


def test_a_synthetic_truth_refuses_a_parameter_or_form_its_effect_does_not_have():
    with pytest.raises(ReachsafeError, match="'tau_up'"):
        GreyBoxTruth(SYNTHETIC, {"actuator_lag": ("command", {"tau_up": 0.05})})
    with pytest.raises(ReachsafeError, match="'cubic'"):
        GreyBoxTruth(SYNTHETIC, {"linear_drag": ("cubic", {"c": 0.3})})


def test_the_detection_limit_separates_a_bias_the_data_name_from_one_they_cannot_resolve():
    """``detection_limits`` (the smallest size these data would name) agrees with selection itself: a gravity
    bias three times the limit of the same protocol's effect-free log is named, one a third of it is not, and
    the report says it was below the limit (so ``judge`` calls it reported, not missed)."""
    protocol = Protocol(flights=4, duration=3.0, rate=100.0, excitation=0.2)
    limit = identified({}, protocol, 5)["detection_limits"]["gravity_bias"]
    assert limit["param"] == "b" and 0 < limit["smallest"] < 0.1, limit
    strong = {"gravity_bias": (None, {"b": -3 * limit["smallest"]})}
    assert judge(identified(strong, protocol, 5), strong, protocol)["verdict"] == "pass"
    weak = {"gravity_bias": (None, {"b": -limit["smallest"] / 3})}
    report = identified(weak, protocol, 5)
    assert [e["name"] for e in report["effects"]] == []
    assert judge(report, weak, protocol)["verdict"] == "reported unresolved: gravity_bias (below its detection limit)"
    assert "the smallest sizes these data would name: " in summary(report)


def test_a_ground_effect_is_judged_at_the_heights_its_log_flew():
    """What a ground effect predicts is compared at 0.15-0.4 m moved into the report's ``state_range``: a fit
    (the sweep's protocol 3, its coefficients rounded) 11.5 % too high at 0.15 m, where its log never flew, and
    within 6.1 % from 0.2 m up passes on that log and fails on one that flew down to 0.1 m."""
    name, truth = "ground_effect", CATALOG_TRUTHS["ground_effect"]
    fitted = {"name": name, "coefficients": {"a": 1.21, "h": 0.048, "p": 1.84}}
    protocol = Protocol(flights=2, duration=10.0, rate=100.0, excitation=0.2)
    for lowest, verdict in ((0.2, "pass"), (0.1, "coefficient off by more than 10%")):
        report = {"effects": [fitted], "state_range": {"z": [lowest, 0.8], "vz": [-0.5, 0.5]}}
        judged = judge(report, truth.effects, protocol, truth.probes)
        assert judged["verdict"] == verdict, (lowest, judged)
    assert judged["errors"][name] == pytest.approx(0.1151, abs=1e-4)
