"""The paper study: verdict rules on known summaries, the progress bar, and one UDP run."""

from __future__ import annotations

import copy
import io
import json
from pathlib import Path
from typing import Any

import pytest

from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec
from mavctl.study import paper
from sitl_plant.scenario import load_scenario


def _axis(settle: float | None, overshoot: float, sse: float, chatter: float) -> dict[str, Any]:
    return {
        "settling_time_s": settle,
        "overshoot_pct": overshoot,
        "steady_state_error_deg": sse,
        "chattering_nm_s": chatter,
    }


def _record(
    settle: float | None,
    overshoot: float,
    sse: float,
    chatter: float,
    held_deg: float = 1.0,
    verdict: str = "ok",
) -> dict[str, Any]:
    """A metrics record; ``held_deg``: the largest deviation while the disturbance acts with
    a held reference, ``verdict``: the flight judge's (mavctl.judge)."""
    env = {a: {"disturbance_deviation_deg": held_deg} for a in ("roll", "pitch", "yaw")}
    at_clamp = 0.9 if settle is None else 0.1  # a row that never settles sits at αmax
    alpha = {
        a: {
            "mean": 2.0,
            "max": 10.0,
            "start": 1.24,
            "end": 2.0,
            "alpha_max": 10.0,
            "share_at_clamp": at_clamp,
        }
        for a in ("roll", "pitch", "yaw")
    }
    off = 5.0 if settle is None else 0.02  # a row that never settles is off everywhere
    coupling = {
        "yaw_step_s": 2.0,
        "roll": off,
        "pitch": off,
        "roll_before": 0.0,
        "pitch_before": 0.0,
    }
    return {
        "axes": {a: _axis(settle, overshoot, sse, chatter) for a in ("roll", "pitch", "yaw")},
        "judgement": {"verdict": verdict, "reasons": [], "envelope": {"axes": env}},
        "study": {"alpha": alpha, "coupling_deg": coupling},
    }


GOOD = _record(1.0, 0.5, 0.01, 20.0)
BAD = _record(None, 40.0, 3.0, 9000.0)
SMC = _record(0.9, 2.0, 0.1, 1800.0)


def _summary(rows: dict[str, dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    out = {sc: copy.deepcopy(rows) for sc in paper.IDEAL_SET}
    for rec in out[paper.IDEAL_SET[1]].values():  # α works harder against the disturbance
        for a in rec["study"]["alpha"].values():
            a["mean"] = 3.0
    return out


def _status(summary: Any) -> dict[str, str]:
    """Statuses of the claims the AQCSM ladder decides (claims on all rows aside)."""
    return {
        v.claim.key: v.status for v in paper.claim_verdicts(summary, "ideal") if not v.claim.on_all
    }


def test_every_claim_holds_when_the_law_as_printed_passes() -> None:
    s = _summary({"aqcsm[as-printed]": GOOD, "aqcsm": GOOD, "smc": SMC})
    assert set(_status(s).values()) == {paper.HOLDS}


def test_deviation_names_the_fewest_deviations_that_pass() -> None:
    s = _summary(
        {
            "aqcsm[as-printed]": BAD,
            "aqcsm[paper-table2]": BAD,
            "aqcsm[paper-eps]": BAD,
            "aqcsm[paper-beta]": GOOD,
            "aqcsm": GOOD,
            "smc": SMC,
        }
    )
    verdicts = [v for v in paper.claim_verdicts(s, "ideal") if not v.claim.on_all]
    assert {v.status for v in verdicts} == {paper.DEVIATION}
    assert all("ε = 0.02" in v.deviation and "β = 4" not in v.deviation for v in verdicts)


def test_default_failing_is_a_failure_and_missing_runs_are_not_evaluated() -> None:
    s = _summary({"aqcsm[as-printed]": BAD, "aqcsm": BAD, "smc": SMC})
    assert set(_status(s).values()) == {paper.FAILS}
    assert set(_status({}).values()) == {paper.MISSING}


def test_settling_claim_uses_two_seconds_and_disturbance_uses_the_targets() -> None:
    s = _summary({"aqcsm": _record(2.1, 0.5, 0.01, 20.0), "smc": SMC})
    st = _status(s)
    assert st["settles-2s"] == paper.FAILS
    assert st["robust-disturbance"] == paper.DEVIATION  # 2.1 s <= 2.5 s
    s["paper-disturbance"]["aqcsm"]["axes"]["yaw"]["steady_state_error_deg"] = 0.25
    assert _status(s)["robust-disturbance"] == paper.FAILS


def test_disturbance_verdict_uses_the_whole_run() -> None:
    # the steps settle well, but the vehicle tilted 22.4° before the first step
    s = _summary({"aqcsm": GOOD, "smc": SMC})
    assert _status(s)["robust-disturbance"] == paper.DEVIATION  # the default passes
    s["paper-disturbance"]["aqcsm"] = _record(1.0, 0.5, 0.01, 20.0, held_deg=22.4)
    verdict = {v.claim.key: v for v in paper.claim_verdicts(s, "ideal")}["robust-disturbance"]
    assert verdict.status == paper.FAILS
    assert any("held reference 22.4°" in line for line in verdict.evidence)
    s["paper-disturbance"]["aqcsm"] = _record(1.0, 0.5, 0.01, 20.0, verdict="failed")
    assert _status(s)["robust-disturbance"] == paper.FAILS
    # the targets table agrees
    s["paper-disturbance"]["aqcsm"] = _record(1.0, 0.5, 0.01, 20.0, held_deg=22.4)
    rows = paper.target_checks(s, "ideal")
    assert [(r.scenario, r.passed) for r in rows if r.scenario == "paper-disturbance"] == [
        ("paper-disturbance", False)
    ] * 3


def test_paper_disturbance_with_aqcsm_as_it_is() -> None:
    """The 0.5 N·m acts from t = 0: AQCSM tilts 22.4° in roll before the first step (0.5 s)
    and the step metrics alone do not show it."""
    spec = RunSpec(load_scenario("paper-disturbance"), controller="aqcsm")
    record = run_inprocess(spec).metrics
    judgement = record["judgement"]
    assert judgement["verdict"] == "failed"
    roll = judgement["envelope"]["axes"]["roll"]
    assert roll["disturbance_deviation_deg"] == pytest.approx(22.4, abs=0.05)
    assert 0.25 < roll["disturbance_deviation_t_s"] < 0.5  # before the first step
    assert judgement["reasons"][0].startswith("roll: 22.4 deg from the reference at t = 0.3")
    assert record["axes"]["roll"]["overshoot_pct"] < 0.01  # what the step metrics say
    s = {"paper-disturbance": {"aqcsm": record}}
    ok, lines = paper.check_disturbance(s, paper.IDEAL_SET, "aqcsm")
    assert ok is False
    assert any("roll" in line and "held reference 22.4°" in line for line in lines)


def test_parametric_rule_is_twenty_percent_of_settling_and_a_point_of_overshoot() -> None:
    s = _summary({"aqcsm": GOOD, "smc": SMC})
    s["paper-parametric"]["aqcsm"] = _record(1.19, 1.4, 0.01, 20.0)  # +19 %, +0.9 points
    assert _status(s)["parametric-identical"] == paper.DEVIATION
    s["paper-parametric"]["aqcsm"] = _record(1.21, 0.5, 0.01, 20.0)  # +21 %
    assert _status(s)["parametric-identical"] == paper.FAILS
    s["paper-parametric"]["aqcsm"] = _record(1.0, 1.6, 0.01, 20.0)  # +1.1 points
    assert _status(s)["parametric-identical"] == paper.FAILS


def test_chattering_must_be_a_tenth_of_sign_smc_on_every_axis() -> None:
    s = _summary({"aqcsm": GOOD, "smc": SMC})
    s["paper-disturbance"]["aqcsm"]["axes"]["pitch"]["chattering_nm_s"] = 181.0
    verdict = {v.claim.key: v for v in paper.claim_verdicts(s, "ideal")}["smoother-than-smc"]
    assert verdict.status == paper.FAILS
    assert any("pitch 181.0/1800.0 = 0.101" in line for line in verdict.evidence)


def test_targets_flag_each_row() -> None:
    s = _summary({"aqcsm": GOOD, "smc": SMC})
    s["paper-parametric"]["aqcsm"]["axes"]["yaw"]["settling_time_s"] = 1.3
    rows = paper.target_checks(s, "ideal")
    assert len(rows) == 9
    failed = [(r.scenario, r.axis) for r in rows if not r.passed]
    assert failed == [("paper-parametric", "yaw")]
    assert rows[-1].settle_vs_nominal == pytest.approx(0.3)


def test_tde_stability_eigenvalues_of_the_paper_inertia() -> None:
    eig = paper.inertia_eigenvalues()
    assert eig["tde_gain_ratio"] == pytest.approx([0.49, 1.59, 2.85], abs=0.01)
    assert eig["I0_plus_dI"][0] < 0.0 < eig["I0_minus_dI"][0]


def test_progress_bar_counts_and_estimates() -> None:
    now = [100.0]
    out = io.StringIO()
    bar = paper.Progress(4, out, clock=lambda: now[0])
    assert "0/4" in bar.line() and "ETA --" in bar.line()
    now[0] = 110.0
    bar.advance("paper-nominal aqcsm")
    line = out.getvalue().strip()
    assert "1/4" in line and "elapsed 10 s" in line and "ETA 30 s" in line
    assert line.count("#") == 7 and "paper-nominal aqcsm" in line


def test_entries_and_config() -> None:
    assert paper.entry_for("aqcsm[paper-eps]").options == {"epsilon": 0.7}
    assert paper.entry_for("smc-bl").controller == "smc-bl"
    with pytest.raises(ValueError, match="unknown controller"):
        paper.entry_for("lqr")
    with pytest.raises(ValueError, match="twice"):
        paper.StudyConfig.make(controllers=["smc", "smc"])
    quick = paper.StudyConfig.make(quick=True)
    assert quick.scenarios == paper.IDEAL_SET
    assert [e.label for e in quick.entries] == list(paper.QUICK_LABELS)
    assert len(paper.StudyConfig.make().entries) == len(paper.ENTRIES)


def test_bad_arguments_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert paper.main(["--out", str(tmp_path), "--scenarios", "nowhere"]) == 2
    assert "nowhere" in capsys.readouterr().err
    assert paper.main(["--out", str(tmp_path), "--controllers", "lqr"]) == 2


@pytest.mark.udp
@pytest.mark.slow
def test_quick_study_over_udp_writes_everything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "study"
    argv = ["--out", str(out), "--quick", "--scenarios", "paper-nominal"]
    argv += ["--controllers", "aqcsm", "aqcsm[as-printed]", "--jobs", "2", "--engine", "udp"]
    # the law as printed runs away on every axis: the flight judge says failed, so exit 3
    assert paper.main(argv) == 3
    captured = capsys.readouterr()
    assert "paper-nominal × aqcsm[as-printed]: flight failed" in captured.err
    assert "paper-nominal × aqcsm:" not in captured.err  # the default flies ok
    assert "2/2" in captured.err  # the progress bar went to stderr
    assert "2 runs" in captured.out

    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert list(summary) == ["paper-nominal"]
    assert list(summary["paper-nominal"]) == ["aqcsm", "aqcsm[as-printed]"]
    rec = summary["paper-nominal"]["aqcsm"]
    assert rec["timing"] == "lockstep" and rec["steps"] == 5001
    assert set(rec["axes"]) == {"roll", "pitch", "yaw"}
    assert rec["study"]["label"] == "aqcsm"
    assert summary["paper-nominal"]["aqcsm[as-printed]"]["study"]["printed_sign"] is True

    # UDP lockstep gives the in-process numbers exactly
    spec = RunSpec(load_scenario("paper-nominal"), controller="aqcsm")
    ref = run_inprocess(spec).metrics["axes"]
    for axis in ("roll", "pitch", "yaw"):
        for key in ("settling_time_s", "overshoot_pct", "chattering_nm_s", "alpha_max"):
            assert rec["axes"][axis][key] == pytest.approx(ref[axis][key], rel=1e-12)
    # the law as printed runs away: the sign had to change
    printed = summary["paper-nominal"]["aqcsm[as-printed]"]["axes"]
    assert all(m["settling_time_s"] is None for m in printed.values())

    for name in ("fig4_nominal_angles_rates.png", "fig5_torques_zoom.png", "sigma_alpha.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "## Verdicts" in md and "| aqcsm | roll |" in md
    assert "0.49 / 1.59 / 2.85 with b̄ = 1/I_ii" in md
    html = (out / "report.html").read_text(encoding="utf-8")
    assert html.count("data:image/png;base64,") == md.count("![")
    assert 'src="fig' not in html  # nothing refers to a file outside the report


def _verdict(summary: Any, key: str) -> paper.Verdict:
    return {v.claim.key: v for v in paper.claim_verdicts(summary, "ideal")}[key]


def test_all_controllers_claim_needs_aqcsm_smc_and_pid_within_two_seconds() -> None:
    s = _summary({"aqcsm": GOOD, "smc": SMC, "pid": GOOD})
    assert _verdict(s, "all-settle-2s").status == paper.HOLDS
    s["paper-nominal"]["pid"] = _record(3.1, 1.0, 0.01, 0.1)
    v = _verdict(s, "all-settle-2s")
    assert v.status == paper.FAILS
    assert any("`pid`: roll 3.10 s" in line and "**not**" in line for line in v.evidence)


def test_a_rung_that_passes_but_does_not_track_is_not_credited() -> None:
    # paper-table2 meets the settling criterion but overshoots 60 %: the credit goes on
    overshooting = _record(1.0, 60.0, 0.01, 20.0)
    s = _summary(
        {
            "aqcsm[as-printed]": BAD,
            "aqcsm[paper-table2]": overshooting,
            "aqcsm[paper-eps]": BAD,
            "aqcsm[paper-beta]": GOOD,
            "aqcsm": GOOD,
            "smc": SMC,
        }
    )
    v = _verdict(s, "settles-2s")
    assert "row `aqcsm[paper-beta]`" in v.deviation
    assert "`aqcsm[paper-table2]` meets the criterion but does not track" in v.deviation
    assert "overshoots 60.0 %" in v.deviation


def test_a_failing_default_names_the_other_aqcsm_rows_that_pass() -> None:
    s = _summary({"aqcsm[as-printed]": BAD, "aqcsm": BAD, "aqcsm-tde": GOOD, "smc": SMC})
    v = _verdict(s, "settles-2s")
    assert v.status == paper.FAILS
    assert "`aqcsm-tde`" in v.deviation and "no AQCSM row" not in v.deviation


def test_alpha_claim_wants_alpha_off_the_clamp_and_higher_under_disturbance() -> None:
    s = _summary({"aqcsm": GOOD, "smc": SMC})
    assert _verdict(s, "alpha-adapts").status == paper.DEVIATION  # passes (ladder missing)
    for a in s["paper-disturbance"]["aqcsm"]["study"]["alpha"].values():
        a["mean"] = 1.0
    v = _verdict(s, "alpha-adapts")
    assert v.status == paper.FAILS and "not higher" in v.evidence[-1]
    s = _summary({"aqcsm": GOOD, "smc": SMC})
    s["paper-nominal"]["aqcsm"]["study"]["alpha"]["yaw"]["share_at_clamp"] = 0.97
    v = _verdict(s, "alpha-adapts")
    assert v.status == paper.FAILS and "at the clamp 97 %" in v.evidence[0]


def test_decoupling_claim_reads_the_roll_and_pitch_excursion_after_the_yaw_step() -> None:
    s = _summary({"aqcsm": GOOD, "smc": SMC})
    assert _verdict(s, "decoupling").status == paper.DEVIATION
    s["paper-parametric"]["aqcsm"]["study"]["coupling_deg"]["pitch"] = 0.4
    v = _verdict(s, "decoupling")
    assert v.status == paper.FAILS and "pitch 0.400°" in v.evidence[2]


def test_coupling_and_alpha_are_measured_from_the_trace() -> None:
    import numpy as np

    scen = load_scenario("paper-nominal")
    t = np.arange(0.0, 5.0, 0.001)
    ref = np.zeros((t.size, 3))
    ang = np.zeros((t.size, 3))
    ang[(t >= 2.0) & (t < 2.5), 1] = np.radians(0.3)  # pitch bumped by the yaw step
    ang[(t >= 1.8) & (t < 1.9), 0] = np.radians(0.05)
    c = paper.coupling_deg(scen, {"time_s": t, "ref_rad": ref, "angle_rad": ang})
    assert c is not None
    assert c["yaw_step_s"] == 2.0
    assert c["pitch"] == pytest.approx(0.3) and c["roll"] == pytest.approx(0.0)
    assert c["roll_before"] == pytest.approx(0.05)
    alpha = np.ones((t.size, 3)) * 10.0
    alpha[: t.size // 4] = 1.24

    class Ctl:
        class params:
            alpha_max = (10.0, 10.0, 10.0)

    a = paper.alpha_summary({"alpha": alpha}, paper.ENTRY_BY_LABEL["aqcsm"], Ctl())
    assert a is not None
    assert a["roll"]["share_at_clamp"] == pytest.approx(0.75, abs=1e-3)
    assert a["roll"]["start"] == 1.24 and a["roll"]["end"] == 10.0


def test_a_default_that_passes_without_tracking_fails_the_claim() -> None:
    # smooth, but the flight judge failed it in the disturbance run: the claim rests on a
    # row that does not track there, so it fails, and a row that does is named
    s = _summary({"aqcsm": GOOD, "smc": SMC, "aqcsm-tde": _record(1.0, 0.5, 0.01, 20.0)})
    s["paper-disturbance"]["aqcsm"]["judgement"]["verdict"] = "failed"
    v = _verdict(s, "smoother-than-smc")
    assert v.status == paper.FAILS
    assert "`aqcsm` meets the criterion but does not track" in v.deviation
    assert "`aqcsm-tde`" in v.deviation
    # the nominal-only claims do not read the disturbance run
    assert _verdict(s, "settles-2s").status == paper.DEVIATION


def test_the_html_report_keeps_a_wrapped_paragraph_whole(tmp_path: Path) -> None:
    from mavctl.study.report import report_html

    md = (
        "# Title\n\nA sentence that is\nwrapped over 2. lines.\n\n"
        "Next one.\n- item one\n  continued\n"
    )
    page = report_html(md, tmp_path)
    assert "<p>A sentence that is wrapped over 2. lines.</p>" in page
    assert "<p>Next one.</p>" in page
    assert "<li>item one continued</li>" in page
