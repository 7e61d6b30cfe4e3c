"""The paper study's engines give the same numbers, and its runs fail as one.

``batch`` (mavctl.batch, runs of one controller stepped together), ``inprocess``
(mavctl.run.loop.run_inprocess) and ``udp`` (over MAVLink/UDP against a plant process) fly the
same lockstep loop: the study's record of a run (axes, the flight judge's verdict, the
study's own numbers) and its trace must be equal whichever flies it. Scenarios are cut to
1.2 s: the roll/pitch step at 0.5 s and its response run every code path.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pytest

from mavctl.study import paper
from sitl_plant.scenario import Disturbance, load_scenario

DURATION_S = 1.2


def _short(name: str) -> Any:
    return dataclasses.replace(load_scenario(name), duration_s=DURATION_S)


WILD = dataclasses.replace(
    load_scenario("paper-disturbance"),
    duration_s=DURATION_S,
    disturbances=(Disturbance("constant", (60.0, 0.0, 0.0)),),
)


def _same(a: paper.RunResult, b: paper.RunResult) -> None:
    for key in ("axes", "judgement", "study", "steps"):
        assert json.dumps(a.record[key], sort_keys=True) == json.dumps(
            b.record[key], sort_keys=True
        ), key
    for key in ("time_s", "angle_rad", "rate_rad_s", "ref_rad", "torque_nm", "sigma", "alpha"):
        assert np.array_equal(a.arrays[key], b.arrays[key], equal_nan=True), key
    assert np.array_equal(a.arrays["saturated"], b.arrays["saturated"])


def test_a_batch_gives_the_in_process_numbers_and_refiles_a_run_that_leaves_it() -> None:
    e = paper.entry_for
    for runs in (
        [
            (_short("paper-nominal"), e("aqcsm")),
            (_short("paper-disturbance"), e("aqcsm[paper-eps]")),
            (_short("paper-parametric"), e("aqcsm[paper-beta]")),
        ],
        [  # far beyond the 5 N·m: spins up until telemetry is refused, leaves the batch
            (_short("paper-disturbance"), e("aqcsm")),
            (WILD, e("aqcsm")),
        ],
        [(_short("paper-nominal-solo"), e("pid")), (_short("paper-disturbance-solo"), e("pid"))],
        [  # several laws in one batch (one plant for all, each law stepped on its own)
            (_short("paper-nominal"), e("aqcsm")),
            (_short("paper-nominal"), e("pid")),
            (_short("paper-disturbance"), e("smc-bl")),
            (_short("paper-parametric"), e("aqcsm-tde")),
        ],
        [  # the study's sensor noise: the batch draws each vehicle's own seeded noise
            (paper.with_noise(_short("paper-nominal")), e("aqcsm-tde")),
            (paper.with_noise(_short("paper-parametric")), e("aqcsm-tde[tuned]")),
        ],
    ):
        batched = paper.run_batch(runs)
        assert len(batched) == len(runs)
        for (scenario, entry), got in zip(runs, batched, strict=True):
            assert (got.scenario, got.entry) == (scenario.name, entry)
            _same(got, paper.run_one_inprocess(scenario, entry))
        if runs[-1][0] is WILD:
            # the runaway left the batch and was flown on the scalar loop
            assert [r.record.get("engine") for r in batched] == ["batch", None]
            assert batched[1].record["judgement"]["verdict"] == "failed"


@pytest.mark.udp
def test_udp_gives_the_in_process_numbers() -> None:
    for scenario, label in (
        (_short("paper-nominal-solo"), "aqcsm"),
        (_short("paper-nominal"), "pid"),
    ):
        entry = paper.entry_for(label)
        over_udp = asyncio.run(paper.run_one(scenario, entry))
        _same(over_udp, paper.run_one_inprocess(scenario, entry))


def test_mixer_saturation_counts_what_mix_with_limits_cuts() -> None:
    spec = paper.spec_for(load_scenario("paper-disturbance-solo"), paper.entry_for("pid"))
    rng = np.random.default_rng(3)
    torque = np.vstack(
        [
            rng.normal(0.0, 1.0, (2000, 3)) * np.array([2.0, 2.0, 0.3]),  # many cut, some not
            np.zeros((10, 3)),
            [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0]],  # skipped, but counted in the total
        ]
    )
    fast = paper.mixer_saturation(spec, torque)
    slow = paper.mixer_saturation_scalar(spec, torque)
    assert fast == slow
    assert fast is not None and 0.05 < fast["yaw"] < 0.95  # the sample exercises both sides
    torque_spec = paper.spec_for(load_scenario("paper-nominal"), paper.entry_for("pid"))
    assert paper.mixer_saturation(torque_spec, torque) is None  # torque output: not mixed


def test_work_units_cover_every_run_once_and_batch_only_large_groups() -> None:
    config = paper.StudyConfig.make(engine="batch")
    tasks = paper.study_tasks(config)
    matrix = len(config.scenarios) * len(config.entries)
    noisy = tasks[matrix:]
    assert len(noisy) == len(paper.IDEAL_SET) * len(paper.NOISE_LABELS)
    assert all(s.name.endswith(paper.NOISE_SUFFIX) and s.sensors == paper.NOISE for s, _ in noisy)
    units = paper.work_units(config, tasks)
    flat = sorted(i for u in units for i in u)
    assert flat == list(range(len(tasks)))
    for unit in units:
        if len(unit) > 1:
            assert len(unit) >= paper.BATCH_MIN_RUNS
            keys = {paper.batch_key(*tasks[i], config.control_rate_hz) for i in unit}
            assert len(keys) == 1 and None not in keys
    printed = [i for i, (_, e) in enumerate(tasks) if e.printed_sign]
    assert printed and all([i] in units for i in printed)  # the wrapped law runs alone
    assert [len(u) for u in units] == sorted((len(u) for u in units), reverse=True)
    one_by_one = paper.work_units(dataclasses.replace(config, engine="inprocess"), tasks)
    assert one_by_one == [[i] for i in range(len(tasks))]
    with pytest.raises(ValueError, match="engine"):
        paper.StudyConfig.make(engine="warp")
    # no noise runs without the whole ideal set, nor in --quick
    part = paper.StudyConfig.make(["paper-nominal", "paper-disturbance"])
    assert len(paper.study_tasks(part)) == 2 * len(part.entries)
    assert not paper.StudyConfig.make(quick=True).noise


def test_the_first_error_cancels_the_sibling_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Two workers: one run blocks until released, its sibling raises. The study must end
    with the error while the blocked run is still blocked (it is not waited for), launch
    nothing more, and end the workers."""
    release = threading.Event()
    blocked_started = threading.Event()
    launched: list[str] = []
    ended: list[Any] = []

    def fake_unit(engine: str, runs: Any, rate: float) -> list[paper.RunResult]:
        label = runs[0][1].label
        launched.append(label)
        if label == "aqcsm":
            blocked_started.set()
            release.wait(timeout=60.0)
            return []
        blocked_started.wait(timeout=60.0)
        raise RuntimeError("a bug in one run")

    pool = ThreadPoolExecutor(2)
    monkeypatch.setattr(paper, "_run_unit", fake_unit)
    monkeypatch.setattr(paper, "make_pool", lambda jobs: pool)
    monkeypatch.setattr(paper, "terminate_workers", lambda p: ended.append(p))
    config = paper.StudyConfig.make(
        ["paper-nominal"], ["aqcsm", "smc", "pid", "smc-bl"], jobs=2, engine="inprocess"
    )

    async def go() -> list[asyncio.Task[Any]]:
        with pytest.raises(RuntimeError, match="a bug in one run"):
            await paper.run_study(config)
        return [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]

    try:
        left = asyncio.run(go())
        assert not release.is_set()  # the blocked sibling was not waited for
        assert left == []  # no task of the study is left running
        assert launched == ["aqcsm", "smc"]  # nothing launched after the error
        assert ended == [pool]  # the workers were ended
    finally:
        release.set()
        pool.shutdown(wait=True)


def test_an_error_in_a_study_is_one_line_or_a_traceback(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    from mavctl.cli import run_command
    from mavctl.errors import MavctlError

    def bad_input(engine: str, runs: Any, rate: float) -> list[paper.RunResult]:
        raise MavctlError("the plant refused the scenario")

    monkeypatch.setattr(paper, "_run_unit", bad_input)
    argv = ["--out", str(tmp_path / "a"), "--scenarios", "paper-nominal"]
    argv += ["--controllers", "pid", "--jobs", "1", "--no-progress", "--engine", "inprocess"]
    assert run_command("mavctl paper", lambda: paper.main(argv)) == 1
    err = capsys.readouterr().err
    assert err.strip().splitlines() == ["mavctl paper: the plant refused the scenario"]

    def bug(engine: str, runs: Any, rate: float) -> list[paper.RunResult]:
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(paper, "_run_unit", bug)
    argv[1] = str(tmp_path / "b")
    assert run_command("mavctl paper", lambda: paper.main(argv)) == 70
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError" in err and "internal error" in err
