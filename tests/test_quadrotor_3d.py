"""SPEC in three dimensions on RotorPy's full multirotor: the commands reach RotorPy as the near-hover model
means them, the study gives zero distance when the system is the model, its 6-D sets are counted part by part,
RotorPy's room logs name its attitude lag and rotor drag, a reversed axis solves as the mirrored one, the
documented whole loop's small run on two workers writes every file, and bad options are refused."""

import dataclasses
import json

import numpy as np
import pytest
from documented import prepare, run_documented
from scipy.spatial.transform import Rotation

from reachsafe import cli
from reachsafe import GridSpec, ModelSafeSets
from reachsafe.cases.quadrotor.near_hover import ROOM, TILT_MAX, HorizontalAxis
from reachsafe.cases.quadrotor_3d import (X0_HI, X0_LO, RotorPyRoom, attitude_command, identify_axes,
                                          quadrotor_3d_study, record_room_flights)
from reachsafe.cases.quadrotor_3d.figures import slice_values
from reachsafe.cases.quadrotor_3d.loop import Reversed
from reachsafe.cases.quadrotor_3d.study import states_in
from reachsafe.decomposition import keep_in
from reachsafe.systems import DiscretizedSystem
from reachsafe.scenario import Scenario
from reachsafe.study import RunSettings, run_study


@pytest.mark.parametrize("w_theta, w_phi", [(0.0, 0.0), (0.3, 0.0), (0.0, -0.2), (0.25, 0.3)])
def test_the_attitude_command_points_the_thrust_along_the_model_s_tilts(w_theta, w_phi):
    rotation = Rotation.from_quat(attitude_command(w_theta, w_phi)).as_matrix()
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    b3 = rotation[:, 2]
    np.testing.assert_allclose(b3[:2] / b3[2], [w_theta, -w_phi], atol=1e-12)  # x'' / z'' = tan(theta), ...
    assert abs(rotation[0, 1]) < 1e-12      # zero yaw as RotorPy's SE3 controller builds it: b2 has no world x-part


def test_rotorpy_flies_the_near_hover_model_s_commands():
    """Hover holds still; a pitch tangent accelerates towards +x, a roll tangent towards -y, and the thrust's
    vertical part stays the hover thrust while tilted (z within 3 cm over 1 s); the attitude loop's lag makes
    RotorPy travel less than the model's instant tilt."""
    system = RotorPyRoom()
    vehicle, hover = system.open(), system.constants.hover
    x0 = np.array([2.0, 0.0, 2.0, 0.0, 2.0, 0.0])
    still = system.run(vehicle, x0, lambda x, t: np.array([0.0, 0.0, hover]), 100)
    np.testing.assert_allclose(still, np.tile([2.0, 2.0, 2.0], (101, 1)), atol=1e-3)
    model_travel = 0.5 * 9.81 * 0.2 * 1.0 ** 2
    for command, axis, sign in (([0.2, 0.0, hover], 0, 1), ([0.0, 0.2, hover], 1, -1)):
        moved = system.run(vehicle, x0, lambda x, t: np.array(command), 100)
        travel = sign * (moved[-1, axis] - 2.0)
        assert 0.4 * model_travel < travel < model_travel
        assert abs(moved[-1, 1 - axis] - 2.0) < 1e-3 and abs(moved[-1, 2] - 2.0) < 0.03


def test_the_hidden_states_are_observed_from_rotorpy_s_attitude_and_rotors():
    """With every axis's third state asked for, RotorPy's body z-axis gives the tilt tangents and its rotor
    speeds the vertical thrust fraction: settled under a command, they read the command."""
    system = dataclasses.replace(RotorPyRoom(), hidden=(True, True, True))
    vehicle, hover = system.open(), system.constants.hover
    state = system.start(vehicle, [2.0, 0.0, 0.0, 2.0, 0.0, 0.0, 2.0, 0.0, hover])
    np.testing.assert_allclose(system.observe(vehicle, state)[[2, 5, 8]], [0.0, 0.0, hover], atol=1e-12)
    for _ in range(150):
        state = vehicle.step(state, system.command(vehicle, (0.2, -0.1, hover)), system.dt)
    observed = system.observe(vehicle, state)
    np.testing.assert_allclose(observed[[2, 5, 8]], [0.2, 0.1, hover], rtol=0.03)


def test_a_reversed_axis_solves_as_the_mirrored_one():
    """The y axis is fitted in the tilt towards +y and flown in tan(phi): the reversed x-type axis (gain +g,
    control negated) has the value function of the y-type axis (gain -g), node for node."""
    grid = GridSpec(lo=(0.0, -4.0), hi=(4.0, 4.0), shape=(41, 41))
    spec, region = keep_in((0.5,), (3.5,), 50), ((0.6, -2.0), (3.4, 2.0))
    reversed_axis = DiscretizedSystem(Reversed(HorizontalAxis(9.81).dynamics), 0.01, output_dims=(0,), substeps=2)
    mirrored = ModelSafeSets(HorizontalAxis(-9.81), grid, spec, 50, region)
    reversed_sets = ModelSafeSets(reversed_axis, grid, spec, 50, region)
    np.testing.assert_allclose(np.asarray(reversed_sets.tube(0.0).values[-1]),
                               np.asarray(mirrored.tube(0.0).values[-1]), atol=1e-9)
    x, u = np.array([1.0, 0.5]), np.array([0.2])
    np.testing.assert_allclose(np.asarray(reversed_axis.step(x, u, 0)), np.asarray(HorizontalAxis(-9.81).step(x, u, 0)),
                               atol=1e-12)


def test_rotorpy_room_logs_name_the_attitude_lag_a_drag_and_the_rotor_lag():
    """Hidden truth from RotorPy's source: its attitude loop (slow time constant 1 / 6.09 s) behind the rotor lag
    makes the tilt follow the command with a lag of about 0.2 s, its rotor drag -omega k_d v per rotor slows
    every horizontal axis, and the vertical axis has the rotor-speed lag tau_m. (Whether the drag is linear or
    quadratic these logs cannot tell: their speeds stay under about 1 m/s, where v and v |v| differ little.)"""
    system = RotorPyRoom()
    slow = system.horizontal_truths["attitude_time_constant"]
    found = identify_axes(record_room_flights(n_flights=16, seed=1), system.constants, seed=1)
    for axis in "xy":
        effects = {e["name"]: e for e in found[axis][0].effects}
        assert "attitude_lag" in effects and effects.keys() & {"linear_drag", "quadratic_drag"}, (axis, sorted(effects))
        assert slow < effects["attitude_lag"]["coefficients"]["tau"] < 0.35
        assert "attitude_gain" not in effects and "attitude_offset" not in effects
    lag = {e["name"]: e for e in found["z"][0].effects}["actuator_lag"]   # in the rotor-speed form at 40 flights
    assert abs(lag["coefficients"]["tau"] - system.constants.tau) < 0.015


def test_a_bad_command_or_start_is_refused():
    system = RotorPyRoom()
    vehicle = system.open()
    with pytest.raises(Exception, match="non-finite"):
        system.command(vehicle, [np.nan, 0.0, 0.5])
    with pytest.raises(Exception, match="v_z"):
        system.start(vehicle, [1.0, 2.0])


@pytest.fixture(scope="module")
def small_study():
    return quadrotor_3d_study(empirical=4, axis_points=25)


def test_zero_distance_when_the_system_is_the_model(small_study):
    """The same study with the near-hover model itself as the system: d^a = d^b = 0, and E_spec(d^b) is
    E_spec(0)."""
    study = dataclasses.replace(small_study, system=small_study.model_sets.system, stages=())
    result = run_study(study, Scenario(n=12), RunSettings(seed=3))
    assert result["d_a"] == 0.0 and result["d_b"] == 0.0
    assert result.areas["E_spec_d_b"] == result.areas["E_spec_0"] > 0.2
    assert result.masks == {}   # 25^6 nodes: areas counted part by part, no 6-D mask


def test_the_sets_are_counted_part_by_part_and_sliced_consistently(small_study):
    sets = small_study.model_sets
    assert sets.exact and not sets.writes_masks and len(sets.solves(0.3)) == 3
    drawn = np.random.default_rng(0).uniform(X0_LO, X0_HI, size=(20_000, 6))
    inside = sets.value(drawn, 0.0) >= 0
    assert abs(inside.mean() - sets.area(0.0)) < 0.05   # Monte Carlo against the count on 25 nodes, 0.17 m apart
    assert sets.area(0.3) < sets.area(0.0)
    assert np.all(sets.value(states_in(sets, 0.3, 50, 1), 0.3) >= 0)
    p, z, value = slice_values(sets, 0.0, 0, 0.0, points=41)
    outside = (p[:, None] < ROOM[0][0]) | (p[:, None] > ROOM[1][0]) | (z[None, :] < ROOM[0][2]) | \
        (z[None, :] > ROOM[1][2])
    assert not (value >= 0)[outside].any() and (value >= 0).any()


def test_the_documented_loop_on_two_workers_writes_both_models_and_the_gain(tmp_path):
    out, printed = run_documented("quadrotor-3d loop", prepare(tmp_path))
    assert "three solves" in printed and "extended: d_a" in printed and "gain: d_b" in printed
    saved = json.loads((out / "results.json").read_text())
    assert saved["settings"]["tilt_max"] == TILT_MAX and saved["slices"]["axis_solves"] == 3
    assert set(saved["area"]) == {"E_spec_0", "E_spec_d_b", "E_spec_d_f"}
    assert saved["empirical_check"]["E_spec_0"]["executed"] == 4
    assert set(saved["identification"]) == {"x", "y", "z"}
    extended = saved["extended"]
    assert extended["study"] == "quadrotor-3d-extended" and extended["empirical_check"]["E_spec_d_b"]["executed"] == 4
    assert len(extended["settings"]["grids"]) == 3 and set(saved["gain"]) >= {"d_b", "area_E_spec_d_b"}
    assert (out / "quadrotor-3d.png").is_file() and (out / "report.html").is_file()


@pytest.mark.parametrize("options, named", [(["--axis-points", "19"], "--axis-points"),
                                            (["--empirical", "0"], "--empirical")])
def test_bad_options_are_refused(tmp_path, capsys, options, named):
    assert cli.main(["quadrotor-3d", *options, "--out", str(tmp_path / "x")]) == 2
    assert named in capsys.readouterr().err
