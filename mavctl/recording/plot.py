"""``mavctl plot RUN_DIR``: look at one run without Foxglove.

Reads a run folder (``run.mcap``, ``metrics.json``, ``manifest.json``) and writes beside
them ``plot.png`` (angles against the reference, body rates, torques, the adaptive gains,
the link's loop rate and latency) and ``plot.html`` (the figure, the verdict and its
reasons, the per-axis metrics, the link statistics and the run's events), both
self-contained. A folder of a run flown with ``--no-record`` has no ``run.mcap``: the
command says so and draws nothing.
"""

from __future__ import annotations

import argparse
import base64
import html
import io
import json
import math
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavctl.atomic import write_bytes_atomic, write_text_atomic
from mavctl.errors import InputError

AXES = ("roll", "pitch", "yaw")
DEG = 180.0 / math.pi


class PlotError(InputError):
    """The run folder cannot be drawn (missing or unreadable files)."""


@dataclass
class Series:
    """Columns read from one run.mcap (lists of floats; NaN where a value was null)."""

    t_s: list[float] = field(default_factory=list)
    ref_deg: dict[str, list[float]] = field(default_factory=lambda: {a: [] for a in AXES})
    angle_deg: dict[str, list[float]] = field(default_factory=lambda: {a: [] for a in AXES})
    torque_nm: dict[str, list[float]] = field(default_factory=lambda: {a: [] for a in AXES})
    alpha: dict[str, list[float]] = field(default_factory=lambda: {a: [] for a in AXES})
    saturated: dict[str, list[bool]] = field(default_factory=lambda: {a: [] for a in AXES})
    rate_t_s: list[float] = field(default_factory=list)
    rate_deg_s: dict[str, list[float]] = field(default_factory=lambda: {a: [] for a in AXES})
    link_t_s: list[float] = field(default_factory=list)
    steps_per_s: list[float] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    events: list[tuple[float, str, str]] = field(default_factory=list)


def _f(value: Any) -> float:
    return float(value) if isinstance(value, (int, float)) else math.nan


def _messages(path: Path) -> Iterator[tuple[str, int, dict[str, Any]]]:
    from mcap.reader import make_reader

    try:
        with path.open("rb") as fh:
            reader = make_reader(fh)
            for _schema, channel, message in reader.iter_messages():
                try:
                    data = json.loads(message.data)
                except ValueError:
                    continue
                if isinstance(data, dict):
                    yield channel.topic, message.log_time, data
    except OSError as exc:
        raise PlotError(f"cannot read {path}: {exc.strerror or exc}") from None
    except Exception as exc:  # the mcap reader raises its own types on damage
        raise PlotError(
            f"{path} is damaged ({type(exc).__name__}: {exc}); "
            f"`mavctl recover {path} fixed.mcap` rebuilds what it holds"
        ) from None


def read_series(path: Path) -> Series:
    """The plotted columns of a run.mcap, in scenario time (s)."""
    s = Series()
    t0_us: float | None = None
    first_log_ns: int | None = None
    for topic, log_ns, data in _messages(path):
        if first_log_ns is None:
            first_log_ns = log_ns
        if topic == "/controller":
            s.t_s.append(_f(data.get("t_s")))
            for a in AXES:
                ax = data.get(a) or {}
                ref = _f(ax.get("ref_rad"))
                err = _f(ax.get("error_rad"))
                s.ref_deg[a].append(ref * DEG)
                s.angle_deg[a].append((ref - err) * DEG)
                s.torque_nm[a].append(_f(ax.get("torque_nm")))
                s.alpha[a].append(_f(ax.get("alpha")))
                s.saturated[a].append(bool(ax.get("saturated")))
        elif topic == "/telemetry/attitude":
            t_ms = _f(data.get("time_boot_ms"))
            if t0_us is None and math.isfinite(t_ms):
                t0_us = t_ms * 1e3
            rate = data.get("rate_frd_rad_s") or {}
            s.rate_t_s.append((t_ms * 1e3 - (t0_us or 0.0)) * 1e-6)
            for a, k in zip(AXES, ("x", "y", "z"), strict=True):
                s.rate_deg_s[a].append(_f(rate.get(k)) * DEG)
        elif topic == "/link/stats":
            s.link_t_s.append((log_ns - first_log_ns) * 1e-9)
            s.steps_per_s.append(_f(data.get("steps_per_s")))
            s.latency_ms.append(_f(data.get("latency_ms_mean")))
        elif topic == "/events":
            s.events.append(
                (
                    (log_ns - first_log_ns) * 1e-9,
                    str(data.get("kind", "")),
                    str(data.get("text", "")),
                )
            )
    return s


def _load_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise PlotError(f"cannot read {path}: {exc}") from None
    return data if isinstance(data, dict) else {}


def verdict_of(metrics: dict[str, Any]) -> tuple[str, list[str]]:
    """The run's verdict and reasons from metrics.json (``judgement``), or what is known."""
    judgement = metrics.get("judgement")
    if isinstance(judgement, dict) and judgement.get("verdict"):
        reasons = [str(r) for r in judgement.get("reasons") or []]
        return str(judgement["verdict"]), reasons
    if metrics.get("interrupted"):
        return "interrupted", ["the run was interrupted before the scenario ended"]
    return "not judged", ["metrics.json holds no judgement (a run of an older mavctl)"]


def draw(series: Series, title: str, verdict: str) -> bytes:
    """The figure as PNG bytes (matplotlib, Agg, no pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 12), dpi=90, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.subplots(5, 3, squeeze=False)
    for row in grid[1:4]:  # scenario time; the link row is wall time
        for j, ax in enumerate(row):
            ax.sharex(grid[0][j])
    t = series.t_s
    for j, a in enumerate(AXES):
        ax = grid[0][j]
        ax.plot(t, series.ref_deg[a], "k--", lw=1, label="reference")
        ax.plot(t, series.angle_deg[a], "C0", lw=1.2, label="measured")
        ax.set_title(f"{a} (deg)")
        ax.grid(alpha=0.3)
        ax = grid[1][j]
        ax.plot(series.rate_t_s, series.rate_deg_s[a], "C1", lw=1)
        ax.set_title(f"{a} rate (deg/s)")
        ax.grid(alpha=0.3)
        ax = grid[2][j]
        ax.plot(t, series.torque_nm[a], "C2", lw=1)
        sat = [
            v if s else math.nan
            for v, s in zip(series.torque_nm[a], series.saturated[a], strict=True)
        ]
        if any(series.saturated[a]):
            ax.plot(t, sat, "r.", ms=2, label="saturated")
        ax.set_title(f"{a} torque (N·m)")
        ax.grid(alpha=0.3)
        ax = grid[3][j]
        if any(math.isfinite(v) for v in series.alpha[a]):
            ax.plot(t, series.alpha[a], "C3", lw=1)
            ax.set_title(f"{a} adaptive gain α")
        else:
            ax.text(0.5, 0.5, "no adaptive gain", ha="center", va="center", transform=ax.transAxes)
            ax.set_title(f"{a} α")
        ax.grid(alpha=0.3)
    grid[0][0].legend(loc="best", fontsize=8, framealpha=0.6)
    ax = grid[4][0]
    ax.plot(series.link_t_s, series.steps_per_s, "C4", lw=1)
    ax.set_title("control steps per wall second")
    ax.set_xlabel("wall time since start (s)")
    ax.grid(alpha=0.3)
    ax = grid[4][1]
    ax.plot(series.link_t_s, series.latency_ms, "C5", lw=1)
    ax.set_title("mean latency telemetry→command (ms)")
    ax.set_xlabel("wall time since start (s)")
    ax.grid(alpha=0.3)
    ax = grid[4][2]
    ax.axis("off")
    lines = [f"verdict: {verdict}"] + [
        f"{t:6.2f} s  {k}: {x}"[:60] for t, k, x in series.events[:14]
    ]
    ax.text(0.0, 1.0, "\n".join(lines), va="top", family="monospace", fontsize=8)
    for j in range(3):
        grid[3][j].set_xlabel("scenario time (s)")
    fig.suptitle(title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _axes_table(metrics: dict[str, Any]) -> str:
    axes = metrics.get("axes")
    if not isinstance(axes, dict):
        return "<p>no per-axis metrics</p>"
    keys: list[str] = []
    for m in axes.values():
        if isinstance(m, dict):
            keys += [k for k in m if k not in keys and not isinstance(m[k], (dict, list))]
    head = "".join(f"<th>{html.escape(k)}</th>" for k in ["axis", *keys])
    rows = []
    for name, m in axes.items():
        if not isinstance(m, dict):
            continue
        cells = [f"<td>{html.escape(str(name))}</td>"]
        for k in keys:
            v = m.get(k)
            text = f"{v:.4g}" if isinstance(v, float) else ("–" if v is None else str(v))
            cells.append(f"<td>{html.escape(text)}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>"


def page(title: str, png: bytes, metrics: dict[str, Any], series: Series) -> str:
    verdict, reasons = verdict_of(metrics)
    img = base64.b64encode(png).decode()
    reason_items = "".join(f"<li>{html.escape(r)}</li>" for r in reasons) or "<li>none</li>"
    link = json.dumps({k: metrics[k] for k in ("loop", "link", "health") if k in metrics}, indent=2)
    events = "".join(
        f"<tr><td>{t:.3f}</td><td>{html.escape(k)}</td><td>{html.escape(x)}</td></tr>"
        for t, k, x in series.events
    )
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;margin:1.5em;max-width:1200px}}
table{{border-collapse:collapse;font-size:0.9em}}td,th{{border:1px solid #ccc;padding:2px 6px}}
.verdict{{font-size:1.3em;font-weight:bold}}img{{max-width:100%}}</style></head><body>
<h1>{html.escape(title)}</h1>
<p class="verdict">verdict: {html.escape(verdict)}</p><ul>{reason_items}</ul>
<img alt="run figure" src="data:image/png;base64,{img}">
<h2>Per-axis metrics</h2>{_axes_table(metrics)}
<h2>Loop and link</h2><pre>{html.escape(link)}</pre>
<h2>Events</h2><table><tr><th>wall s</th><th>kind</th><th>text</th></tr>{events}</table>
</body></html>
"""


def plot_run(folder: Path) -> list[Path]:
    """Write plot.png and plot.html into ``folder``; the paths written."""
    if not folder.is_dir():
        raise PlotError(f"{folder} is not a run folder")
    mcap_path = folder / "run.mcap"
    metrics = _load_json(folder / "metrics.json")
    if not mcap_path.is_file():
        hint = " (the run was flown with --no-record)" if metrics else ""
        raise PlotError(f"{folder} has no run.mcap to draw{hint}")
    series = read_series(mcap_path)
    if not series.t_s:
        raise PlotError(f"{mcap_path} holds no controller steps to draw")
    verdict, _ = verdict_of(metrics)
    title = (
        " | ".join(
            str(metrics[k]) for k in ("scenario", "controller", "output", "timing") if k in metrics
        )
        or folder.name
    )
    png = draw(series, title, verdict)
    out_png = folder / "plot.png"
    out_html = folder / "plot.html"
    write_bytes_atomic(out_png, png)
    write_text_atomic(out_html, page(title, png, metrics, series))
    return [out_png, out_html]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="mavctl plot",
        description="Draw one run folder (written by mavctl sitl / run / replay --bridge) "
        "into plot.png and plot.html beside its files: angles against the reference, body "
        "rates, torques, the adaptive gains, loop rate and latency, the verdict and events.",
    )
    p.add_argument("run_dir", type=Path, help="the run folder (holds run.mcap, metrics.json)")
    args = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        paths = plot_run(args.run_dir)
    except PlotError as exc:
        print(f"mavctl plot: {exc}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0
