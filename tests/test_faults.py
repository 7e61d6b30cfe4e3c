"""The fault injector without sockets, its configuration, and the loops that use it."""

from __future__ import annotations

import itertools
import random
import textwrap
from pathlib import Path

import pytest

from mavctl.link.faults import (
    TO_BRIDGE,
    TO_VEHICLE,
    DirectionFaults,
    FaultConfigError,
    FaultInjector,
    LinkFaults,
    link_faults_from_table,
)
from mavctl.run.loop import run_inprocess
from mavctl.run.netloop import run_simulated
from mavctl.run.runner import RunSpec
from sitl_plant.scenario import ScenarioError, load_scenario

N = 20_000


def inject(
    faults: DirectionFaults, n: int = N, seed: int = 1
) -> tuple[FaultInjector, list[list[tuple[float, bytes]]]]:
    inj = FaultInjector(faults, random.Random(seed))
    out: list[list[tuple[float, bytes]]] = []
    for k in range(n):
        out.append(inj.push(k.to_bytes(4, "little"), k * 1e-3))
    return inj, out


def test_no_faults_delivers_everything_at_once_unchanged() -> None:
    _, out = inject(DirectionFaults(), 1000)
    assert all(o == [(k * 1e-3, k.to_bytes(4, "little"))] for k, o in enumerate(out))
    assert not DirectionFaults().active and not LinkFaults().active


def test_independent_loss_rate_is_as_asked() -> None:
    inj, out = inject(DirectionFaults(loss=0.1))
    lost = sum(1 for o in out if not o)
    assert lost == inj.stats.lost_random
    assert 0.09 < lost / N < 0.11  # binomial sd 0.002: 5 sd either side


def test_burst_loss_clusters() -> None:
    # Gilbert–Elliott with mean burst 1/exit = 10 datagrams, stationary bad share
    # enter / (enter + exit) = 0.01 / 0.11 ~ 9 %
    inj, out = inject(DirectionFaults(burst_enter=0.01, burst_exit=0.1))
    lost = [not o for o in out]
    runs, cur = [], 0
    for x in lost:
        if x:
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    assert 0.05 < sum(lost) / N < 0.14
    assert sum(runs) / len(runs) > 5  # independent loss at this rate would give ~1.1
    assert inj.stats.bursts == len(runs) or abs(inj.stats.bursts - len(runs)) <= 1


def test_delay_and_jitter_bounds_and_reordering() -> None:
    _, out = inject(DirectionFaults(delay_ms=10.0, jitter_ms=5.0), 5000)
    lat = [o[0][0] - k * 1e-3 for k, o in enumerate(out)]
    assert min(lat) >= 0.010 - 1e-12 and max(lat) <= 0.015 + 1e-12
    arrivals = [o[0][0] for o in out]
    assert any(b < a for a, b in itertools.pairwise(arrivals))  # reordered


def test_duplication_and_explicit_reorder_and_corruption() -> None:
    inj, out = inject(DirectionFaults(duplicate=0.05, reorder=0.05, corrupt=0.05))
    assert sum(len(o) == 2 for o in out) == inj.stats.duplicated
    assert 0.04 < inj.stats.duplicated / N < 0.06
    changed = sum(
        1 for k, o in enumerate(out) for _, data in o[:1] if data != k.to_bytes(4, "little")
    )
    assert 0 < changed <= inj.stats.corrupted  # a replaced byte may equal the old one
    assert inj.stats.reordered > 0


def test_outage_windows_drop_everything_inside_only() -> None:
    inj, out = inject(DirectionFaults(outages=((2.0, 4.0),)), 6000)
    for k, o in enumerate(out):
        assert (not o) == (2.0 <= k * 1e-3 < 4.0)
    assert inj.stats.lost_outage == 2000


def test_same_seed_same_faults_and_directions_differ() -> None:
    f = LinkFaults.both(DirectionFaults(loss=0.2, jitter_ms=3.0), seed=5)
    a = [f.injector(TO_VEHICLE).push(b"x", 0.0) for _ in range(1)]
    b = [f.injector(TO_VEHICLE).push(b"x", 0.0) for _ in range(1)]
    assert a == b
    va, vb = f.injector(TO_VEHICLE), f.injector(TO_BRIDGE)
    assert [va.push(b"x", 0.0) for _ in range(200)] != [vb.push(b"x", 0.0) for _ in range(200)]


def test_bad_values_are_refused() -> None:
    with pytest.raises(FaultConfigError):
        DirectionFaults(loss=1.5)
    with pytest.raises(FaultConfigError):
        DirectionFaults(jitter_ms=-1.0)
    with pytest.raises(FaultConfigError):
        DirectionFaults(outages=((3.0, 1.0),))
    with pytest.raises(FaultConfigError):
        link_faults_from_table({"los": 0.1})


def test_link_table_per_direction(tmp_path: Path) -> None:
    f = link_faults_from_table(
        {"loss": 0.1, "seed": 3, "to_bridge": {"jitter_ms": 5.0, "outage": [[1.0, 2.0]]}}
    )
    assert f.to_vehicle == DirectionFaults(loss=0.1)
    assert f.to_bridge == DirectionFaults(loss=0.1, jitter_ms=5.0, outages=((1.0, 2.0),))
    assert f.seed == 3
    path = tmp_path / "s.toml"
    path.write_text(
        textwrap.dedent(
            """
            duration_s = 1.0
            [link]
            loss = 0.05
            [link.to_vehicle]
            duplicate = 0.01
            """
        )
    )
    sc = load_scenario(str(path))
    assert sc.link.to_vehicle == DirectionFaults(loss=0.05, duplicate=0.01)
    path.write_text("duration_s = 1.0\n[link]\nloss = 2.0\n")
    with pytest.raises(ScenarioError, match="probability"):
        load_scenario(str(path))


# ---------------------------------------------------------------------------------------
# The simulated network loop


def spec(timing: str = "lockstep", controller: str = "aqcsm", **kw: object) -> RunSpec:
    return RunSpec(load_scenario("paper-nominal"), controller=controller, timing=timing, **kw)  # type: ignore[arg-type]


def test_faults_off_simulated_loop_is_bit_identical_to_the_plain_loop() -> None:
    plain = run_inprocess(spec())
    sim = run_simulated(spec(), LinkFaults())
    assert sim.session.trace.torque_nm == plain.session.trace.torque_nm
    assert sim.session.trace.angle_rad == plain.session.trace.angle_rad
    assert tuple(sim.vehicle.state) == tuple(plain.vehicle.state)


def test_lockstep_with_5_percent_loss_completes_with_retransmissions_same_trajectory() -> None:
    plain = run_inprocess(spec())
    lossy = run_simulated(spec(), LinkFaults.both(DirectionFaults(loss=0.05), seed=2))
    assert lossy.session.done and lossy.metrics["steps"] == plain.metrics["steps"]
    resends = lossy.vehicle.link.telemetry_resends
    assert resends > 100  # ~5 % of 5000 samples lost one way or the other
    assert lossy.session.stats.commands_resent > 0
    lost = sum(lossy.faults[d]["lost_random"] for d in (TO_VEHICLE, TO_BRIDGE))
    assert resends >= lossy.faults[TO_BRIDGE]["lost_random"] - 10 and lost > 0
    # lockstep waits for every answer: a lossy link changes the timing, not the flight
    assert lossy.session.trace.torque_nm == plain.session.trace.torque_nm


def test_scenario_link_table_routes_the_in_process_loop_through_the_faults(
    tmp_path: Path,
) -> None:
    path = tmp_path / "lossy.toml"
    path.write_text(
        "duration_s = 0.5\n[[reference]]\ntime_s = 0.1\nroll_deg = 5.0\n"
        "[link]\nloss = 0.05\nseed = 1\n"
    )
    r = run_inprocess(RunSpec(load_scenario(str(path))))
    assert r.vehicle.link.telemetry_resends > 0 and r.session.done
