import json
import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, check_report_in_browser

from reachsafe import cli
from reachsafe.cases.quadrotor import synthesize_flights

REQUIRED = {"settings", "references", "eps", "beta", "n_samples", "d_a", "d_a2", "d_b", "area",
            "contained", "witnesses", "timings", "leak", "guarantee", "d_b_informative"}


def test_quadrotor_command_writes_results_and_figure(tmp_path, coarse_grid_file):
    out = tmp_path / "opt"
    code = cli.main(["quadrotor", "--case", "optimistic", "--grid", str(coarse_grid_file), "--samples", "400",
                     "--out", str(out), "--quiet"])
    assert code == 0
    r = json.loads((out / "results.json").read_text())
    assert REQUIRED <= set(r)
    assert set(r["area"]) >= {"E_S", "E_spec_0", "E_spec_d_a2", "E_spec_d_b"}
    assert set(r["contained"]) >= {"E_spec_0_in_E_S", "E_spec_d_b_in_E_S", "E_spec_d_a2_in_E_S"}
    assert set(r["leak"]) >= {"E_spec_0", "E_spec_d_b"} and set(r["guarantee"]) >= {"fresh_samples",
                                                                                     "exceed_fraction"}
    assert r["n_samples"] == 400 and r["settings"]["k_model"] == pytest.approx(13.2)
    assert r["d_b"] > 0 and r["d_a2"] > r["d_b"] and not r["contained"]["E_spec_0_in_E_S"]
    assert r["area"]["E_spec_d_b"] > r["area"]["E_spec_d_a2"]
    assert set(r["shift_check"]) == {"d_a2", "d_b", "d_b_informative"}
    assert all(s["max_value_difference"] < 1e-3 for s in r["shift_check"].values())
    assert len(r["area_curve"]["d"]) == len(r["area_curve"]["area"]) > 10
    assert r["leak"]["E_spec_d_b"] < r["leak"]["E_spec_0"]
    assert r["witnesses"] and all(w["distance"] > 0 for w in r["witnesses"])
    assert (out / "figure.png").stat().st_size > 10_000
    seen = check_report_in_browser(out)  # report.html: figures, headline, one card per witness
    assert len(seen["cards"]) == len(r["witnesses"]) > 0 and len(seen["images"]) >= 2
    assert cli.main(["report", str(out)]) == 0 and (out / "report.html").stat().st_size > 100_000


def test_falsify_adds_the_worst_pair_and_its_certified_set(tmp_path, coarse_grid_file):
    """--falsify: d_f from the search (its executions within the budget), E_spec(max(d_b, d_f)) with its area
    and leak, the witness in results.json and in the figure's third panel."""
    out = tmp_path / "falsified"
    code = cli.main(["quadrotor", "--case", "optimistic", "--grid", str(coarse_grid_file), "--samples", "200",
                     "--falsify", "120", "--out", str(out), "--quiet"])
    assert code == 0
    r = json.loads((out / "results.json").read_text())
    f = r["falsification"]
    assert f["executions"] == 120 and f["method"] == "cma" and r["d_f"] == f["d_f"] == f["best"]["distance"]
    assert r["d_f"] > r["d_b"] and r["timings"]["falsification"] > 0
    assert r["area"]["E_spec_d_f"] < r["area"]["E_spec_d_b"] and r["leak"]["E_spec_d_f"] <= r["leak"]["E_spec_d_b"]
    assert f["best"]["violation_time"] >= 0 and len(f["best"]["system_outputs"]) == 101
    assert (out / "falsification.png").stat().st_size > 10_000  # best d against executions, beside i.i.d. samples
    code = cli.main(["quadrotor", "--case", "optimistic", "--grid", str(coarse_grid_file), "--samples", "200",
                     "--out", str(tmp_path / "plain"), "--quiet"])
    assert code == 0  # without --falsify: the same estimates, nothing of the search
    base = json.loads((tmp_path / "plain" / "results.json").read_text())
    assert "d_f" not in base and "falsification" not in base
    assert all(base[k] == r[k] for k in ("d_a", "d_a2", "d_b", "d_b_informative"))


def test_experiment_script_runs_both_cases(tmp_path, coarse_grid_file):
    result = subprocess.run([sys.executable, str(ROOT / "experiments" / "quadrotor_figures.py"), "--grid",
                             str(coarse_grid_file), "--samples", "200", "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    conservative = json.loads((tmp_path / "conservative" / "results.json").read_text())
    assert conservative["d_b"] == 0.0 and conservative["contained"]["E_spec_0_in_E_S"]
    assert "optimistic" in result.stdout and "d_a2" in result.stdout


@pytest.mark.parametrize("args, message", [
    (["quadrotor", "--case", "reckless"], "invalid choice: 'reckless'"),
    (["quadrotor", "--case", "optimistic", "--eps", "1.5"], "eps must lie in the open interval (0, 1), got 1.5"),
    (["quadrotor", "--case", "optimistic", "--beta", "0"], "beta must lie in the open interval (0, 1), got 0.0"),
    (["quadrotor", "--case", "optimistic", "--eps", "nan"], "eps must be a finite number"),
    (["quadrotor", "--case", "optimistic", "--samples", "0"], "number of samples must be a positive integer"),
    (["quadrotor", "--case", "optimistic", "--grid", "/nonexistent/grid.toml"], "cannot read grid file"),
    (["quadrotor", "--case", "optimistic", "--falsify", "0"], "falsification budget must be a positive integer"),
    (["quadrotor", "--case", "optimistic", "--falsify", "10", "--falsify-method", "bayes"], "invalid choice"),
])
def test_bad_input_gives_one_line_and_exit_2(args, message, tmp_path):
    result = subprocess.run([sys.executable, "-m", "reachsafe.cli", *args, "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in result.stderr


def test_grid_that_does_not_cover_x0_is_rejected(tmp_path, capsys):
    grid = tmp_path / "small.toml"
    grid.write_text('lo = [0.4, -3.5]\nhi = [2.6, 4.5]\nshape = [41, 41]\nnames = ["z", "v_z"]\n')
    assert cli.main(["quadrotor", "--case", "conservative", "--grid", str(grid), "--out", str(tmp_path)]) == 2
    assert "does not cover X0 with margin in z" in capsys.readouterr().err


def test_identify_example_writes_a_report(tmp_path):
    """experiments/identify_example.py: logs with hidden quadratic drag and lag, through ``reachsafe identify``."""
    out = tmp_path / "ident"
    result = subprocess.run([sys.executable, str(ROOT / "experiments" / "identify_example.py"), "--flights", "24",
                             "--boot", "3", "--grid-points", "31", "--out", str(out)],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert sorted(e["name"] for e in report["effects"]) == ["actuator_lag", "quadratic_drag"]
    assert all(set(e) >= {"name", "coefficients", "ci95", "evidence"} for e in report["effects"])
    assert set(report) >= {"effects", "unexplained", "baseline", "extended", "gain", "safe_set_area"}
    assert set(report["baseline"]) >= {"one_step_rmse", "multi_step_sup_error"}
    assert report["safe_set_area"]["extended"]["E_spec_d"] > report["safe_set_area"]["base"]["E_spec_d"]
    assert "cause: " in result.stdout and (out / "figure.png").stat().st_size > 10_000
    check_report_in_browser(out)


def test_identify_names_only_the_candidates_asked_for(tmp_path, capsys):
    """``--candidates``: a log with a hidden quadratic drag, searched among the drags alone."""
    synthesize_flights(n_flights=6, seed=21, extra_acceleration=lambda z, v, t: -0.1 * v * np.abs(v)) \
        .write_csv(tmp_path / "f.csv")
    out = tmp_path / "ident"
    assert cli.main(["identify", str(tmp_path / "f.csv"), "--saturated", "use", "--no-safe-sets",
                     "--candidates", "quadratic_drag", "linear_drag", "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert [e["name"] for e in report["effects"]] == ["quadratic_drag"]
    assert cli.main(["identify", str(tmp_path / "f.csv"), "--candidates", "drag", "--out", str(out)]) == 2
    assert "--candidates names 'drag', not an effect of model 'quadrotor-vertical' (its catalog: actuator_lag" \
        in capsys.readouterr().err


@pytest.mark.parametrize("content, message", [
    ("trajectory,t,z,u\n0,0,1,0.5\n", "lacks column(s) ['vz']"),
    ("trajectory,t,z,vz,u\n0,0,1,0,abc\n", "row 2, column 'u': not a number"),
])
def test_identify_bad_log_gives_one_line_and_exit_2(tmp_path, content, message):
    data = tmp_path / "bad.csv"
    data.write_text(content)
    result = subprocess.run([sys.executable, "-m", "reachsafe.cli", "identify", str(data), "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=120)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and message in lines[0]


def test_black_box_run_on_workers_resumes_and_refuses_other_settings(tmp_path, coarse_grid_file, capsys):
    """``--black-box --workers 2``: the Python simulator on a 2-process Dask cluster (the same numbers as the
    vectorised system: tests/test_executors.py); a second run resumes from the checkpoints (no system
    executions) to the same results.json, and a run with another seed is refused with one sentence."""
    out = tmp_path / "bb"
    common = ["quadrotor", "--case", "optimistic", "--grid", str(coarse_grid_file), "--samples", "40", "--quiet"]
    assert cli.main(common + ["--black-box", "--workers", "2", "--out", str(out)]) == 0
    first = json.loads((out / "results.json").read_text())
    assert first["d_b"] > 0 and first["counts"]["spec"]["oracle_failures"] == 0
    checkpoints = sorted(p.name for p in (out / "checkpoint").glob("*.jsonl"))
    assert checkpoints == ["d_a.jsonl", "d_a2.jsonl", "d_b.jsonl", "d_b_informative.jsonl", "guarantee.jsonl"]
    recorded = {p.name: p.read_bytes() for p in (out / "checkpoint").glob("*.jsonl")}
    assert cli.main(common + ["--black-box", "--out", str(out)]) == 0
    # every execution appends its line to a checkpoint: files unchanged = no sample was run again
    assert {p.name: p.read_bytes() for p in (out / "checkpoint").glob("*.jsonl")} == recorded
    again = json.loads((out / "results.json").read_text())
    untimed = lambda result: {k: re.sub(r"total [0-9.]+ s", "", v) if k == "summary" else v  # noqa: E731
                              for k, v in result.items() if k not in ("timings", "provenance")}
    assert untimed(again) == untimed(first)
    capsys.readouterr()
    assert cli.main(common + ["--black-box", "--seed", "7", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "was made with other settings (differing: seed)" in err[0]
    assert (out / "area-curve.png").stat().st_size > 10_000


def test_report_of_a_folder_without_results_is_one_sentence(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds neither results.json (a study) nor report.json (identify)" in err[0]
    (tmp_path / "results.json").write_text("{not json")
    assert cli.main(["report", str(tmp_path)]) == 2 and "cannot read" in capsys.readouterr().err


def test_output_folder_is_checked_before_computing(tmp_path, capsys):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    assert cli.main(["running-example", "--out", str(blocked / "sub")]) == 2
    assert "cannot write results to" in capsys.readouterr().err


def test_every_case_offered_through_the_entry_points_is_a_command():
    from reachsafe import plugins
    parser = cli.build_parser()
    choices = next(a for a in parser._actions if a.dest == "command").choices
    cases = plugins.cases()
    expected = {"quadrotor", "running-example", "lane-keeping", "rotorpy-loop", "quadrotor-3d"}
    assert expected <= set(cases) <= set(choices)
    assert {"identify", "report"} <= set(choices)
    assert set(plugins.models()) == {"quadrotor-vertical", "quadrotor-horizontal"}
