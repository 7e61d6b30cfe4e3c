"""The whole loop in one process: acceptance numbers, every output path, determinism."""

from __future__ import annotations

from typing import Any

import pytest

from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec
from sitl_plant.scenario import load_scenario

AXES = ("roll", "pitch", "yaw")


def run(scenario: str = "paper-nominal", **kw: Any) -> Any:
    return run_inprocess(RunSpec(load_scenario(scenario), **kw))


def test_paper_nominal_meets_the_acceptance_numbers() -> None:
    m = run().metrics
    assert m["steps"] == 5001 and m["duration_s"] == pytest.approx(5.0)
    for name, step in zip(AXES, (-10.0, 10.0, 45.0), strict=True):
        a = m["axes"][name]
        assert a["step_deg"] == pytest.approx(step)
        assert a["settling_time_s"] is not None and a["settling_time_s"] <= 2.0
        assert a["overshoot_pct"] <= 5.0
        assert a["steady_state_error_deg"] <= 0.1


@pytest.mark.parametrize("output", ["torque", "motors", "attitude-target"])
@pytest.mark.parametrize("controller", ["aqcsm", "smc-bl", "pid"])
def test_every_output_path_closes_the_loop(output: str, controller: str) -> None:
    m = run(controller=controller, output=output).metrics
    assert m["output"] == output
    for name in AXES:
        # every controller brings every axis near its reference by the end of the run
        assert m["axes"][name]["steady_state_error_deg"] < 1.0, (controller, output, name)


def test_lockstep_is_deterministic() -> None:
    a = run(controller="aqcsm", output="motors")
    b = run(controller="aqcsm", output="motors")
    assert a.session.trace.angle_rad == b.session.trace.angle_rad
    assert a.session.trace.torque_nm == b.session.trace.torque_nm
    assert a.vehicle.state == b.vehicle.state


def test_disturbance_and_parametric_scenarios_are_flown() -> None:
    for scenario in ("paper-disturbance", "paper-parametric"):
        m = run(scenario).metrics
        for name in AXES:
            assert m["axes"][name]["settling_time_s"] <= 2.5, (scenario, name)
            assert m["axes"][name]["steady_state_error_deg"] <= 0.2, (scenario, name)
