"""Flight logs as vehicles write them: micro-SD binary files, the vendor's column names, 500-Hz jitter, streams at
their own rates, saturated commands and files with no usable flight (``reachsafe.identification.logs``,
``reachsafe.identification.cfusd``)."""

import struct
import zlib

import numpy as np
import pandas as pd
import pytest
from conftest import ROOT

import reachsafe as rs
from reachsafe.cases.quadrotor import VerticalFlight
from reachsafe.identification import from_columns, read_logs
from reachsafe.identification.cfusd import TYPES, encode, is_usd_log, read_usd_log

MODEL = VerticalFlight(k=12.0)
CRAZYSWARM = ROOT / "tests" / "data" / "crazyswarm2-tools"
NANOBENCH = ROOT / "tests" / "data" / "nanobench"
RAW_COLUMNS = {"t": "timestamp", "z": "stateEstimateZ.z / 1000", "vz": "stateEstimateZ.vz / 1000",
               "u": "ctrlLee.thrustSi * cos(ctrlLee.rpyx) * cos(ctrlLee.rpyy) / 0.6"}
RAW_KEEP = "ctrlLee.thrustSi > 0 and stateEstimateZ.z / 1000 > 0.047"
NANOBENCH_COLUMNS = {"z": "pz", "vz": "vz", "u": "(motor_motor_m1 + motor_motor_m2 + motor_motor_m3 + "
                     "motor_motor_m4) / 4 / 65535 * cos(roll) * cos(pitch)"}


def _hover(n: int = 400, dt: float = 0.002, jitter: float = 0.0, seed: int = 0) -> dict:
    """A climbing flight's columns, with each step uniform within +-jitter of dt."""
    rng = np.random.default_rng(seed)
    t = np.concatenate([[0.0], np.cumsum(dt * (1 + jitter * rng.uniform(-1, 1, n - 1)))])
    return {"t": t, "z": 1.0 + 0.2 * t, "vz": np.full(n, 0.2), "u": 0.8 + 0.05 * np.sin(7 * t)}


@pytest.mark.parametrize("version", [1, 2])
def test_a_micro_sd_log_reads_back_every_type_and_stream(tmp_path, version):
    unit = 1e-3 if version == 1 else 1e-6
    values = {f"g.{code}": (code, [1, 2, 3] if code not in "efd" else [0.5, -1.25, 2.0]) for code in TYPES}
    events = ((0.010, 0.020, 0.030), {"pose.z": ("f", (1.0, 1.5, 2.0)), "pose.n": ("B", (7, 8, 9))})
    path = tmp_path / "log00"
    path.write_bytes(encode({"fixedFrequency": ((0.004, 0.008, 0.012), values), "mocap": events}, version))
    assert is_usd_log(path.read_bytes()[:5])
    log = read_usd_log(path)
    assert log.version == version and log.crc_ok and log.corrupt == ()
    fixed = log.streams["fixedFrequency"]
    assert np.allclose(fixed.time, [0.004, 0.008, 0.012], atol=unit)
    for name, (code, expected) in values.items():
        assert fixed.columns[name].tolist() == expected and fixed.kinds[name] == code
    assert log.streams["mocap"].columns["pose.n"].tolist() == [7, 8, 9]


def test_a_corrupt_record_is_reported_with_its_offset_and_the_rest_is_read(tmp_path):
    times = tuple(0.004 * k for k in range(1, 21))
    data = encode({"fixedFrequency": (times, {"stateEstimate.z": ("f", tuple(0.1 * k for k in range(20)))})})
    header = data.index(b"stateEstimate.z(f)\0") + len(b"stateEstimate.z(f)\0")
    record = 2 + 8 + 4
    offset = header + 5 * record
    broken = bytearray(data)
    broken[offset:offset + 2] = struct.pack("<H", 999)  # an event id the header does not know
    path = tmp_path / "log01"
    path.write_bytes(bytes(broken))
    log = read_usd_log(path)
    assert not log.crc_ok and [o for o, _ in log.corrupt] == [offset]
    assert len(log.streams["fixedFrequency"].time) == 19  # all but the corrupt record
    path.write_bytes(bytes([0xBC, 2, 0, 1, 0]) + b"\x01\x00fixedFrequency\0\x01\x00stateEstimate.z(X)\0")
    with pytest.raises(rs.ReachsafeError, match=r"log01: the micro-SD log's header cannot be read at byte \d+"):
        read_usd_log(path)
    path.write_bytes(b"t,z\n0,1\n")
    with pytest.raises(rs.ReachsafeError, match="is not a Crazyflie micro-SD log"):
        read_usd_log(path)


def test_the_binary_logs_read_to_the_rows_of_the_shared_csvs():
    """The five micro-SD files give the flights the decoded CSVs give (after the CSVs' unit conversion and
    rounding), read with the vendor's own names."""
    raw = read_logs(sorted((CRAZYSWARM / "raw").glob("log2?")), MODEL, RAW_COLUMNS, keep=RAW_KEEP)
    csv = read_logs(sorted(CRAZYSWARM.glob("log2?.csv")), MODEL,
                    {"t": "t_s", "z": "z_m", "vz": "vz_mps", "u": "thrust_cmd_N * R33 / 0.6"},
                    keep="airborne == 1 and z_m > 0.047")
    assert raw.ids == csv.ids and raw.reading["rows_used"] == csv.reading["rows_used"] == 17611
    for a, b in zip(raw.t, csv.t):
        assert np.allclose(np.diff(a), np.diff(b), atol=1e-9)
    for a, b in zip(raw.x, csv.x):
        assert np.allclose(a, b, atol=1e-9)
    for a, b in zip(raw.u, csv.u):
        assert np.allclose(a, b, rtol=0, atol=5e-5)  # the CSVs hold 5 decimals of the thrust and of R33
    assert raw.reading["columns"]["u"] == RAW_COLUMNS["u"]


def test_streams_at_their_own_rates_are_aligned_on_the_control_stream(tmp_path):
    """Motion capture at 100 Hz beside a 500-Hz control stream: the pose is interpolated (exact for a pose
    linear in time), a counter held, and control rows before the first pose are left out and counted."""
    fast = _hover(n=600, jitter=0.1)
    mocap_t = np.arange(0.05, fast["t"][-1] - 0.01, 0.01)
    streams = {"fixedFrequency": (tuple(fast["t"]), {"ctrl.thrust": ("f", tuple(fast["u"] * 65535))}),
               "mocap": (tuple(mocap_t), {"pose.z": ("f", tuple(1.0 + 0.2 * mocap_t)),
                                          "pose.frame": ("H", tuple(range(len(mocap_t))))})}
    path = tmp_path / "log02"
    path.write_bytes(encode(streams))
    columns = {"t": "timestamp", "z": "pose.z", "vz": "(pose.z - pose.z) + 0.2", "u": "ctrl.thrust / 65535"}
    log = read_logs([path], MODEL, columns, keep="pose.frame >= 0")
    t = np.concatenate(log.t)
    assert t[0] >= mocap_t[0] and t[-1] <= mocap_t[-1]
    assert np.allclose(np.concatenate(log.x)[:, 0], 1.0 + 0.2 * t, atol=1e-6)  # float32 records
    assert log.reading["outside_streams"] == int(np.sum((fast["t"] < mocap_t[0]) | (fast["t"] > mocap_t[-1])))
    assert any("stream 'mocap'" in note and "interpolated: pose.z" in note and "held: pose.frame" in note
               for note in log.reading["notes"])
    late = {"fixedFrequency": streams["fixedFrequency"],
            "mocap": (tuple(mocap_t + 10.0), streams["mocap"][1])}
    path.write_bytes(encode(late))
    with pytest.raises(rs.ReachsafeError, match="log02.*column 'pose.z' comes from a stream that never overlaps"):
        read_logs([path], MODEL, columns)


def test_vendor_names_and_clocks_are_read_as_logged(tmp_path):
    """Dotted and quoted names in the mapping and the row condition, a clock in microseconds from Unix time,
    and a missing name answered with the closest ones."""
    flight = _hover()
    path = tmp_path / "flight.csv"
    epoch = 1.772e9
    lines = ["timestamp_us,stateEstimate.z,stateEstimate.vz,motor 1 [pwm]"] + [
        f"{(epoch + t) * 1e6:.0f},{float(z)!r},{float(v)!r},{u * 65535:.3f}"
        for t, z, v, u in zip(flight["t"], flight["z"], flight["vz"], flight["u"])]
    path.write_text("\n".join(lines) + "\n")
    columns = {"t": "timestamp_us / 1e6", "z": "stateEstimate.z", "vz": "stateEstimate.vz",
               "u": "`motor 1 [pwm]` / 65535"}
    log = read_logs([path], MODEL, columns, keep="stateEstimate.z > 0")
    assert log.t[0][0] == 0.0 and np.allclose(np.concatenate(log.t), flight["t"], atol=2e-6)
    assert np.allclose(np.concatenate(log.u)[:, 0], flight["u"], atol=1e-7)
    assert "Unix time" in " ".join(log.reading["notes"]) and log.reading["columns"] == columns
    with pytest.raises(rs.ReachsafeError, match=r"names column\(s\) \['stateEstimate.zz'\].*did you mean "
                                                r"stateEstimate.z"):
        read_logs([path], MODEL, {**columns, "z": "stateEstimate.zz * 1"})


def test_jitter_is_simulated_and_only_a_gap_cuts_a_flight():
    """500 Hz with +-10 % jitter stays one segment; a lost sample (a step of 2x) cuts it, unless ``gap`` says
    such steps are jitter too."""
    flight = _hover(n=600, jitter=0.1)
    log = from_columns(flight, MODEL)
    assert len(log) == 1 and log.reading["gaps"] == 0 and 0.09 < log.reading["jitter"] < 0.12
    lost = {k: np.delete(v, 300) for k, v in flight.items()}
    assert len(from_columns(lost, MODEL)) == 2 and from_columns(lost, MODEL).reading["gaps"] == 1
    assert len(from_columns(lost, MODEL, gap=3.0)) == 1
    with pytest.raises(rs.ReachsafeError, match="gap must be a number above 1"):
        read_logs([CRAZYSWARM / "log22.csv"], MODEL, gap=1.0)


def test_a_command_at_its_bound_is_flagged_and_left_out_unless_used():
    flight = _hover(n=600)
    flight["u"][200:260] = 1.0  # pinned at the maximum
    dropped = from_columns(flight, MODEL)
    assert dropped.reading["at_bounds"] == 60 and dropped.reading["saturated"] == "drop"
    assert dropped.reading["rows_used"] == 540 and len(dropped) == 2
    used = from_columns(flight, MODEL, saturated="use")
    assert used.reading["rows_used"] == 600 and used.reading["saturated"] == "use" and len(used) == 1


def test_a_file_without_a_usable_flight_is_skipped_with_a_note(tmp_path):
    """A file whose command is off throughout holds no flight and one that never meets the row condition never
    leaves the ground: both skipped, each with a sentence, while the good ones are read; with nothing usable
    the reading is refused in one sentence naming every file."""
    paths = []
    for name, change in (("good1", {}), ("good2", {"z": 1.5}), ("parked", {"u": 0.0}), ("ground", {"z": 0.05})):
        flight = _hover(seed=len(paths))
        for column, value in change.items():
            flight[column] = np.full_like(flight[column], value)
        paths.append(tmp_path / f"{name}.csv")
        paths[-1].write_text("t,z,vz,u\n" + "\n".join(",".join(repr(float(v)) for v in row)
                                                      for row in zip(*flight.values())) + "\n")
    log = read_logs(paths, MODEL, keep="z > 0.1")
    assert sorted(set(log.flights)) == ["good1", "good2"]
    skipped = {s["file"]: s["reason"] for s in log.reading["skipped"]}
    assert skipped["parked.csv"].startswith("it holds no flight: on every row a control sits at its bound")
    assert skipped["ground.csv"].startswith("no row meets the row condition (its states span z 0.05 to 0.05")
    with pytest.raises(rs.ReachsafeError, match=r"no file has a usable flight \(parked.csv: .*; ground.csv: "):
        read_logs(paths[2:], MODEL, keep="z > 0.1")


def test_the_nanobench_files_are_read_as_recorded():
    """Another lab's logs, unchanged: Unix time, 100 Hz with lost samples, the motors' PWM as the command; the
    file that never leaves the ground and the one with no flight are skipped with what their states span."""
    log = read_logs(sorted(NANOBENCH.glob("*.csv")), MODEL, NANOBENCH_COLUMNS, keep="pz > 0.25")
    assert sorted(set(log.flights)) == ["B5_helix_slow_rep1", "B5_helix_slow_rep2"]
    skipped = {s["file"]: s["reason"] for s in log.reading["skipped"]}
    assert set(skipped) == {"B6_linear_ramp_rep1.csv", "B7_oval_slow_rep1.csv"}
    assert skipped["B6_linear_ramp_rep1.csv"].startswith("no row meets the row condition (its states span z 0.0655 "
                                                         "to 0.197")  # it never leaves the ground
    assert skipped["B7_oval_slow_rep1.csv"].startswith("it holds no flight")  # the motors never start
    assert "Unix time" in " ".join(log.reading["notes"]) and 99 < log.reading["rate_hz"][0] <= 100.1
    command = read_logs(sorted(NANOBENCH.glob("B5*.csv")), MODEL,
                        {**NANOBENCH_COLUMNS, "u": "pid_controller_cmd_thrust / 65535"}, keep="pz > 0.1")
    assert command.reading["at_bounds"] > 0  # the collective command pinned at 65,535 while the motors are not


def test_the_crc_is_the_one_the_card_writes():
    """The CRC-32 over everything before it, as the shared logs carry it."""
    data = (CRAZYSWARM / "raw" / "log22").read_bytes()
    assert zlib.crc32(data[:-4]) == struct.unpack("<I", data[-4:])[0]


def test_a_pandas_export_reads_as_it_is(tmp_path):
    """A table written by pandas' own ``to_csv``: its row index (an empty-named first column, and ``Unnamed: 0``
    once read back and written again), a text column and empty cells in columns no mapping uses, and a missing
    value in a column used (its row left out, cutting the flight, and counted)."""
    columns = _hover(n=300, dt=0.01)
    frame = pd.DataFrame({**columns, "mode": ["hover" if i % 5 else "" for i in range(300)],
                          "rpm": np.where(np.arange(300) % 3, np.nan, 21000.0)})
    frame.loc[150, "z"] = np.nan
    first, second = tmp_path / "export.csv", tmp_path / "again.csv"
    frame.to_csv(first)
    pd.read_csv(first).to_csv(second)
    for path, index in ((first, 1), (second, 2)):
        log = read_logs([path], MODEL)
        assert log.reading["rows"] == 300 and log.reading["rows_used"] == 299
        assert log.reading["missing_values"] == 1 and len(log) == 2  # the row without z cuts its flight
        assert sum("exported row index" in note for note in log.reading["notes"]) == index
        np.testing.assert_array_equal(log.x[0][:, 0], columns["z"][:150])
    frame.loc[40:44, "u"] = -0.001  # a filter's overshoot of a command saturated at zero
    frame.to_csv(first)
    with pytest.raises(rs.ReachsafeError, match=r"row 42, column 'u': control -0.001 outside \[0.0, 1.0\] \(5 such "
                                                r"rows.*--keep 'u >= 0 and u <= 1'.*check the scale of u"):
        read_logs([first], MODEL)
    frame["u"] = frame["u"] * 65535
    frame.to_csv(first)
    with pytest.raises(rs.ReachsafeError, match=r"100 % of the rows used are outside: check the scale of u"):
        read_logs([first], MODEL)
    frame["u"] = frame["u"] / 65535
    frame.to_csv(first)
    with pytest.raises(rs.ReachsafeError, match=r"row 3, column 'mode': not a number: 'hover'"):
        read_logs([first], MODEL, keep="mode == 0")  # text blocks only a reading that uses it
