"""One view of the attitude loop, whatever kind of log it came from.

Mapping (see docs/logs.md for the full table):

* DataFlash (ArduCopter 3.2 to 4.x): ATT (Roll/Pitch/Yaw and DesRoll/DesPitch/DesYaw, deg),
  RATE (R/P/Y and RDes/PDes/YDes deg/s, ROut/POut/YOut), RCOU (C1.. or Chan1..), CTUN
  (ThO 0..1, or ThrOut 0..1000 in 3.2; Alt m), MODE and EV for modes and arming.
* tlog: ATTITUDE (rad, rad/s), ATTITUDE_TARGET (body rates, if present), NAV_CONTROLLER_OUTPUT
  (nav_roll, nav_pitch, nav_bearing in whole degrees) as the demanded angles,
  SERVO_OUTPUT_RAW, VFR_HUD throttle (%), GLOBAL_POSITION_INT relative_alt (mm), HEARTBEAT.

Only records of the main time segment are used (a stale block left at the end of a log is
ignored). Yaw is unwrapped; the demanded yaw is put on the same branch as the actual yaw
(their difference is wrapped to ±π), so ``yaw_des_rad - yaw_rad`` is the tracking error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tools.logtypes import FlightLog, MessageTable

FloatArray = npt.NDArray[np.float64]
LOGGING_GAP_S = 1.0
"""A gap this long in attitude records ends an armed interval with no disarm event."""


@dataclass(frozen=True, slots=True)
class Interval:
    """A time interval of the log (seconds, log time)."""

    start_s: float
    end_s: float
    label: str = ""


@dataclass(frozen=True, slots=True)
class AttitudeView:
    """Attitude loop signals of one log. Absolute log times; ``t0_s`` is the first sample."""

    kind: str
    t0_s: float
    time_s: FloatArray
    roll_rad: FloatArray
    pitch_rad: FloatArray
    yaw_rad: FloatArray
    roll_des_rad: FloatArray
    pitch_des_rad: FloatArray
    yaw_des_rad: FloatArray
    rate_time_s: FloatArray | None
    roll_rate_rad_s: FloatArray | None
    pitch_rate_rad_s: FloatArray | None
    yaw_rate_rad_s: FloatArray | None
    roll_rate_des_rad_s: FloatArray | None
    pitch_rate_des_rad_s: FloatArray | None
    yaw_rate_des_rad_s: FloatArray | None
    rate_out: npt.NDArray[np.float64] | None  # (n, 3) roll/pitch/yaw controller outputs
    motor_time_s: FloatArray | None
    motor_pwm_us: npt.NDArray[np.float64] | None  # (n, motors)
    throttle_time_s: FloatArray | None
    throttle: FloatArray | None  # 0..1
    hover_throttle: float | None
    altitude_time_s: FloatArray | None
    altitude_m: FloatArray | None
    armed: tuple[Interval, ...]
    modes: tuple[Interval, ...]

    def mode_at(self, time_s: float) -> str:
        for m in self.modes:
            if m.start_s <= time_s < m.end_s:
                return m.label
        return "UNKNOWN"

    def is_armed(self, time_s: FloatArray) -> npt.NDArray[np.bool_]:
        out = np.zeros(time_s.shape, dtype=bool)
        for a in self.armed:
            out |= (time_s >= a.start_s) & (time_s <= a.end_s)
        return out


def _col(table: MessageTable, *names: str) -> FloatArray:
    for name in names:
        if name in table:
            return np.asarray(table[name], dtype=np.float64)
    raise KeyError(f"{table.name} has none of {names}")


def _yaw_pair(actual: FloatArray, desired: FloatArray) -> tuple[FloatArray, FloatArray]:
    yaw = np.unwrap(actual)
    err = np.angle(np.exp(1j * (desired - actual)))
    return yaw, yaw + err


def _hold(t_src: FloatArray, values: FloatArray, t_dst: FloatArray) -> FloatArray:
    """Zero-order hold of ``values`` (sampled at ``t_src``) onto ``t_dst``."""
    if t_src.size == 0:
        return np.full(t_dst.shape, np.nan)
    idx = np.clip(np.searchsorted(t_src, t_dst, side="right") - 1, 0, t_src.size - 1)
    return values[idx]


def _intervals(log: FlightLog, t_att: FloatArray) -> tuple[tuple[Interval, ...], ...]:
    t_end = float(t_att[-1])
    t_start = float(t_att[0])
    armed: list[Interval] = []
    start: float | None = None
    events = list(log.arming)
    if events and not events[0].armed:
        start = t_start
    for ev in events:
        if ev.armed:
            if start is not None:
                # already armed: the log lost the disarm (3.2 stops logging on disarm)
                armed.append(Interval(start, _before_gap(t_att, start, ev.time_s), "armed"))
            start = ev.time_s
        elif start is not None:
            armed.append(Interval(start, ev.time_s, "armed"))
            start = None
    if start is not None:
        armed.append(Interval(start, t_end, "armed"))
    modes: list[Interval] = []
    for i, m in enumerate(log.modes):
        end = log.modes[i + 1].time_s if i + 1 < len(log.modes) else t_end
        modes.append(Interval(m.time_s, end, m.name))
    return tuple(armed), tuple(modes)


def _before_gap(t: FloatArray, start: float, stop: float) -> float:
    inside = t[(t >= start) & (t < stop)]
    if inside.size < 2:
        return stop
    gaps = np.flatnonzero(np.diff(inside) > LOGGING_GAP_S)
    return float(inside[gaps[0]]) if gaps.size else float(inside[-1])


def attitude_view(log: FlightLog) -> AttitudeView:
    """Build the :class:`AttitudeView` of a log (raises KeyError if it has no attitude)."""
    return _from_dataflash(log) if log.kind == "dataflash" else _from_tlog(log)


def _from_dataflash(log: FlightLog) -> AttitudeView:
    att = log.main("ATT")
    t = att.time_s
    rad = np.pi / 180.0
    yaw, yaw_des = _yaw_pair(_col(att, "Yaw") * rad, _col(att, "DesYaw") * rad)
    rate = log.main("RATE") if "RATE" in log else None
    rate_cols: list[FloatArray | None] = [None] * 6
    rate_out = None
    if rate is not None:
        rate_cols = [_col(rate, c) * rad for c in ("R", "P", "Y", "RDes", "PDes", "YDes")]
        rate_out = np.column_stack([_col(rate, c) for c in ("ROut", "POut", "YOut")])
    motor_t = motors = None
    if "RCOU" in log:
        rcou = log.main("RCOU")
        names = [c for c in ("C1", "C2", "C3", "C4") if c in rcou] or [
            c for c in ("Chan1", "Chan2", "Chan3", "Chan4") if c in rcou
        ]
        motor_t = rcou.time_s
        motors = np.column_stack([_col(rcou, c) for c in names])
    thr_t = thr = alt_t = alt = None
    hover = None
    if "CTUN" in log:
        ctun = log.main("CTUN")
        thr_t = ctun.time_s
        if "ThO" in ctun:
            thr = _col(ctun, "ThO")
            hover = log.params.get("MOT_THST_HOVER")
        else:
            thr = _col(ctun, "ThrOut") / 1000.0
            hover = log.params.get("THR_MID", 500.0) / 1000.0
        alt_t, alt = ctun.time_s, _col(ctun, "Alt")
    armed, modes = _intervals(log, t)
    return AttitudeView(
        kind=log.kind,
        t0_s=float(t[0]),
        time_s=t,
        roll_rad=_col(att, "Roll") * rad,
        pitch_rad=_col(att, "Pitch") * rad,
        yaw_rad=yaw,
        roll_des_rad=_col(att, "DesRoll") * rad,
        pitch_des_rad=_col(att, "DesPitch") * rad,
        yaw_des_rad=yaw_des,
        rate_time_s=None if rate is None else rate.time_s,
        roll_rate_rad_s=rate_cols[0],
        pitch_rate_rad_s=rate_cols[1],
        yaw_rate_rad_s=rate_cols[2],
        roll_rate_des_rad_s=rate_cols[3],
        pitch_rate_des_rad_s=rate_cols[4],
        yaw_rate_des_rad_s=rate_cols[5],
        rate_out=rate_out,
        motor_time_s=motor_t,
        motor_pwm_us=motors,
        throttle_time_s=thr_t,
        throttle=thr,
        hover_throttle=hover,
        altitude_time_s=alt_t,
        altitude_m=alt,
        armed=armed,
        modes=modes,
    )


def _from_tlog(log: FlightLog) -> AttitudeView:
    att = log.main("ATTITUDE")
    t = att.time_s
    rad = np.pi / 180.0
    roll, pitch = _col(att, "roll"), _col(att, "pitch")
    yaw_act = _col(att, "yaw")
    if "NAV_CONTROLLER_OUTPUT" in log:
        nav = log.main("NAV_CONTROLLER_OUTPUT")
        roll_des = _hold(nav.time_s, _col(nav, "nav_roll") * rad, t)
        pitch_des = _hold(nav.time_s, _col(nav, "nav_pitch") * rad, t)
        yaw_des_raw = _hold(nav.time_s, _col(nav, "nav_bearing") * rad, t)
    else:
        roll_des = pitch_des = yaw_des_raw = np.full(t.shape, np.nan)
    yaw, yaw_des = _yaw_pair(yaw_act, yaw_des_raw)
    rate_des: list[FloatArray | None] = [None, None, None]
    if "ATTITUDE_TARGET" in log:
        tgt = log.main("ATTITUDE_TARGET")
        rate_des = [
            _hold(tgt.time_s, _col(tgt, c), t)
            for c in ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")
        ]
    motor_t = motors = None
    if "SERVO_OUTPUT_RAW" in log:
        servo = log.main("SERVO_OUTPUT_RAW")
        motor_t = servo.time_s
        motors = np.column_stack([_col(servo, f"servo{i}_raw") for i in range(1, 5)])
    thr_t = thr = alt_t = alt = None
    if "VFR_HUD" in log:
        hud = log.main("VFR_HUD")
        thr_t, thr = hud.time_s, _col(hud, "throttle") / 100.0
    if "GLOBAL_POSITION_INT" in log:
        gpi = log.main("GLOBAL_POSITION_INT")
        alt_t, alt = gpi.time_s, _col(gpi, "relative_alt") / 1000.0
    hover = log.params.get("MOT_THST_HOVER")
    if hover is None and "THR_MID" in log.params:
        hover = log.params["THR_MID"] / 1000.0
    armed, modes = _intervals(log, t)
    return AttitudeView(
        kind=log.kind,
        t0_s=float(t[0]),
        time_s=t,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        roll_des_rad=roll_des,
        pitch_des_rad=pitch_des,
        yaw_des_rad=yaw_des,
        rate_time_s=t,
        roll_rate_rad_s=_col(att, "rollspeed"),
        pitch_rate_rad_s=_col(att, "pitchspeed"),
        yaw_rate_rad_s=_col(att, "yawspeed"),
        roll_rate_des_rad_s=rate_des[0],
        pitch_rate_des_rad_s=rate_des[1],
        yaw_rate_des_rad_s=rate_des[2],
        rate_out=None,
        motor_time_s=motor_t,
        motor_pwm_us=motors,
        throttle_time_s=thr_t,
        throttle=thr,
        hover_throttle=hover,
        altitude_time_s=alt_t,
        altitude_m=alt,
        armed=armed,
        modes=modes,
    )
