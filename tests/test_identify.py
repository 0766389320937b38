"""Learning from flight logs: data validation and the output-error effect selection."""

import jax.numpy as jnp
import numpy as np
import pytest

import reachsafe as rs
from reachsafe.cases.quadrotor import VerticalFlight, synthesize_flights
from reachsafe.identification import (Effect, FlightLog, Identifier, TrajectoryData, from_columns, noise_levels,
                                      read_log)
from reachsafe.identification.selection import select

MODEL = VerticalFlight(k=12.0)


def identify(log):
    data, sigma = TrajectoryData.of(log), noise_levels(log).sigma
    identifier = Identifier(MODEL)
    chosen = select(identifier, data, sigma)
    fit, evidence = chosen.fit, chosen.evidence
    return identifier, fit, evidence


def test_noise_levels_are_recovered_from_second_differences():
    log = synthesize_flights(n_flights=20, seed=3, noise=(0.004, 0.03))
    np.testing.assert_allclose(noise_levels(log).sigma, [0.004, 0.03], rtol=0.1)


def test_no_hidden_effect_names_nothing():
    """Closed-loop logs of the model itself plus noise: the regressors are correlated with the measurement
    noise, and output-error fitting still names no effect."""
    _, fit, _ = identify(synthesize_flights(n_flights=30, seed=4))
    assert fit.active == ()
    assert fit.rss / fit.n == pytest.approx(1.0, abs=0.1)  # residuals at the noise floor


def test_hidden_quadratic_drag_is_named_with_its_coefficient():
    c = 0.06
    log = synthesize_flights(n_flights=30, seed=5, extra_acceleration=lambda z, v, t: -c * v * np.abs(v))
    identifier, fit, evidence = identify(log)
    assert fit.active == ("quadratic_drag",)
    assert evidence["quadratic_drag"]["bic_drop"] > 100 and evidence["quadratic_drag"]["residual_reduction"] > 0.5
    # tolerance: the bootstrap spread of c on 30 flights is a few percent
    assert identifier.coefficients(fit, "quadratic_drag")["c"] == pytest.approx(c, rel=0.1)


def _columns(n=3, T=50):
    t = np.tile(np.arange(T) * 0.02, n)
    return {"trajectory": np.repeat(np.arange(n), T).astype(float), "t": t, "z": np.ones(n * T),
            "vz": np.zeros(n * T), "u": np.full(n * T, 0.8)}


@pytest.mark.parametrize("edit, message", [
    (lambda c: c["t"].__setitem__(5, c["t"][3]), "row 7, column 't': time does not increase"),
    (lambda c: c["z"].__setitem__(8, np.nan), "row 10, column 'z': non-finite"),
    (lambda c: c["u"].__setitem__(12, 1.2), "row 14, column 'u': control 1.2 outside [0.0, 1.0]"),
])
def test_bad_rows_are_named(edit, message):
    columns = _columns()
    edit(columns)
    with pytest.raises(rs.ReachsafeError, match=message.replace("[", r"\[").replace("]", r"\]")):
        from_columns(columns, MODEL)


def test_bad_logs_are_rejected(tmp_path):
    columns = _columns(n=1)
    with pytest.raises(rs.ReachsafeError, match="single short trajectory"):
        from_columns(columns, MODEL)
    short = _columns(n=2, T=10)
    with pytest.raises(rs.ReachsafeError, match="10 samples"):
        from_columns(short, MODEL)
    path = tmp_path / "log.csv"
    path.write_text("trajectory,t,z,u\n0,0.0,1.0,0.5\n")
    with pytest.raises(rs.ReachsafeError, match=r"lacks column\(s\) \['vz'\]"):
        read_log(path, MODEL)


def test_csv_and_npz_round_trip_with_the_step_read_from_the_data(tmp_path):
    log = synthesize_flights(n_flights=3, duration=1.0, dt=0.02, seed=0)
    log.write_csv(tmp_path / "log.csv")
    np.savez(tmp_path / "log.npz", **log.to_columns())
    for name in ("log.csv", "log.npz"):
        back = read_log(tmp_path / name, MODEL, saturated="use")  # the synthesiser applies u as clipped
        assert isinstance(back, FlightLog) and back.dt == pytest.approx(0.02) and len(back) == 3
        np.testing.assert_allclose(back.x[2], log.x[2])
    renamed = {"trajectory": "flight", "t": "time", "z": "alt", "vz": "climb", "u": "thrust"}
    columns = log.to_columns()
    np.savez(tmp_path / "mapped.npz", **{renamed[k]: v for k, v in columns.items()})
    assert len(read_log(tmp_path / "mapped.npz", MODEL, column_map=renamed, saturated="use")) == 3


def test_report_on_held_out_flights():
    """identify_log: selection on fit flights, bootstrap intervals, whiteness, held-out errors of both models."""
    from reachsafe.identification import identify_log
    log = synthesize_flights(n_flights=32, seed=8, extra_acceleration=lambda z, v, t: -0.08 * v * np.abs(v))
    report, _ = identify_log(log, MODEL, n_boot=3, seed=1)
    (effect,) = report.effects
    assert effect["name"] == "quadratic_drag" and not report.unexplained
    lo, hi = effect["ci95"]["c"]
    assert lo <= effect["coefficients"]["c"] <= hi
    assert report.whiteness["residual_to_noise"] == pytest.approx(1.0, abs=0.1)
    assert report.extended["multi_step_sup_error"] < report.baseline["multi_step_sup_error"]
    assert report.gain["ssm_distance"] > 0 and report.flights == {"fit": 24, "held_out": 8}
    from reachsafe.identification import summary  # shown as its sentence in a terminal, a table in Jupyter
    assert repr(report) == summary(report) and "quadratic_drag" in report._repr_html_()


def test_effect_selector_is_an_estimator_whose_hyperparameters_decide():
    """``EffectSelector``: hyperparameters in the constructor, ``fit`` returns the selector with its learned
    ``effects_``; the defaults give identify_log's report to the bit, and a threshold no effect can pass names
    nothing (the same log, only the setting changed), which the report records under ``settings``."""
    from reachsafe.identification import EffectSelector, SelectionSettings, identify_log
    log = synthesize_flights(n_flights=16, seed=8, extra_acceleration=lambda z, v, t: -0.08 * v * np.abs(v))
    selector = EffectSelector(MODEL, seed=1)
    assert selector.fit(log) is selector
    assert selector.effects_ == ("quadratic_drag",) and selector.rejected_ == ()
    report, _ = identify_log(log, MODEL, seed=1)
    assert report.effects == selector.report_.effects and report.settings == vars(SelectionSettings())
    strict = EffectSelector(MODEL, seed=1, bic_threshold=1e9).fit(log)
    assert strict.effects_ == () and strict.report_.settings["bic_threshold"] == 1e9
    assert strict.get_params()["bic_threshold"] == 1e9 and "bic_threshold=1000000000.0" in repr(strict)
    for bad, message in (({"bic_treshold": 3}, "unknown selection setting.*bic_treshold"),
                         ({"threads": 0}, "threads must be an integer >= 1, got 0"),
                         ({"form_evidence": float("nan")}, "form_evidence must be a finite number"),
                         ({"held_out": 1.5}, "held_out must lie in")):
        with pytest.raises(rs.ReachsafeError, match=message):
            EffectSelector(MODEL, **bad)
    with pytest.raises(rs.ReachsafeError, match="unknown effect"):
        EffectSelector(MODEL, ["cubic_drag"])


def test_a_user_registered_effect_is_found():
    """A user's own hypothesis, cubic drag -c v^3, registered next to the catalog, wins over the catalog's."""
    from reachsafe.cases.quadrotor import register_effect, unregister_effect
    from reachsafe.identification import Effect
    register_effect(Effect("cubic_drag", ("c",), ((0.0,),), ((-1.0, 1.0),), ("s^2/m^2",),
                           lambda p, z, vz, thrust, t, k: -p[0] * vz ** 3, "drag growing with v^3"))
    try:
        log = synthesize_flights(n_flights=30, seed=6, extra_acceleration=lambda z, v, t: -0.12 * v ** 3)
        identifier, fit, _ = identify(log)
        assert fit.active == ("cubic_drag",)
        assert identifier.coefficients(fit, "cubic_drag")["c"] == pytest.approx(0.12, rel=0.1)
        with pytest.raises(rs.ReachsafeError, match="already in the catalog"):
            register_effect(Effect("cubic_drag", ("c",), ((0.0,),), ((-1.0, 1.0),), ("1",),
                                   lambda p, z, vz, thrust, t, k: 0 * z, "duplicate"))
    finally:
        unregister_effect("cubic_drag")


def test_a_candidate_whose_fit_diverges_is_reported_not_fatal():
    """A user's effect whose simulation blows up from every start (here: always) cannot be tested by the data:
    the identification goes on without it, names what the data show, and says which candidate it could not
    fit, instead of stopping the whole run."""
    from reachsafe.cases.quadrotor import register_effect, unregister_effect
    from reachsafe.identification import Effect, identify_log, summary
    register_effect(Effect("blow_up", ("b",), ((0.0,),), ((-1.0, 1.0),), ("1",),
                           lambda p, z, vz, thrust, t, k: jnp.exp(800.0 + p[0]) + 0.0 * z, "always diverges"))
    try:
        log = synthesize_flights(n_flights=30, seed=6, extra_acceleration=lambda z, v, t: -0.1 * v * np.abs(v))
        report, _ = identify_log(log, MODEL)
    finally:
        unregister_effect("blow_up")
    assert [e["name"] for e in report.effects] == ["quadratic_drag"]
    assert report.diverged == ["blow_up"]
    assert "not named: blow_up (every start of its fit diverged" in summary(report)


def test_every_fit_says_whether_it_converged():
    """The optimiser's status travels with the fit: one step of a lag fit is not a minimum, a full fit is."""
    log = synthesize_flights(n_flights=8, seed=6, lag_tau=0.05)
    data, sigma = TrajectoryData.of(log), noise_levels(log).sigma
    identifier = Identifier(MODEL, effects=("actuator_lag",))
    short = identifier.fit(data, sigma, ("actuator_lag",), iterations=1)
    assert not short.converged and short.status == "iteration limit"
    full = identifier.fit(data, sigma, ("actuator_lag",))
    assert full.converged and full.status in ("converged", "stalled", "no descent")
    assert full.rss < short.rss


def test_an_unconverged_fit_names_nothing():
    """An optimiser that never reports convergence (as on a log whose fit runs out of iterations): selection
    still runs, but the report names no effect from the selected fit and says why, instead of naming what a
    half-finished fit shows. With the real optimiser the same log names its effects."""
    from reachsafe.identification import identify_log, summary
    from reachsafe.identification.lsq import levenberg_marquardt
    log = synthesize_flights(n_flights=24, seed=5, lag_tau=0.08, extra_acceleration=lambda z, v, t: -0.3 * v)
    assert identify_log(log, MODEL)[0].effects

    def never_converges(*args):
        return (*levenberg_marquardt(*args)[:3], "iteration limit")
    report, _ = identify_log(log, MODEL, optimiser=never_converges)
    assert report.effects == [] and report.unexplained
    assert report.not_converged[0]["status"] == "iteration limit" and report.not_converged[0]["effects"]
    assert "did not converge" in summary(report)


def test_a_diverging_first_start_never_stands_for_the_fit():
    """A start whose simulation is not finite is skipped: the fit comes from the finite starts after it (an
    effect whose first starting row overflows the simulation, its second the drag it is)."""
    from reachsafe.cases.quadrotor import register_effect, unregister_effect
    log = synthesize_flights(n_flights=8, seed=6, extra_acceleration=lambda z, v, t: -0.3 * v)
    data, sigma = TrajectoryData.of(log), noise_levels(log).sigma
    def fragile(p, z, vz, thrust, t, k):  # a linear drag, whose simulation overflows for c above 100
        return -p[0] * vz * jnp.where(p[0] > 100.0, jnp.exp(p[0] * 10.0), 1.0)
    register_effect(Effect("fragile_drag", ("c",), ((400.0,), (0.0,)), ((-500.0, 500.0),), ("1/s",), fragile,
                           "a drag that overflows"))
    try:
        identifier = Identifier(MODEL, effects=("fragile_drag",))
        fit = identifier.fit(data, sigma, ("fragile_drag",))
    finally:
        unregister_effect("fragile_drag")
    reference = Identifier(MODEL, effects=("linear_drag",)).fit(data, sigma, ("linear_drag",))
    assert np.isfinite(fit.rss) and fit.converged and fit.status != "diverged"
    assert fit.rss == pytest.approx(reference.rss, rel=1e-3)


def test_sandwich_intervals_cover_the_true_coefficient_about_95_percent_of_the_time():
    """Coverage of the nominal 95 % sandwich interval over 100 independent synthetic logs (6 flights each,
    so 6 clusters: the hard case; normal quantiles gave 80 %, Student's t with 5 degrees of freedom 89 %)."""
    from reachsafe.identification.selection import sandwich
    identifier, c, hits = Identifier(MODEL, effects=("linear_drag",)), 0.3, 0
    for seed in range(100):
        log = synthesize_flights(n_flights=6, seed=1000 + seed, extra_acceleration=lambda z, v, t: -c * v)
        data, sigma = TrajectoryData.of(log), noise_levels(log).sigma
        fit = identifier.fit(data, sigma, ("linear_drag",))
        lo, hi = sandwich(identifier, data, sigma, fit)["linear_drag"]["c"]
        hits += lo <= c <= hi
    assert 88 <= hits <= 99


def test_selection_finds_the_best_set_a_brute_force_search_finds():
    """Path independence against brute force: every set of at most as many effects as selected, each fitted
    from all its starts and forms, none plausible fits better than the selected set (the exhaustive check and
    the swap moves make the greedy path unable to miss it), and the forms are those the brute force picks."""
    import itertools

    from reachsafe.identification.selection import implausible
    log = synthesize_flights(n_flights=12, seed=23, lag_tau=0.06,
                             extra_acceleration=lambda z, v, t: -0.3 * v)
    data, sigma = TrajectoryData.of(log), noise_levels(log).sigma
    identifier = Identifier(MODEL)
    chosen = select(identifier, data, sigma)
    assert sorted(chosen.fit.active) == ["actuator_lag", "linear_drag"]
    fits = [identifier.fit(data, sigma, names) for size in range(1, len(chosen.fit.active) + 1)
            for names in itertools.combinations(identifier.candidates, size)]
    best = min((f for f in fits if implausible(identifier, f) is None), key=lambda f: f.bic)
    assert sorted(best.active) == sorted(chosen.fit.active)
    assert best.bic >= chosen.fit.bic - 1.0
    assert {n: identifier.form(best, n) for n in best.active} == {n: identifier.form(chosen.fit, n)
                                                                   for n in chosen.fit.active}


def test_the_report_does_not_depend_on_how_many_fits_run_at_once():
    """Fits, and a fit's starts, run ``threads`` at a time, and the base model's held-out errors while selection
    runs: the report is the same to the bit on one thread as on three (a lag has several forms, so its fits
    have several starts)."""
    from reachsafe.identification import identify_log
    drag = lambda z, v, t: -0.1 * v * np.abs(v)  # noqa: E731
    log = synthesize_flights(n_flights=16, seed=9, lag_tau=0.05, extra_acceleration=drag)
    one, three = (identify_log(log, MODEL, threads=threads)[0].to_json() for threads in (1, 3))
    for report in (one, three):
        report.pop("seconds"), report["settings"].pop("threads")
    assert [e["name"] for e in one["effects"]] == ["actuator_lag", "quadratic_drag"]
    assert one == three


def test_a_fit_continued_after_selection_reports_its_own_intervals():
    """A selected fit that ran out of iterations is continued before its evidence and intervals are computed:
    where the continuation converges, the effects are named with the coefficients of the continued fit and
    intervals centred on them (sandwich intervals are symmetric), not the intervals of the half-finished fit.
    Here every fit of selection stops after one step; only the continuation runs the real optimiser."""
    from reachsafe.identification import identify_log
    from reachsafe.identification.lsq import MAX_ITERATIONS, levenberg_marquardt as optimise
    log = synthesize_flights(n_flights=24, seed=5, lag_tau=0.08, extra_acceleration=lambda z, v, t: -0.3 * v)
    full, _ = identify_log(log, MODEL)

    def short(cost, linearised, q, x0, lo, hi, iterations=MAX_ITERATIONS):
        if iterations > MAX_ITERATIONS:  # the continuation
            return optimise(cost, linearised, q, x0, lo, hi, iterations)
        return (*optimise(cost, linearised, q, x0, lo, hi, 1)[:3], "iteration limit")
    report, _ = identify_log(log, MODEL, optimiser=short)
    assert report.not_converged == [] and report.effects
    assert {e["name"] for e in report.effects} <= {e["name"] for e in full.effects}
    for effect in report.effects:
        reference = next(e for e in full.effects if e["name"] == effect["name"])
        for p, value in effect["coefficients"].items():
            assert sum(effect["ci95"][p]) / 2 == pytest.approx(value, rel=1e-9, abs=1e-12)
            assert value == pytest.approx(reference["coefficients"][p], rel=1e-2)


def test_a_form_is_refused_only_for_its_own_unresolved_parameter():
    """The form test looks at the parameters the form adds: an asymmetric lag whose spin-down constant the data
    fix is taken even when a gain error and a bias in the same fit are one number to the data (they correlate
    -0.99 or more, and their intervals are wide): the command form is not kept for that."""
    log = synthesize_flights(n_flights=16, seed=12, lag_tau=0.03, lag_tau_down=0.08)
    data, sigma = TrajectoryData.of(log.windows(3.0)), noise_levels(log).sigma
    identifier = Identifier(MODEL)
    active = ("actuator_lag", "gravity_bias", "thrust_gain")
    command, asymmetric = (identifier.fit(data, sigma, active, forms={"actuator_lag": j}) for j in (0, 2))
    rho = identifier.correlation(data, sigma, asymmetric)
    names = [f"{n}.{q}" for n in asymmetric.active for q in identifier.coefficients(asymmetric, n)]
    assert abs(rho[names.index("gravity_bias.b"), names.index("thrust_gain.delta_k")]) >= 0.99
    assert identifier.coefficients(asymmetric, "actuator_lag")["tau_down"] == pytest.approx(0.08, rel=0.1)
    assert identifier.settings.form_wins(identifier, data, sigma, command, asymmetric)


def test_an_unexplained_residual_points_at_the_logged_signal_behind_it():
    """A disturbance driven by a logged battery voltage (no catalog effect takes a logged signal) leaves the report
    unexplained, and its first lead is that voltage; a logged column of noise is not a lead, and a logged copy of
    a state the model already uses scores nothing."""
    from reachsafe.identification import identify_log

    def vbat(t):
        return 3.8 + 0.15 * np.sin(2 * np.pi * 0.7 * t + 0.5)
    log = synthesize_flights(n_flights=16, seed=11, extra_acceleration=lambda z, v, t: 4.0 * (vbat(t) - 3.8))
    columns = log.to_columns()
    rng = np.random.default_rng(0)
    columns["pm.vbat"] = vbat(columns["t"]) + 0.002 * rng.standard_normal(len(columns["t"]))
    columns["noise"] = rng.standard_normal(len(columns["t"]))
    columns["z_copy"] = columns["z"].copy()
    report, _ = identify_log(from_columns(columns, MODEL, saturated="use"), MODEL)
    assert report.unexplained and report.leads
    first = report.leads[0]
    assert first["signal"].startswith("pm.vbat") and first["state"] == "vz" and first["partial_correlation"] < 0
    others = [lead for lead in report.leads if not lead["signal"].startswith("pm.vbat")]
    assert all(abs(lead["partial_correlation"]) < abs(first["partial_correlation"]) / 3 for lead in others)
    assert not any(lead["signal"] == "z_copy" for lead in report.leads)
    assert "it follows most" in rs.identification.summary(report)
