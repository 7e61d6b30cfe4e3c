"""A starved or stalled process, on the simulated clock (deterministic, load-independent).

``mavctl.run.netloop.Processes`` makes the bridge's computation time per sample and a paused
process (bridge or plant, 3 s) parameters of the simulation. What must hold: a slow bridge
degrades in the documented way (docs/link.md, "When the bridge falls behind") and the
vehicle stays upright; a 3 s stall of either process ends degraded or failed, never ok;
latency compensation on a starved bridge is never worse than without it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavctl.link.faults import LinkFaults
from mavctl.run.netloop import NetLoopResult, Processes, run_simulated
from mavctl.run.runner import RunSpec
from sitl_plant.scenario import load_scenario

SLOW = Processes(bridge_compute_s=0.003, bridge_other_s=0.0003)  # 3 ms a sample at 1 kHz


def fly(processes: Processes, compensation: str = "auto") -> NetLoopResult:
    spec = RunSpec(
        load_scenario("paper-nominal"), timing="realtime", latency_compensation=compensation
    )
    return run_simulated(spec, LinkFaults(), processes=processes)


def max_tilt_deg(r: NetLoopResult) -> float:
    return max(math.degrees(max(abs(a[0]), abs(a[1]))) for a in r.session.trace.angle_rad)


def kinds(r: NetLoopResult) -> list[str]:
    return [str(e["kind"]) for e in r.metrics["health"]["events"]]


def test_no_cost_and_no_stall_is_the_plain_simulation() -> None:
    spec = RunSpec(load_scenario("paper-nominal"), timing="realtime")
    plain = run_simulated(spec, LinkFaults())
    modelled = run_simulated(spec, LinkFaults(), processes=Processes())
    assert modelled.session.trace.angle_rad == plain.session.trace.angle_rad
    assert plain.metrics["judgement"]["verdict"] == "ok"
    assert plain.metrics["health"]["behind_s"] == 0.0


@pytest.mark.parametrize("sees_queue", [True, False])
def test_a_slow_bridge_degrades_and_the_vehicle_stays_upright(sees_queue: bool) -> None:
    """3 ms per sample at 1 kHz: behind, prediction suspended, the rate halved until the
    bridge keeps up (granted by the vehicle's ACK), judged degraded. Also when the adapter
    cannot measure its queue (sample ages show the backlog)."""
    procs = Processes(bridge_compute_s=0.003, bridge_other_s=0.0003, bridge_sees_queue=sees_queue)
    r = fly(procs)
    health = r.metrics["health"]
    assert r.metrics["judgement"]["verdict"] == "degraded", r.metrics["judgement"]
    assert max_tilt_deg(r) < 30.0
    assert health["behind_s"] > 0.0 and health["prediction_suspended_s"] > 0.0
    assert health["granted_rate_hz"] < health["requested_rate_hz"] == 1000.0
    # the vehicle streamed at the granted rate by the end of the flight (its own period is
    # reset to the default once it is disarmed, so it is read from the samples)
    tail = np.diff(np.asarray(r.session.trace.time_s[-200:], dtype=float))
    assert float(np.median(tail)) == pytest.approx(1.0 / health["granted_rate_hz"], rel=0.01)
    assert {"behind", "prediction-suspended", "rate-requested", "rate-granted"} <= set(kinds(r))
    assert any(e.startswith("bridge behind") for e in r.session.stats.events)  # stderr


@pytest.mark.parametrize(
    "stall", [Processes(bridge_stall=(1.0, 3.0)), Processes(plant_stall=(1.0, 3.0))]
)
def test_a_3_s_stall_of_either_process_is_never_ok(stall: Processes) -> None:
    r = fly(stall)
    verdict = r.metrics["judgement"]["verdict"]
    health = r.metrics["health"]
    assert verdict in ("degraded", "failed"), r.metrics["judgement"]
    assert health["stale_s"] > 2.0 and health["failsafe_s"] > 2.0
    assert max_tilt_deg(r) < 30.0
    # the vehicle levelled itself over the gap instead of flying the last command for 3 s
    assert max(abs(w) for rate in r.session.trace.rate_rad_s for w in rate) < 5.0
    if stall.bridge_stall is not None:
        # the resumed bridge dropped its queue of old samples instead of answering them
        assert health["dropped_stale_samples"] > 100
    else:
        assert r.vehicle.link.gap_substeps >= 250  # the 3 s gap in 10 ms steps


def test_compensation_on_a_starved_bridge_is_not_worse_than_off() -> None:
    on, off = fly(SLOW, "on"), fly(SLOW, "off")

    def worst_hold_deg(r: NetLoopResult) -> float:
        axes = r.metrics["judgement"]["envelope"]["axes"]
        return max(float(axes[a]["hold_deviation_deg"]) for a in ("roll", "pitch", "yaw"))

    assert on.session.predictor is not None and off.session.predictor is None
    assert worst_hold_deg(on) <= worst_hold_deg(off) + 0.1
    assert max_tilt_deg(on) <= max_tilt_deg(off) + 0.1
    assert on.metrics["judgement"]["verdict"] != "failed"
