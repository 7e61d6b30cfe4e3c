"""The paper's simulation study (Hoang et al. 2017, Sec. 4) on the lockstep loop.

``run_study`` flies every scenario × controller entry against a fresh plant, on the
batched engine by default (``ENGINES``: the runs of one controller stepped together;
``--engine udp`` flies each over MAVLink/UDP against a bundled plant process, with the same
numbers), a few units of work at a time, and keeps each run's ``metrics.json`` record and
trace. ``claim_verdicts`` and ``target_checks`` turn the
summary (``{scenario: {label: record}}``) into a verdict per claim of the paper and a
pass/fail per numeric target; they are pure functions of the summary.

An *entry* is a controller from the registry with an option set and a label: ``aqcsm`` is
the project's default; ``aqcsm[paper-eps]``, ``aqcsm[paper-beta]`` and
``aqcsm[paper-table2]`` put back the paper's ε = 0.7 and/or β = 1; ``aqcsm[as-printed]`` is
Eq. 16 exactly as printed (finite-difference σ̇, the printed sign, Table 2 values), which
the verdicts use as the "holds without deviation" test.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import multiprocessing
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from mavctl.airframe import mix_with_limits
from mavctl.control.base import (
    AXES,
    AxisDiagnostics,
    Command,
    Controller,
    Diagnostics,
    Measurement,
    Reference,
    TraceRow,
)
from mavctl.control.registry import REGISTRY
from mavctl.judge import DEFAULT_THRESHOLDS
from mavctl.outdir import prepare_out
from mavctl.run.runner import (
    RunSpec,
    hover_thrust_n,
    make_session,
    run_metrics,
    torque_limit_for,
    trace_arrays,
)
from mavctl.run.sitl import run_sitl
from mavctl.workers import start_worker
from sitl_plant.scenario import PAPER_DELTA_I, Scenario, SensorNoise, load_scenario

# --- what is run --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Entry:
    """One row of the study: a registry controller, its options, and what it stands for."""

    label: str
    controller: str
    options: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    printed_sign: bool = False  # negate the command: the sign of Eq. 16 as printed


PAPER_TABLE2 = {"epsilon": 0.7, "beta": 1.0}

ENTRIES: tuple[Entry, ...] = (
    Entry("aqcsm", "aqcsm", {}, "AQCSM, U̇ variant, β = 4, ε = 0.02 (project default)"),
    Entry("aqcsm[paper-eps]", "aqcsm", {"epsilon": 0.7}, "default with the paper's ε = 0.7"),
    Entry("aqcsm[paper-beta]", "aqcsm", {"beta": 1.0}, "default with the paper's β = 1"),
    Entry(
        "aqcsm[paper-table2]",
        "aqcsm",
        dict(PAPER_TABLE2),
        "U̇ variant with every Table 2 value (ε = 0.7, β = 1)",
    ),
    Entry("aqcsm-tde", "aqcsm-tde", {}, "algebraic loop solved with a time-delay estimate"),
    Entry("aqcsm-direct", "aqcsm-direct", {}, "Eq. 16 with finite-difference σ̇ (sign fixed)"),
    Entry(
        "aqcsm[as-printed]",
        "aqcsm-direct",
        dict(PAPER_TABLE2),
        "Eq. 16 as printed: finite-difference σ̇, printed sign, Table 2 values",
        printed_sign=True,
    ),
    Entry("smc", "smc", {}, "first-order SMC, sign (the chattering reference)"),
    Entry("smc-bl", "smc-bl", {}, "first-order SMC, boundary layer φ = 0.15"),
    Entry("pid", "pid", {}, "ArduCopter-style angle P + rate PID, Solo gains"),
)
DEFAULT_ENTRIES = ENTRIES
"""'As the paper and ArduCopter set them' (with the project's stated deviations)."""


def _tuned_entries() -> tuple[Entry, ...]:
    """One entry per controller tuned by ``mavctl tune`` (the shipped mavctl/study/tuned.json)."""
    from mavctl.study.tune import load_tuned

    out = []
    for name, res in load_tuned().get("controllers", {}).items():
        opts = {k: float(v) for k, v in res["options"].items()}
        desc = f"{name} tuned by the same protocol ({res['command']})"
        out.append(Entry(f"{name}[tuned]", name, opts, desc))
    return tuple(out)


TUNED_ENTRIES = _tuned_entries()
"""'Tuned by the same protocol': the same budget of training flights for every controller."""
ENTRIES = DEFAULT_ENTRIES + TUNED_ENTRIES
ENTRY_BY_LABEL = {e.label: e for e in ENTRIES}
QUICK_LABELS = ("aqcsm", "smc", "pid")

IDEAL_SET = ("paper-nominal", "paper-disturbance", "paper-parametric")
SOLO_SET = ("paper-nominal-solo", "paper-disturbance-solo", "paper-parametric-solo")
SCENARIO_SETS: dict[str, tuple[str, str, str]] = {"ideal": IDEAL_SET, "solo": SOLO_SET}
SET_TITLES = {
    "ideal": "ideal torque input (the paper's setting)",
    "solo": "real Solo actuators (X mixer, motor limits and lag, roll/pitch priority)",
}
DEFAULT_SCENARIOS = IDEAL_SET + SOLO_SET
QUICK_SCENARIOS = IDEAL_SET

# Sensor noise (issue: "with 0.1° / 0.01 rad/s sensor noise TDE's chattering rises"): the
# ideal scenarios flown again with white noise of these standard deviations on each angle
# (a small random rotation) and on each body rate, seeded, by the entries below.
NOISE = SensorNoise(attitude_noise_rad=math.radians(0.1), gyro_noise_rad_s=0.01, seed=14)
NOISE_SUFFIX = "+noise"
NOISE_LABELS = (
    "aqcsm",
    "aqcsm-tde",
    "aqcsm-direct",
    "smc-bl",
    "pid",
    "aqcsm[tuned]",
    "aqcsm-tde[tuned]",
    "smc-bl[tuned]",
    "pid[tuned]",
)


def with_noise(scenario: Scenario) -> Scenario:
    """``scenario`` with the study's sensor noise (``NOISE``), named ``<name>+noise``."""
    return replace(
        scenario,
        name=scenario.name + NOISE_SUFFIX,
        description=scenario.description
        + f"; sensor noise {math.degrees(NOISE.attitude_noise_rad):g}° (angles), "
        f"{NOISE.gyro_noise_rad_s:g} rad/s (rates), seed {NOISE.seed}",
        sensors=NOISE,
    )


def entry_for(name: str) -> Entry:
    """An entry by label, or a plain registry controller with no options."""
    if name in ENTRY_BY_LABEL:
        return ENTRY_BY_LABEL[name]
    if name in REGISTRY:
        return Entry(name, name, {}, REGISTRY[name][1])
    known = ", ".join(list(ENTRY_BY_LABEL) + [n for n in REGISTRY if n not in ENTRY_BY_LABEL])
    raise ValueError(f"unknown controller or study entry {name!r}; known: {known}")


ENGINES = ("batch", "inprocess", "udp")
"""How the runs are flown. All three fly the same lockstep loop and give the same numbers
(tests/test_paper_engines.py): ``udp`` over MAVLink/UDP against a bundled plant process
per run, ``inprocess`` the same session and vehicle exchanging datagrams in one process
(``mavctl.run.loop.run_inprocess``), ``batch`` the runs of one controller stepped together
(``mavctl.batch``; a run that leaves the batch is flown again in process) where there are
enough of them (``BATCH_MIN_RUNS``), the others in process."""


@dataclass(frozen=True, slots=True)
class StudyConfig:
    scenarios: tuple[str, ...] = DEFAULT_SCENARIOS
    entries: tuple[Entry, ...] = ENTRIES
    jobs: int = 2
    quick: bool = False
    control_rate_hz: float = 1000.0
    engine: str = "batch"
    # fly NOISE_LABELS again on the ideal scenarios with sensor noise (when the whole ideal
    # set and those entries are in the study)
    noise: bool = True

    @staticmethod
    def make(
        scenarios: Sequence[str] | None = None,
        controllers: Sequence[str] | None = None,
        *,
        quick: bool = False,
        jobs: int = 2,
        engine: str = "batch",
    ) -> StudyConfig:
        """Defaults: the whole matrix, or with ``quick`` the ideal scenarios × aqcsm/smc/pid."""
        if jobs < 1:
            raise ValueError("jobs must be at least 1")
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {', '.join(ENGINES)}, not {engine!r}")
        scen = tuple(scenarios) if scenarios else (QUICK_SCENARIOS if quick else DEFAULT_SCENARIOS)
        names = tuple(controllers) if controllers else (QUICK_LABELS if quick else None)
        entries = tuple(entry_for(n) for n in names) if names else ENTRIES
        if len({e.label for e in entries}) != len(entries):
            raise ValueError("a controller is listed twice")
        if len(set(scen)) != len(scen):
            raise ValueError("a scenario is listed twice")
        return StudyConfig(scen, entries, jobs, quick, engine=engine, noise=not quick)


# --- the printed sign ---------------------------------------------------------------------


class PrintedSignController:
    """Wraps a controller and negates its command: U = −α Φ as Eq. 16 is printed.

    With e = Θd − Θ the torque enters σ̇ negatively, so this drives σ away from zero; the
    study runs it to show that the sign had to be changed.
    """

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.name = f"{inner.name}[printed-sign]"
        self.smooth_torque = False

    def reset(self) -> None:
        self.inner.reset()

    def resume(self) -> None:
        """A fresh start after a gap: the printed sign diverges, nothing is worth keeping."""
        self.inner.reset()

    def trace_row(self) -> TraceRow:
        """The inner controller's (σ, σ̇, α and saturation do not change with the sign)."""
        return self.inner.trace_row()

    def update(self, now_s: float, measurement: Measurement, reference: Reference) -> Command:
        tq = self.inner.update(now_s, measurement, reference).torque_frd_nm
        return Command((-tq[0], -tq[1], -tq[2]))

    @property
    def diagnostics(self) -> Diagnostics:
        axes = self.inner.diagnostics.axes()

        def neg(a: AxisDiagnostics) -> AxisDiagnostics:
            return AxisDiagnostics(
                a.error_rad, a.sigma, a.sigma_dot, a.alpha, -a.torque_nm, a.saturated
            )

        return Diagnostics(neg(axes[0]), neg(axes[1]), neg(axes[2]))


# --- running ------------------------------------------------------------------------------


@dataclass(slots=True)
class RunResult:
    scenario: str
    entry: Entry
    record: dict[str, Any]
    arrays: dict[str, np.ndarray]
    interrupted: bool


@dataclass(slots=True)
class Study:
    config: StudyConfig
    results: list[RunResult]
    wall_s: float
    interrupted: bool = False
    # Sec. 4.4 on the real Solo's yaw turns (mavctl.study.solo_yaw), when its log is at hand
    real_solo: dict[str, Any] | None = None

    @property
    def matrix_results(self) -> list[RunResult]:
        """The runs of the scenario × controller matrix (without the sensor-noise runs)."""
        return [r for r in self.results if not r.scenario.endswith(NOISE_SUFFIX)]

    def summary(self) -> dict[str, dict[str, dict[str, Any]]]:
        out: dict[str, dict[str, dict[str, Any]]] = {}
        for r in self.results:
            out.setdefault(r.scenario, {})[r.entry.label] = r.record
        return out

    def arrays(self, scenario: str, label: str) -> dict[str, np.ndarray] | None:
        for r in self.results:
            if r.scenario == scenario and r.entry.label == label:
                return r.arrays
        return None


def spec_for(scenario: Scenario, entry: Entry, control_rate_hz: float = 1000.0) -> RunSpec:
    return RunSpec(
        scenario=scenario,
        controller=entry.controller,
        output=scenario.output or "torque",
        timing="lockstep",
        control_rate_hz=control_rate_hz,
        physics_rate_hz=max(1000.0, control_rate_hz),
        controller_options=dict(entry.options),
    )


def mixer_saturation(spec: RunSpec, torque_nm: np.ndarray) -> dict[str, float] | None:
    """Per axis, the fraction of commands the motor mixer could not deliver (motors output).

    The bridge's inverse mixer (``mix_with_limits``, roll/pitch before yaw) at the hover
    thrust the bridge sends (the loaded vehicle's, ``runner.hover_thrust_n``), applied to
    every command at once (the batched engine's element-wise mixer, the same operations as
    ``mix_with_limits``; equal to it row by row, tests/test_paper.py); None for outputs that
    are not mixed by the bridge.
    """
    from mavctl.airframe import _MIX_TOLERANCE, _mixing
    from mavctl.batch.engine import _mix

    if spec.output != "motors" or torque_nm.size == 0:
        return None
    af = spec.airframe
    hover = hover_thrust_n(spec)
    rows = torque_nm[np.all(np.isfinite(torque_nm), axis=1)]
    n = float(len(torque_nm))
    if rows.size == 0:
        return {AXES[i]: 0.0 for i in range(3)}
    tq = [rows[:, 0].copy(), rows[:, 1].copy(), rows[:, 2].copy()]
    f = _mix(af, tq, np.full(len(rows), hover))
    mixing = _mixing(af)
    scale = mixing.torque_scale
    out: dict[str, float] = {}
    for i in range(3):
        m = mixing.mixer[i]
        achieved = m[0] * f[0] + m[1] * f[1] + m[2] * f[2] + m[3] * f[3]
        demand = tq[i]
        cut = np.abs(achieved - demand) > _MIX_TOLERANCE * (scale + np.abs(demand))
        out[AXES[i]] = int(np.count_nonzero(cut)) / n
    return out


def mixer_saturation_scalar(spec: RunSpec, torque_nm: np.ndarray) -> dict[str, float] | None:
    """``mixer_saturation`` one command at a time through ``mix_with_limits`` (the reference
    the vectorised one is tested against)."""
    if spec.output != "motors" or torque_nm.size == 0:
        return None
    af = spec.airframe
    hover = hover_thrust_n(spec)
    counts = [0, 0, 0]
    for row in torque_nm:
        if not np.all(np.isfinite(row)):
            continue
        mix = mix_with_limits(af, (float(row[0]), float(row[1]), float(row[2])), hover)
        for i in range(3):
            counts[i] += bool(mix.saturated_axes[i])
    n = float(len(torque_nm))
    return {AXES[i]: counts[i] / n for i in range(3)}


def _study_result(
    spec: RunSpec,
    entry: Entry,
    record: dict[str, Any],
    arrays: dict[str, np.ndarray],
    controller: Any,
    interrupted: bool = False,
) -> RunResult:
    """A run's RunResult: its metrics record with the study's own numbers added."""
    record["study"] = {
        "label": entry.label,
        "description": entry.description,
        "controller_options": dict(entry.options),
        "printed_sign": entry.printed_sign,
        "torque_limit_nm": list(torque_limit_for(spec)),
        "mixer_saturation_fraction": mixer_saturation(spec, arrays["torque_nm"]),
        "hover_thrust_n": hover_thrust_n(spec),
        "interrupted": interrupted,
        "alpha": alpha_summary(arrays, entry, controller),
        "coupling_deg": coupling_deg(spec.scenario, arrays),
    }
    return RunResult(spec.scenario.name, entry, record, arrays, interrupted)


async def run_one(scenario: Scenario, entry: Entry, control_rate_hz: float = 1000.0) -> RunResult:
    """Fly one entry in one scenario over UDP against a fresh plant."""
    spec = spec_for(scenario, entry, control_rate_hz)
    session = make_session(spec)
    if entry.printed_sign:
        session.controller = PrintedSignController(session.controller)
    result = await run_sitl(spec, session=session)
    record = run_metrics(spec, session, result.wall_s)
    arrays = trace_arrays(session.trace)
    return _study_result(spec, entry, record, arrays, session.controller, result.interrupted)


def run_one_inprocess(
    scenario: Scenario, entry: Entry, control_rate_hz: float = 1000.0
) -> RunResult:
    """Fly one entry in one scenario on the in-process lockstep loop (the same session and
    vehicle as over UDP, the datagrams handed across in memory)."""
    from mavctl.run.loop import run_inprocess

    spec = spec_for(scenario, entry, control_rate_hz)
    session = make_session(spec)
    if entry.printed_sign:
        session.controller = PrintedSignController(session.controller)
    result = run_inprocess(spec, session=session)
    return _study_result(
        spec, entry, result.metrics, trace_arrays(session.trace), session.controller
    )


def batch_key(scenario: Scenario, entry: Entry, control_rate_hz: float) -> Any:
    """Runs with equal keys can be flown in one batch (one output path and rate; the
    engine steps each law's runs together inside it); None: this run needs the scalar loop
    (the printed sign wraps the controller, link faults need the message path)."""
    from mavctl.batch.engine import supports

    if entry.printed_sign:
        return None
    spec = spec_for(scenario, entry, control_rate_hz)
    if supports(spec) is not None:
        return None
    return (spec.output, spec.control_rate_hz, spec.physics_rate_hz)


def law_key(scenario: Scenario, entry: Entry, control_rate_hz: float) -> str:
    """The batched law a run's controller is stepped by (its runs are kept consecutive)."""
    from mavctl.batch.engine import _shape_key

    return repr(_shape_key(spec_for(scenario, entry, control_rate_hz)))


def run_batch(
    runs: Sequence[tuple[Scenario, Entry]], control_rate_hz: float = 1000.0
) -> list[RunResult]:
    """Fly runs of one batch key together (``mavctl.batch.engine.fly``); a run that leaves
    the batch (a blown-up or implausible state) is flown again on the in-process loop, so
    its numbers are the scalar loop's."""
    from mavctl.batch.engine import fly

    if len(runs) == 1:
        return [run_one_inprocess(runs[0][0], runs[0][1], control_rate_hz)]
    specs = [spec_for(s, e, control_rate_hz) for s, e in runs]
    flight = fly(specs, keep_rates=True)
    tr = flight.trace
    out = []
    for v, (spec, (scenario, entry)) in enumerate(zip(specs, runs, strict=True)):
        record = flight.metrics[v]
        if record is None:
            out.append(run_one_inprocess(scenario, entry, control_rate_hz))
            continue
        end = int(record["steps"])
        arrays: dict[str, np.ndarray] = {"time_s": tr.time_s[:end].copy()}
        for key in ("angle_rad", "rate_rad_s", "ref_rad", "torque_nm", "sigma", "alpha"):
            arrays[key] = getattr(tr, key)[:end, :, v].copy()
        assert tr.sigma_dot is not None
        arrays["sigma_dot"] = tr.sigma_dot[:end, :, v].copy()
        arrays["saturated"] = tr.saturated[:end, :, v].copy()
        controller = make_session(spec).controller
        out.append(_study_result(spec, entry, record, arrays, controller))
    return out


def alpha_summary(
    arrays: Mapping[str, np.ndarray], entry: Entry, controller: Any
) -> dict[str, Any] | None:
    """Per axis: α at the start and the end, its mean, and the share of samples at the upper
    clamp αmax (within 0.1 %); None for controllers without α."""
    alpha = arrays.get("alpha")
    if alpha is None or alpha.size == 0 or not np.all(np.isfinite(alpha)):
        return None
    inner = getattr(controller, "inner", controller)
    params = getattr(inner, "params", None)
    hi = getattr(params, "alpha_max", None)
    out: dict[str, Any] = {}
    for i, a in enumerate(AXES):
        col = alpha[:, i]
        top = None if hi is None else float(np.mean(col >= hi[i] * (1 - 1e-3)))
        out[a] = {
            "start": float(col[0]),
            "end": float(col[-1]),
            "mean": float(np.mean(col)),
            "max": float(np.max(col)),
            "alpha_max": None if hi is None else float(hi[i]),
            "share_at_clamp": top,
        }
    return out


def coupling_deg(scenario: Scenario, arrays: Mapping[str, np.ndarray]) -> dict[str, Any] | None:
    """Decoupling: the largest roll and pitch deviation (deg) from their held reference
    while yaw makes its step (from the yaw step to the end), and the yaw step's time."""
    yaw_steps = [s.time_s for s in scenario.references if s.yaw_rad is not None]
    if not yaw_steps or arrays["time_s"].size == 0:
        return None
    t0 = yaw_steps[-1]
    later = [
        s.time_s
        for s in scenario.references
        if s.time_s > t0 and (s.roll_rad is not None or s.pitch_rad is not None)
    ]
    t1 = later[0] if later else math.inf
    t = arrays["time_s"]
    mask = (t >= t0) & (t < t1)
    if not bool(mask.any()):
        return None
    err = np.degrees(np.abs(arrays["ref_rad"][mask, :2] - arrays["angle_rad"][mask, :2]))
    before = (t >= t0 - 0.5) & (t < t0)
    base = (
        np.degrees(np.abs(arrays["ref_rad"][before, :2] - arrays["angle_rad"][before, :2]))
        if bool(before.any())
        else np.zeros((1, 2))
    )
    return {
        "yaw_step_s": float(t0),
        "roll": float(err[:, 0].max()),
        "pitch": float(err[:, 1].max()),
        "roll_before": float(base[:, 0].max()),
        "pitch_before": float(base[:, 1].max()),
    }


class Progress:
    """A one-line progress bar: done/total, elapsed, ETA (stderr by default)."""

    WIDTH = 28

    def __init__(
        self,
        total: int,
        stream: TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total = total
        self.done = 0
        self.stream = stream if stream is not None else sys.stderr
        self.clock = clock
        self.t0 = clock()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def line(self, last: str = "") -> str:
        elapsed = self.clock() - self.t0
        frac = self.done / self.total if self.total else 1.0
        fill = round(self.WIDTH * frac)
        bar = "#" * fill + "." * (self.WIDTH - fill)
        eta = "--" if self.done == 0 else f"{elapsed / self.done * (self.total - self.done):.0f} s"
        tail = f"  {last}" if last else ""
        return f"[{bar}] {self.done}/{self.total}  elapsed {elapsed:.0f} s  ETA {eta}{tail}"

    def advance(self, last: str = "") -> None:
        self.done += 1
        text = self.line(last)
        if self.tty:
            end = "\n" if self.done >= self.total else ""
            self.stream.write("\r\x1b[K" + text + end)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def _run_one_blocking(scenario: Scenario, entry: Entry, control_rate_hz: float) -> RunResult:
    """``run_one`` in a worker process (its own event loop)."""
    return asyncio.run(run_one(scenario, entry, control_rate_hz))


WORKER_END_TIMEOUT_S = 10.0  # for a terminated worker to end before it is killed


def terminate_workers(pool: Executor) -> None:
    """End a pool's worker processes now (their plants exit when their stdin closes).

    A worker ended while it writes a result leaves the pool's manager thread waiting for the
    rest of that message. This process holds the result pipe's write end too, so that wait
    would never end, and the interpreter would hang at exit joining the thread. Once the
    workers are gone, that end is closed here: the wait ends as an end of file, and the pool
    is broken (it is being ended anyway).
    """
    processes: dict[int, Any] = getattr(pool, "_processes", None) or {}
    workers = list(processes.values())
    results = getattr(pool, "_result_queue", None)
    for proc in workers:
        proc.terminate()
    for proc in workers:
        proc.join(WORKER_END_TIMEOUT_S)
        if proc.is_alive():
            proc.kill()
            proc.join(WORKER_END_TIMEOUT_S)
    pool.shutdown(wait=False, cancel_futures=True)
    writer = getattr(results, "_writer", None)
    if writer is not None:
        with contextlib.suppress(OSError):
            writer.close()


# The batched engine steps N vehicles with numpy at a cost per step that grows slowly with
# N: on the paper's 5 s scenarios at 1 kHz the 72 ideal-input runs (five laws) cost 10 s of
# CPU in one batch, 2 runs of one law about 3 s (pid 4.5 s), where one run on the in-process
# loop costs 0.4-0.6 s (measured from sources). Below this many runs a batch is slower than
# flying them one by one.
BATCH_MIN_RUNS = 10


def make_pool(jobs: int) -> Executor:
    """The worker processes of a study with more than one job."""
    return ProcessPoolExecutor(
        jobs,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=start_worker,
        initargs=(True,),
    )


def study_tasks(config: StudyConfig) -> list[tuple[Scenario, Entry]]:
    """Every run of the study: the scenario × entry matrix in scenario-major order, then
    (``config.noise``, with the whole ideal set in the study) ``NOISE_LABELS`` on the ideal
    scenarios with sensor noise."""
    scenarios = [load_scenario(name) for name in config.scenarios]
    tasks = [(s, e) for s in scenarios for e in config.entries]
    if config.noise and set(IDEAL_SET) <= set(config.scenarios):
        labels = {e.label: e for e in config.entries}
        noisy = [with_noise(s) for s in scenarios if s.name in IDEAL_SET]
        tasks += [(s, labels[lab]) for s in noisy for lab in NOISE_LABELS if lab in labels]
    return tasks


def work_units(config: StudyConfig, tasks: Sequence[tuple[Scenario, Entry]]) -> list[list[int]]:
    """The study's runs (indices into ``tasks``) grouped into units of work: one run per
    unit on the ``udp`` and ``inprocess`` engines; on ``batch`` the runs that can share a
    batch form one unit when they are at least ``BATCH_MIN_RUNS``, the others are single
    in-process runs. Largest units first, so two workers end close together."""
    if config.engine != "batch":
        return [[i] for i in range(len(tasks))]
    groups: dict[Any, list[int]] = {}
    singles: list[list[int]] = []
    for i, (s, e) in enumerate(tasks):
        key = batch_key(s, e, config.control_rate_hz)
        if key is None:
            singles.append([i])
        else:
            groups.setdefault(key, []).append(i)
    units: list[list[int]] = []
    for group in groups.values():
        if len(group) >= BATCH_MIN_RUNS:
            rate = config.control_rate_hz
            units.append(sorted(group, key=lambda i: (law_key(*tasks[i], rate), i)))
        else:
            singles.extend([i] for i in group)
    return sorted(units, key=len, reverse=True) + singles


def _run_unit(
    engine: str, runs: Sequence[tuple[Scenario, Entry]], control_rate_hz: float
) -> list[RunResult]:
    """One unit of work (``work_units``), blocking; in a worker process or in this one."""
    if engine == "udp":
        return [_run_one_blocking(s, e, control_rate_hz) for s, e in runs]
    if engine == "inprocess":
        return [run_one_inprocess(s, e, control_rate_hz) for s, e in runs]
    return run_batch(runs, control_rate_hz)


async def run_study(
    config: StudyConfig,
    progress: Progress | None = None,
    stop: asyncio.Event | None = None,
) -> Study:
    """Run the matrix, ``config.jobs`` units of work at a time (``work_units``); stop
    launching once ``stop`` is set (the units in flight finish). Cancelling the task ends
    the worker processes at once. The first run that raises cancels its siblings (and ends
    the workers) and the error propagates: nothing is left running.

    With more than one job each unit runs in a worker process: a lockstep run keeps its
    bridge (and, over UDP, its plant) busy in turn, so two runs in one process would share
    one core.
    """
    tasks = study_tasks(config)
    units = work_units(config, tasks)
    sem = asyncio.Semaphore(config.jobs)
    stop = stop if stop is not None else asyncio.Event()
    t0 = time.perf_counter()
    loop = asyncio.get_running_loop()
    pool = make_pool(config.jobs) if config.jobs > 1 else None

    failed = asyncio.Event()

    async def one(unit: list[int]) -> list[tuple[int, RunResult]]:
        async with sem:
            if stop.is_set() or failed.is_set():
                return []
            runs = [tasks[i] for i in unit]
            try:
                if pool is None:
                    if config.engine == "udp":
                        results = [await run_one(s, e, config.control_rate_hz) for s, e in runs]
                    else:
                        results = await asyncio.to_thread(
                            _run_unit, config.engine, runs, config.control_rate_hz
                        )
                else:
                    results = await loop.run_in_executor(
                        pool, _run_unit, config.engine, runs, config.control_rate_hz
                    )
            except BaseException:
                failed.set()  # before the semaphore lets the next unit in
                raise
            if any(r.interrupted for r in results):
                stop.set()
            if progress is not None:
                for (s, e), _ in zip(runs, results, strict=True):
                    progress.advance(f"{s.name} {e.label}")
            return list(zip(unit, results, strict=True))

    jobs = [asyncio.ensure_future(one(u)) for u in units]
    try:
        await asyncio.wait(jobs, return_when=asyncio.FIRST_EXCEPTION)
        error = next(
            (
                exc
                for j in jobs
                if j.done() and not j.cancelled() and (exc := j.exception()) is not None
            ),
            None,
        )
        if error is not None:
            # the first error ends the study: cancel the sibling runs, end the workers
            for j in jobs:
                j.cancel()
            if pool is not None:
                terminate_workers(pool)
                pool = None
            await asyncio.gather(*jobs, return_exceptions=True)
            raise error
    except asyncio.CancelledError:
        for j in jobs:
            j.cancel()
        if pool is not None:
            terminate_workers(pool)
            pool = None
        await asyncio.gather(*jobs, return_exceptions=True)
        raise
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    done = [pair for j in jobs for pair in j.result()]
    results = [r for _, r in sorted(done, key=lambda x: x[0])]
    return Study(config, results, time.perf_counter() - t0, stop.is_set())


# --- evidence computed from the paper's matrices ------------------------------------------


def inertia_eigenvalues() -> dict[str, list[float]]:
    """Eigenvalues behind the ΔI decision and the TDE stability condition."""
    from mavctl.airframe import SOLO

    i0 = np.asarray(SOLO.inertia_kgm2, dtype=float)
    d = np.asarray(PAPER_DELTA_I, dtype=float)
    i_true = i0 - d
    tde = np.linalg.eigvals(np.linalg.inv(i_true) @ i0)
    return {
        "I0_plus_dI": sorted(float(v) for v in np.linalg.eigvalsh(i0 + d)),
        "I0_minus_dI": sorted(float(v) for v in np.linalg.eigvalsh(i_true)),
        "tde_gain_ratio": sorted(float(v) for v in np.real(tde)),
    }


# --- verdicts -----------------------------------------------------------------------------

HOLDS = "holds"
FAILS = "fails"
DEVIATION = "holds only with a stated deviation"
MISSING = "not evaluated"

SETTLE_CLAIM_S = 2.0  # "within two seconds" (Sec. 4.1)
SETTLE_TARGET_S = 2.5
OVERSHOOT_MAX_PCT = 10.0
SSE_MAX_DEG = 0.2
# Disturbance rejection: the largest deviation while the disturbance acts with a held
# reference (before, between and after the steps; mavctl.judge) may not pass the flight
# judge's degraded limit.
DISTURBED_HOLD_MAX_DEG = DEFAULT_THRESHOLDS.deviation_degraded_deg
PARAM_REL_TOL = 0.20
OVERSHOOT_ABS_FLOOR_PP = 1.0  # overshoot differences below 1 point count as identical
CHATTER_RATIO_MAX = 0.1

Summary = Mapping[str, Mapping[str, Mapping[str, Any]]]
Check = tuple[bool | None, list[str]]

# The rungs from the law as printed to the project's default; the first that passes a
# claim says how much deviation the claim needs.
LADDER: tuple[tuple[str, str], ...] = (
    ("aqcsm[as-printed]", "none"),
    ("aqcsm[paper-table2]", "sign fixed, U̇ variant"),
    ("aqcsm[paper-eps]", "sign fixed, U̇ variant, β = 4"),
    ("aqcsm[paper-beta]", "sign fixed, U̇ variant, ε = 0.02"),
    ("aqcsm", "sign fixed, U̇ variant, β = 4, ε = 0.02"),
)


def _axes(summary: Summary, scenario: str, label: str) -> Mapping[str, Any] | None:
    rec = summary.get(scenario, {}).get(label)
    if rec is None:
        return None
    axes = rec.get("axes")
    return axes if axes else None


def _fmt(v: float | None, unit: str, digits: int = 2) -> str:
    return "never" if v is None else f"{v:.{digits}f}{unit}"


def _per_axis(
    summary: Summary,
    scenarios: Iterable[str],
    label: str,
    key: str,
    ok: Callable[[float | None], bool],
    unit: str,
    digits: int = 2,
) -> Check:
    lines: list[str] = []
    good = True
    for sc in scenarios:
        axes = _axes(summary, sc, label)
        if axes is None:
            return None, [f"{sc} × {label} was not run"]
        vals = [axes[a][key] for a in AXES]
        good = good and all(ok(v) for v in vals)
        lines.append(
            f"{sc}: "
            + ", ".join(f"{a} {_fmt(v, unit, digits)}" for a, v in zip(AXES, vals, strict=True))
        )
    return good, lines


def check_settling(summary: Summary, sets: tuple[str, str, str], label: str) -> Check:
    return _per_axis(
        summary,
        sets[:1],
        label,
        "settling_time_s",
        lambda v: v is not None and v <= SETTLE_CLAIM_S,
        " s",
        3,
    )


def check_overshoot(summary: Summary, sets: tuple[str, str, str], label: str) -> Check:
    return _per_axis(
        summary,
        sets[:1],
        label,
        "overshoot_pct",
        lambda v: v is not None and v <= OVERSHOOT_MAX_PCT,
        " %",
    )


def check_disturbance(summary: Summary, sets: tuple[str, str, str], label: str) -> Check:
    """Whole-run numbers: the steps' metrics, the largest deviation while the disturbance
    acts with a held reference (from the flight judge's envelope) and the judge's verdict."""
    sc = sets[1]
    axes = _axes(summary, sc, label)
    if axes is None:
        return None, [f"{sc} × {label} was not run"]
    judgement = summary[sc][label].get("judgement") or {}
    envelope = judgement.get("envelope", {}).get("axes", {})
    verdict = judgement.get("verdict", "failed")
    good = verdict != "failed"
    lines = []
    for a in AXES:
        m = axes[a]
        ts, sse, os_ = m["settling_time_s"], m["steady_state_error_deg"], m["overshoot_pct"]
        env = envelope.get(a, {})
        held = env.get("disturbance_deviation_deg")
        held_t = env.get("disturbance_deviation_t_s")
        ok = (
            ts is not None
            and ts <= SETTLE_TARGET_S
            and sse is not None
            and sse <= SSE_MAX_DEG
            and os_ is not None
            and os_ <= OVERSHOOT_MAX_PCT
            and held is not None
            and held <= DISTURBED_HOLD_MAX_DEG
        )
        good = good and ok
        at = "" if held_t is None else f" at t = {held_t:.2f} s"
        lines.append(
            f"{sc} {a}: settles {_fmt(ts, ' s', 3)}, overshoot {_fmt(os_, ' %')}, "
            f"steady error {_fmt(sse, '°', 3)}, largest deviation under the disturbance "
            f"with a held reference {_fmt(held, '°', 1)}{at}"
        )
    lines.append(
        f"{sc}: flight judge {verdict}"
        + (" (" + "; ".join(judgement.get("reasons", [])) + ")" if judgement.get("reasons") else "")
    )
    return good, lines


def check_parametric(summary: Summary, sets: tuple[str, str, str], label: str) -> Check:
    nom, par = _axes(summary, sets[0], label), _axes(summary, sets[2], label)
    if nom is None or par is None:
        return None, [f"{sets[0]} or {sets[2]} × {label} was not run"]
    good = True
    lines = []
    for a in AXES:
        tn, tp = nom[a]["settling_time_s"], par[a]["settling_time_s"]
        on, op = nom[a]["overshoot_pct"], par[a]["overshoot_pct"]
        if tn is None or tp is None or on is None or op is None:
            good = False
            lines.append(
                f"{a}: settling {_fmt(tn, ' s', 3)} → {_fmt(tp, ' s', 3)}, "
                f"overshoot {_fmt(on, ' %')} → {_fmt(op, ' %')} (does not settle)"
            )
            continue
        dt_rel = abs(tp - tn) / tn if tn > 0 else math.inf
        d_os = abs(op - on)
        ok = dt_rel <= PARAM_REL_TOL and d_os <= max(PARAM_REL_TOL * on, OVERSHOOT_ABS_FLOOR_PP)
        good = good and ok
        lines.append(
            f"{a}: settling {tn:.3f} → {tp:.3f} s ({100 * dt_rel:+.1f} %), "
            f"overshoot {on:.2f} → {op:.2f} % ({op - on:+.2f} points)"
        )
    return good, lines


def check_chattering(summary: Summary, sets: tuple[str, str, str], label: str) -> Check:
    good = True
    lines = []
    for sc in sets:
        ours, ref = _axes(summary, sc, label), _axes(summary, sc, "smc")
        if ours is None or ref is None:
            return None, [f"{sc} × {label} or smc was not run"]
        parts = []
        for a in AXES:
            c, s = ours[a]["chattering_nm_s"], ref[a]["chattering_nm_s"]
            ratio = c / s if s > 0 else math.inf
            good = good and ratio <= CHATTER_RATIO_MAX
            parts.append(f"{a} {c:.1f}/{s:.1f} = {ratio:.3f}")
        lines.append(f"{sc} (N·m/s, {label}/smc): " + ", ".join(parts))
    return good, lines


PAPER_COMPARED = ("aqcsm", "smc", "pid")
"""The controllers the paper's Sec. 4 compares (AQCSM, a first-order SMC, the Solo's PID)."""
ALPHA_CLAMP_SHARE_MAX = 0.5
COUPLING_MAX_DEG = 0.1


def check_all_settle(summary: Summary, sets: tuple[str, str, str], label: str) -> Check:
    """Every controller the paper compares settles every axis within 2 s (nominal); the
    other rows of the set are listed too. ``label`` is not used (a claim on all)."""
    del label
    sc = sets[0]
    runs = summary.get(sc, {})
    if not all(lab in runs for lab in PAPER_COMPARED):
        return None, [f"{sc}: not every one of {', '.join(PAPER_COMPARED)} was run"]
    good = True
    lines = []
    for lab in runs:
        axes = _axes(summary, sc, lab)
        if axes is None:
            continue
        vals = [axes[a]["settling_time_s"] for a in AXES]
        ok = all(v is not None and v <= SETTLE_CLAIM_S for v in vals)
        if lab in PAPER_COMPARED:
            good = good and ok
        lines.append(
            f"{sc} `{lab}`: "
            + ", ".join(f"{a} {_fmt(v, ' s', 2)}" for a, v in zip(AXES, vals, strict=True))
            + (" (within 2 s)" if ok else " (**not** within 2 s)")
        )
    return good, lines


def _alpha(summary: Summary, sc: str, label: str) -> Mapping[str, Any] | None:
    rec = summary.get(sc, {}).get(label)
    if rec is None:
        return None
    a = (rec.get("study") or {}).get("alpha")
    return a if a else None


def check_alpha_adapts(summary: Summary, sets: tuple[str, str, str], label: str) -> Check:
    """α(t) adapts: it is at its upper clamp less than half of the run on every axis of every
    scenario, and its mean is higher under the disturbance than in the nominal run."""
    nom, dist, par = sets
    lines = []
    good = True
    for sc in sets:
        a = _alpha(summary, sc, label)
        if a is None:
            return None, [f"{sc} × {label}: no α (not run, or not an adaptive controller)"]
        parts = []
        for ax in AXES:
            share = a[ax]["share_at_clamp"]
            good = good and share is not None and share < ALPHA_CLAMP_SHARE_MAX
            parts.append(
                f"{ax} mean {a[ax]['mean']:.2f}, max {a[ax]['max']:.2f}, at the clamp "
                f"{_fmt(None if share is None else 100 * share, ' %', 0)}"
            )
        lines.append(f"{sc}: " + "; ".join(parts))
    an, ad = _alpha(summary, nom, label), _alpha(summary, dist, label)
    assert an is not None and ad is not None
    higher = [ad[ax]["mean"] > an[ax]["mean"] for ax in AXES]
    good = good and all(higher)
    lines.append(
        "mean α under the disturbance vs nominal: "
        + ", ".join(
            f"{ax} {ad[ax]['mean']:.2f} vs {an[ax]['mean']:.2f} ({'higher' if h else 'not higher'})"
            for ax, h in zip(AXES, higher, strict=True)
        )
    )
    del par
    return good, lines


def check_decoupling(summary: Summary, sets: tuple[str, str, str], label: str) -> Check:
    """Roll and pitch stay within COUPLING_MAX_DEG of their held references while yaw steps."""
    lines = []
    good = True
    for sc in sets:
        rec = summary.get(sc, {}).get(label)
        if rec is None:
            return None, [f"{sc} × {label} was not run"]
        c = (rec.get("study") or {}).get("coupling_deg")
        if c is None:
            return None, [f"{sc} × {label}: no yaw step"]
        ok = c["roll"] <= COUPLING_MAX_DEG and c["pitch"] <= COUPLING_MAX_DEG
        good = good and ok
        lines.append(
            f"{sc}: from the yaw step at {c['yaw_step_s']:.1f} s, roll {c['roll']:.3f}°, "
            f"pitch {c['pitch']:.3f}° off their references (0.5 s before it: "
            f"{c['roll_before']:.3f}°, {c['pitch_before']:.3f}°)"
        )
    return good, lines


def tracks(summary: Summary, sets: Sequence[str], label: str) -> tuple[bool, str]:
    """Whether a row tracks in every one of ``sets`` that was run: the flight judge did not
    say failed, every axis settles, overshoot ≤ OVERSHOOT_MAX_PCT. With the reason."""
    for sc in sets:
        rec = summary.get(sc, {}).get(label)
        if rec is None:
            continue
        verdict = (rec.get("judgement") or {}).get("verdict", "failed")
        if verdict == "failed":
            return False, f"flight judge: failed in {sc}"
        for a in AXES:
            m = (rec.get("axes") or {}).get(a)
            if m is None or m["settling_time_s"] is None:
                return False, f"{a} never settles in {sc}"
            if m["overshoot_pct"] is None or m["overshoot_pct"] > OVERSHOOT_MAX_PCT:
                return False, f"{a} overshoots {_fmt(m['overshoot_pct'], ' %', 1)} in {sc}"
    return True, ""


@dataclass(frozen=True, slots=True)
class Claim:
    key: str
    text: str  # the paper's words
    criterion: str
    check: Callable[[Summary, tuple[str, str, str], str], Check]
    on_all: bool = False  # a claim about every controller: no ladder of AQCSM rows
    # which scenarios of the set (0 nominal, 1 disturbance, 2 parametric) the claim reads;
    # a row must track in those to be credited
    reads: tuple[int, ...] = (0, 1, 2)


CLAIMS: tuple[Claim, ...] = (
    Claim(
        "all-settle-2s",
        "all controllers reach the references within two seconds (Sec. 4.1)",
        f"nominal: {', '.join(PAPER_COMPARED)} settle every axis (2 % band) within "
        f"{SETTLE_CLAIM_S:g} s of its step",
        check_all_settle,
        on_all=True,
        reads=(0,),
    ),
    Claim(
        "settles-2s",
        "all angles reach the reference … within two seconds (Sec. 4.1)",
        f"nominal: every axis settles (2 % band) within {SETTLE_CLAIM_S:g} s of its step",
        check_settling,
        reads=(0,),
    ),
    Claim(
        "small-overshoot",
        "relatively small overshoot (Sec. 4.1)",
        f"nominal: overshoot ≤ {OVERSHOOT_MAX_PCT:g} % on every axis",
        check_overshoot,
        reads=(0,),
    ),
    Claim(
        "robust-disturbance",
        "copes with a 0.5 N·m disturbance on all axes, reaches the references (Sec. 4.2)",
        f"disturbance: every axis settles within {SETTLE_TARGET_S:g} s, overshoot ≤ "
        f"{OVERSHOOT_MAX_PCT:g} %, steady error ≤ {SSE_MAX_DEG:g}°, and the whole run holds: "
        f"deviation ≤ {DISTURBED_HOLD_MAX_DEG:g}° while the disturbance acts with a held "
        "reference (before, between and after the steps), flight judge not failed",
        check_disturbance,
        reads=(1,),
    ),
    Claim(
        "parametric-identical",
        "almost identical settling time and overshoot under parametric variation (Sec. 4.3)",
        f"parametric vs nominal: settling within {100 * PARAM_REL_TOL:g} %, overshoot within "
        f"max({100 * PARAM_REL_TOL:g} % of nominal, {OVERSHOOT_ABS_FLOOR_PP:g} point)",
        check_parametric,
        reads=(0, 2),
    ),
    Claim(
        "smoother-than-smc",
        "smoother than SMC (Sec. 4.4)",
        f"chattering index (total variation of U per second) ≤ {CHATTER_RATIO_MAX:g} × the "
        "sign SMC's on every axis in every scenario of the set",
        check_chattering,
    ),
    Claim(
        "alpha-adapts",
        "the adaptive gain adapts, higher under disturbance (Sec. 4.3, Fig. 8)",
        f"α(t) at its upper clamp less than {100 * ALPHA_CLAMP_SHARE_MAX:g} % of every run, "
        "every axis; mean α higher in the disturbance run than in the nominal one, every axis",
        check_alpha_adapts,
    ),
    Claim(
        "decoupling",
        "roll and pitch unaffected by the yaw step (Sec. 4.1)",
        f"roll and pitch within {COUPLING_MAX_DEG:g}° of their references from the yaw step "
        "on, every scenario of the set",
        check_decoupling,
    ),
)


@dataclass(frozen=True, slots=True)
class Verdict:
    claim: Claim
    scenario_set: str
    status: str
    evidence: list[str]  # the default controller's numbers
    ladder: list[tuple[str, bool | None]]  # (rung description, passes?) as printed → default
    deviation: str


def claim_verdicts(summary: Summary, set_name: str) -> list[Verdict]:
    """A verdict per claim for one scenario set (``ideal`` or ``solo``).

    holds: the law as printed passes and tracks. holds only with a stated deviation: the
    project's default passes and tracks in the scenarios the claim reads; the deviation
    named is the first rung of ``LADDER`` that passes *and tracks* (:func:`tracks`: a row
    that passes one criterion while it overshoots or never settles is not credited).
    fails: the default does not pass, or passes without tracking; the AQCSM rows that do
    pass and track are named. Claims on every controller (``Claim.on_all``) hold or fail
    on their own numbers.
    """
    sets = SCENARIO_SETS[set_name]
    out = []
    for claim in CLAIMS:
        ok_default, evidence = claim.check(summary, sets, "aqcsm")
        if claim.on_all:
            status = MISSING if ok_default is None else (HOLDS if ok_default else FAILS)
            out.append(Verdict(claim, set_name, status, evidence, [], ""))
            continue
        ladder: list[tuple[str, bool | None]] = []
        credit: list[bool] = []
        notes: list[str] = []
        for label, desc in LADDER:
            ok, _ = claim.check(summary, sets, label)
            ladder.append((desc, ok))
            good, why = tracks(summary, [sets[i] for i in claim.reads], label)
            credit.append(bool(ok) and good)
            if ok and not good:
                notes.append(f"`{label}` meets the criterion but does not track ({why})")
        first = next(
            (f"{desc} (row `{lab}`)" for (lab, desc), ok in zip(LADDER, credit, strict=True) if ok),
            None,
        )
        default_tracks, default_why = tracks(summary, [sets[i] for i in claim.reads], "aqcsm")
        if ok_default is None:
            status, deviation = MISSING, ""
        elif credit[0]:
            status, deviation = HOLDS, ""
        elif ok_default and default_tracks:
            status = DEVIATION
            deviation = f"deviations needed: {first}" if first else ""
        else:
            status = FAILS
            others = passing_aqcsm_rows(summary, sets, claim)
            if first:
                deviation = f"passes only with: {first}"
            elif others:
                deviation = "passes, tracking, with other AQCSM rows: " + ", ".join(
                    f"`{o}`" for o in others
                )
            else:
                deviation = "no AQCSM row of the study passes it and tracks"
            if ok_default:
                deviation = f"`aqcsm` meets the criterion but does not track ({default_why}); " + (
                    deviation
                )
                notes = [n for n in notes if not n.startswith("`aqcsm` ")]
        if notes:
            deviation = "; ".join(([deviation] if deviation else []) + notes)
        out.append(Verdict(claim, set_name, status, evidence, ladder, deviation))
    return out


def passing_aqcsm_rows(summary: Summary, sets: tuple[str, str, str], claim: Claim) -> list[str]:
    """Labels of AQCSM rows (any variant, tuned included) that pass ``claim`` and track."""
    labels = sorted({lab for sc in sets for lab in summary.get(sc, {}) if lab.startswith("aqcsm")})
    out = []
    for lab in labels:
        ok, _ = claim.check(summary, sets, lab)
        if ok and tracks(summary, [sets[i] for i in claim.reads], lab)[0]:
            out.append(lab)
    return out


@dataclass(frozen=True, slots=True)
class TargetRow:
    scenario: str
    axis: str
    settling_s: float | None
    overshoot_pct: float | None
    sse_deg: float | None
    chatter_ratio: float | None
    settle_vs_nominal: float | None  # relative change, parametric rows only
    passed: bool


def _holds_disturbed(summary: Summary, scenario: str, label: str, axis: str) -> bool:
    """The axis held its reference against the disturbance over the whole run."""
    judgement = summary[scenario][label].get("judgement") or {}
    env = judgement.get("envelope", {}).get("axes", {}).get(axis, {})
    held = env.get("disturbance_deviation_deg")
    return held is not None and held <= DISTURBED_HOLD_MAX_DEG


def target_checks(summary: Summary, set_name: str, label: str = "aqcsm") -> list[TargetRow]:
    """The issue's numeric targets for one controller, per scenario and axis."""
    sets = SCENARIO_SETS[set_name]
    rows = []
    nominal = _axes(summary, sets[0], label)
    for sc in sets:
        axes = _axes(summary, sc, label)
        ref = _axes(summary, sc, "smc")
        if axes is None:
            continue
        for a in AXES:
            m = axes[a]
            ts, os_, sse = m["settling_time_s"], m["overshoot_pct"], m["steady_state_error_deg"]
            ratio = None
            if ref is not None and ref[a]["chattering_nm_s"] > 0:
                ratio = m["chattering_nm_s"] / ref[a]["chattering_nm_s"]
            rel = None
            if sc == sets[2] and nominal is not None:
                tn = nominal[a]["settling_time_s"]
                if tn and ts is not None:
                    rel = (ts - tn) / tn
            ok = (
                ts is not None
                and ts <= SETTLE_TARGET_S
                and os_ is not None
                and os_ <= OVERSHOOT_MAX_PCT
                and sse is not None
                and sse <= SSE_MAX_DEG
                and (ratio is None or ratio <= CHATTER_RATIO_MAX)
                and (sc != sets[2] or (rel is not None and abs(rel) <= PARAM_REL_TOL))
                and (sc != sets[1] or _holds_disturbed(summary, sc, label, a))
            )
            rows.append(TargetRow(sc, a, ts, os_, sse, ratio, rel, ok))
    return rows


# --- output -------------------------------------------------------------------------------


def write_json(path: Path, data: Any) -> None:
    """``data`` as JSON, whole or not at all (no NaN: the summary is read by other tools)."""
    from mavctl.atomic import write_json_atomic

    write_json_atomic(path, data, allow_nan=False)


# --- command line -------------------------------------------------------------------------


SOLO_LOG = Path("../shared/flightlogs/solo_opensolo-4.0.1_guided_yaw_turns.BIN")


def real_solo(path: Path) -> dict[str, Any] | None:
    """Sec. 4.4: the Solo log's yaw turns flown by aqcsm, smc and pid (mavctl.study.solo_yaw)."""
    if not path.exists():
        return None
    from mavctl.study.solo_yaw import solo_yaw_study

    return solo_yaw_study(path)


def default_jobs(engine: str = "batch") -> int:
    """Units of work in flight at once. Over UDP lockstep runs wait on the socket about half
    the time, so two per core fill the cores (measured on 2 cores: 1 job 87 s, 2 jobs 51 s,
    4 jobs 43 s); in process they never wait, so one per core."""
    import os

    cores = os.cpu_count() or 1
    if engine == "udp":
        return max(1, min(4, 2 * cores))
    return max(1, min(4, cores))


def build_parser() -> Any:
    import argparse

    p = argparse.ArgumentParser(
        prog="mavctl paper",
        description=(
            "Run the paper's simulation study (Sec. 4) on the lockstep loop (--engine): "
            "every scenario × controller against a fresh plant, then write summary.json, "
            "the figures, report.md and report.html into --out."
        ),
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output folder; one holding an earlier study is refused unless --overwrite",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="--out may hold an earlier study: its summary, figures and report are removed "
        "first (and named on stderr), so no old figure stays beside the new report",
    )
    p.add_argument(
        "--controllers",
        nargs="+",
        metavar="NAME",
        help="study entries or registry names (default: all of " + ", ".join(ENTRY_BY_LABEL) + ")",
    )
    p.add_argument(
        "--scenarios",
        nargs="+",
        metavar="NAME",
        help="bundled names or TOML files (default: " + ", ".join(DEFAULT_SCENARIOS) + ")",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="default matrix reduced to "
        + ", ".join(QUICK_SCENARIOS)
        + " × "
        + ", ".join(QUICK_LABELS)
        + " (same rates, so the same numbers per run)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help=f"units of work at a time (default {default_jobs()}; over udp {default_jobs('udp')})",
    )
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="batch",
        help="how the lockstep runs are flown: batch (the runs of one controller stepped "
        "together, default), inprocess (one by one, datagrams in memory) or udp (over "
        "MAVLink/UDP against a plant process per run); the numbers are the same",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument(
        "--solo-log",
        type=Path,
        default=SOLO_LOG,
        help="the real Solo's log for Sec. 4.4 (default %(default)s; skipped when absent)",
    )
    p.add_argument(
        "--allow-failed",
        action="store_true",
        help="exit 0 even when the flight judge says some runs failed (they are still "
        "listed on stderr and in the report)",
    )
    return p


STUDY_FILES = ("summary.json", "real_solo.json", "report.md", "report.html", "*.png", "*.tmp")


def _report_progress(t0: float) -> Callable[[str], None]:
    def say(name: str) -> None:
        print(f"  wrote {name} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    return say


async def _study_with_signals(config: StudyConfig, progress: Progress | None) -> Study:
    """The study with Ctrl-C (and SIGTERM) owned here: the first stops launching runs and
    lets the ones in flight finish (their results go into the report), the second ends the
    runs in flight at once."""
    import signal

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    task = asyncio.current_task()
    assert task is not None

    def on_signal() -> None:
        if not stop.is_set():
            stop.set()
            print(
                "\nmavctl paper: interrupted: finishing the runs in flight, then writing the "
                "report of what ran (Ctrl-C again to stop at once)",
                file=sys.stderr,
                flush=True,
            )
        else:
            task.cancel()

    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, on_signal)
        except (NotImplementedError, RuntimeError, ValueError):
            continue
        installed.append(sig)
    try:
        return await run_study(config, progress, stop)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)


def judged_exit(study: Study, *, allow_failed: bool) -> int:
    """The study's exit status from its runs' verdicts (mavctl.exitcodes); the runs that
    were not ok are listed on stderr."""
    from mavctl.exitcodes import ExitCode, for_verdict
    from mavctl.judge import worst

    verdicts = []
    for r in study.results:
        judgement = r.record.get("judgement") or {}
        verdict = str(judgement.get("verdict", "failed"))
        verdicts.append(verdict)
        if verdict != "ok":
            reasons = "; ".join(judgement.get("reasons") or ["not judged"])
            print(
                f"mavctl paper: {r.scenario} × {r.entry.label}: flight {verdict}: {reasons}",
                file=sys.stderr,
            )
    code = for_verdict(worst(verdicts), allow_failed=allow_failed)
    if code == ExitCode.FLIGHT_FAILED:
        print("mavctl paper: some flights failed (exit 3; --allow-failed exits 0)", file=sys.stderr)
    return int(code)


def main(argv: Sequence[str] | None = None) -> int:
    """``mavctl paper``: exit 0 when every run finished and none failed, 3 when the flight
    judge says some failed (0 with --allow-failed), 1 when a run could not complete, 2 on
    bad usage (mavctl.exitcodes)."""
    from mavctl.errors import MavctlError, UsageError
    from mavctl.study.report import write_report

    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        try:
            config = StudyConfig.make(
                args.scenarios,
                args.controllers,
                quick=args.quick,
                jobs=args.jobs if args.jobs is not None else default_jobs(args.engine),
                engine=args.engine,
            )
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        for name in config.scenarios:
            load_scenario(name)  # fail early, with the scenario's own message
        removed = prepare_out(args.out, STUDY_FILES, overwrite=args.overwrite, what="mavctl paper")
        if removed:
            names = ", ".join(p.name for p in removed)
            print(f"mavctl paper: --overwrite: removed {names} in {args.out}", file=sys.stderr)
        total = len(config.scenarios) * len(config.entries)
        progress = None if args.no_progress else Progress(total)
        study = asyncio.run(_study_with_signals(config, progress))
        if not study.interrupted and set(SOLO_SET) <= set(config.scenarios):
            t_solo = time.perf_counter()
            study.real_solo = real_solo(args.solo_log)
            if study.real_solo is not None:
                study.real_solo["wall_s"] = time.perf_counter() - t_solo
        command = "mavctl paper " + " ".join(
            str(a) for a in (sys.argv[1:] if argv is None else argv)
        )
        t0 = time.perf_counter()
        say = None if args.no_progress else _report_progress(t0)
        if say is not None:
            print("mavctl paper: writing the report", file=sys.stderr, flush=True)
        paths = write_report(study, args.out, command=command.strip(), progress=say)
        report_s = time.perf_counter() - t0
    except MavctlError as exc:
        print(f"mavctl paper: {exc}", file=sys.stderr)
        return int(exc.exit_code)
    except OSError as exc:
        print(f"mavctl paper: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("mavctl paper: interrupted; the report is incomplete", file=sys.stderr)
        return 130
    except asyncio.CancelledError:
        print("mavctl paper: interrupted again: the runs in flight were stopped", file=sys.stderr)
        return 130
    print(
        f"{len(study.results)} runs in {study.wall_s:.1f} s, report in {report_s:.1f} s; "
        f"wrote {len(paths)} files to {args.out}"
    )
    for set_name in SCENARIO_SETS:
        for v in claim_verdicts(study.summary(), set_name):
            if v.status != MISSING:
                print(f"  [{set_name}] {v.claim.key}: {v.status}")
    if study.interrupted:
        return 130
    return judged_exit(study, allow_failed=args.allow_failed)
