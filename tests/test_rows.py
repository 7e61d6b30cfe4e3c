"""A long run's metrics and verdict by windows of rows (mavctl.rows, judge_rows,
metrics.axis_metrics_rows, runner.analyse_trace): the same as over the whole arrays, in
memory that does not grow with the run's length."""

from __future__ import annotations

import dataclasses
import math
import tracemalloc
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavctl.judge import judge_arrays, judge_rows
from mavctl.metrics import axis_metrics_rows
from mavctl.rows import ArrayRows, spans, unwrap_rows
from mavctl.run.control_loop import Trace
from mavctl.run.loop import run_inprocess
from mavctl.run.runner import (
    RunSpec,
    TraceRows,
    _steps,
    analyse_trace,
    axes_metrics,
    disturbed_mask,
    trace_arrays,
)
from mavctl.trace import Spill
from sitl_plant.scenario import load_scenario

# integrals summed window by window round differently from one sum over the whole
INTEGRALS = {"iae_rad_s", "ise_rad2_s", "itae_rad_s2", "control_energy_nm2_s", "chattering_nm_s"}


def test_spans_cover_every_row_once() -> None:
    for n, w in [(0, 5), (1, 5), (10, 3), (10, 10), (10, 100), (7, 1)]:
        rows = [r for a, b in spans(n, w) for r in range(a, b)]
        assert rows == list(range(n))
        assert all(b - a <= w for a, b in spans(n, w))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(min_value=-20.0, max_value=20.0, allow_nan=False), min_size=1, max_size=60),
    st.integers(min_value=1, max_value=70),
    st.booleans(),
)
def test_unwrap_by_windows_is_numpys_bit_for_bit(
    values: list[float], window: int, steps: bool
) -> None:
    p = np.asarray(values)
    if steps:  # a piecewise-constant reference with wraps, as the scenarios give
        p = np.repeat(np.mod(p + math.pi, 2 * math.pi) - math.pi, 3)
    got = unwrap_rows(lambda a, b: p[a:b], p.size, window)
    assert got.tobytes() == np.unwrap(p).tobytes()


def _run(name: str, controller: str = "aqcsm", **changes: Any) -> tuple[RunSpec, Trace]:
    scenario = load_scenario(name)
    if changes:
        scenario = dataclasses.replace(scenario, **changes)
    spec = RunSpec(scenario, controller=controller)
    return spec, run_inprocess(spec).session.trace


@pytest.fixture(scope="module")
def disturbed_run() -> tuple[RunSpec, Trace]:
    # a disturbance from t = 0, steps on every axis (the yaw one wraps nothing; the
    # judge's band, hold and disturbance masks all have work to do)
    return _run("paper-disturbance", duration_s=4.0)


@pytest.mark.parametrize("window", [1, 7, 250, 4096, 10**9])
def test_the_verdict_by_windows_is_the_whole_arrays_verdict(
    disturbed_run: tuple[RunSpec, Trace], window: int
) -> None:
    spec, trace = disturbed_run
    arr = trace_arrays(trace)
    whole = judge_arrays(
        arr,
        disturbed=disturbed_mask(spec, arr["time_s"]),
        thresholds=spec.scenario.judge_thresholds(),
    )
    rows = judge_rows(
        TraceRows(trace, spec.scenario), thresholds=spec.scenario.judge_thresholds(), window=window
    )
    assert repr(rows.as_dict()) == repr(whole.as_dict())
    assert whole.envelope["axes"]["roll"]["disturbance_deviation_deg"] is not None


def test_the_verdict_of_a_diverged_flight_by_windows() -> None:
    t = np.linspace(0.0, 4.0, 4001)
    ref = np.zeros((t.size, 3))
    ref[t >= 0.5, 0] = math.radians(10.0)
    ang = np.zeros((t.size, 3))
    ang[:, 0] = np.where(t < 1.0, 0.0, (t - 1.0) ** 3)  # rolls over, then past 90 deg
    ang[3500:, 1] = np.nan  # and stops being finite
    rate = np.gradient(ang, t, axis=0)
    arrays = {"time_s": t, "ref_rad": ref, "angle_rad": ang, "rate_rad_s": rate}
    whole = judge_arrays(arrays)
    assert whole.verdict == "failed"
    for window in (1, 33, 1000):
        src = ArrayRows(t, {"ref_rad": ref, "angle_rad": ang, "rate_rad_s": rate})
        assert repr(judge_rows(src, window=window).as_dict()) == repr(whole.as_dict())


@pytest.mark.parametrize("window", [3, 511, 5000])
def test_metrics_by_windows_are_the_whole_arrays_metrics(
    disturbed_run: tuple[RunSpec, Trace], window: int
) -> None:
    spec, trace = disturbed_run
    whole_axes, whole_j = analyse_trace(spec, trace)
    axes, judgement = analyse_trace(spec, trace, whole_rows=0, window=window)
    assert judgement.as_dict() == whole_j.as_dict()
    assert set(axes) == set(whole_axes) == {"roll", "pitch", "yaw"}
    for name, got in axes.items():
        want = whole_axes[name]
        assert set(got) == set(want)
        for key, value in want.items():
            if key in INTEGRALS:
                assert got[key] == pytest.approx(value, rel=1e-12, abs=1e-300), (name, key)
            else:
                assert got[key] == value, (name, key)  # exact: maxima, crossings, counts


def test_metrics_by_windows_of_a_pid_run_without_sigma_values() -> None:
    spec, trace = _run("paper-nominal", controller="pid", duration_s=3.0)
    src = TraceRows(trace, spec.scenario)
    arr = trace_arrays(trace)
    whole = axes_metrics(spec.scenario, arr)
    for i, (name, (step_time, step_rad)) in enumerate(
        zip(("roll", "pitch", "yaw"), _steps(spec.scenario), strict=True)
    ):
        got = axis_metrics_rows(src, i, step_time_s=step_time, step_rad=step_rad, window=100)
        for key, value in whole[name].items():
            if key in INTEGRALS:
                assert got[key] == pytest.approx(value, rel=1e-12), (name, key)
            else:
                assert got[key] == value, (name, key)


def _long_trace(rows: int) -> tuple[RunSpec, Trace]:
    """A spilled trace of ``rows`` 1-kHz rows: a 10 deg roll step every 20 s, tracked with
    a first-order lag (what a long soak leaves behind, without flying it)."""
    spill = Spill()
    trace = Trace()
    for col in trace.columns():
        col.spill = spill
    ref = 0.0
    ang = 0.0
    step = math.radians(10.0)
    for k in range(rows):
        t = k * 1e-3
        ref = step if (t // 20.0) % 2 == 1 else 0.0
        ang += (ref - ang) * 0.01
        trace.time_s.append(t)
        trace.angle_rad.append((ang, 0.0, 0.0))
        trace.rate_rad_s.append(((ref - ang) * 10.0, 0.0, 0.0))
        trace.ref_rad.append((ref, 0.0, 0.0))
        trace.torque_nm.append(((ref - ang) * 0.5, 0.0, 0.0))
        trace.sigma.append((ref - ang, 0.0, 0.0))
        trace.sigma_dot.append((0.0, 0.0, 0.0))
        trace.alpha.append((1.0, 1.0, 1.0))
        trace.saturated.append((False, False, False))
        trace.latency_s.append(0.001)
        trace.wall_s.append(t)
    scenario = dataclasses.replace(load_scenario("paper-nominal"), duration_s=rows * 1e-3)
    return RunSpec(scenario), trace


def _peak_bytes(fn: Any) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_a_long_trace_is_analysed_in_memory_that_does_not_grow_with_it() -> None:
    """The windowed analysis of 300,000 rows takes a few whole columns of one axis (the
    time, the unwrapped reference: 2.4 MB each) where the arrays of the whole trace take
    about 55 MB; doubling the rows doubles only those few columns."""
    spec, trace = _long_trace(300_000)
    whole = _peak_bytes(lambda: analyse_trace(spec, trace, whole_rows=10**9))
    windowed = _peak_bytes(lambda: analyse_trace(spec, trace, whole_rows=0))
    column = 300_000 * 8
    assert whole > 20 * column  # the arrays of the whole trace
    assert windowed < 8 * column + 24 * 65536 * 8  # a few columns and a window's work
    axes_w, j_w = analyse_trace(spec, trace, whole_rows=0)
    axes, j = analyse_trace(spec, trace, whole_rows=10**9)
    assert j_w.as_dict() == j.as_dict()
    assert axes_w["roll"]["settling_time_s"] == axes["roll"]["settling_time_s"]
