"""The thin asyncio UDP service around ``BridgeSession``.

It sends what the session returns to the vehicle's address, feeds it what arrives, runs
its timer, and measures telemetry-to-command latency (the time from a datagram's arrival
to the command it caused leaving the socket).
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, cast

from mavctl.errors import LinkError
from mavctl.link.faults import DelayedSender, FaultInjector
from mavctl.link.session import BridgeSession
from mavctl.realtime import quiet_gc

Address = tuple[str, int]
TIMER_S = 0.05


class BridgeError(LinkError):
    """The run could not complete (no vehicle, refused, timed out)."""


@dataclass(slots=True)
class BridgeResult:
    wall_s: float  # from the first control step to the last
    interrupted: bool


class LinkRecorder(Protocol):
    """What the service tells a recorder (``mavctl.recording.Recorder``); all cheap calls."""

    def on_rx(self, datagram: bytes, t_s: float) -> None: ...

    def on_tx(self, datagrams: list[bytes], t_s: float) -> None: ...

    def on_timer(self, session: BridgeSession) -> None: ...


class BridgeProtocol(asyncio.DatagramProtocol):
    def __init__(
        self,
        session: BridgeSession,
        vehicle: Address,
        done: asyncio.Future[None],
        recorder: LinkRecorder | None = None,
        faults: FaultInjector | None = None,
    ):
        self.session = session
        self.faults = faults  # injected on what this side sends (link time: since start)
        self._t0 = time.monotonic()
        self._delayed: DelayedSender | None = None  # the copies the injector delays
        self._out: Callable[[bytes], None] = self._send_late  # one datagram out
        self.recorder = recorder
        self.vehicle = vehicle
        self.done = done
        self.transport: asyncio.DatagramTransport | None = None
        self.first_step_s: float | None = None
        self.last_step_s: float | None = None
        self.foreign_datagrams = 0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)
        if self.faults is not None:
            self._delayed = DelayedSender(self.faults, self._send_late, t0_s=self._t0)
            self._out = self._delayed.submit  # each copy leaves at its drawn deadline
        self.send(self.session.start(time.monotonic()))

    def connection_lost(self, exc: Exception | None) -> None:
        if self._delayed is not None:
            self._delayed.close()

    def datagram_received(self, data: bytes, addr: Address) -> None:
        if addr != self.vehicle:
            self.foreign_datagrams += 1
            return
        t_rx = time.perf_counter()
        if self.recorder is not None:
            self.recorder.on_rx(data, t_rx)
        session = self.session
        before = session.stats.commands_sent
        out = session.on_datagram(data, time.monotonic())
        self.send(out)
        if session.stats.commands_sent != before:
            t_tx = time.perf_counter()
            session.record_latency(t_tx - t_rx)
            if self.first_step_s is None:
                self.first_step_s = t_rx
            self.last_step_s = t_tx
        if session.done and not self.done.done():
            self.done.set_result(None)

    def send(self, datagrams: list[bytes]) -> None:
        if self.transport is None:
            return
        if self.recorder is not None and datagrams:
            self.recorder.on_tx(datagrams, time.perf_counter())
        out = self._out
        for d in datagrams:
            out(d)

    def _send_late(self, data: bytes) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.sendto(data, self.vehicle)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the vehicle is not up yet: keep trying.
        pass


async def run_bridge(
    session: BridgeSession,
    vehicle: Address,
    *,
    timeout_s: float,
    local: Address = ("127.0.0.1", 0),
    recorder: LinkRecorder | None = None,
    faults: FaultInjector | None = None,
    stop: asyncio.Event | None = None,
) -> BridgeResult:
    """Fly ``session`` against the vehicle at ``vehicle`` until it is done.

    ``recorder`` sees every datagram in and out and is called on the service's timer;
    ``faults`` (tests, demonstrations) is applied to every datagram this side sends.
    ``stop``: the caller owns SIGINT/SIGTERM and sets this event to end the flight as
    interrupted (already set: the flight does not start). Without it, the bridge handles
    both signals itself for the flight and restores the process's handlers after.
    """
    loop = asyncio.get_running_loop()
    if stop is not None and stop.is_set():
        return BridgeResult(0.0, True)
    interrupted = stop if stop is not None else asyncio.Event()
    # without a caller's stop event, the bridge owns the two signals for the flight; the
    # process's handlers are restored after (a signal between flights keeps its meaning)
    previous: dict[signal.Signals, Any] = {}
    if stop is None:
        previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
        for sig in previous:
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, interrupted.set)
    with quiet_gc():
        done: asyncio.Future[None] = loop.create_future()
        transport, proto = await loop.create_datagram_endpoint(
            lambda: BridgeProtocol(session, vehicle, done, recorder, faults), local_addr=local
        )

        async def watch() -> None:
            await interrupted.wait()
            if not done.done():
                done.set_result(None)

        async def timer() -> None:
            while not done.done():
                await asyncio.sleep(TIMER_S)
                proto.send(session.on_timer(time.monotonic()))
                if recorder is not None:
                    recorder.on_timer(session)

        tasks = (asyncio.create_task(timer()), asyncio.create_task(watch()))
        try:
            await asyncio.wait_for(asyncio.shield(done), timeout_s)
        except TimeoutError:
            raise BridgeError(
                f"no end within {timeout_s:g} s (state {session.state}, "
                f"{session.stats.samples} samples): is a vehicle at {vehicle[0]}:{vehicle[1]}?"
            ) from None
        finally:
            for task in tasks:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            for sig, handler in previous.items():
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError, TypeError):
                    loop.remove_signal_handler(sig)
                    if handler is not None:
                        signal.signal(sig, handler)
            transport.close()
    if session.error:
        raise BridgeError(session.error)
    wall = 0.0
    if proto.first_step_s is not None and proto.last_step_s is not None:
        wall = proto.last_step_s - proto.first_step_s
    return BridgeResult(wall, interrupted.is_set())
