"""The thin asyncio UDP endpoint around ``Vehicle``.

It only moves datagrams and arms timers: every peer that sends a packet is remembered and
receives everything the vehicle sends (plus any ``push_to`` address, e.g. a GCS on 14550).
In lockstep it steps the vehicle whenever the command answering the latest telemetry has
arrived; in realtime it advances the vehicle on a timer that follows the wall clock.
All frames the vehicle emits for one step go out in one datagram.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import cast

from mavctl.link.faults import FaultInjector
from sitl_plant.vehicle import LOCKSTEP, Vehicle

Address = tuple[str, int]
IDLE_HEARTBEAT_S = 1.0
MAX_DATAGRAM = 1400  # keep under a typical MTU


@dataclass(slots=True)
class ServerStats:
    datagrams_in: int = 0
    datagrams_out: int = 0
    send_errors: int = 0
    realtime_skipped_periods: int = 0


def pack_datagrams(frames: list[bytes]) -> list[bytes]:
    """Join frames into as few datagrams as fit under ``MAX_DATAGRAM`` bytes."""
    out: list[bytes] = []
    cur: list[bytes] = []
    size = 0
    for f in frames:
        if cur and size + len(f) > MAX_DATAGRAM:
            out.append(b"".join(cur))
            cur, size = [], 0
        cur.append(f)
        size += len(f)
    if cur:
        out.append(b"".join(cur))
    return out


class PlantProtocol(asyncio.DatagramProtocol):
    def __init__(
        self,
        vehicle: Vehicle,
        push_to: Iterable[Address] = (),
        faults: FaultInjector | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.faults = faults  # injected on what the plant sends (link time: since start)
        self._t0 = time.monotonic()
        self.peers: list[Address] = list(push_to)
        self.stats = ServerStats()
        self.transport: asyncio.DatagramTransport | None = None
        self.peer_seen = asyncio.Event()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.stats.datagrams_in += 1
        out: list[bytes] = []
        if addr not in self.peers:
            self.peers.append(addr)
            out.extend(self.vehicle.greet())
            self.peer_seen.set()
        out.extend(self.vehicle.on_datagram(data, time.monotonic()))
        if self.vehicle.config.timing == LOCKSTEP:
            while self.vehicle.lockstep_ready:
                out.extend(self.vehicle.step_lockstep())
                break  # one step per answer; the next answer comes with the next datagram
        self.send(out)

    def error_received(self, exc: Exception) -> None:
        self.stats.send_errors += 1

    def send(self, frames: list[bytes]) -> None:
        if not frames or self.transport is None:
            return
        faults = self.faults
        for datagram in pack_datagrams(frames):
            if faults is None:
                for peer in self.peers:
                    self.transport.sendto(datagram, peer)
                    self.stats.datagrams_out += 1
                continue
            now = time.monotonic() - self._t0
            for t_rx, data in faults.push(datagram, now):
                if t_rx <= now:
                    self._send_now(data)
                else:
                    asyncio.get_running_loop().call_later(t_rx - now, self._send_now, data)

    def _send_now(self, datagram: bytes) -> None:
        if self.transport is None or self.transport.is_closing():
            return
        for peer in self.peers:
            self.transport.sendto(datagram, peer)
            self.stats.datagrams_out += 1


async def serve(
    vehicle: Vehicle,
    listen: Address,
    *,
    push_to: Iterable[Address] = (),
    stop: asyncio.Event | None = None,
    ready: asyncio.Future[Address] | None = None,
    faults: FaultInjector | None = None,
) -> ServerStats:
    """Serve ``vehicle`` on ``listen`` until ``stop`` is set (or SIGINT/SIGTERM);
    ``faults`` is applied to every datagram the plant sends."""
    loop = asyncio.get_running_loop()
    stop = stop if stop is not None else asyncio.Event()
    transport, proto = await loop.create_datagram_endpoint(
        lambda: PlantProtocol(vehicle, push_to, faults), local_addr=listen
    )
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, stop.set)
    if ready is not None and not ready.done():
        ready.set_result(transport.get_extra_info("sockname")[:2])
    try:
        if vehicle.config.timing == LOCKSTEP:
            await _lockstep_idle(vehicle, proto, stop)
        else:
            await _realtime(vehicle, proto, stop)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.remove_signal_handler(sig)
        transport.close()
    return proto.stats


async def _lockstep_idle(vehicle: Vehicle, proto: PlantProtocol, stop: asyncio.Event) -> None:
    """Lockstep time moves only with commands; while it is frozen, keep heartbeats going,
    and send the latest sample again when its answer does not come (a lost datagram)."""
    last_steps = -1
    tick_s = min(IDLE_HEARTBEAT_S, 0.5 * vehicle.config.lockstep_resend_s)
    next_heartbeat_s = time.monotonic() + IDLE_HEARTBEAT_S
    while not stop.is_set():
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), tick_s)
        if stop.is_set():
            break
        now = time.monotonic()
        proto.send(vehicle.on_timer(now))
        if now < next_heartbeat_s:
            continue
        next_heartbeat_s = now + IDLE_HEARTBEAT_S
        steps = vehicle.stats.lockstep_steps
        if steps == last_steps or not vehicle.armed:
            proto.send(vehicle.idle_heartbeat())
        last_steps = steps


async def _realtime(vehicle: Vehicle, proto: PlantProtocol, stop: asyncio.Event) -> None:
    """Advance vehicle time one control period at a time, following the wall clock.

    Each period's telemetry carries that period's vehicle time, so the bridge sees a
    regular sample clock even when the event loop wakes late; if the loop falls behind by
    more than ``max_lag_periods`` the vehicle skips ahead and counts the skipped periods.
    """
    loop = asyncio.get_running_loop()
    start = loop.time() - vehicle.time_s
    max_lag_periods = 50
    while not stop.is_set():
        period_s = vehicle.period_us * 1e-6
        now_vehicle_s = loop.time() - start
        next_s = vehicle.time_s + period_s
        if now_vehicle_s < next_s:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), next_s - now_vehicle_s)
            continue
        lag = int((now_vehicle_s - next_s) / period_s)
        if lag > max_lag_periods:
            proto.stats.realtime_skipped_periods += lag
            next_s += lag * period_s
        proto.send(vehicle.advance_to(next_s))
        await asyncio.sleep(0)
