"""The plant's UDP endpoint on 127.0.0.1: peers, push addresses, `mavctl run` against it."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from mavctl.link import codec
from sitl_plant.scenario import load_scenario
from sitl_plant.server import pack_datagrams, serve
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for

pytestmark = pytest.mark.udp


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


async def recv_messages(
    sock: socket.socket, count: int, timeout_s: float = 5.0
) -> list[codec.Message]:
    loop = asyncio.get_running_loop()
    dec = codec.Decoder()
    out: list[codec.Message] = []
    async with asyncio.timeout(timeout_s):
        while len(out) < count:
            data = await loop.sock_recv(sock, 2048)
            out.extend(rx.msg for rx in dec.feed(data))
    return out


def test_every_peer_and_every_push_address_hears_the_vehicle() -> None:
    async def scenario() -> tuple[list[codec.Message], list[codec.Message], list[codec.Message]]:
        sc = load_scenario("paper-nominal")
        vehicle = Vehicle(sc, plant_params_for(sc), VehicleConfig(timing="lockstep"))
        gcs, a, b = udp_socket(), udp_socket(), udp_socket()
        stop = asyncio.Event()
        ready: asyncio.Future[tuple[str, int]] = asyncio.get_running_loop().create_future()
        task = asyncio.create_task(
            serve(vehicle, ("127.0.0.1", 0), push_to=[gcs.getsockname()], stop=stop, ready=ready)
        )
        addr = await ready
        hb = codec.Encoder(255, 190).encode(codec.Heartbeat())
        loop = asyncio.get_running_loop()
        await loop.sock_sendto(a, hb, addr)
        got_a = await recv_messages(a, 1)
        await loop.sock_sendto(b, hb, addr)
        got_b = await recv_messages(b, 1)
        got_gcs = await recv_messages(gcs, 2)  # greeted twice, once per new peer
        stop.set()
        await task
        for s in (gcs, a, b):
            s.close()
        return got_a, got_b, got_gcs

    got_a, got_b, got_gcs = asyncio.run(scenario())
    for got in (got_a, got_b, got_gcs):
        assert all(
            isinstance(m, codec.Heartbeat) and m.type == codec.MAV_TYPE_QUADROTOR for m in got
        )


def test_frames_of_one_step_share_a_datagram_under_the_mtu() -> None:
    frames = [bytes(100)] * 30
    packed = pack_datagrams(frames)
    assert b"".join(packed) == b"".join(frames)
    assert all(len(d) <= 1400 for d in packed) and len(packed) == 3


def test_mavctl_run_flies_a_separately_started_realtime_plant(tmp_path: Path) -> None:
    scen = tmp_path / "short.toml"
    scen.write_text(
        'name = "short"\nduration_s = 1.5\n[[reference]]\ntime_s = 0.2\nyaw_deg = 10.0\n'
    )
    with subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_plant.cli",
            "--listen",
            "127.0.0.1:0",
            "--scenario",
            str(scen),
            "--timing",
            "realtime",
            "--exit-on-stdin-eof",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    ) as plant:
        assert plant.stdout is not None and plant.stdin is not None
        line = plant.stdout.readline()
        assert "listening on" in line
        addr = line.strip().rpartition(" ")[2]
        out = tmp_path / "run"
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "mavctl.cli",
                "run",
                "--connect",
                addr,
                "--scenario",
                str(scen),
                "--out",
                str(out),
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        plant.stdin.close()
        plant.wait(timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert plant.returncode == 0
    m = json.loads((out / "metrics.json").read_text())
    # closure and the verdict, not the step count (that depends on the machine's load)
    assert m["steps"] > 0 and m["axes"]["yaw"]["step_deg"] == pytest.approx(10.0)
    if m["health"]["behind_s"] > 0:
        assert m["judgement"]["verdict"] != "ok", m["judgement"]
