"""--foxglove in lockstep holds the flight until a viewer subscribes (bounded)."""

from __future__ import annotations

import argparse
import asyncio

import pytest

from mavctl import cli
from mavctl.run.runner import RunSpec
from sitl_plant.scenario import load_scenario


class _Live:
    def __init__(self, subscribes_after: int | None) -> None:
        self.polls = 0
        self.after = subscribes_after

    def has_subscriber(self) -> bool:
        self.polls += 1
        return self.after is not None and self.polls > self.after


def test_the_flight_waits_for_a_subscriber_then_flies(capsys: pytest.CaptureFixture[str]) -> None:
    live = _Live(subscribes_after=3)
    asyncio.run(cli._wait_for_viewer(live, 60.0, None))
    assert live.polls >= 4
    assert "a client subscribed; flying" in capsys.readouterr().err


def test_ctrl_c_while_waiting_flies_at_once() -> None:
    live = _Live(subscribes_after=None)
    stop = asyncio.Event()
    stop.set()

    async def go() -> None:
        await cli._wait_for_viewer(live, 3600.0, stop)

    asyncio.run(asyncio.wait_for(go(), 30.0))  # returns long before the hour


def test_the_default_wait_is_for_lockstep_only() -> None:
    args = argparse.Namespace(foxglove_wait=None)
    lockstep = RunSpec(load_scenario("paper-nominal"))
    realtime = RunSpec(load_scenario("paper-nominal"), timing="realtime")
    assert cli._viewer_wait_s(args, lockstep) == cli.VIEWER_WAIT_LOCKSTEP_S
    assert cli._viewer_wait_s(args, realtime) == 0.0
    assert cli._viewer_wait_s(argparse.Namespace(foxglove_wait=0.0), lockstep) == 0.0
