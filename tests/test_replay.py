"""Replay of flight logs over UDP on 127.0.0.1, and the open-loop recorder."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega

from mavctl.control.base import Measurement, Reference
from mavctl.frames import wrap_pi
from mavctl.link import codec
from tests.shared_logs import SOLO, TLOG, needs
from tools.attitude_view import attitude_view
from tools.logtypes import read_log
from tools.replay import (
    Datagram,
    OpenLoopRecorder,
    datagrams_for,
    main,
    open_loop_datagrams,
    replay,
    select,
)

needs_solo = needs(SOLO)
needs_tlog = needs(TLOG)
SLICE_START_S = 15.0
SLICE_S = 5.0
RECEIVE_TIMEOUT_S = 10.0  # a bound on a failure, never a wait for success


class _Collector(asyncio.DatagramProtocol):
    def __init__(self, expected: int) -> None:
        self.got: list[bytes] = []
        self.expected = expected
        self.done = asyncio.Event()
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.DatagramTransport)
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.got.append(data)
        if len(self.got) >= self.expected:
            self.done.set()


async def _receive_replay(chosen: Sequence[Datagram], *, listen: bool = False) -> list[bytes]:
    loop = asyncio.get_running_loop()
    transport, proto = await loop.create_datagram_endpoint(
        lambda: _Collector(len(chosen)), local_addr=("127.0.0.1", 0)
    )
    try:
        if listen:
            bound: asyncio.Future[tuple[str, int]] = loop.create_future()
            task = asyncio.create_task(
                replay(chosen, listen=("127.0.0.1", 0), speed=0.0, on_listening=bound.set_result)
            )
            addr = await asyncio.wait_for(bound, RECEIVE_TIMEOUT_S)
            transport.sendto(b"hello", addr)  # the replay answers whoever speaks first
            stats = await asyncio.wait_for(task, RECEIVE_TIMEOUT_S)
        else:
            port = transport.get_extra_info("sockname")[1]
            stats = await replay(chosen, connect=("127.0.0.1", port), speed=0.0)
        assert stats.datagrams == len(chosen)
        await asyncio.wait_for(proto.done.wait(), RECEIVE_TIMEOUT_S)
    finally:
        transport.close()
    return proto.got


@needs_solo
def test_bin_slice_arrives_as_mavlink2_attitude_imu_heartbeat() -> None:
    log = read_log(SOLO)
    view = attitude_view(log)
    t0 = float(view.time_s[0])
    chosen = select(datagrams_for(log), SLICE_START_S, SLICE_S, t0)
    got = asyncio.run(_receive_replay(chosen))
    assert got == [d.data for d in chosen]  # nothing lost, nothing reordered on loopback
    decoder = codec.Decoder()
    msgs = [rx.msg for d in got for rx in decoder.feed(d)]
    assert decoder.stats.bad_crc == 0 and decoder.stats.garbage_bytes == 0
    lo, hi = t0 + SLICE_START_S, t0 + SLICE_START_S + SLICE_S
    att_t = log.main("ATT").time_s
    imu_t = log.main("IMU").time_s
    atts = [m for m in msgs if isinstance(m, codec.Attitude)]
    assert len(atts) == int(((att_t >= lo) & (att_t < hi)).sum()) > 40
    assert sum(isinstance(m, codec.HighresImu) for m in msgs) == int(
        ((imu_t >= lo) & (imu_t < hi)).sum()
    )
    beats = [m for m in msgs if isinstance(m, codec.Heartbeat)]
    assert len(beats) == 5 and all(b.armed for b in beats)  # airborne at 15-20 s
    # values: the logged attitude, as float32
    i = int(np.searchsorted(att_t, atts[0].time_boot_ms / 1000.0 - 1e-4))
    assert atts[0].roll_rad == pytest.approx(np.radians(log.main("ATT")["Roll"][i]), abs=1e-6)


@needs_solo
def test_listen_mode_sends_to_the_first_peer() -> None:
    log = read_log(SOLO)
    t0 = float(attitude_view(log).time_s[0])
    chosen = select(datagrams_for(log), SLICE_START_S, 1.0, t0)
    got = asyncio.run(_receive_replay(chosen, listen=True))
    assert got == [d.data for d in chosen]


@needs_tlog
def test_tlog_slice_is_resent_byte_for_byte() -> None:
    log = read_log(TLOG)
    data = TLOG.read_bytes()
    t0 = log.time_range_s[0]
    chosen = select(datagrams_for(log), 600.0, SLICE_S, t0)
    assert len(chosen) > 100
    got = asyncio.run(_receive_replay(chosen))
    assert got == [d.data for d in chosen]
    assert all(d.data in data for d in chosen[:50])
    parser = ardupilotmega.MAVLink(None)
    parser.robust_parsing = True
    names = []
    for d in got:
        for m in parser.parse_buffer(d) or []:
            names.append(m.get_type())
    assert names == [d.name for d in chosen]  # each datagram decodes to its logged type


@needs_solo
def test_open_loop_aqcsm_pushes_towards_the_logged_reference() -> None:
    log = read_log(SOLO)
    view = attitude_view(log)
    t0 = float(view.time_s[0])
    lo, hi = t0 + 16.0, t0 + 21.0  # the first yaw turn
    rec = OpenLoopRecorder("aqcsm", view)
    for d in open_loop_datagrams(view, lo, hi):
        rec.feed(d)
    n_att = int(((view.time_s >= lo) & (view.time_s < hi)).sum())
    assert len(rec.rows) == n_att
    tq = np.array([[r[f"torque_{a}_nm"] for a in ("roll", "pitch", "yaw")] for r in rec.rows])
    assert np.all(np.isfinite(tq)) and np.abs(tq[:, 2]).max() > 1e-3
    # the same controller fed the logged values directly (float32 as on the wire) agrees
    ctrl = OpenLoopRecorder("aqcsm", view)._controller
    f32 = np.float32
    for k, r in enumerate(rec.rows):
        j = int(np.argmin(np.abs(view.time_s - r["log_time_s"])))
        assert view.rate_time_s is not None
        assert view.roll_rate_rad_s is not None and view.pitch_rate_rad_s is not None
        assert view.yaw_rate_rad_s is not None
        p, q, w = (
            float(f32(np.interp(view.time_s[j], view.rate_time_s, x)))
            for x in (view.roll_rate_rad_s, view.pitch_rate_rad_s, view.yaw_rate_rad_s)
        )
        meas = Measurement(
            r["time_s"],
            float(f32(view.roll_rad[j])),
            float(f32(view.pitch_rad[j])),
            float(f32(wrap_pi(view.yaw_rad[j]))),
            (p, q, w),
        )
        ref = Reference(*(np.radians(r[f"{a}_ref_deg"]) for a in ("roll", "pitch", "yaw")))
        direct = ctrl.update(r["time_s"], meas, ref).torque_frd_nm
        assert direct == pytest.approx(tuple(tq[k]), rel=1e-9, abs=1e-12)
    summary = rec.summary()
    assert summary["samples"] == n_att and "correlation_with_logged_output" in summary["yaw"]


@needs_solo
def test_cli_open_loop_writes_csv_and_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [str(SOLO), "--bridge", "smc", "--out", str(tmp_path), "--start", "16", "--duration", "3"]
    )
    assert code == 0
    lines = (tmp_path / "openloop.csv").read_text().splitlines()
    assert lines[0].startswith("log_time_s,") and len(lines) > 20
    assert (tmp_path / "openloop.json").is_file()


def test_cli_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"definitely not a flight log" * 10)
    assert main([str(junk), "--connect", "127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        main([str(junk), "--connect", "no-port-here"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "HOST:PORT" in err
    assert main([str(tmp_path / "missing.BIN"), "--connect", "127.0.0.1:9"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


@needs_solo
def test_open_loop_recorder_ignores_strangers_and_non_finite_samples() -> None:
    view = attitude_view(read_log(SOLO))
    rec = OpenLoopRecorder("aqcsm", view)
    t_ms = int(view.time_s[0] * 1000) + 100
    good = codec.Encoder(1, 1).encode(codec.Attitude(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    stranger = codec.Encoder(7, 1).encode(codec.Attitude(10**9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    bad = codec.Encoder(1, 1).encode(
        codec.Attitude(t_ms + 10, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0)
    )
    for d in (stranger, bad, good):
        rec.feed(d)
    s = rec.summary()
    assert (s["samples"], s["rejected_foreign"], s["rejected_values"]) == (1, 1, 1)


@pytest.mark.udp
def test_a_tlog_replays_open_loop_or_says_why_not(tmp_path: Path) -> None:
    """A tlog's times are Unix seconds: ATTITUDE.time_boot_ms is sent relative to its first
    sample (it used to overflow the uint32 and end in a traceback), and a tlog without
    attitude demands is refused in one line."""
    from mavctl.cli import main as cli_main
    from tools.logtypes import read_log
    from tools.replay import _view, attitude_messages, time_boot_offset_s

    scenario = tmp_path / "short.toml"
    scenario.write_text('name = "short"\nduration_s = 0.5\n')
    assert cli_main(["sitl", "--scenario", str(scenario), "--out", str(tmp_path / "r")]) == 0
    tlog = tmp_path / "r" / "traffic.tlog"
    view = _view(read_log(tlog))
    assert time_boot_offset_s(view) == float(view.time_s[0]) > 1e9
    msgs = attitude_messages(view)
    stamps = [m.time_boot_ms for _, m in msgs]
    # the tlog's clock is the reception time: a lockstep flight is recorded faster than real
    # time, so only the origin and the order are known here
    assert stamps[0] == 0 < stamps[-1] and stamps == sorted(stamps)
    code = cli_main(
        ["replay", str(tlog), "--bridge", "aqcsm", "--out", str(tmp_path / "o"),
         "--connect", "127.0.0.1:9", "--speed", "0", "--quiet"]
    )  # fmt: skip
    assert code == 2
