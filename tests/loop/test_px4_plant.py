"""`mavctl run` flies the PX4 profile against the bundled plant announcing itself as PX4
(``VehicleConfig.autopilot``; HEARTBEAT autopilot MAV_AUTOPILOT_PX4, PX4's custom-mode
encoding, OFFBOARD refused until setpoints arrive). This is the PX4 *procedure* flown
against a PX4-speaking plant, not PX4 itself (docs/ardupilot.md). The plant runs in a
thread of this process (realtime, 127.0.0.1), so the test reads what was done to it; the
recording's /events must show the procedure's steps in order."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from mavctl.cli import main as cli_main
from mavctl.link import codec
from sitl_plant.scenario import load_scenario
from sitl_plant.services import MODE_HOLD, MODE_OFFBOARD, MODE_STABILIZED, GroundServices
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for
from tests.loop.served_plant import served, wait_until

pytestmark = [pytest.mark.udp]


class Watched(GroundServices):
    """The plant's ground services, noting (vehicle time) each mode the plant takes and
    each OFFBOARD request's result. (The services, not the Vehicle, are extended: the
    compiled build's Vehicle cannot be subclassed by an interpreted class.)"""

    def __init__(self, vehicle: Vehicle, mode: int) -> None:
        super().__init__(vehicle, mode)
        self.modes: list[tuple[int, int]] = []  # (vehicle µs, main mode) on each change
        self.offboard_requests: list[tuple[int, int]] = []  # (vehicle µs, result)

    def command(self, m: codec.CommandLong) -> int:
        before = self.mode
        result = super().command(m)
        if m.command == 176 and int(m.params[1]) == MODE_OFFBOARD:
            self.offboard_requests.append((self.vehicle.time_us, result))
        if self.mode != before:
            self.modes.append((self.vehicle.time_us, self.mode))
        return result


@contextmanager
def px4_plant() -> Iterator[tuple[Vehicle, Watched, int]]:
    sc = load_scenario("paper-nominal")
    vehicle = Vehicle(
        sc,
        plant_params_for(sc),
        VehicleConfig(
            timing="realtime",
            ground_services=True,
            boot_mode=MODE_STABILIZED,
            autopilot=codec.MAV_AUTOPILOT_PX4,
            failsafe_timeout_s=2.0,
        ),
    )
    watched = Watched(vehicle, MODE_STABILIZED)
    vehicle.services = watched
    with served(vehicle) as port:
        yield vehicle, watched, port


def _events(folder: Path) -> list[dict[str, Any]]:
    with (folder / "run.mcap").open("rb") as f:
        reader = make_reader(f)
        return [
            json.loads(msg.data)
            for _, _, msg in reader.iter_messages(topics=["/events"], log_time_order=True)
        ]


def test_plant_as_px4_refuses_offboard_without_setpoints() -> None:
    sc = load_scenario("paper-nominal")
    config = VehicleConfig(
        timing="realtime",
        ground_services=True,
        boot_mode=MODE_STABILIZED,
        autopilot=codec.MAV_AUTOPILOT_PX4,
    )
    v = Vehicle(sc, plant_params_for(sc), config)
    enc = codec.Encoder(255, 191)
    hb = codec.Decoder().feed(v.greet()[0])[0].msg
    assert isinstance(hb, codec.Heartbeat) and hb.autopilot == codec.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == MODE_STABILIZED << 16

    def set_offboard() -> int:
        out = v.on_datagram(
            enc.encode(codec.CommandLong(176, (1.0, MODE_OFFBOARD, 0, 0, 0, 0, 0), 1, 1)), 0.0
        )
        acks = [r.msg for d in out for r in codec.Decoder().feed(d)]
        return next(a.result for a in acks if isinstance(a, codec.CommandAck))

    v.advance_to(2.0)
    assert set_offboard() == codec.MAV_RESULT_TEMPORARILY_REJECTED
    assert v.services is not None and v.services.mode == MODE_STABILIZED
    sp = codec.SetAttitudeTarget(2000, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5, 7, 1, 1)
    v.on_datagram(enc.encode(sp), 0.0)
    v.advance_to(2.5)
    assert set_offboard() == codec.MAV_RESULT_ACCEPTED and v.services.mode == MODE_OFFBOARD


def test_run_flies_the_px4_profile_setpoints_before_offboard_and_ends_in_hold(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    with px4_plant() as (vehicle, watched, port):
        code = cli_main(
            [
                "run",
                "--connect",
                f"127.0.0.1:{port}",
                "--scenario",
                "ardupilot-steps",
                "--controller",
                "aqcsm",
                "--rate-hz",
                "200",
                "--timeout",
                "60",
                "--allow-failed",
                "--out",
                str(out),
            ]
        )
        err = capsys.readouterr().err
        wait_until("the plant to hold", lambda: watched.mode == MODE_HOLD)
        assert vehicle.armed  # handed to HOLD in flight, not disarmed
    assert code == 0, err
    record = json.loads((out / "metrics.json").read_text())
    proc = record["procedure"]
    assert proc["profile"] == "px4" and proc["granted_rate_hz"] == 200.0
    assert proc["safe_end_mode"] == "HOLD"
    # OFFBOARD was asked for once and granted: the setpoint stream had started (the plant
    # refuses it otherwise), and the last mode is PX4's AUTO.LOITER
    assert [r for _, r in watched.offboard_requests] == [codec.MAV_RESULT_ACCEPTED]
    assert [m for _, m in watched.modes] == [MODE_OFFBOARD, MODE_HOLD]
    assert "setpoints: level attitude" in err and "mode: OFFBOARD set" in err
    # it flew the steps and tracked them
    roll, yaw = record["axes"]["roll"], record["axes"]["yaw"]
    assert roll["step_deg"] == pytest.approx(10.0) and yaw["step_deg"] == pytest.approx(30.0)
    assert roll["rise_time_s"] is not None and yaw["rise_time_s"] is not None
    assert record["judgement"]["verdict"] != "failed", record["judgement"]["reasons"]
    # the recording's events hold every procedure step, in the order they were taken
    events = _events(out)
    steps = [e for e in events if e["kind"].startswith("procedure:")]
    kinds = [e["kind"].removeprefix("procedure:") for e in steps]
    # (the echo of a STATUSTEXT is not a step there: the message itself is recorded)
    assert [(s["kind"], s["detail"]) for s in proc["steps"] if s["kind"] != "vehicle-says"] == [
        (k, e["text"]) for k, e in zip(kinds, steps, strict=True)
    ]
    order = ["vehicle", "parameters", "stream-rate", "delay-bound", "model", "setpoints"]
    order += ["mode", "arm"]
    order += ["take-off", "hand-over", "end"]
    assert [k for i, k in enumerate(kinds) if k not in kinds[:i]] == order
    assert "granted 200 Hz" in steps[kinds.index("stream-rate")]["text"]
    assert "command round trip" in steps[kinds.index("stream-rate")]["text"]
    assert steps[-1]["text"] == "the flight ended: the vehicle holds in HOLD"
    # the bridge's flight lies between the hand-over and the end
    flying = [i for i, e in enumerate(events) if e["kind"] == "state" and "flying" in e["text"]]
    assert flying and events.index(steps[kinds.index("hand-over")]) < flying[0]
    assert flying[0] < events.index(steps[-1])
