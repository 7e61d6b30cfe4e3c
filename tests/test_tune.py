"""The tuning protocol (mavctl.study.tune): deterministic for a seed, budgeted, in the bounds."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import pytest

from mavctl.study import tune
from sitl_plant.scenario import Scenario


def fake_flier(calls: list[tuple[str, dict[str, Any], str]]) -> Any:
    """A flight stand-in: a smooth bowl in the options, with a judge verdict."""

    def fly(controller: str, options: Mapping[str, Any], scenario: Scenario) -> dict[str, Any]:
        calls.append((controller, dict(options), scenario.name))
        x = sum((math.log(float(v)) - 0.3) ** 2 for v in options.values()) if options else 1e3
        axes = {a: {"iae_rad_s": 0.01 * (1 + x), "chattering_nm_s": 1.0} for a in tune.AXES}
        env = {a: {"max_excursion_deg": 0.5} for a in tune.AXES}
        return {"axes": axes, "judgement": {"verdict": "ok", "envelope": {"axes": env}}}

    return fly


@pytest.mark.parametrize("controller", ["aqcsm", "smc-bl", "pid"])
def test_same_seed_same_parameters_and_the_budget_holds(controller: str) -> None:
    calls_a: list[Any] = []
    calls_b: list[Any] = []
    a = tune.tune(controller, 30, seed=7, flier=fake_flier(calls_a))
    b = tune.tune(controller, 30, seed=7, flier=fake_flier(calls_b))
    assert a.parameters == b.parameters and a.cost == b.cost
    assert calls_a == calls_b
    assert a.flights == len(calls_a) <= 30
    assert a.cost < a.default_cost
    c = tune.tune(controller, 30, seed=8, flier=fake_flier([]))
    assert c.parameters != a.parameters


def test_every_controller_gets_the_same_budget_and_the_training_set_is_not_the_papers() -> None:
    names = {s.name for s in tune.training_scenarios()}
    assert not any(n.startswith("paper") for n in names)
    for controller in tune.SPACES:
        calls: list[Any] = []
        r = tune.tune(controller, 24, seed=1, flier=fake_flier(calls))
        assert r.flights == 24  # whole evaluations of the 3 training flights
        assert {c[2] for c in calls} == names


def test_search_stays_inside_the_stability_bounds() -> None:
    space = tune.SPACES["smc-bl"]
    for r in (0.1, 1.0, 1.9):
        for k in (0.1, 1.24, 5.0):
            opts = space.to_options({"gain_nm": k, "loop_gain_r": r})
            assert tune.check_bounds("smc-bl", opts) == []
    assert tune.check_bounds("smc-bl", {"gain_nm": 1.24, "boundary_layer": 0.05}) != []
    assert tune.check_bounds("aqcsm-tde", {"b_bar_scale": 0.6}) == []
    assert tune.check_bounds("aqcsm-tde", {"b_bar_scale": 0.4}) != []


def test_the_shipped_parameters_are_inside_the_bounds_and_say_how_to_regenerate() -> None:
    data = tune.load_tuned()
    for name, entry in data["controllers"].items():
        assert tune.check_bounds(name, entry["options"]) == []
        assert entry["command"].startswith(f"mavctl tune {name} --budget ")
        assert entry["flights"] <= entry["budget_flights"]


def test_bad_requests_are_refused() -> None:
    with pytest.raises(tune.TuneError):
        tune.tune("nope", 30)
    with pytest.raises(tune.TuneError):
        tune.tune("smc", 3, flier=fake_flier([]))
    assert tune.main(["nope"]) == 2
    assert tune.main([]) == 2


def test_cost_counts_failure_and_chattering() -> None:
    ok = fake_flier([])("smc", {}, tune.training_scenarios()[0])
    base = tune.flight_cost(ok)
    failed = dict(ok, judgement=dict(ok["judgement"], verdict="failed"))
    assert tune.flight_cost(failed) == pytest.approx(base + tune.FAILED_PENALTY)
    noisy = {"axes": {a: dict(m, chattering_nm_s=101.0) for a, m in ok["axes"].items()}}
    noisy["judgement"] = ok["judgement"]
    assert tune.flight_cost(noisy) == pytest.approx(base + 3 * 100 * tune.CHATTER_WEIGHT)


def test_real_flights_give_the_same_parameters_for_the_same_seed() -> None:
    # one short training flight (1 s) so that two tunings of 4 flights each stay cheap
    from dataclasses import replace

    short = replace(tune.training_scenarios()[0], duration_s=1.0)
    a = tune.tune("smc", 4, seed=3, scenarios=[short])
    b = tune.tune("smc", 4, seed=3, scenarios=[short])
    assert a.flights == b.flights == 4
    assert a.parameters == b.parameters and a.cost == b.cost and a.history == b.history
