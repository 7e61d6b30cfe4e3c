"""The thin asyncio UDP service around ``BridgeSession``.

It sends what the session returns to the vehicle's address, feeds it what arrives, calls
its timer when it is due (``next_timer``), and measures telemetry-to-command latency (the
time from a datagram's arrival to the command it caused leaving the socket).

It also tells the session how long each datagram waited in the socket's receive queue
(the kernel's receive time, ``SIOCGSTAMPNS``, against the clock when the datagram is
handled) and whether another one waits behind it (``FIONREAD``): a starved bridge's own
backlog, which is not link delay (docs/link.md, "When the bridge falls behind"). Where the
platform has neither, both are 0 / False and the session falls back on sample ages.
A session that uses neither (lockstep without prediction: ``uses_queue_measure``) is not
probed, which saves two system calls per datagram.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, cast

from mavctl.errors import LinkError, PeerError
from mavctl.link.faults import FaultInjector
from mavctl.realtime import DeadlineTimer, DelayedSender, quiet_gc, small_receive_buffer
from mavctl.run.control_loop import BridgeSession
from mavctl.trace import Spill

Address = tuple[str, int]
# Linux ioctls: the receive time of the last datagram read (struct timespec, realtime
# clock), and the size of the next datagram waiting (0: none)
SIOCGSTAMPNS = 0x8907
FIONREAD = 0x541B
MAX_QUEUE_WAIT_S = 60.0  # a larger figure is a clock step, not a wait: taken as 0


class QueueProbe:
    """How long the datagram just read waited in the socket, and whether more wait."""

    def __init__(self, sock: Any) -> None:
        self._fd = -1
        if sock is None or not sys.platform.startswith("linux"):
            return
        try:
            import fcntl

            self._ioctl = fcntl.ioctl
            fd = sock.fileno()
        except (OSError, ImportError, ValueError):
            return
        # the first call turns receive timestamps on (and fails: nothing stamped yet);
        # SO_TIMESTAMPNS must stay off, with it the kernel keeps the stamp for recvmsg
        with contextlib.suppress(OSError):
            fcntl.ioctl(fd, SIOCGSTAMPNS, bytes(16))
        self._fd = fd

    @property
    def active(self) -> bool:
        return self._fd >= 0

    def probe(self) -> tuple[float, bool]:
        """(seconds the last datagram waited, whether another waits behind it)."""
        if self._fd < 0:
            return 0.0, False
        try:
            sec, nsec = struct.unpack("qq", self._ioctl(self._fd, SIOCGSTAMPNS, bytes(16)))
            waited = time.time() - (sec + nsec * 1e-9)
            (pending,) = struct.unpack("i", self._ioctl(self._fd, FIONREAD, bytes(4)))
        except OSError:
            return 0.0, False
        if not (0.0 <= waited <= MAX_QUEUE_WAIT_S):
            waited = 0.0
        return waited, pending > 0


def uses_queue_measure(session: BridgeSession) -> bool:
    """Whether ``session`` reads the queue wait and the backlog flag of its datagrams.

    Realtime uses both (stale samples, a bridge that falls behind); the latency predictor
    uses the wait (a sample's arrival time). Lockstep without prediction uses neither: its
    answers, trace and counters are the same whatever the adapter passes
    (tests/loop/test_bridge_adapter.py holds that)."""
    config = session.config
    return config.realtime or config.latency_compensation is not None


class BridgeError(LinkError):
    """The run could not complete (no vehicle, refused, timed out)."""


class PeerExitedError(BridgeError, PeerError):
    """The vehicle's process (a child the caller watches) ended during the flight."""


@dataclass(slots=True)
class BridgeResult:
    wall_s: float  # from the first control step to the last
    interrupted: bool


class LinkRecorder(Protocol):
    """What the service tells a recorder (``mavctl.recording.recorder.Recorder``): cheap calls."""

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
        self.queue = QueueProbe(None)
        # the datagrams out go straight to the socket (no recorder, no injected faults)
        self._plain = recorder is None and faults is None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)
        small_receive_buffer(transport)
        if uses_queue_measure(self.session):
            sock = transport.get_extra_info("socket")
            self.queue = QueueProbe(sock)  # an asyncio TransportSocket: fileno, setsockopt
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
        session = self.session
        queue = self.queue
        if queue.active:
            queued_s, newer = queue.probe()
            if self.recorder is not None:
                self.recorder.on_rx(data, t_rx)
            out = session.on_datagram(data, time.monotonic(), queued_s, newer)
        else:
            if self.recorder is not None:
                self.recorder.on_rx(data, t_rx)
            out = session.on_datagram(data, time.monotonic())
        if len(out) == 1 and self._plain:
            # the answer to a sample: one datagram, as ``send`` would send it
            transport = self.transport
            if transport is not None and not transport.is_closing():
                transport.sendto(out[0], self.vehicle)
        else:
            self.send(out)
        if session.answered:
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
    peer_exit: asyncio.Future[str] | None = None,
) -> BridgeResult:
    """Fly ``session`` against the vehicle at ``vehicle`` until it is done.

    ``peer_exit``: completes (with a one-line reason) when the vehicle's process ended;
    the flight then stops at once with ``PeerExitedError``, not after ``timeout_s``.

    ``recorder`` sees every datagram in and out and is called on the service's timer;
    ``faults`` (tests, demonstrations) is applied to every datagram this side sends.
    ``stop``: the caller owns SIGINT/SIGTERM and sets this event to end the flight as
    interrupted (already set: the flight does not start). Without it, the bridge handles
    both signals itself for the flight and restores the process's handlers after.
    """
    loop = asyncio.get_running_loop()
    if stop is not None and stop.is_set():
        return BridgeResult(0.0, True)
    # full chunks of the trace go to an anonymous temporary file: a long flight's memory
    # stays bounded (mavctl.trace); nothing is left on disk
    session.trace.spill_to(Spill())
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

        # The session's timer and the flight's time-out are DeadlineTimers (a timerfd the
        # loop watches like a socket, on Linux), not event-loop timers: with none of those
        # pending, the loop waits for datagrams without a time-out and the kernel does not
        # arm and cancel a timer around every datagram (measurable per step on a virtual
        # machine). The session's timer is re-armed once per tick, to ``next_timer``.
        timer_failed: list[BaseException] = []

        def timer_due() -> None:
            if done.done():
                return
            try:
                proto.send(session.handle_timer(time.monotonic()))
                if recorder is not None:
                    recorder.on_timer(session)
            except Exception as exc:  # ends the flight; raised below
                timer_failed.append(exc)
                done.set_result(None)
                return
            timer.arm(session.next_timer())

        timed_out: asyncio.Future[None] = loop.create_future()

        def time_out() -> None:
            if not timed_out.done():
                timed_out.set_result(None)

        timer = DeadlineTimer(loop, timer_due)
        deadline = DeadlineTimer(loop, time_out)
        timer.arm(session.next_timer())
        deadline.arm(time.monotonic() + timeout_s)
        tasks = (asyncio.create_task(watch()),)
        try:
            waiters: set[asyncio.Future[Any]] = {done, timed_out}
            if peer_exit is not None:
                waiters.add(peer_exit)
            finished, _ = await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
            if timer_failed:
                raise timer_failed[0]
            if done not in finished and (peer_exit is None or peer_exit not in finished):
                raise BridgeError(
                    f"no end within {timeout_s:g} s (state {session.state}, "
                    f"{session.stats.samples} samples): is a vehicle at "
                    f"{vehicle[0]}:{vehicle[1]}?"
                )
            if peer_exit is not None and peer_exit in finished and not done.done():
                raise PeerExitedError(peer_exit.result())
        finally:
            timer.close()
            deadline.close()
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
    if session.failure is not None:
        raise session.failure  # e.g. contract.FullScaleMismatch: the vehicle's full scale
    if session.error:
        raise BridgeError(session.error)
    wall = 0.0
    if proto.first_step_s is not None and proto.last_step_s is not None:
        wall = proto.last_step_s - proto.first_step_s
    return BridgeResult(wall, interrupted.is_set())
