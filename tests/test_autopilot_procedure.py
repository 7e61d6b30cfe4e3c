"""The ArduPilot flight procedure against a small stand-in for ArduCopter (no SITL
needed): rate negotiation, pre-arm reasons, GUIDED_NOGPS, take-off, and a safe end in a
holding mode after a normal end, on SIGINT, and on an error, never leaving a body-rate
setpoint as the last command."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from mavctl.cli import main as cli_main
from mavctl.link import codec

# real UDP sockets and a vehicle thread on the wall clock: the slow lane
pytestmark = pytest.mark.udp

PARAMS = {
    "SCHED_LOOP_RATE": 400.0,
    "GUID_OPTIONS": 0.0,
    "GUID_TIMEOUT": 3.0,
    "WPNAV_SPEED_UP": 250.0,
    "FRAME_CLASS": 1.0,
    "FRAME_TYPE": 0.0,
    "MOT_THST_HOVER": 0.39,
    "ATC_RAT_RLL_P": 0.135,
    "ATC_RAT_PIT_P": 0.135,
    "ATC_RAT_YAW_P": 0.3,
    "ATC_ACCEL_R_MAX": 110000.0,
    "ATC_ACCEL_P_MAX": 110000.0,
    "ATC_ACCEL_Y_MAX": 27000.0,
}


class FakeCopter(threading.Thread):
    """ArduCopter as a client sees it: refuses intervals under 3 ms, fails pre-arm twice,
    climbs at the demanded rate in GUIDED_NOGPS, holds the attitude it is told (a first-
    order response), refuses BRAKE when ``no_position``. Runs on the wall clock."""

    def __init__(self, *, no_position: bool = False, climbs: bool = True) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.002)
        self.port = self.sock.getsockname()[1]
        self.enc = codec.Encoder(1, 1)
        self.dec = codec.Decoder()
        self.no_position = no_position
        self.climbs = climbs
        self.peer: tuple[str, int] | None = None
        self.mode = 0
        self.armed = False
        self.arm_refusals = 2
        self.alt_m = 0.0
        self.att = (0.0, 0.0, 0.0)
        self.interval_s = 0.0
        self.setpoints: list[tuple[float, int]] = []  # (time, type_mask)
        self.modes: list[tuple[float, int]] = []
        self.rate_setpoint = threading.Event()
        self.stop_flag = threading.Event()
        self.sigint_on_rates = False
        self._sp = (1.0, 0.0, 0.0, 0.0)
        self._thrust = 0.5

    def send(self, msg: codec.Message) -> None:
        if self.peer is not None:
            self.sock.sendto(self.enc.encode(msg), self.peer)

    def ack(self, command: int, result: int) -> None:
        self.send(codec.CommandAck(command, result, 255, 191))

    def handle(self, m: codec.Message) -> None:
        if isinstance(m, codec.ParamRequestRead) and m.param_id in PARAMS:
            self.send(codec.ParamValue(m.param_id, PARAMS[m.param_id]))
        elif isinstance(m, codec.CommandLong):
            if m.command == codec.MAV_CMD_SET_MESSAGE_INTERVAL:
                us = m.params[1]
                if us < 3000:
                    self.send(codec.Statustext(6, "Requested rate too fast"))
                    self.ack(m.command, codec.MAV_RESULT_DENIED)
                else:
                    if int(m.params[0]) == 30:
                        self.interval_s = us * 1e-6
                    self.ack(m.command, codec.MAV_RESULT_ACCEPTED)
            elif m.command == codec.MAV_CMD_DO_SET_MODE:
                mode = int(m.params[1])
                if mode in (17, 5) and self.no_position:
                    self.send(codec.Statustext(6, "Mode change failed: requires position"))
                    self.ack(m.command, codec.MAV_RESULT_FAILED)
                else:
                    self.mode = mode
                    self.modes.append((time.monotonic(), mode))
                    self.ack(m.command, codec.MAV_RESULT_ACCEPTED)
            elif m.command == codec.MAV_CMD_COMPONENT_ARM_DISARM:
                if m.params[0] < 0.5:
                    self.ack(m.command, codec.MAV_RESULT_FAILED)  # not in flight
                elif self.arm_refusals > 0:
                    self.arm_refusals -= 1
                    self.send(codec.Statustext(2, "PreArm: Gyros inconsistent"))
                    self.ack(m.command, codec.MAV_RESULT_FAILED)
                else:
                    self.armed = True
                    self.ack(m.command, codec.MAV_RESULT_ACCEPTED)
            else:
                self.ack(m.command, codec.MAV_RESULT_UNSUPPORTED)
        elif isinstance(m, codec.SetAttitudeTarget):
            self.setpoints.append((time.monotonic(), m.type_mask))
            self._thrust = m.thrust
            if m.type_mask & codec.ATTITUDE_TARGET_IGNORE_ATTITUDE:
                self.rate_setpoint.set()
                if self.sigint_on_rates:
                    self.sigint_on_rates = False
                    os.kill(os.getpid(), signal.SIGINT)

    def run(self) -> None:
        last_tel = last_hb = time.monotonic()
        boot = last_tel
        while not self.stop_flag.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
                self.peer = addr
                for rx in self.dec.feed(data):
                    self.handle(rx.msg)
            except TimeoutError:
                pass
            now = time.monotonic()
            if self.peer is None:
                continue
            dt = now - last_tel
            if self.interval_s and dt >= self.interval_s:
                last_tel = now
                if self.armed and self.mode == 20 and self.climbs:
                    self.alt_m += (self._thrust - 0.5) * 2 * 2.5 * dt
                t_ms = int((now - boot) * 1000)
                self.send(codec.Attitude(t_ms, *self.att, 0.0, 0.0, 0.0))
                self.send(codec.GlobalPositionInt(t_ms, int(self.alt_m * 1000), 0))
            if now - last_hb >= 0.2:
                last_hb = now
                base = codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    codec.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                )
                self.send(codec.Heartbeat(2, codec.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode))
        self.sock.close()

    def last_command_before_hold_mode(self) -> int:
        """The type mask of the last setpoint before the final holding mode was set."""
        t_mode = self.modes[-1][0]
        before = [mask for t, mask in self.setpoints if t <= t_mode]
        return before[-1]


def _run(fake: FakeCopter, tmp: Path, *extra: str) -> tuple[int, dict[str, Any] | None]:
    fake.start()
    try:
        code = cli_main(
            [
                "run",
                "--connect",
                f"localhost:{fake.port}",
                "--scenario",
                "ardupilot-steps",
                "--controller",
                "pid",
                "--takeoff-m",
                "1.0",
                "--timeout",
                "30",
                "--out",
                str(tmp),
                *extra,
            ]
        )
    finally:
        fake.stop_flag.set()
        fake.join(timeout=5)
    path = tmp / "metrics.json"
    return code, json.loads(path.read_text()) if path.exists() else None


def _recorded_steps(folder: Path) -> list[tuple[str, str]]:
    """The procedure's steps in the recording's /events, in log-time order."""
    with (folder / "run.mcap").open("rb") as f:
        events = [
            json.loads(m.data)
            for _, _, m in make_reader(f).iter_messages(topics=["/events"], log_time_order=True)
        ]
    return [
        (e["kind"].removeprefix("procedure:"), e["text"])
        for e in events
        if e["kind"].startswith("procedure:")
    ]


def _first_kinds(steps: list[tuple[str, str]]) -> list[str]:
    kinds = [k for k, _ in steps]
    return [k for i, k in enumerate(kinds) if k not in kinds[:i]]


def test_normal_end_hands_over_to_brake(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fake = FakeCopter()
    code, record = _run(fake, tmp_path)
    err = capsys.readouterr().err
    assert record is not None and code in (0, 3), err
    assert "pre-arm: PreArm: Gyros inconsistent" in err  # the vehicle's reason, shown
    assert "granted 200 Hz" in err
    proc = record["procedure"]
    assert isinstance(proc, dict) and proc["safe_end_mode"] == "BRAKE"
    assert [m for _, m in fake.modes] == [20, 17]
    # the last command before BRAKE was a level attitude, not a body rate
    assert fake.last_command_before_hold_mode() == 7
    assert isinstance(record["steps"], int) and record["steps"] > 0
    # every step is in the recording too, in order: the same as metrics.json's
    steps = _recorded_steps(tmp_path)
    assert steps == [(s["kind"], s["detail"]) for s in proc["steps"] if s["kind"] != "vehicle-says"]
    assert _first_kinds(steps) == [
        "vehicle",
        "parameters",
        "stream-rate",
        "model",
        "mode",
        "pre-arm",
        "arm",
        "take-off",
        "hand-over",
        "end",
    ]
    rate = dict(steps)["stream-rate"]
    assert "refused 1000 Hz" in rate and "granted 200 Hz" in rate
    assert ("pre-arm", "PreArm: Gyros inconsistent") in steps
    assert ("mode", "GUIDED_NOGPS set") in steps
    assert steps[-2:] == [
        ("mode", "BRAKE set"),
        ("end", "the flight ended: the vehicle holds in BRAKE"),
    ]


def test_sigint_in_flight_ends_in_a_holding_mode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fake = FakeCopter(no_position=True)
    fake.sigint_on_rates = True  # Ctrl-C at the first body-rate setpoint
    code, record = _run(fake, tmp_path)
    err = capsys.readouterr().err
    assert code == 130, err
    assert "BRAKE refused" in err and "LOITER refused" in err
    assert record is not None
    proc = record["procedure"]
    assert isinstance(proc, dict) and proc["safe_end_mode"] == "ALT_HOLD"
    assert fake.modes[-1][1] == 2
    assert fake.last_command_before_hold_mode() == 7
    steps = _recorded_steps(tmp_path)
    assert ("hand-over" in _first_kinds(steps)) and steps[-1] == (
        "end",
        "interrupted: the vehicle holds in ALT_HOLD",
    )
    assert [d for k, d in steps if k == "mode"][-3:] == [
        "BRAKE refused (result 4): Mode change failed: requires position",
        "LOITER refused (result 4): Mode change failed: requires position",
        "ALT_HOLD set",
    ]


def test_an_error_during_take_off_still_ends_safely(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fake = FakeCopter(climbs=False)
    code, record = _run(fake, tmp_path, "--takeoff-timeout", "1.5")
    err = capsys.readouterr().err
    assert code == 1
    assert "take-off did not reach 1 m" in err
    assert "the vehicle holds in BRAKE" in err
    assert fake.modes[-1][1] == 17 and fake.last_command_before_hold_mode() == 7
    assert not fake.rate_setpoint.is_set()  # no body-rate setpoint was ever sent
    assert record is None  # the flight never started: no metrics, the manifest says failed
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["status"] == "failed"
    # the recording (started once the rate was granted) ends with the error's safe end
    steps = _recorded_steps(tmp_path)
    assert "hand-over" not in _first_kinds(steps)
    assert steps[-1][0] == "end" and steps[-1][1].startswith("error: take-off did not reach 1 m")
    assert steps[-1][1].endswith("the vehicle holds in BRAKE")


def test_references_are_relative_to_the_hand_over_attitude() -> None:
    from mavctl.run.autopilot import relative_reference

    def base(t: float) -> tuple[float, float, float]:
        return (0.0, 0.0, 0.0) if t < 1.0 else (math.radians(10.0), 0.0, math.radians(30.0))

    ref = relative_reference(base, (0.01, -0.02, math.radians(170.0)))
    assert ref(0.0) == pytest.approx((0.01, -0.02, math.radians(170.0)))
    # +30 deg from a heading of 170 deg is -160 deg (wrapped), the short way round
    assert ref(2.0) == pytest.approx((0.01 + math.radians(10.0), -0.02, math.radians(-160.0)))
