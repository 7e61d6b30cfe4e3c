"""Figures and reports of the paper study (``mavctl paper``).

``write_figures`` draws the paper's Figs. 4–8 (plus σ and α per axis, and the σ̇ variants)
for each scenario set with the matplotlib Agg backend; ``report_markdown`` writes the
tables, verdicts and deviations; ``report_html`` is the same text with the figures inlined
as base64 PNGs, so the file stands alone.
"""

from __future__ import annotations

import base64
import html
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mavctl.control.aqcsm import AqcsmParams
from mavctl.control.base import AXES
from mavctl.study import paper

# Paper-style colours: the controllers keep theirs across figures.
COLOURS = {
    "aqcsm": "tab:blue",
    "smc": "0.6",
    "smc-bl": "tab:green",
    "pid": "tab:orange",
    "aqcsm-tde": "tab:purple",
    "aqcsm-direct": "tab:red",
    "aqcsm[paper-table2]": "tab:brown",
}
MAIN = ("aqcsm", "smc", "pid")


@dataclass(frozen=True, slots=True)
class Figure:
    file: str
    caption: str
    set_name: str


ENGINE_TEXT = {
    "udp": "each run over MAVLink 2/UDP against a plant process of its own",
    "inprocess": "each run on the in-process loop: the same bridge session and vehicle, "
    "their MAVLink 2 datagrams handed across in memory",
    "batch": "the runs of one controller stepped together by the batched engine where there "
    "are enough of them, the others on the in-process loop; the same numbers as over "
    "MAVLink 2/UDP (`--engine udp`)",
}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _suffix(set_name: str) -> str:
    return "" if set_name == "ideal" else f"-{set_name}"


def _available(study: paper.Study, scenario: str, labels: Sequence[str]) -> list[str]:
    return [lab for lab in labels if study.arrays(scenario, lab) is not None]


def _angles_rates(
    study: paper.Study, scenario: str, labels: Sequence[str], title: str, path: Path
) -> bool:
    """Angles with references (left) and body rates P, Q, R (right), one row per axis."""
    labels = _available(study, scenario, labels)
    if not labels:
        return False
    plt = _plt()
    fig, ax = plt.subplots(3, 2, figsize=(11, 7.5), sharex=True)
    rate_names = ("P", "Q", "R")
    for lab in labels:
        a = study.arrays(scenario, lab)
        assert a is not None
        t = a["time_s"]
        for i in range(3):
            ax[i, 0].plot(
                t, np.degrees(a["angle_rad"][:, i]), color=COLOURS.get(lab), lw=1.2, label=lab
            )
            ax[i, 1].plot(
                t, np.degrees(a["rate_rad_s"][:, i]), color=COLOURS.get(lab), lw=1.0, label=lab
            )
    ref = study.arrays(scenario, labels[0])
    assert ref is not None
    for i in range(3):
        ax[i, 0].plot(
            ref["time_s"], np.degrees(ref["ref_rad"][:, i]), "k--", lw=0.9, label="reference"
        )
        ax[i, 0].set_ylabel(f"{AXES[i]} (°)")
        ax[i, 1].set_ylabel(f"{rate_names[i]} (°/s)")
        held = [
            np.degrees(a["angle_rad"][:, i])
            for lab in labels
            if _axis_ok(study, scenario, lab, AXES[i])
            and (a := study.arrays(scenario, lab)) is not None
        ]
        _clip_to_reference(ax[i, 0], np.degrees(ref["ref_rad"][:, i]), held)
    return _finish_grid(fig, ax, title, path, (0, 0))


def _axis_ok(study: paper.Study, scenario: str, label: str, axis: str) -> bool:
    """The flight judge found the axis neither diverged nor inverted in this run."""
    rec = study.summary().get(scenario, {}).get(label) or {}
    env = (rec.get("judgement") or {}).get("envelope", {}).get("axes", {})
    return bool(env.get(axis, {}).get("state", "ok") == "ok")


def _clip_to_reference(
    axis: Any, ref_deg: np.ndarray, shown_deg: Sequence[np.ndarray] = ()
) -> None:
    """Keep the y range readable when a run diverges (the text says so; the plot is
    clipped), but show the whole excursion of every run that did not (``shown_deg``)."""
    lo, hi = float(np.min(ref_deg)), float(np.max(ref_deg))
    span = max(hi - lo, 5.0)
    lo, hi = lo - 1.5 * span, hi + 1.5 * span
    for y in shown_deg:
        y = y[np.isfinite(y)]
        if y.size:
            pad = 0.05 * span
            lo, hi = min(lo, float(np.min(y)) - pad), max(hi, float(np.max(y)) + pad)
    y0, y1 = axis.get_ylim()
    axis.set_ylim(max(y0, lo), min(y1, hi))


def _finish_grid(fig: Any, ax: Any, title: str, path: Path, legend_at: tuple[int, int]) -> bool:
    """The common tail of the 3 x 2 time-series figures: legend, time labels, title, save."""
    ax[legend_at].legend(fontsize=8, loc="best", framealpha=0.6)
    ax[2, 0].set_xlabel("time (s)")
    ax[2, 1].set_xlabel("time (s)")
    fig.suptitle(title)
    _save(fig, path)
    return True


def _save(fig: Any, path: Path) -> None:
    for a in fig.axes:
        a.grid(True, lw=0.3, alpha=0.6)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    _plt().close(fig)


def _torques_zoom(study: paper.Study, scenario: str, title: str, path: Path) -> bool:
    """Fig. 5: control torques around the roll/pitch step (0.5 s) and the yaw step (2 s)."""
    labels = _available(study, scenario, ("aqcsm", "aqcsm-tde", "pid"))
    if not labels:
        return False
    plt = _plt()
    fig, ax = plt.subplots(3, 2, figsize=(11, 7.5))
    windows = ((0.4, 1.2), (1.9, 2.7))
    for lab in labels:
        a = study.arrays(scenario, lab)
        assert a is not None
        t = a["time_s"]
        for c, (t0, t1) in enumerate(windows):
            keep = (t >= t0) & (t <= t1)
            for i in range(3):
                ax[i, c].plot(
                    t[keep],
                    a["torque_nm"][keep, i],
                    color=COLOURS.get(lab),
                    lw=0.6 if lab == "smc" else 1.2,
                    label=lab,
                    alpha=0.5 if lab == "smc" else 1.0,
                )
    for i in range(3):
        ax[i, 0].set_ylabel(f"u_{AXES[i]} (N·m)")
    ax[0, 0].set_title("around the roll/pitch step (t = 0.5 s)")
    ax[0, 1].set_title("around the yaw step (t = 2 s)")
    return _finish_grid(fig, ax, title, path, (0, 1))


def _parametric_vs_nominal(
    study: paper.Study, nominal: str, parametric: str, title: str, path: Path
) -> bool:
    """Fig. 7: AQCSM angles and rates, parametric variation against nominal."""
    a_nom, a_par = study.arrays(nominal, "aqcsm"), study.arrays(parametric, "aqcsm")
    if a_nom is None or a_par is None:
        return False
    plt = _plt()
    fig, ax = plt.subplots(3, 2, figsize=(11, 7.5), sharex=True)
    for a, name, style in ((a_nom, "nominal", "-"), (a_par, "parametric variation", "--")):
        for i in range(3):
            ax[i, 0].plot(a["time_s"], np.degrees(a["angle_rad"][:, i]), style, lw=1.2, label=name)
            ax[i, 1].plot(a["time_s"], np.degrees(a["rate_rad_s"][:, i]), style, lw=1.0, label=name)
    for i in range(3):
        ax[i, 0].plot(
            a_nom["time_s"], np.degrees(a_nom["ref_rad"][:, i]), "k:", lw=0.8, label="reference"
        )
        ax[i, 0].set_ylabel(f"{AXES[i]} (°)")
        ax[i, 1].set_ylabel(f"{('P', 'Q', 'R')[i]} (°/s)")
    return _finish_grid(fig, ax, title, path, (0, 0))


def _alpha1(study: paper.Study, scenarios: Sequence[str], title: str, path: Path) -> bool:
    """Fig. 8: α1(t) of AQCSM in each scenario (one panel each, as in the paper)."""
    have = [s for s in scenarios if study.arrays(s, "aqcsm") is not None]
    if not have:
        return False
    plt = _plt()
    fig, ax = plt.subplots(len(have), 1, figsize=(8, 2.4 * len(have)), sharex=True, squeeze=False)
    for k, sc in enumerate(have):
        a = study.arrays(sc, "aqcsm")
        assert a is not None
        ax[k, 0].plot(a["time_s"], a["alpha"][:, 0], color=COLOURS["aqcsm"], lw=1.2)
        ax[k, 0].set_ylabel("α1 (N·m/s)")
        ax[k, 0].set_title(sc, fontsize=9)
    ax[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title)
    _save(fig, path)
    return True


def _sigma_alpha(study: paper.Study, scenarios: Sequence[str], title: str, path: Path) -> bool:
    """σ and α per axis of AQCSM, the scenarios of a set overlaid."""
    have = [s for s in scenarios if study.arrays(s, "aqcsm") is not None]
    if not have:
        return False
    plt = _plt()
    fig, ax = plt.subplots(3, 2, figsize=(11, 7.5), sharex=True)
    for sc in have:
        a = study.arrays(sc, "aqcsm")
        assert a is not None
        for i in range(3):
            ax[i, 0].plot(a["time_s"], a["sigma"][:, i], lw=1.0, label=sc)
            ax[i, 1].plot(a["time_s"], a["alpha"][:, i], lw=1.0, label=sc)
    for i in range(3):
        ax[i, 0].set_ylabel(f"σ {AXES[i]} (rad/s)")
        ax[i, 1].set_ylabel(f"α {AXES[i]} (N·m/s)")
    return _finish_grid(fig, ax, title, path, (0, 0))


def _variants(study: paper.Study, scenarios: Sequence[str], title: str, path: Path) -> bool:
    """Roll angle and roll torque of the σ̇ variants in each scenario of the set."""
    labels = ("aqcsm", "aqcsm-tde", "aqcsm-direct", "aqcsm[paper-table2]")
    have = [s for s in scenarios if _available(study, s, labels)]
    if not have:
        return False
    plt = _plt()
    fig, ax = plt.subplots(len(have), 2, figsize=(11, 2.6 * len(have)), sharex=True, squeeze=False)
    for k, sc in enumerate(have):
        ref: dict[str, np.ndarray] | None = None
        for lab in _available(study, sc, labels):
            a = study.arrays(sc, lab)
            assert a is not None
            ref = a
            ax[k, 0].plot(
                a["time_s"],
                np.degrees(a["angle_rad"][:, 0]),
                color=COLOURS.get(lab),
                lw=1.0,
                label=lab,
            )
            ax[k, 1].plot(
                a["time_s"], a["torque_nm"][:, 0], color=COLOURS.get(lab), lw=0.7, label=lab
            )
        assert ref is not None
        ax[k, 0].plot(ref["time_s"], np.degrees(ref["ref_rad"][:, 0]), "k--", lw=0.8)
        ax[k, 0].set_ylim(-40, 25)
        ax[k, 0].set_ylabel("roll (°)")
        ax[k, 1].set_ylabel("u_roll (N·m)")
        ax[k, 0].set_title(sc, fontsize=9)
    ax[0, 0].legend(fontsize=7, loc="best", framealpha=0.6)
    ax[-1, 0].set_xlabel("time (s)")
    ax[-1, 1].set_xlabel("time (s)")
    fig.suptitle(title)
    _save(fig, path)
    return True


def write_figures(
    study: paper.Study, out: Path, progress: Callable[[str], None] | None = None
) -> list[Figure]:
    """Draw every figure the study's runs allow; return them in report order.

    ``progress`` is told the name of each figure as it is written."""
    figures: list[Figure] = []

    def add(set_name: str, name: str, caption: str, made: bool) -> None:
        if made:
            figures.append(Figure(name, caption, set_name))
            if progress is not None:
                progress(name)

    for set_name, (nom, dist, par) in paper.SCENARIO_SETS.items():
        sfx = _suffix(set_name)
        where = paper.SET_TITLES[set_name]
        f = f"fig4_nominal_angles_rates{sfx}.png"
        add(
            set_name,
            f,
            f"Fig. 4: nominal responses, angles and body rates P, Q, R ({where})",
            _angles_rates(study, nom, MAIN, f"Fig. 4 — {nom}", out / f),
        )
        f = f"fig5_torques_zoom{sfx}.png"
        add(
            set_name,
            f,
            f"Fig. 5: control torques zoomed at the steps ({where}); the sign SMC is left out, "
            "it switches ±1.24 N·m every sample",
            _torques_zoom(study, nom, f"Fig. 5 — control torques, {nom}", out / f),
        )
        f = f"fig6_disturbance{sfx}.png"
        add(
            set_name,
            f,
            f"Fig. 6: responses with 0.5 N·m on every axis ({where})",
            _angles_rates(study, dist, MAIN, f"Fig. 6 — {dist}", out / f),
        )
        f = f"fig7_parametric_vs_nominal{sfx}.png"
        add(
            set_name,
            f,
            f"Fig. 7: AQCSM, parametric variation against nominal ({where})",
            _parametric_vs_nominal(study, nom, par, f"Fig. 7 — {par} vs {nom}", out / f),
        )
        f = f"fig8_alpha1{sfx}.png"
        add(
            set_name,
            f,
            f"Fig. 8: adaptive gain α1(t) of AQCSM in each scenario ({where})",
            _alpha1(study, (nom, dist, par), "Fig. 8 — α1(t)", out / f),
        )
        f = f"sigma_alpha{sfx}.png"
        add(
            set_name,
            f,
            f"σ and α per axis, AQCSM ({where})",
            _sigma_alpha(study, (nom, dist, par), "AQCSM σ and α per axis", out / f),
        )
        f = f"variants{sfx}.png"
        add(
            set_name,
            f,
            f"roll angle and torque of the σ̇ variants ({where}); diverging runs are clipped",
            _variants(study, (nom, dist, par), "σ̇ variants (roll)", out / f),
        )
    return figures


# --- text ---------------------------------------------------------------------------------


def _n(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, float) and not math.isfinite(v):
        return "–"
    return f"{v:.{digits}f}"


def scenario_table(records: dict[str, dict[str, Any]]) -> list[str]:
    head = (
        "| controller | axis | rise s | settle s | overshoot % | sse ° | IAE rad·s | "
        "peak N·m | ∫U² N²m²s | chatter N·m/s | sat. | mixer sat. | α min–max | reach s |"
    )
    lines = [head, "|" + "---|" * 14]
    for label, rec in records.items():
        mixer = (rec.get("study") or {}).get("mixer_saturation_fraction")
        for axis, m in rec["axes"].items():
            alpha = "–" if m["alpha_min"] is None else f"{m['alpha_min']:.3g}–{m['alpha_max']:.3g}"
            lines.append(
                f"| {label} | {axis} | {_n(m['rise_time_s'])} | {_n(m['settling_time_s'])} | "
                f"{_n(m['overshoot_pct'], 2)} | {_n(m['steady_state_error_deg'], 3)} | "
                f"{_n(m['iae_rad_s'], 4)} | {_n(m['peak_torque_nm'])} | "
                f"{_n(m['control_energy_nm2_s'], 4)} | {_n(m['chattering_nm_s'], 1)} | "
                f"{_n(m['saturation_fraction'], 3)} | "
                f"{_n(mixer[axis], 3) if mixer else '–'} | {alpha} | "
                f"{_n(m['reaching_time_s'])} |"
            )
    return lines


def _verdict_section(summary: paper.Summary, set_name: str) -> list[str]:
    lines = [f"### With {paper.SET_TITLES[set_name]}", ""]
    verdicts = paper.claim_verdicts(summary, set_name)
    lines += ["| claim (paper's words) | criterion | verdict |", "|---|---|---|"]
    for v in verdicts:
        lines.append(f"| {v.claim.text} | {v.claim.criterion} | **{v.status}** |")
    lines.append("")
    for v in verdicts:
        who = "every row" if v.claim.on_all else "`aqcsm`"
        lines.append(f"**{v.claim.key}: {v.status}.** Numbers of {who}:")
        lines.append("")
        lines += [f"- {e}" for e in v.evidence]
        if v.claim.on_all:
            lines.append("")
            continue
        rungs = ", ".join(
            f"`{lab}` {'passes' if ok else ('not run' if ok is None else 'fails')}"
            for (lab, _), (_, ok) in zip(paper.LADDER, v.ladder, strict=True)
        )
        lines += [f"- from the law as printed to the default: {rungs}."]
        if v.deviation:
            lines.append(f"- {v.deviation}.")
        lines.append("")
    return lines


def _targets_section(summary: paper.Summary, set_name: str) -> list[str]:
    rows = paper.target_checks(summary, set_name)
    if not rows:
        return []
    lines = [
        f"Targets for `aqcsm` with {paper.SET_TITLES[set_name]}: settling ≤ "
        f"{paper.SETTLE_TARGET_S:g} s, overshoot ≤ {paper.OVERSHOOT_MAX_PCT:g} %, steady "
        f"error ≤ {paper.SSE_MAX_DEG:g}°, chattering ≤ {paper.CHATTER_RATIO_MAX:g} × sign "
        f"SMC, parametric settling within {100 * paper.PARAM_REL_TOL:g} % of nominal.",
        "",
        "| scenario | axis | settle s | overshoot % | sse ° | chatter / smc | settle vs nominal "
        "| met |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        rel = "" if r.settle_vs_nominal is None else f"{100 * r.settle_vs_nominal:+.1f} %"
        lines.append(
            f"| {r.scenario} | {r.axis} | {_n(r.settling_s)} | {_n(r.overshoot_pct, 2)} | "
            f"{_n(r.sse_deg, 3)} | {_n(r.chatter_ratio, 3)} | {rel} | "
            f"{'yes' if r.passed else '**no**'} |"
        )
    met = sum(r.passed for r in rows)
    lines += ["", f"{met} of {len(rows)} scenario × axis rows meet every target.", ""]
    return lines


def _get(summary: paper.Summary, sc: str, label: str, axis: str, key: str) -> Any:
    rec = summary.get(sc, {}).get(label)
    if rec is None or not rec.get("axes"):
        return None
    return rec["axes"][axis][key]


def _axes_line(summary: paper.Summary, sc: str, label: str, key: str, digits: int = 3) -> str:
    if summary.get(sc, {}).get(label) is None:
        return f"({sc} × {label} not run)"
    return ", ".join(f"{a} {_n(_get(summary, sc, label, a, key), digits)}" for a in AXES)


def outcome(summary: paper.Summary, sc: str, label: str) -> str:
    """'settles', 'stays bounded but never settles (largest deviation X°)', 'diverges' or
    'inverts', from the flight judge's envelope and the settling times of the run."""
    rec = summary.get(sc, {}).get(label)
    if rec is None:
        return "was not run"
    env = (rec.get("judgement") or {}).get("envelope") or {}
    axes_env = env.get("axes") or {}
    states = [str((axes_env.get(a) or {}).get("state", "ok")) for a in AXES]
    if "inverted" in states or env.get("inverted_t_s") is not None:
        return "turns over"
    if "diverged" in states or env.get("diverged_t_s") is not None:
        return "diverges"
    settle = [(rec.get("axes") or {}).get(a, {}).get("settling_time_s") for a in AXES]
    if all(v is not None for v in settle):
        return "settles"
    worst = max(
        ((axes_env.get(a) or {}).get("max_excursion_deg") or 0.0 for a in AXES), default=0.0
    )
    return f"stays bounded but never settles (largest excursion {worst:.1f}°)"


def chattering_range(
    summary: paper.Summary, scenarios: Sequence[str], label: str
) -> tuple[float, float] | None:
    """Smallest and largest chattering index (N·m/s) of ``label`` over the axes of
    ``scenarios``; None when a run is missing or a value is not a number."""
    values = []
    for sc in scenarios:
        for a in AXES:
            v = _get(summary, sc, label, a, "chattering_nm_s")
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                return None
            values.append(float(v))
    return (min(values), max(values)) if values else None


def _span(r: tuple[float, float], digits: int = 1) -> str:
    return f"{r[0]:.{digits}f}–{r[1]:.{digits}f}"


def _times(v: float) -> str:
    return f"{v:.1f}" if v < 10.0 else f"{v:.0f}"


def noise_sentence(summary: paper.Summary, label: str) -> str | None:
    """'`label`: chattering a–b N·m/s without sensor noise, c–d with it (×k–×m), ...' over
    the ideal scenarios and the three axes; None when the runs are missing."""
    clean = list(paper.IDEAL_SET)
    noisy = [sc + paper.NOISE_SUFFIX for sc in clean]
    r0, r1 = chattering_range(summary, clean, label), chattering_range(summary, noisy, label)
    if r0 is None or r1 is None:
        return None
    ratios = []
    for sc in clean:
        for a in AXES:
            c0 = _get(summary, sc, label, a, "chattering_nm_s")
            c1 = _get(summary, sc + paper.NOISE_SUFFIX, label, a, "chattering_nm_s")
            if c0:
                ratios.append(c1 / c0)
    verdicts = [
        str((summary[sc].get(label, {}).get("judgement") or {}).get("verdict", "–")) for sc in noisy
    ]
    sse = max(
        abs(_get(summary, sc, label, a, "steady_state_error_deg") or 0.0)
        for sc in noisy
        for a in AXES
    )
    ratio = f" (×{_times(min(ratios))}–×{_times(max(ratios))})" if ratios else ""
    return (
        f"`{label}`: chattering {_span(r0)} N·m/s without sensor noise, {_span(r1)} N·m/s "
        f"with it{ratio}; with noise the largest steady error is {sse:.2f}° and the flight "
        f"judge says {' / '.join(verdicts)}"
    )


def noise_section(summary: paper.Summary) -> list[str]:
    """The ideal scenarios flown again with sensor noise (``paper.NOISE``): chattering of
    each entry without and with it, one generated sentence each."""
    sentences = [
        (lab, noise_sentence(summary, lab)) for lab in paper.NOISE_LABELS if lab in _labels(summary)
    ]
    sentences = [(lab, t) for lab, t in sentences if t is not None]
    if not sentences:
        return []
    n = paper.NOISE
    lines = [
        "## Sensor noise",
        "",
        f"The ideal scenarios ({', '.join(paper.IDEAL_SET)}) flown again with white noise of "
        f"{math.degrees(n.attitude_noise_rad):g}° standard deviation on each angle and "
        f"{n.gyro_noise_rad_s:g} rad/s on each body rate (seed {n.seed}; scenarios "
        f"`…{paper.NOISE_SUFFIX}` in the tables). Ranges are over the three scenarios and "
        "the three axes.",
        "",
    ]
    lines += [f"- {t}." for _, t in sentences]
    tde = dict(sentences).get("aqcsm-tde")
    base = dict(sentences).get("aqcsm")
    if tde is not None and base is not None:
        r_tde = chattering_range(
            summary, [sc + paper.NOISE_SUFFIX for sc in paper.IDEAL_SET], "aqcsm-tde"
        )
        r_def = chattering_range(
            summary, [sc + paper.NOISE_SUFFIX for sc in paper.IDEAL_SET], "aqcsm"
        )
        assert r_tde is not None and r_def is not None
        lines += [
            "",
            "The time-delay estimate differences the measured σ over one sample, which "
            f"amplifies noise by 1/dt: under this noise `aqcsm-tde` chatters {_span(r_tde)} "
            f"N·m/s, the default `aqcsm` (U̇ variant: U is the integral of the law) "
            f"{_span(r_def)} N·m/s"
            + (
                f", {r_tde[1] / r_def[1]:.0f} times less at the largest."
                if r_def[1] > 0.0 and r_def[1] < r_tde[1]
                else "."
            ),
        ]
    return [*lines, ""]


def _labels(summary: paper.Summary) -> set[str]:
    return {lab for records in summary.values() for lab in records}


def tde_sentence(summary: paper.Summary) -> str:
    """The TDE variant: its eigenvalues at the default b̄ and at b̄ = 1/I, and what it did."""
    from mavctl.airframe import SOLO
    from mavctl.control.stability import tde_eigenvalues, tde_stable
    from sitl_plant.scenario import PAPER_DELTA_I

    nom, _, par = paper.IDEAL_SET
    scale = AqcsmParams().b_bar_scale[0]
    true = np.asarray(SOLO.inertia_kgm2) - np.asarray(PAPER_DELTA_I)
    e_def = tde_eigenvalues(true.tolist(), SOLO.inertia_diag(), (scale,) * 3)
    e_one = tde_eigenvalues(true.tolist(), SOLO.inertia_diag(), (1.0, 1.0, 1.0))

    def fmt(e: Sequence[float]) -> str:
        return " / ".join(f"{v:.2f}" for v in e)

    inside = "inside" if tde_stable(e_def) else "outside"
    return (
        "`aqcsm-tde` (algebraic loop solved with a one-sample time-delay estimate, "
        f"b̄ = {scale:g}/I_ii) {outcome(summary, nom, 'aqcsm-tde')} in {nom} "
        f"({_row(summary, nom, 'aqcsm-tde')}) and {outcome(summary, par, 'aqcsm-tde')} under "
        f"the paper's inertia perturbation ({_row(summary, par, 'aqcsm-tde')}). The TDE loop "
        "needs the eigenvalues of I_true⁻¹·I_nominal/s (b̄ = s/I_ii) in (0, 2): with I0 − ΔI "
        "they are "
        f"{fmt(e_def)} at the default ({inside} the bound) and {fmt(e_one)} with b̄ = 1/I_ii "
        "(`mavctl.control.stability`). Its weakness is sensor noise: the one-sample estimate "
        "differences σ, which amplifies noise by 1/dt"
        + (
            f" ({noisy}; section Sensor noise)."
            if (noisy := noise_sentence(summary, "aqcsm-tde"))
            else "."
        )
    )


def clamp_sentence(summary: paper.Summary, sc: str, label: str) -> str:
    rec = summary.get(sc, {}).get(label)
    alpha = None if rec is None else (rec.get("study") or {}).get("alpha")
    if not alpha:
        return f"({sc} × {label}: no α recorded)"
    parts = [
        f"{a} {100 * (alpha[a]['share_at_clamp'] or 0.0):.0f} %"
        for a in AXES
        if alpha[a]["share_at_clamp"] is not None
    ]
    return f"{label} in {sc}: " + ", ".join(parts)


def _row(summary: paper.Summary, sc: str, label: str) -> str:
    return (
        f"settling s {_axes_line(summary, sc, label, 'settling_time_s')}; "
        f"overshoot % {_axes_line(summary, sc, label, 'overshoot_pct', 1)}; chattering N·m/s "
        f"{_axes_line(summary, sc, label, 'chattering_nm_s', 1)}"
    )


def _deviations_section(summary: paper.Summary) -> list[str]:
    eig = paper.inertia_eigenvalues()
    nom = paper.IDEAL_SET[0]

    def row(sc: str, label: str) -> str:
        return (
            f"`{label}` in {sc}: settling s {_axes_line(summary, sc, label, 'settling_time_s')}; "
            f"overshoot % {_axes_line(summary, sc, label, 'overshoot_pct', 1)}; steady error ° "
            f"{_axes_line(summary, sc, label, 'steady_state_error_deg', 2)}; chattering N·m/s "
            f"{_axes_line(summary, sc, label, 'chattering_nm_s', 0)}; α max "
            f"{_axes_line(summary, sc, label, 'alpha_max', 2)}"
        )

    step_alpha = 200.0 * 0.7 * 1e-3
    dist = paper.IDEAL_SET[1]
    return [
        "## Deviations from the paper, and the evidence for each",
        "",
        "The controller is `mavctl/control/aqcsm.py`; each decision below has a row of the",
        "study flown with the paper's value instead, so the evidence is in the tables above.",
        "",
        "1. **Sign.** With e = Θd − Θ the torque enters σ̇ with a negative sign, so the printed",
        "   U = −αΦ with α > 0 pushes σ away from zero; the law is applied as U = +αΦ.",
        f"   Evidence, the law exactly as printed ({outcome(summary, nom, 'aqcsm[as-printed]')}): "
        f"{row(nom, 'aqcsm[as-printed]')}.",
        "2. **σ̇ (relative degree one).** Eq. 16 needs σ̇, which depends on the U being",
        "   computed. Default (`aqcsm`, = `aqcsm-integral`): the 2-sliding law drives U̇ and U",
        "   is its integral, so α is in N·m/s and U is continuous. Alternatives flown:",
        f"   - `aqcsm-direct` (finite-difference σ̇, as printed but with the sign fixed) "
        f"{outcome(summary, nom, 'aqcsm-direct')}: {row(nom, 'aqcsm-direct')}.",
        f"   - {tde_sentence(summary)}",
        "3. **β = 4 instead of 1.** σ̇ + |σ|^½ mixes units; the hidden coefficient β sets the "
        "convergence speed. With the paper's β = 1: "
        f"{row(nom, 'aqcsm[paper-beta]')}.",
        "4. **ε = 0.02 instead of 0.7 rad/s.** A 10° step starts at σ ≈ 0.82, so with ε = 0.7 "
        "α starts to shrink long before the error is small, and the roll/pitch responses are "
        f"left with a large oscillation and offset: {row(nom, 'aqcsm[paper-eps]')}. With "
        f"both Table 2 values: {row(nom, 'aqcsm[paper-table2]')}.",
        f"5. **α clamped to [αm, αmax]** (αmax = {AqcsmParams().alpha_max[0]:g}, not in the "
        "paper; docs/decisions.md point 5 gives the measurement behind it). Eq. 18 integrated "
        f"with a 1 ms Euler step and ε = 0.7 can lower α by up to ω̄·ε·dt = {step_alpha:.2f} "
        "in one step, while αm is 0.01–0.03: without the lower clamp α would change sign and "
        "with it the control direction. The upper clamp can be moved out of reach with "
        "`--option alpha_max=1e9`. How much of each run the default spends at αmax: "
        f"{clamp_sentence(summary, nom, 'aqcsm')}; {clamp_sentence(summary, dist, 'aqcsm')}.",
        "6. **ΔI applied as I0 − ΔI.** I0 + ΔI taken literally has eigenvalues "
        f"{', '.join(f'{v:.2e}' for v in eig['I0_plus_dI'])} kg·m² (one negative: no rigid "
        "body has it); I0 − ΔI has "
        f"{', '.join(f'{v:.2e}' for v in eig['I0_minus_dI'])} kg·m². The payload (+0.8 kg) "
        "is a point mass at the centre of gravity: it changes the hover thrust, not the "
        "inertia.",
        "7. **Other choices** (documented in the controller): derivative on measurement "
        "(ė = −Θ̇, so a reference step gives no impulse); Φ(0, 0) = 0; the full kinematics "
        "Θ̇ = H⁻¹ω in the controller instead of ω ≈ Θ̇; the 0.5 N·m disturbance acts from "
        "t = 0 (the paper does not say when it starts), so the vehicle holds level against "
        "it before the steps.",
        "",
    ]


def _solo_section(study: paper.Study) -> list[str]:
    summary = study.summary()
    nom, dist, par = paper.SOLO_SET
    lim = None
    rec = summary.get(nom, {}).get("aqcsm") or summary.get(dist, {}).get("aqcsm")
    if rec is not None:
        lim = (rec.get("study") or {}).get("torque_limit_nm")
    lim_text = (
        ""
        if lim is None
        else f" ({lim[0]:.2f}, {lim[1]:.2f}, {lim[2]:.3f}) N·m on roll, pitch, yaw"
    )
    lines = [
        "## Real Solo actuators (`-solo` scenarios)",
        "",
        "The `-solo` runs go through the X mixer with motor thrust limits, first-order motor "
        "lag and roll/pitch-before-yaw priority (`--output motors`), with the airframe "
        "calibrated from the Solo's log (`mavctl.calibration`: F_max from MOT_THST_HOVER, c "
        "fitted on its yaw turns). The controllers clamp to the single-axis authority at "
        f"hover thrust{lim_text}.",
    ]
    if lim is not None:
        lines[-1] += " " + yaw_authority_sentence(lim[2], 0.5)
    if summary.get(dist):
        lines.append(disturbance_solo_sentence(summary, dist))
        for label in ("aqcsm", "smc", "pid"):
            r = summary[dist].get(label)
            if r is None or not r.get("axes"):
                continue
            m = r["axes"]["yaw"]
            mix = (r.get("study") or {}).get("mixer_saturation_fraction") or {}
            arr = study.arrays(dist, label)
            spin = (
                ""
                if arr is None
                else f", yaw rate at the end {np.degrees(arr['rate_rad_s'][-1, 2]):.0f} °/s"
            )
            lines.append(
                f"- `{label}` in {dist}: yaw controller saturated "
                f"{100 * (m['saturation_fraction'] or 0):.0f} % of the time, mixer cut yaw in "
                f"{100 * mix.get('yaw', 0.0):.0f} % of the commands, final yaw error "
                f"{_n(m['steady_state_error_deg'], 1)}°{spin}; roll/pitch steady error "
                f"{_n(r['axes']['roll']['steady_state_error_deg'], 1)}° / "
                f"{_n(r['axes']['pitch']['steady_state_error_deg'], 1)}°."
            )
    lines += ["", hover_sentence(summary, par), ""]
    return lines


def yaw_authority_sentence(yaw_authority_nm: float, disturbance_nm: float) -> str:
    if yaw_authority_nm < disturbance_nm:
        return (
            f"The Solo's yaw authority at hover ({yaw_authority_nm:.3f} N·m) is below the "
            f"{disturbance_nm:g} N·m yaw disturbance of the second scenario, so no controller "
            "can hold yaw there."
        )
    return (
        f"The Solo's yaw authority at hover ({yaw_authority_nm:.3f} N·m) covers the "
        f"{disturbance_nm:g} N·m yaw disturbance of the second scenario."
    )


def disturbance_solo_sentence(summary: paper.Summary, sc: str) -> str:
    """How many rows the judge failed in ``sc``, and the range of their roll/pitch errors."""
    rows = {k: v for k, v in summary.get(sc, {}).items() if v.get("axes")}
    failed = [k for k, v in rows.items() if (v.get("judgement") or {}).get("verdict") == "failed"]
    errs = [
        rows[k]["axes"][a]["steady_state_error_deg"]
        for k in failed
        for a in ("roll", "pitch")
        if rows[k]["axes"][a]["steady_state_error_deg"] is not None
    ]
    spread = (
        "" if not errs else f"; their final roll/pitch errors span {min(errs):.1f}–{max(errs):.1f}°"
    )
    return f"In `{sc}` the flight judge says failed for {len(failed)} of {len(rows)} rows{spread}."


def hover_sentence(summary: paper.Summary, sc: str) -> str:
    """The collective the bridge sent in ``sc`` (the loaded vehicle's weight) and the
    authority it leaves."""
    rec = summary.get(sc, {}).get("aqcsm")
    study_block = {} if rec is None else (rec.get("study") or {})
    thrust = study_block.get("hover_thrust_n")
    lim = study_block.get("torque_limit_nm")
    if thrust is None or lim is None:
        return f"({sc} × aqcsm was not run.)"
    return (
        '"saturation" is the controller\'s clamp at the authority; "mixer sat." is the '
        "fraction of commands the bridge's inverse mixer could not deliver as asked "
        "(computed with the same mixer and hover thrust the bridge used). In "
        f"`{sc}` the bridge sends the loaded vehicle's hover thrust, {thrust:.2f} N "
        f"(standing in for an ideal altitude loop), which leaves ({lim[0]:.2f}, {lim[1]:.2f}, "
        f"{lim[2]:.3f}) N·m of single-axis authority."
    )


def pid_clamp_share(summary: paper.Summary, sc: str, label: str = "pid") -> list[float] | None:
    rec = summary.get(sc, {}).get(label)
    if rec is None or not rec.get("axes"):
        return None
    return [float(rec["axes"][a]["saturation_fraction"] or 0.0) for a in AXES]


def _pid_section(summary: paper.Summary) -> list[str]:
    from mavctl.airframe import SOLO, normalised_full_scale_nm

    nom, dist, _ = paper.IDEAL_SET
    nom_solo = paper.SOLO_SET[0]
    fs = normalised_full_scale_nm(SOLO)
    lines = [
        "## How the PID's output becomes torque",
        "",
        "The ArduCopter rate loop outputs a normalised command. ArduCopter's mixer "
        "(`AP_MotorsMatrix::normalise_rpy_factors`) scales its motor factors to ±0.5, so ±1 "
        f"asks for 2·a·F_max = {fs[0]:.2f} N·m on roll and pitch and 2·c·F_max = "
        f"{fs[2]:.3f} N·m on yaw (F_max = {SOLO.motor_max_thrust_n:.2f} N from the Solo "
        "log's MOT_THST_HOVER), with or without payload; the output path then clamps "
        "(`mavctl.airframe.normalised_full_scale_nm`, docs/pid.md). The same mapping holds "
        "with ideal torque input.",
        f"- `pid` in {nom}: settling s {_axes_line(summary, nom, 'pid', 'settling_time_s')}, "
        f"overshoot % {_axes_line(summary, nom, 'pid', 'overshoot_pct', 2)}.",
        f"- `pid` in {nom_solo}: settling s "
        f"{_axes_line(summary, nom_solo, 'pid', 'settling_time_s')}, overshoot % "
        f"{_axes_line(summary, nom_solo, 'pid', 'overshoot_pct', 2)}.",
    ]
    share = pid_clamp_share(summary, dist)
    if share is not None:
        lines.append(
            f"- `pid` in {dist}: its output sits at the clamp "
            + " / ".join(f"{100 * v:.0f}" for v in share)
            + " % of the time (roll / pitch / yaw)"
            + (
                f"; the yaw full scale {fs[2]:.3f} N·m is below the 0.5 N·m disturbance."
                if fs[2] < 0.5
                else "."
            )
        )
    lines.append("")
    return lines


def real_solo_section(real: dict[str, Any] | None) -> list[str]:
    """Sec. 4.4: the real Solo's yaw turns (mavctl.study.solo_yaw), with the smoothness verdict."""
    lines = ["## Sec. 4.4: the real Solo's yaw turns", ""]
    if real is None:
        return [*lines, "Not evaluated: the Solo log was not found (`--solo-log`).", ""]
    verdict = real["verdict"]
    lines += [
        f"Log `{real['log']}`; every controller flies each logged yaw turn on the calibrated "
        "plant (motors, 400 Hz) from the logged initial attitude against the logged demand; "
        "all numbers are taken at the log's own sample times (about 10 Hz), for the logged "
        "flight as for the simulated ones. Smoothness is the total variation of the yaw-rate "
        "tracking error per second (what the paper plots); the simulated torque's chattering "
        "index is given beside it (the log has no torque).",
        "",
        f"**AQCSM smoother than SMC and the real Solo's PID: {verdict['status']}.**",
        "",
    ]
    lines += [f"- {x}" for x in verdict["lines"]]
    lines += [
        "",
        "| turn | flown by | yaw RMS error ° | yaw-rate RMS error °/s | yaw-rate error "
        "variation °/s² | torque chattering N·m/s |",
        "|---|---|---|---|---|---|",
    ]
    for t in real["turns"]:
        for who in ("logged", "aqcsm", "smc", "pid"):
            m = t[who]
            name = "real Solo (logged PID)" if who == "logged" else f"`{who}` (simulated)"
            lines.append(
                f"| {t['turn']} ({t['magnitude_deg']:+.0f}°) | {name} | "
                f"{_n(m.get('rms_error_deg'), 2)} | {_n(m.get('rate_rms_error_deg_s'), 2)} | "
                f"{_n(m.get('rate_error_tv_deg_s2'), 1)} | "
                f"{_n(m.get('torque_chattering_nm_s'), 2)} |"
            )
    lines.append("")
    return lines


def comparison_tables(summary: paper.Summary) -> list[str]:
    """Per scenario, every controller as the paper and ArduCopter set it, then as tuned by
    the same protocol: settling, overshoot, chattering and the judge's envelope."""
    default = [e.label for e in paper.DEFAULT_ENTRIES]
    tuned = [e.label for e in paper.TUNED_ENTRIES]
    lines = [
        "## Every controller × scenario: defaults beside fair-tuned",
        "",
        "Each cell is roll / pitch / yaw. Envelope: the flight judge's largest excursion from "
        "the reference (°, the step being flown does not count); verdict: the flight "
        "judge's. Tuned rows: `mavctl tune` with the same flight budget for every "
        "controller, on training scenarios that are not the paper's (mavctl/study/tune.py).",
        "",
    ]

    def triple(rec: Mapping[str, Any], key: str, digits: int) -> str:
        return " / ".join(_n(rec["axes"][a][key], digits) for a in AXES)

    def envelope(rec: Mapping[str, Any]) -> str:
        env = ((rec.get("judgement") or {}).get("envelope") or {}).get("axes") or {}
        return " / ".join(_n((env.get(a) or {}).get("max_excursion_deg"), 1) for a in AXES)

    for sc, records in summary.items():
        for title, labels in (
            ("as the paper and ArduCopter set them", default),
            ("tuned by the same protocol", tuned),
        ):
            rows = [lab for lab in labels if lab in records and records[lab].get("axes")]
            if not rows:
                continue
            lines += [
                f"**{sc}, {title}**",
                "",
                "| controller | settle s | overshoot % | chattering N·m/s | envelope ° | verdict |",
                "|---|---|---|---|---|---|",
            ]
            for lab in rows:
                rec = records[lab]
                verdict = (rec.get("judgement") or {}).get("verdict", "–")
                lines.append(
                    f"| {lab} | {triple(rec, 'settling_time_s', 2)} | "
                    f"{triple(rec, 'overshoot_pct', 1)} | {triple(rec, 'chattering_nm_s', 1)} | "
                    f"{envelope(rec)} | {verdict} |"
                )
            lines.append("")
    return lines


def report_markdown(
    study: paper.Study, figures: Sequence[Figure], *, command: str = "mavctl paper"
) -> str:
    summary = study.summary()
    cfg = study.config
    lines = [
        "# The paper's simulation study on the mavctl SITL loop",
        "",
        "Hoang, Singh, Phung, Ha, *Adaptive Second-order Sliding Mode Control of UAVs for "
        "Civil Applications* (ISARC 2017), Sec. 4, flown in lockstep against the bundled "
        f"3DR Solo plant (a fresh plant per run, {cfg.control_rate_hz:g} Hz control and "
        f"physics; {ENGINE_TEXT.get(cfg.engine, cfg.engine)}).",
        "",
        f"- command: `{command}`",
        f"- {len(study.matrix_results)} runs ({len(cfg.scenarios)} scenarios × "
        f"{len(cfg.entries)} controllers)"
        + (
            f" and {noise_runs} with sensor noise (section Sensor noise)"
            if (noise_runs := len(study.results) - len(study.matrix_results))
            else ""
        )
        + f", {cfg.jobs} units of work at a time, {study.wall_s:.1f} s wall "
        "time for the runs" + (" — **interrupted, incomplete**" if study.interrupted else ""),
        "- settling: 2 % band; overshoot in % of the step; sse: mean |error| over the last "
        "0.5 s; chattering index: total variation of the commanded torque per second; α in "
        "N·m/s for the U̇ variant, N·m for `-tde`/`-direct`; reach: time for |σ| to enter 2 % "
        "of its peak for good. Each axis is measured from its own step (roll/pitch 0.5 s, "
        "yaw 2 s).",
        "",
        "Controllers:",
        "",
    ]
    lines += [f"- `{e.label}`: {e.description}" for e in cfg.entries]
    lines += ["", "## Verdicts", ""]
    lines += [
        "A claim **holds** if the law exactly as printed (`aqcsm[as-printed]`) meets the "
        "criterion; it **holds only with a stated deviation** if the project's default "
        "`aqcsm` meets it, and the rows in between say which deviation it needs; it "
        "**fails** if the default does not meet it. The criteria are fixed numbers stated "
        "with each claim.",
        "",
    ]
    for set_name, sets in paper.SCENARIO_SETS.items():
        if any(s in summary for s in sets):
            lines += _verdict_section(summary, set_name)
            lines += _targets_section(summary, set_name)
    lines += _deviations_section(summary)
    if any(s in summary for s in paper.SOLO_SET):
        lines += _solo_section(study)
    lines += _pid_section(summary)
    if any(s in summary for s in paper.SOLO_SET):
        lines += real_solo_section(study.real_solo)
    lines += noise_section(summary)
    lines += comparison_tables(summary)
    lines += ["## Tables", ""]
    for sc, records in summary.items():
        lines += [f"### {sc}", "", *scenario_table(dict(records)), ""]
    lines += ["## Figures", ""]
    for f in figures:
        lines += [f"![{f.caption}]({f.file})", "", f"*{f.caption}*", ""]
    return "\n".join(lines) + "\n"


# --- a small Markdown subset to HTML (the report's own constructs only) --------------------

_INLINE = [
    (re.compile(r"`([^`]+)`"), r"<code>\1</code>"),
    (re.compile(r"\*\*([^*]+)\*\*"), r"<strong>\1</strong>"),
    (re.compile(r"(?<![\w*])\*([^*]+)\*(?![\w*])"), r"<em>\1</em>"),
]


def _inline(text: str) -> str:
    out = html.escape(text, quote=False)
    for pattern, repl in _INLINE:
        out = pattern.sub(repl, out)
    return out


def report_html(markdown: str, folder: Path) -> str:
    """The Markdown report as one HTML file, images inlined from ``folder`` as base64."""
    body: list[str] = []
    in_list = False
    table: list[str] = []
    paragraph: list[str] = []  # the lines of the paragraph being read (Markdown wraps them)

    def flush_paragraph() -> None:
        if paragraph:
            body.append(f"<p>{_inline(' '.join(paragraph))}</p>")
            paragraph.clear()

    def flush_table() -> None:
        if not table:
            return
        rows = [r.strip().strip("|").split("|") for r in table if not re.match(r"^\|[-|]+\|$", r)]
        body.append("<table>")
        for k, cells in enumerate(rows):
            tag = "th" if k == 0 else "td"
            body.append(
                "<tr>" + "".join(f"<{tag}>{_inline(c.strip())}</{tag}>" for c in cells) + "</tr>"
            )
        body.append("</table>")
        table.clear()

    for raw in markdown.splitlines():
        line = raw.rstrip()
        if paragraph and line and not line.startswith(("|", "#", "![", "- ")):
            paragraph.append(line.strip())  # a wrapped line continues its paragraph
            continue
        flush_paragraph()
        if line.startswith("|"):
            table.append(line)
            continue
        flush_table()
        item = re.match(r"^\s*(?:-|\d+\.) (.*)$", line)
        if item:
            if not in_list:
                body.append("<ul>")
                in_list = True
            body.append(f"<li>{_inline(item.group(1))}</li>")
            continue
        if in_list and line.startswith("  "):
            body[-1] = body[-1].removesuffix("</li>") + " " + _inline(line.strip()) + "</li>"
            continue
        if in_list:
            body.append("</ul>")
            in_list = False
        img = re.match(r"^!\[(.*)\]\((.*)\)$", line)
        if img:
            data = base64.b64encode((folder / img.group(2)).read_bytes()).decode("ascii")
            body.append(
                f'<img alt="{html.escape(img.group(1))}" src="data:image/png;base64,{data}">'
            )
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{_inline(line[level:].strip())}</h{level}>")
        elif line:
            paragraph.append(line)
    flush_paragraph()
    flush_table()
    if in_list:
        body.append("</ul>")
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em;line-height:1.4}"
        "table{border-collapse:collapse;font-size:12px;margin:0.5em 0}"
        "td,th{border:1px solid #bbb;padding:2px 6px;text-align:left}"
        "th{background:#eee}img{max-width:100%}code{background:#f4f4f4}"
    )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>mavctl paper study</title><style>{style}</style></head><body>\n"
        + "\n".join(body)
        + "\n</body></html>\n"
    )


def write_report(
    study: paper.Study,
    out: Path,
    *,
    command: str = "mavctl paper",
    progress: Callable[[str], None] | None = None,
) -> list[Path]:
    """summary.json, the figures, report.md and report.html into ``out``; the paths written.

    ``progress`` is told the name of each file as it is written."""
    out.mkdir(parents=True, exist_ok=True)
    paper.write_json(out / "summary.json", study.summary())
    if progress is not None:
        progress("summary.json")
    extra = []
    if study.real_solo is not None:
        paper.write_json(out / "real_solo.json", study.real_solo)
        extra.append(out / "real_solo.json")
    figures = write_figures(study, out, progress)
    md = report_markdown(study, figures, command=command)
    (out / "report.md").write_text(md, encoding="utf-8")
    (out / "report.html").write_text(report_html(md, out), encoding="utf-8")
    return [out / "summary.json", out / "report.md", out / "report.html", *extra] + [
        out / f.file for f in figures
    ]
