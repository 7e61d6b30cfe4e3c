"""Regenerate the Solo calibration (:mod:`mavctl.calibration`) from the Solo log.

``python -m tools.calibrate [LOG]`` fits the yaw torque coefficient c alone (motor time
constant fixed) and c with the motor time constant on each yaw turn of the log, and prints
the per-turn values, their mean and spread; compare them with mavctl/calibration.py.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from mavctl import calibration
from tools.compare.constants import default_constants
from tools.compare.window import load_window
from tools.fit import fit_plant
from tools.logtypes import read_log

DEFAULT_LOG = Path("../shared/flightlogs") / calibration.SOURCE_LOG


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else DEFAULT_LOG
    if not path.exists():
        print(f"python -m tools.calibrate: no such log: {path}", file=sys.stderr)
        return 2
    log = read_log(path)
    base = replace(
        default_constants(log), motor_time_constant_s=calibration.SOLO_MOTOR_TIME_CONSTANT_S.value
    )
    print(f"motor_max_thrust_n from MOT_THST_HOVER: {base.motor_max_thrust_n:.4f} N")
    alone, joint = [], []
    for n in (1, 2, 3):
        w = load_window(log, n)
        r = fit_plant(
            w,
            base,
            rate_hz=400.0,
            output="motors",
            fitted=("yaw_torque_per_thrust_m",),
            max_evaluations=30,
        )
        j = fit_plant(w, base, rate_hz=400.0, output="motors", max_evaluations=40)
        alone.append(r.constants.yaw_torque_per_thrust_m)
        joint.append((j.constants.yaw_torque_per_thrust_m, j.constants.motor_time_constant_s))
        print(
            f"turn {n}: c alone {alone[-1]:.6f} m (RMS {r.rms_before_deg:.3f} -> "
            f"{r.rms_after_deg:.3f} deg); joint c {joint[-1][0]:.6f} m, "
            f"T_m {joint[-1][1]:.6f} s (RMS {j.rms_after_deg:.3f} deg)"
        )
    est = calibration.Estimate.of(tuple(alone))
    print(f"c = {est.value:.5f} ± {est.spread:.5f} m (mean ± sd of {len(alone)} turns)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
