"""RotorPy (a simulator nobody here wrote) as the system: its vertical flight physics is in the catalog's
forms, its logs name exactly the effects its source has, and the whole loop runs on it."""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import check_report_in_browser
from documented import SIZES, prepare, run_documented
from hand_written_quadrotor import HandWrittenQuadrotorDynamics

from reachsafe import cli
from reachsafe.errors import ReachsafeError
from reachsafe.cases.quadrotor import VerticalFlight
from reachsafe.cases.quadrotor.greybox import thrust_curve
from reachsafe.cases.rotorpy_loop import RotorPyVertical, record_flights
from reachsafe.grids import GridSpec
from reachsafe.identification import Fit, Identifier, TrajectoryData, identify_log
from reachsafe.identification.dynamics import CONTROL_POINTS, to_dynamics

TRUE_EFFECTS = {"actuator_lag": "rotor_speed", "linear_drag": "rotor_drag"}
"""What RotorPy's ``Multirotor.compute_body_wrench`` has in vertical flight beyond the double integrator:
first-order motor dynamics on rotor speed (tau_m) and rotor drag -omega k_z v_z per rotor. (Its parasitic
drag c_Dz is 0 for both Crazyflies, translational lift needs horizontal airspeed, the flapping moments
vanish without rotation.)"""


def true_fit(identifier: Identifier, system: RotorPyVertical, n: int) -> Fit:
    c = system.constants
    theta = identifier._initial_theta()
    for name, values in (("actuator_lag", (c.tau, c.tau)), ("linear_drag", (c.rotor_drag,))):
        theta[identifier.slices[identifier.index(name)]] = values
    forms = {name: identifier.effects[identifier.index(name)].forms.index(form) for name, form in TRUE_EFFECTS.items()}
    return Fit(tuple(TRUE_EFFECTS), theta, np.zeros((n, 2)), 1.0, 1, 2, forms=forms)


def test_the_catalog_forms_with_rotorpy_constants_reproduce_rotorpy():
    """RotorPy under a recorded command sequence against the grey-box model with a rotor-speed lag of tau_m
    and rotor drag n k_z omega_max / m: the same trajectory within 0.1 mm (RK4 at 100 Hz against RK45)."""
    system = RotorPyVertical("crazyflie")
    log = record_flights("crazyflie", n_flights=2, duration=2.0, noise=(0.0, 0.0), seed=4)
    model = VerticalFlight(k=system.constants.k, g=-9.81)
    identifier = Identifier(model)
    data = TrajectoryData.of(log)
    states = identifier.simulate_states(true_fit(identifier, system, 2), data, x0=data.x[:, 0])
    assert np.max(np.abs(states[:, :, 0] - data.x[:, :, 0])) < 1e-4
    assert np.max(np.abs(states[:, :, 1] - data.x[:, :, 1])) < 1e-3


@pytest.mark.parametrize("params", ["crazyflie", "crazyfliebrushless"])
def test_rotorpy_logs_name_exactly_the_effects_its_source_has(params):
    system = RotorPyVertical(params)
    c = system.constants
    log = record_flights(params, n_flights=12, duration=2.0, seed=5)
    report, _ = identify_log(log, VerticalFlight(k=c.k, g=-9.81))
    assert {e["name"]: e["form"] for e in report.effects} == TRUE_EFFECTS
    by_name = {e["name"]: e["coefficients"] for e in report.effects}
    assert by_name["actuator_lag"]["tau"] == pytest.approx(c.tau, rel=0.03)
    assert by_name["linear_drag"]["c"] == pytest.approx(c.rotor_drag, rel=0.03)
    assert report.rejected == [] and not report.unexplained
    assert report.gain["multi_step_rmse"] > 0.8


def test_extended_dynamics_keep_u_as_the_control_whatever_the_form():
    """With a rotor-speed lag the field is affine in sqrt(u), a monotone map of u: the optimum is the same corner
    of [0, 1] in u; without a lag, rotor drag is affine in no map of u and the optimal control is the best of a
    fine set of commands."""
    system = RotorPyVertical("crazyflie")
    model = VerticalFlight(k=system.constants.k, g=-9.81)
    identifier = Identifier(model)
    fit = dataclasses.replace(true_fit(identifier, system, 1), x0=np.array([[1.0, 0.5, 0.4], [0.3, -1.0, 0.8]]))
    lagged = to_dynamics(identifier, fit)
    assert lagged.separable and not lagged.affine and lagged.states == ("z", "vz", "hidden_0")
    state, u = np.array([1.0, 0.5, 0.4]), 0.7
    expected = model.derivative(state, np.array([u]), 0.0, identifier.values(fit))
    np.testing.assert_allclose(lagged(state, np.array([u]), np.zeros(1), 0.0), expected, rtol=1e-9)
    assert float(lagged.optimal_control(state, 0.0, np.array([0.0, 0.0, 1.0]))[0]) == 1.0
    assert float(lagged.optimal_control(state, 0.0, np.array([0.0, 0.0, -1.0]))[0]) == 0.0

    drag_only = dataclasses.replace(fit, active=("linear_drag",), n_params=1)
    direct = to_dynamics(identifier, drag_only)
    assert not direct.affine and not direct.separable
    state2, gradient = np.array([1.0, 80.0]), np.array([0.0, 1.0])  # a fast climb: drag can beat thrust
    best = float(direct.optimal_control(state2, 0.0, gradient)[0])
    grid = np.linspace(0, 1, 2001)
    values = [float(gradient @ direct(state2, np.array([g]), None, 0.0)) for g in grid]
    assert float(gradient @ direct(state2, np.array([best]), None, 0.0)) >= max(values) - 1e-3


def test_the_generic_extended_model_has_the_hand_written_level_sets_for_the_rotor_speed_lag():
    """The RotorPy loop's extended model (rotor-speed lag and rotor drag, RotorPy's constants) from
    ``to_dynamics`` against the hand-written model it replaced (affine in sqrt(u)), on a coarse 3-D grid of the
    loop's spec: the same value function to solver precision and the same safe set."""
    from reachsafe.cases.quadrotor import X0_HI, X0_LO, quadrotor_spec
    from reachsafe.safe_sets import ModelSafeSets
    from reachsafe.systems import DiscretizedSystem
    system = RotorPyVertical("crazyflie")
    identifier = Identifier(VerticalFlight(k=system.constants.k, g=-9.81))
    hover = system.constants.hover
    fit = dataclasses.replace(true_fit(identifier, system, 1), x0=np.array([[1.0, 0.5, hover], [2.0, -1.0, 0.6]]))
    grid = GridSpec(lo=(0.0, -5.0, hover - 0.32), hi=(3.0, 6.0, hover + 0.32), shape=(25, 25, 9),
                    names=("z", "v_z", "w"))
    region = ((*X0_LO, hover - 1e-6), (*X0_HI, hover + 1e-6))
    values = []
    for dynamics in (to_dynamics(identifier, fit), HandWrittenQuadrotorDynamics(identifier, fit)):
        sets = ModelSafeSets(DiscretizedSystem(dynamics, 0.01, output_dims=(0,), substeps=2), grid,
                        quadrotor_spec(40), 40, region)
        values.append((np.asarray(sets.tube(0.0).values[-1]), sets.safe_set(0.0)))
    (generic, generic_safe), (hand, hand_safe) = values
    assert np.max(np.abs(generic - hand)) <= 1e-10 * np.max(np.abs(hand))  # measured: 4e-14
    assert np.array_equal(generic_safe, hand_safe) and generic_safe.any() and not generic_safe.all()


def test_a_zero_command_spins_the_rotors_down_towards_zero():
    """The rotor-speed lag's command is sqrt(u) exactly: under u = 0 the thrust state decays as w' = -2 w / tau
    (RotorPy's omega' = -omega / tau_m), with no floor on the command (a floor of sqrt(1e-6) once held the
    rotors at 1e-3 of full speed and moved the loop's bang-bang switches). The floor stays on the state w."""
    from reachsafe.cases.quadrotor.greybox import lag_rate
    tau = 0.072
    for w in (0.05, 0.5, 0.9):
        assert float(lag_rate(w, 0.0, tau, tau, 1)) == pytest.approx(-2.0 * w / tau, rel=1e-14)
        assert float(lag_rate(w, w, tau, tau, 1)) == 0.0
    assert np.isfinite(float(lag_rate(0.0, 0.0, tau, tau, 1)))  # the state's floor: no NaN at w = 0
    assert float(lag_rate(0.5, -0.1, tau, tau, 1)) == pytest.approx(-2.0 * 0.5 / tau, rel=1e-14)  # u < 0: 0


def test_a_field_that_is_nan_at_some_command_is_never_taken_for_separable():
    """The rotor-speed lag is separable; the same field with a NaN at one command of the control grid (not one
    the affinity check probes) is not, so hj never takes its bang-bang corner on a field it cannot evaluate."""
    from reachsafe.identification.dynamics import GreyBoxDynamics
    system = RotorPyVertical("crazyflie")
    identifier = Identifier(VerticalFlight(k=system.constants.k, g=-9.81))
    fit = dataclasses.replace(true_fit(identifier, system, 1), x0=np.array([[1.0, 0.5, 0.5], [2.0, -1.0, 0.6]]))

    class Broken(GreyBoxDynamics):
        def field(self, state, control, time):
            f = super().field(state, control, time)
            return jnp.where(jnp.abs(control[0] - 1 / 64) < 1e-12, jnp.nan, f)
    assert GreyBoxDynamics(identifier, fit).separable
    assert not Broken(identifier, fit).separable


def test_the_documented_loop_runs_end_to_end_on_rotorpy_on_two_workers(tmp_path):
    out, _ = run_documented("rotorpy loop", prepare(tmp_path))
    saved = json.loads((out / "results.json").read_text())
    assert {e["name"] for e in saved["identification"]["effects"]} == set(TRUE_EFFECTS)
    extended = saved["extended"]  # the extended model's study, laid out as the base model's (the top level)
    shape = saved["settings"]["grid"]["shape"]
    assert extended["study"] == "rotorpy-loop-extended" and extended["settings"]["grid"]["shape"] == [*shape, 17]
    assert extended["settings"]["effects"] == saved["identification"]["effects"]  # its checkpoints' key
    budget = SIZES["rotorpy-loop"].if_given["--falsify"][0]
    for side in (saved, extended):
        assert 0.0 <= side["area"]["E_spec_d_b"] <= side["area"]["E_spec_0"] <= 1.0
        assert side["empirical_check"]["E_spec_d_b"]["executed"] > 0 and side["empirical_check"]["E_spec_0"]["states"]
        found = side["certification"]  # both models falsified, and both certified sets checked twice
        assert found["d"] == max(side["d_b"], side["d_f"], found["d_f_restarted"]) >= side["d_b"]
        assert 0 <= found["area"] <= side["area"]["E_spec_d_b"] + 1e-12
        assert side["area"]["E_spec_d_f"] <= side["area"]["E_spec_d_b"]
        rounds = found["rounds"]  # each round that found a violation searched again at its distance
        assert rounds[0]["d"] == max(side["d_b"], side["d_f"]) and 1 <= len(rounds) <= 3
        assert 0 < rounds[0]["executions"] <= int(budget) and side["falsification"]["executions"] <= int(budget)
        assert all(b["d"] == a["d_f"] > a["d"] and a["violations"] for a, b in zip(rounds, rounds[1:]))
        assert found["certified"] == (rounds[-1]["violations"] == 0)
        assert found["empirical_check"]["executed"] > 0
    assert set(saved["gain"]) == {"d_b", "area_E_spec_d_b", "empirical_failures", "empirical_failures_in_E_spec_0"}
    assert {"identification", "extended", "empirical_check", "certification", "gain"} <= set(saved["timings"])
    assert {"level_sets", "spec_d_b", "empirical_check"} <= set(extended["timings"])
    assert (out / "checkpoint" / "rotorpy-loop-extended" / "d_b.jsonl").is_file()  # the extended study's own
    assert (out / "rotorpy-loop.png").is_file()
    seen = check_report_in_browser(out)  # report.html, checked as a person would see it
    figures = [p for p in out.glob("*.png") if p.name != "report-screenshot.png"]
    assert len(seen["images"]) == len(figures) >= 2 and any("extended" in row for row in seen["rows"])


def test_the_loop_command_refuses_bad_options(capsys, tmp_path):
    assert cli.main(["rotorpy-loop", "--flights", "0", "--out", str(tmp_path / "a")]) == 2
    assert "--flights" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["rotorpy-loop", "--params", "boeing747"])


def _forms(effect):
    return range(max(1, len(effect.forms)))


@pytest.mark.parametrize("lag_form", [None, 0, 1, 2],
                         ids=["no lag", "command lag", "rotor-speed lag", "asymmetric lag"])
def test_the_extended_dynamics_are_the_grey_box_model_for_every_effect_and_form(lag_form):
    """``to_dynamics`` (what the loop's level sets solve, split into drift and control Jacobian where affine)
    against VerticalFlight.derivative (what the fit simulated), for every catalog effect in every form, alone and
    behind each lag form, at random states, commands, times and coefficients: the same vector field."""
    model = VerticalFlight(k=12.0, g=-9.81)
    identifier = Identifier(model)
    rng = np.random.default_rng(0)
    compared = 0
    for effect in identifier.effects:
        if effect.hidden or effect.name not in identifier.candidates:
            continue
        for form in _forms(effect):
            theta = identifier._initial_theta()
            sl = identifier.slices[identifier.index(effect.name)]
            lo, hi = np.array(effect.fit_bounds(True)).T
            values = rng.uniform(np.maximum(lo, -2.0), np.minimum(hi, 2.0))
            theta[sl] = values
            active, forms = (effect.name,), ({effect.name: form} if effect.forms else {})
            if lag_form is not None:
                theta[identifier.slices[identifier.index("actuator_lag")]] = (0.07, 0.03)
                active, forms = active + ("actuator_lag",), {**forms, "actuator_lag": lag_form}
            probes = np.column_stack([rng.uniform(0.05, 2.5, 8), rng.uniform(-3, 3, 8), rng.uniform(0.05, 1, 8)])
            fit = Fit(active, theta, probes, 1.0, 1, len(values), forms=forms)  # probes: where affinity is checked
            flight_time = float(rng.uniform(0.0, 5.0))
            dynamics = to_dynamics(identifier, fit, flight_time=flight_time)
            for _ in range(3):
                state = np.array([rng.uniform(0.05, 2.5), rng.uniform(-3.0, 3.0), rng.uniform(0.05, 1.0)])
                u, t = rng.uniform(0.0, 1.0), float(rng.uniform(0.0, 1.0))
                expected = np.asarray(model.derivative(state, np.array([u]), flight_time + t,
                                                       identifier.values(fit)))
                n = 3 if lag_form is not None else 2
                got = np.asarray(dynamics(state[:n], np.array([u]), np.zeros(1), t))
                np.testing.assert_allclose(got, expected[:n], rtol=1e-9, atol=1e-9,
                                           err_msg=f"{effect.name} form {form}, lag {lag_form}")
                compared += 1
    assert compared == 3 * 10  # six effects besides the lag, one in four forms and one in two


@pytest.mark.parametrize("lag_form", [None, 0, 1, 2],
                         ids=["no lag", "command lag", "rotor-speed lag", "asymmetric lag"])
def test_the_generic_extended_model_solves_the_same_hamiltonian_as_the_hand_written_one(lag_form):
    """``to_dynamics`` (from VerticalFlight.derivative alone) against the hand-written model for every catalog
    effect in every form, alone and behind each lag form: the same vector field; the same split (the
    hand-written model is affine in sqrt(u) for the rotor-speed lag, the generic one finds it affine in a
    monotone map of u); the same maximum of the Hamiltonian p . f(x, u*); and the same dissipation bound (one
    at least as large where the generic model finds a monotone map the hand-written one maximises over)."""
    model = VerticalFlight(k=12.0, g=-9.81)
    identifier = Identifier(model)
    rng = np.random.default_rng(1)
    compared = 0
    for effect in identifier.effects:
        if effect.hidden or effect.name not in identifier.candidates:
            continue
        for form in _forms(effect):
            theta = identifier._initial_theta()
            lo, hi = np.array(effect.fit_bounds(True)).T
            values = rng.uniform(np.maximum(lo, -2.0), np.minimum(hi, 2.0))
            theta[identifier.slices[identifier.index(effect.name)]] = values
            active, forms = (effect.name,), ({effect.name: form} if effect.forms else {})
            if lag_form is not None:
                theta[identifier.slices[identifier.index("actuator_lag")]] = (0.07, 0.03)
                active, forms = active + ("actuator_lag",), {**forms, "actuator_lag": lag_form}
            n = 3 if lag_form is not None else 2
            probes = np.column_stack([rng.uniform(0.05, 2.5, 8), rng.uniform(-3, 3, 8), rng.uniform(0.05, 1, 8)])
            fit = Fit(active, theta, probes, 1.0, 1, len(values), forms=forms)
            hand, generic = HandWrittenQuadrotorDynamics(identifier, fit), to_dynamics(identifier, fit)
            assert generic.n == n and generic.affine == (hand.affine and lag_form != 1), (effect.name, form)
            # a curved thrust map on the command is affine in the curve itself where that is monotone in u
            curve = np.diff([float(thrust_curve(jnp.asarray(values), u, model, form))
                             for u in np.linspace(0.0, 1.0, CONTROL_POINTS)]) if hand.curved_thrust else ()
            monotone = hand.curved_thrust and (np.all(curve > 0) or np.all(curve < 0))
            assert generic.separable == (hand.affine or monotone), (effect.name, form, lag_form)
            for state in probes[:3, :n]:
                u, gradient = np.array([rng.uniform()]), rng.standard_normal(n)
                np.testing.assert_allclose(generic(state, u, np.zeros(1), 0.0), hand(state, u, np.zeros(1), 0.0),
                                           rtol=1e-9, atol=1e-9)
                controls = [float(d.optimal_control(state, 0.0, gradient)[0]) for d in (generic, hand)]
                best = [float(gradient @ d(state, np.array([c]), np.zeros(1), 0.0))
                        for d, c in zip((generic, hand), controls)]
                assert controls[0] == pytest.approx(controls[1], abs=1 / 64 + 1e-12), (effect.name, form, lag_form)
                assert best[0] == pytest.approx(best[1], rel=1e-9, abs=1e-9), (effect.name, form, lag_form)
                bounds = [np.asarray(d.partial_max_magnitudes(state, 0.0, 0.0, None)) for d in (generic, hand)]
                if generic.separable == hand.affine:
                    np.testing.assert_allclose(bounds[0], bounds[1], rtol=1e-9, atol=1e-9)
                else:  # |f(x, lo)| + |G(x)| over a monotone map of u bounds the hand-written max over u of |f|
                    assert np.all(bounds[0] >= bounds[1] * (1 - 1e-9)), (effect.name, form, bounds)
                compared += 1
    assert compared == 3 * 10


def test_a_checkpoint_of_an_extended_estimate_is_keyed_by_the_identified_fit():
    """The RotorPy loop's extended estimates depend on the fit: the model's digest (a checkpoint's "model")
    changes with the fitted coefficients, and not with a copy of the same fit."""
    from reachsafe.fingerprint import fingerprint
    system = RotorPyVertical("crazyflie")
    identifier = Identifier(VerticalFlight(k=system.constants.k, g=-9.81))
    fit = dataclasses.replace(true_fit(identifier, system, 1), x0=np.array([[1.0, 0.5, 0.6]]))
    other = dataclasses.replace(fit, theta=fit.theta * np.where(np.arange(fit.theta.size) == identifier.slices[
        identifier.index("linear_drag")].start, 1.01, 1.0))
    command_lag = dataclasses.replace(fit, forms={**fit.forms, "actuator_lag": 0})  # the same numbers, another form
    with pytest.raises(ReachsafeError, match="one column per state"):
        to_dynamics(identifier, dataclasses.replace(fit, x0=np.zeros((1, 2))))
    same = fingerprint(to_dynamics(identifier, fit))
    assert same == fingerprint(to_dynamics(identifier, Fit(*dataclasses.astuple(fit))))
    assert same != fingerprint(to_dynamics(identifier, other))
    assert same != fingerprint(to_dynamics(identifier, command_lag))
