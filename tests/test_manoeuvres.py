"""Manoeuvre finder and attitude view on the shared logs."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from tests.shared_logs import AC32, SOLO, TLOG, need
from tools.attitude_view import AttitudeView, attitude_view
from tools.logtypes import read_log
from tools.manoeuvres import LowRateError, find_manoeuvres


@functools.cache
def _view(path: Path) -> AttitudeView:
    return attitude_view(read_log(path))


def test_solo_finds_exactly_the_three_guided_yaw_turns() -> None:
    view = _view(need(SOLO))
    found = find_manoeuvres(view)
    assert [m.axis for m in found] == ["yaw", "yaw", "yaw"]
    expected = [(16.7, 19.2, 82.0), (26.1, 28.9, 105.0), (37.2, 40.6, 139.0)]
    for m, (start, end, deg) in zip(found, expected, strict=True):
        assert m.mode == "GUIDED"
        assert abs(m.start_rel_s - start) < 0.2
        assert abs(m.end_rel_s - end) < 0.3
        assert abs(m.magnitude_deg - deg) < 2.5
        assert 55.0 < m.peak_demanded_rate_deg_s < 65.0  # slew-limited near 60 deg/s
        assert m.time_to_90pct_s is not None and 1.7 <= m.time_to_90pct_s <= 2.7
        assert m.overshoot_pct is not None and m.overshoot_pct < 3.0
        assert m.tracking_iae_deg_s > 0


def test_solo_disarmed_change_is_excluded_only_by_the_airborne_rule() -> None:
    view = _view(need(SOLO))
    everything = find_manoeuvres(view, axes=("yaw",), airborne_only=False)
    late = [m for m in everything if 60.0 < m.start_rel_s < 74.0]
    assert late and abs(late[0].magnitude_deg) > 40.0  # the +50 deg change near 69 s
    assert not bool(view.is_armed(np.array([view.t0_s + late[0].start_rel_s]))[0])
    assert all(m.start_rel_s < 45.0 for m in find_manoeuvres(view, axes=("yaw",)))


def test_min_deg_and_axis_options() -> None:
    view = _view(need(SOLO))
    assert find_manoeuvres(view, axes=("roll", "pitch")) == []
    assert len(find_manoeuvres(view, axes=("yaw",), min_deg=100.0)) == 2


def test_view_units_and_yaw_branch() -> None:
    view = _view(need(SOLO))
    assert float(np.max(np.abs(view.roll_rad))) < 0.5  # hovering: radians, not degrees
    err = view.yaw_des_rad - view.yaw_rad
    assert float(np.max(np.abs(err))) <= np.pi + 1e-9
    assert bool(np.all(np.diff(view.time_s) >= 0))  # stale block left out
    assert view.rate_out is not None and view.rate_out.shape[1] == 3
    assert view.motor_pwm_us is not None and view.motor_pwm_us.shape[1] == 4
    assert [m.label for m in view.modes] == ["GUIDED", "LAND", "LOITER"]


def test_32_and_tlog_views() -> None:
    v32 = _view(need(AC32))
    assert v32.rate_time_s is None  # 3.2 logs have no RATE
    assert len(v32.armed) == 8
    assert find_manoeuvres(v32, axes=("yaw",))  # many pilot yaw manoeuvres
    vt = _view(need(TLOG))
    assert vt.kind == "tlog"
    assert vt.armed and vt.armed[0].start_s - vt.time_s[0] > 400.0  # armed from about 460 s
    # ATTITUDE at about 2.8 Hz: too slow for response metrics, refused in one line
    assert 2.0 < vt.attitude_rate_hz < 3.5
    with pytest.raises(LowRateError, match="below the 5 Hz"):
        find_manoeuvres(vt, axes=("yaw",))
    found = find_manoeuvres(vt, axes=("yaw",), min_rate_hz=1.0)
    assert found and all(m.mode in {"STABILIZE", "LOITER", "ALT_HOLD", "AUTO"} for m in found)
