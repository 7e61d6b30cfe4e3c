"""The closed loop over real UDP sockets on 127.0.0.1 (plant in a child process)."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from mavctl.run.control_loop import BridgeSession
from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec, make_session, run_metrics
from mavctl.run.sitl import run_sitl
from sitl_plant.scenario import load_scenario

pytestmark = pytest.mark.udp

SHORT = """
name = "short"
description = "two seconds, one roll step"
duration_s = 2.0
[[reference]]
time_s = 0.2
roll_deg = 5.0
"""


@pytest.mark.parametrize("output", ["torque", "motors", "attitude-target"])
def test_udp_lockstep_trajectory_equals_the_in_process_one(output: str) -> None:
    spec = RunSpec(load_scenario("paper-nominal"), output=output)
    udp = asyncio.run(run_sitl(spec, timeout_s=120.0))
    local = run_inprocess(spec)
    assert udp.session.trace.time_s == local.session.trace.time_s
    assert udp.session.trace.angle_rad == local.session.trace.angle_rad
    assert udp.session.trace.torque_nm == local.session.trace.torque_nm
    m = run_metrics(spec, udp.session, udp.wall_s)
    assert m["steps"] == 5001
    assert m["link"]["decoder"]["bad_crc"] == 0


@pytest.mark.parametrize("output", ["torque", "motors", "attitude-target"])
def test_udp_realtime_closes_the_loop_and_reports_latency(tmp_path: Path, output: str) -> None:
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    spec = RunSpec(load_scenario(str(path)), timing="realtime", output=output)
    result = asyncio.run(run_sitl(spec, timeout_s=60.0))
    m = run_metrics(spec, result.session, result.wall_s)
    assert m["timing"] == "realtime"
    assert m["steps"] > 0
    loop = m["loop"]
    assert loop["achieved_rate_hz"] > 0 and loop["latency_ms_p99"] is not None
    assert loop["latency_ms_p50"] <= loop["latency_ms_p99"] <= loop["latency_ms_max"]
    # Closure and the verdict only: how fast the loop ran depends on the machine's load
    # (bench.starvation and bench.link_udp measure it). A busy machine may make the
    # bridge fall behind: then the run is degraded and its health record says why.
    roll_deg = [math.degrees(a[0]) for a in result.session.trace.angle_rad]
    assert_closed_and_judged(m, roll_deg, 5.0)


def assert_closed_and_judged(m: dict[str, Any], roll_deg: list[float], step_deg: float) -> None:
    """The loop closed (the roll went more than half way to the step: how well it held it
    depends on the load) and the verdict agrees with the health record: a bridge that fell
    behind or dropped samples is never judged ok, and a verdict that is not ok says why."""
    assert max(roll_deg) > 0.5 * step_deg
    judgement = m["judgement"]
    assert judgement["verdict"] in ("ok", "degraded", "failed")
    health = m["health"]
    if health["behind_s"] > 0 or health["dropped_stale_samples"] > 0:
        assert judgement["verdict"] != "ok", judgement
    if judgement["verdict"] != "ok":
        assert judgement["reasons"], judgement


def test_a_stop_set_while_the_plant_starts_ends_the_run_interrupted(tmp_path: Path) -> None:
    """The CLI owns SIGINT/SIGTERM for the whole command and hands the bridge a stop event:
    set before the flight (a signal while the plant was starting), nothing flies, the plant
    is stopped again and the run says it was interrupted."""
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    spec = RunSpec(load_scenario(str(path)), timing="realtime")

    async def go() -> tuple[bool, int, str]:
        stop = asyncio.Event()
        stop.set()
        r = await run_sitl(spec, timeout_s=60.0, stop=stop)
        return r.interrupted, r.session.stats.commands_sent, r.plant_stderr

    interrupted, sent, plant = asyncio.run(go())
    assert interrupted and sent == 0
    assert "Traceback" not in plant


def test_a_stop_set_mid_flight_ends_the_run_interrupted(tmp_path: Path) -> None:
    path = tmp_path / "short.toml"
    path.write_text(SHORT.replace("2.0", "30.0"))
    spec = RunSpec(load_scenario(str(path)), timing="realtime")
    session = make_session(spec)
    stop = asyncio.Event()

    class StopAfter:
        """A recorder that sets the stop event, as the CLI's signal handler would."""

        def on_rx(self, datagram: bytes, t_s: float) -> None:
            pass

        def on_tx(self, datagrams: list[bytes], t_s: float) -> None:
            pass

        def on_timer(self, s: BridgeSession) -> None:
            if s.stats.commands_sent >= 500:
                stop.set()

    r = asyncio.run(
        run_sitl(spec, session=session, timeout_s=120.0, stop=stop, recorder=StopAfter())
    )
    assert r.interrupted
    assert 500 <= session.stats.commands_sent < 25_000  # stopped long before the 30 s end
    assert not session.done


def test_a_missing_vehicle_gives_a_clear_error() -> None:
    from mavctl.run.bridge import BridgeError, run_bridge

    spec = RunSpec(load_scenario("paper-nominal"))
    with pytest.raises(BridgeError, match="no end within"):
        asyncio.run(run_bridge(make_session(spec), ("127.0.0.1", 9), timeout_s=0.5))


def test_cli_sitl_writes_metrics_and_prints_json(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "mavctl.cli", "sitl", "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout)
    saved = json.loads((out / "metrics.json").read_text())
    assert printed == saved
    assert set(saved) >= {
        "scenario",
        "controller",
        "output",
        "timing",
        "control_rate_hz",
        "duration_s",
        "steps",
        "wall_s",
        "realtime_factor",
        "loop",
        "axes",
    }
    assert set(saved["loop"]) == {
        "achieved_rate_hz",
        "missed_periods",
        "latency_ms_p50",
        "latency_ms_p99",
        "latency_ms_max",
    }
    for name in ("roll", "pitch", "yaw"):
        a = saved["axes"][name]
        assert a["settling_time_s"] <= 2.0 and a["overshoot_pct"] <= 5.0
        assert a["steady_state_error_deg"] <= 0.1
    assert saved["judgement"]["verdict"] == "ok"
    assert saved["judgement"]["reasons"] == []
    assert json.loads((out / "manifest.json").read_text())["status"] == "ok"


SHORT_STEP_TOML = """
name = "short-step"
description = "a 10 deg roll step at 0.2 s, 1.5 s long"
duration_s = 1.5
output = "torque"
[[reference]]
time_s = 0.2
roll_deg = 10.0
"""
# The PID with no roll rate gains: deterministic in lockstep, the vehicle never rolls.
NO_ROLL_GAINS = ["ATC_RAT_RLL_P=0", "ATC_RAT_RLL_I=0", "ATC_RAT_RLL_D=0"]


def test_cli_sitl_a_failed_flight_exits_3_and_says_why(tmp_path: Path) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_STEP_TOML)
    base = [sys.executable, "-m", "mavctl.cli", "sitl", "--scenario", str(scenario)]
    base += ["--controller", "pid", "--no-record"]
    for option in NO_ROLL_GAINS:
        base += ["--option", option]
    out = tmp_path / "run"
    proc = subprocess.run([*base, "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stderr
    reason = "roll: did not follow the reference (moved 0% of the reference's 10.0 deg"
    assert proc.stdout.splitlines()[-2].startswith("verdict: failed -- " + reason)
    assert "mavctl: flight failed: " + reason in proc.stderr
    assert "Traceback" not in proc.stderr
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["judgement"]["verdict"] == "failed"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "failed" and manifest["exit_code"] == 3
    # a sweep that wants 0 anyway still hears about it
    proc = subprocess.run(
        [*base, "--out", str(tmp_path / "again"), "--allow-failed"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "flight failed" in proc.stderr and "--allow-failed" in proc.stderr


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["sitl", "--scenario", "no-such-scenario"], "neither a bundled scenario"),
        (["sitl", "--rate-hz", "0"], "control rate"),
        (["run", "--connect", "nonsense"], "HOST:PORT"),
        (["sitl", "--option", "no_such_option=1"], "aqcsm option no_such_option: unknown"),
    ],
)
def test_cli_bad_input_is_one_line_and_non_zero(argv: list[str], message: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mavctl.cli", *argv], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr


def test_plant_cli_rejects_a_bad_scenario_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('duration_s = "long"\n')
    proc = subprocess.run(
        [sys.executable, "-m", "sitl_plant.cli", "--scenario", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "duration_s" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
