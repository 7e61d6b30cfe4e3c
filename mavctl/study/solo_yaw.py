"""The paper's Sec. 4.4 on the real Solo's yaw turns: simulated AQCSM and SMC, the emulated
PID, and the logged ArduCopter PID, on the log's own time axis (the study's own numbers and
verdict; the log reading and the flights are the log toolkit's, ``tools.compare``).

For each yaw turn of the Solo log (``tools.manoeuvres``), every controller flies the turn
on the calibrated plant (``mavctl compare``'s machinery: the logged initial attitude, the
logged desired attitude, the Solo's motors at 400 Hz, in-process). All tracking numbers are
taken at the log's sample times (ATT/RATE, about 10 Hz), for the logged flight and the
simulated ones alike, so the comparison is fair by construction:

- ``rms_error_deg``: RMS of the yaw tracking error over the turn and its settling time;
- ``rate_rms_error_deg_s``: RMS of the yaw-rate tracking error (what the paper plots);
- ``rate_error_tv_deg_s2``: total variation of the yaw-rate error per second, the
  smoothness measure ("AQCSM is smoother"): lower is smoother.

``solo_yaw_study(path)`` returns ``{"log": name, "turns": [...], "verdict": {...}}``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from tools.compare import DEG, CompareError
from tools.compare.constants import default_constants
from tools.compare.simulation import resolve_reference, simulate
from tools.compare.tracking import logged_tracking, sim_tracking, tracking_metrics
from tools.compare.window import load_window
from tools.logtypes import read_log
from tools.manoeuvres import SETTLE_S

CONTROLLERS = ("aqcsm", "smc", "pid")
RATE_HZ = 400.0


def rate_error_tv_deg_s2(time_s: np.ndarray, rate_error_rad_s: np.ndarray) -> float:
    """Total variation of the yaw-rate error per second of the interval (deg/s²)."""
    if time_s.size < 2:
        return math.nan
    span = float(time_s[-1] - time_s[0])
    return float(np.sum(np.abs(np.diff(rate_error_rad_s))) * DEG / span) if span > 0 else math.nan


def _turn_numbers(window: Any, tr: Any) -> dict[str, Any]:
    m = window.manoeuvre
    out = tracking_metrics(window, tr)
    mask = (tr.time_s >= 0.0) & (tr.time_s <= m.end_s - m.start_s + SETTLE_S)
    if tr.rate_error_rad_s is not None and bool(mask.any()):
        out["rate_error_tv_deg_s2"] = rate_error_tv_deg_s2(
            tr.time_s[mask], tr.rate_error_rad_s[mask]
        )
    return out


def solo_yaw_study(path: Path) -> dict[str, Any]:
    """Every yaw turn of the log × (logged PID, simulated aqcsm, smc, pid)."""
    log = read_log(path)
    constants = default_constants(log)
    turns = []
    number = 1
    while True:
        try:
            window = load_window(log, number)
        except CompareError:  # no manoeuvre with this number: all turns done
            break
        m = window.manoeuvre
        entry: dict[str, Any] = {
            "turn": number,
            "magnitude_deg": m.magnitude_deg,
            "start_s": m.start_rel_s,
            "logged": _turn_numbers(window, logged_tracking(window)),
        }
        for ctl in CONTROLLERS:
            run = simulate(
                window,
                ctl,
                constants,
                reference=resolve_reference("auto", ctl),
                rate_hz=RATE_HZ,
                output="motors",
            )
            numbers = _turn_numbers(window, sim_tracking(window, run))
            t = run.time_s
            tq = run.torque_nm[:, 2]
            numbers["torque_chattering_nm_s"] = (
                float(np.sum(np.abs(np.diff(tq))) / (t[-1] - t[0])) if t.size > 1 else math.nan
            )
            entry[ctl] = numbers
        turns.append(entry)
        number += 1
    return {
        "log": path.name,
        "plant": constants.to_dict(),
        "turns": turns,
        "verdict": smoother_verdict(turns),
    }


def smoother_verdict(turns: list[dict[str, Any]]) -> dict[str, Any]:
    """AQCSM smoother than SMC and than the logged PID: a lower yaw-rate-error total
    variation on every turn."""
    if not turns:
        return {"status": "not evaluated", "lines": ["no yaw turn in the log"]}
    lines = []
    good = True
    for t in turns:
        a = t["aqcsm"].get("rate_error_tv_deg_s2")
        s = t["smc"].get("rate_error_tv_deg_s2")
        lg = t["logged"].get("rate_error_tv_deg_s2")
        ok = a is not None and s is not None and lg is not None and a < s and a < lg
        good = good and ok
        lines.append(
            f"turn {t['turn']} ({t['magnitude_deg']:+.0f}°): yaw-rate error variation "
            f"aqcsm {a:.0f}, smc {s:.0f}, logged PID {lg:.0f} deg/s² "
            f"({'aqcsm smoother than both' if ok else 'aqcsm not smoother than both'})"
        )
    return {"status": "holds" if good else "fails", "lines": lines}
