"""What the UDP adapters may leave out on the per-step path without changing a flight.

The bridge's adapter skips the queue probe (two system calls per datagram) when the
session does not use its figures (``uses_queue_measure``); the plant's adapter joins a
step's frames into one datagram (``pack_datagrams``). Both are held here to the behaviour
they replace. No sockets: the two endpoints exchange their datagrams in this process.
"""

from __future__ import annotations

import dataclasses
import random

import pytest

from mavctl.run.bridge import uses_queue_measure
from mavctl.run.loop import make_vehicle
from mavctl.run.runner import RunSpec, make_session
from sitl_plant.scenario import load_scenario
from sitl_plant.server import MAX_DATAGRAM, pack_datagrams

TRACE_COLUMNS = ("time_s", "angle_rad", "rate_rad_s", "ref_rad", "torque_nm", "sigma")


def _fly(spec: RunSpec, queue: random.Random | None) -> tuple[list[list[bytes]], dict[str, object]]:
    """Fly ``spec`` in lockstep, one datagram per step as over UDP; with ``queue``, every
    datagram is handed over with a drawn queue wait and backlog flag."""
    session = make_session(spec)
    vehicle = make_vehicle(spec)
    answers: list[list[bytes]] = []
    to_vehicle = session.start(0.0)
    to_bridge = vehicle.greet()
    for _ in range(20 * round(spec.scenario.duration_s * spec.control_rate_hz)):
        if session.done:
            break
        for d in to_vehicle:
            to_bridge.extend(vehicle.on_datagram(d, 0.0))
        to_vehicle = []
        if vehicle.lockstep_ready:
            to_bridge.extend(vehicle.step_lockstep())
        if not to_bridge:
            to_vehicle = session.handle_timer(session.next_timer())
            continue
        for d in pack_datagrams(to_bridge):
            if queue is None:
                out = session.on_datagram(d, 0.0)
            else:
                out = session.on_datagram(d, 0.0, queue.uniform(0.0, 0.2), queue.random() < 0.5)
            answers.append(out)
            to_vehicle.extend(out)
        to_bridge = []
    assert session.done
    trace = session.trace
    record: dict[str, object] = {name: list(getattr(trace, name)) for name in TRACE_COLUMNS}
    record["stats"] = dataclasses.asdict(session.stats)
    record["health"] = dataclasses.asdict(session.health)
    return answers, record


def _short(**kw: object) -> RunSpec:
    scenario = dataclasses.replace(load_scenario("paper-nominal"), duration_s=0.4)
    return RunSpec(scenario=scenario, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("output", ["torque", "motors", "attitude-target"])
def test_a_lockstep_session_ignores_the_queue_figures_the_adapter_skips(output: str) -> None:
    spec = _short(output=output)
    assert not uses_queue_measure(make_session(spec))
    plain = _fly(spec, None)
    probed = _fly(spec, random.Random(7))
    assert len(plain[0]) > 300
    assert probed == plain


def test_realtime_and_predicting_sessions_are_probed() -> None:
    assert uses_queue_measure(make_session(_short(timing="realtime")))
    assert uses_queue_measure(make_session(_short(timing="realtime", latency_compensation="on")))
    assert not uses_queue_measure(make_session(_short(latency_compensation="off")))


def _pack_reference(frames: list[bytes]) -> list[bytes]:
    """The general packing loop, for comparison."""
    out: list[bytes] = []
    cur: list[bytes] = []
    size = 0
    for f in frames:
        if cur and size + len(f) > MAX_DATAGRAM:
            out.append(b"".join(cur))
            cur, size = [], 0
        cur.append(f)
        size += len(f)
    if cur:
        out.append(b"".join(cur))
    return out


def test_packing_a_step_equals_the_general_loop() -> None:
    rng = random.Random(3)
    cases: list[list[bytes]] = [
        [bytes(40), bytes(74)],  # a step's ATTITUDE + HIGHRES_IMU
        [bytes(MAX_DATAGRAM)],
        [bytes(MAX_DATAGRAM + 1)],  # larger than a datagram: alone, as it is
        [bytes(MAX_DATAGRAM - 10), bytes(10)],  # exactly full
        [bytes(MAX_DATAGRAM - 10), bytes(11)],  # one byte over: two datagrams
        [bytes(MAX_DATAGRAM + 5), bytes(3)],
    ]
    for _ in range(200):
        n = rng.randint(1, 12)
        cases.append([rng.randbytes(rng.randint(1, 400)) for _ in range(n)])
    for frames in cases:
        assert pack_datagrams(frames) == _pack_reference(frames)
