"""The flight judge on hand-made trajectories whose verdicts are known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavctl.judge import (
    DEFAULT_THRESHOLDS,
    JudgeConfigError,
    Thresholds,
    judge_flight,
    verdict_line,
    worst,
)
from sitl_plant.scenario import ScenarioError, load_scenario

RATE_HZ = 1000.0
DURATION_S = 5.0
STEP_S = 0.5
STEP_DEG = 10.0
TAU_S = 0.1


def timeline() -> np.ndarray:
    return np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)


def step_reference(t: np.ndarray) -> np.ndarray:
    """A roll step of STEP_DEG at STEP_S; pitch and yaw held at 0."""
    ref = np.zeros((t.size, 3))
    ref[t >= STEP_S, 0] = math.radians(STEP_DEG)
    return ref


def first_order(t: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The attitude of a clean first-order response (time constant TAU_S) to the step."""
    angle = np.zeros_like(ref)
    after = t >= STEP_S
    angle[after, 0] = math.radians(STEP_DEG) * (1.0 - np.exp(-(t[after] - STEP_S) / TAU_S))
    return angle


def test_clean_step_is_ok() -> None:
    t = timeline()
    ref = step_reference(t)
    j = judge_flight(t, ref, first_order(t, ref), rate_rad_s=np.zeros_like(ref))
    assert j.verdict == "ok", j.reasons
    assert j.reasons == []
    roll = j.envelope["axes"]["roll"]
    assert roll["max_deviation_deg"] == pytest.approx(STEP_DEG, rel=1e-3)  # the step itself
    assert roll["max_excursion_deg"] == pytest.approx(0.0, abs=1e-9)
    assert roll["moved_share"] == pytest.approx(1.0, rel=1e-3)
    assert j.envelope["max_tilt_deg"] == pytest.approx(STEP_DEG, rel=1e-3)
    assert verdict_line(j.as_dict()) == "verdict: ok"


def test_excursion_before_the_step_is_not_ok_and_located() -> None:
    t = timeline()
    ref = step_reference(t)
    angle = first_order(t, ref)
    # a disturbance tilts roll by 22 deg before the step (a bump peaking at t = 0.3 s)
    bump = np.radians(22.0) * np.exp(-(((t - 0.3) / 0.08) ** 2))
    angle[:, 0] += bump
    disturbed = np.ones(t.size, dtype=bool)
    j = judge_flight(t, ref, angle, disturbed=disturbed)
    assert j.verdict == "failed"
    roll = j.envelope["axes"]["roll"]
    assert roll["max_excursion_deg"] == pytest.approx(22.0, abs=0.05)
    assert roll["max_excursion_t_s"] == pytest.approx(0.3, abs=2e-3)
    assert roll["disturbance_deviation_deg"] == pytest.approx(22.0, abs=0.05)
    assert any(r.startswith("roll: 22.0 deg from the reference at t = 0.30 s") for r in j.reasons)
    # a smaller excursion between the two limits is degraded, with its own reason
    angle2 = first_order(t, ref)
    angle2[:, 0] += bump * (8.0 / 22.0)
    j2 = judge_flight(t, ref, angle2)
    assert j2.verdict == "degraded"
    assert j2.reasons == ["roll: 8.0 deg from the reference at t = 0.30 s (limit 5)"]


def test_overshoot_beyond_the_new_reference_counts_but_the_way_there_does_not() -> None:
    t = timeline()
    ref = step_reference(t)
    angle = first_order(t, ref)
    # overshoot by 20 deg past the new reference 0.2 s after the step, decaying
    angle[:, 0] += np.radians(20.0) * np.exp(-(((t - 0.7) / 0.05) ** 2))
    j = judge_flight(t, ref, angle)
    assert j.verdict == "failed"
    # at t = 0.7 s the response is 10 (1 - e^-2) deg on its way, plus the 20 deg bump
    expected = 20.0 - STEP_DEG * math.exp(-2.0)
    assert j.envelope["axes"]["roll"]["max_excursion_deg"] == pytest.approx(expected, abs=0.05)


def test_inversion_fails_and_marks_roll_and_pitch() -> None:
    t = timeline()
    ref = np.zeros((t.size, 3))
    angle = np.zeros_like(ref)
    # rolls over: roll grows through 90 deg at t = 2.5 s to 180 deg
    angle[:, 0] = np.radians(np.clip((t - 1.5) * 90.0, 0.0, 180.0))
    j = judge_flight(t, ref, angle)
    assert j.verdict == "failed"
    assert j.envelope["inverted_t_s"] == pytest.approx(2.5, abs=2e-3)
    assert any(r.startswith("inverted") for r in j.reasons)
    assert j.axis_state("pitch") == "inverted"
    assert j.axis_state("roll") in ("inverted", "diverged")
    assert j.envelope["max_tilt_deg"] == pytest.approx(180.0, abs=0.1)


def test_a_vehicle_that_never_moves_fails() -> None:
    t = timeline()
    ref = step_reference(t)
    j = judge_flight(t, ref, np.zeros_like(ref))
    assert j.verdict == "failed"
    assert j.envelope["axes"]["roll"]["moved_share"] == pytest.approx(0.0)
    assert any("roll: did not follow the reference" in r for r in j.reasons)


def test_non_finite_state_is_divergence() -> None:
    t = timeline()
    ref = step_reference(t)
    angle = first_order(t, ref)
    angle[3000:, 1] = np.nan
    j = judge_flight(t, ref, angle)
    assert j.verdict == "failed"
    assert j.envelope["diverged_t_s"] == pytest.approx(t[3000])
    assert j.axis_state("pitch") == "diverged"
    assert j.axis_state("roll") == "ok"  # judged on the samples before


def test_growing_without_bound_is_divergence() -> None:
    t = timeline()
    ref = np.zeros((t.size, 3))
    angle = np.zeros_like(ref)
    angle[:, 2] = 0.02 * np.exp(t)  # yaw runs away: 0.02 rad at 0 s, 170 deg at 5 s
    rate = np.zeros_like(ref)
    rate[:, 2] = 0.02 * np.exp(t)
    j = judge_flight(t, ref, angle, rate_rad_s=rate)
    assert j.verdict == "failed"
    assert j.axis_state("yaw") == "diverged"
    assert any("yaw: diverged" in r for r in j.reasons)
    # a spin past the rate limit is divergence too
    rate[:, 2] = math.radians(2500.0)
    j2 = judge_flight(t, ref, np.zeros_like(ref), rate_rad_s=rate)
    assert j2.axis_state("yaw") == "diverged"


def test_health_stale_and_behind() -> None:
    t = timeline()
    ref = step_reference(t)
    angle = first_order(t, ref)
    assert judge_flight(t, ref, angle, health={}).verdict == "ok"
    stale = judge_flight(t, ref, angle, health={"stale_s": 3.0})
    assert stale.verdict == "failed"
    assert stale.reasons == ["telemetry stale for 3.00 s (limit 1 s)"]
    assert judge_flight(t, ref, angle, health={"stale_s": 0.5}).verdict == "degraded"
    assert judge_flight(t, ref, angle, health={"failsafe_s": 2.0}).verdict == "failed"
    for health in (
        {"behind_s": 0.2},
        {"dropped_stale_samples": 12},
        {"dropped_late_samples": 3},
        {"prediction_suspended_s": 1.0},
        {"requested_rate_hz": 1000.0, "granted_rate_hz": 250.0},
    ):
        j = judge_flight(t, ref, angle, health=health)
        assert j.verdict == "degraded", health
        assert len(j.reasons) == 1


def test_saturation_share_degrades() -> None:
    t = timeline()
    ref = step_reference(t)
    sat = np.zeros((t.size, 3), dtype=bool)
    sat[: int(0.6 * t.size), 2] = True
    j = judge_flight(t, ref, first_order(t, ref), saturated=sat)
    assert j.verdict == "degraded"
    assert j.envelope["axes"]["yaw"]["saturation_share"] == pytest.approx(0.6)


def test_no_samples_fail() -> None:
    empty = np.zeros((0, 3))
    assert judge_flight(np.zeros(0), empty, empty).reasons == ["no samples"]


def test_thresholds_override_and_reject() -> None:
    t = timeline()
    ref = step_reference(t)
    angle = first_order(t, ref)
    angle[:, 0] += np.radians(22.0) * np.exp(-(((t - 0.3) / 0.08) ** 2))
    loose = DEFAULT_THRESHOLDS.with_overrides({"deviation_failed_deg": 30})
    assert judge_flight(t, ref, angle, thresholds=loose).verdict == "degraded"
    with pytest.raises(JudgeConfigError, match="unknown key"):
        Thresholds().with_overrides({"deviation_deg": 1.0})
    with pytest.raises(JudgeConfigError, match="must be a number"):
        Thresholds().with_overrides({"deviation_failed_deg": "big"})
    with pytest.raises(JudgeConfigError, match="at least deviation_degraded_deg"):
        Thresholds().with_overrides({"deviation_failed_deg": 1.0})


def test_worst() -> None:
    assert worst([]) == "ok"
    assert worst(["ok", "degraded"]) == "degraded"
    assert worst(["degraded", "failed", "ok"]) == "failed"


def test_a_scenario_overrides_the_thresholds(tmp_path: object) -> None:
    from pathlib import Path

    folder = Path(str(tmp_path))
    good = folder / "loose.toml"
    good.write_text("duration_s = 1.0\n[judge]\ndeviation_failed_deg = 40\n")
    assert load_scenario(str(good)).judge_thresholds().deviation_failed_deg == 40.0
    bad = folder / "bad.toml"
    bad.write_text("duration_s = 1.0\n[judge]\nnot_a_threshold = 1\n")
    with pytest.raises(ScenarioError, match="unknown key"):
        load_scenario(str(bad))


def test_the_table_names_a_diverged_or_inverted_axis_instead_of_a_number() -> None:
    from mavctl.run.loop import run_inprocess
    from mavctl.run.runner import RunSpec, format_table, judge_record

    scenario = load_scenario("paper-nominal")
    short = type(scenario)(
        name="short", description="", duration_s=0.3, references=scenario.references
    )
    record = run_inprocess(RunSpec(short)).metrics
    t = timeline()
    ref = np.zeros((t.size, 3))
    angle = np.zeros_like(ref)
    angle[:, 0] = np.radians(np.clip((t - 1.5) * 90.0, 0.0, 180.0))  # rolls over
    angle[4000:, 2] = np.nan  # yaw blows up at 4 s
    judge_record(record, judge_flight(t, ref, angle))
    lines = format_table(record).splitlines()
    rows = {line.split()[0]: line.split() for line in lines[2:5]}
    assert rows["pitch"][2:6] == ["inverted"] * 4  # rise, settle, overshoot, sse
    assert rows["yaw"][2:6] == ["diverged"] * 4
    assert lines[-1].startswith("verdict: failed -- diverged: non-finite state at t = 4.000 s")
    # metrics.json keeps the numbers; the judgement beside them names the state
    assert isinstance(record["axes"]["pitch"]["steady_state_error_deg"], float)
    assert record["judgement"]["envelope"]["axes"]["pitch"]["state"] == "inverted"


def test_cli_error_policy(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from mavctl import cli
    from mavctl.errors import LinkError

    def link_lost() -> list[str]:
        raise LinkError("the vehicle went away")

    monkeypatch.setattr(cli, "bundled_scenarios", link_lost)
    assert cli.main(["scenarios"]) == 1
    err = capsys.readouterr().err
    assert err == "mavctl: the vehicle went away\n"

    def bug() -> list[str]:
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(cli, "bundled_scenarios", bug)
    assert cli.main(["scenarios"]) == 70
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError: a bug" in err
    assert "internal error" in err.splitlines()[-1]
