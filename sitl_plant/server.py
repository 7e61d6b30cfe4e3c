"""The thin asyncio UDP endpoint around ``Vehicle``.

It only moves datagrams and arms timers: a peer that sends a packet is remembered (at most
``MAX_PEERS``, each forgotten after ``PEER_IDLE_S`` without a datagram) and receives what
the vehicle sends, plus any ``push_to`` address (e.g. a GCS on 14550). With signing on,
only peers that sent an authenticated frame receive telemetry. All peers together get at
most ``OUTPUT_BUDGET_B_S`` bytes per second; beyond it only the bound commander is served
(counted). Replies the vehicle means for one sender (refusals) go to that sender only.
In lockstep it steps the vehicle whenever the command answering the latest telemetry has
arrived; in realtime it advances the vehicle on a timer that follows the wall clock.
All frames the vehicle emits for one step go out in one datagram.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import cast

from mavctl.link.faults import FaultInjector
from mavctl.realtime import DeadlineTimer, DelayedSender, quiet_gc, small_receive_buffer
from sitl_plant.vehicle import LOCKSTEP, Vehicle

Address = tuple[str, int]
IDLE_HEARTBEAT_S = 1.0
MAX_LAG_PERIODS = 50  # realtime: further behind than this, skip ahead instead of catching up
MAX_DATAGRAM = 1400  # keep under a typical MTU
PEER_IDLE_S = 5.0  # a peer silent this long is forgotten (GCS heartbeats come at 1 Hz)
MAX_PEERS = 8  # more at once are not served (counted in ``peers_refused``)
OUTPUT_BUDGET_B_S = 4_000_000  # all peers together, bytes per second of UDP payload


@dataclass(slots=True)
class ServerStats:
    datagrams_in: int = 0
    datagrams_out: int = 0
    send_errors: int = 0
    realtime_skipped_periods: int = 0  # armed: lagged > MAX_LAG_PERIODS, skipped ahead
    realtime_late_periods: int = 0  # armed: telemetry sent a period or more after its time
    peers_refused: int = 0  # datagrams from a new peer while the table was full
    peers_expired: int = 0  # peers forgotten after PEER_IDLE_S
    unauthenticated_skipped: int = 0  # signing on: datagrams not sent to an unproven peer
    budget_skipped: int = 0  # datagrams not sent to a non-commander over the budget


@dataclass(slots=True)
class Peer:
    last_rx_s: float
    authenticated: bool = False


def pack_datagrams(frames: list[bytes]) -> list[bytes]:
    """Join frames into as few datagrams as fit under ``MAX_DATAGRAM`` bytes."""
    if len(frames) == 1:
        return [frames[0]]
    if sum(map(len, frames)) <= MAX_DATAGRAM:  # a step's telemetry: all in one
        return [b"".join(frames)]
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
        self._delayed: DelayedSender | None = None  # the copies the injector delays
        self._out: Callable[[bytes], None] = self._send_now  # one datagram out
        self._period_us = vehicle.period_us
        self.on_period_change: Callable[[], None] | None = None  # the realtime loop's wake-up
        self.push_to: list[Address] = list(push_to)
        self.peers: dict[Address, Peer] = {}
        self._next_expiry_s = 0.0
        self._window_s = 0.0  # start of the current one-second output window
        self._window_bytes = 0
        self.stats = ServerStats()
        self.transport: asyncio.DatagramTransport | None = None
        self.peer_seen = asyncio.Event()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)
        small_receive_buffer(transport)
        if self.faults is not None:
            self._delayed = DelayedSender(self.faults, self._send_now, t0_s=self._t0)
            self._out = self._delayed.submit  # each copy leaves at its drawn deadline

    def connection_lost(self, exc: Exception | None) -> None:
        if self._delayed is not None:
            self._delayed.close()

    def _expire(self, now_s: float) -> None:
        if now_s < self._next_expiry_s:
            return
        self._next_expiry_s = now_s + 0.1 * PEER_IDLE_S
        commander = self.vehicle.commander
        bound = commander[0] if commander is not None else None
        idle = [
            a
            for a, p in self.peers.items()
            if now_s - p.last_rx_s > PEER_IDLE_S and a != bound  # the commander stays
        ]
        for a in idle:
            del self.peers[a]
            self.stats.peers_expired += 1

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.stats.datagrams_in += 1
        now = time.monotonic()
        vehicle = self.vehicle
        peer = self.peers.get(addr)
        if peer is None:
            out: list[bytes] = []
            self._expire(now)
            commander = vehicle.commander
            if len(self.peers) < MAX_PEERS or (commander is not None and commander[0] == addr):
                peer = self.peers[addr] = Peer(now)
                out.extend(vehicle.greet())
                self.peer_seen.set()
            else:
                self.stats.peers_refused += 1
            out.extend(vehicle.on_datagram(data, now, addr))
        else:
            peer.last_rx_s = now
            out = vehicle.on_datagram(data, now, addr)
        if peer is not None and vehicle.last_authenticated:
            peer.authenticated = True
        if vehicle.direct and self.transport is not None:
            for d in vehicle.direct:  # a refusal: for its sender only
                self.transport.sendto(d, addr)
                self.stats.datagrams_out += 1
            vehicle.direct = []
        changed = self.on_period_change  # set while the realtime loop runs
        if changed is not None and vehicle.period_us != self._period_us:
            self._period_us = vehicle.period_us  # a new control rate: re-arm now
            changed()
        if vehicle.lockstep_ready:  # (lockstep timing only)
            # one step per answer; the next answer comes with the next datagram
            step = vehicle.step_lockstep()
            if out:
                out = out + step
            else:
                out = step
        if out:
            self.send(out)

    def error_received(self, exc: Exception) -> None:
        self.stats.send_errors += 1

    def send(self, frames: list[bytes]) -> None:
        if not frames or self.transport is None:
            return
        out = self._out
        for datagram in pack_datagrams(frames):
            out(datagram)

    def _send_now(self, datagram: bytes) -> None:
        transport = self.transport
        if transport is None or transport.is_closing():
            return
        stats = self.stats
        now = time.monotonic()
        if now >= self._next_expiry_s:
            self._expire(now)
        if now - self._window_s >= 1.0:
            self._window_s = now
            self._window_bytes = 0
        over = self._window_bytes > OUTPUT_BUDGET_B_S
        bound = None
        if over:
            commander = self.vehicle.commander
            bound = commander[0] if commander is not None else None
        signing = self.vehicle.signing
        size = len(datagram)
        for addr in self.push_to:
            transport.sendto(datagram, addr)
            stats.datagrams_out += 1
        for addr, peer in self.peers.items():
            if signing and not peer.authenticated:
                stats.unauthenticated_skipped += 1
                continue
            if over and addr != bound:
                stats.budget_skipped += 1
                continue
            transport.sendto(datagram, addr)
            stats.datagrams_out += 1
            self._window_bytes += size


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
    ``faults`` is applied to every datagram the plant sends. The garbage collector is kept
    to short pauses meanwhile (``mavctl.realtime.quiet_gc``)."""
    loop = asyncio.get_running_loop()
    stop = stop if stop is not None else asyncio.Event()
    with quiet_gc():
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
    and send the latest sample again when its answer does not come (a lost datagram).

    The tick is a ``DeadlineTimer`` (a timerfd the loop watches like a socket, on Linux),
    not an event-loop timer: with no loop timer pending the loop waits for datagrams
    without a time-out, so the kernel does not arm and cancel a timer around every
    datagram of the flight (measurable per step on a virtual machine)."""
    loop = asyncio.get_running_loop()
    wake: asyncio.Future[None] | None = None

    def ring() -> None:
        if wake is not None and not wake.done():
            wake.set_result(None)

    timer = DeadlineTimer(loop, ring)
    stopper = loop.create_task(stop.wait())
    stopper.add_done_callback(lambda _: ring())
    last_steps = -1
    tick_s = min(IDLE_HEARTBEAT_S, 0.5 * vehicle.config.lockstep_resend_s)
    next_heartbeat_s = time.monotonic() + IDLE_HEARTBEAT_S
    try:
        while not stop.is_set():
            wake = loop.create_future()
            timer.arm(time.monotonic() + tick_s)
            await wake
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
    finally:
        timer.close()
        stopper.cancel()


def realtime_step(
    time_us: int, period_us: int, now_us: float, max_lag_periods: int = MAX_LAG_PERIODS
) -> tuple[int, int] | None:
    """Where a realtime vehicle at ``time_us`` goes when it wakes at ``now_us`` (vehicle
    time): None before its next period boundary; else that boundary and 0. A wake-up late
    by up to ``max_lag_periods`` thus catches up one period per step, each sample with its
    own time (as a sensor's FIFO would deliver them), the datagrams that came meanwhile
    handled between the steps. Later than that, the vehicle skips to the latest boundary:
    (that boundary, the periods skipped)."""
    next_us = time_us + period_us
    if now_us < next_us:
        return None
    lag = int((now_us - next_us) // period_us)
    if lag > max_lag_periods:
        return next_us + lag * period_us, lag
    return next_us, 0


async def _realtime(vehicle: Vehicle, proto: PlantProtocol, stop: asyncio.Event) -> None:
    """Advance vehicle time one control period at a time, following the wall clock.

    Period ``k`` is due at the absolute time ``start + k * period`` and the loop sleeps on
    a ``DeadlineTimer`` until it: microseconds late, not the 0 to 1 ms an event-loop timer
    rounds its wait up to, and since every deadline is absolute that lateness never adds
    up into periods that have to be caught up. Each period's telemetry carries that
    period's vehicle time, so the bridge sees a regular sample clock; after a real stall
    (``realtime_step``) the periods are caught up one per loop iteration, datagrams handled
    in between, and counted (``realtime_late_periods``). A new control rate wakes the loop
    at once, so the new period starts from there.
    """
    loop = asyncio.get_running_loop()
    wake: asyncio.Future[None] | None = None

    def ring() -> None:
        if wake is not None and not wake.done():
            wake.set_result(None)

    timer = DeadlineTimer(loop, ring)
    proto.on_period_change = ring
    stopper = loop.create_task(stop.wait())
    stopper.add_done_callback(lambda _: ring())
    start = time.monotonic() - vehicle.time_s
    try:
        while not stop.is_set():
            now_us = (time.monotonic() - start) * 1e6
            period_us = vehicle.period_us
            step = realtime_step(vehicle.time_us, period_us, now_us)
            if step is not None:
                target_us, skipped = step
                if vehicle.armed:
                    proto.stats.realtime_skipped_periods += skipped
                    if now_us - target_us >= period_us:
                        proto.stats.realtime_late_periods += 1
                proto.send(vehicle.advance_to(target_us * 1e-6))
            wake = loop.create_future()
            timer.arm(start + (vehicle.time_us + period_us) * 1e-6)
            await wake
    finally:
        proto.on_period_change = None
        timer.close()
        stopper.cancel()
