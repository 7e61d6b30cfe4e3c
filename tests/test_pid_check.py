"""The PID emulation against the Solo's logged rate-controller outputs (tools.pid_check).

Source of the numbers: ../shared/flightlogs/solo_opensolo-4.0.1_guided_yaw_turns.BIN, yaw
turn 1 (+81.7° at 16.66 s), RATE ROut/POut/YOut (ArduCopter's normalised rate outputs).
Measured when this test was written: rate loop alone r = 0.95 / 0.96 / 1.00, gain
0.24 / 0.70 / 0.75 (the logged integrators carry a trim the window does not start with);
through the angle loop and input shaping yaw does not agree (r = -0.22, gain -2.26).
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
    from tools.compare import load_window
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
