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
from mavctl.batch.analysis import axes_metrics_batch, judge_batch
from mavctl.batch.engine import OUTPUTS, BatchUnsupported, fly, supports
from mavctl.campaign import build_sample, judge, load_campaign, run_controller
from mavctl.campaign.execute import _blank_row, raised_row, run_samples_batched, run_spec
from mavctl.judge import judge_arrays
from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec, _steps, axes_metrics, trace_arrays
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


def test_a_run_whose_attitude_blows_up_ends_as_its_scalar_run_does() -> None:
    # Sample 59 of paper-robustness: AQCSM spins the vehicle up until the session refuses
    # its telemetry (held on its last command), then the rates overflow float32 (sent as
    # inf, still refused) and the attitude quaternion degenerates in RK4.
    spec = load_campaign("paper-robustness")
    sample = build_sample(spec, 59)
    flight = fly([run_spec(spec, sample, "aqcsm")])
    assert flight.metrics == [None]
    exc = flight.raised[0]
    assert exc is not None
    rows, batched = run_samples_batched(dataclasses.replace(spec, controllers=("aqcsm",)), [sample])
    assert batched == 1
    want = run_controller(spec, sample, "aqcsm")
    assert want["failure"].startswith("diverged: attitude blew up")
    assert rows == [want]
    assert want == raised_row(_blank_row(spec, sample, "aqcsm"), exc)


def test_the_analysis_across_vehicles_is_the_scalar_metrics_and_judge() -> None:
    # Every bundled lockstep scenario (different timelines, steps and thresholds) in one
    # batch, plus edited copies of its traces that reach the judge's other branches: a
    # non-finite sample (judged before it), an inversion, a long saturation, a stricter
    # threshold, a vehicle whose disturbance never acts.
    names = _lockstep_scenarios()["torque"]
    specs = [RunSpec(_short(n), controller="aqcsm") for n in names]
    flight = fly(specs)
    tr = flight.trace
    base = len(specs)
    cols = {
        "angle_rad": tr.angle_rad,
        "ref_rad": tr.ref_rad,
        "rate_rad_s": tr.rate_rad_s,
        "torque_nm": tr.torque_nm,
        "sigma": tr.sigma,
        "alpha": tr.alpha,
        "saturated": tr.saturated,
    }
    arr: dict[str, Any] = {k: np.concatenate([v, v[:, :, :4]], axis=2) for k, v in cols.items()}
    arr["time_s"] = tr.time_s
    arr["angle_rad"][300:, 0, base] = np.nan
    arr["angle_rad"][400:700, 0, base + 1] = 2.0
    arr["saturated"][:, 1, base + 2] = True
    dist = np.concatenate([tr.angle_rad != 0.0, np.zeros_like(tr.angle_rad[:, :, :4], bool)], 2)
    thresholds = [specs[v % base].scenario.judge_thresholds() for v in range(base + 4)]
    thresholds[base + 3] = dataclasses.replace(thresholds[base + 3], deviation_degraded_deg=0.1)
    steps = [tuple(_steps(specs[v % base].scenario)) for v in range(base + 4)]
    verdicts: set[str] = set()
    for key in set(steps):
        sel = [v for v in range(base + 4) if steps[v] == key]
        got_axes = axes_metrics_batch(key, arr, sel)
        got = judge_batch(arr, sel, disturbed=dist, thresholds=[thresholds[v] for v in sel])
        for r, v in enumerate(sel):
            one = {k: (a if k == "time_s" else a[:, :, v]) for k, a in arr.items()}
            # repr: every float to its last bit, and a NaN equal to a NaN
            assert repr(got_axes[r]) == repr(axes_metrics(specs[v % base].scenario, one))
            want = judge_arrays(one, disturbed=dist[:, :, v], thresholds=thresholds[v])
            assert repr(got[r].as_dict()) == repr(want.as_dict())
            verdicts.add(want.verdict)
    assert verdicts == {"ok", "degraded", "failed"}
