"""Identification on recording protocols nobody tuned on (issue 16 item 7): a seeded subset of the protocols
``experiments/protocols.py`` sweeps. Each protocol is drawn at random (excitation 5-50 % of hover, PD gains,
set-point changes, flights of 3-120 s cut to the sample budget, mid-flight starts with the rotors not settled,
clock jitter up to 2 %, lost samples, 50-500 Hz, commands clipped to [0, 1]), a RotorPy log of one of two
vehicles is recorded under it, and identified as ``reachsafe identify`` does. Nothing false may be named, and
from 15 % excitation exactly RotorPy's rotor-speed lag and rotor drag, within 10 % (``vehicle.judge``).

The seed is not one the code was written or debugged on: the sweep's 160 was, and so was 4096, whose
protocol 4 (two flights of 4.2 s at 471 Hz) found that a short log gave one fit window (its sandwich
covariance singular, every pair of estimates "confounded") and that a screen merged the non-default forms of a
new effect before converging them (an asymmetric lag stood in for the rotor-speed lag)."""

import numpy as np
import pytest

from reachsafe.cases.quadrotor import VerticalFlight
from reachsafe.cases.rotorpy_loop.vehicle import RotorPyVertical, draw_protocol, judge, record
from reachsafe.identification import from_columns, identify_log

SEED = 8191
PROTOCOLS = [draw_protocol(np.random.default_rng([SEED, i]), samples=4000) for i in range(5)]


VEHICLES = ("crazyflie", "crazyfliebrushless")


@pytest.mark.parametrize("index", range(len(PROTOCOLS)))
def test_a_protocol_nobody_tuned_on_names_exactly_what_rotorpy_has(index):
    """Protocol i on vehicle i mod 2 (both vehicles under every protocol is the experiment's sweep)."""
    protocol, vehicle = PROTOCOLS[index], VEHICLES[index % 2]
    constants = RotorPyVertical(vehicle).constants
    model = VerticalFlight(k=constants.k, g=-9.81)
    report, _ = identify_log(from_columns(record(vehicle, protocol, seed=SEED + index), model), model)
    verdict = judge(report, constants, protocol)
    assert verdict["verdict"] == "pass", (protocol, verdict)
