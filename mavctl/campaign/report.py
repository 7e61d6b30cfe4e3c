"""What a campaign found: ``summary.json`` and its figures.

Success rates count the runs a controller could be judged on: samples whose plant is
invalid (a non-positive-definite inertia, a payload the motors cannot lift) are counted
apart, as ``invalid``, and so are runs whose faulty link never let the flight finish
(``link failed``: the handshake before arming did not get through); neither is a failure
of the controller.

Figures (matplotlib, drawn on ``Figure`` objects with the Agg canvas; no pyplot state):
- ``success_vs_parameters.png``: success rate against each varied parameter (binned);
- ``metric_distributions.png``: settling time, overshoot, steady error and chattering per
  controller;
- ``envelope-<controller>.png``: success rate over the two envelope parameters.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mavctl.control.base import AXES

if TYPE_CHECKING:
    from mavctl.campaign.spec import CampaignSpec, Row

BINS = 5
ENVELOPE_BINS = 6
# A bin "holds" when at least this fraction of its runs settled.
HOLD_FRACTION = 0.9
INVALID = "invalid plant"
LINK_FAILED = "link failed"
NOT_FLOWN = (INVALID, LINK_FAILED)


def verdict_counts(rows: Sequence[Row]) -> dict[str, int]:
    """How many runs the flight judge found ok, degraded and failed (runs not flown, which
    have no verdict, are not counted)."""
    counts = {"ok": 0, "degraded": 0, "failed": 0}
    for r in rows:
        verdict = r.get("verdict")
        if verdict in counts:
            counts[verdict] += 1
    return counts


def failure_kind(reason: str) -> str:
    """The category of a failure reason ("not settled: roll" -> "not settled")."""
    return reason.split(":", 1)[0] if reason else ""


def flown(row: Row) -> bool:
    """The run was flown and can be judged (neither an invalid plant nor a failed link)."""
    return failure_kind(row["failure"] or "") not in NOT_FLOWN


def stepped_axes(rows: Sequence[Row]) -> list[str]:
    """Axes with a reference step (the ones whose settling decides success)."""
    out = []
    for axis in AXES:
        if any((r.get(f"{axis}_step_deg") or 0.0) != 0.0 for r in rows):
            out.append(axis)
    return out


def _values(rows: Sequence[Row], key: str) -> np.ndarray:
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in rows], dtype=float)


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": None, "p90": None, "max": None}
    return {
        "median": float(np.median(x)),
        "p90": float(np.percentile(x, 90)),
        "max": float(np.max(x)),
    }


def per_run_metrics(rows: Sequence[Row], axes: Sequence[str]) -> dict[str, np.ndarray]:
    """Per run: worst settling time and overshoot over the stepped axes, worst |steady
    error| and mean chattering over all axes."""

    def worst(key: str, over: Sequence[str], absolute: bool = False) -> np.ndarray:
        if not over:
            return np.full(len(rows), np.nan)
        m = np.vstack([_values(rows, f"{a}_{key}") for a in over])
        m = np.abs(m) if absolute else m
        with np.errstate(all="ignore"):
            return np.where(np.all(np.isfinite(m), axis=0), np.max(m, axis=0), np.nan)

    chat = np.vstack([_values(rows, f"{a}_chattering_nm_s") for a in AXES])
    with np.errstate(all="ignore"):
        chat_mean = np.where(np.all(np.isfinite(chat), axis=0), np.mean(chat, axis=0), np.nan)
    return {
        "settling_time_s (worst stepped axis)": worst("settling_time_s", axes),
        "overshoot_pct (worst stepped axis)": worst("overshoot_pct", axes),
        "steady_state_error_deg (worst axis)": worst("steady_state_error_deg", AXES, True),
        "chattering_nm_s (mean of axes)": chat_mean,
    }


def _edges(
    values: np.ndarray, discrete: bool, bounds: tuple[float, float] | None = None
) -> list[tuple[float, float]]:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return []
    if discrete:
        return [(float(v), float(v)) for v in np.unique(finite)]
    lo, hi = bounds if bounds is not None else (float(finite.min()), float(finite.max()))
    if lo == hi:
        return [(lo, hi)]
    e = np.linspace(lo, hi, BINS + 1)
    return [(float(e[i]), float(e[i + 1])) for i in range(BINS)]


def _in_bin(values: np.ndarray, lo: float, hi: float, last: bool) -> np.ndarray:
    if lo == hi:
        return np.asarray(values == lo)
    upper = values <= hi if last else values < hi
    return np.asarray((values >= lo) & upper)


def binned_success(
    rows: Sequence[Row], key: str, discrete: bool, bounds: tuple[float, float] | None = None
) -> list[dict[str, float | int | None]]:
    """Success rate of ``rows`` (valid runs of one controller) in bins of ``key`` (equal
    bins over ``bounds``, else over the values seen; one bin per value when discrete)."""
    x = _values(rows, key)
    ok = np.array([bool(r["settled"]) for r in rows], dtype=bool)
    edges = _edges(x, discrete, bounds)
    out: list[dict[str, float | int | None]] = []
    for i, (lo, hi) in enumerate(edges):
        sel = _in_bin(x, lo, hi, i == len(edges) - 1)
        n = int(sel.sum())
        out.append(
            {
                "low": lo,
                "high": hi,
                "runs": n,
                "settled": int(ok[sel].sum()),
                "success_rate": float(ok[sel].mean()) if n else None,
            }
        )
    return out


def holds_up_to(bins: Sequence[dict[str, Any]]) -> float | None:
    """The upper edge of the last bin, counted from the lowest, of an unbroken run of bins
    with at least HOLD_FRACTION settled (None when even the lowest bin does not hold)."""
    edge = None
    for b in bins:
        rate = b["success_rate"]
        if rate is None or rate < HOLD_FRACTION:
            break
        edge = b["high"]
    return edge


def _bounds(spec: CampaignSpec, key: str) -> tuple[float, float] | None:
    """The range a uniform parameter is drawn from (bins then cover the spec's range)."""
    for p in spec.parameters:
        if p.name == key and p.distribution == "uniform":
            assert p.low is not None and p.high is not None
            return (p.low, p.high)
    return None


def _discrete(spec: CampaignSpec, key: str) -> bool:
    for p in spec.parameters:
        if p.name == key:
            return p.distribution in ("choice", "grid")
    return False


def report_parameters(spec: CampaignSpec) -> list[str]:
    """The columns success is shown against: the varied parameters, and the largest
    disturbance when more than one disturbance axis is varied."""
    names = list(spec.parameter_names)
    if sum(n.startswith("disturbance_") and n.endswith("_nm") for n in names) > 1:
        names.append("disturbance_max_nm")
    return names


def summarise(
    spec: CampaignSpec,
    rows: Sequence[Row],
    samples: int,
    run: dict[str, Any],
    complete: bool,
) -> dict[str, Any]:
    """The ``summary.json`` record of a campaign's result table."""
    axes = stepped_axes(rows)
    done = len({r["sample"] for r in rows})
    invalid_samples = len(
        {r["sample"] for r in rows if failure_kind(r["failure"] or "") == INVALID}
    )
    link_failed_samples = len(
        {r["sample"] for r in rows if failure_kind(r["failure"] or "") == LINK_FAILED}
    )
    controllers: dict[str, Any] = {}
    for c in spec.controllers:
        mine = [r for r in rows if r["controller"] == c]
        valid = [r for r in mine if flown(r)]
        invalid = sum(failure_kind(r["failure"] or "") == INVALID for r in mine)
        settled = sum(bool(r["settled"]) for r in valid)
        failures: dict[str, int] = {}
        for r in valid:
            if not r["settled"]:
                kind = failure_kind(r["failure"] or "")
                failures[kind] = failures.get(kind, 0) + 1
        ok = [r for r in valid if r["settled"]]
        by_param = {
            key: binned_success(valid, key, _discrete(spec, key), _bounds(spec, key))
            for key in report_parameters(spec)
        }
        controllers[c] = {
            "runs": len(mine),
            "invalid": invalid,
            "link_failed": len(mine) - len(valid) - invalid,
            "settled": settled,
            "success_rate": settled / len(valid) if valid else None,
            "failures": dict(sorted(failures.items())),
            "verdicts": verdict_counts(mine),
            "settled_runs": {k: _stats(v) for k, v in per_run_metrics(ok, axes).items()},
            "all_runs": {k: _stats(v) for k, v in per_run_metrics(valid, axes).items()},
            "by_parameter": by_param,
            f"holds_{int(HOLD_FRACTION * 100)}pct_up_to": {
                k: holds_up_to(v) for k, v in by_param.items()
            },
        }
    return {
        "campaign": spec.name,
        "description": spec.description,
        "source": spec.source,
        "fingerprint": spec.fingerprint(),
        "seed": spec.seed,
        "base_scenario": spec.scenario.name,
        "output": spec.output,
        "timing": spec.timing,
        "run_options": spec.run_options(),
        "samples": samples,
        "samples_done": done,
        "complete": complete,
        "invalid_samples": invalid_samples,
        "link_failed_samples": link_failed_samples,
        "stepped_axes": axes,
        "parameters": {p.name: p.describe() for p in spec.parameters},
        "envelope": list(spec.envelope) if spec.envelope else None,
        "run": run,
        "controllers": controllers,
    }


# ---------------------------------------------------------------------------------------
# Figures


def _figure(width: float, height: float) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def write_figures(spec: CampaignSpec, rows: Sequence[Row], folder: Path) -> list[Path]:
    """Draw the campaign's figures into ``folder``; returns their paths (none without
    matplotlib)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return []
    valid = [r for r in rows if flown(r)]
    paths = [
        _success_figure(spec, valid, folder / "success_vs_parameters.png"),
        _metrics_figure(spec, valid, folder / "metric_distributions.png"),
    ]
    if spec.envelope is not None:
        for c in spec.controllers:
            mine = [r for r in rows if r["controller"] == c]
            paths.append(_envelope_figure(spec, c, mine, folder / f"envelope-{c}.png"))
    return paths


def _success_figure(spec: CampaignSpec, rows: Sequence[Row], path: Path) -> Path:
    names = report_parameters(spec)
    cols = min(3, max(1, len(names)))
    nrows = max(1, math.ceil(len(names) / cols))
    fig = _figure(4.2 * cols, 3.0 * nrows)
    axs = fig.subplots(nrows, cols, squeeze=False)
    for k, name in enumerate(names):
        ax = axs[k // cols][k % cols]
        for c in spec.controllers:
            mine = [r for r in rows if r["controller"] == c]
            bins = [
                b
                for b in binned_success(mine, name, _discrete(spec, name), _bounds(spec, name))
                if b["runs"]
            ]
            x = [0.5 * (float(b["low"] or 0.0) + float(b["high"] or 0.0)) for b in bins]
            y = [100.0 * float(b["success_rate"] or 0.0) for b in bins]
            ax.plot(x, y, marker="o", label=c)
        ax.set_xlabel(name)
        ax.set_ylabel("settled, %")
        ax.set_ylim(-5, 105)
        ax.grid(True, alpha=0.3)
    for k in range(len(names), nrows * cols):
        axs[k // cols][k % cols].set_visible(False)
    axs[0][0].legend(fontsize=8, loc="best", framealpha=0.6)
    fig.suptitle(f"{spec.name}: success rate against each varied parameter ({len(rows)} runs)")
    fig.savefig(path, dpi=110)
    return path


def _metrics_figure(spec: CampaignSpec, rows: Sequence[Row], path: Path) -> Path:
    axes = stepped_axes(rows)
    per_c = {
        c: per_run_metrics([r for r in rows if r["controller"] == c], axes)
        for c in spec.controllers
    }
    keys = list(next(iter(per_c.values())).keys()) if per_c else []
    fig = _figure(10.0, 6.5)
    axs = fig.subplots(2, 2, squeeze=False)
    for k, key in enumerate(keys):
        ax = axs[k // 2][k % 2]
        data = []
        labels = []
        for c in spec.controllers:
            v = per_c[c][key]
            v = v[np.isfinite(v)]
            data.append(v if v.size else np.array([np.nan]))
            labels.append(f"{c}\n(n={v.size})")
        ax.boxplot(data, tick_labels=labels, showfliers=True)
        ax.set_title(key, fontsize=10)
        if key.startswith("chattering") or key.startswith("steady"):
            finite = [d for d in data if np.isfinite(d).any() and np.nanmax(d) > 0]
            if finite:
                ax.set_yscale("symlog", linthresh=1e-3 if key.startswith("steady") else 1.0)
        ax.grid(True, alpha=0.3)
    fig.suptitle(
        f"{spec.name}: metric distributions per controller (settling time: runs that settled)"
    )
    fig.savefig(path, dpi=110)
    return path


def _envelope_figure(spec: CampaignSpec, controller: str, rows: Sequence[Row], path: Path) -> Path:
    assert spec.envelope is not None
    kx, ky = spec.envelope
    x, y = _values(rows, kx), _values(rows, ky)
    ok = np.array([bool(r["settled"]) for r in rows], dtype=bool)
    invalid = np.array([not flown(r) for r in rows], dtype=bool)
    fig = _figure(6.4, 5.0)
    ax = fig.subplots()
    good = np.isfinite(x) & np.isfinite(y) & ~invalid
    if good.any():
        bx = _bounds(spec, kx) or (float(np.nanmin(x[good])), float(np.nanmax(x[good])))
        by = _bounds(spec, ky) or (float(np.nanmin(y[good])), float(np.nanmax(y[good])))
        ex = np.linspace(bx[0], bx[1] + 1e-12, ENVELOPE_BINS + 1)
        ey = np.linspace(by[0], by[1] + 1e-12, ENVELOPE_BINS + 1)
        total, _, _ = np.histogram2d(x[good], y[good], bins=(ex, ey))
        hit, _, _ = np.histogram2d(x[good & ok], y[good & ok], bins=(ex, ey))
        with np.errstate(all="ignore"):
            rate = np.where(total > 0, 100.0 * hit / total, np.nan)
        mesh = ax.pcolormesh(ex, ey, rate.T, cmap="RdYlGn", vmin=0, vmax=100, shading="flat")
        fig.colorbar(mesh, ax=ax, label="settled, % of runs in the cell")
        for i in range(ENVELOPE_BINS):
            for j in range(ENVELOPE_BINS):
                if total[i, j]:
                    ax.text(
                        0.5 * (ex[i] + ex[i + 1]),
                        0.5 * (ey[j] + ey[j + 1]),
                        f"{rate[i, j]:.0f}",
                        ha="center",
                        va="center",
                        fontsize=7,
                    )
    ax.scatter(x[good & ok], y[good & ok], s=4, c="k", alpha=0.35, label="settled")
    ax.scatter(x[good & ~ok], y[good & ~ok], s=10, c="k", marker="x", label="failed")
    if invalid.any():
        ax.scatter(x[invalid], y[invalid], s=10, c="0.5", marker="s", label="not flown")
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    ax.legend(fontsize=7, loc="best", framealpha=0.6)
    rate_all = 100.0 * ok[~invalid].mean() if (~invalid).any() else float("nan")
    ax.set_title(f"{spec.name}: {controller}, {rate_all:.1f} % of {int((~invalid).sum())} settled")
    fig.savefig(path, dpi=110)
    return path
