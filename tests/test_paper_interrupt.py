"""Ctrl-C in `mavctl paper`: the first stops launching runs, the second ends those in flight."""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import os
import struct
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from mavctl.study import paper


class _Tell:
    """A Progress stand-in that calls ``on_first`` when the first run is counted."""

    def __init__(self, on_first: Any) -> None:
        self.done = 0
        self.on_first = on_first

    def advance(self, last: str = "") -> None:
        self.done += 1
        if self.done == 1:
            self.on_first()


@pytest.mark.udp
def test_a_first_interrupt_stops_launching_and_keeps_what_ran() -> None:
    config = paper.StudyConfig.make(
        ["paper-nominal"], ["aqcsm", "smc", "pid"], jobs=1, engine="udp"
    )

    async def go() -> paper.Study:
        stop = asyncio.Event()
        return await paper.run_study(config, _Tell(stop.set), stop)  # type: ignore[arg-type]

    study = asyncio.run(go())
    assert study.interrupted
    assert [r.entry.label for r in study.results] == ["aqcsm"]


@pytest.mark.udp
@pytest.mark.slow
def test_a_second_interrupt_ends_the_runs_in_flight(monkeypatch: pytest.MonkeyPatch) -> None:
    ended: list[int] = []
    original = paper.terminate_workers

    def terminate(pool: Any) -> None:
        ended.append(len(pool._processes))
        original(pool)

    monkeypatch.setattr(paper, "terminate_workers", terminate)
    config = paper.StudyConfig.make(
        ["paper-nominal"], ["aqcsm", "smc", "pid", "smc-bl"], jobs=2, engine="udp"
    )

    async def go() -> None:
        task = asyncio.current_task()
        assert task is not None
        await paper.run_study(config, _Tell(task.cancel), asyncio.Event())  # type: ignore[arg-type]

    with pytest.raises(asyncio.CancelledError):
        asyncio.run(go())
    assert ended == [2]  # both workers ended, not waited for


def test_ending_the_workers_frees_a_manager_waiting_on_a_half_written_result() -> None:
    """A worker ended while it writes a result leaves the pool's manager thread reading the
    rest of that message; this process holding the pipe's write end made that read endless,
    and the interpreter hung at exit joining the thread (seen once at the end of a whole
    suite run, after the test above). Here the half-written result is made by hand."""
    pool: Any = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
    assert pool.submit(int, 1).result() == 1  # the worker and the manager thread are up
    manager = pool._executor_manager_thread
    results = pool._result_queue
    # the length of a 1,000-byte message, then only 10 bytes of it
    os.write(results._writer.fileno(), struct.pack("!i", 1000) + b"x" * 10)
    try:
        paper.terminate_workers(pool)
        manager.join(60.0)
        assert not manager.is_alive()
    finally:
        with contextlib.suppress(OSError):  # never leave the suite hanging on it
            results._writer.close()


def test_the_study_folder_refuses_an_earlier_study(tmp_path: Path, capsys: Any) -> None:
    (tmp_path / "summary.json").write_text("{}")
    (tmp_path / "fig4_nominal_angles_rates.png").write_text("old")
    assert paper.main(["--out", str(tmp_path), "--quick"]) == 2
    assert "earlier mavctl paper" in capsys.readouterr().err
    assert (tmp_path / "fig4_nominal_angles_rates.png").read_text() == "old"
