"""The recording's channels: topic -> (schema name, JSON schema), as Foxglove reads them."""

from __future__ import annotations

from typing import Any

from mavctl.control.base import AXES


def _num(description: str) -> dict[str, Any]:
    return {"type": ["number", "null"], "description": description}


def _int(description: str) -> dict[str, Any]:
    return {"type": "integer", "description": description}


def _obj(props: dict[str, Any], description: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object", "properties": props}
    if description:
        out["description"] = description
    return out


def _xyz(unit: str) -> dict[str, Any]:
    return _obj({k: _num(f"{k} ({unit})") for k in ("x", "y", "z")})


_AXIS = _obj(
    {
        "ref_rad": _num("the reference angle"),
        "error_rad": _num("reference minus measured angle, wrapped to ±π"),
        "sigma": _num("sliding variable (rad/s; rate error for PID)"),
        "sigma_dot": _num("its derivative as the controller used it (rad/s²)"),
        "alpha": _num("adaptive gain (null if the controller has none)"),
        "torque_nm": _num("commanded torque"),
        "saturated": {"type": "boolean", "description": "the command hit the torque limit"},
    }
)

CHANNELS: dict[str, tuple[str, dict[str, Any]]] = {
    "/telemetry/attitude": (
        "mavctl.Attitude",
        _obj(
            {
                "time_boot_ms": _int("vehicle boot time (ms)"),
                "roll_rad": _num("roll"),
                "pitch_rad": _num("pitch"),
                "yaw_rad": _num("yaw"),
                "rate_frd_rad_s": _xyz("rad/s"),
            },
            "ATTITUDE as received",
        ),
    ),
    "/telemetry/imu": (
        "mavctl.HighresImu",
        _obj(
            {
                "time_usec": _int("vehicle time (µs)"),
                "accel_frd_m_s2": _xyz("m/s²"),
                "gyro_frd_rad_s": _xyz("rad/s"),
            },
            "HIGHRES_IMU as received",
        ),
    ),
    "/command": (
        "mavctl.Command",
        _obj(
            {
                "message": {"type": "string"},
                "time_usec": _int("the stamp of the sample it answers (µs)"),
                "controls": {"type": "array", "items": {"type": "number"}},
                "body_rate_frd_rad_s": _xyz("rad/s"),
                "thrust": _num("normalised thrust"),
            },
            "the command as sent (SET_ACTUATOR_CONTROL_TARGET, HIL_ACTUATOR_CONTROLS or "
            "SET_ATTITUDE_TARGET)",
        ),
    ),
    "/controller": (
        "mavctl.ControllerDiagnostics",
        _obj(
            {"t_s": _num("scenario time"), **{a: _AXIS for a in AXES}},
            "one control step: reference, error and the controller's internal state per axis",
        ),
    ),
    "/plant/truth": (
        "mavctl.PlantTruth",
        _obj(
            {
                "time_usec": _int("vehicle time (µs)"),
                "q_frd2ned": _obj({k: _num(k) for k in ("w", "x", "y", "z")}),
                "roll_rad": _num("true roll"),
                "pitch_rad": _num("true pitch"),
                "yaw_rad": _num("true yaw"),
                "rate_frd_rad_s": _xyz("rad/s"),
            },
            "the plant's true state (HIL_STATE_QUATERNION from the bundled plant)",
        ),
    ),
    "/link/stats": (
        "mavctl.LinkStats",
        _obj(
            {
                "rx_frames_per_s": _num("frames received per wall second"),
                "tx_frames_per_s": _num("frames sent per wall second"),
                "steps_per_s": _num("control steps per wall second"),
                "realtime_factor": _num("vehicle seconds per wall second"),
                "latency_ms_mean": _num("telemetry in -> command out, this interval"),
                "latency_ms_max": _num("telemetry in -> command out, this interval"),
                "seq_lost": _int("frames missing by sequence number (cumulative)"),
                "missed_periods": _int("gaps in the sample clock (cumulative)"),
                "stale_events": _int("telemetry went stale (cumulative)"),
                "samples_skipped": _int("duplicate or old samples (cumulative)"),
                "rejected_values": _int("non-finite telemetry (cumulative)"),
                "decoder": _obj({}, "the session's DecodeStats (CRC failures: bad_crc)"),
                "vehicle_time_us": _int("the vehicle's time of the latest sample (µs)"),
            }
        ),
    ),
    "/events": (
        "mavctl.Event",
        _obj(
            {
                "kind": {"type": "string"},
                "text": {"type": "string"},
                "severity": _int("MAV_SEVERITY, where it applies"),
                "vehicle_time_us": _int("the vehicle's time of the latest sample (µs)"),
            },
            "arming, failsafe, stale telemetry, session states, acknowledgements, STATUSTEXT",
        ),
    ),
    "/tf": (
        "foxglove.FrameTransform",
        {
            "type": "object",
            "description": "the vehicle's attitude (ATTITUDE as received) for the 3D panel: "
            "parent 'world' (ENU), child 'base_link' (FLU)",
            "properties": {
                "timestamp": _obj({"sec": {"type": "integer"}, "nsec": {"type": "integer"}}),
                "parent_frame_id": {"type": "string"},
                "child_frame_id": {"type": "string"},
                "translation": _obj({k: {"type": "number"} for k in ("x", "y", "z")}),
                "rotation": _obj({k: {"type": "number"} for k in ("x", "y", "z", "w")}),
            },
        },
    ),
    "/log": (
        "foxglove.Log",
        {
            "type": "object",
            "properties": {
                "timestamp": _obj({"sec": {"type": "integer"}, "nsec": {"type": "integer"}}),
                "level": {"type": "integer"},
                "message": {"type": "string"},
                "name": {"type": "string"},
                "file": {"type": "string"},
                "line": {"type": "integer"},
            },
        },
    ),
}
