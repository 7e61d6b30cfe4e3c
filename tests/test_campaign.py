"""Robustness campaigns: sampling, backends, worker loss, resume, tables."""

from __future__ import annotations

import importlib.util
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mavctl import campaign as cmp
from mavctl.campaign.store import read_table
from mavctl.cli import main as cli_main
from mavctl.metrics import AXIS_METRIC_KEYS

HAVE_DASK = importlib.util.find_spec("distributed") is not None

SCENARIO = """
name = "short-step"
description = "a short roll step, for campaign tests"
duration_s = 2.0
output = "torque"

[[reference]]
time_s = 0.2
roll_deg = -10.0
"""


def _spec_table(scenario: Path, **extra: Any) -> dict[str, Any]:
    table: dict[str, Any] = {
        "name": "small",
        "scenario": str(scenario),
        "controllers": ["aqcsm", "pid"],
        "samples": 6,
        "seed": 7,
        "vary": {
            "disturbance_roll_nm": {"distribution": "uniform", "low": 0.0, "high": 0.8},
            "inertia_delta_scale": {"distribution": "choice", "values": [0.0, 1.0]},
            "gyro_noise_deg_s": {"distribution": "normal", "mean": 0.05, "std": 0.02, "low": 0.0},
        },
    }
    table.update(extra)
    return table


@pytest.fixture(scope="module")
def spec(tmp_path_factory: pytest.TempPathFactory) -> cmp.CampaignSpec:
    path = tmp_path_factory.mktemp("scenario") / "short-step.toml"
    path.write_text(SCENARIO, encoding="utf-8")
    return cmp.parse_campaign(_spec_table(path), str(path))


@pytest.fixture(scope="module")
def reference(spec: cmp.CampaignSpec, tmp_path_factory: pytest.TempPathFactory) -> list[cmp.Row]:
    """The table of an uninterrupted run on the local backend, one worker, one sample a batch."""
    out = tmp_path_factory.mktemp("reference")
    result = cmp.run_campaign(spec, out, workers=1, batch_size=1, figures=False)
    assert result.complete and result.samples_run == 6
    return cmp.read_table(out)


def _journal_keys(folder: Path) -> list[tuple[int, str]]:
    lines = (folder / cmp.JOURNAL).read_text(encoding="utf-8").splitlines()
    return [(json.loads(x)["sample"], json.loads(x)["controller"]) for x in lines]


# --- sampling ------------------------------------------------------------------------------


def test_sampling_depends_only_on_seed_and_index(spec: cmp.CampaignSpec) -> None:
    forward = [cmp.sample_parameters(spec, i) for i in range(20)]
    backward = [cmp.sample_parameters(spec, i) for i in reversed(range(20))][::-1]
    assert forward == backward
    assert len({v["disturbance_roll_nm"] for v in forward}) == 20  # not one draw repeated
    other_seed = replace(spec, seed=8)
    assert cmp.sample_parameters(other_seed, 3) != forward[3]
    # adding a parameter does not change what the others draw
    more = replace(
        spec, parameters=(*spec.parameters, cmp.Parameter("payload_kg", "uniform", 0, 1))
    )
    for i in range(20):
        drawn = cmp.sample_parameters(more, i)
        assert {k: drawn[k] for k in forward[i]} == forward[i]
    # a normal clipped at 0 never goes below it
    assert min(v["gyro_noise_deg_s"] for v in forward) >= 0.0


def test_grid_is_a_full_factorial_repeated_over_the_samples(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO, encoding="utf-8")
    table = _spec_table(path)
    table.pop("samples")
    table["vary"] = {
        "payload_kg": {"distribution": "grid", "low": 0.0, "high": 0.8, "count": 3},
        "inertia_delta_sign": {"distribution": "grid", "values": [-1, 1]},
    }
    spec = cmp.parse_campaign(table, str(path))
    assert spec.samples == 6
    cells = {tuple(cmp.sample_parameters(spec, i).values()) for i in range(6)}
    assert cells == {(p, s) for p in (0.0, 0.4, 0.8) for s in (-1.0, 1.0)}
    assert cmp.sample_parameters(spec, 7) == cmp.sample_parameters(spec, 1)


@pytest.mark.parametrize(
    ("vary", "message"),
    [
        ({"payload_kg": {"distribution": "uniform", "low": -1.0, "high": 1.0}}, "must be ≥ 0"),
        ({"no_such_thing": {"distribution": "uniform", "low": 0, "high": 1}}, "unknown parameter"),
        ({"payload_kg": {"distribution": "beta"}}, "distribution must be one of"),
        ({"inertia_delta_sign": {"distribution": "choice", "values": [2]}}, "over -1 and 1"),
    ],
)
def test_bad_specs_say_what_is_wrong(tmp_path: Path, vary: dict[str, Any], message: str) -> None:
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO, encoding="utf-8")
    with pytest.raises(cmp.CampaignError, match=message):
        cmp.parse_campaign(_spec_table(path, vary=vary), str(path))


def test_non_physical_inertia_is_recorded_as_invalid_plant(spec: cmp.CampaignSpec) -> None:
    literal = replace(
        spec,
        parameters=(
            cmp.Parameter("inertia_delta_sign", "choice", values=(1.0,)),
            cmp.Parameter("inertia_delta_scale", "choice", values=(1.2,)),
        ),
    )
    sample = cmp.build_sample(literal, 0)
    assert "not positive definite" in sample.invalid
    assert sample.derived["inertia_min_eig_kgm2"] is not None
    assert sample.derived["inertia_min_eig_kgm2"] < 0.0
    row = cmp.run_controller(literal, sample, "aqcsm")
    assert row["settled"] is False
    assert row["failure"].startswith("invalid plant:")


def test_bundled_paper_robustness_spec() -> None:
    spec = cmp.load_campaign("paper-robustness")
    assert spec.controllers == ("aqcsm", "smc", "pid")
    assert spec.samples == 1000
    assert set(spec.parameter_names) == {
        "disturbance_roll_nm",
        "disturbance_pitch_nm",
        "disturbance_yaw_nm",
        "payload_kg",
        "inertia_delta_scale",
    }
    # the largest scale the spec allows (1.5) still gives a positive definite I0 − 1.5 ΔI
    worst = replace(
        spec, parameters=(cmp.Parameter("inertia_delta_scale", "choice", values=(1.5,)),)
    )
    sample = cmp.build_sample(worst, 0)
    assert sample.invalid == ""
    assert 0.0 < (sample.derived["inertia_min_eig_kgm2"] or 0.0) < 1e-3


def test_every_metric_of_run_metrics_is_a_column(spec: cmp.CampaignSpec) -> None:
    from mavctl.run.loop import run_inprocess
    from mavctl.run.runner import RunSpec

    axes = run_inprocess(RunSpec(spec.scenario, controller="pid")).metrics["axes"]
    for m in axes.values():
        assert tuple(m) == AXIS_METRIC_KEYS
    row = cmp.run_controller(spec, cmp.build_sample(spec, 0), "pid")
    assert list(row) == cmp.columns(spec)


def test_judge_names_the_reason() -> None:
    ok = {"step_deg": -10.0, "settling_time_s": 0.5, "steady_state_error_deg": 0.01}
    flat = {"step_deg": 0.0, "settling_time_s": None, "steady_state_error_deg": 0.0}
    assert cmp.judge({"roll": ok, "pitch": flat, "yaw": flat}) == (True, "")
    late = dict(ok, settling_time_s=None)
    assert cmp.judge({"roll": late, "pitch": flat, "yaw": flat}) == (False, "not settled: roll")
    lost = dict(flat, steady_state_error_deg=-95.0)
    assert cmp.judge({"roll": ok, "pitch": lost, "yaw": flat}) == (False, "diverged: pitch")
    # with a deadline (settle_within_s), a step that settles after it is late
    assert cmp.judge({"roll": ok, "pitch": flat, "yaw": flat}, 0.5) == (True, "")
    slow = cmp.judge({"roll": ok, "pitch": flat, "yaw": flat}, 0.4)
    assert slow == (False, "late: roll 0.50 s (limit 0.4 s)")
    assert cmp.judge({"roll": late, "pitch": flat, "yaw": flat}, 0.4)[1] == "not settled: roll"


def test_settle_within_s_is_validated_and_fingerprinted(spec: cmp.CampaignSpec) -> None:
    table = _spec_table(Path(spec.scenario.source), settle_within_s=2.5)
    deadline = cmp.parse_campaign(table, spec.source)
    assert deadline.settle_within_s == 2.5
    assert deadline.fingerprint() != spec.fingerprint()
    assert replace(deadline, settle_within_s=None).fingerprint() == spec.fingerprint()
    for bad in (0.0, -1.0, "2"):
        table["settle_within_s"] = bad
        with pytest.raises(cmp.CampaignError, match="settle_within_s"):
            cmp.parse_campaign(table, spec.source)


# --- backends, worker loss, resume -----------------------------------------------------------


def test_reference_table_has_one_row_per_sample_and_controller(
    reference: list[cmp.Row],
) -> None:
    keys = [(r["sample"], r["controller"]) for r in reference]
    assert keys == [(s, c) for s in range(6) for c in ("aqcsm", "pid")]
    # the range is wide enough that some runs fail and some settle
    assert any(r["settled"] for r in reference)
    assert not all(r["settled"] for r in reference)
    assert all(r["failure"] == "" for r in reference if r["settled"])


def test_two_workers_and_larger_batches_give_the_same_table(
    spec: cmp.CampaignSpec, reference: list[cmp.Row], tmp_path: Path
) -> None:
    result = cmp.run_campaign(spec, tmp_path, workers=2, batch_size=4, figures=False)
    assert result.complete
    assert cmp.read_table(tmp_path) == reference


@pytest.mark.skipif(not HAVE_DASK, reason="dask.distributed is not installed (mavctl[campaign])")
def test_dask_local_cluster_gives_the_same_table(
    spec: cmp.CampaignSpec, reference: list[cmp.Row], tmp_path: Path
) -> None:
    result = cmp.run_campaign(
        spec, tmp_path, backend="dask", workers=2, batch_size=2, figures=False
    )
    assert result.complete and result.summary["run"]["backend"] == "dask"
    assert cmp.read_table(tmp_path) == reference


def test_a_killed_worker_loses_nothing_and_counts_nothing_twice(
    spec: cmp.CampaignSpec, reference: list[cmp.Row], tmp_path: Path
) -> None:
    marker = tmp_path / "crashed"
    out = tmp_path / "out"
    crash = cmp.CrashOnce(sample=3, marker=str(marker))
    result = cmp.run_campaign(spec, out, workers=2, batch_size=2, figures=False, crash=crash)
    assert marker.exists()  # the worker did die
    assert result.worker_losses >= 1
    assert result.complete and result.samples_run == 6
    keys = _journal_keys(out)
    assert len(keys) == len(set(keys)) == 12
    assert cmp.read_table(out) == reference
    assert result.summary["controllers"]["aqcsm"]["runs"] == 6


def test_a_sample_that_always_kills_its_worker_is_recorded_not_retried_forever(
    spec: cmp.CampaignSpec, reference: list[cmp.Row], tmp_path: Path
) -> None:
    crash = cmp.CrashOnce(sample=1, marker=str(tmp_path / "crashed"), always=True)
    result = cmp.run_campaign(
        spec, tmp_path / "out", workers=2, batch_size=3, figures=False, crash=crash
    )
    assert result.complete
    rows = cmp.read_table(tmp_path / "out")
    lost = [r for r in rows if r["sample"] == 1]
    assert len(lost) == 2
    assert all(r["failure"].startswith("worker lost") for r in lost)
    assert [r for r in rows if r["sample"] != 1] == [r for r in reference if r["sample"] != 1]


def test_interrupt_then_resume_gives_the_uninterrupted_table(
    spec: cmp.CampaignSpec, reference: list[cmp.Row], tmp_path: Path
) -> None:
    batches = []

    def interrupt(result: cmp.BatchResult) -> None:
        batches.append(result.indices)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cmp.run_campaign(spec, tmp_path, workers=1, batch_size=2, on_batch=interrupt)
    assert len(batches) == 1
    assert len(_journal_keys(tmp_path)) == 4  # one batch of two samples, on disk
    # a write torn by the interruption: the next run drops the partial line
    with open(tmp_path / cmp.JOURNAL, "a", encoding="utf-8") as fh:
        fh.write('{"sample": 5, "contr')
    result = cmp.run_campaign(spec, tmp_path, workers=2, figures=False)
    assert result.samples_skipped == 2 and result.samples_run == 4 and result.complete
    keys = _journal_keys(tmp_path)
    assert len(keys) == len(set(keys)) == 12
    assert cmp.read_table(tmp_path) == reference
    again = cmp.run_campaign(spec, tmp_path, workers=2, figures=False)
    assert again.samples_run == 0 and again.rows == result.rows


def test_limit_then_more_samples_extends_the_same_campaign(
    spec: cmp.CampaignSpec, reference: list[cmp.Row], tmp_path: Path
) -> None:
    first = cmp.run_campaign(spec, tmp_path, workers=1, samples=4, limit=2, figures=False)
    assert not first.complete and first.samples_run == 2
    second = cmp.run_campaign(spec, tmp_path, workers=2, figures=False)
    assert second.samples_run == 4
    assert cmp.read_table(tmp_path) == reference


def test_a_folder_of_another_campaign_is_refused(spec: cmp.CampaignSpec, tmp_path: Path) -> None:
    cmp.run_campaign(spec, tmp_path, workers=1, samples=1, figures=False)
    with pytest.raises(cmp.CampaignError, match="different campaign"):
        cmp.run_campaign(replace(spec, seed=99), tmp_path, workers=1, figures=False)


# --- tables, summary, figures, command line ------------------------------------------------


def test_csv_table_round_trips_exactly(
    spec: cmp.CampaignSpec, reference: list[cmp.Row], tmp_path: Path
) -> None:
    path = cmp.write_table(reference, cmp.columns(spec), tmp_path, parquet=False)
    assert path.name == "results.csv"
    assert cmp.read_table(tmp_path) == reference


def test_summary_counts_and_envelope(spec: cmp.CampaignSpec, reference: list[cmp.Row]) -> None:
    from mavctl.campaign.report import summarise

    s = summarise(spec, reference, 6, {}, True)
    for c in spec.controllers:
        mine = [r for r in reference if r["controller"] == c]
        entry = s["controllers"][c]
        assert entry["runs"] == 6
        assert entry["settled"] == sum(r["settled"] for r in mine)
        assert entry["settled"] + sum(entry["failures"].values()) == 6
        bins = entry["by_parameter"]["disturbance_roll_nm"]
        assert sum(b["runs"] for b in bins) == 6
    assert s["stepped_axes"] == ["roll"]
    json.dumps(s, allow_nan=False)


def test_command_line_writes_table_summary_and_figures(
    spec: cmp.CampaignSpec, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec_file = tmp_path / "c.toml"
    lines = [
        'name = "small"',
        f'scenario = "{spec.scenario.source}"',
        'controllers = ["aqcsm", "pid"]',
        "samples = 3",
        "seed = 7",
        "[vary.disturbance_roll_nm]",
        'distribution = "uniform"',
        "low = 0.0",
        "high = 0.8",
        "[vary.payload_kg]",
        'distribution = "uniform"',
        "low = 0.0",
        "high = 0.8",
    ]
    spec_file.write_text("\n".join(lines) + "\n", encoding="utf-8")
    out = tmp_path / "out"
    code = cli_main(["campaign", str(spec_file), "--out", str(out), "--workers", "1"])
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    # up to 0.8 N·m of roll disturbance tilts some runs past the judge's limits: the
    # command says so and exits 3 (the result table holds every run's verdict)
    failed = sum(c["verdicts"]["failed"] for c in summary["controllers"].values())
    assert failed > 0
    assert code == 3
    captured = capsys.readouterr()
    assert "small: 3/3 samples complete" in captured.out
    assert f"flight judge: {failed} runs failed" in captured.err
    rows = read_table(out)
    assert {r["verdict"] for r in rows} <= {"ok", "degraded", "failed"}
    assert sum(r["verdict"] == "failed" for r in rows) == failed
    # resuming the complete campaign for a sweep that wants 0 anyway
    again = ["campaign", str(spec_file), "--out", str(out), "--workers", "1", "--allow-failed"]
    assert cli_main(again) == 0
    capsys.readouterr()
    assert summary["samples_done"] == 3 and summary["envelope"] == [
        "disturbance_roll_nm",
        "payload_kg",
    ]
    for name in summary["figures"]:
        assert (out / name).stat().st_size > 1000
    assert {"envelope-aqcsm.png", "envelope-pid.png"} <= set(summary["figures"])
    assert (out / summary["table"]).exists()
    bad = tmp_path / "bad.toml"
    bad.write_text(
        spec_file.read_text() + "[vary.link_loss_fraction]\ndistribution='uniform'\n"
        "low=0.0\nhigh=1.5\n"
    )
    assert cli_main(["campaign", str(bad), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "link_loss_fraction must be in [0, 1), the spec allows 1.5" in err
    assert not (tmp_path / "b").exists()


def test_uniform_draws_cover_the_range(spec: cmp.CampaignSpec) -> None:
    x = np.array([cmp.sample_parameters(spec, i)["disturbance_roll_nm"] for i in range(400)])
    assert x.min() >= 0.0 and x.max() < 0.8
    assert abs(float(x.mean()) - 0.4) < 0.05
