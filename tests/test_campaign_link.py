"""Robustness campaigns over link loss, delay and jitter (realtime on the simulated clock)."""

from __future__ import annotations

import importlib.util
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from mavctl import campaign as cmp
from mavctl.campaign.report import summarise

HAVE_DASK = importlib.util.find_spec("distributed") is not None

# A short roll step; the base link duplicates 1 % of the datagrams and loses 5 % of the
# telemetry (a per-direction override the drawn loss replaces).
SCENARIO = """
name = "short-link"
description = "a short roll step through a faulty link, for campaign tests"
duration_s = 1.5
output = "torque"

[[reference]]
time_s = 0.2
roll_deg = -10.0

[link]
seed = 99
duplicate = 0.01
[link.to_bridge]
loss = 0.05
"""


def _table(scenario: Path, **extra: Any) -> dict[str, Any]:
    table: dict[str, Any] = {
        "name": "link-small",
        "scenario": str(scenario),
        "controllers": ["aqcsm", "pid"],
        "samples": 4,
        "seed": 11,
        "vary": {
            "link_loss_fraction": {"distribution": "uniform", "low": 0.0, "high": 0.3},
            "link_jitter_ms": {"distribution": "uniform", "low": 0.0, "high": 5.0},
        },
    }
    table.update(extra)
    return table


@pytest.fixture(scope="module")
def scenario_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "short-link.toml"
    path.write_text(SCENARIO, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def spec(scenario_path: Path) -> cmp.CampaignSpec:
    return cmp.parse_campaign(_table(scenario_path), str(scenario_path))


@pytest.fixture(scope="module")
def reference(spec: cmp.CampaignSpec, tmp_path_factory: pytest.TempPathFactory) -> list[cmp.Row]:
    out = tmp_path_factory.mktemp("reference")
    result = cmp.run_campaign(spec, out, workers=1, batch_size=1, figures=False)
    assert result.complete
    rows = cmp.read_table(out)
    # flown through the link (an equality of tables of errors would prove nothing)
    assert all(r["control_steps"] for r in rows), {r["failure"] for r in rows}
    return rows


# --- the spec ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("vary", "extra", "message"),
    [
        (
            {"link_loss_fraction": {"distribution": "uniform", "low": 0.0, "high": 1.2}},
            {},
            r"link_loss_fraction must be in \[0, 1\), the spec allows 1\.2",
        ),
        (
            {"link_loss_fraction": {"distribution": "choice", "values": [0.1, 1.0]}},
            {},
            r"link_loss_fraction must be in \[0, 1\), the spec allows 1$",
        ),
        (
            {"link_loss_fraction": {"distribution": "normal", "mean": 0.5, "std": 1, "high": 1}},
            {},
            r"must be in \[0, 1\), the spec allows 1$",
        ),
        (
            {"link_delay_ms": {"distribution": "uniform", "low": -1.0, "high": 5.0}},
            {},
            r"link_delay_ms must be ≥ 0, the spec allows -1$",
        ),
        (
            {"link_jitter_ms": {"distribution": "grid", "values": [2.0, -0.5]}},
            {},
            r"link_jitter_ms must be ≥ 0, the spec allows -0\.5$",
        ),
        (
            {"link_jitter_ms": {"distribution": "uniform", "low": 0.0, "high": 5.0}},
            {"timing": "lockstep"},
            r"timing = 'lockstep' with link_jitter_ms: .* use timing = 'realtime'$",
        ),
        ({}, {"timing": "wallclock"}, r"timing must be one of \('lockstep', 'realtime'\)"),
        ({}, {"latency_compensation": "yes"}, r"latency_compensation must be one of"),
        (
            {},
            {"latency_compensation": "on"},
            r"latency_compensation = 'on' needs timing = 'realtime'",
        ),
    ],
)
def test_bad_link_specs_are_refused_in_one_line(
    scenario_path: Path, vary: dict[str, Any], extra: dict[str, Any], message: str
) -> None:
    table = _table(scenario_path, vary=vary, **extra)
    with pytest.raises(cmp.CampaignError, match=message) as info:
        cmp.parse_campaign(table, str(scenario_path))
    assert "\n" not in str(info.value)


def test_link_domain_edges_that_are_allowed(scenario_path: Path) -> None:
    # uniform draws stay below high, so high = 1 is loss in [0, 1)
    vary = {"link_loss_fraction": {"distribution": "uniform", "low": 0.0, "high": 1.0}}
    spec = cmp.parse_campaign(_table(scenario_path, vary=vary), str(scenario_path))
    assert spec.timing == "realtime"  # the default with a link parameter
    assert (
        cmp.parse_campaign(_table(scenario_path, vary={}), str(scenario_path)).timing == "lockstep"
    )
    # an unclipped normal draw outside [0, 1) makes that one sample invalid, not the spec
    vary = {"link_loss_fraction": {"distribution": "normal", "mean": 0.0, "std": 0.5}}
    spec = cmp.parse_campaign(_table(scenario_path, vary=vary), str(scenario_path))
    samples = [cmp.build_sample(spec, i) for i in range(20)]
    outside = [s for s in samples if not 0.0 <= s.values["link_loss_fraction"] < 1.0]
    assert outside and all("outside its domain: must be in [0, 1)" in s.invalid for s in outside)
    assert all(s.invalid == "" for s in samples if s not in outside)


def test_a_sample_sets_both_directions_with_its_own_fault_seed(spec: cmp.CampaignSpec) -> None:
    seeds = set()
    for i in range(6):
        sample = cmp.build_sample(spec, i)
        link = sample.scenario.link
        v = sample.values
        for d in (link.to_vehicle, link.to_bridge):
            assert d.loss == v["link_loss_fraction"]  # replaces the base's to_bridge 5 %
            assert d.jitter_ms == v["link_jitter_ms"]
            assert d.duplicate == 0.01  # what the spec does not vary stays the base's
        assert link.seed == cmp.link_seed(spec.seed, i) != spec.scenario.link.seed
        assert cmp.build_sample(spec, i).scenario.link == link  # the same every time
        seeds.add(link.seed)
    assert len(seeds) == 6
    assert cmp.build_sample(replace(spec, seed=12), 0).scenario.link.seed not in seeds


def test_timing_enters_the_fingerprint_only_when_realtime(spec: cmp.CampaignSpec) -> None:
    assert spec.fingerprint() != replace(spec, timing="lockstep").fingerprint()
    bundled = cmp.load_campaign("paper-robustness")
    assert bundled.timing == "lockstep"
    assert bundled.fingerprint() == "d3fdb0f01fe63517"  # unchanged: old folders resume


def test_latency_compensation_reaches_the_runs_and_the_fingerprint(
    spec: cmp.CampaignSpec, scenario_path: Path
) -> None:
    off = cmp.parse_campaign(_table(scenario_path, latency_compensation="off"), str(scenario_path))
    assert spec.latency_compensation == "auto" and off.latency_compensation == "off"
    assert off.fingerprint() != spec.fingerprint()  # "auto" leaves earlier folders as they were
    rows = {
        c: cmp.run_controller(s, cmp.build_sample(s, 1), "aqcsm")
        for c, s in (("auto", spec), ("off", off))
    }
    for r in rows.values():  # flown (settled or not), not an error
        assert not r["failure"].startswith(("exception", "diverged", "link failed")), r
        assert r["control_steps"]
    # the same sample and link, flown with and without prediction: different trajectories
    assert rows["auto"]["roll_iae_rad_s"] != rows["off"]["roll_iae_rad_s"]


def test_bundled_link_robustness_spec() -> None:
    spec = cmp.load_campaign("link-robustness")
    assert spec.controllers == ("aqcsm", "smc", "pid")
    assert spec.timing == "realtime" and spec.scenario.name == "paper-nominal"
    assert spec.link_parameters == ("link_loss_fraction", "link_jitter_ms")
    assert spec.envelope == ("link_loss_fraction", "link_jitter_ms")
    values = [cmp.sample_parameters(spec, i) for i in range(spec.samples)]
    assert max(v["link_loss_fraction"] for v in values) < 0.3
    assert max(v["link_jitter_ms"] for v in values) < 5.0


# --- flying through the link ---------------------------------------------------------------


def test_link_rows_count_what_the_link_did(
    spec: cmp.CampaignSpec, reference: list[cmp.Row]
) -> None:
    assert [(r["sample"], r["controller"]) for r in reference] == [
        (s, c) for s in range(4) for c in ("aqcsm", "pid")
    ]
    assert {"control_steps", "link_datagrams_lost"} <= set(reference[0])
    clean_steps = round(spec.scenario.duration_s * 1000) + 1
    for r in reference:
        assert r["failure"] == "" or r["failure"].startswith("not settled")
        assert r["link_datagrams_lost"] > 0
        assert r["control_steps"] < clean_steps  # lost samples are never controlled
    # the link's realisation does not depend on the controller (same traffic, same seed)
    by_sample: dict[int, set[tuple[int, int]]] = {}
    for r in reference:
        by_sample.setdefault(r["sample"], set()).add((r["control_steps"], r["link_datagrams_lost"]))
    assert all(len(v) == 1 for v in by_sample.values())
    # more loss, fewer samples controlled
    aq = sorted((r for r in reference if r["controller"] == "aqcsm"), key=lambda r: r["sample"])
    by_loss = sorted(aq, key=lambda r: r["link_loss_fraction"])
    assert by_loss[0]["control_steps"] > by_loss[-1]["control_steps"]


def test_link_table_is_the_same_on_two_workers_and_other_batches(
    spec: cmp.CampaignSpec, reference: list[cmp.Row], tmp_path: Path
) -> None:
    result = cmp.run_campaign(spec, tmp_path, workers=2, batch_size=3, figures=False)
    assert result.complete
    assert cmp.read_table(tmp_path) == reference
    summary = result.summary
    assert summary["timing"] == "realtime"
    for c in spec.controllers:
        bins = summary["controllers"][c]["by_parameter"]
        assert set(bins) == {"link_loss_fraction", "link_jitter_ms"}
        assert sum(b["runs"] for b in bins["link_loss_fraction"]) == 4
        assert bins["link_loss_fraction"][0]["low"] == 0.0
        assert bins["link_loss_fraction"][-1]["high"] == 0.3


@pytest.mark.skipif(not HAVE_DASK, reason="dask.distributed is not installed (mavctl[campaign])")
def test_link_table_is_the_same_on_dask(
    spec: cmp.CampaignSpec, reference: list[cmp.Row], tmp_path: Path
) -> None:
    result = cmp.run_campaign(
        spec, tmp_path, backend="dask", workers=2, batch_size=2, figures=False
    )
    assert result.complete
    assert cmp.read_table(tmp_path) == reference


def test_realtime_on_a_clean_link_flies_the_lockstep_trajectory(scenario_path: Path) -> None:
    clean = SCENARIO.split("[link]")[0]
    path = scenario_path.parent / "clean.toml"
    path.write_text(clean, encoding="utf-8")
    # (no disturbance: the realtime vehicle's scenario clock starts at arming, 20 ms before
    # the first sample, so a disturbance would act earlier than in lockstep)
    vary = {"inertia_delta_scale": {"distribution": "uniform", "low": 0.0, "high": 1.0}}
    table = _table(path, vary=vary, samples=1)
    lockstep = cmp.parse_campaign(table, str(path))
    realtime = cmp.parse_campaign(dict(table, timing="realtime"), str(path))
    assert lockstep.timing == "lockstep" and "control_steps" not in cmp.columns(lockstep)
    for c in ("aqcsm", "pid"):
        a = cmp.run_controller(lockstep, cmp.build_sample(lockstep, 0), c)
        b = cmp.run_controller(realtime, cmp.build_sample(realtime, 0), c)
        assert b.pop("control_steps") == 1501 and b.pop("link_datagrams_lost") == 0
        assert a == b


def test_a_link_that_never_lets_the_flight_start_is_not_a_controller_failure(
    scenario_path: Path,
) -> None:
    vary = {"link_loss_fraction": {"distribution": "choice", "values": [0.97]}}
    spec = cmp.parse_campaign(
        _table(scenario_path, vary=vary, controllers=["pid"], samples=1), str(scenario_path)
    )
    short = replace(spec, scenario=replace(spec.scenario, duration_s=0.1))
    row = cmp.run_controller(short, cmp.build_sample(short, 0), "pid")
    assert row["failure"].startswith("link failed: no end after")
    assert row["settled"] is False
    summary = summarise(short, [row], 1, {}, True)
    entry = summary["controllers"]["pid"]
    assert entry["link_failed"] == 1 and entry["invalid"] == 0
    assert entry["success_rate"] is None and entry["failures"] == {}
    assert summary["link_failed_samples"] == 1
