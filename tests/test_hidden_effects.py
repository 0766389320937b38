"""Hide an effect in closed-loop flight logs and require the tool to find it, and only it.

Every effect is hidden in two functional forms the catalog does not contain verbatim, within physically
sensible ranges: a thrust gain error that differs between flights (battery charge) and one from flying at a
high-altitude site (air density 93 % of the model's, falling with altitude); a gravity bias that differs
between flights (payloads) and a payload swinging on its line; linear drag with a soft saturation and one
that differs between flights (propeller guards or not); quadratic drag with
a Reynolds exponent of 2.2 and a smooth laminar-to-turbulent one; ground effect from rotor theory
(Cheeseman-Bennett, 1 / (1 - (R / 4z)^2)) and from an exponential fit; an actuator lag of two cascaded
stages and a transport delay plus a lag; thrust decay exponential and quadratic in time. Tolerances: the
catalog form is fitted to a different true form, so coefficients are compared where the forms agree,
through the quantity each effect predicts (e.g. the extra thrust fraction at 0.2 m), within 15-30 %. Where
the truth varies between flights or within one beyond what the noise hides, the effect must still be named
alone, and the report must also say that structure remains (``unexplained``); elsewhere it must not.
"""

import numpy as np
import pytest

from reachsafe.cases.quadrotor import VerticalFlight, synthesize_flights
from reachsafe.identification import identify_log

FLIGHTS = 32


def report_for(**truth):
    return identify_log(synthesize_flights(n_flights=FLIGHTS, seed=11, **truth), VerticalFlight(12.0),
                        seed=0)[0]


def named(report):
    return [e["name"] for e in report.effects]


def coefficients(report, name):
    return next({**e["coefficients"], "form": e.get("form"), "curve": e.get("curve")}
                for e in report.effects if e["name"] == name)


def assert_real_gain(report):
    assert report.gain["multi_step_rmse"] >= 0.5, report.gain


HOVER = 9.8 / 12
PAYLOADS = np.linspace(-0.38, -0.32, FLIGHTS)  # one per flight, mean -0.35 m/s^2
PHASES = np.linspace(0, 2 * np.pi, FLIGHTS, endpoint=False)  # a payload swinging on its line at 1.2 Hz
BATTERIES = np.linspace(0.90, 0.96, FLIGHTS)
DRAGS = np.linspace(0.25, 0.35, FLIGHTS)  # propeller guards on some flights, not others


def gain_at_hover(c, gain=0.93):
    """The thrust gain error at the truth's hover command, whichever form was fitted: read off the reported
    thrust curve where the form is not linear."""
    if c["curve"] is None:
        return c["delta_k"] / 12
    hover = 9.8 / (12 * gain)
    return np.interp(hover, c["curve"]["x"], c["curve"]["value"]) / (12 * hover) - 1


def at_hover(c):
    """A linear drag's coefficient at hover, whichever form was fitted (rotor drag: c at full rotor speed)."""
    return c["c"] * (np.sqrt(HOVER) if c["form"] == "rotor_drag" else 1.0)

CASES = [
    # batteries charged differently from flight to flight (gain 0.90 to 0.96); a thrust curve 0.95 u^1.1, which
    # near hover (u = 0.82) gives 0.95 * 0.82^0.1 = 0.931 of the model's thrust
    ("thrust_gain", dict(thrust_factor=lambda z, t: BATTERIES + 0 * z, leaves_structure=True),
     gain_at_hover, -0.07, 0.15),
    ("thrust_gain", dict(thrust_factor=lambda z, t: 0.93 * (1 - 1e-4 * z)), gain_at_hover, -0.07, 0.15),
    ("gravity_bias", dict(extra_acceleration=lambda z, v, t: PAYLOADS + 0 * z, leaves_structure=True),
     lambda c: c["b"], -0.35, 0.15),
    ("gravity_bias", dict(extra_acceleration=lambda z, v, t: -0.35 + 0.04 * np.sin(2 * np.pi * 1.2 * t + PHASES)),
     lambda c: c["b"], -0.35, 0.15),
    ("linear_drag", dict(extra_acceleration=lambda z, v, t: -0.3 * v / (1 + (v / 6) ** 2)), at_hover, 0.3, 0.15),
    ("linear_drag", dict(extra_acceleration=lambda z, v, t: -DRAGS * v, leaves_structure=True), at_hover, 0.3, 0.15),
    ("quadratic_drag", dict(extra_acceleration=lambda z, v, t: -0.1 * v * np.abs(v) ** 1.2), lambda c: c["c"],
     0.1 * 1.5 ** 0.2, 0.25),
    ("quadratic_drag", dict(extra_acceleration=lambda z, v, t: -0.1 * v * np.sqrt(v ** 2 + 0.3 ** 2)),
     lambda c: c["c"], 0.1, 0.2),
    # a 50 ms lag in two stages (second order), and 20 ms of transport delay ahead of a 30 ms lag
    ("actuator_lag", dict(lag_tau=0.05, lag_stages=2), lambda c: c["tau"], 0.05, 0.25),
    ("actuator_lag", dict(lag_tau=0.03, delay_steps=2), lambda c: c["tau"], 0.05, 0.3),
    # battery sag of 1.5-2.5 % per second of a log (a few seconds cut from a longer flight)
    ("thrust_decay", dict(thrust_factor=lambda z, t: np.exp(-0.015 * t)), lambda c: c["rate"], 0.015, 0.2),
    ("thrust_decay", dict(thrust_factor=lambda z, t: 1 - 0.01 * t - 0.004 * t ** 2, leaves_structure=True),
     lambda c: c["rate"], 0.01 + 0.004 * 2.25, 0.3),
    # ground effect shows only near the floor: these logs hover low (set points 0.1 to 0.8 m)
    ("ground_effect", dict(thrust_factor=lambda z, t: 1 + 0.3 * np.exp(-z / 0.1), setpoints=(0.1, 0.8)),
     lambda c: c["a"] * (1 + 0.2 / c["h"]) ** -c["p"], 0.3 * np.exp(-2.0), 0.25),
]


@pytest.mark.parametrize("effect, truth, quantity, expected, rel", CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_hidden_effect_is_named_alone_with_its_size(effect, truth, quantity, expected, rel):
    truth = dict(truth)
    leaves_structure = truth.pop("leaves_structure", False)  # the truth varies in a way no catalog form follows
    report = report_for(**truth)
    assert named(report) == [effect]
    assert quantity(coefficients(report, effect)) == pytest.approx(expected, rel=rel)
    assert report.unexplained == leaves_structure  # what one coefficient cannot follow is reported
    assert_real_gain(report)


def test_a_ground_effect_the_catalog_form_reaches_only_in_a_limit_is_not_named_from_a_half_finished_fit():
    """Rotor theory's ground effect 1 / (1 - (R / 4z)^2) (R = 0.12 m) is, at these heights, an inverse-square
    power law; the catalog form k u a (1 + z/h)^-p reaches it only as h -> 0 with a h^p fixed, so its fit
    crawls towards that limit and never converges inside the search box (300 more steps still gain hundreds
    of BIC units). Nothing is named from the half-finished fit, and the report says why. (A form with the
    amplitude at a reference height has the power law as a finite limit and names this law, but it also moves
    fits that screen a ground effect on other logs, where one catalog-sweep log then names a false gravity
    bias; the catalog keeps the form above.)"""
    report = report_for(thrust_factor=lambda z, t: 1 / (1 - (0.12 / (4 * z)) ** 2), setpoints=(0.1, 0.8))
    assert named(report) == [] and report.unexplained
    assert report.not_converged == [{"effects": ["ground_effect"], "status": "iteration limit"}]


def test_an_esc_that_spins_down_slower_is_the_asymmetric_lag():
    """A motor that spins up in 30 ms and down in 80 ms (an ESC without active braking): the lag is named in its
    asymmetric form with both time constants; a symmetric lag keeps the one-constant command form (the
    symmetric cases above, and this one with both constants equal)."""
    lag = coefficients(report_for(lag_tau=0.03, lag_tau_down=0.08), "actuator_lag")
    assert lag["form"] == "asymmetric"
    assert lag["tau"] == pytest.approx(0.03, rel=0.15) and lag["tau_down"] == pytest.approx(0.08, rel=0.15)
    assert coefficients(report_for(lag_tau=0.05, lag_tau_down=0.05), "actuator_lag")["form"] == "command"


def test_two_hidden_effects_are_both_named():
    report = report_for(extra_acceleration=lambda z, v, t: -0.1 * v * np.abs(v), lag_tau=0.06)
    assert sorted(named(report)) == ["actuator_lag", "quadratic_drag"]
    assert_real_gain(report)


def test_no_hidden_effect_names_nothing_and_gains_nothing():
    report = report_for()
    assert named(report) == [] and not report.unexplained
    assert report.gain["multi_step_rmse"] == 0.0


def test_effect_outside_the_catalog_is_unexplained_and_comes_with_its_leads():
    """A log with no other columns: the leads are functions of the model's own states and time."""
    report = report_for(extra_acceleration=lambda z, v, t: 0.5 * np.sin(2 * np.pi * 1.3 * t + 1.0))
    assert report.unexplained and report.leads
    assert all(lead["signal"].split("**")[0].split(" * ")[0] in ("z", "vz", "t") for lead in report.leads)


def test_correlated_estimates_the_data_fix_each_are_named_not_confounded():
    """Two named effects are confounded only where the data fix their combination and not each: with every pair
    of estimates counted as correlated (``confounded_correlation = 0``) a lag and a drag whose 95 % intervals are
    both narrow stay named; only when no interval is narrow enough (``confounded_spread = 0``) are they reported
    together and neither named. (A RotorPy log of the protocol sweep had its lag and rotor drag correlated
    +0.998, both within 0.5 % of RotorPy's values, and was reported as naming nothing.)"""
    log = synthesize_flights(n_flights=FLIGHTS, seed=11, extra_acceleration=lambda z, v, t: -0.1 * v * np.abs(v),
                             lag_tau=0.06)
    every_pair = identify_log(log, VerticalFlight(12.0), seed=0, confounded_correlation=0.0)[0]
    assert sorted(named(every_pair)) == ["actuator_lag", "quadratic_drag"] and every_pair.confounded == []
    strict = identify_log(log, VerticalFlight(12.0), seed=0, confounded_correlation=0.0, confounded_spread=0.0)[0]
    assert named(strict) == [] and [sorted(g["effects"]) for g in strict.confounded] == [
        ["actuator_lag", "quadratic_drag"]]
