"""Controller options: every name, type and range checked, with one line naming the option."""

from __future__ import annotations

import math

import pytest

from mavctl.control.base import ControllerContext
from mavctl.control.options import OptionError
from mavctl.control.registry import REGISTRY, make_controller, option_specs

CTX = ControllerContext(torque_limit_nm=(5.0, 5.0, 5.0))


@pytest.mark.parametrize(
    ("name", "options", "words"),
    [
        (
            "pid",
            {"ATC_RAT_RLL_PP": 0.3},
            ["ATC_RAT_RLL_PP", "unknown", "did you mean ATC_RAT_RLL_P"],
        ),
        ("pid", {"ATC_RAT_RLL_P": "abc"}, ["ATC_RAT_RLL_P", ">= 0", "abc"]),
        ("pid", {"ATC_RAT_RLL_P": -0.1}, ["ATC_RAT_RLL_P", ">= 0"]),
        ("pid", {"ATC_RAT_RLL_IMAX": 2.0}, ["ATC_RAT_RLL_IMAX", "<= 1"]),
        ("pid", {"RATE_RLL_P": 0.15}, ["RATE_RLL_P", "3.3 and older"]),
        ("aqcsm", {"beta": [1, 1]}, ["beta", "3 values", "got 2"]),
        ("aqcsm", {"epsilon": "abc"}, ["epsilon", ">= 0", "rad/s", "abc"]),
        ("aqcsm", {"epsilon": -1}, ["epsilon", ">= 0", "-1"]),
        ("aqcsm", {"lambda": 0}, ["lambda", "> 0"]),
        ("aqcsm", {"alpha_max": math.inf}, ["alpha_max", "> 0"]),
        ("aqcsm", {"alpha_max": math.nan}, ["alpha_max"]),
        ("aqcsm", {"variant": "x"}, ["variant", "integral, tde, direct"]),
        ("aqcsm", {"adapt": "maybe"}, ["adapt", "true or false"]),
        ("aqcsm", {"no_such_gain": 1}, ["no_such_gain", "unknown", "known: lambda"]),
        ("aqcsm", {"alpha0": 20}, ["alpha0=20", "alpha_min <= alpha0 <= alpha_max"]),
        ("smc-bl", {"boundary_layer": [0.1, "x", 0.1]}, ["boundary_layer", "> 0"]),
        ("smc", {"gain_nm": True}, ["gain_nm"]),
    ],
)
def test_a_wrong_option_is_one_line_naming_it(
    name: str, options: dict[str, object], words: list[str]
) -> None:
    with pytest.raises(OptionError) as info:
        make_controller(name, CTX, options)
    text = str(info.value)
    assert "\n" not in text
    for word in words:
        assert word in text, (word, text)


def test_valid_options_are_applied() -> None:
    ctl = make_controller("aqcsm", CTX, {"epsilon": 0.05, "beta": [1, 2, 3], "adapt": "false"})
    params = ctl.params  # type: ignore[attr-defined]
    assert params.epsilon == (0.05, 0.05, 0.05)
    assert params.beta == (1.0, 2.0, 3.0)
    assert params.adapt is False
    assert make_controller("aqcsm", CTX, {"max_step_periods": math.inf}) is not None


def test_pid_names_are_case_insensitive_and_applied() -> None:
    ctl = make_controller("pid", CTX, {"atc_rat_rll_p": 0.2})
    assert ctl.gains.rate_roll.p == pytest.approx(0.2)  # type: ignore[attr-defined]


@pytest.mark.parametrize("name", list(REGISTRY))
def test_every_controller_lists_its_options(name: str) -> None:
    specs = option_specs(name)
    assert specs
    assert all(s.accepted and s.default for s in specs)
