"""Where the two ends of a two-process loop run: as the OS schedules them, or pinned."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

ANY = "os-scheduled"
SAME_CORE = "same-core"
TWO_CORES = "two-cores"
PLACEMENTS = (ANY, SAME_CORE, TWO_CORES)


def on_cpu_s(pid: int | str = "self") -> float | None:
    """Seconds process ``pid`` has run on a CPU (all its threads; ``/proc/PID/schedstat``,
    nanoseconds), or None where there is no such file. A measure of work that does not
    count the time a process waited for a core, unlike the wall clock of a loaded machine."""
    try:
        with open(f"/proc/{pid}/schedstat") as f:
            return int(f.read().split()[0]) * 1e-9
    except (OSError, ValueError, IndexError):
        return None


def cpu_delta_us(before: float | None, after: float | None, per: int) -> float | None:
    """µs of CPU per item between two ``on_cpu_s`` readings (None if either is missing)."""
    if before is None or after is None or per <= 0:
        return None
    return (after - before) / per * 1e6


def available() -> tuple[str, ...]:
    """The placements this machine supports (pinning needs sched_setaffinity, two needs 2 CPUs)."""
    if not hasattr(os, "sched_setaffinity"):
        return (ANY,)
    cpus = sorted(os.sched_getaffinity(0))
    return PLACEMENTS if len(cpus) >= 2 else (ANY, SAME_CORE)


@contextlib.contextmanager
def placed(place: str, child_pid: int) -> Iterator[None]:
    """Pin this process and ``child_pid`` as ``place`` says; restore our affinity after."""
    if place == ANY:
        yield
        return
    cpus = sorted(os.sched_getaffinity(0))
    saved = set(cpus)
    ours = {cpus[0]}
    theirs = ours if place == SAME_CORE else {cpus[1]}
    os.sched_setaffinity(0, ours)
    os.sched_setaffinity(child_pid, theirs)
    try:
        yield
    finally:
        os.sched_setaffinity(0, saved)
        with contextlib.suppress(OSError):
            os.sched_setaffinity(child_pid, saved)
