"""Each sentence of the study report that states a fact is built from the numbers it states."""

from __future__ import annotations

from typing import Any

import pytest

from mavctl.airframe import SOLO, normalised_full_scale_nm
from mavctl.study import report


def _rec(
    settle: float | None = 1.0,
    verdict: str = "ok",
    sat: float = 0.0,
    sse: float = 0.01,
    state: str = "ok",
    excursion: float = 0.5,
) -> dict[str, Any]:
    axes = {
        a: {
            "settling_time_s": settle,
            "overshoot_pct": 1.0,
            "steady_state_error_deg": sse,
            "chattering_nm_s": 3.0,
            "saturation_fraction": sat,
        }
        for a in ("roll", "pitch", "yaw")
    }
    env = {a: {"state": state, "max_excursion_deg": excursion} for a in axes}
    return {"axes": axes, "judgement": {"verdict": verdict, "envelope": {"axes": env}}}


def test_outcome_words_follow_the_judge_and_the_settling_times() -> None:
    s = {"paper-nominal": {"a": _rec(), "b": _rec(settle=None, excursion=12.34)}}
    s["paper-nominal"]["c"] = _rec(settle=None, state="diverged")
    assert report.outcome(s, "paper-nominal", "a") == "settles"
    assert report.outcome(s, "paper-nominal", "b") == (
        "stays bounded but never settles (largest excursion 12.3°)"
    )
    assert report.outcome(s, "paper-nominal", "c") == "diverges"
    assert report.outcome(s, "paper-nominal", "zzz") == "was not run"


def test_pid_sentences_state_the_mixer_full_scale_and_the_clamp_share() -> None:
    s = {"paper-disturbance": {"pid": _rec()}}
    for a, v in zip(("roll", "pitch", "yaw"), (0.30, 0.44, 0.94), strict=True):
        s["paper-disturbance"]["pid"]["axes"][a]["saturation_fraction"] = v
    text = "\n".join(report._pid_section(s))
    fs = normalised_full_scale_nm(SOLO)
    assert f"2·a·F_max = {fs[0]:.2f} N·m" in text and f"2·c·F_max = {fs[2]:.3f} N·m" in text
    assert f"F_max = {SOLO.motor_max_thrust_n:.2f} N" in text
    assert "sits at the clamp 30 / 44 / 94 % of the time" in text
    assert ("below the 0.5 N·m disturbance" in text) == (fs[2] < 0.5)
    assert "not a scaling artefact" not in text and "never reached" not in text


def test_hover_sentence_states_the_thrust_the_bridge_sent() -> None:
    rec = _rec()
    rec["study"] = {"hover_thrust_n": 22.563, "torque_limit_nm": [3.27, 3.27, 0.318]}
    text = report.hover_sentence({"paper-parametric-solo": {"aqcsm": rec}}, "paper-parametric-solo")
    assert "loaded vehicle's hover thrust, 22.56 N" in text
    assert "(3.27, 3.27, 0.318) N·m" in text
    assert "unloaded" not in text


def test_disturbance_solo_sentence_counts_failed_rows_and_their_errors() -> None:
    s = {
        "paper-disturbance-solo": {
            "aqcsm": _rec(verdict="failed", sse=9.2),
            "smc": _rec(verdict="failed", sse=11.4),
            "pid": _rec(verdict="ok", sse=0.1),
        }
    }
    text = report.disturbance_solo_sentence(s, "paper-disturbance-solo")
    assert "failed for 2 of 3 rows" in text and "span 9.2–11.4°" in text


def test_yaw_authority_sentence_compares_the_numbers_it_states() -> None:
    assert "below the 0.5 N·m" in report.yaw_authority_sentence(0.208, 0.5)
    assert "covers the 0.5 N·m" in report.yaw_authority_sentence(0.6, 0.5)


def test_tde_sentence_states_its_eigenvalues_and_outcomes() -> None:
    s = {"paper-nominal": {"aqcsm-tde": _rec()}, "paper-parametric": {"aqcsm-tde": _rec()}}
    text = report.tde_sentence(s)
    assert "0.25 / 0.79 / 1.43 at the default (inside the bound)" in text
    assert "0.49 / 1.59 / 2.85 with b̄ = 1/I_ii" in text
    assert text.count("settles") == 2


def test_clamp_sentence_and_the_upper_clamp_can_be_moved_out_of_reach() -> None:
    rec = _rec()
    rec["study"] = {
        "alpha": {a: {"share_at_clamp": 0.5} for a in ("roll", "pitch", "yaw")},
    }
    assert report.clamp_sentence({"x": {"aqcsm": rec}}, "x", "aqcsm") == (
        "aqcsm in x: roll 50 %, pitch 50 %, yaw 50 %"
    )
    text = "\n".join(report._deviations_section({}))
    assert "cannot be switched off" not in text and "alpha_max=1e9" in text


@pytest.mark.parametrize("status", ["holds", "fails"])
def test_real_solo_section_reports_its_verdict(status: str) -> None:
    turn = {
        "turn": 1,
        "magnitude_deg": 82.0,
        **{w: {"rms_error_deg": 0.5, "rate_error_tv_deg_s2": 7.0} for w in ("logged", "smc")},
        "aqcsm": {"rms_error_deg": 0.4, "rate_error_tv_deg_s2": 13.0},
        "pid": {"rms_error_deg": 0.7},
    }
    real = {"log": "x.BIN", "turns": [turn], "verdict": {"status": status, "lines": ["l"]}}
    text = "\n".join(report.real_solo_section(real))
    assert f"and the real Solo's PID: {status}." in text
    assert "| 1 (+82°) | `aqcsm` (simulated) | 0.40 |" in text
    assert "not found" in "\n".join(report.real_solo_section(None))


def _chatter(values: tuple[float, float, float], verdict: str = "ok") -> dict[str, Any]:
    rec = _rec(verdict=verdict)
    for a, v in zip(("roll", "pitch", "yaw"), values, strict=True):
        rec["axes"][a]["chattering_nm_s"] = v
    return rec


def test_noise_sentences_state_the_chattering_they_compare() -> None:
    from mavctl.study import paper

    s: dict[str, Any] = {}
    for k, sc in enumerate(paper.IDEAL_SET):
        s[sc] = {"aqcsm-tde": _chatter((0.5, 1.0, 1.4)), "aqcsm": _chatter((4.0, 5.0, 6.0))}
        noisy = sc + paper.NOISE_SUFFIX
        s[noisy] = {
            "aqcsm-tde": _chatter((240.0 + k, 300.0, 565.0)),
            "aqcsm": _chatter((7.0, 8.0, 9.0), verdict="failed" if k == 1 else "ok"),
        }
    text = report.noise_sentence(s, "aqcsm-tde")
    assert text is not None
    assert "chattering 0.5–1.4 N·m/s without sensor noise, 240.0–565.0 N·m/s with it" in text
    assert "(×300–×484)" in text  # 300 / 1.0 and 242 / 0.5 at the ends
    assert "ok / ok / ok" in text
    assert "ok / failed / ok" in (report.noise_sentence(s, "aqcsm") or "")
    section = "\n".join(report.noise_section(s))
    assert "`aqcsm-tde` chatters 240.0–565.0 N·m/s" in section
    assert "7.0–9.0 N·m/s, 63 times less at the largest" in section
    assert "0.1° standard deviation on each angle and 0.01 rad/s" in section
    assert "; section Sensor noise)." in report.tde_sentence(s)
    # without the noisy runs there is no section and no claim about noise
    clean = {sc: s[sc] for sc in paper.IDEAL_SET}
    assert report.noise_section(clean) == []
    assert report.noise_sentence(clean, "aqcsm-tde") is None
