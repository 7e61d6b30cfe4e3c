"""ArduCopter 3.2/3.3 attitude-controller parameters mapped to the 3.4+ names the PID
emulation takes (``mavctl.control.pid``).

The mapping is the one ArduCopter itself applies when a 3.3 vehicle is upgraded to 3.4
(``Copter::convert_pid_parameters`` in ArduCopter/Parameters.cpp):

* ``RATE_{RLL,PIT,YAW}_{P,I,D}`` -> ``ATC_RAT_*_{P,I,D}`` times 0.9 on X, V and H frames
  (a ±1 motor input now gives full rotation) and 1.27 otherwise (radians instead of
  centidegrees, motor input ±1 instead of ±4500);
* ``RATE_*_IMAX`` -> ``ATC_RAT_*_IMAX`` divided by 4500;
* ``RATE_*_FILT_HZ`` -> the error filter ``ATC_RAT_*_FLTE`` (3.3 filtered the PID input,
  the rate error), unscaled; ``STB_{RLL,PIT,YAW}_P`` -> ``ATC_ANG_*_P``, unscaled;
* ``THR_MID`` -> ``MOT_THST_HOVER`` times 0.001; ``RC_FEEL_RP`` -> ``ATC_INPUT_TC`` =
  1 / (2 + 0.1 RC_FEEL_RP).

Two of the 3.3 attitude-controller's own names changed later without a conversion table
(ArduCopter 3.5 split roll and pitch): ``ATC_ACCEL_RP_MAX`` (cdeg/s²) is taken for both
``ATC_ACCEL_R_MAX`` and ``ATC_ACCEL_P_MAX``, and ``ATC_RATE_RP_MAX`` (cdeg/s) for both
``ATC_RATE_R_MAX`` and ``ATC_RATE_P_MAX`` (deg/s, so divided by 100); ``ATC_RATE_Y_MAX``
kept its name but changed from cdeg/s to deg/s (divided by 100). The frame type is
``FRAME`` (0 plus, 1 X, 2 V, 3 H) before 3.5.
"""

from __future__ import annotations

from collections.abc import Mapping

LEGACY_MARKERS = ("RATE_RLL_P", "RATE_PIT_P", "RATE_YAW_P", "STB_RLL_P", "STB_PIT_P")
_AXES = {"RLL": "RLL", "PIT": "PIT", "YAW": "YAW"}
X_LIKE_FRAME_TYPES = frozenset({1, 2, 3})


def is_legacy(params: Mapping[str, float]) -> bool:
    """True if ``params`` are those of the 3.3-and-older attitude controller."""
    return any(n in params for n in LEGACY_MARKERS)


def modern_params(params: Mapping[str, float]) -> tuple[dict[str, float], list[str]]:
    """``params`` with legacy names replaced by their 3.4+ equivalents; notes on what was
    mapped (empty when nothing was)."""
    if not is_legacy(params):
        return dict(params), []
    frame_type = int(params.get("FRAME_TYPE", params.get("FRAME", 1)))
    scale = 0.9 if frame_type in X_LIKE_FRAME_TYPES else 1.27
    out = {k: float(v) for k, v in params.items()}
    notes = [
        "ArduCopter 3.3-style parameters mapped as ArduCopter's own 3.3->3.4 conversion does "
        f"(rate PID gains x{scale:g} for frame type {frame_type}, IMAX / 4500)"
    ]
    for axis in _AXES:
        for term in ("P", "I", "D"):
            old = f"RATE_{axis}_{term}"
            if old in params:
                out[f"ATC_RAT_{axis}_{term}"] = float(params[old]) * scale
        if f"RATE_{axis}_IMAX" in params:
            out[f"ATC_RAT_{axis}_IMAX"] = float(params[f"RATE_{axis}_IMAX"]) / 4500.0
        if f"RATE_{axis}_FILT_HZ" in params:
            out[f"ATC_RAT_{axis}_FLTE"] = float(params[f"RATE_{axis}_FILT_HZ"])
        if f"STB_{axis}_P" in params:
            out[f"ATC_ANG_{axis}_P"] = float(params[f"STB_{axis}_P"])
    if "ATC_ACCEL_RP_MAX" in params:
        out["ATC_ACCEL_R_MAX"] = out["ATC_ACCEL_P_MAX"] = float(params["ATC_ACCEL_RP_MAX"])
    if "ATC_RATE_RP_MAX" in params:
        out["ATC_RATE_R_MAX"] = out["ATC_RATE_P_MAX"] = float(params["ATC_RATE_RP_MAX"]) / 100.0
    if "ATC_RATE_Y_MAX" in params:  # same name, cdeg/s before 3.4's deg/s
        out["ATC_RATE_Y_MAX"] = float(params["ATC_RATE_Y_MAX"]) / 100.0
    if "THR_MID" in params and "MOT_THST_HOVER" not in params:
        out["MOT_THST_HOVER"] = float(params["THR_MID"]) * 0.001
    if "RC_FEEL_RP" in params and "ATC_INPUT_TC" not in params:
        out["ATC_INPUT_TC"] = 1.0 / (2.0 + 0.1 * float(params["RC_FEEL_RP"]))
    for old in ("ATC_ACCEL_RP_MAX", "ATC_RATE_RP_MAX"):
        out.pop(old, None)
    for key in [k for k in out if k.startswith(("RATE_RLL_", "RATE_PIT_", "RATE_YAW_", "STB_"))]:
        del out[key]
    return out, notes
