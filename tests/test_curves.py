"""Thrust curves judged as curves: a known thrust-stand curve and a propeller map linear and quadratic in rotor
speed (behind a rotor-speed lag), recorded under random protocols, are found with their bands; a curve flat to
the data is not named for its shape; a law through a physical limit is not named."""

import json
from pathlib import Path

import numpy as np
import pytest

from reachsafe.cases.quadrotor import greybox
from reachsafe.cases.quadrotor.greybox import VerticalFlight
from reachsafe.cases.quadrotor.protocols import RESOLVED_EXCITATION, draw_protocol, record
from reachsafe.identification import IdentificationReport, from_columns, identify_log, summary
from reachsafe.identification.selector import unresolved_law
from reachsafe.identification.curves import Curve

G = 9.81
MASS_G = 34.0
"""A Crazyflie's mass [g]; its thrust stand: thrust = 33.1 u^2 + 18.9 u grams in the mean PWM fraction u."""


def stand_acceleration(u):
    return G * (33.1 * u ** 2 + 18.9 * u) / MASS_G


class ThrustStandVehicle:
    """z'' = a(u) - g with the thrust stand's curve a(u), integrated here (RK4), not by the catalog's model."""

    hover = G / 12.0  # what the controller believes: the user's model, k = 12

    def start(self, z, vz, thrust=None):
        return np.array([z, vz], float)

    def advance(self, state, u, dt):
        def f(s):
            return np.array([s[1], stand_acceleration(u) - G])
        k1 = f(state)
        k2 = f(state + dt / 2 * k1)
        k3 = f(state + dt / 2 * k2)
        k4 = f(state + dt * k3)
        return state + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    @staticmethod
    def measured(state):
        return float(state[0]), float(state[1])


def excited_protocols(count: int, seed: int = 40) -> list:
    """Random protocols whose command excitation is at least ``RESOLVED_EXCITATION``."""
    rng, found = np.random.default_rng(seed), []
    while len(found) < count:
        p = draw_protocol(rng, samples=3000)
        if p.excitation >= RESOLVED_EXCITATION:
            found.append(p)
    return found


@pytest.mark.parametrize("index, protocol", enumerate(excited_protocols(2)))
def test_a_thrust_stand_curve_is_found_with_its_band(index, protocol):
    model = VerticalFlight(k=12.0, g=-G)
    log = from_columns(record(ThrustStandVehicle(), protocol, seed=index), model)
    report, _ = identify_log(log, model, candidates=("thrust_gain", "gravity_bias", "linear_drag", "actuator_lag"))
    named = {e["name"]: e for e in report.effects}
    assert set(named) == {"thrust_gain"}, report
    effect = named["thrust_gain"]
    assert effect["form"] == "quadratic" and effect["form_resolved"], report
    curve = effect["curve"]
    assert curve["determined"]
    for x, (lo, hi) in zip(curve["x"], curve["band"]):
        assert lo <= stand_acceleration(x) <= hi, (x, lo, hi, stand_acceleration(x))
    # the hover balance: the curve crosses g inside the commands flown, at the stand's hover command
    hover = np.interp(G, curve["value"], curve["x"])
    assert abs(hover - (-18.9 + np.sqrt(18.9 ** 2 + 4 * 33.1 * MASS_G)) / (2 * 33.1)) < 0.01


class PropellerMapVehicle:
    """A rotor-speed lag, omega' = (sqrt(u) - omega) / tau, under a propeller map with a term linear in rotor
    speed: z'' = K (share omega + (1 - share) omega^2) - g (omega normalised to 1 at full speed), integrated here
    (RK4), not by the catalog's model. In the catalog's terms: delta_k = K - k, share K share / k."""

    K, share, tau = 12.6, 0.4, 0.05

    def __init__(self):
        a, b = self.K * (1 - self.share), self.K * self.share
        self.hover = ((-b + np.sqrt(b * b + 4 * a * G)) / (2 * a)) ** 2

    def acceleration(self, omega):
        return self.K * (self.share * omega + (1 - self.share) * omega ** 2)

    def start(self, z, vz, thrust=None):
        return np.array([z, vz, np.sqrt(self.hover if thrust is None else float(np.clip(thrust, 0.0, 1.0)))])

    def advance(self, state, u, dt):
        def f(s):
            return np.array([s[1], self.acceleration(s[2]) - G, (np.sqrt(max(u, 0.0)) - s[2]) / self.tau])
        h = dt / 4
        for _ in range(4):
            k1 = f(state)
            k2 = f(state + h / 2 * k1)
            k3 = f(state + h / 2 * k2)
            k4 = f(state + h * k3)
            state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return state

    @staticmethod
    def measured(state):
        return float(state[0]), float(state[1])


@pytest.mark.parametrize("index, protocol", enumerate(excited_protocols(2, seed=41)))
def test_a_propeller_map_linear_in_rotor_speed_is_found_behind_a_rotor_speed_lag(index, protocol):
    vehicle, model = PropellerMapVehicle(), VerticalFlight(k=12.0, g=-G)
    log = from_columns(record(vehicle, protocol, seed=index), model)
    report, _ = identify_log(log, model, candidates=("thrust_gain", "gravity_bias", "linear_drag", "actuator_lag"))
    named = {e["name"]: e for e in report.effects}
    assert set(named) == {"thrust_gain", "actuator_lag"} and not report.confounded, report
    assert named["thrust_gain"]["form"] == "rotor_speed" and named["actuator_lag"]["form"] == "rotor_speed", report
    assert named["actuator_lag"]["coefficients"]["tau"] == pytest.approx(vehicle.tau, rel=0.1)
    assert named["thrust_gain"]["coefficients"]["share"] == pytest.approx(vehicle.K * vehicle.share / model.k,
                                                                          rel=0.1)
    curve = named["thrust_gain"]["curve"]
    truth = vehicle.acceleration(np.sqrt(np.asarray(curve["x"])))
    assert curve["determined"] and np.all(np.abs(np.asarray(curve["value"]) - truth) < 0.01 * truth), curve
    assert np.interp(G, curve["value"], curve["x"]) == pytest.approx(vehicle.hover, rel=0.01)  # the hover balance
    assert report.gain["multi_step_rmse"] > 0.7, report.gain


def test_a_curve_is_determined_where_its_band_is_narrow_against_what_the_effect_adds():
    band = ((4.9, 5.1), (6.45, 6.55), (7.9, 8.1))  # +-0.1 at most
    large = Curve("u", (0.3, 0.4, 0.5), (5.0, 6.5, 8.0), band, (-1.0, 0.0, 1.5), "a")
    small = Curve("u", (0.3, 0.4, 0.5), (5.0, 6.5, 8.0), band, (-0.5, 0.2, 0.9), "a")
    assert large.determined(0.1) and not small.determined(0.1)
    assert large.to_json(0.1)["widest_band"] == pytest.approx(0.1) and large.to_json(0.1)["largest_added"] == 1.5


def test_a_named_curve_whose_band_is_wide_is_reported_and_drawn_with_why():
    """A named effect whose coefficients trade off and whose band is wider than the rule: the summary still gives
    the curve with its band and says in one sentence that the curve is known only to it; the figure draws it."""
    from types import SimpleNamespace

    from reachsafe.plot import _curves
    from reachsafe.identification.report import _effect

    band = ((4.5, 5.5), (6.45, 6.55), (7.5, 8.5))  # +-0.5 against the 1.5 it adds
    curve = Curve("u", (0.3, 0.4, 0.5), (5.0, 6.5, 8.0), band, (-1.0, 0.0, 1.5), "thrust [m/s^2]").to_json(0.1)
    effect = {"name": "thrust_gain", "form": "quadratic", "coefficients": {"delta_k": 3.0, "quadratic": -1.0},
              "ci95": {"delta_k": [2.0, 4.0], "quadratic": [-2.0, -0.1]}, "units": {"delta_k": "m/s^2",
                                                                                 "quadratic": "1"},
              "trade_off": [{"coefficients": ["delta_k", "quadratic"], "correlation": -0.999}], "curve": curve}
    text = _effect(SimpleNamespace(settings={"form_evidence": 10.0, "confounded_spread": 0.1}), effect)
    assert "6.5 [6.45, 6.55] at 0.4" in text and "wider than 0.1 of the most it adds" in text, text
    assert "the curve is known only to its band" in text
    assert _curves(SimpleNamespace(effects=[effect], confounded=[]), "u") == [curve]


def test_a_law_through_its_physical_limit_is_not_resolved_and_its_size_still_is():
    ground, fitted = greybox.CATALOG["ground_effect"], {"a": 0.1, "h": 0.5, "p": 5.0}
    through = unresolved_law(ground, fitted, {"a": [0.08, 0.12], "h": [-0.84, 1.84], "p": [3.0, 7.0]})
    assert through.startswith("h = 0.5, its 95 % interval [-0.84, 1.84] reaches past 0")
    assert unresolved_law(ground, fitted, {"a": [0.08, 0.12], "h": [0.4, 0.6], "p": [3.0, 7.0]}) is None
    assert "sits at a bound" in unresolved_law(ground, {**fitted, "h": 10.0},
                                               {"a": [0.08, 0.12], "h": [9.0, 10.0], "p": [3.0, 7.0]})
    assert unresolved_law(greybox.CATALOG["quadratic_drag"], {"c": 0.1}, {"c": [-1.0, 1.0]}) is None  # a size only


def test_a_better_form_with_no_extra_parameter_is_not_explained_away_as_unresolved():
    """Where a form with no parameter the named one lacks fits better (the search's revisits ended before taking
    it), the sentence says the named form is not established, not that an extra parameter is unresolved."""
    report = json.loads((Path(__file__).parents[1] / "docs" / "results" / "nanobench" / "report.json").read_text())
    effect = report["effects"][0]
    effect["form_resolved"] = False
    effect["other_forms"] = {"offset": {"bic_difference": -500.0, "coefficients": dict(effect["coefficients"])}}
    text = summary(IdentificationReport.from_json(report))
    assert "offset fits 500 BIC units better, but it has no parameter the named form lacks" in text, text
    assert "extra parameter" not in text
