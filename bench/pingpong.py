"""The yardstick: a bare asyncio UDP ping-pong of 60-byte datagrams, no work per message.

The same socket style as the lockstep loop (asyncio datagram transports with callback
protocols, unconnected sockets, ``sendto`` with the peer's address, the same 64 KiB
receive buffer: ``mavctl.realtime.small_receive_buffer``) and the same timer
structure (no event-loop timer pending on either side while datagrams flow: the
pinger's guard is a timerfd), so that the ratio compares the loop's work per step with
the bare exchange and nothing else.

Two topologies, like the closed loop's: the echoing peer in a child process
(``python -m bench.pingpong serve`` prints its port, exits when stdin closes), or both
endpoints in one process and one event loop, each on its own socket.
"""

from __future__ import annotations

import asyncio
import functools
import os
import sys
import time
from typing import cast

from bench import placement
from mavctl.realtime import DeadlineTimer, small_receive_buffer

PAYLOAD = bytes(60)
Address = tuple[str, int]


class Echo(asyncio.DatagramProtocol):
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)
        small_receive_buffer(transport)  # as the loop's endpoints

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.transport.sendto(data, addr)


class Pinger(asyncio.DatagramProtocol):
    def __init__(self, peer: Address, count: int, done: asyncio.Future[float]) -> None:
        self.peer = peer
        self.left = count
        self.done = done
        self.t0 = 0.0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)
        small_receive_buffer(transport)

    def start(self) -> None:
        self.t0 = time.perf_counter()
        self.transport.sendto(PAYLOAD, self.peer)

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.left -= 1
        if self.left > 0:
            self.transport.sendto(data, self.peer)
        elif not self.done.done():
            self.done.set_result(time.perf_counter() - self.t0)


def _expire(done: asyncio.Future[float]) -> None:
    if not done.done():
        done.set_exception(TimeoutError("no ping-pong answer within 60 s"))


async def ping(peer: Address, count: int) -> float:
    """Round trips per second against an echo at ``peer`` (after a short warm-up)."""
    loop = asyncio.get_running_loop()
    rate = 0.0
    for n in (min(200, count), count):
        done: asyncio.Future[float] = loop.create_future()
        transport, proto = await loop.create_datagram_endpoint(
            functools.partial(Pinger, peer, n, done), local_addr=("127.0.0.1", 0)
        )
        # the guard is a timerfd, not an event-loop timer, as in the lockstep loop's two
        # processes: neither side then waits for datagrams with a time-out
        guard = DeadlineTimer(loop, functools.partial(_expire, done))
        guard.arm(time.monotonic() + 60.0)
        try:
            proto.start()
            elapsed = await done
        finally:
            guard.close()
            transport.close()
        rate = n / elapsed
    return rate


async def same_process(count: int) -> float:
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(Echo, local_addr=("127.0.0.1", 0))
    try:
        return await ping(transport.get_extra_info("sockname")[:2], count)
    finally:
        transport.close()


async def child_process(count: int, place: str = placement.ANY) -> float:
    return (await child_process_cpu(count, place))[0]


async def child_process_cpu(
    count: int, place: str = placement.ANY
) -> tuple[float, float | None, float | None]:
    """Round trips per second against an echoing child, and the CPU time per round trip
    (µs, ``placement.on_cpu_s``) of this end and of the child during the measured run."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "bench.pingpong",
        "serve",
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stdin is not None
    try:
        line = await asyncio.wait_for(proc.stdout.readline(), 30.0)
        port = int(line.decode().strip())
        with placement.placed(place, proc.pid):
            ours, theirs = placement.on_cpu_s(), placement.on_cpu_s(proc.pid)
            rate = await ping(("127.0.0.1", port), count)
            # ping() runs a warm-up of min(200, count) round trips before the measured ones
            n = count + min(200, count)
            return (
                rate,
                placement.cpu_delta_us(ours, placement.on_cpu_s(), n),
                placement.cpu_delta_us(theirs, placement.on_cpu_s(proc.pid), n),
            )
    finally:
        proc.stdin.close()
        await proc.wait()


async def _serve() -> None:
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(Echo, local_addr=("127.0.0.1", 0))
    print(transport.get_extra_info("sockname")[1], flush=True)
    stop = asyncio.Event()

    def readable() -> None:
        if not os.read(sys.stdin.fileno(), 4096):
            stop.set()

    loop.add_reader(sys.stdin.fileno(), readable)
    await stop.wait()
    transport.close()


if __name__ == "__main__":
    if sys.argv[1:] == ["serve"]:
        asyncio.run(_serve())
    else:
        print(f"same process: {asyncio.run(same_process(20000)):.0f} round trips/s")
        print(f"child process: {asyncio.run(child_process(20000)):.0f} round trips/s")
