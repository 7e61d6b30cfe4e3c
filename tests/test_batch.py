"""The batched engine (mavctl.batch) against the scalar in-process loop it stands in for.

Tolerance: 1e-9 rad (and 1e-9 in the other trace columns) over every bundled scenario that
needs no per-message link, every controller; the engine is written to the same order of
floating-point operations, so on machines whose numpy calls the same libm as Python the
traces are in fact bit-identical. The metrics (and so every verdict) must be equal.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from mavctl.batch import simulate_batch
from mavctl.batch.engine import OUTPUTS, BatchUnsupported, fly, supports
from mavctl.campaign import build_sample, judge, load_campaign, run_controller
from mavctl.campaign.execute import run_samples_batched
from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec, trace_arrays
from sitl_plant.scenario import Disturbance, SensorNoise, bundled_scenarios, load_scenario

TOLERANCE = 1e-9
CONTROLLERS = ["aqcsm", "aqcsm-tde", "aqcsm-direct", "smc", "smc-bl", "pid"]
# The roll/pitch step at 0.5 s and its response: every code path of the loop runs (the
# yaw step at 2 s only changes the reference's values). The campaign test flies longer.
DURATION_S = 1.2
CAMPAIGN_DURATION_S = 2.2


def _short(name: str) -> Any:
    return dataclasses.replace(load_scenario(name), duration_s=DURATION_S)


def _lockstep_scenarios() -> dict[str, list[str]]:
    """Bundled scenarios the batch can fly (no link faults; torque or motors output), by
    output. A scenario preferring another output is flown with torque."""
    out: dict[str, list[str]] = {}
    for name in bundled_scenarios():
        sc = load_scenario(name)
        if sc.link.active:
            continue
        output = sc.output if sc.output in OUTPUTS else "torque"
        out.setdefault(output, []).append(name)
    return out


def _assert_same(scalar: Any, flight: Any, v: int) -> None:
    a = trace_arrays(scalar.session.trace)
    n = len(a["time_s"])
    tr = flight.trace
    assert np.array_equal(a["time_s"], tr.time_s[:n])
    for key in ("angle_rad", "rate_rad_s", "ref_rad", "torque_nm", "sigma", "alpha"):
        x, y = a[key], getattr(tr, key)[:n, :, v]
        assert np.array_equal(np.isnan(x), np.isnan(y)), key
        finite = ~np.isnan(x)
        assert np.max(np.abs(x[finite] - y[finite]), initial=0.0) <= TOLERANCE, key
    assert np.array_equal(a["saturated"], tr.saturated[:n, :, v])
    assert flight.metrics[v]["axes"] == scalar.metrics["axes"]
    assert flight.metrics[v]["steps"] == scalar.metrics["steps"]
    assert judge(flight.metrics[v]["axes"]) == judge(scalar.metrics["axes"])
    # the flight judge's verdict, reasons and envelope
    assert flight.metrics[v]["judgement"] == scalar.metrics["judgement"]


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_batch_equals_the_scalar_loop_on_every_bundled_scenario(controller: str) -> None:
    groups = _lockstep_scenarios()
    assert sum(len(v) for v in groups.values()) >= 6
    for output, names in groups.items():
        specs = [RunSpec(_short(n), controller=controller, output=output) for n in names]
        flight = fly(specs)
        assert flight.active.all()
        for v, spec in enumerate(specs):
            _assert_same(run_inprocess(spec), flight, v)


def test_seeded_sensor_noise_is_each_vehicles_own() -> None:
    base = dataclasses.replace(load_scenario("paper-nominal"), duration_s=1.0)
    noisy = [
        dataclasses.replace(
            base, sensors=SensorNoise(1e-3 * (k + 1), 2e-3, (1e-3, 0.0, -1e-3), seed=7 + k)
        )
        for k in range(2)
    ]
    specs = [RunSpec(sc, controller="pid") for sc in [*noisy, base]]
    flight = fly(specs)
    for v, spec in enumerate(specs):
        _assert_same(run_inprocess(spec), flight, v)
    # the same vehicle in another batch draws the same noise
    alone = fly([specs[1]])
    assert np.array_equal(alone.trace.angle_rad[:, :, 0], flight.trace.angle_rad[:, :, 1])


def test_options_per_vehicle_and_a_run_that_leaves_the_batch() -> None:
    base = dataclasses.replace(load_scenario("paper-disturbance"), duration_s=1.0)
    wild = dataclasses.replace(
        base, disturbances=(Disturbance("constant", (60.0, 0.0, 0.0)),)
    )  # far beyond the 5 N·m the controller has: spins up until telemetry is refused
    results = simulate_batch([base, base, wild], "aqcsm", [{}, {"beta": 2.0, "alpha_max": 5.0}, {}])
    assert [r.engine for r in results] == ["batch", "batch", "scalar"]
    for r, opts in zip(results[:2], [{}, {"beta": 2.0, "alpha_max": 5.0}], strict=True):
        want = run_inprocess(RunSpec(base, controller_options=opts)).metrics
        assert r.metrics is not None and r.metrics["axes"] == want["axes"]
    assert results[0].metrics != results[1].metrics
    wild_run = results[2]
    assert wild_run.metrics is not None or wild_run.error is not None


def test_campaign_rows_are_the_message_paths() -> None:
    spec = load_campaign("paper-robustness")
    spec = dataclasses.replace(
        spec, scenario=dataclasses.replace(spec.scenario, duration_s=CAMPAIGN_DURATION_S)
    )
    samples = [build_sample(spec, i) for i in (0, 2)]
    rows, batched = run_samples_batched(spec, samples)
    want = [run_controller(spec, s, c) for s in samples for c in spec.controllers]
    assert rows == want
    assert batched >= 1


def test_what_needs_the_message_path_is_refused() -> None:
    sc = load_scenario("paper-nominal")
    assert supports(RunSpec(sc, timing="realtime")) is not None
    assert supports(RunSpec(sc, output="attitude-target")) is not None
    with pytest.raises(BatchUnsupported):
        fly([RunSpec(sc, output="attitude-target")])
    with pytest.raises(ValueError, match="one of each"):
        simulate_batch([sc, sc], "aqcsm", [{}])
