"""Logs as vehicles record them: jittered clocks, gaps, row conditions, controls in physical units,
any rate, flights that start mid-manoeuvre, and the real Crazyflie logs in tests/data (MIT, see its LICENSE)."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from documented import prepare, run_documented

import reachsafe as rs
from reachsafe.cases.quadrotor import VerticalFlight, synthesize_flights
from reachsafe.identification import from_columns, identify_log, read_logs
from reachsafe.identification.quality import find_glitches

MODEL = VerticalFlight(12.0)
REAL = Path(__file__).parent / "data" / "crazyswarm2-tools"


def _columns(T=200, dt=0.01, jitter=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.cumsum(np.r_[0.0, dt * (1 + jitter * rng.uniform(-1, 1, T - 1))])
    return {"t": t, "z": 1 + 0.1 * np.sin(t), "vz": 0.1 * np.cos(t), "u": np.full(T, 0.8)}


def test_clock_jitter_is_accepted_and_each_sample_keeps_its_own_step():
    columns = _columns(jitter=0.02)
    log = from_columns(columns, MODEL)
    assert len(log) == 1 and np.array_equal(log.t[0], columns["t"])  # nothing resampled
    assert 0.015 < log.reading["jitter"] <= 0.025 and log.reading["gaps"] == 0  # relative to the median step
    data = rs.identification.TrajectoryData.of(log)
    assert np.allclose(data.steps[0, :-1], np.diff(columns["t"]))


def test_gaps_split_flights_and_short_pieces_are_counted():
    columns = _columns(T=300)
    columns["t"][150:] += 0.05  # a 60-ms gap (five dropped samples)
    columns["t"][280:] += 0.03  # another, leaving a 20-sample piece at the end
    log = from_columns(columns, MODEL)
    assert [len(t) for t in log.t] == [150, 130]
    assert log.reading["gaps"] == 2 and log.reading["short_segments"] == 1 and log.reading["short_rows"] == 20
    assert log.flights == (0.0, 0.0)  # two segments of one flight: held out together


def test_time_in_flight_counts_from_the_flights_start_in_every_segment_and_window():
    """A battery's sag depends on time in flight: after a gap, and in each multiple-shooting window, it goes on
    from the flight's first sample (windows do not restart it), even where a first piece is too short to use
    (a sag on a protocol-sweep log was named as three false effects when it restarted after such a piece)."""
    columns = _columns(T=700)
    columns["t"] += 100.0  # a logger's clock that does not start at 0
    columns["t"][400:] += 0.05
    log = from_columns(columns, MODEL)
    assert log.origins == (100.0, 100.0)
    windows = log.windows(1.5)
    data = rs.identification.TrajectoryData.of(windows)
    firsts = [t[0] - 100.0 for t in windows.t]
    assert len(firsts) > 2 and np.allclose(data.t[:, 0], firsts) and data.t[0, 0] == 0.0
    assert windows.subset([len(windows) - 1]).origins == (100.0,)
    columns["t"][20:] += 0.05  # a gap after 20 samples: that piece is too short to use, but the flight began there
    log = from_columns(columns, MODEL)
    assert log.reading["short_rows"] == 20 and log.t[0][0] > 100.0 and log.origins == (100.0, 100.0)


def test_row_condition_splits_a_flight_and_is_counted(tmp_path):
    columns = _columns(T=300)
    columns["airborne"] = np.ones(300)
    columns["airborne"][100:120] = 0
    columns["thrust_N"] = columns.pop("u") * 0.3
    path = tmp_path / "flight.csv"
    path.write_text(",".join(columns) + "\n" + "\n".join(",".join(repr(float(v)) for v in row)
                                                       for row in zip(*columns.values())))
    log = read_logs([path], MODEL, {"u": "thrust_N / 0.3"}, keep="airborne == 1")
    assert [len(t) for t in log.t] == [100, 180] and log.reading["outside_condition"] == 20
    assert np.allclose(log.u[0], 0.8)


@pytest.mark.parametrize("keep, control, message", [
    ("airborne ==", None, "row condition 'airborne ==' does not parse"),
    ("motors_on == 1", None, r"names column\(s\) \['motors_on'\]"),
    (None, "thrust_N.__class__", "Attribute is not allowed"),
    ("__import__('os')", None, "only the functions"),
])
def test_bad_expressions_get_one_sentence(tmp_path, keep, control, message):
    path = tmp_path / "flight.csv"
    path.write_text("t,z,vz,thrust_N,airborne\n" + "\n".join(f"{0.01 * i},1,0,0.2,1" for i in range(100)))
    with pytest.raises(rs.ReachsafeError, match=message):
        read_logs([path], MODEL, {"u": control or "thrust_N / 0.3"}, keep=keep)


def test_rates_outside_what_is_accepted_and_empty_conditions_are_refused():
    with pytest.raises(rs.ReachsafeError, match="outside the rates accepted"):
        from_columns(_columns(dt=0.1), MODEL)
    with pytest.raises(rs.ReachsafeError, match="has nothing usable: no row meets the row condition"):
        from_columns(_columns(), MODEL, keep=np.zeros(200, bool))
    keep = np.zeros(200, bool)
    keep[10:30] = True
    with pytest.raises(rs.ReachsafeError, match=r"no segment has 40 samples .* the longest, 20 samples, is flight 0, "
                                                r"rows 12 to 31"):
        from_columns(_columns(), MODEL, keep=keep)


def test_held_out_windows_are_the_horizon_in_seconds_at_any_rate():
    log = synthesize_flights(n_flights=12, duration=3.0, dt=0.004, seed=3)  # 250 Hz
    report, _ = identify_log(log, MODEL)
    assert report.baseline["window_s"] == pytest.approx(1.0, abs=0.005)
    assert report.effects == [] and report.glitches == []


def test_a_log_that_starts_mid_flight_gets_its_hidden_state_estimated():
    """A 50-ms command lag; every flight is cut 0.37 s after its start, so the thrust state is not settled on
    the first command (the old convention biased tau by several per cent)."""
    log = synthesize_flights(n_flights=30, seed=5, lag_tau=0.05, duration=3.4)
    cut = 37
    log = dataclasses.replace(log, t=tuple(t[cut:] for t in log.t), x=tuple(x[cut:] for x in log.x),
                              u=tuple(u[cut:] for u in log.u))
    report, _ = identify_log(log, MODEL)
    assert [e["name"] for e in report.effects] == ["actuator_lag"]
    assert report.effects[0]["coefficients"]["tau"] == pytest.approx(0.05, rel=0.02)


def test_real_crazyflie_logs_are_read_raw_and_few_rows_are_glitches():
    model = VerticalFlight(16.304, -9.81)
    log = read_logs(sorted(REAL.glob("log*.csv")), model, {"t": "t_s", "z": "z_m", "vz": "vz_mps",
                                                           "u": "thrust_cmd_N * R33 / 0.6"},
                    keep="airborne == 1 and z_m > 0.047")
    reading = log.reading
    assert reading["files"] == 5 and reading["rows"] == 19014 and len(log) == 5
    assert reading["rows_used"] + reading["outside_condition"] + reading["short_rows"] == reading["rows"]
    assert 0.01 < reading["jitter"] < 0.05 and reading["gaps"] == 0
    glitches, _ = find_glitches(log)
    assert len(glitches) < 0.005 * reading["rows_used"]


def test_real_crazyflie_logs_name_the_thrust_map_error(tmp_path):
    """The source: upgraded motors and propellers under the firmware's standard thrust map, hover at 0.23 N
    for a weight of 0.36 N. The model takes the command at face value (k = 0.6 N / 0.0368 kg). The documented
    command is the one checked; gravity rounded to -9.8 instead of its -9.81 names the same effects (one fit of
    each, in one test: each is a minute)."""
    folder, out = run_documented("crazyswarm2 logs", prepare(tmp_path))
    report = json.loads((folder / "report.json").read_text())
    named = [e["name"] for e in report["effects"]]
    confounded = [set(g["effects"]) for g in report["confounded"]]
    assert "thrust_gain" in named or {"thrust_gain", "gravity_bias"} in confounded
    assert "gravity_bias" not in named
    curve = next(iter([e["curve"] for e in report["effects"] if e["name"] == "thrust_gain"] +
                      [g["curve"] for g in report["confounded"] if "thrust_gain" in g["effects"]]))
    assert curve["range"][0] < 0.386 < curve["range"][1]
    hover = np.interp(0.386, curve["x"], curve["value"])  # the thrust curve at the hover command
    assert 1.45 < hover / (16.304 * 0.386) < 1.65  # relative to the model's: about 1.56
    assert abs(hover / 9.81 - 1) < 0.05  # the hover balance
    half = np.diff(np.array(curve["band"]), axis=1)[:, 0] / 2
    assert np.interp(0.386, curve["x"], half) < 0.02 * hover  # the band is narrow where the vehicle hovers
    assert curve["determined"] or "the curve is known only to its band" in out  # or the report says why not
    for e in report["effects"]:  # no named effect has an interval through its null value
        effect = MODEL.catalog[e["name"]]
        for p, null in zip(effect.params, effect.null):
            assert null is None or p not in e["ci95"] or not e["ci95"][p][0] <= null <= e["ci95"][p][1]
    assert report["gain"]["multi_step_rmse"] >= 0.5
    assert report["baseline"]["window_s"] == pytest.approx(1.0, abs=0.01)
    assert "1403 outside the row condition" in out
    leads = [lead["signal"] for lead in report["leads"]]  # what docs/cases/flight-logs.md reads from them
    assert report["unexplained"] and any(name in lead for lead in leads[:2] for name in ("R33", "roll", "pitch"))
    for e in report["effects"]:  # every effect named carries over to fit flights left out in turn
        assert e["carry_over"]["with"] < e["carry_over"]["without"] and e["carry_over"]["folds"] == 4, e["name"]
    assert "ground_effect" in [r["name"] for r in report["fits_only"]]  # better on the flights fitted only
    assert "fits these flights only: ground_effect" in out
    certificate = report["certificate"]  # whether the held-out flights respect the fitted flights' d
    assert certificate["verdict"] in ("respected", "exceeded", "undecided") and "certificate: d = " in out
    assert certificate["held_out_windows"] == report["extended"]["windows"] and certificate["fit_windows"] > 0
    # g = -9.8 or -9.81 is the same model to a user: the same effects named and the same ones grouped as
    # confounded (the fit above is the -9.81 one)
    model = VerticalFlight(16.304, -9.8)
    columns = {"t": "t_s", "z": "z_m", "vz": "vz_mps", "u": "thrust_cmd_N * R33 / 0.6"}
    rounded = identify_log(read_logs(sorted(REAL.glob("log*.csv")), model, columns,
                                     keep="airborne == 1 and z_m > 0.047"), model)[0]
    assert sorted((e["name"], e.get("form")) for e in rounded.effects) == \
        sorted((e["name"], e.get("form")) for e in report["effects"])
    assert sorted(sorted(g["effects"]) for g in rounded.confounded) == sorted(sorted(g) for g in confounded)


NANOBENCH = Path(__file__).parent / "data" / "nanobench"
NANOBENCH_COLUMNS = {"z": "pz", "vz": "vz", "u": "(motor_motor_m1 + motor_motor_m2 + motor_motor_m3 + motor_motor_m4)"
                     " / 4 / 65535 * cos(roll) * cos(pitch)"}


def test_repeated_flights_of_one_vehicle_agree_on_what_both_name():
    """NanoBench's two repetitions of one helix, identified one at a time with the battery and the horizontal
    speed as signals: the effects both name with a resolved law have overlapping 95 % intervals, and an effect
    one of them names that the other does not is accounted for in the other's report (not converged, fits
    those flights only, unresolved, only a shape mismatch, confounded or rejected): one flight each is a short
    log, and the answers need not be the same, but neither may drop an effect without saying why."""
    model = VerticalFlight(k=12.0, g=-9.81)
    reports = [identify_log(read_logs([NANOBENCH / f"B5_helix_slow_rep{r}.csv"], model, NANOBENCH_COLUMNS,
                                      keep="pz > 0.25", signals={"vbat": "pwr_pm_vbat",
                                                                 "vh": "sqrt(vx**2 + vy**2)"}), model)[0]
               for r in (1, 2)]
    named = [{e["name"]: e for e in report.effects} for report in reports]
    assert "translational_lift" in named[0], [list(n) for n in named]
    both = {name for name in set(named[0]) & set(named[1])
            if all(n[name].get("law_resolved", True) for n in named)}
    for name in both:
        for param in set(named[0][name]["ci95"]) & set(named[1][name]["ci95"]):
            (a, b), (c, d) = named[0][name]["ci95"][param], named[1][name]["ci95"][param]
            assert max(a, c) <= min(b, d), (name, param, (a, b), (c, d))
    for report, other in ((reports[0], named[1]), (reports[1], named[0])):
        said = {r["name"] for key in ("fits_only", "unresolved", "shape_only", "rejected")
                for r in getattr(report, key)}
        said |= {n for key in ("confounded", "not_converged") for g in getattr(report, key) for n in g["effects"]}
        missing = set(other) - {e["name"] for e in report.effects} - said
        assert not missing, (missing, report.effects)
