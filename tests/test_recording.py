"""Recording: every channel read back against the loop, the tlog through pymavlink, crash
recovery after SIGKILL, disk full mid-run, an unwritable folder, the manifest."""

from __future__ import annotations

import asyncio
import contextlib
import errno
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from io import BytesIO
from pathlib import Path
from types import SimpleNamespace
from typing import IO, Any

import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from mavctl.cli import main as cli_main
from mavctl.cli import realtime_sitl_command
from mavctl.link import codec
from mavctl.recording import MCAP_NAME, TLOG_NAME, TRUTH_RATE_HZ, RecordingError
from mavctl.recording.channels import CHANNELS
from mavctl.recording.recorder import Recorder
from mavctl.recording.recover import recover
from mavctl.recording.writer import WriterProcess
from mavctl.run.control_loop import BridgeSession
from mavctl.run.runner import RunSpec, make_session
from mavctl.run.sitl import run_sitl
from sitl_plant.scenario import load_scenario

SHORT = """
name = "short"
description = "a short step for recording tests"
duration_s = {duration}
output = "torque"

[[reference]]
time_s = 0.1
roll_deg = -10.0
pitch_deg = 10.0
"""


def _scenario(tmp: Path, duration: float) -> Path:
    path = tmp / f"short-{duration:g}.toml"
    path.write_text(SHORT.format(duration=duration), encoding="utf-8")
    return path


def _messages(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    return out


def _fly(folder: Path, scenario: Path, recorder: Any = None) -> BridgeSession:
    spec = RunSpec(scenario=load_scenario(str(scenario)), timing="lockstep")
    session = make_session(spec)
    rec = recorder if recorder is not None else Recorder(folder)
    asyncio.run(
        asyncio.wait_for(
            run_sitl(spec, session=session, recorder=rec, truth_hz=TRUTH_RATE_HZ, timeout_s=30),
            60,
        )
    )
    rec.close(session)
    return session


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, BridgeSession]:
    tmp = tmp_path_factory.mktemp("rec")
    session = _fly(tmp / "run", _scenario(tmp, 0.4))
    return tmp / "run", session


@pytest.mark.udp
def test_every_channel_matches_the_loop(recorded: tuple[Path, BridgeSession]) -> None:
    folder, session = recorded
    tr = session.trace
    n = len(tr.time_s)
    assert 395 <= n <= 405
    msgs = _messages(folder / MCAP_NAME)
    assert set(msgs) == set(CHANNELS)
    by_name = session.decoder.stats.by_name
    # telemetry as received (some arrives before the first step), commands, steps
    assert len(msgs["/telemetry/attitude"]) == by_name["ATTITUDE"]
    assert len(msgs["/telemetry/imu"]) == by_name["HIGHRES_IMU"]
    assert len(msgs["/command"]) == n
    assert len(msgs["/controller"]) == n
    assert len(msgs["/events"]) >= by_name["STATUSTEXT"] + by_name["COMMAND_ACK"]
    lead = {
        "/telemetry/attitude": by_name["ATTITUDE"] - n,
        "/telemetry/imu": by_name["HIGHRES_IMU"] - n,
    }
    assert all(0 <= v <= 2 for v in lead.values())
    t0_ns = (session.first_sample_us or 0) * 1000
    att_at = {m["time_boot_ms"]: (t, m) for t, m in msgs["/telemetry/attitude"]}
    imu_at = {m["time_usec"]: (t, m) for t, m in msgs["/telemetry/imu"]}
    assert len(msgs["/tf"]) == len(msgs["/telemetry/attitude"])
    with open(folder / MCAP_NAME, "rb") as f:  # log time: the wall clock; publish <= log
        times = [(m.log_time, m.publish_time) for _, _, m in make_reader(f).iter_messages()]
    assert all(1_600_000_000 * 10**9 < log <= time.time_ns() and pub <= log for log, pub in times)
    for k in (0, -1):
        stamp_us = (session.first_sample_us or 0) + round(tr.time_s[k] * 1e6)
        log_ns, att = att_at[stamp_us // 1000]
        att_log_ns = log_ns
        assert att["roll_rad"] == pytest.approx(tr.angle_rad[k][0], rel=1e-7, abs=1e-12)
        assert att["yaw_rad"] == pytest.approx(tr.angle_rad[k][2], rel=1e-7, abs=1e-12)
        log_ns, imu = imu_at[stamp_us]
        assert imu["time_usec"] == stamp_us and abs(log_ns - att_log_ns) < 10**9
        assert imu["gyro_frd_rad_s"]["x"] == pytest.approx(tr.rate_rad_s[k][0], rel=1e-7, abs=1e-12)
        _, cmd = msgs["/command"][k]
        assert cmd["message"] == "SET_ACTUATOR_CONTROL_TARGET"
        fs = session.config.torque_full_scale_nm
        assert cmd["controls"][0] * fs[0] == pytest.approx(tr.torque_nm[k][0], rel=1e-6, abs=1e-9)
        log_ns, ctrl = msgs["/controller"][k]
        # the step at its sample's vehicle time, carried onto the wall clock
        assert abs(log_ns - att_log_ns) < 10**9 and t0_ns >= 0
        assert ctrl["t_s"] == pytest.approx(tr.time_s[k])
        for i, axis in enumerate(("roll", "pitch", "yaw")):
            assert ctrl[axis]["ref_rad"] == pytest.approx(tr.ref_rad[k][i], rel=1e-8)
            assert ctrl[axis]["sigma"] == pytest.approx(tr.sigma[k][i], rel=1e-8, abs=1e-12)
            assert ctrl[axis]["torque_nm"] == pytest.approx(tr.torque_nm[k][i], rel=1e-8)
            alpha = tr.alpha[k][i]
            if math.isfinite(alpha):
                assert ctrl[axis]["alpha"] == pytest.approx(alpha, rel=1e-8)
            else:
                assert ctrl[axis]["alpha"] is None
            assert ctrl[axis]["saturated"] is tr.saturated[k][i]
            err = ctrl[axis]["error_rad"]
            assert err == pytest.approx(tr.ref_rad[k][i] - tr.angle_rad[k][i], abs=1e-8)
    # the step is in the reference: last roll reference -10 degrees
    assert msgs["/controller"][-1][1]["roll"]["ref_rad"] == pytest.approx(math.radians(-10))
    # plant truth at its rate over 0.4 s of vehicle time, close to what was measured
    truth = msgs["/plant/truth"]
    assert 0.4 * TRUTH_RATE_HZ - 2 <= len(truth) <= 0.4 * TRUTH_RATE_HZ + 2
    last_truth = truth[-1][1]
    assert abs(last_truth["roll_rad"] - tr.angle_rad[-1][0]) < 0.02
    events = Counter(e["kind"] for _, e in msgs["/events"])
    assert events["armed"] == 1 and events["ack"] >= 3 and events["command"] >= 3
    assert events["state"] >= 1  # sampled on the timer: fast transitions merge
    kinds = [e["text"] for _, e in msgs["/events"] if e["kind"] == "statustext"]
    assert "armed" in kinds
    assert any(m["message"] == "armed" for _, m in msgs["/log"])
    last_stats = msgs["/link/stats"][-1][1]
    assert last_stats["decoder"]["bad_crc"] == 0 and last_stats["seq_lost"] == 0
    assert last_stats["decoder"]["frames_ok"] == session.decoder.stats.frames_ok


@pytest.mark.udp
def test_tlog_reads_with_pymavlink(recorded: tuple[Path, BridgeSession]) -> None:
    from pymavlink import mavutil

    folder, session = recorded
    log = mavutil.mavlink_connection(str(folder / TLOG_NAME), dialect="common")
    seen: Counter[str] = Counter()
    from_bridge: Counter[str] = Counter()
    try:
        while (m := log.recv_match()) is not None:
            if m.get_type() == "BAD_DATA":
                continue
            seen[m.get_type()] += 1
            if m.get_srcSystem() == session.config.system_id:
                from_bridge[m.get_type()] += 1
    finally:
        log.close()
    received = set(session.decoder.stats.by_name)
    assert received <= set(seen)
    assert {"HEARTBEAT", "COMMAND_LONG", "SET_ACTUATOR_CONTROL_TARGET"} <= set(from_bridge)
    assert from_bridge["SET_ACTUATOR_CONTROL_TARGET"] == len(session.trace.time_s)
    assert seen["ATTITUDE"] == session.decoder.stats.by_name["ATTITUDE"]
    # and pymavlink's own mavlogdump.py reads it unchanged
    script = Path(sys.executable).parent / "mavlogdump.py"
    if not script.exists():
        pytest.skip("mavlogdump.py is not installed next to the interpreter")
    out = subprocess.run(
        [
            sys.executable,
            str(script),
            "--types",
            "ATTITUDE,SET_ACTUATOR_CONTROL_TARGET",
            str(folder / TLOG_NAME),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert out.count("SET_ACTUATOR_CONTROL_TARGET {") == len(session.trace.time_s)
    assert out.count("ATTITUDE {") == seen["ATTITUDE"]


def test_a_cut_file_recovers_every_whole_chunk(
    recorded: tuple[Path, BridgeSession], tmp_path: Path
) -> None:
    folder, _ = recorded
    whole = (folder / MCAP_NAME).read_bytes()
    total = sum(len(v) for v in _messages(folder / MCAP_NAME).values())
    with open(folder / MCAP_NAME, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 1
    last = chunks[-1]
    # cut inside the last chunk: every message before it survives, none of it
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: last.chunk_start_offset + last.chunk_length // 2])
    res = recover(cut, tmp_path / "fixed.mcap")
    assert res.damage is not None
    start = last.chunk_start_offset
    expected = total - _messages_in_chunk(whole[start : start + last.chunk_length])
    assert res.messages == expected
    assert sum(len(v) for v in _messages(tmp_path / "fixed.mcap").values()) == expected
    # a whole file recovers to itself
    res = recover(folder / MCAP_NAME, tmp_path / "same.mcap")
    assert res.damage is None and res.messages == total


def _messages_in_chunk(data: bytes) -> int:
    count = 0
    with contextlib.suppress(EndOfFile):
        for r in StreamReader(BytesIO(data), skip_magic=True).records:
            count += isinstance(r, Message)
    return count


class _FullDisk:
    """A file that accepts ``limit`` bytes, then fails every write with ENOSPC."""

    def __init__(self, path: Path, limit: int) -> None:
        self.f: IO[bytes] = open(path, "w+b", buffering=0)  # noqa: SIM115
        self.limit = limit
        self.written = 0

    def write(self, data: Any) -> int:
        if self.written + len(data) > self.limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.written += len(data)
        return int(self.f.write(data) or 0)

    def truncate(self, size: int) -> int:
        return self.f.truncate(size)

    def seek(self, pos: int) -> int:
        return self.f.seek(pos)

    def close(self) -> None:
        self.f.close()


@pytest.mark.udp
def test_disk_full_mid_run_keeps_flying(tmp_path: Path) -> None:
    folder = tmp_path / "run"

    def opener(path: Path) -> Any:
        # a chunk holds what arrived between two bridge timer ticks (50 ms of wall time),
        # so its size grows with the loop's speed: the limit leaves room for several
        return _FullDisk(path, 600_000 if path.name == MCAP_NAME else 10**9)

    # a clock that advances on every reading: the recorder flushes every few readings
    # whatever the loop's speed, so complete chunks land before the disk fills
    ticks = itertools.count(0.0, 0.01)
    rec = Recorder(folder, opener=opener, flush_interval_s=0.02, clock=lambda: next(ticks))
    assert rec.in_process  # a custom opener encodes in this process
    session = _fly(folder, _scenario(tmp_path, 8.0), rec)
    assert session.done and len(session.trace.time_s) >= 8000  # the loop flew to the end
    assert rec.error is not None and "No space left" in rec.error
    size = (folder / MCAP_NAME).stat().st_size
    assert 0 < size <= 600_000
    res = recover(folder / MCAP_NAME, tmp_path / "fixed.mcap")
    assert res.messages > 0
    assert res.per_topic.get("/telemetry/attitude", 0) > 0


@pytest.mark.udp
def test_file_size_limit_in_the_writer_keeps_flying(tmp_path: Path) -> None:
    """The writer child hits a real write error (RLIMIT_FSIZE): the loop flies on."""
    import resource

    folder = tmp_path / "run"
    limit = 150_000
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        rec = Recorder(folder, flush_interval_s=0.02)  # the child inherits the limit
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert not rec.in_process and rec.writer_pid is not None
    session = _fly(folder, _scenario(tmp_path, 2.0), rec)
    assert session.done and len(session.trace.time_s) >= 2000
    assert rec.error is not None and "File too large" in rec.error
    summary = rec.summary()
    assert summary["complete"] is False and summary["error"] == rec.error
    size = (folder / MCAP_NAME).stat().st_size
    assert 0 < size <= limit
    res = recover(folder / MCAP_NAME, tmp_path / "fixed.mcap")
    assert res.messages > 0
    assert res.per_topic.get("/telemetry/attitude", 0) > 0


class _KillWriter:
    """A recorder that kills its writer child once the writer has flushed twice."""

    def __init__(self, rec: Recorder, path: Path) -> None:
        self.rec = rec
        self.path = path
        self.sizes = {path.stat().st_size}
        self.killed_at_step: int | None = None

    def on_rx(self, datagram: bytes, t_s: float) -> None:
        self.rec.on_rx(datagram, t_s)

    def on_tx(self, datagrams: list[bytes], t_s: float) -> None:
        self.rec.on_tx(datagrams, t_s)

    def on_timer(self, session: BridgeSession) -> None:
        if self.killed_at_step is None and self.rec.writer_pid is not None:
            self.sizes.add(self.path.stat().st_size)
            if len(self.sizes) >= 3:
                os.kill(self.rec.writer_pid, signal.SIGKILL)
                self.killed_at_step = len(session.trace.time_s)
        self.rec.on_timer(session)

    def close(self, session: BridgeSession) -> None:
        self.rec.close(session)


@pytest.mark.udp
def test_writer_killed_mid_run_keeps_flying(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    rec = Recorder(folder, flush_interval_s=0.05)
    killer = _KillWriter(rec, folder / MCAP_NAME)
    session = _fly(folder, _scenario(tmp_path, 5.0), killer)
    assert killer.killed_at_step is not None and killer.killed_at_step < 4000
    assert session.done and len(session.trace.time_s) >= 5000  # flew on to the end
    assert rec.error is not None and "writer process ended" in rec.error
    assert rec.summary()["complete"] is False
    res = recover(folder / MCAP_NAME, tmp_path / "fixed.mcap")
    assert res.messages > 0 and res.per_topic.get("/controller", 0) > 0


def _writer_reading(fd: int, exit_code: int) -> WriterProcess:
    """The bridge's end of a writer child whose replies come from ``fd`` and which has
    exited with ``exit_code`` (no child is started)."""
    writer = object.__new__(WriterProcess)
    writer._out = fd
    writer._replies = bytearray()
    writer._backlog = bytearray()
    writer.error = None
    writer.report = None
    writer.proc = SimpleNamespace(poll=lambda: exit_code)  # type: ignore[assignment]
    return writer


def test_a_summary_read_with_the_end_of_the_pipe_is_not_a_lost_writer() -> None:
    """At the end of a long run the writer takes a while to finish its files; by the time
    the bridge looks, the child has written its summary and exited, so the summary and the
    end of the pipe come in one read. That is a finished writer, not one that went away
    (a 1-hour soak reported "recording stopped: the writer process ended (exit code 0)"
    and exited 1 on it)."""
    r, w = os.pipe()
    os.write(w, b'{"summary": {"complete": true, "messages": 7}}\n')
    os.close(w)
    os.set_blocking(r, False)
    writer = _writer_reading(r, 0)
    try:
        writer.poll()
    finally:
        os.close(r)
    assert writer.error is None
    assert writer.report == {"complete": True, "messages": 7}

    # and a child that closes its end with no summary is still one that went away
    r, w = os.pipe()
    os.close(w)
    os.set_blocking(r, False)
    gone = _writer_reading(r, -9)
    try:
        gone.poll()
    finally:
        os.close(r)
    assert gone.error is not None and "writer process ended (exit code -9)" in gone.error


def test_unwritable_folder_fails_before_flying(tmp_path: Path, capsys: Any) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with pytest.raises(RecordingError, match="cannot record into"):
        Recorder(blocker / "run")
    code = cli_main(["sitl", "--out", str(blocker / "run")])
    assert code == 2
    assert "cannot write the output folder" in capsys.readouterr().err


def _wait_for_footer(path: Path, timeout_s: float) -> Path:
    """Wait until ``path`` ends with the closing MCAP magic; return it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with open(path, "rb") as f:
            f.seek(0, 2)
            if f.tell() > 8:
                f.seek(-8, 2)
                if f.read(8) == b"\x89MCAP0\r\n":
                    return path
        time.sleep(0.05)
    raise AssertionError(f"{path} was not closed within {timeout_s} s")


def _wait_for_growth(
    path: Path, proc: subprocess.Popen[bytes], timeout_s: float, growths: int = 1
) -> int:
    """Poll until ``path`` has grown ``growths`` times past its first write (bounded)."""
    deadline = time.monotonic() + timeout_s
    sizes: list[int] = []
    while time.monotonic() < deadline and proc.poll() is None:
        size = path.stat().st_size if path.exists() else 0
        if size > 0 and (not sizes or size > sizes[-1]):
            sizes.append(size)
            if len(sizes) > growths:
                return size
        time.sleep(0.02)
    raise AssertionError(f"{path} did not grow {growths} times within {timeout_s} s")


def _realtime_sitl(scenario: Path, folder: Path) -> subprocess.Popen[bytes]:
    """A realtime `mavctl sitl` run in a child process, recording into ``folder``."""
    return subprocess.Popen(
        realtime_sitl_command(scenario, folder),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


@contextlib.contextmanager
def _flying(scenario: Path, folder: Path) -> Iterator[subprocess.Popen[bytes]]:
    """``_realtime_sitl``, killed at the end if the test left it running."""
    proc = _realtime_sitl(scenario, folder)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.udp
@pytest.mark.slow
def test_sigkill_mid_run_then_recover(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    scenario = _scenario(tmp_path, 20.0)
    with _flying(scenario, folder) as proc:
        _wait_for_growth(folder / MCAP_NAME, proc, 30.0, growths=3)
        time.sleep(0.2)  # a little more flight, shorter than one flush interval
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    killed_at = time.time_ns()
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["status"] == "running"  # the run never finished
    # the writer child sees EOF and closes the file properly by itself
    complete = _wait_for_footer(folder / MCAP_NAME, 15.0)
    with open(complete, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    whole = _messages(complete)
    assert len(whole["/controller"]) > 100
    # nothing older than the kill is missing beyond what was in flight (< 1 s)
    with open(complete, "rb") as f:
        last_pub = max(m.publish_time for _, _, m in make_reader(f).iter_messages())
    assert killed_at - last_pub < 1_000_000_000
    damaged = folder / MCAP_NAME
    res = recover(damaged, tmp_path / "fixed.mcap")
    assert res.chunks >= 1 and res.messages > 0
    msgs = _messages(tmp_path / "fixed.mcap")
    att = msgs["/telemetry/attitude"]
    assert len(att) > 100
    assert len(msgs["/command"]) > 100
    # the tlog holds at least as much flight as the recovered MCAP (both flush together)
    data = (folder / TLOG_NAME).read_bytes()
    assert data.count(b"\xfd") > len(att)
    # the CLI does the same
    assert cli_main(["recover", str(damaged), str(tmp_path / "fixed2.mcap")]) == 0


@pytest.mark.udp
@pytest.mark.slow
def test_sigterm_finishes_the_files(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    scenario = _scenario(tmp_path, 20.0)
    with _flying(scenario, folder) as proc:
        _wait_for_growth(folder / MCAP_NAME, proc, 30.0, growths=3)  # flying, not starting
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    assert proc.returncode == 130
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["status"] == "interrupted" and manifest["exit_code"] == 130
    assert manifest["recording"]["complete"] is True
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["interrupted"] is True
    assert metrics["duration_s"] < metrics["scenario_duration_s"]
    with open(folder / MCAP_NAME, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == manifest["recording"]["messages"]
    assert (folder / "metrics.json").exists()


@pytest.mark.udp
def test_cli_run_folder_and_manifest(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    scenario = _scenario(tmp_path, 0.2)
    assert cli_main(["sitl", "--scenario", str(scenario), "--out", str(folder), "--json"]) == 0
    for name in ("run.mcap", "traffic.tlog", "manifest.json", "metrics.json"):
        assert (folder / name).stat().st_size > 0, name
    m = json.loads((folder / "manifest.json").read_text())
    assert m["status"] == "ok" and m["exit_code"] == 0 and m["command"] == "sitl"
    assert m["mavctl_version"] and m["python"]["version"]
    assert m["dependencies"]["pymavlink"] and m["dependencies"]["mcap"]
    assert m["scenario"]["duration_s"] == 0.2 and m["scenario_hash"].startswith("sha256:")
    assert m["scenario_file_hash"].startswith("sha256:")
    assert m["config"]["controller"] == "aqcsm" and m["session"]["control_rate_hz"] == 1000.0
    assert "seeds" in m and m["recording"]["complete"] is True
    steps = json.loads((folder / "metrics.json").read_text())["steps"]
    assert m["recording"]["channel_messages"]["/controller"] == steps
    assert m["git"] is None or len(m["git"]["commit"]) == 40
    # --no-record leaves only the manifest and the metrics
    bare = tmp_path / "bare"
    args = ["sitl", "--scenario", str(scenario), "--out", str(bare), "--json", "--no-record"]
    assert cli_main(args) == 0
    assert sorted(p.name for p in bare.iterdir()) == ["manifest.json", "metrics.json"]


def test_live_view_serves_the_channels() -> None:
    pytest.importorskip("foxglove")
    from mavctl.recording.live import FoxgloveLive

    live = FoxgloveLive(port=0)
    try:
        assert live.port > 0
        ids = [live.add_channel(t, name, schema) for t, (name, schema) in CHANNELS.items()]
        assert ids == list(range(len(CHANNELS)))
        live.log(0, 1_000, b'{"time_boot_ms":1}')  # no client: dropped, never queued
    finally:
        live.close()


def test_hil_state_quaternion_round_trip() -> None:
    enc = codec.Encoder(1, 1)
    msg = codec.HilStateQuaternion(123, (1.0, 0.0, 0.0, 0.0), (0.5, -0.25, 0.125))
    (rx,) = codec.Decoder().feed(enc.encode(msg))
    assert rx.msg == msg


@pytest.mark.udp
@pytest.mark.slow
def test_sigterm_while_starting_finishes_as_interrupted(tmp_path: Path) -> None:
    # SIGTERM as soon as the run folder has its manifest: mavctl is then starting the plant
    # (or, on a fast machine, just flying); either way the run ends as interrupted and its
    # manifest says so (it used to be killed there and leave the manifest "running")
    folder = tmp_path / "run"
    scenario = _scenario(tmp_path, 20.0)
    manifest_path = folder / "manifest.json"
    with _flying(scenario, folder) as proc:
        deadline = time.monotonic() + 30.0
        while not manifest_path.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        assert manifest_path.exists(), "no manifest.json within 30 s"
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
    assert proc.returncode == 130
    manifest = json.loads(manifest_path.read_text())
    assert manifest["status"] == "interrupted" and manifest["exit_code"] == 130


@pytest.mark.udp
def test_a_chunk_closes_at_its_size_bound_whatever_the_clock(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A recorder whose clock never reaches the next flush still closes chunks by size,
    so a fast loop cannot pile a whole run into one unwritten chunk."""
    from mavctl.recording import encoder

    monkeypatch.setattr(encoder, "CHUNK_BYTES", 200_000)
    folder = tmp_path / "run"
    rec = Recorder(folder, flush_interval_s=1e9, clock=lambda: 0.0, in_process=True)
    _fly(folder, _scenario(tmp_path, 2.0), rec)
    with open(folder / MCAP_NAME, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    sizes = [c.uncompressed_size for c in summary.chunk_indexes]
    assert len(sizes) >= 3, sizes  # without the bound: one chunk, written at the end
    # each closed at the first batch that took it past the bound (a batch is one 50 ms tick)
    assert all(size < 200_000 + 400_000 for size in sizes[:-1]), sizes


def test_foxglove_layout_names_only_recorded_channels() -> None:
    layout = json.loads(
        (Path(__file__).parent.parent / "docs" / "foxglove-layout.json").read_text("utf-8")
    )
    panels = layout["configById"]
    paths = [p["value"] for cfg in panels.values() for p in cfg.get("paths", [])]
    paths += [cfg["topicPath"] for cfg in panels.values() if "topicPath" in cfg]
    assert paths
    for path in paths:
        topic = path.split(".", 1)[0]
        assert topic in CHANNELS, path
        if "." in path:  # the field exists in the channel's schema
            props = CHANNELS[topic][1]["properties"]
            assert path.split(".")[1] in props, path
    follow = [cfg["followTf"] for cfg in panels.values() if "followTf" in cfg]
    assert follow == ["base_link"] and "/tf" in CHANNELS
