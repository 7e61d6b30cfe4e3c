"""Running a campaign's samples: one sample with each controller, batches in workers, and
the backends that run them (a local process pool, or Dask), surviving lost workers
(``mavctl.campaign`` re-exports every public name).
"""

from __future__ import annotations

import contextlib
import importlib
import math
import multiprocessing
import os
import re
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from mavctl.campaign.spec import (
    LINK_COLUMNS,
    CampaignError,
    CampaignSpec,
    Row,
    Sample,
    build_sample,
    metric_columns,
)
from mavctl.control.base import AXES
from mavctl.metrics import AXIS_METRIC_KEYS
from mavctl.workers import start_worker

BACKENDS = ("local", "dask")
# A run whose final error on any axis is at least this large has lost the attitude.
DIVERGED_ERROR_DEG = 30.0
# Tries of a batch before its samples are run one at a time, alone on the pool.
BATCH_ATTEMPTS = 2
# Largest number of samples in a batch (bounds the work lost to a dying worker).
MAX_BATCH = 8
# Largest batch of samples the batched engine flies together, every controller of a sample
# in the same batch (its traces take about 0.75 MB per vehicle for 5 s at 1 kHz: 500
# samples of three controllers about 1.1 GB).
MAX_ENGINE_BATCH = 500
ENGINES = ("auto", "batch", "scalar")


# ---------------------------------------------------------------------------------------
# Running one sample (in a worker)


def _finite(x: Any) -> float | None:
    if x is None:
        return None
    f = float(x)
    return f if math.isfinite(f) else None


def judge(
    axes: dict[str, dict[str, Any]], settle_within_s: float | None = None, refused: int = 0
) -> tuple[bool, str]:
    """Settled (every stepped axis has a settling time, no later than ``settle_within_s``
    after its step when given) and the failure reason if not. ``refused``: telemetry
    samples the bridge refused as implausible on a link that corrupts nothing, so the
    vehicle's own state was out of range: the run diverged."""
    out_of_range = f"diverged: telemetry out of range ({refused} samples refused)"
    if not axes:
        return False, out_of_range if refused else "no samples"
    diverged = []
    unsettled = []
    late = []
    for axis in AXES:
        m = axes.get(axis, {})
        sse = _finite(m.get("steady_state_error_deg"))
        settling = _finite(m.get("settling_time_s"))
        if sse is None or abs(sse) >= DIVERGED_ERROR_DEG:
            diverged.append(axis)
        elif (_finite(m.get("step_deg")) or 0.0) == 0.0:
            continue
        elif settling is None:
            unsettled.append(axis)
        elif settle_within_s is not None and settling > settle_within_s:
            late.append(f"{axis} {settling:.2f} s")
    if diverged:
        return False, "diverged: " + ", ".join(diverged)
    if refused:
        return False, out_of_range
    if unsettled:
        return False, "not settled: " + ", ".join(unsettled)
    if late:
        return False, f"late: {', '.join(late)} (limit {settle_within_s:g} s)"
    return True, ""


# Exceptions that mean the closed loop's state blew up (the controller diverged, or the
# sampled disturbance overwhelmed it), not a bug: (type, message pattern, what it says).
# Every other exception of a run is recorded as "exception: TYPE: MESSAGE".
BLOW_UPS: tuple[tuple[type[Exception], re.Pattern[str], str], ...] = (
    # sitl_plant.integrator (RK4): the attitude quaternion's norm became inf or nan
    (ValueError, re.compile(r"attitude quaternion degenerated"), "attitude blew up"),
    # sitl_plant.integrator: a non-finite torque or motor command reached the plant
    (
        ValueError,
        re.compile(r"(torque_cmd_frd_nm is|motor \d thrust command is) not finite"),
        "non-finite plant input",
    ),
    # mavctl.airframe.mix_with_limits (the vehicle's mixer): a non-finite torque demand
    (ValueError, re.compile(r"non-finite wrench demand"), "non-finite torque demand"),
    # mavctl.frames.quat_normalize (sensor noise on the attitude): a non-finite attitude
    (ValueError, re.compile(r"cannot normalise quaternion"), "non-finite attitude"),
    # mavctl.frames.euler_rates_from_body_rates (the controllers' kinematics)
    (ValueError, re.compile(r"Euler rates are undefined at pitch"), "pitch reached ±90°"),
    # struct.pack of a float32 field (mavctl.link.codec): a state beyond 3.4e38, or any
    # other float overflow
    (OverflowError, re.compile(""), "state overflow"),
)


def blow_up(exc: BaseException) -> str | None:
    """What ``exc`` says blew up, or None when it is not a numerical blow-up."""
    for kind, pattern, label in BLOW_UPS:
        if type(exc) is kind and pattern.match(str(exc)):
            return label
    return None


def _blank_row(spec: CampaignSpec, sample: Sample, controller: str) -> Row:
    row: Row = {"sample": sample.index, "controller": controller}
    row.update({name: sample.values[name] for name in spec.parameter_names})
    row.update(sample.derived)
    row["settled"] = False
    row["failure"] = ""
    row["verdict"] = None
    row["verdict_reasons"] = ""
    if spec.timing == "realtime":
        row.update(dict.fromkeys(LINK_COLUMNS))
    row.update(dict.fromkeys(metric_columns()))
    return row


def _lost_datagrams(faults: dict[str, dict[str, int]]) -> int:
    return sum(d["lost_random"] + d["lost_burst"] + d["lost_outage"] for d in faults.values())


def run_controller(spec: CampaignSpec, sample: Sample, controller: str) -> Row:
    """Fly ``sample`` with ``controller`` in process; one result row.

    Lockstep: ``mavctl.run.loop.run_inprocess``; realtime: ``mavctl.run.netloop.run_simulated``
    through the sample's link faults, on the simulated clock.
    """
    from mavctl.run.loop import run_inprocess
    from mavctl.run.netloop import SimulationStalled, run_simulated

    row = _blank_row(spec, sample, controller)
    if sample.invalid:
        row["failure"] = f"invalid plant: {sample.invalid}"
        return row  # not flown: no verdict
    link = sample.scenario.link
    try:
        run = run_spec(spec, sample, controller)
        if spec.timing == "realtime":
            net = run_simulated(run, link)
            metrics = net.metrics
            row["link_datagrams_lost"] = _lost_datagrams(net.faults)
            row["control_steps"] = int(metrics["steps"])
        else:
            metrics = run_inprocess(run).metrics
    except SimulationStalled as exc:
        if not link.active:
            raise  # no faults: the loop cannot stall, a bug
        row["failure"] = f"link failed: {exc}"
        return row  # not flown: no verdict
    except Exception as exc:  # a failure of this sample, not of the campaign
        return raised_row(row, exc)
    return fill_row(spec, row, sample, metrics)


def raised_row(row: Row, exc: Exception) -> Row:
    """``row`` for a run that ended with ``exc``: a failure, judged failed."""
    what = blow_up(exc)
    if what is not None:
        row["failure"] = f"diverged: {what} ({exc})"
    else:
        row["failure"] = f"exception: {type(exc).__name__}: {exc}"
    row["verdict"] = "failed"
    row["verdict_reasons"] = row["failure"]
    return row


def run_spec(spec: CampaignSpec, sample: Sample, controller: str) -> Any:
    """The ``RunSpec`` of ``sample`` flown with ``controller``."""
    from mavctl.run.runner import RunSpec

    return RunSpec(
        sample.scenario,
        controller=controller,
        output=spec.output,
        timing=spec.timing,
        control_rate_hz=sample.control_rate_hz,
        physics_rate_hz=max(1000.0, sample.control_rate_hz),
        controller_options=dict(spec.controller_options.get(controller, {})),
        latency_compensation=spec.latency_compensation,
    )


def fill_row(spec: CampaignSpec, row: Row, sample: Sample, metrics: dict[str, Any]) -> Row:
    """``row`` with the metrics of a finished run and the verdict on them."""
    link = sample.scenario.link
    axes = metrics["axes"]
    for axis, m in axes.items():
        for key in AXIS_METRIC_KEYS:
            row[f"{axis}_{key}"] = _finite(m.get(key))
    # The bridge refuses implausible telemetry (non-finite, rates beyond 1000 rad/s); with
    # no corruption on the link, only the vehicle's own state can be that.
    corrupting = link.to_vehicle.corrupt > 0.0 or link.to_bridge.corrupt > 0.0
    refused = 0 if corrupting else int(metrics["link"]["rejected_values"])
    row["settled"], row["failure"] = judge(axes, spec.settle_within_s, refused)
    judgement = metrics.get("judgement") or {}
    row["verdict"] = judgement.get("verdict")
    row["verdict_reasons"] = "; ".join(judgement.get("reasons") or [])
    return row


def batchable(spec: CampaignSpec) -> bool:
    """Whether the batched engine (mavctl.batch) can fly this campaign's samples: lockstep,
    an output it has, and no [link] faults in the spec (a sample with faults of its own
    still takes the message path)."""
    from mavctl.batch.engine import OUTPUTS

    return (
        spec.timing == "lockstep"
        and spec.output in OUTPUTS
        and not spec.scenario.link.active
        and not spec.link_parameters
    )


def run_samples_batched(spec: CampaignSpec, samples: Sequence[Sample]) -> tuple[list[Row], int]:
    """The rows of ``samples`` (every controller), flown together by the batched engine:
    every controller's runs in one batch (one plant for all; each controller steps its own
    consecutive vehicles), per control and physics rate. A run that leaves the batch (or
    cannot join it) is flown alone by ``run_controller``, so its row is the message path's.
    Returns the rows and how many runs the batch flew."""
    from mavctl.batch.engine import fly, supports

    rows: dict[tuple[int, str], Row] = {}
    batched = 0
    groups: dict[Any, list[tuple[Sample, str, Any]]] = {}
    for controller in spec.controllers:
        for sample in samples:
            if sample.invalid:
                continue
            run = run_spec(spec, sample, controller)
            if supports(run) is None:
                key = (run.control_rate_hz, run.physics_rate_hz)
                groups.setdefault(key, []).append((sample, controller, run))
    for group in groups.values():
        flight = fly([run for _, _, run in group])
        for (sample, controller, _), record, exc in zip(
            group, flight.metrics, flight.raised, strict=True
        ):
            row = _blank_row(spec, sample, controller)
            if record is not None:
                rows[(sample.index, controller)] = fill_row(spec, row, sample, record)
            elif exc is not None:  # what its scalar run raises, at the same step
                rows[(sample.index, controller)] = raised_row(row, exc)
            else:
                continue  # flown alone on the message path below
            batched += 1
    out = []
    for sample in samples:
        for controller in spec.controllers:
            done = rows.get((sample.index, controller))
            out.append(done if done is not None else run_controller(spec, sample, controller))
    return out, batched


@dataclass(frozen=True, slots=True)
class CrashOnce:
    """Testing aid: the worker running ``sample`` exits abruptly (``os._exit``) the first time,
    or every time if ``always``; ``marker`` is created before the first exit."""

    sample: int
    marker: str
    always: bool = False


@dataclass(frozen=True, slots=True)
class BatchJob:
    spec: CampaignSpec
    indices: tuple[int, ...]
    crash: CrashOnce | None = None
    batched: bool = False  # fly the samples with the batched engine (mavctl.batch)


@dataclass(frozen=True, slots=True)
class BatchResult:
    indices: tuple[int, ...]
    rows: list[Row]
    run_s: float  # worker wall time spent on the batch
    cpu_s: float = 0.0  # worker CPU time spent on the batch (contention does not inflate it)
    batched_runs: int = 0  # runs the batched engine flew (the others took the message path)


def run_batch(job: BatchJob) -> BatchResult:
    """The rows of a batch of samples (every controller per sample). Runs in a worker."""
    t0 = time.perf_counter()
    c0 = time.process_time()
    rows: list[Row] = []
    samples = []
    for index in job.indices:
        crash = job.crash
        if (
            crash is not None
            and crash.sample == index
            and (crash.always or not os.path.exists(crash.marker))
        ):
            Path(crash.marker).touch()
            os._exit(17)
        samples.append(build_sample(job.spec, index))
    batched = 0
    if job.batched:
        rows, batched = run_samples_batched(job.spec, samples)
    else:
        for sample in samples:
            rows.extend(run_controller(job.spec, sample, c) for c in job.spec.controllers)
    return BatchResult(
        job.indices, rows, time.perf_counter() - t0, time.process_time() - c0, batched
    )


def lost_rows(spec: CampaignSpec, index: int, attempts: int) -> list[Row]:
    """Rows for a sample whose worker died every time it ran it."""
    sample = build_sample(spec, index)
    rows = []
    for c in spec.controllers:
        row = _blank_row(spec, sample, c)
        row["failure"] = f"worker lost: the process died {attempts} times running this sample"
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------
# Backends: submit batches, report finished ones, say when a worker was lost


class WorkerLost(RuntimeError):
    """The worker running a batch died before returning it."""


class Backend(Protocol):
    workers: int
    loss_breaks_all: bool  # a lost worker fails every batch in flight (process pools)

    def submit(self, job: BatchJob) -> Any: ...

    def wait_any(self, handles: Sequence[Any]) -> list[Any]:
        """At least one finished handle of ``handles``."""
        ...

    def result(self, handle: Any) -> BatchResult:
        """The handle's result, or WorkerLost."""
        ...

    def recover(self) -> None:
        """Make the backend usable again after a WorkerLost."""
        ...

    def close(self) -> None: ...


def default_workers() -> int:
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


class LocalBackend:
    """A process pool on this machine (spawned processes, one sample at a time each)."""

    loss_breaks_all = True

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or default_workers()
        self._context = multiprocessing.get_context("spawn")
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.workers, mp_context=self._context, initializer=start_worker
        )

    def submit(self, job: BatchJob) -> Future[BatchResult]:
        return self._pool.submit(run_batch, job)

    def wait_any(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Any) -> BatchResult:
        try:
            result: BatchResult = handle.result()
        except BrokenProcessPool as exc:
            raise WorkerLost(str(exc)) from None
        return result

    def recover(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = self._new_pool()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskBackend:
    """dask.distributed: join ``scheduler``, or start a LocalCluster of ``workers`` processes.

    A LocalCluster's workers run one task at a time (one thread each). Dask reschedules the
    tasks of a worker that dies; a task that keeps killing workers ends as KilledWorker,
    which is reported as WorkerLost.
    """

    loss_breaks_all = False

    def __init__(self, workers: int | None = None, scheduler: str | None = None) -> None:
        try:
            distributed: Any = importlib.import_module("distributed")
        except ImportError:
            raise CampaignError(
                "the dask backend needs dask.distributed: pip install 'mavctl[campaign]'"
            ) from None
        self._distributed = distributed
        self._cluster: Any = None
        if scheduler:
            self._client = distributed.Client(scheduler, timeout="30s")
            info = self._client.scheduler_info()
            n = sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values())
            self.workers = workers or max(1, n)
        else:
            import logging

            self.workers = workers or default_workers()
            self._cluster = distributed.LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=True,
                # on loopback only, and the dashboard on a free port (its default, 8787,
                # may be another program's)
                host="127.0.0.1",
                dashboard_address="127.0.0.1:0",
                silence_logs=logging.ERROR,
            )
            self._client = distributed.Client(self._cluster)

    def submit(self, job: BatchJob) -> Any:
        return self._client.submit(run_batch, job, pure=False)

    def wait_any(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = self._distributed.wait(list(handles), return_when="FIRST_COMPLETED")
        return list(done)

    def result(self, handle: Any) -> BatchResult:
        killed: type[BaseException] = self._distributed.KilledWorker
        try:
            result: BatchResult = handle.result()
        except killed as exc:
            raise WorkerLost(str(exc)) from None
        return result

    def recover(self) -> None:
        pass

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._client.close()
        if self._cluster is not None:
            with contextlib.suppress(Exception):
                self._cluster.close()


def make_backend(name: str, workers: int | None, scheduler: str | None) -> Backend:
    if name == "local":
        if scheduler:
            raise CampaignError("--scheduler is for the dask backend")
        return LocalBackend(workers)
    if name == "dask":
        return DaskBackend(workers, scheduler)
    raise CampaignError(f"backend must be one of {BACKENDS}, not {name!r}")


@dataclass(slots=True)
class _Batch:
    indices: tuple[int, ...]
    attempts: int = 0
    alone: bool = False  # run with nothing else in flight (to find a sample that kills)


def batch_size_for(remaining: int, workers: int, batched: bool = False) -> int:
    """About eight batches per worker, at most MAX_BATCH samples each; with the batched
    engine, one batch per worker of at most MAX_ENGINE_BATCH samples (its cost per vehicle
    falls with the batch size, docs/performance.md)."""
    if batched:
        return max(1, min(MAX_ENGINE_BATCH, math.ceil(remaining / workers)))
    return max(1, min(MAX_BATCH, math.ceil(remaining / (workers * 8))))


def execute(
    backend: Backend,
    spec: CampaignSpec,
    indices: Sequence[int],
    batch_size: int,
    on_done: Callable[[BatchResult], None],
    crash: CrashOnce | None = None,
    batched: bool = False,
) -> int:
    """Run ``indices`` in batches on ``backend``; call ``on_done`` per finished batch.

    Returns how many times a worker was lost. Keeps two batches per worker in flight.
    """
    queue = deque(
        _Batch(tuple(indices[i : i + batch_size])) for i in range(0, len(indices), batch_size)
    )
    inflight: dict[Any, _Batch] = {}
    losses = 0
    while queue or inflight:
        while queue and len(inflight) < 2 * backend.workers:
            if queue[0].alone and inflight:
                break
            b = queue.popleft()
            inflight[backend.submit(BatchJob(spec, b.indices, crash, batched))] = b
            if b.alone:
                break
        lost: list[_Batch] = []
        for handle in backend.wait_any(list(inflight)):
            b = inflight.pop(handle)
            try:
                result = backend.result(handle)
            except WorkerLost:
                lost.append(b)
                continue
            on_done(result)
        if not lost:
            continue
        losses += 1
        if backend.loss_breaks_all:
            # A dead process pool fails every batch in flight: keep what finished, restart.
            if inflight:
                wait(list(inflight))
            for handle, b in list(inflight.items()):
                try:
                    on_done(backend.result(handle))
                except WorkerLost:
                    lost.append(b)
            inflight.clear()
            backend.recover()
        for b in reversed(lost):
            b.attempts += 1
            if b.alone:
                on_done(BatchResult(b.indices, lost_rows(spec, b.indices[0], b.attempts), 0.0))
            elif b.attempts >= BATCH_ATTEMPTS:
                queue.extendleft(_Batch((i,), b.attempts, alone=True) for i in reversed(b.indices))
            else:
                queue.appendleft(b)
    return losses
