"""Hide an effect in closed-loop flight logs and require the tool to find it .

Coefficients and functional forms vary within physically sensible ranges, and the true forms are not the
catalog's: ground effect from rotor theory (Cheeseman-Bennett, 1 / (1 - (R / 4z)^2)) and from an exponential
fit; thrust decay linear and exponential in time; drags of different sizes. Tolerances: the catalog form is
fitted to a different true form, so coefficients are compared where the forms agree, through the quantity
each effect predicts (e.g. the extra thrust fraction at 0.2 m), within 15-25 %.
"""

import numpy as np
import pytest

from reachsafe.cases.quadrotor import VerticalFlight, synthesize_flights
from reachsafe.identification import identify_log

FLIGHTS = 32


def report_for(**truth):
    return identify_log(synthesize_flights(n_flights=FLIGHTS, seed=11, **truth), VerticalFlight(12.0), n_boot=3,
                        seed=0)[0]


def named(report):
    return [e["name"] for e in report["effects"]]


def coefficients(report, name):
    return next(e["coefficients"] for e in report["effects"] if e["name"] == name)


def assert_real_gain(report):
    assert report["gain"]["multi_step_rmse"] >= 0.5, report["gain"]


CASES = [
    ("thrust_gain", dict(thrust_factor=lambda z, t: 0.93 + 0 * z), lambda c: c["delta_k"] / 12, -0.07, 0.15),
    ("thrust_gain", dict(thrust_factor=lambda z, t: 1.05 + 0 * z), lambda c: c["delta_k"] / 12, 0.05, 0.15),
    ("gravity_bias", dict(extra_acceleration=lambda z, v, t: -0.35 + 0 * z), lambda c: c["b"], -0.35, 0.15),
    ("linear_drag", dict(extra_acceleration=lambda z, v, t: -0.3 * v), lambda c: c["c"], 0.3, 0.15),
    ("quadratic_drag", dict(extra_acceleration=lambda z, v, t: -0.1 * v * np.abs(v)), lambda c: c["c"], 0.1, 0.15),
    ("actuator_lag", dict(lag_tau=0.04), lambda c: c["tau"], 0.04, 0.15),
    ("actuator_lag", dict(lag_tau=0.1), lambda c: c["tau"], 0.1, 0.15),
    # battery sag of 1.5-2.5 % per second of a log (a few seconds cut from a longer flight)
    ("thrust_decay", dict(thrust_factor=lambda z, t: 1 - 0.025 * t), lambda c: c["rate"], 0.025, 0.15),
    ("thrust_decay", dict(thrust_factor=lambda z, t: np.exp(-0.015 * t)), lambda c: c["rate"], 0.015, 0.2),
    # ground effect shows only near the floor: these logs hover low (set points 0.1 to 0.8 m), R = 0.12 m
    ("ground_effect", dict(thrust_factor=lambda z, t: 1 / (1 - (0.12 / (4 * z)) ** 2), setpoints=(0.1, 0.8)),
     lambda c: c["a"] * (1 + 0.2 / c["h"]) ** -c["p"], 1 / (1 - (0.12 / 0.8) ** 2) - 1, 0.25),
    ("ground_effect", dict(thrust_factor=lambda z, t: 1 + 0.3 * np.exp(-z / 0.1), setpoints=(0.1, 0.8)),
     lambda c: c["a"] * (1 + 0.2 / c["h"]) ** -c["p"], 0.3 * np.exp(-2.0), 0.25),
]


@pytest.mark.parametrize("effect, truth, quantity, expected, rel", CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_hidden_effect_is_named_alone_with_its_size(effect, truth, quantity, expected, rel):
    report = report_for(**truth)
    assert named(report) == [effect]
    assert quantity(coefficients(report, effect)) == pytest.approx(expected, rel=rel)
    assert not report["unexplained"]
    assert_real_gain(report)


def test_two_hidden_effects_are_both_named():
    report = report_for(extra_acceleration=lambda z, v, t: -0.1 * v * np.abs(v), lag_tau=0.06)
    assert sorted(named(report)) == ["actuator_lag", "quadratic_drag"]
    assert_real_gain(report)


def test_no_hidden_effect_names_nothing_and_gains_nothing():
    report = report_for()
    assert named(report) == [] and not report["unexplained"]
    assert report["gain"]["multi_step_rmse"] == 0.0


def test_effect_outside_the_catalog_is_unexplained():
    report = report_for(extra_acceleration=lambda z, v, t: 0.5 * np.sin(2 * np.pi * 1.3 * t + 1.0))
    assert report["unexplained"]
