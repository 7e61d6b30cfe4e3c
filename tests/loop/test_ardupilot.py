"""``mavctl run`` against ArduCopter V4.7.0-dev SITL (../shared/ardupilot).

One SITL boot for the module (real time: the controller's round trip against the
autopilot's 400 Hz loop is what is flown), two links to it: UDP (its SERIAL1 is a UDP
client to our udpin port) and TCP (its SERIAL0 server). The first flight boots through
the pre-arm checks, arms, sets GUIDED_NOGPS, takes off and flies a roll and a yaw step
with AQCSM through attitude-target; the second, over TCP, finds the vehicle flying and
flies the same steps with the PID. Both must end in a holding mode and be judged ok.
Every wait is bounded; the SITL process group is killed at the end.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from mavctl.cli import main as cli_main
from mavctl.run.arducopter import ArduCopterSitl, NoFreeInstance, available, sitl_dir

SITL_DIR = sitl_dir()
pytestmark = pytest.mark.skipif(
    not available(SITL_DIR),
    reason=f"ArduCopter SITL not found in {SITL_DIR} (start-sitl and arducopter)",
)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Sitl(ArduCopterSitl):
    """The module's instance: SERIAL1 a UDP client of ``udp_port`` on this machine."""

    def __init__(self, folder: Path) -> None:
        self.udp_port = _free_udp_port()
        super().__init__(folder, serial1=f"udpclient:127.0.0.1:{self.udp_port}", home=SITL_DIR)


@pytest.fixture(scope="module")
def sitl(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Sitl]:
    try:
        s = Sitl(tmp_path_factory.mktemp("arducopter"))
    except NoFreeInstance as exc:
        pytest.skip(str(exc))
    with s:
        yield s


def _fly(link: str, controller: str, out: Path, *extra: str) -> dict[str, Any]:
    code = cli_main(
        [
            "run",
            "--connect",
            link,
            "--scenario",
            "ardupilot-steps",
            "--controller",
            controller,
            "--out",
            str(out),
            "--timeout",
            "60",
            "--prearm-timeout",
            "120",
            "--no-record",
            *extra,
        ]
    )
    assert code == 0, f"mavctl run exited {code} (its steps are on stderr)"
    record: dict[str, Any] = json.loads((out / "metrics.json").read_text())
    return record


def _check(record: dict[str, Any], *, took_off: bool, requested_hz: float) -> None:
    proc = record["procedure"]
    assert proc["profile"] == "ardupilot"
    # ArduCopter refuses intervals under 3 ms at its 400 Hz loop: 200 Hz is granted
    assert proc["requested_rate_hz"] == requested_hz and proc["granted_rate_hz"] == 200.0
    assert record["control_rate_hz"] == 200.0
    details = [(s["kind"], s["detail"]) for s in proc["steps"]]
    assert ("mode", "GUIDED_NOGPS set") in details
    if took_off:
        assert any(k == "arm" for k, _ in details)
        assert any(k == "take-off" and d.startswith("climbing") for k, d in details)
    assert any(k == "hand-over" for k, _ in details)
    assert proc["safe_end_mode"] in ("BRAKE", "LOITER", "ALT_HOLD")
    # the steps were flown, relative to the heading at hand-over, and tracked
    roll, yaw = record["axes"]["roll"], record["axes"]["yaw"]
    assert roll["step_deg"] == pytest.approx(10.0) and yaw["step_deg"] == pytest.approx(30.0)
    assert roll["rise_time_s"] is not None and yaw["rise_time_s"] is not None
    judgement = record["judgement"]
    # a real autopilot in real time: how often the torque sits at its limit, or whether the
    # bridge fell behind, depends on the machine's load, so those may degrade the flight;
    # nothing may fail it, and a refused rate must degrade it
    assert judgement["verdict"] in ("ok", "degraded"), judgement["reasons"]
    reduced = f"telemetry rate reduced to 200 Hz of {requested_hz:g} Hz requested"
    if requested_hz != 200.0:
        assert judgement["verdict"] == "degraded" and reduced in judgement["reasons"]
    load_dependent = ("torque saturated", "bridge", "behind", "late", "prediction", reduced)
    for reason in judgement["reasons"]:
        assert any(word in reason for word in load_dependent), judgement["reasons"]


def test_udp_boot_arm_takeoff_and_steps_with_aqcsm(sitl: Sitl, tmp_path: Path) -> None:
    link = f"udpin:127.0.0.1:{sitl.udp_port}"
    record = _fly(link, "aqcsm", tmp_path / "aqcsm", "--rate-hz", "200")
    _check(record, took_off=True, requested_hz=200.0)


def test_tcp_negotiated_rate_and_steps_with_pid(sitl: Sitl, tmp_path: Path) -> None:
    # the default 1000 Hz is refused: the fastest rate the 400 Hz loop divides is taken
    record = _fly(f"tcp:localhost:{sitl.tcp_port}", "pid", tmp_path / "pid")
    _check(record, took_off=False, requested_hz=1000.0)
