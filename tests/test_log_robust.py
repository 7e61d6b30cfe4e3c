"""Flight-log analysis on damaged clocks, failures, low rates, ground runs and old firmware.

Synthesised logs (tools/synthlog.py) carry each situation with a known expected outcome;
damaged copies of the shared logs (skipped when ../shared is absent) check the repairs on
real data. The property test feeds byte-flipped logs through every command.
"""

from __future__ import annotations

import functools
import io
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.shared_logs import AC32, SOLO, TLOG, need
from tools import logcli, replay, synthlog
from tools.anomalies import find_anomalies
from tools.attitude_view import attitude_view
from tools.compare import CompareError
from tools.compare.command import main as compare_main
from tools.compare.constants import default_constants
from tools.compare.scenario import scenario_for, write_scenario_toml
from tools.compare.simulation import controller_options
from tools.compare.tracking import logged_tracking, tracking_metrics
from tools.compare.window import load_window
from tools.dataflash import parse_dataflash
from tools.logtypes import FlightLog, LogError, read_log
from tools.manoeuvres import LowRateError, airborne_evidence, airborne_mask, find_manoeuvres
from tools.tlog import parse_tlog


@functools.cache
def _bytes(path: Path) -> bytes:
    return path.read_bytes()


def _write(tmp_path: Path, name: str, data: bytes) -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


# ---------------------------------------------------------------------------------------
# Synthesised situations


def test_instantaneous_steps_get_t90_overshoot_and_settling() -> None:
    flight = synthlog.step_flight()
    view = attitude_view(parse_dataflash(synthlog.dataflash_bytes(flight)))
    found = find_manoeuvres(view)
    assert [round(m.magnitude_deg) for m in found] == [60, -45, 90]
    dt = 1.0 / flight.expected["rate_hz"]
    for m in found:
        assert m.settled and m.ended_by is None
        # the response starts one sample after the sample the window starts at
        assert m.time_to_90pct_s is not None
        assert flight.expected["t90_s"] <= m.time_to_90pct_s <= flight.expected["t90_s"] + 2 * dt
        assert m.overshoot_pct == pytest.approx(flight.expected["overshoot_pct"], abs=0.5)
        assert m.settling_time_s is not None and m.settling_time_s > m.time_to_90pct_s


def test_motor_failure_is_flagged_and_cuts_manoeuvres(capsys: pytest.CaptureFixture[str]) -> None:
    flight = synthlog.motor_failure_flight()
    log = parse_dataflash(synthlog.dataflash_bytes(flight))
    view = attitude_view(log)
    kinds = {a.kind for a in find_anomalies(view)}
    assert {"motor_saturation", "uncontrolled_rotation", "loss_of_authority"} <= kinds
    assert "free_fall" in kinds  # height lost at about 9 m/s²
    found = find_manoeuvres(view)
    # only the turn before the failure; no "+360 deg" yaw manoeuvres while spinning
    assert len(found) == 1 and found[0].axis == "yaw"
    assert found[0].start_s < flight.expected["failure_s"]
    assert found[0].magnitude_deg == pytest.approx(60.0, abs=1.0)
    assert found[0].window_end_s <= flight.expected["failure_s"] + 0.05


def test_motor_failure_in_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _write(tmp_path, "fail.BIN", synthlog.dataflash_bytes(synthlog.motor_failure_flight()))
    assert logcli.main(["info", str(p)]) == 0
    out = capsys.readouterr().out
    assert "motor_saturation" in out and "uncontrolled_rotation" in out
    assert logcli.main(["manoeuvres", str(p)]) == 0
    out = capsys.readouterr().out
    assert "1 manoeuvres" in out and "+360" not in out
    assert "anomaly motor_saturation" in out


def test_ground_only_log_is_never_airborne() -> None:
    view = attitude_view(parse_dataflash(synthlog.dataflash_bytes(synthlog.ground_flight())))
    assert airborne_evidence(view).startswith("height")
    assert not bool(airborne_mask(view, view.time_s).any())
    assert find_manoeuvres(view, min_deg=10.0) == []
    # the +10 deg roll is there: found when the airborne rule is off
    assert [m.axis for m in find_manoeuvres(view, min_deg=10.0, airborne_only=False)] == ["roll"]


def test_low_rate_attitude_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = synthlog.tlog_bytes(synthlog.step_flight(), attitude_hz=1.5)
    log = parse_tlog(data)
    view = attitude_view(log)
    assert 1.0 < view.attitude_rate_hz < 2.0
    with pytest.raises(LowRateError, match="below the 5 Hz"):
        find_manoeuvres(view)
    p = _write(tmp_path, "slow.tlog", data)
    assert logcli.main(["manoeuvres", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "1.5 Hz" in err[0]
    out = tmp_path / "cmp"
    assert compare_main([str(p), "--manoeuvre", "1", "--out", str(out), "--quiet"]) == 2
    assert "below the 5 Hz" in capsys.readouterr().err


def test_old_parameter_names_are_mapped() -> None:
    flight = synthlog.old_param_flight()
    log = parse_dataflash(synthlog.dataflash_bytes(flight))
    opts = controller_options("pid", log.params)
    assert opts["ATC_RAT_RLL_P"] == pytest.approx(0.15 * 0.9)  # X frame: ArduCopter's 0.9
    assert opts["ATC_RAT_RLL_IMAX"] == pytest.approx(2000.0 / 4500.0)
    assert opts["ATC_ANG_YAW_P"] == pytest.approx(4.5)
    assert opts["ATC_ACCEL_R_MAX"] == opts["ATC_ACCEL_P_MAX"] == 126000.0
    assert opts["ATC_ACCEL_Y_MAX"] == 36000.0
    assert not [k for k in opts if not k.startswith("ATC_")]
    assert default_constants(log).airframe_name.startswith("quad x")


def test_validation_gate_withholds_ratios(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The synthesised response is no PID's: the log's own gains cannot reproduce it."""
    p = _write(tmp_path, "old.BIN", synthlog.dataflash_bytes(synthlog.old_param_flight()))
    out = tmp_path / "cmp"
    args = [str(p), "--manoeuvre", "1", "--out", str(out), "--transport", "inprocess"]
    args += ["--rate-hz", "100", "--controllers", "pid", "--no-figures", "--quiet"]
    args += ["--allow-failed"]  # the judge may fail the flight (exit 3); the gate is tested
    assert compare_main(args) == 1
    text = capsys.readouterr()
    assert "ABOVE 3 deg" in text.out and "no ratios" in text.err
    assert "not a Solo log" in text.err
    rec = json.loads((out / "compare.json").read_text())
    assert rec["validation"]["gate"]["passed"] is False
    assert rec["controllers"]["pid"]["iae_vs_logged_pid"] is None
    assert compare_main([*args, "--force"]) == 1
    rec = json.loads((out / "compare.json").read_text())
    assert rec["controllers"]["pid"]["iae_vs_logged_pid"] is not None


def test_compare_numbers_manoeuvres_like_log_manoeuvres(tmp_path: Path) -> None:
    flight = synthlog.step_flight()
    log = parse_dataflash(synthlog.dataflash_bytes(flight))
    listed = find_manoeuvres(attitude_view(log))
    for n, m in enumerate(listed, 1):
        assert load_window(log, n).manoeuvre == m
    with pytest.raises(CompareError, match="is a yaw manoeuvre, not roll"):
        load_window(log, 1, axis="roll")


# ---------------------------------------------------------------------------------------
# Damaged clocks


def test_flipped_timestamp_bit_is_repaired_not_discarded() -> None:
    data = bytearray(synthlog.dataflash_bytes(synthlog.step_flight()))
    clean = parse_dataflash(bytes(data))
    att = clean.messages["ATT"]
    for k in (5, 400, 900):
        data[int(att.offsets[k]) + 3 + 6] ^= 0x40  # a high byte of TimeUS
    log = parse_dataflash(bytes(data))
    repaired = [d for d in log.damage if d.kind == "time_repaired"]
    assert len(repaired) == 3 and all("ATT" in d.detail for d in repaired)
    assert log.time_range_s == pytest.approx(clean.time_range_s)
    assert np.allclose(log.messages["ATT"].time_s, att.time_s, atol=0.05)
    assert len(find_manoeuvres(attitude_view(log))) == 3


def test_flipped_timestamp_on_the_shared_logs() -> None:
    for path, field_ofs in ((need(SOLO), 3 + 6), (need(AC32), 3 + 3)):
        data = bytearray(_bytes(path))
        clean = read_log(path)
        n_clean = len(find_manoeuvres(attitude_view(clean)))
        for k in (0, 300):
            data[int(clean.messages["ATT"].offsets[k]) + field_ofs] ^= 0x80
        log = parse_dataflash(bytes(data))
        assert abs(log.time_range_s[1] - clean.time_range_s[1]) < 1.0, path.name
        assert len(find_manoeuvres(attitude_view(log))) == n_clean, path.name
        assert any(d.kind == "time_repaired" for d in log.damage)


def test_tlog_timestamp_repaired_from_boot_time() -> None:
    data = bytearray(synthlog.tlog_bytes(synthlog.step_flight(), attitude_hz=10.0))
    clean = parse_tlog(bytes(data))
    att = clean.messages["ATTITUDE"]
    ofs = int(att.offsets[50])
    data[ofs + 2] ^= 0x01  # 2^40 µs = 12.7 days later
    log = parse_tlog(bytes(data))
    assert log.time_range_s == pytest.approx(clean.time_range_s)
    assert log.messages["ATTITUDE"].time_s[50] == pytest.approx(att.time_s[50], abs=1e-3)
    assert any(d.kind == "time_repaired" and "ATTITUDE" in d.detail for d in log.damage)


def test_spliced_tlog_going_back_years_is_reported() -> None:
    part = synthlog.tlog_bytes(synthlog.step_flight(), attitude_hz=10.0)
    older = synthlog.tlog_bytes(synthlog.step_flight(), attitude_hz=10.0, unix_t0_s=1.6e9)
    log = parse_tlog(part + older)
    jumps = [d for d in log.damage if d.kind == "stale_block"]
    assert len(jumps) == 1 and "2020-" in jumps[0].detail
    assert log.time_range_s[1] - log.time_range_s[0] < 100.0  # the main segment only


def test_bad_files_give_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # a 3 KB log whose only data type has an empty format (3.2's STRT is one)
    head = synthlog.dataflash_bytes(synthlog.step_flight())[: 89 * 10]
    empty = b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", 140, 3, b"STRT", b"", b"")
    p = _write(tmp_path, "tiny.BIN", head + empty + b"\xa3\x95\x8c" * 900)
    assert logcli.main(["info", str(p)]) in (0, 2)
    capsys.readouterr()
    # many repeated FMT records: one definition, no memory per repeat
    fmt = head[89 : 89 * 2]
    p = _write(tmp_path, "fmts.BIN", head + fmt * 200_000)
    log = read_log(p)
    assert len(log.messages["FMT"]) == 200_000 + 10
    assert logcli.main(["manoeuvres", str(p)]) == 2  # no attitude: one line
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


# ---------------------------------------------------------------------------------------
# Property: every damaged file the reader accepts goes through every command


def _every_command(path: Path, tmp: Path, *, fly: bool = True) -> None:
    """info, manoeuvres, export, replay and compare: exit codes only, never an exception.
    With ``fly`` false compare stops before the simulations (window, scenario, logged
    metrics: the part that reads the log), to keep long windows of big logs quick."""
    for args in (["info", str(path)], ["manoeuvres", str(path)]):
        assert logcli.main(args) in (0, 2)
    assert logcli.main(["export", str(path), "--out", str(tmp / "csv")]) in (0, 2)
    rargs = [str(path), "--connect", "127.0.0.1:9", "--speed", "0", "--duration", "0.5"]
    assert replay.main([*rargs, "--quiet"], err=io.StringIO()) in (0, 2)
    if fly:
        cargs = [str(path), "--manoeuvre", "1", "--out", str(tmp / "cmp"), "--transport"]
        cargs += ["inprocess", "--rate-hz", "50", "--controllers", "pid", "--no-figures"]
        assert compare_main([*cargs, "--quiet"]) in (0, 1, 2)
        return
    try:
        log = read_log(path)
        window = load_window(log, 1)
    except (LogError, CompareError):
        return
    write_scenario_toml(
        scenario_for(window, "command", 50.0, default_constants(log), "motors"),
        tmp / "s.toml",
        str(path),
    )
    tracking_metrics(window, logged_tracking(window))


@functools.cache
def _small_logs() -> tuple[bytes, ...]:
    short = synthlog.step_flight(steps=((6.0, 40.0),), duration_s=14.0, rate_hz=10.0)
    return (
        synthlog.dataflash_bytes(short),
        synthlog.dataflash_bytes(synthlog.motor_failure_flight(rate_hz=10.0)),
        synthlog.tlog_bytes(short, attitude_hz=10.0),
    )


FLIPS = st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), min_size=1, max_size=12)


def _flip(data: bytes, flips: list[tuple[float, int]]) -> bytes:
    out = bytearray(data)
    for where, mask in flips:
        out[min(int(where * len(out)), len(out) - 1)] ^= mask
    return bytes(out)


@pytest.mark.slow
@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(which=st.integers(0, 2), flips=FLIPS)
def test_damaged_synthesised_logs_never_raise(
    tmp_path_factory: pytest.TempPathFactory, which: int, flips: list[tuple[float, int]]
) -> None:
    data = _flip(_small_logs()[which], flips)
    tmp = tmp_path_factory.mktemp("flip")
    _every_command(_write(tmp, "f.tlog" if which == 2 else "f.BIN", data), tmp)


@pytest.mark.slow
@settings(max_examples=5, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(which=st.integers(0, 2), flips=FLIPS)
def test_damaged_shared_logs_never_raise(
    tmp_path_factory: pytest.TempPathFactory, which: int, flips: list[tuple[float, int]]
) -> None:
    path = need((SOLO, AC32, TLOG)[which])
    tmp = tmp_path_factory.mktemp("flip")
    data = _flip(_bytes(path), flips)
    p = _write(tmp, path.name, data)
    log: FlightLog | None
    try:
        log = read_log(p)
    except LogError:  # the reader may refuse, with its own error only
        log = None
    if log is not None:
        _every_command(p, tmp, fly=path == SOLO)


def test_damaged_fmt_column_names_still_decode() -> None:
    data = bytearray(synthlog.dataflash_bytes(synthlog.step_flight()))
    clean = parse_dataflash(bytes(data))
    fmt = clean.messages["FMT"]
    o = int(fmt.offsets[list(fmt["Name"]).index("IMU")])
    cols = bytes(data[o + 25 : o + 89])
    data[o + 25 + cols.index(b",")] = ord("X")  # two column names run together
    log = parse_dataflash(bytes(data))
    assert len(log.messages["IMU"]) == len(clean.messages["IMU"])  # nothing lost
    assert any(d.kind == "bad_format" and "IMU" in d.detail for d in log.damage)


def test_replay_speed0_is_paced_and_warns(tmp_path: Path) -> None:
    import socket

    p = _write(tmp_path, "s.BIN", synthlog.dataflash_bytes(synthlog.step_flight()))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        port = rx.getsockname()[1]
        err = io.StringIO()
        args = [str(p), "--connect", f"127.0.0.1:{port}", "--speed", "0", "--duration", "5"]
        assert replay.main([*args, "--max-rate", "50000", "--quiet"], err=err) == 0
    text = err.getvalue()
    assert "warning: --speed 0 sent" in text and "paced at most 50000/s" in text
    assert replay.main([*args, "--max-rate", "0"], err=io.StringIO()) == 2
