"""Injected delays on a real socket: each copy leaves at its drawn deadline, in deadline
order, and a late wake-up never delays the copies after it. Fake clocks and timers except
for the last tests, which use a real event loop and no sockets."""

from __future__ import annotations

import asyncio
import functools
import gc
import heapq
import random
import sys
import time
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

import pytest

from mavctl.link.faults import DelayLine, DirectionFaults, FaultInjector
from mavctl.realtime import DeadlineTimer, DelayedSender
from sitl_plant.server import realtime_step

T = TypeVar("T")
JITTERY = DirectionFaults(loss=0.1, jitter_ms=5.0, duplicate=0.01)


class RecordingInjector(FaultInjector):
    """A real injector that also keeps every (deadline, copy) it drew, in order."""

    def __init__(self, faults: DirectionFaults, seed: int) -> None:
        super().__init__(faults, random.Random(seed))
        self.drawn: list[tuple[float, bytes]] = []

    def push(self, datagram: bytes, now_s: float) -> list[tuple[float, bytes]]:
        out = super().push(datagram, now_s)
        self.drawn.extend(out)
        return out


class ScriptedInjector(FaultInjector):
    """Arrival times given in advance (link time), one copy per datagram."""

    def __init__(self, arrivals: list[float]) -> None:
        super().__init__(DirectionFaults(jitter_ms=5.0), random.Random(0))
        self.arrivals = iter(arrivals)

    def push(self, datagram: bytes, now_s: float) -> list[tuple[float, bytes]]:
        return [(next(self.arrivals), datagram)]


def test_delay_line_hands_copies_on_in_deadline_order_ties_in_put_order() -> None:
    line = DelayLine()
    assert line.put(3.0, b"c") is True  # the first copy is the earliest
    assert line.put(1.0, b"a1") is True  # earlier: re-arm
    assert line.put(2.0, b"b") is False  # later than the earliest: no re-arm
    assert line.put(1.0, b"a2") is False  # a tie does not become the earliest
    assert line.next_due_s() == 1.0
    assert line.pop_due(0.5) == []
    assert line.pop_due(2.0) == [b"a1", b"a2", b"b"]
    assert line.next_due_s() == 3.0 and len(line) == 1
    assert line.pop_due(3.25) == [b"c"]
    assert line.next_due_s() is None
    st = line.stats
    assert st.sent == 4
    assert st.late_max_s == pytest.approx(1.0)  # a1 and a2 left at 2.0, due at 1.0
    assert st.late_sum_s == pytest.approx(1.0 + 1.0 + 0.0 + 0.25)
    assert st.late_over_1ms == 3


class FakeLoop:
    """A discrete-event stand-in for the event loop: a clock, a timer whose callback runs
    ``wake_late_s`` after its deadline (as when a selector rounds its timeout up), and
    callbacks at given times (a sender's 1 kHz control steps)."""

    def __init__(self, wake_late_s: float) -> None:
        self.now = 0.0
        self.wake_late_s = wake_late_s
        self.armed: float | None = None
        self.arms = 0
        self.closed = False
        self._fire: Callable[[], None] | None = None
        self._events: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = 0

    def timer(self, callback: Callable[[], None]) -> FakeLoop:
        self._fire = callback
        return self

    def arm(self, deadline_s: float) -> None:
        self.armed = deadline_s
        self.arms += 1

    def close(self) -> None:
        self.closed = True
        self.armed = None

    def clock(self) -> float:
        return self.now

    def at(self, t: float, fn: Callable[[], None]) -> None:
        self._seq += 1
        heapq.heappush(self._events, (t, self._seq, fn))

    def run(self) -> None:
        while self._events or self.armed is not None:
            timer_at = None if self.armed is None else self.armed + self.wake_late_s
            if self._events and (timer_at is None or self._events[0][0] <= timer_at):
                t, _, fn = heapq.heappop(self._events)
                self.now = max(self.now, t)
                fn()
            else:
                assert timer_at is not None and self._fire is not None
                self.now = max(self.now, timer_at)
                self.armed = None
                self._fire()


def _sender(
    fake: FakeLoop, faults: DirectionFaults, seed: int = 1
) -> tuple[DelayedSender, list[tuple[float, bytes]], list[tuple[float, bytes]]]:
    """A sender on ``fake`` and two lists: what the injector drew and what left, when."""
    sent: list[tuple[float, bytes]] = []
    injector = RecordingInjector(faults, seed)
    sender = DelayedSender(
        injector,
        lambda data: sent.append((fake.now, data)),
        t0_s=0.0,
        clock=fake.clock,
        timer=fake.timer,
    )
    return sender, injector.drawn, sent


@pytest.mark.parametrize("wake_late_s", [0.0, 0.7e-3, 3e-3])
def test_every_copy_leaves_at_its_own_deadline_and_lateness_never_adds_up(
    wake_late_s: float,
) -> None:
    fake = FakeLoop(wake_late_s)
    sender, drawn, sent = _sender(fake, JITTERY)
    n = 2000
    for k in range(n):  # a 1 kHz sender, two seconds
        fake.at(k * 1e-3, functools.partial(sender.submit, k.to_bytes(4, "big")))
    fake.run()
    assert len(sent) == len(drawn) == sender.injector.stats.delivered
    assert 1700 < len(sent) < 1900  # 10 % lost, 1 % duplicated
    deadline: dict[bytes, list[float]] = {}
    for at, data in sorted(drawn):
        deadline.setdefault(data, []).append(at)
    lateness = []
    for t, data in sent:
        due = deadline[data].pop(0)  # a duplicate's copies leave in the order of their deadlines
        assert t >= due
        lateness.append(t - due)
    # never later than one wake-up's own lateness: it does not grow along the run
    assert max(lateness) <= wake_late_s + 1e-12
    assert max(lateness[-200:]) <= wake_late_s + 1e-12
    # and in deadline order
    order = sorted(range(len(drawn)), key=lambda i: drawn[i][0])
    assert [d for _, d in sent] == [drawn[i][1] for i in order]
    st = sender.injector.delivery
    assert st.sent == len(sent)
    assert st.late_max_s == pytest.approx(max(lateness))
    # one timer for the whole line: re-armed only when a copy becomes the earliest or
    # after a wake-up, never once per copy and timer
    assert fake.arms <= 2 * len(sent)


def test_a_copy_drawn_earlier_than_those_in_flight_overtakes_them() -> None:
    fake = FakeLoop(0.0)
    sent: list[tuple[float, bytes]] = []
    sender = DelayedSender(
        ScriptedInjector([0.004, 0.0012]),
        lambda d: sent.append((fake.now, d)),
        t0_s=0.0,
        clock=fake.clock,
        timer=fake.timer,
    )
    fake.at(0.0, lambda: sender.submit(b"slow"))
    fake.at(0.001, lambda: sender.submit(b"fast"))
    fake.run()
    assert sent == [(0.0012, b"fast"), (0.004, b"slow")]


def test_copies_without_delay_leave_at_once_in_order() -> None:
    fake = FakeLoop(0.0)
    sender, drawn, sent = _sender(fake, DirectionFaults(loss=0.2))
    for k in range(100):
        sender.submit(bytes([k]))
        assert fake.armed is None  # nothing waits: no timer
    assert [d for _, d in sent] == [d for _, d in drawn]
    assert 60 < len(sent) < 95


def test_close_drops_what_is_in_flight_and_closes_the_timer() -> None:
    fake = FakeLoop(0.0)
    sender, drawn, sent = _sender(fake, DirectionFaults(delay_ms=2.0))
    sender.submit(b"x")
    assert fake.armed == pytest.approx(2e-3) and not sent
    sender.close()
    assert fake.closed and len(sender.line) == 0
    sender.submit(b"y")  # after close: ignored
    assert not sent and len(drawn) == 1


def test_realtime_plant_catches_up_one_period_at_a_time_or_skips_when_far_behind() -> None:
    assert realtime_step(10_000, 1000, 10_999.9) is None  # not due yet
    assert realtime_step(10_000, 1000, 11_000.0) == (11_000, 0)
    assert realtime_step(10_000, 1000, 11_999.0) == (11_000, 0)
    assert realtime_step(10_000, 1000, 14_400.0) == (11_000, 0)  # 3.4 periods late: the next
    assert realtime_step(11_000, 1000, 14_400.0) == (12_000, 0)  # ... and the next
    assert realtime_step(10_000, 1000, 80_400.0) == (80_000, 69)  # beyond 50: skip ahead
    assert realtime_step(0, 20_000, 45_000.0) == (20_000, 0)


# ---------------------------------------------------------------------------------------
# A real event loop, no sockets


def _run(coro: Coroutine[Any, Any, T]) -> T:
    return asyncio.run(asyncio.wait_for(coro, 10.0))  # bounded: a hang fails, not blocks


@pytest.mark.parametrize("precise", [True, False])
def test_deadline_timer_fires_once_at_the_latest_armed_deadline(precise: bool) -> None:
    async def main() -> list[tuple[float, float]]:
        loop = asyncio.get_running_loop()
        fired: list[tuple[float, float]] = []
        done = loop.create_future()
        target = [0.0]

        def callback() -> None:
            fired.append((time.monotonic(), target[0]))
            if not done.done():
                done.set_result(None)

        timer = DeadlineTimer(loop, callback, precise=precise)
        if precise and sys.platform.startswith("linux"):
            assert timer.backend == "timerfd"
        else:
            assert timer.backend == "call_at"
        now = time.monotonic()
        timer.arm(now + 0.002)
        target[0] = now + 0.004
        timer.arm(target[0])  # replaces the first deadline
        await done
        timer.close()
        return fired

    fired = _run(main())
    assert len(fired) == 1
    t, deadline = fired[0]
    assert t >= deadline  # never before its deadline (the replaced one did not fire)


def test_delayed_sender_on_a_real_loop_sends_every_copy_in_deadline_order() -> None:
    async def main() -> tuple[list[bytes], list[tuple[float, bytes]], int]:
        loop = asyncio.get_running_loop()
        sent: list[bytes] = []
        injector = RecordingInjector(JITTERY, 5)
        drawn = injector.drawn
        all_sent = loop.create_future()

        def send(data: bytes) -> None:
            sent.append(data)
            if len(sent) == len(drawn) and not all_sent.done():
                all_sent.set_result(None)

        sender = DelayedSender(injector, send, t0_s=time.monotonic())
        for k in range(200):
            sender.submit(k.to_bytes(2, "big"))
        assert len(sent) < len(drawn)  # jittered: they wait for their deadlines
        await all_sent
        sender.close()
        return sent, drawn, injector.delivery.sent

    sent, drawn, counted = _run(main())
    order = sorted(range(len(drawn)), key=lambda i: drawn[i][0])
    assert sent == [drawn[i][1] for i in order]
    assert counted == len(sent) > 150


def test_quiet_gc_freezes_what_is_alive_for_the_flight_and_undoes_it() -> None:
    from mavctl.realtime import quiet_gc

    assert gc.get_freeze_count() == 0
    with quiet_gc():
        frozen = gc.get_freeze_count()
        assert frozen > 1000  # the modules and everything else alive before the flight
        with quiet_gc():  # a second flight in the same process (bench topologies)
            pass
        assert gc.get_freeze_count() == frozen  # the inner end did not unfreeze the outer
    assert gc.get_freeze_count() == 0
    gc.freeze()  # somebody else's freeze is left alone
    try:
        before = gc.get_freeze_count()
        with quiet_gc():
            assert gc.get_freeze_count() == before
        assert gc.get_freeze_count() == before
    finally:
        gc.unfreeze()
