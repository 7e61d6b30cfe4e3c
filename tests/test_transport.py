"""Links as the ecosystem names them, the stream framer, and the flight procedure of the
plant profile over TCP, a serial pty pair and udpin, against the bundled vehicle in
lockstep (deterministic: the same trajectory as the in-process loop)."""

from __future__ import annotations

import asyncio
import dataclasses
import os
import socket
from collections.abc import Awaitable, Callable
from typing import cast

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavctl.link import codec
from mavctl.link.transport import Endpoint, TransportError, parse_endpoint, resolve
from mavctl.run.autopilot import ProcedureConfig, candidate_rates_hz, profile_for
from mavctl.run.loop import make_vehicle, run_inprocess
from mavctl.run.runner import RunSpec, make_session
from mavctl.run.vehicle_link import VehicleFlight, telemetry_ids
from sitl_plant.scenario import load_scenario
from sitl_plant.vehicle import Vehicle

# --- naming -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("127.0.0.1:14550", Endpoint("udpout", "127.0.0.1", 14550)),
        ("udpout:localhost:14550", Endpoint("udpout", "localhost", 14550)),
        ("udp:10.0.0.2:14550", Endpoint("udpout", "10.0.0.2", 14550)),
        ("udpin:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550)),
        ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("/dev/ttyUSB0", Endpoint("serial", device="/dev/ttyUSB0", baud=57600)),
        ("/dev/ttyACM0,115200", Endpoint("serial", device="/dev/ttyACM0", baud=115200)),
        ("serial:/dev/ttyS1,921600", Endpoint("serial", device="/dev/ttyS1", baud=921600)),
    ],
)
def test_links_are_named_as_the_ecosystem_names_them(text: str, expected: Endpoint) -> None:
    assert parse_endpoint(text) == expected


@pytest.mark.parametrize(
    "text", ["tcp:5760", "localhost", "udpin:host:port", "tcp:h:70000", "/dev/x,12", "serial:"]
)
def test_bad_links_are_refused_with_the_reason(text: str) -> None:
    with pytest.raises(TransportError):
        parse_endpoint(text)


def test_host_names_are_resolved_once_to_the_address_replies_come_from() -> None:
    ep = resolve(parse_endpoint("tcp:localhost:5760"))
    assert ep == Endpoint("tcp", "127.0.0.1", 5760)
    with pytest.raises(TransportError, match="cannot resolve"):
        resolve(parse_endpoint("udpout:no-such-host.invalid:1"))


def test_profiles_and_rates() -> None:
    ardu = codec.Heartbeat(2, codec.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert profile_for(ardu) == "ardupilot"
    assert profile_for(codec.Heartbeat(2, codec.MAV_AUTOPILOT_PX4)) == "px4"
    plant = codec.Heartbeat(codec.MAV_TYPE_QUADROTOR, codec.MAV_AUTOPILOT_GENERIC)
    assert profile_for(plant) == "plant"
    assert profile_for(codec.Heartbeat(1, codec.MAV_AUTOPILOT_GENERIC)) == "generic"
    # ArduCopter's 400 Hz loop: the requested rate, then rates it divides evenly
    assert candidate_rates_hz(1000.0, 400.0)[:4] == [1000.0, 400.0, 200.0, 400.0 / 3]
    assert candidate_rates_hz(200.0, 400.0)[:2] == [200.0, 400.0 / 3]


# --- the stream framer ------------------------------------------------------------------


def _frames() -> list[bytes]:
    enc = codec.Encoder(1, 1)
    return [
        enc.encode(codec.Heartbeat()),
        enc.encode(codec.Attitude(10, 0.1, -0.2, 0.3, 0.0, 0.5, -0.5)),
        enc.encode(codec.Statustext(6, "PreArm: Gyros inconsistent")),
        enc.encode(codec.ParamValue("SCHED_LOOP_RATE", 400.0, param_count=3, param_index=1)),
        enc.encode(codec.GlobalPositionInt(20, 3500, -12)),
        enc.encode(codec.CommandAck(511, 0, 255, 191)),
    ]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=400), max_size=12))
def test_framer_gives_whole_frames_whatever_the_reads(cuts: list[int]) -> None:
    frames = _frames()
    stream = b"".join(frames)
    points = sorted({c % (len(stream) + 1) for c in cuts})
    framer = codec.StreamFramer()
    out = b""
    prev = 0
    for p in [*points, len(stream)]:
        out += framer.feed(stream[prev:p])
        prev = p
    assert out == stream
    assert framer.pending == 0 and framer.garbage_bytes == 0
    decoded = codec.Decoder().feed(out)
    assert [type(r.msg) for r in decoded] == [
        codec.Heartbeat,
        codec.Attitude,
        codec.Statustext,
        codec.ParamValue,
        codec.GlobalPositionInt,
        codec.CommandAck,
    ]
    assert decoded[3].msg == codec.ParamValue("SCHED_LOOP_RATE", 400.0, 9, 3, 1)


def test_framer_resynchronises_after_garbage_and_a_corrupted_length() -> None:
    frames = _frames()
    bad = bytearray(frames[1])
    bad[1] = 200  # a length byte hit by noise: the frame's CRC fails where it ends
    stream = b"\x00\x11garbage" + frames[0] + bytes(bad) + frames[2] + frames[3] + frames[4]
    framer = codec.StreamFramer()
    out = framer.feed(stream) + framer.feed(frames[5] * 8)  # enough for the bad length
    got = [type(r.msg) for r in codec.Decoder().feed(out)]
    # only the frame whose length was hit is lost
    assert (
        got
        == [
            codec.Heartbeat,
            codec.Statustext,
            codec.ParamValue,
            codec.GlobalPositionInt,
        ]
        + [codec.CommandAck] * 8
    )
    assert framer.garbage_bytes >= 9 + len(bad)


def test_framer_passes_mavlink1_and_unknown_frames_for_the_decoder_to_count() -> None:
    v1 = bytes([0xFE, 9, 0, 1, 1, 0]) + bytes(9) + b"\x00\x00"  # a v1 heartbeat, bad CRC
    framer = codec.StreamFramer()
    hb = codec.Encoder(1, 1).encode(codec.Heartbeat())
    out = framer.feed(hb + v1 + hb)
    assert out.startswith(hb) and out.endswith(hb)


# --- flights over each link, against the plant in lockstep ------------------------------


def _spec() -> RunSpec:
    short = dataclasses.replace(load_scenario("paper-nominal"), duration_s=0.6)
    return RunSpec(short, controller="aqcsm", timing="lockstep", control_rate_hz=250.0)


class _Plant:
    """The bundled vehicle behind any byte pipe, stepping in lockstep."""

    def __init__(self, spec: RunSpec, write: Callable[[bytes], None]) -> None:
        self.vehicle: Vehicle = make_vehicle(spec)
        self.write = write
        self.framer = codec.StreamFramer()

    def greet(self) -> None:
        for f in self.vehicle.greet():
            self.write(f)

    def on_bytes(self, data: bytes, *, stream: bool = True) -> None:
        chunk = self.framer.feed(data) if stream else data
        if not chunk:
            return
        out = self.vehicle.on_datagram(chunk, 0.0)
        if self.vehicle.lockstep_ready:
            out += self.vehicle.step_lockstep()
        for f in out:
            self.write(f)


async def _fly(endpoint: Endpoint, spec: RunSpec) -> VehicleFlight:
    stop = asyncio.Event()
    flight = VehicleFlight(
        endpoint, ProcedureConfig(profile="auto", heartbeat_timeout_s=10.0), stop, log=None
    )
    flight.procedure._log = lambda text: None
    await flight.open()
    try:
        profile = await flight.procedure.connect()
        assert profile == "plant"
        granted = await flight.procedure.negotiate_rate(
            spec.control_rate_hz, telemetry_ids(profile)
        )
        assert granted == spec.control_rate_hz
        session = make_session(spec)
        flight.attach(session, None)
        await flight.procedure.prepare_flight()
        result = await flight.fly_session(30.0, absolute=True)
        assert not result.interrupted
    finally:
        await flight.end("test")
        flight.close()
    return flight


def _assert_same_flight_as_in_process(flight: VehicleFlight, spec: RunSpec) -> None:
    session = flight.session
    assert session is not None and session.done and session.error is None
    reference = run_inprocess(spec).session.trace
    assert session.trace.time_s == reference.time_s
    assert session.trace.angle_rad == reference.angle_rad
    assert session.trace.torque_nm == reference.torque_nm
    kinds = [s.kind for s in flight.procedure.steps]
    assert kinds[:2] == ["vehicle", "stream-rate"] and "hand-over" in kinds


def _run(coro: Callable[[], Awaitable[VehicleFlight]]) -> VehicleFlight:
    return asyncio.run(asyncio.wait_for(coro(), 60.0))


@pytest.mark.udp
def test_tcp_link_flies_the_same_trajectory_as_the_in_process_loop() -> None:
    spec = _spec()

    async def main() -> VehicleFlight:
        async def client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            plant = _Plant(spec, writer.write)
            plant.greet()
            while data := await reader.read(4096):
                plant.on_bytes(data)
            writer.close()

        server = await asyncio.start_server(client, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        async with server:
            return await _fly(parse_endpoint(f"tcp:localhost:{port}"), spec)

    _assert_same_flight_as_in_process(_run(main), spec)


@pytest.mark.udp
def test_serial_link_over_a_pty_pair() -> None:
    spec = _spec()
    master, slave = os.openpty()
    path = os.ttyname(slave)

    async def main() -> VehicleFlight:
        loop = asyncio.get_running_loop()
        os.set_blocking(master, False)

        def write(frame: bytes) -> None:
            # one byte at a time now and then: frames split across reads
            os.write(master, frame[:3])
            os.write(master, frame[3:])

        plant = _Plant(spec, write)

        def readable() -> None:
            try:
                data = os.read(master, 65536)
            except BlockingIOError:
                return
            plant.on_bytes(data)

        loop.add_reader(master, readable)
        loop.call_soon(plant.greet)
        try:
            return await _fly(parse_endpoint(f"{path},115200"), spec)
        finally:
            loop.remove_reader(master)

    try:
        flight = _run(main)
    finally:
        os.close(master)
        os.close(slave)
    _assert_same_flight_as_in_process(flight, spec)


@pytest.mark.udp
def test_udpin_answers_the_vehicle_that_speaks_and_ignores_others() -> None:
    spec = _spec()

    async def main() -> VehicleFlight:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        probe.close()  # a free port to listen on (the vehicle is its UDP client)
        loop = asyncio.get_running_loop()

        class PlantUdp(asyncio.DatagramProtocol):
            heard = False

            def connection_made(self, transport: asyncio.BaseTransport) -> None:
                self.t = cast(asyncio.DatagramTransport, transport)
                self.plant = _Plant(spec, self.t.sendto)
                self.task = loop.create_task(self.heartbeats())

            async def heartbeats(self) -> None:
                # a vehicle's UDP client output speaks first, with its heartbeat
                while not self.heard and not self.t.is_closing():
                    self.plant.greet()
                    await asyncio.sleep(0.05)

            def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                self.heard = True
                self.plant.on_bytes(data, stream=False)

        flight_task = loop.create_task(_fly(parse_endpoint(f"udpin:127.0.0.1:{port}"), spec))
        await asyncio.sleep(0)  # the listener binds first
        while True:
            if flight_task.done():
                return flight_task.result()
            try:
                transport, _ = await loop.create_datagram_endpoint(
                    PlantUdp, remote_addr=("127.0.0.1", port)
                )
                break
            except OSError:
                await asyncio.sleep(0.01)
        try:
            flight = await flight_task
        finally:
            transport.close()
        return flight

    flight = _run(main)
    assert flight.link is not None and flight.link.peer is not None
    assert flight.link.peer[0] == "127.0.0.1"
    _assert_same_flight_as_in_process(flight, spec)
