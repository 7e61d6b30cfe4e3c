"""A plant served over UDP on 127.0.0.1 from a thread of the test process, for the tests
that drive it with real clients (MAVSDK, MAVProxy, ``mavctl run``)."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest

from sitl_plant.server import serve
from sitl_plant.vehicle import Vehicle

WAIT_S = 20.0  # generous bound for any one event on a loaded machine


def wait_until(what: str, cond: Callable[[], bool], timeout_s: float = WAIT_S) -> None:
    """Poll ``cond`` until it holds; fail with ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.01)  # polling interval, not a wait for the event itself


@contextmanager
def served(vehicle: Vehicle) -> Iterator[int]:
    """Serve ``vehicle`` on an ephemeral port of 127.0.0.1 for the block; yields the port.
    An error of the server thread fails the test, on entry or at the end."""
    loop = asyncio.new_event_loop()
    stop = asyncio.Event()
    ready: asyncio.Future[tuple[str, int]] = loop.create_future()
    errors: list[BaseException] = []

    def run() -> None:
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(serve(vehicle, ("127.0.0.1", 0), stop=stop, ready=ready))
        except BaseException as exc:  # reported by the test
            errors.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    wait_until("the plant to listen", lambda: ready.done() or bool(errors))
    assert not errors, errors
    try:
        yield ready.result()[1]
    finally:
        loop.call_soon_threadsafe(stop.set)
        thread.join(10.0)
        loop.close()
    assert not errors, errors
