"""Hostile peers over real UDP on 127.0.0.1: signing gates telemetry, the key never
appears on the plant's command line, strangers' datagrams do not exhaust the plant."""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from mavctl.link import codec
from mavctl.link.signing import SigningConfig
from mavctl.run.runner import RunSpec
from mavctl.run.sitl import start_plant, stop_plant
from sitl_plant.scenario import load_scenario
from sitl_plant.server import MAX_PEERS, serve
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for

pytestmark = pytest.mark.udp
KEY = bytes(range(32))


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def test_with_signing_only_authenticated_peers_hear_the_vehicle() -> None:
    async def scenario() -> tuple[int, int, bool]:
        sc = load_scenario("paper-nominal")
        vehicle = Vehicle(sc, plant_params_for(sc), VehicleConfig(timing="lockstep"))
        cfg = SigningConfig(KEY)
        vehicle.encoder.signer = cfg.signer(lambda: 1.8e9)
        vehicle.decoder.verifier = cfg.verifier(lambda: 1.8e9)
        stranger, genuine = udp_socket(), udp_socket()
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        ready: asyncio.Future[tuple[str, int]] = loop.create_future()
        task = asyncio.create_task(serve(vehicle, ("127.0.0.1", 0), stop=stop, ready=ready))
        addr = await ready
        await loop.sock_sendto(stranger, codec.Encoder(255, 190).encode(codec.Heartbeat()), addr)
        enc = codec.Encoder(255, 191)
        enc.signer = cfg.signer(lambda: 1.8e9)
        await loop.sock_sendto(genuine, enc.encode(codec.Heartbeat()), addr)
        async with asyncio.timeout(10):
            data = await loop.sock_recv(genuine, 2048)  # the greeting, signed
        stop.set()
        stats = await task
        try:
            stranger.recv(2048)
            heard = True
        except BlockingIOError:
            heard = False
        stranger.close()
        genuine.close()
        return len(data), stats.unauthenticated_skipped, heard

    size, skipped, heard = asyncio.run(scenario())
    assert size > 0 and skipped >= 1 and not heard


def test_peers_are_capped_and_the_extra_ones_get_nothing() -> None:
    async def scenario() -> tuple[int, int]:
        sc = load_scenario("paper-nominal")
        vehicle = Vehicle(sc, plant_params_for(sc), VehicleConfig(timing="lockstep"))
        socks = [udp_socket() for _ in range(MAX_PEERS + 4)]
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        ready: asyncio.Future[tuple[str, int]] = loop.create_future()
        task = asyncio.create_task(serve(vehicle, ("127.0.0.1", 0), stop=stop, ready=ready))
        addr = await ready
        hb = codec.Encoder(42, 1).encode(codec.Heartbeat())
        for s in socks:
            await loop.sock_sendto(s, hb, addr)
        async with asyncio.timeout(10):
            await loop.sock_recv(socks[MAX_PEERS - 1], 2048)  # the last one admitted
        stop.set()
        stats = await task
        served = 1  # the one awaited above
        for i, s in enumerate(socks):
            if i == MAX_PEERS - 1:
                s.close()
                continue
            try:
                while s.recv(2048):
                    served += 1
                    break
            except BlockingIOError:
                pass
            s.close()
        return served, stats.peers_refused

    served, refused = asyncio.run(scenario())
    assert refused == 4 and served == MAX_PEERS


def test_the_signing_key_is_on_no_command_line_and_in_no_file(tmp_path: Path) -> None:
    async def scenario() -> tuple[bytes, str]:
        spec = RunSpec(scenario=load_scenario("paper-nominal"))
        proc, _addr = await start_plant(spec, signing_key=KEY, extra_args=[])
        try:
            cmdline = Path(f"/proc/{proc.pid}/cmdline").read_bytes()
            fds = os.listdir(f"/proc/{proc.pid}/fd")
            assert len(fds) <= 8  # the key's pipe was read and closed
        finally:
            err = await stop_plant(proc)
        return cmdline, err

    if not Path("/proc/self/cmdline").exists():
        pytest.skip("needs /proc (Linux)")
    cmdline, err = asyncio.run(scenario())
    assert KEY not in cmdline and KEY.hex().encode() not in cmdline
    assert b"--signing-key-fd" in cmdline
    assert "signing" in err  # the plant reports its verifier: signing was on


def test_a_killed_plant_ends_the_flight_at_once_with_its_own_words() -> None:
    """The bridge used to wait for its time-out (360 s for a 15 s scenario) and never
    showed the plant's error. Now the child's exit ends the flight: the time-out here is
    an hour, and the run still ends (bounded by the test's own timeout)."""
    from mavctl.run.bridge import PeerExitedError
    from mavctl.run.sitl import run_sitl

    spec = RunSpec(scenario=load_scenario("paper-nominal"))

    async def fly() -> None:
        await run_sitl(spec, timeout_s=3600.0, on_plant=lambda p: p.kill())

    with pytest.raises(PeerExitedError, match="killed by signal 9"):
        asyncio.run(asyncio.wait_for(fly(), 120.0))


def test_the_plant_exit_reason_carries_its_last_error_line() -> None:
    import sys

    from mavctl.run.sitl import _plant_exit

    async def scenario() -> tuple[str, list[str]]:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-c",
            "import sys; sys.stderr.write('trace\\nOverflowError: boom\\n'); sys.exit(3)",
            stderr=asyncio.subprocess.PIPE,
        )
        seen: list[str] = []
        return await _plant_exit(proc, seen), seen

    reason, seen = asyncio.run(scenario())
    assert reason == "the plant exited with status 3 during the flight: OverflowError: boom"
    assert "trace" in seen[0]


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 1.5 MB tmpfs (needs the right to mount: skipped elsewhere)."""
    import shutil
    import subprocess

    mnt = tmp_path / "small"
    mnt.mkdir()
    if shutil.which("mount") is None or os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1536k", "tmpfs", str(mnt)],
        capture_output=True,
        timeout=30,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=30)


def test_a_disk_that_fills_mid_run_keeps_metrics_manifest_and_no_temporary_files(
    small_disk: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    from mavctl.cli import main as cli_main

    out = small_disk / "run"
    code = cli_main(["sitl", "--scenario", "paper-nominal", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1, err  # the flight flew, the recording did not fit: a failure, said
    assert "No space left" in err or "no space" in err.lower()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] > 4000
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] != "running" and manifest["exit_code"] == 1
    assert manifest["recording"]["complete"] is False and manifest["recording"]["error"]
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.endswith(".tmp") or n.startswith(".space")], names
    assert all((out / n).stat().st_size > 0 for n in names), names
    assert (out / "traffic.tlog").stat().st_size > 100_000  # what was written is kept


SHORT = """
name = "short"
description = "one second, one roll step"
duration_s = 1.0
[[reference]]
time_s = 0.1
roll_deg = 5.0
"""


def test_an_attacker_on_the_host_cannot_fly_or_disarm_the_vehicle(tmp_path: Path) -> None:
    """Another process on 127.0.0.1 with the bridge's own ids hears the telemetry (no
    signing here) and answers every sample with full-scale torque and a disarm. It used to
    flip the vehicle (179.9 deg) and disarm it; now all of it is refused and counted."""
    from mavctl.run.bridge import run_bridge
    from mavctl.run.runner import make_session, run_metrics

    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    spec = RunSpec(load_scenario(str(path)))

    async def scenario() -> tuple[Vehicle, dict[str, object], int]:
        vehicle = Vehicle(spec.scenario, plant_params_for(spec.scenario), VehicleConfig())
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        ready: asyncio.Future[tuple[str, int]] = loop.create_future()
        server = asyncio.create_task(serve(vehicle, ("127.0.0.1", 0), stop=stop, ready=ready))
        addr = await ready
        attacker = udp_socket()
        spoof = codec.Encoder(255, 191)
        await loop.sock_sendto(attacker, spoof.encode(codec.Heartbeat()), addr)
        attacks = 0

        async def attack() -> None:
            nonlocal attacks
            dec = codec.Decoder()
            disarm = codec.CommandLong(codec.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,) * 7)
            while True:
                try:  # like a ground station: a heartbeat a second while nothing comes
                    data = await asyncio.wait_for(loop.sock_recv(attacker, 4096), 1.0)
                except TimeoutError:
                    await loop.sock_sendto(attacker, spoof.encode(codec.Heartbeat()), addr)
                    continue
                for rx in dec.feed(data):
                    if isinstance(rx.msg, codec.HighresImu):
                        t = rx.msg.time_usec
                        full = codec.SetActuatorControlTarget(t, (1.0,) * 4 + (0.0,) * 4)
                        blob = spoof.encode(full) + spoof.encode(disarm)
                        await loop.sock_sendto(attacker, blob, addr)
                        attacks += 1

        task = asyncio.create_task(attack())
        session = make_session(spec)
        try:
            async with asyncio.timeout(120):
                result = await run_bridge(session, addr, timeout_s=100.0)
        finally:
            task.cancel()
            stop.set()
            await server
            attacker.close()
        return vehicle, run_metrics(spec, session, result.wall_s), attacks

    vehicle, metrics, attacks = asyncio.run(scenario())
    assert attacks > 100
    assert vehicle.link.refused_commander >= attacks  # two refused frames per attack
    assert vehicle.link.denied_commands >= 1
    # the vehicle flew the bridge's flight to its end: every step, never tipped over (the
    # verdict itself may say "stale" on a machine loaded enough to starve lockstep)
    assert isinstance(metrics["steps"], int) and metrics["steps"] >= 1000
    judgement = metrics["judgement"]
    assert isinstance(judgement, dict)
    assert judgement["envelope"]["max_tilt_deg"] < 15.0, judgement


def test_mavctl_sitl_with_a_dying_plant_says_failed_everywhere(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    from mavctl import cli
    from mavctl.run.sitl import run_sitl

    async def killing(*args: object, **kw: object) -> object:
        kw["on_plant"] = lambda p: p.kill()
        return await run_sitl(*args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(cli, "run_sitl", killing)
    out = tmp_path / "run"
    code = cli.main(["sitl", "--scenario", "paper-nominal", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and "killed by signal 9" in err, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["judgement"]["verdict"] == "failed"
    assert "killed by signal 9" in metrics["judgement"]["reasons"][0]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "failed" and manifest["exit_code"] == 1
