"""Robustness campaigns: many in-process runs over sampled scenarios, on a pool or on Dask.

A campaign spec (TOML, bundled under ``mavctl/campaign/bundled/`` or any file) names a base
scenario, the controllers to compare and the parameters to vary, each with a distribution.
Every sample is one scenario drawn from those distributions and flown by every controller
in process: lockstep in ``mavctl.run.loop.run_inprocess`` (the same code and bytes as the UDP
loop, so the same trajectories), or realtime on a simulated clock through the sample's link
faults in ``mavctl.run.netloop.run_simulated`` (the default when link loss, delay or jitter is
varied).

Reproducibility: sample ``i``'s value of parameter ``p`` comes from its own generator,
seeded by ``SeedSequence(seed, spawn_key=(i, crc32(p)))``, and so do its sensor-noise and
link-fault seeds. So a sample does not depend on the number of samples, on the batching, on
the backend or on the number of workers, and adding a parameter to a spec does not change
the values drawn for the others.

Durability: finished batches are appended to ``results.jsonl`` in the output folder (one
row per sample and controller, keyed by the sample index), so an interrupted campaign
resumes from what is on disk; a sample counts as done only when the rows of all its
controllers are there, and rows are deduplicated by (sample, controller). A batch whose
worker dies is sent again; a sample that kills its worker every time is recorded as
"worker lost" instead of stopping the campaign. At the end the rows go to
``results.parquet`` (pyarrow) or ``results.csv``, with ``summary.json`` and figures
(``mavctl.campaign.report``).

The parts: ``mavctl.campaign.spec`` (parameters, specs, sampling), ``mavctl.campaign.execute``
(running samples, batches, backends), ``mavctl.campaign.store`` (manifest, journal,
tables); this module runs a campaign, draws its progress and is ``mavctl campaign``, and
re-exports the public names of the others.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mavctl import accel
from mavctl.campaign.execute import (
    BACKENDS,
    BATCH_ATTEMPTS,
    BLOW_UPS,
    DIVERGED_ERROR_DEG,
    ENGINES,
    MAX_BATCH,
    MAX_ENGINE_BATCH,
    Backend,
    BatchJob,
    BatchResult,
    CrashOnce,
    DaskBackend,
    LocalBackend,
    WorkerLost,
    batch_size_for,
    batchable,
    blow_up,
    default_workers,
    execute,
    judge,
    lost_rows,
    make_backend,
    run_batch,
    run_controller,
)
from mavctl.campaign.spec import (
    DERIVED_COLUMNS,
    DISTRIBUTIONS,
    LINK_COLUMNS,
    LINK_FIELDS,
    PARAMETERS,
    CampaignError,
    CampaignSpec,
    Parameter,
    ParameterKind,
    Row,
    Sample,
    build_sample,
    bundled_campaigns,
    check_samples,
    columns,
    link_seed,
    load_campaign,
    metric_columns,
    parse_campaign,
    sample_parameters,
)
from mavctl.campaign.store import (
    JOURNAL,
    MANIFEST,
    Journal,
    done_samples,
    have_pyarrow,
    prepare_folder,
    read_journal,
    read_table,
    sorted_rows,
    write_table,
)
from mavctl.exitcodes import ExitCode
from mavctl.run.runner import TIMINGS

__all__ = [
    "BACKENDS",
    "BATCH_ATTEMPTS",
    "BLOW_UPS",
    "DERIVED_COLUMNS",
    "DISTRIBUTIONS",
    "DIVERGED_ERROR_DEG",
    "ENGINES",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "JOURNAL",
    "LINK_COLUMNS",
    "LINK_FIELDS",
    "MANIFEST",
    "MAX_BATCH",
    "MAX_ENGINE_BATCH",
    "PARAMETERS",
    "TIMINGS",
    "Backend",
    "BatchJob",
    "BatchResult",
    "CampaignError",
    "CampaignResult",
    "CampaignSpec",
    "CrashOnce",
    "DaskBackend",
    "Journal",
    "LocalBackend",
    "Parameter",
    "ParameterKind",
    "Progress",
    "Row",
    "Sample",
    "WorkerLost",
    "add_arguments",
    "batch_size_for",
    "batchable",
    "blow_up",
    "build_sample",
    "bundled_campaigns",
    "columns",
    "command",
    "default_workers",
    "done_samples",
    "execute",
    "have_pyarrow",
    "iter_samples",
    "judge",
    "link_seed",
    "load_campaign",
    "lost_rows",
    "make_backend",
    "metric_columns",
    "parse_campaign",
    "prepare_folder",
    "read_journal",
    "read_table",
    "run_batch",
    "run_campaign",
    "run_controller",
    "sample_parameters",
    "sorted_rows",
    "summary_line",
    "write_table",
]


# ---------------------------------------------------------------------------------------
# Progress


class Progress:
    """A one-line progress bar on a stream: samples done, samples/s, time left."""

    WIDTH = 28

    def __init__(self, stream: IO[str] | None, total: int, done: int, label: str) -> None:
        self._stream = stream
        self._total = total
        self._start_done = done
        self._done = done
        self._label = label
        self._t0 = time.perf_counter()
        self._last = -math.inf
        self._tty = bool(stream is not None and stream.isatty())

    def rate(self) -> float:
        dt = time.perf_counter() - self._t0
        return (self._done - self._start_done) / dt if dt > 0 else 0.0

    def advance(self, n: int) -> None:
        self._done += n
        now = time.perf_counter()
        interval = 0.2 if self._tty else 10.0
        if self._done >= self._total or now - self._last >= interval:
            self._last = now
            self._draw()

    def _draw(self) -> None:
        if self._stream is None:
            return
        frac = self._done / self._total if self._total else 1.0
        filled = round(self.WIDTH * frac)
        rate = self.rate()
        left = (self._total - self._done) / rate if rate > 0 else math.inf
        eta = "--:--" if not math.isfinite(left) else f"{int(left // 60)}:{int(left % 60):02d}"
        line = (
            f"{self._label} [{'#' * filled}{'.' * (self.WIDTH - filled)}] "
            f"{self._done}/{self._total} samples, {rate:.2f} samples/s, {eta} left"
        )
        self._stream.write(("\r" + line) if self._tty else (line + "\n"))
        self._stream.flush()

    def close(self) -> None:
        if self._stream is not None and self._tty:
            self._stream.write("\n")
            self._stream.flush()


# ---------------------------------------------------------------------------------------
# A campaign


@dataclass(frozen=True, slots=True)
class CampaignResult:
    folder: Path
    table: Path | None
    rows: list[Row]
    summary: dict[str, Any]
    complete: bool
    samples_run: int
    samples_skipped: int
    wall_s: float
    worker_losses: int


def run_campaign(
    spec: CampaignSpec,
    folder: Path,
    *,
    backend: str = "local",
    workers: int | None = None,
    scheduler: str | None = None,
    samples: int | None = None,
    batch_size: int | None = None,
    limit: int | None = None,
    progress: IO[str] | None = None,
    figures: bool = True,
    parquet: bool | None = None,
    crash: CrashOnce | None = None,
    on_batch: Callable[[BatchResult], None] | None = None,
    engine_name: str = "auto",
) -> CampaignResult:
    """Run (or resume) ``spec`` into ``folder`` and write the table, summary and figures.

    ``samples`` overrides the spec's count; ``limit`` runs at most that many new samples and
    stops (the campaign is then incomplete and resumable). ``on_batch`` is called after each
    batch is on disk. ``engine_name``: "auto" flies the samples with the batched engine
    (mavctl.batch) when the campaign allows it, "batch" requires it, "scalar" never uses it
    (the rows are the same either way, only the speed differs).
    """
    if engine_name not in ENGINES:
        raise CampaignError(f"engine must be one of {ENGINES}, not {engine_name!r}")
    batched = engine_name != "scalar" and batchable(spec)
    if engine_name == "batch" and not batched:
        raise CampaignError(
            "the batched engine flies lockstep campaigns without [link] faults, torque or "
            "motors output only"
        )
    n = samples if samples is not None else spec.samples
    if n < 1:
        raise CampaignError("the number of samples must be positive")
    check_samples(n, "--samples")
    prepare_folder(folder, spec)
    journal_path = folder / JOURNAL
    rows, valid = read_journal(journal_path, spec)
    done = done_samples(rows, spec)
    todo = [i for i in range(n) if i not in done]
    skipped = n - len(todo)
    if limit is not None:
        todo = todo[: max(0, limit)]
    run_count = 0
    losses = 0
    t0 = time.perf_counter()
    run_s = 0.0
    cpu_s = 0.0
    batched_runs = 0
    used_workers = 0
    if todo:
        # the backend first: if it cannot start, no journal file is left open
        engine = make_backend(backend, workers, scheduler)
        try:
            journal = Journal(journal_path, valid)
        except BaseException:
            engine.close()
            raise
        bar = Progress(progress, n, skipped, spec.name)
        used_workers = engine.workers
        size = batch_size or batch_size_for(len(todo), engine.workers, batched)

        def on_done(result: BatchResult) -> None:
            nonlocal run_count, run_s, cpu_s, batched_runs
            batched_runs += result.batched_runs
            fresh = [r for r in result.rows if (r["sample"], r["controller"]) not in rows]
            journal.append(fresh)
            for r in fresh:
                rows[(r["sample"], r["controller"])] = r
            run_count += len(result.indices)
            run_s += result.run_s
            cpu_s += result.cpu_s
            bar.advance(len(result.indices))
            if on_batch is not None:
                on_batch(result)

        try:
            losses = execute(engine, spec, todo, size, on_done, crash, batched)
        finally:
            bar.close()
            engine.close()
            journal.close()
    wall = time.perf_counter() - t0
    complete = done_samples(rows, spec) >= set(range(n))
    table_rows = sorted_rows(rows.values(), spec, n)
    run_info = {
        "backend": backend,
        "workers": used_workers,
        "samples_run": run_count,
        "samples_on_disk_before": skipped,
        "wall_s": wall,
        "samples_per_s": run_count / wall if run_count and wall > 0 else None,
        "worker_seconds_per_sample": run_s / run_count if run_count else None,
        "worker_cpu_seconds_per_sample": cpu_s / run_count if run_count else None,
        "worker_losses": losses,
        # the per-step modules compiled (mavctl accel) in this process; workers import the
        # same build (results are the same either way, only the speed differs)
        "compiled_hot_path": accel.state().active,
        # runs flown by the batched engine (mavctl.batch); the rest took the message path
        "engine": "batch" if batched else "scalar",
        "batched_runs": batched_runs,
    }
    from mavctl.campaign.report import summarise, write_figures

    summary = summarise(spec, table_rows, n, run_info, complete)
    table_path: Path | None = None
    if table_rows:
        table_path = write_table(table_rows, columns(spec), folder, parquet)
        summary["table"] = table_path.name
    if figures and table_rows:
        summary["figures"] = [p.name for p in write_figures(spec, table_rows, folder)]
    tmp = folder / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, folder / "summary.json")
    return CampaignResult(
        folder, table_path, table_rows, summary, complete, run_count, skipped, wall, losses
    )


def iter_samples(spec: CampaignSpec, count: int | None = None) -> Iterator[dict[str, float]]:
    """The parameter values of samples 0, 1, ... (for looking at a spec before running it)."""
    for i in range(spec.samples if count is None else count):
        yield sample_parameters(spec, i)


def summary_line(result: CampaignResult) -> str:
    parts = []
    for name, c in result.summary["controllers"].items():
        v = c["verdicts"]
        parts.append(
            f"{name} {100.0 * (c['success_rate'] or 0.0):.1f} % settled (judge: {v['ok']} ok, "
            f"{v['degraded']} degraded, {v['failed']} failed)"
        )
    state = "complete" if result.complete else "incomplete (run again to resume)"
    rate = result.summary["run"]["samples_per_s"]
    speed = f", {rate:.2f} samples/s" if rate else ""
    return (
        f"{result.summary['campaign']}: {result.summary['samples_done']}/"
        f"{result.summary['samples']} samples {state}{speed}; " + "; ".join(parts)
    )


# ---------------------------------------------------------------------------------------
# Command line (``mavctl campaign``)

EXIT_OK = int(ExitCode.OK)
EXIT_INTERRUPTED = int(ExitCode.INTERRUPTED)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "spec",
        help="bundled campaign name or a TOML file; bundled: " + ", ".join(bundled_campaigns()),
    )
    p.add_argument("--out", type=Path, required=True, help="output folder (resumed if it exists)")
    p.add_argument("--backend", choices=BACKENDS, default="local", help="default local")
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="dask: join this scheduler (tcp://host:8786); default: start a LocalCluster",
    )
    p.add_argument(
        "--workers", type=_positive_int, default=None, help="worker processes (default: CPUs)"
    )
    p.add_argument(
        "--samples", type=_positive_int, default=None, help="override the spec's sample count"
    )
    p.add_argument(
        "--batch-size",
        type=_positive_int,
        default=None,
        help=f"samples per task (default: about 8 tasks per worker, at most {MAX_BATCH}; "
        f"batched engine: one per worker, at most {MAX_ENGINE_BATCH})",
    )
    p.add_argument(
        "--limit",
        type=_positive_int,
        default=None,
        help="run at most this many new samples, then stop (resume later)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument(
        "--allow-failed",
        action="store_true",
        help="exit 0 even when the flight judge says some runs failed (the verdicts are "
        "still in the result table and summary.json)",
    )
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="auto",
        help="auto: fly lockstep samples without link faults N at a time (mavctl.batch), "
        "the others on the message path; scalar: every run on the message path (same rows)",
    )


def command(args: argparse.Namespace) -> int:
    spec = load_campaign(args.spec)
    engine_name = getattr(args, "engine", "auto")
    if not accel.state().active and (engine_name == "scalar" or not batchable(spec)):
        print(
            "mavctl: running the per-step modules from source; `mavctl accel build` compiles "
            "them (about 3x the samples per second, same results)",
            file=sys.stderr,
        )
    try:
        result = run_campaign(
            spec,
            args.out,
            backend=args.backend,
            workers=args.workers,
            scheduler=args.scheduler,
            samples=args.samples,
            batch_size=args.batch_size,
            limit=args.limit,
            progress=sys.stderr,
            figures=not args.no_figures,
            engine_name=engine_name,
        )
    except KeyboardInterrupt:
        print(
            f"mavctl: interrupted; finished batches are in {args.out / JOURNAL}: run the same "
            "command again to resume",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    print(summary_line(result))
    print(f"results: {result.folder}")
    failed = sum(c["verdicts"]["failed"] for c in result.summary["controllers"].values())
    degraded = sum(c["verdicts"]["degraded"] for c in result.summary["controllers"].values())
    if failed or degraded:
        note = " (--allow-failed: exit 0)" if failed and args.allow_failed else ""
        print(
            f"mavctl: flight judge: {failed} runs failed, {degraded} degraded (the verdict "
            f"column of the result table){note}",
            file=sys.stderr,
        )
    if failed and not args.allow_failed:
        return int(ExitCode.FLIGHT_FAILED)
    return EXIT_OK
