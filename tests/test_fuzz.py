"""Fuzzing (hypothesis, seeded, bounded): corrupted logs, corrupted grid files and random command-line values
either end in one sentence under 300 characters with exit status 2 and no traceback, or in exit status 0 with
the clean input's finding and every deviation reported."""

import json
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import reachsafe as rs
from reachsafe import cli
from reachsafe.cases import quadrotor as q

FUZZ = settings(max_examples=20, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def outcome(argv, capsys):
    """(exit status, stderr lines) of the command, run in this process."""
    capsys.readouterr()
    try:
        code = cli.main(argv)
    except SystemExit as stop:  # argparse's own errors
        code = stop.code
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def assert_one_sentence(code, err):
    assert code == 2, err
    assert len(err) == 1 and len(err[0]) < 300 and "Traceback" not in err[0], err


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz-log")
    log = q.synthesize_flights(n_flights=10, duration=1.5, seed=5, thrust_factor=lambda z, t: 0.9 + 0 * z)
    log.write_csv(folder / "clean.csv")
    lines = (folder / "clean.csv").read_text().splitlines()
    report = run_identify(folder / "clean.csv", folder / "clean-out")
    return lines, [e["name"] for e in report["effects"]]


def run_identify(path, out):
    assert cli.main(["identify", str(path), "--no-safe-sets", "--boot", "2", "--quiet", "--out", str(out)]) == 0
    return json.loads((out / "report.json").read_text())


def corrupt(lines, kind, row, column, value):
    """One corruption of the CSV lines (the header is line 0)."""
    header, body = lines[0].split(","), [line.split(",") for line in lines[1:]]
    r, c = 1 + row % len(body), column % len(header)
    rows = [header] + body
    if kind == "delete_row":
        del rows[r]
    elif kind == "duplicate_row":
        rows.insert(r, list(rows[r]))
    elif kind == "swap_rows":
        rows[r], rows[r - 1 if r > 1 else r + 1] = rows[r - 1 if r > 1 else r + 1], rows[r]
    elif kind == "delete_column":
        rows = [row_[:c] + row_[c + 1:] for row_ in rows]
    elif kind == "duplicate_column":
        rows = [row_[:c + 1] + [row_[c]] + row_[c + 1:] for row_ in rows]
    elif kind == "swap_columns":
        d = (c + 1) % len(header)
        for row_ in rows:
            row_[c], row_[d] = row_[d], row_[c]
    elif kind == "set_value":
        rows[r][c] = value
    elif kind == "truncate_line":
        rows[r] = rows[r][:len(rows[r]) // 2]
    text = "\n".join(",".join(row_) for row_ in rows) + "\n"
    if kind == "bom":
        text = "\ufeff" + text
    return text, (kind == "set_value" and header[c] in ("z", "vz"))


@FUZZ
@given(kind=st.sampled_from(["delete_row", "duplicate_row", "swap_rows", "delete_column", "duplicate_column",
                             "swap_columns", "set_value", "truncate_line", "bom", "latin1"]),
       row=st.integers(0, 10_000), column=st.integers(0, 10),
       value=st.sampled_from(["nan", "inf", "-inf", "1e300", "-7e5", "1000", "abc", "", "0x10", "1,2"]))
def test_corrupted_logs_get_one_sentence_or_the_clean_finding(clean_log, tmp_path, capsys, kind, row, column,
                                                               value):
    lines, finding = clean_log
    text, state_glitch = corrupt(lines, kind, row, column, value)
    path = tmp_path / "log.csv"
    if kind == "latin1":
        path.write_bytes(("trajectory,t,z,vz,u,h\u00e9ight\n" + "\n".join(lines[1:])).encode("latin-1"))
    else:
        path.write_text(text, encoding="utf-8")
    out = tmp_path / "out"
    code, err = outcome(["identify", str(path), "--no-safe-sets", "--boot", "2", "--quiet", "--out", str(out)],
                        capsys)
    if code != 0:
        assert_one_sentence(code, err)
        return
    report = json.loads((out / "report.json").read_text())
    assert [e["name"] for e in report["effects"]] == finding
    if state_glitch and value in ("1e300", "-7e5", "1000"):
        assert report["glitches"], "a corrupted state value must be reported"


GRID = 'lo = [0.0, -5.0]\nhi = [3.0, 6.0]\nshape = [61, 61]\nnames = ["z", "v_z"]\n'


@FUZZ
@given(position=st.integers(0, len(GRID)), insert=st.sampled_from(
    ["nan", "inf", "-1", "0", "[", "]", "\"x\"", "1e400", "99999999", ",", "\n", "=", "periodic = [0, 0]\n",
     "periodic = [5]\n", "extra = 1\n", "\ufeff", "\x00", "shape = 3\n"]), cut=st.booleans())
def test_corrupted_grid_files_load_or_get_one_sentence(tmp_path, position, insert, cut):
    text = GRID[:position] + insert + ("" if cut else GRID[position:])
    path = tmp_path / "grid.toml"
    path.write_text(text, encoding="utf-8")
    try:
        grid = rs.load_grid(path)
    except rs.ReachsafeError as err:
        assert len(str(err)) < 300 and "\n" not in str(err)
        return
    data = tomllib.loads(text.lstrip("\ufeff"))
    assert grid.shape == tuple(data["shape"]) and grid.ndim >= 1


def prepared(argv, capsys):
    """``cli.prepare(argv)``: None where the command got past every check (nothing is computed), else (exit
    status, stderr lines) of its refusal."""
    capsys.readouterr()
    try:
        cli.prepare(argv)
        return None
    except rs.ReachsafeError as err:
        return 2, [f"reachsafe: error: {err}"]
    except SystemExit as stop:  # argparse's own errors
        return stop.code, capsys.readouterr().err.strip().splitlines()


@FUZZ
@given(command=st.sampled_from(["running-example", "quadrotor"]),
       options=st.lists(st.tuples(st.sampled_from(["--eps", "--beta", "--samples", "--seed", "--workers",
                                                   "--sample-timeout", "--accuracy", "--case", "--grid"]),
                                  st.sampled_from(["0", "-1", "1", "0.5", "2964", "1e-300", "nan", "inf", "abc",
                                                   "1e400", "100000000000000000000", "conservative", "high",
                                                   "/nonexistent.toml", ""])), max_size=4))
def test_random_command_line_values_get_one_sentence(capsys, tmp_path, command, options):
    argv = [command, *[part for option in options for part in option], "--out", str(tmp_path)]
    refused = prepared(argv, capsys)
    if refused is not None:
        assert_one_sentence(*refused)


@FUZZ
@given(options=st.lists(st.tuples(st.sampled_from(["--param", "--column", "--boot", "--grid-points", "--seed",
                                                   "--model", "--setting"]),
                                  st.sampled_from(["k=19.17", "k=abc", "mass=2", "k", "=", "vz=climb", "z=",
                                                   "0", "-3", "5", "1e9", "nan", "quadrotor-vertical", "boat",
                                                   "100000000000000000000", "bic_threshold=20", "threads=0",
                                                   "screened=two", "bic_threshold=nan", "bogus=1"])), max_size=4))
def test_random_identify_options_get_one_sentence(capsys, tmp_path, clean_log, options):
    path = tmp_path / "log.csv"
    path.write_text("\n".join(clean_log[0]) + "\n")
    argv = ["identify", str(path), *[part for option in options for part in option], "--out", str(tmp_path / "o")]
    refused = prepared(argv, capsys)  # everything before the fits runs for real
    if refused is not None:
        assert_one_sentence(*refused)


def test_the_clean_log_names_the_true_effect(clean_log):
    assert clean_log[1] == ["thrust_gain"]


def test_fuzz_fixture_is_a_real_log(clean_log):
    assert len(clean_log[0]) > 1000 and np.isfinite(float(clean_log[0][1].split(",")[2]))
