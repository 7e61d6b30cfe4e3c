"""Standard MAVLink tools against the bundled plant (realtime, 127.0.0.1): MAVSDK 4.x and
MAVProxy, both from pip (the ``test`` extra). The plant runs in a thread of this process,
so that the tests read what the tools did to it (its mode, parameters, arming) directly.
Every wait polls a condition under a time-out; rates are counted in vehicle time."""

from __future__ import annotations

import itertools
import math
import queue
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from sitl_plant.scenario import load_scenario
from sitl_plant.services import MODE_HOLD, MODE_OFFBOARD, MODE_STABILIZED
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for
from tests.loop.served_plant import WAIT_S, served, wait_until

pytestmark = [pytest.mark.udp, pytest.mark.slow]


@contextmanager
def plant_in_thread(mode: int) -> Iterator[tuple[Vehicle, int]]:
    sc = load_scenario("paper-nominal")
    vehicle = Vehicle(
        sc,
        plant_params_for(sc),
        VehicleConfig(
            timing="realtime",
            ground_services=True,
            boot_mode=mode,
            failsafe_timeout_s=2.0,
        ),
    )
    with served(vehicle) as port:
        yield vehicle, port


# ---------------------------------------------------------------------------------------
# MAVSDK


def test_mavsdk_discovers_streams_arms_and_flies_offboard_attitude_and_rates() -> None:
    pytest.importorskip("mavsdk", reason="MAVSDK is in the test extra: pip install mavsdk")
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Attitude, AttitudeRate, Offboard
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    with plant_in_thread(MODE_STABILIZED) as (vehicle, port):
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
            system = sdk.first_autopilot(WAIT_S)
            assert system is not None, "MAVSDK found no autopilot"
            tel, action, offboard = Telemetry(system), Action(system), Offboard(system)
            lock = threading.Lock()
            samples: list[tuple[int, float, float, float]] = []  # vehicle µs, roll, pitch, yaw
            modes: list[Any] = []

            def on_attitude(a: Any, _: object) -> None:
                with lock:
                    samples.append((a.timestamp_us, a.roll_deg, a.pitch_deg, a.yaw_deg))

            rates: list[tuple[int, float, float, float]] = []  # latest stamp, body rates °/s

            def on_rates(w: Any, _: object) -> None:
                with lock:
                    t = samples[-1][0] if samples else 0
                    rates.append(
                        (
                            t,
                            math.degrees(w.roll_rad_s),
                            math.degrees(w.pitch_rad_s),
                            math.degrees(w.yaw_rad_s),
                        )
                    )

            tel.subscribe_attitude_euler(on_attitude)
            tel.subscribe_attitude_angular_velocity_body(on_rates)
            tel.subscribe_flight_mode(lambda m, _: modes.append(m))

            def since(t_us: int) -> list[tuple[int, float, float, float]]:
                with lock:
                    return [s for s in samples if s[0] >= t_us]

            def now_us() -> int:
                with lock:
                    return samples[-1][0] if samples else 0

            # telemetry at the requested rate: ATTITUDE per second of vehicle time
            tel.set_rate_attitude_euler(25.0)
            wait_until("an attitude sample", lambda: now_us() > 0)
            t0 = now_us() + 100_000  # after the new interval took effect
            wait_until("2 s of telemetry", lambda: now_us() >= t0 + 2_000_000)
            window = [s for s in since(t0) if s[0] < t0 + 2_000_000]
            assert 48 <= len(window) <= 52, len(window)  # 25 Hz over 2 s of vehicle time
            wait_until("flight mode STABILIZED", lambda: FlightMode.STABILIZED in modes)

            action.arm()
            wait_until("armed", lambda: vehicle.armed)
            # a setpoint before offboard starts is not flown (the levelling hold holds)
            offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5))
            t1 = now_us()
            wait_until("0.5 s held", lambda: now_us() >= t1 + 500_000)
            assert max(abs(s[1]) for s in since(t1)) < 1.0
            offboard.start()
            wait_until(
                "OFFBOARD",
                lambda: vehicle.services is not None and vehicle.services.mode == MODE_OFFBOARD,
            )
            wait_until("flight mode OFFBOARD", lambda: FlightMode.OFFBOARD in modes)
            wait_until("roll at 10°", lambda: abs(since(now_us())[-1][1] - 10.0) < 0.5)
            t2 = now_us()
            wait_until("1 s at 10°", lambda: now_us() >= t2 + 1_000_000)
            held = since(t2)
            bad = [s for s in held if abs(s[1] - 10.0) >= 1.0 or abs(s[2]) >= 1.0]
            assert not bad, (
                bad[:5],
                [(s[0], round(s[1], 2)) for s in samples if abs(s[0] - t2) < 300_000],
            )

            # attitude rate: yaw at 30 °/s, roll and pitch rates zero
            offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, 0.5))
            t3 = now_us() + 500_000  # past the rate loop's transient
            wait_until("1.5 s of yaw rate", lambda: now_us() >= t3 + 1_500_000)
            turn = [s for s in since(t3) if s[0] <= t3 + 1_500_000]
            yaw = [math.radians(s[3]) for s in turn]
            unwrapped = [yaw[0]]
            for a, b in itertools.pairwise(yaw):
                unwrapped.append(unwrapped[-1] + math.remainder(b - a, math.tau))
            rate_deg_s = math.degrees(unwrapped[-1] - unwrapped[0]) / (
                (turn[-1][0] - turn[0][0]) * 1e-6
            )
            assert 27.0 < rate_deg_s < 33.0, rate_deg_s
            with lock:
                body = [w for w in rates if t3 <= w[0] <= t3 + 1_500_000]
            assert len(body) >= 10
            for axis, want in ((1, 0.0), (2, 0.0), (3, 30.0)):  # body rates as commanded
                mean = sum(w[axis] for w in body) / len(body)
                assert abs(mean - want) < 2.0, (axis, mean)

            offboard.stop()  # MAVSDK asks for HOLD: the plant levels itself
            wait_until(
                "HOLD", lambda: vehicle.services is not None and vehicle.services.mode == MODE_HOLD
            )
            wait_until("level again", lambda: abs(since(now_us())[-1][1]) < 1.0)
            action.disarm()
            wait_until("disarmed", lambda: not vehicle.armed)
            assert vehicle.link.future_commands == 0
            assert vehicle.link.foreign_sender == 0  # 245 is accepted
        finally:
            sdk.destroy()


# ---------------------------------------------------------------------------------------
# MAVProxy


class Lines:
    """A child's output lines, read on a thread; ``expect`` waits for a line (time-out)."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.queue: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        assert proc.stdout is not None
        out = proc.stdout

        def pump() -> None:
            for line in out:
                self.queue.put(line)

        threading.Thread(target=pump, daemon=True).start()

    def expect(self, text: str, timeout_s: float = WAIT_S) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.queue.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(line)
            if text in line:
                return line
        pytest.fail(f"MAVProxy never printed {text!r}; it printed:\n" + "".join(self.seen))


def test_mavproxy_fetches_every_parameter_sets_one_changes_mode_and_arms(tmp_path: Path) -> None:
    exe = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
    if not Path(exe).exists():
        pytest.skip("MAVProxy is in the test extra: pip install MAVProxy")
    with plant_in_thread(MODE_OFFBOARD) as (vehicle, port):
        assert vehicle.services is not None
        count = len(vehicle.services.params)
        proc = subprocess.Popen(
            [
                sys.executable,
                exe,
                f"--master=udpout:127.0.0.1:{port}",
                # ftp first: MAVProxy tries MAVFTP for the parameters, gets a NAK, falls back
                "--default-modules=ftp,param,mode,arm,cmdlong,misc",
                "--nowait",
            ],
            cwd=tmp_path,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
        )
        assert proc.stdin is not None
        stdin = proc.stdin

        def cmd(text: str) -> None:
            stdin.write(text + "\n")
            stdin.flush()

        try:
            out = Lines(proc)
            out.expect(f"Received {count} parameters")
            assert vehicle.services.counts.get("FILE_TRANSFER_PROTOCOL", 0) >= 1  # NAKed
            cmd("param set RATE_BW_R 55")
            wait_until(
                "the rate loop to change",
                lambda: vehicle.config.rate_loop_bandwidth_rad_s[0] == 55.0,
            )
            cmd("param show RATE_BW_R")
            out.expect("55.0")
            cmd("param set FRAME_MASS_KG 3")  # read-only: refused, the value stays
            out.expect("read-only")
            cmd("mode 7")  # STABILIZED (PX4 main-mode numbering)
            out.expect("DO_SET_MODE: ACCEPTED")
            assert vehicle.services.mode == MODE_STABILIZED
            cmd("arm throttle")
            out.expect("ARMED")
            assert vehicle.armed
        finally:
            proc.terminate()
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            stdin.close()
            if proc.stdout is not None:
                proc.stdout.close()
