"""bench.ardupilot without a SITL: how a cell's label becomes the `mavctl run` it flies,
and how the 1.5x goal is read for every AQCSM cell."""

from __future__ import annotations

import pytest

from bench.ardupilot import YARDSTICK, controller_args, goal
from mavctl.cli import build_parser
from mavctl.study.tune import tuned_options


def _options(extra: tuple[str, ...]) -> dict[str, object]:
    """The controller options `mavctl run` reads from these arguments."""
    args = build_parser().parse_args(
        ["run", "--connect", "udpout:127.0.0.1:14550", "--controller", "aqcsm", *extra]
    )
    return dict(args.option)


@pytest.mark.parametrize("controller", ["aqcsm", "pid"])
def test_tuned_label_flies_the_shipped_tuning(controller: str) -> None:
    name, extra = controller_args(f"{controller}[tuned]")
    assert name == controller
    shipped = tuned_options(controller)
    assert shipped  # the shipped tuned.json has this controller
    assert _options(extra) == pytest.approx(shipped, rel=0, abs=0)


def test_bare_name_flies_its_defaults() -> None:
    assert controller_args("aqcsm") == ("aqcsm", ())


def test_study_label_with_its_options() -> None:
    name, extra = controller_args("aqcsm[paper-eps]")
    assert name == "aqcsm"
    assert _options(extra) == {"epsilon": 0.7}


def test_unknown_or_unflyable_labels_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown controller label"):
        controller_args("aqcsm[nonsense]")
    with pytest.raises(ValueError, match="printed sign"):
        controller_args("aqcsm[as-printed]")


def _cell(settle: float, residual: float) -> dict[str, float]:
    return {"settling_time_s": settle, "steady_state_error_deg": residual}


def test_goal_for_every_aqcsm_cell() -> None:
    summary = {
        "roll": {
            YARDSTICK: _cell(0.5, 0.02),
            "aqcsm": _cell(1.0, 0.04),
            "aqcsm[tuned]": _cell(0.7, 0.029),
            "pid[tuned]": _cell(0.6, 0.01),
        }
    }
    g = goal(summary)["roll"]
    assert g["met"] is False  # the default cell stays at the top level
    assert g["ratios"]["settling_time_s"] == pytest.approx(2.0)
    assert set(g["cells"]) == {"aqcsm", "aqcsm[tuned]"}
    tuned = g["cells"]["aqcsm[tuned]"]
    assert tuned["met"] is True
    assert tuned["ratios"]["steady_state_error_deg"] == pytest.approx(1.45)
