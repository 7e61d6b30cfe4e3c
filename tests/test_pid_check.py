"""The PID emulation against the Solo's logged rate-controller outputs (tools.pid_check).

Source of the numbers: ../shared/flightlogs/solo_opensolo-4.0.1_guided_yaw_turns.BIN, yaw
turn 1 (+81.7° at 16.66 s, log window 235.70-240.72 s), RATE ROut/POut/YOut (ArduCopter's
normalised rate outputs), the log's own ATC_* parameters. Measured when this test was
written (r; slope with intercept):
- rate loop alone: roll 0.95; 0.85, pitch 0.96; 0.90, yaw 1.00; 1.02 (through the origin
  the gains are 0.24 / 0.70 / 0.75: the logged integrators carry a trim of -0.02 to -0.03
  the window does not start with);
- open loop from the logged attitude target (ATT DesRoll/DesPitch/DesYaw as the target,
  its derivative as feed-forward): roll 0.94; 0.86, pitch 0.96; 0.91, yaw 0.99; 1.00;
- the same target shaped a second time (fed to ``update`` as a reference): yaw r = -0.22,
  gain -2.26, the disagreement this check found first.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.shared_logs import SOLO, needs
from tools.pid_check import compare_outputs


def test_compare_outputs_reports_correlation_and_gain() -> None:
    t = np.linspace(0, 1, 50)
    logged = np.sin(6 * t)
    m = compare_outputs(2.0 * logged, logged)
    assert m["correlation"] == pytest.approx(1.0) and m["gain_ratio"] == pytest.approx(2.0)
    m = compare_outputs(-0.5 * logged, logged)
    assert m["correlation"] == pytest.approx(-1.0) and m["gain_ratio"] == pytest.approx(-0.5)
    assert compare_outputs(np.zeros(2), np.zeros(2))["correlation"] is None


@needs(SOLO)
def test_rate_loop_matches_the_logged_outputs_on_a_yaw_turn() -> None:
    from mavctl.control.pid import PidGains
    from tools.compare.window import load_window
    from tools.logtypes import read_log
    from tools.pid_check import logged_outputs, rate_loop_outputs

    log = read_log(SOLO)
    window = load_window(log, 1)
    gains = PidGains.from_params(
        {k: float(v) for k, v in log.params.items() if k.startswith("ATC_")}
    )
    t, emulated = rate_loop_outputs(window, gains)
    logged = logged_outputs(window, t)
    yaw = compare_outputs(emulated[:, 2], logged[:, 2])
    assert yaw["correlation"] is not None and yaw["correlation"] > 0.95
    assert yaw["gain_ratio"] is not None and 0.6 < yaw["gain_ratio"] < 0.9
    for axis in (0, 1):
        m = compare_outputs(emulated[:, axis], logged[:, axis])
        assert m["correlation"] is not None and m["correlation"] > 0.9


@pytest.mark.skipif(not SOLO.exists(), reason="the shared Solo log is not present")
def test_open_loop_from_the_logged_attitude_target_matches_the_logged_outputs() -> None:
    from mavctl.control.pid import PidGains
    from tools.compare.window import load_window
    from tools.logtypes import read_log
    from tools.pid_check import logged_outputs, open_loop_outputs

    log = read_log(SOLO)
    window = load_window(log, 1)
    gains = PidGains.from_params(
        {k: float(v) for k, v in log.params.items() if k.startswith("ATC_")}
    )
    t, emulated = open_loop_outputs(window, gains)
    logged = logged_outputs(window, t)
    yaw = compare_outputs(emulated[:, 2], logged[:, 2])
    assert yaw["correlation"] is not None and yaw["correlation"] > 0.95
    assert yaw["slope"] is not None and 0.9 < yaw["slope"] < 1.1
    for axis in (0, 1):
        m = compare_outputs(emulated[:, axis], logged[:, axis])
        assert m["correlation"] is not None and m["correlation"] > 0.85
        assert m["slope"] is not None and 0.7 < m["slope"] < 1.2
    # The logged DesYaw is already ArduCopter's shaped target: shaping it again lags the
    # target behind the vehicle and the yaw output turns against the logged one.
    t2, reshaped = open_loop_outputs(window, gains, reshape=True)
    again = compare_outputs(reshaped[:, 2], logged_outputs(window, t2)[:, 2])
    assert again["correlation"] is not None and again["correlation"] < 0.0


def test_compare_outputs_slope_ignores_a_constant_offset() -> None:
    t = np.linspace(0, 1, 50)
    logged = np.sin(6 * t) + 0.3
    m = compare_outputs(np.sin(6 * t), logged)
    assert m["slope"] == pytest.approx(1.0) and m["offset"] == pytest.approx(-0.3)
    assert m["gain_ratio"] is not None and m["gain_ratio"] < 1.0
