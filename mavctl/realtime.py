"""What the realtime endpoints need from the machine: precise wake-ups and short pauses.

``DeadlineTimer`` wakes an asyncio loop at an absolute ``time.monotonic()`` deadline to
within microseconds (a Linux timerfd; ``loop.call_at`` elsewhere, which a selector's
millisecond timeout makes up to 1 ms late). It drives the faulty link's delivery
(``DelayedSender``, below: a ``mavctl.link.faults.DelayLine`` behind one such timer, so a
jittered copy leaves at its own deadline, not up to a millisecond later) and the plant's
realtime period loop.
``quiet_gc`` keeps the garbage collector's pauses short while a loop flies.
Used by the bridge (``mavctl.run.bridge``) and the plant (``sitl_plant.server``).
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import gc
import os
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any, Protocol

from mavctl.link.faults import DelayLine, FaultInjector

# The largest UDP payload (IPv4 65,507 bytes, IPv6 without jumbograms 65,527) fits.
RECEIVE_BUFFER_B = 65536


def small_receive_buffer(transport: asyncio.BaseTransport) -> None:
    """Let ``transport`` read each datagram into a 64 KiB buffer instead of asyncio's 256 KiB.

    asyncio's datagram transport calls ``recvfrom(256 KiB)`` for every datagram: CPython
    allocates that buffer and shrinks it to the datagram. 256 KiB is above glibc's initial
    ``mmap`` threshold (128 KiB), so unless something earlier in the process freed a large
    block and raised the threshold, every datagram costs an ``mmap``, an ``mremap`` and a
    ``munmap`` besides the ``recvfrom`` (and a page fault): three extra system calls per
    datagram that some processes pay and others do not, depending on what they imported.
    64 KiB stays on the heap in every process. No datagram is longer."""
    with contextlib.suppress(AttributeError, TypeError):
        transport.max_size = RECEIVE_BUFFER_B  # type: ignore[attr-defined]


_gc_depth = 0  # flights inside quiet_gc (several bridges may fly in one process)
_gc_frozen_here = False  # whether the outermost quiet_gc froze (and must unfreeze)


@contextlib.contextmanager
def quiet_gc() -> Iterator[None]:
    """Keep the garbage collector's pauses short while a loop flies at 1 kHz.

    A full collection scans every object alive: with the modules, the plant or the
    controller loaded that is 10 to 20 ms, during which nothing is sent or received (about
    once per 5 s flight in each endpoint). Everything alive when the first flight starts is
    collected once and then frozen (``gc.freeze``), so the collections during the flight
    scan only what the flight itself allocated (about a millisecond at most);
    ``gc.unfreeze`` when the last flight in the process ends. Nothing is changed when
    something else had already frozen objects.
    """
    global _gc_depth, _gc_frozen_here
    if _gc_depth == 0 and gc.get_freeze_count() == 0:
        gc.collect()
        gc.freeze()
        _gc_frozen_here = True
    _gc_depth += 1
    try:
        yield
    finally:
        _gc_depth -= 1
        if _gc_depth == 0 and _gc_frozen_here:
            _gc_frozen_here = False
            gc.unfreeze()


class _Timespec(ctypes.Structure):
    _fields_ = (("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long))


class _Itimerspec(ctypes.Structure):
    _fields_ = (("it_interval", _Timespec), ("it_value", _Timespec))


_CLOCK_MONOTONIC = 1
_TFD_TIMER_ABSTIME = 1
_libc: ctypes.CDLL | None = None


def _timerfd_libc() -> ctypes.CDLL | None:
    """libc with timerfd, when time.monotonic() is CLOCK_MONOTONIC (Linux); else None."""
    global _libc
    if _libc is not None:
        return _libc
    if not sys.platform.startswith("linux"):
        return None
    if time.get_clock_info("monotonic").implementation != "clock_gettime(CLOCK_MONOTONIC)":
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.timerfd_create.argtypes = (ctypes.c_int, ctypes.c_int)
        libc.timerfd_create.restype = ctypes.c_int
        libc.timerfd_settime.argtypes = (
            ctypes.c_int,
            ctypes.c_int,
            ctypes.POINTER(_Itimerspec),
            ctypes.c_void_p,
        )
        libc.timerfd_settime.restype = ctypes.c_int
    except (OSError, AttributeError):
        return None
    _libc = libc
    return libc


class DeadlineTimer:
    """Calls ``callback()`` once at an absolute ``time.monotonic()`` deadline.

    One deadline at a time: ``arm`` replaces the pending one, a deadline already past
    fires on the next loop iteration. On Linux it is a timerfd on CLOCK_MONOTONIC with
    an absolute expiry, watched by the loop like a socket, so the loop wakes within
    microseconds of the deadline. Elsewhere (or with ``precise=False``) it is
    ``loop.call_at``, which a selector's millisecond timeout makes up to 1 ms late. The
    callback may come early only when re-armed while the old expiry was being reported;
    callers compare the clock with their deadlines anyway.
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        callback: Callable[[], None],
        *,
        precise: bool = True,
    ) -> None:
        self._loop = loop
        self._callback = callback
        self._handle: asyncio.TimerHandle | None = None
        self._fd = -1
        self._settime: Any = None  # libc.timerfd_settime while the timerfd is in use
        libc = _timerfd_libc() if precise else None
        if libc is not None:
            fd = libc.timerfd_create(_CLOCK_MONOTONIC, os.O_NONBLOCK | os.O_CLOEXEC)
            if fd >= 0:
                self._fd = fd
                self._settime = libc.timerfd_settime
                loop.add_reader(fd, self._expired)
        self._spec = _Itimerspec()

    @property
    def backend(self) -> str:
        return "timerfd" if self._fd >= 0 else "call_at"

    def arm(self, deadline_s: float) -> None:
        if self._settime is not None:
            # an absolute expiry at or before 0 would mean "disarmed": keep it positive
            t = max(deadline_s, 1e-9)
            sec = int(t)
            spec = self._spec
            spec.it_value.tv_sec = sec
            spec.it_value.tv_nsec = min(int((t - sec) * 1e9), 999_999_999)
            if self._settime(self._fd, _TFD_TIMER_ABSTIME, spec, None) == 0:
                return
            # settime refused (it should not): fall back for good
            self._close_fd()
        if self._handle is not None:
            self._handle.cancel()
        loop = self._loop
        self._handle = loop.call_at(loop.time() + (deadline_s - time.monotonic()), self._fired)

    def _expired(self) -> None:
        try:
            os.read(self._fd, 8)
        except BlockingIOError:
            return  # re-armed since the expiry was reported: not due yet
        self._callback()

    def _fired(self) -> None:
        self._handle = None
        self._callback()

    def _close_fd(self) -> None:
        self._settime = None
        if self._fd >= 0:
            self._loop.remove_reader(self._fd)
            os.close(self._fd)
            self._fd = -1

    def close(self) -> None:
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None
        self._close_fd()


# ---------------------------------------------------------------------------------------
# The faulty link's delivery on a real socket


class Timer(Protocol):
    """What ``DelayedSender`` needs from a timer (``DeadlineTimer``, or a fake in tests)."""

    def arm(self, deadline_s: float) -> None: ...

    def close(self) -> None: ...


class DelayedSender:
    """One direction of a faulty link on a real socket: ``submit`` each datagram, and
    ``send`` gets every copy at the absolute deadline the injector drew for it.

    All copies in flight wait in one ``DelayLine`` behind one timer, armed at the earliest
    deadline. A wake-up sends every copy then due, earliest first, and re-arms at the next
    copy's own deadline: a late wake never delays the copies after it (lateness does not
    add up), and two copies leave in the order of their deadlines whatever the order of
    their timers. Copies without delay leave at once, in order. Link time is
    ``clock() - t0_s`` (``t0_s`` in ``clock``'s time).
    """

    def __init__(
        self,
        injector: FaultInjector,
        send: Callable[[bytes], None],
        *,
        t0_s: float,
        clock: Callable[[], float] = time.monotonic,
        timer: Callable[[Callable[[], None]], Timer] | None = None,
    ) -> None:
        self.injector = injector
        self.line = DelayLine(injector.delivery)
        self._send = send
        self._t0 = t0_s
        self._clock = clock
        if timer is None:
            self._timer: Timer = DeadlineTimer(asyncio.get_running_loop(), self._wake)
        else:
            self._timer = timer(self._wake)
        self._armed_s: float | None = None
        self.closed = False

    def submit(self, datagram: bytes) -> None:
        if self.closed:
            return
        now = self._clock()
        t0 = self._t0
        line = self.line
        for at, data in self.injector.push(datagram, now - t0):
            line.put(t0 + at, data)
        self._service(now)

    def _wake(self) -> None:
        self._armed_s = None
        if not self.closed:
            self._service(self._clock())

    def _service(self, now: float) -> None:
        line = self.line
        due = line.next_due_s()
        if due is not None and due <= now:
            for data in line.pop_due(now):
                self._send(data)
            due = line.next_due_s()
        if due is not None and due != self._armed_s:
            self._armed_s = due
            self._timer.arm(due)

    def close(self) -> None:
        """Stop: copies still in flight are dropped (as by a link that goes down)."""
        self.closed = True
        self.line.clear()
        self._timer.close()
