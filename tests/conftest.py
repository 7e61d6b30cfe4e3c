"""Suite-wide test set-up: the lanes of .ci/run, and property tests that do not depend on
the machine's load.

Hypothesis's per-example deadline and its "too slow" health checks measure wall-clock time,
so on a busy machine they fail tests whose behaviour is right: both are off for the whole
suite (speed is measured in bench/, never in tests).

Every test under tests/loop/ closes a loop over real sockets or child processes, so it is
marked ``udp`` and runs in the slow lane with the tests marked ``slow`` or ``udp`` by hand;
the fast lane (``-m "not slow and not udp"``) is the unit tests.
"""

from __future__ import annotations

import faulthandler
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from hypothesis import HealthCheck, settings

from mavctl import accel
from tests.shared_logs import SOLO, need

if TYPE_CHECKING:
    from tools.logtypes import FlightLog

# the tests import the project as a program would: the compiled hot path (the second pass of
# .ci/run) is installed here, before any test module imports a hot module
accel.install()

settings.register_profile(
    "mavctl",
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile("mavctl")

LOOP = Path(__file__).resolve().parent / "loop"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if LOOP in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.udp)


# A test that hangs would hold CI until its time limit with no word of where: past this,
# the traceback of every thread is printed and the test process ends (the stage fails and
# .ci/run goes on to the next). The longest test takes a few minutes.
HANG_S = 900


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    faulthandler.dump_traceback_later(HANG_S, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """End the worker processes a test's pool left behind (an idle ProcessPoolExecutor
    worker otherwise holds the interpreter's exit, and so CI, for ever). Seen once, in the
    compiled pass: one idle pool worker after the whole suite had passed."""
    import multiprocessing

    for child in multiprocessing.active_children():
        child.terminate()
        child.join(timeout=10.0)


@pytest.fixture(scope="session")
def solo_log() -> FlightLog:
    """The real Solo's log (../shared/flightlogs), read once for the session; skipped
    without it."""
    from tools.logtypes import read_log

    return read_log(need(SOLO))
