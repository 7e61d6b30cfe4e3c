"""The closed loop through a faulty link (simulated clock): outages, resume, saturation."""

from __future__ import annotations

import asyncio
import json
import math
import random
import subprocess
import sys
from pathlib import Path

import pytest

from mavctl.control.aqcsm import AqcsmController
from mavctl.control.base import (
    Command,
    Controller,
    ControllerContext,
    Diagnostics,
    Measurement,
    Reference,
    TraceRow,
)
from mavctl.control.pid import PidController
from mavctl.link.faults import TO_BRIDGE, TO_VEHICLE, DirectionFaults, LinkFaults
from mavctl.run.loop import run_inprocess
from mavctl.run.netloop import NetLoopResult, run_simulated
from mavctl.run.runner import RunSpec, make_session
from mavctl.run.sitl import run_sitl
from sitl_plant.scenario import load_scenario

OUTAGE = (1.5, 3.5)  # link time = vehicle time; the vehicle arms within a few ms of 0


def outage_run(controller: str) -> NetLoopResult:
    faults = LinkFaults(to_bridge=DirectionFaults(outages=(OUTAGE,)))
    spec = RunSpec(load_scenario("paper-nominal"), controller=controller, timing="realtime")
    return run_simulated(spec, faults)


@pytest.mark.parametrize("controller", ["aqcsm", "pid"])
def test_two_second_telemetry_outage_stops_levels_and_resumes_without_a_kick(
    controller: str,
) -> None:
    r = outage_run(controller)
    s, v = r.session, r.vehicle
    st = s.stats
    # the bridge noticed, stopped, said so, and resumed once
    assert st.stale_events == 1 and st.resumes == 1
    assert any("commanding stopped" in e for e in st.events)
    assert any("control resumed" in e for e in st.events)
    assert 1.9 < st.longest_gap_s < 2.1
    # the plant noticed (its failsafe), levelled itself, and said so when setpoints came back
    assert v.stats.failsafe_events == 1
    assert 1.0 < v.link.failsafe_seconds < 2.0  # from 0.5 s after the last command
    assert "setpoints back: failsafe cleared" in st.statustexts
    t = s.trace.time_s
    first_after = next(i for i, ts in enumerate(t) if ts > OUTAGE[1] - 0.1)
    assert t[first_after] - t[first_after - 1] > 1.9  # no sample inside the outage
    roll, pitch, _ = s.trace.angle_rad[first_after]
    assert abs(math.degrees(roll)) < 0.5 and abs(math.degrees(pitch)) < 0.5  # levelled
    # no torque kick: the first command after the gap is within the pre-outage peak
    for axis in range(3):
        peak = max(abs(tq[axis]) for tq in s.trace.torque_nm[:first_after])
        assert abs(s.trace.torque_nm[first_after][axis]) <= peak
    # and control goes on: every sample after the outage was answered
    assert st.commands_sent == st.samples and t[-1] >= 4.99


class _NoResume:
    """The controller as it is, with ``resume`` doing nothing: the resume rule off."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.name = inner.name
        self.smooth_torque = inner.smooth_torque

    def reset(self) -> None:
        self.inner.reset()

    def resume(self) -> None:
        pass

    def update(self, now_s: float, measurement: Measurement, reference: Reference) -> Command:
        return self.inner.update(now_s, measurement, reference)

    def trace_row(self) -> TraceRow:
        return self.inner.trace_row()

    @property
    def diagnostics(self) -> Diagnostics:
        return self.inner.diagnostics


@pytest.mark.parametrize("step_bound", [True, False])
def test_without_the_resume_rule_the_integral_law_would_kick(step_bound: bool) -> None:
    """The check above can fail: the same outage with the resume rule switched off *and*
    AQCSM's integration-step bound (decision 10) switched off makes the integral law
    integrate U̇ over the whole gap, a torque step above the peak. Either one alone
    prevents it."""
    faults = LinkFaults(to_bridge=DirectionFaults(outages=(OUTAGE,)))
    options = {} if step_bound else {"max_step_periods": math.inf}
    spec = RunSpec(load_scenario("paper-nominal"), timing="realtime", controller_options=options)
    session = make_session(spec)
    session.control.controller = _NoResume(session.control.controller)
    r = run_simulated(spec, faults, session=session)
    t = r.session.trace.time_s
    first_after = next(i for i, ts in enumerate(t) if ts > OUTAGE[1] - 0.1)
    tq = r.session.trace.torque_nm
    kicks = [abs(tq[first_after][a]) > max(abs(x[a]) for x in tq[:first_after]) for a in range(3)]
    assert any(kicks) != step_bound


# ---------------------------------------------------------------------------------------
# Saturation never winds an integrator up; adaptive gains stay within bounds


def test_aqcsm_integral_does_not_wind_up_at_the_torque_limit() -> None:
    ctx = ControllerContext(torque_limit_nm=(0.5, 0.5, 0.5))
    c = AqcsmController(ctx)
    ref = Reference(0.5, 0.0, 0.0)
    k = 0
    for k in range(3000):  # 3 s of a large error: U pinned at +limit
        tq = c.update(k * 1e-3, Measurement(k * 1e-3, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0)), ref)
        assert abs(tq.torque_frd_nm[0]) <= 0.5
    assert tq.torque_frd_nm[0] == 0.5 and c.diagnostics.roll.saturated
    # the error reverses: U leaves the limit on the very next samples (nothing stored beyond)
    t = (k + 1) * 1e-3
    after = [
        c.update(t + j * 1e-3, Measurement(t + j * 1e-3, 1.0, 0.0, 0.0, (0.0, 0.0, 0.0)), ref)
        for j in range(20)
    ]
    assert after[-1].torque_frd_nm[0] < 0.5
    assert after[-1].torque_frd_nm[0] < after[0].torque_frd_nm[0]


def test_pid_integrator_never_grows_while_saturated() -> None:
    ctx = ControllerContext(
        torque_limit_nm=(0.05, 0.05, 0.05), normalised_full_scale_nm=(0.05, 0.05, 0.05)
    )
    c = PidController(ctx)
    ref = Reference(0.8, 0.0, 0.0)
    imax = c.gains.rate_roll.imax
    prev_integ, prev_sat, saturated_steps = 0.0, False, 0
    for k in range(3000):  # spinning the wrong way: the rate loop output pinned at +1
        c.update(k * 1e-3, Measurement(k * 1e-3, 0.0, 0.0, 0.0, (-3.0, 0.0, 0.0)), ref)
        integ = c.integrators[0]
        assert abs(integ) <= imax + 1e-12
        if prev_sat:  # saturated at the previous step: the integrator may only shrink
            assert abs(integ) <= abs(prev_integ) + 1e-12
        prev_integ, prev_sat = integ, c.diagnostics.roll.saturated
        saturated_steps += prev_sat
    assert saturated_steps > 1000 and prev_integ > 0.0  # it did integrate while not pinned


def test_adaptive_gains_stay_within_bounds_under_hostile_samples() -> None:
    c = AqcsmController(ControllerContext())
    lo, hi = c.params.alpha_min, c.params.alpha_max
    rng = random.Random(3)
    t = 0.0
    for _ in range(20_000):
        t += rng.choice((1e-3, 1e-3, 5e-4, 0.05, 2.0))
        m = Measurement(
            t,
            rng.uniform(-math.pi, math.pi),
            rng.uniform(-1.5, 1.5),
            rng.uniform(-math.pi, math.pi),
            (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-50, 50)),
        )
        tq = c.update(t, m, Reference(rng.uniform(-1, 1), 0.0, 0.0)).torque_frd_nm
        assert all(lo[i] <= c.alpha[i] <= hi[i] for i in range(3))
        assert all(abs(tq[i]) <= 5.0 for i in range(3))


def test_simulated_realtime_runs_are_deterministic() -> None:
    f = LinkFaults.both(DirectionFaults(loss=0.1, jitter_ms=5.0, duplicate=0.01), seed=4)
    spec = RunSpec(load_scenario("paper-nominal"), timing="realtime")
    a, b = run_simulated(spec, f), run_simulated(spec, f)
    assert a.session.trace.torque_nm == b.session.trace.torque_nm
    assert a.faults == b.faults and a.faults[TO_BRIDGE]["lost_random"] > 0


# ---------------------------------------------------------------------------------------
# Over real UDP (plant in a child process); short runs

SHORT = """
name = "short"
description = "one second, one roll step"
duration_s = 1.0
[[reference]]
time_s = 0.2
roll_deg = 5.0
"""


@pytest.mark.udp
def test_udp_lockstep_with_loss_both_ways_resends_and_flies_the_same(tmp_path: Path) -> None:
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    spec = RunSpec(load_scenario(str(path)))
    faults = LinkFaults.both(DirectionFaults(loss=0.05), seed=3)
    session = make_session(spec)
    udp = asyncio.run(
        run_sitl(
            spec,
            session=session,
            timeout_s=120.0,
            plant_args=["--loss", "0.05", "--link-seed", "3"],
            faults=faults.injector(TO_VEHICLE),
        )
    )
    local = run_inprocess(spec)
    assert udp.session.trace.torque_nm == local.session.trace.torque_nm
    assert "telemetry resends 0;" not in udp.plant_stderr  # the plant resent (and says so)
    assert "telemetry resends" in udp.plant_stderr


@pytest.mark.udp
def test_udp_signed_run_from_the_cli_flies_and_the_plant_verifies(tmp_path: Path) -> None:
    key = tmp_path / "link.key"
    key.write_bytes(bytes(range(32)))
    out = tmp_path / "run"
    argv = [
        sys.executable, "-m", "mavctl.cli", "sitl", "--scenario", str(_short(tmp_path)),
        "--no-record", "--json", "--out", str(out), "--signing-key", str(key), "--link-id", "4",
    ]  # fmt: skip
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout)
    signing = record["link"]["robustness"]["signing"]
    assert signing["accepted"] > 1000 and signing["bad_signature"] == 0
    assert record["link"]["decoder"]["signed"] == record["link"]["decoder"]["frames_ok"]
    assert (tmp_path / "link.key.bridge.timestamp").exists()
    assert (tmp_path / "link.key.plant.timestamp").exists()


def _short(tmp_path: Path) -> Path:
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    return path


@pytest.mark.udp
def test_udp_realtime_with_jitter_delivers_every_copy_at_its_deadline_both_ways(
    tmp_path: Path,
) -> None:
    spec = RunSpec(load_scenario(str(_short(tmp_path))), timing="realtime")
    faults = LinkFaults.both(DirectionFaults(loss=0.05, jitter_ms=2.0, duplicate=0.01), seed=2)
    injector = faults.injector(TO_VEHICLE)
    plant_args = ["--loss", "0.05", "--jitter-ms", "2", "--duplicate", "0.01", "--link-seed", "2"]
    udp = asyncio.run(run_sitl(spec, timeout_s=60.0, plant_args=plant_args, faults=injector))
    st = injector.stats
    assert st.lost_random > 0
    # every copy the injector let through left the socket, but those still in flight when
    # the run ended (a few milliseconds of traffic)
    assert 0 <= st.delivered - injector.delivery.sent <= 20
    assert udp.session.stats.commands_sent > 0  # the count depends on the load: bench
    assert "delivered " in udp.plant_stderr and " over 1 ms" in udp.plant_stderr
    assert "periods sent late (caught up)" in udp.plant_stderr
