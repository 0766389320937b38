"""Bad input gets one clear sentence or a reported outcome, and one bad row never changes a finding: a test per
class of defect."""

import dataclasses
import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from conftest import problem

import reachsafe as rs
from reachsafe import cli, scenario
from reachsafe.cases import quadrotor as q
from reachsafe.identification import from_columns, identify_log, noise_levels, read_log, summary

MODEL = q.VerticalFlight(k=12.0)


@pytest.fixture(scope="module")
def thrust_loss_log():
    """A true 10 % thrust loss: the clean finding is thrust_gain with delta_k about -1.2."""
    return q.synthesize_flights(n_flights=24, duration=2.0, seed=3, thrust_factor=lambda z, t: 0.9 + 0 * z)


def named(report):
    return [e["name"] for e in report.effects]


def test_periodic_grids_are_checked_for_coverage_too():
    periodic = rs.GridSpec(lo=(1.0, -1.0), hi=(2.0, 1.0), shape=(41, 41), periodic=(0, 1))
    with pytest.raises(rs.ReachsafeError, match="periodic dimension"):
        rs.ModelSafeSets(q.VerticalQuadrotor(), periodic, q.quadrotor_spec(), 100, (q.X0_LO, q.X0_HI))


def test_glitch_rows_never_change_the_finding(thrust_loss_log):
    clean, _ = identify_log(thrust_loss_log, MODEL, n_boot=2)
    assert named(clean) == ["thrust_gain"] and clean.glitches == []
    x = [xi.copy() for xi in thrust_loss_log.x]
    x[0][50, 0], x[7][120, 0], x[13][3, 1] = 1000.0, 1e300, -7e5
    corrupted = dataclasses.replace(thrust_loss_log, **{"x": tuple(x)})
    report, _ = identify_log(corrupted, MODEL, n_boot=2)
    assert named(report) == named(clean)
    assert report.effects[0]["coefficients"]["delta_k"] == pytest.approx(
        clean.effects[0]["coefficients"]["delta_k"], rel=0.02)
    assert sorted((g["trajectory"], g["channel"]) for g in report.glitches) == [(0.0, "z"), (7.0, "z"),
                                                                                   (13.0, "vz")]
    assert all(np.isfinite(getattr(report, m)["multi_step_rmse"]) for m in ("baseline", "extended"))
    assert "3 glitch row(s) excluded" in summary(report)
    with pytest.raises(rs.ReachsafeError, match="3 glitch row"):
        identify_log(corrupted, MODEL, n_boot=2, refuse_glitches=True)


def test_quantised_and_noise_free_channels_get_a_floor_and_a_note(thrust_loss_log):
    quantised = dataclasses.replace(thrust_loss_log, **{"x": tuple(
        np.stack([np.round(x[:, 0], 2), np.round(x[:, 1], 1)], 1) for x in thrust_loss_log.x)})
    report, _ = identify_log(quantised, MODEL, n_boot=2)  # warnings are errors in this suite: none is raised
    assert any("noise on vz" in note and "quantised to 0.1" in note for note in report.notes)
    assert np.isfinite(report.baseline["multi_step_rmse"]) and named(report) == ["thrust_gain"]
    grounded = dataclasses.replace(quantised, x=tuple(np.stack([x[:, 0], 0 * x[:, 1]], 1) for x in quantised.x))
    noise = noise_levels(grounded)  # a constant channel (a vehicle resting on the floor)
    assert np.all(noise.sigma > 0) and any("noise on vz" in n and "noise-free" in n for n in noise.notes)
    silent = q.synthesize_flights(n_flights=12, duration=1.0, seed=4, noise=(0.0, 0.0))
    report, _ = identify_log(silent, MODEL, n_boot=2)
    # nothing is named whose own evidence fails the selection's thresholds
    assert all(e["evidence"]["bic_drop"] >= 10 and e["evidence"]["residual_reduction"] >= 0.02
               for e in report.effects)


@pytest.mark.parametrize("text, message", [
    ("trajectory,t,z,z,u\n0,0,1,1,0.5\n", "names column 'z' twice"),
    ("trajectory,t,z,vz,u\n0,0,1,0,0.5,7\n", "row 2: 6 fields, the header has 5"),
    ("trajectory,t,z,vz,u\n0,0,1,0\n", "row 2: 4 fields, the header has 5"),
    ("trajectory,,z,vz,u\n0,0,1,0,0.5\n", "lacks column(s) ['t']"),
    ("\ufefftrajectory,t,z,vz\n0,0,1,0\n", "lacks column(s) ['u']"),
    ("trajectory,t,z,vz,u\n0,0,1,0," + "9" * 5000 + "x\n", "not a number: '99999"),
])
def test_malformed_csv_is_named(tmp_path, text, message):
    path = tmp_path / "log.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(rs.ReachsafeError) as err:
        read_log(path, MODEL)
    assert message in str(err.value) and len(str(err.value)) < 300


def test_binary_and_non_utf8_files_get_one_short_sentence(tmp_path):
    path = tmp_path / "log.csv"
    path.write_bytes(bytes(range(256)) * 50)
    with pytest.raises(rs.ReachsafeError, match="binary data") as err:
        read_log(path, MODEL)
    assert len(str(err.value)) < 300
    path.write_bytes("trajectory,t,z,vz,u\n0,0,1,0,0.5 é\n".encode("latin-1"))
    with pytest.raises(rs.ReachsafeError, match="not UTF-8"):
        read_log(path, MODEL)


def test_npz_columns_are_validated(tmp_path):
    good = {"trajectory": np.zeros(50), "t": np.arange(50) * 0.01, "z": np.ones(50), "vz": np.zeros(50),
            "u": np.full(50, 0.8)}
    cases = [({**good, "trajectory": np.array(["a"] * 50)}, "values of type <U1, numbers needed"),
             ({**good, "z": np.ones((50, 2))}, "shape (50, 2), one value per row needed"),
             ({**good, "t": np.asarray(3.0)}, "shape (), one value per row needed")]
    for columns, message in cases:
        np.savez(tmp_path / "log.npz", **columns)
        with pytest.raises(rs.ReachsafeError, match=message.replace("(", r"\(").replace(")", r"\)")):
            read_log(tmp_path / "log.npz", MODEL)
    np.save(tmp_path / "single.npy", np.zeros(3))
    (tmp_path / "single.npy").rename(tmp_path / "single.npz")
    with pytest.raises(rs.ReachsafeError, match="single NumPy array, not an NPZ archive"):
        read_log(tmp_path / "single.npz", MODEL)
    with zipfile.ZipFile(tmp_path / "broken.npz", "w") as z:
        z.writestr("z.npy", b"not an array")
    with pytest.raises(rs.ReachsafeError, match="broken.npz"):
        read_log(tmp_path / "broken.npz", MODEL)


def test_short_trajectories_are_refused_or_evaluated_on_shorter_windows(thrust_loss_log):
    short = thrust_loss_log.subset(range(6))
    cut = dataclasses.replace(short, **{"t": tuple(t[:30] for t in short.t),
                             "x": tuple(x[:30] for x in short.x), "u": tuple(u[:30] for u in short.u)})
    columns = cut.to_columns()
    with pytest.raises(rs.ReachsafeError, match="the longest, 30 samples"):
        from_columns(columns, MODEL)
    medium = dataclasses.replace(short, **{"t": tuple(t[:60] for t in short.t),
                                "x": tuple(x[:60] for x in short.x), "u": tuple(u[:60] for u in short.u)})
    report, _ = identify_log(medium, MODEL, n_boot=2)
    assert report.baseline["window_s"] == pytest.approx(0.6)


def test_void_and_weak_guarantees_are_said_and_recorded():
    assert rs.metrics.eps_for(2964, 1e-320) == pytest.approx(2 * (736.8 + 1) / 2964, rel=1e-3)  # no overflow to inf
    assert "guarantees nothing" in scenario.guarantee_warnings(5, rs.metrics.eps_for(5, 1e-6), 1e-6)[0]
    assert "weak" in scenario.guarantee_warnings(200, rs.metrics.eps_for(200, 1e-6), 1e-6)[0]
    assert scenario.guarantee_warnings(2964, 0.01, 1e-6) == []
    with pytest.raises(rs.ReachsafeError, match="exceed the limit of 1000000"):
        scenario.scenario_size(eps=1e-300)
    with pytest.raises(rs.ReachsafeError, match="more samples than can be counted"):
        rs.metrics.sample_count(5e-324, 1e-6)
    assert scenario.scenario_size(n=2_000_000, allow_large=True)[0] == 2_000_000


def test_failure_messages_name_the_sample_index_in_every_variant():
    def broken(x0, policy, horizon):
        raise rs.SystemFailure("down")  # the system's own failure, on purpose: a violation on every sample
    for sampler in (rs.metrics.IidSampler(), rs.metrics.RunningMaxSampler()):
        est = rs.estimate(problem(13.2), broken, sampler=sampler, size=300, seed=0)
        named_indices = sorted(int(m.split(":")[0].removeprefix("sample ")) for m in est.failure_messages)
        assert named_indices == sorted(w.index for w in est.witnesses if w.oracle_failure)
        assert len(set(named_indices)) == len(named_indices) == est.oracle_failures > 0


@pytest.mark.parametrize("args, message", [
    (["--seed", "100000000000000000000"], "seed must be an integer in 0..4294967295"),
    (["--seed", "-1"], "seed must be an integer"),
    (["--eps", "1e-300"], "about 3.0e+301 samples (eps 1e-300, beta 1e-06) exceed the limit of 1000000"),
    (["--eps", "5e-324"], "more samples than can be counted"),
    (["--beta", "1e-320", "--samples", "5", "--workers", "0"], "number of workers must be a positive integer"),
    (["--sample-timeout", "-3"], "sample timeout must be positive"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "either --workers or --scheduler"),
])
def test_cli_rejects_bad_common_options_before_computing(tmp_path, args, message):
    result = subprocess.run([sys.executable, "-m", "reachsafe", "running-example", *args, "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=120)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and message in lines[0], result.stderr
    assert len(lines[0]) < 300  # one sentence, not a 300-digit number
    assert not (tmp_path / "results.json").exists()


def test_void_guarantee_is_a_warning_on_the_command_line_and_in_results(tmp_path):
    result = subprocess.run([sys.executable, "-m", "reachsafe", "running-example", "--samples", "5", "--quiet",
                             "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and "guarantees nothing" in result.stderr
    assert any("guarantees nothing" in w for w in json.loads((tmp_path / "results.json").read_text())["warnings"])


def test_identify_checks_its_output_folder_first(tmp_path, capsys):
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert cli.main(["identify", str(tmp_path / "missing.csv"), "--out", str(blocked / "out")]) == 2
    assert "cannot write results" in capsys.readouterr().err


def test_a_harness_bug_stops_the_run_instead_of_counting_as_violations():
    """The same exception with the same message on the first samples is the wrapper's bug, not the system's
    unsafety: the run stops saying so. A failure that depends on the sample is recorded as before."""
    def wrong_call(x0, policy, horizon):
        return policy(x0)  # forgets t: a TypeError on every sample

    def wrong_shape(x0, policy, horizon):
        return np.zeros((horizon, 1))
    for system in (wrong_call, wrong_shape):
        with pytest.raises(rs.errors.HarnessError, match="the first 3 samples all failed the same way"):
            rs.estimate(problem(13.2), system, size=50, seed=0)

    def sometimes(x0, policy, horizon):
        if x0[0] > 1.5:
            raise RuntimeError(f"motor fault at z = {x0[0]:.3f}")
        return q.PythonQuadrotor(12.0)(x0, policy, horizon)
    est = rs.estimate(problem(13.2), sometimes, size=50, seed=0)
    assert 0 < est.oracle_failures < 50


def test_the_controller_failing_is_a_harness_error_not_a_violation():
    """reachsafe's own policy raising (here: an observation of the wrong size) stops the run, on every
    execution path, with a sentence that says whose bug it is."""
    def wrong_observation(x0, policy, horizon):
        return np.array([[x0[0]]] * (horizon + 1)) + 0 * policy(np.zeros(5), 0)[0]
    for executor in (None, rs.Workers.threads(2)):
        with pytest.raises(rs.errors.HarnessError, match="the controller failed at step t = 0"):
            rs.estimate(problem(13.2), rs.oracles.CallableOracle(wrong_observation, executor=executor), size=20, seed=0)
        if executor is not None:
            executor.close()


def test_no_stage_can_replace_a_number_of_results_json():
    """Each stage's output sits under the stage's own name; a name results.json already has (run_study's own keys,
    a metric's, another stage's) is refused when the study is made, so no number can silently replace another."""
    quadrotor, system = problem(13.2), q.VerticalQuadrotor(k=12.0)
    keep = rs.Stage("keep", lambda context: {"d_b": 2 * context.estimates["d_b"].value})
    for taken in ("area", "d_b", "d_f", "settings", "keep"):
        with pytest.raises(rs.ReachsafeError, match=f"may not be named '{taken}'"):
            rs.Study("tiny", quadrotor, system, metrics=("d_b",), safe_sets_at=(), guarantee_check=False,
                     stages=(keep, rs.Stage(taken, lambda context: {})))
    with pytest.raises(rs.ReachsafeError, match="must be an identifier"):
        rs.Stage("two words", lambda context: {})
    study = rs.Study("tiny", quadrotor, system, metrics=("d_b",), safe_sets_at=(), guarantee_check=False,
                     settings={"seed": "a setting"}, stages=(keep,))
    r = rs.run_study(study, 20, rs.RunSettings(seed=4)).to_json()
    assert r["seed"] == 4 and r["settings"]["seed"] == "a setting" and r["keep"]["d_b"] == 2 * r["d_b"]


def test_run_settings_refuse_a_bad_value_before_any_solve():
    """A bad seed, budget or method is named when the settings are made; run_study takes RunSettings only, and
    a study that cannot be falsified is refused before its level sets."""
    for bad, match in (({"seed": -1}, "-1"), ({"seed": 1.5}, "1.5"), ({"falsify": 0}, "falsification budget"),
                       ({"falsify_method": "grid"}, "'grid'")):
        with pytest.raises(rs.ReachsafeError, match=match):
            rs.RunSettings(**bad)
    study = rs.Study("tiny", problem(13.2), q.VerticalQuadrotor(k=12.0), metrics=("d_a",), safe_sets_at=(),
                     guarantee_check=False)
    with pytest.raises(rs.ReachsafeError, match="must be RunSettings, got {'seed': 1}"):
        rs.run_study(study, 20, {"seed": 1})
    with pytest.raises(rs.ReachsafeError, match="needs d_b"):
        rs.run_study(study, 20, rs.RunSettings(falsify=10))
    assert rs.RunSettings(checkpoint_dir="here").checkpoint_dir.name == "here"


def test_a_long_process_drops_its_compiled_programs_before_the_memory_map_limit():
    """XLA maps each compiled program's code on its own and JAX keeps every program, so a sweep identifying logs
    of many shapes in one process died inside LLVM ("Unable to allocate section memory") at the kernel's 65530
    memory maps after 28 logs. Near the limit the programs are dropped (studies and identification check before
    they compile), and the numbers computed again are the same."""
    import jax
    import jax.numpy as jnp

    from reachsafe.runtime import make_room_for_programs
    twice = jax.jit(lambda x: 2 * x)
    twice(jnp.ones(3))
    before = rs.estimate(problem(13.2), q.VerticalQuadrotor(k=12.0), size=100, seed=0)
    assert twice._cache_size() == 1 and not make_room_for_programs()  # a test process is far below the limit
    assert make_room_for_programs(limit=1) and twice._cache_size() == 0
    after = rs.estimate(problem(13.2), q.VerticalQuadrotor(k=12.0), size=100, seed=0)
    assert after.value == before.value and np.array_equal(after.distances, before.distances)
