"""The start of every worker process mavctl spawns (paper study, campaigns).

A spawned worker imports the modules of its first task when it unpickles it, so the
compiled hot path must be installed before that: ``ProcessPoolExecutor(initializer=
start_worker)``. This module imports nothing of mavctl but the accelerator, so unpickling
the initializer itself imports no hot module.
"""

from __future__ import annotations

import signal

from mavctl import accel


def start_worker(ignore_sigint: bool = False) -> None:
    """Install the compiled hot path (if built); with ``ignore_sigint`` leave Ctrl-C to the
    parent, which decides what a first and a second mean."""
    accel.install()
    if ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
