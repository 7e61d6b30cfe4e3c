"""Suite-wide test set-up: the lanes of .ci/run.

Every test under tests/loop/ closes a loop over real sockets or child processes, so it is
marked ``udp`` and runs in the slow lane with the tests marked ``slow`` or ``udp`` by hand;
the fast lane (``-m "not slow and not udp"``) is the unit tests.
"""

from __future__ import annotations

from pathlib import Path

import pytest

LOOP = Path(__file__).resolve().parent / "loop"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if LOOP in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.udp)
