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

from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from tools.logtypes import FlightLog, LogError, MessageTable

FloatArray = npt.NDArray[np.float64]
_T = TypeVar("_T")
LOGGING_GAP_S = 1.0
"""A gap this long in attitude records ends an armed interval with no disarm event."""
EV_LAND_COMPLETE = 18
EV_NOT_LANDED = 28
MAV_LANDED_STATE_ON_GROUND = 1
GRAVITY_M_S2 = 9.80665


class NoAttitudeError(LogError, KeyError):
    """The log holds no usable attitude records (fewer than two with a valid time)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "no attitude data"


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
    landed_flags: tuple[Interval, ...] | None = None
    """Intervals the firmware's land detector said the vehicle was in the air (DataFlash
    EV NOT_LANDED .. LAND_COMPLETE, tlog EXTENDED_SYS_STATE); None if the log has none."""
    accel_time_s: FloatArray | None = None
    accel_m_s2: npt.NDArray[np.float64] | None = None  # (n, 3) body-frame specific force
    params: dict[str, float] | None = None
    attitude_source: str = "ATT"

    @property
    def attitude_rate_hz(self) -> float:
        """Median attitude sample rate (Hz)."""
        if self.time_s.size < 2:
            return 0.0
        d = np.diff(self.time_s)
        d = d[d > 0]
        return float(1.0 / np.median(d)) if d.size else 0.0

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


def _clean(log: FlightLog, name: str) -> MessageTable:
    """Main-segment records of ``name`` with a finite time, in time order, one per time."""
    table = log.main(name)
    t = table.time_s
    ok = np.isfinite(t)
    if bool(ok.all()) and (t.size < 2 or bool(np.all(np.diff(t) > 0))):
        return table
    idx = np.flatnonzero(ok)
    idx = idx[np.argsort(t[idx], kind="stable")]
    keep = np.r_[True, np.diff(t[idx]) > 0] if idx.size else np.zeros(0, dtype=bool)
    # idx is in time order (stable: the first of equal times kept), the times now distinct
    return table.select(idx[keep])


def _attitude_table(log: FlightLog, name: str) -> MessageTable:
    if name not in log:
        raise NoAttitudeError(f"{log.path}: no attitude data (no {name} records)")
    table = _clean(log, name)
    if len(table) < 2:
        raise NoAttitudeError(
            f"{log.path}: no attitude data ({len(table)} {name} records with a valid time)"
        )
    return table


def _flags_from_ev(log: FlightLog, armed: tuple[Interval, ...]) -> tuple[Interval, ...] | None:
    if "EV" not in log:
        return None
    ev = log.main("EV")
    if "Id" not in ev:
        return None
    order = np.argsort(ev.time_s, kind="stable")
    ev_t, ids = ev.time_s[order], np.asarray(ev["Id"]).astype(np.int64)[order]
    if not bool(np.isin(ids, (EV_LAND_COMPLETE, EV_NOT_LANDED)).any()):
        return None
    out: list[Interval] = []
    for a in armed:
        inside = (ev_t >= a.start_s - 0.5) & (ev_t <= a.end_s)
        start: float | None = None
        for t, i in zip(ev_t[inside].tolist(), ids[inside].tolist(), strict=True):
            if i == EV_NOT_LANDED and start is None:
                start = max(t, a.start_s)
            elif i == EV_LAND_COMPLETE and start is not None:
                out.append(Interval(start, t, "in the air"))
                start = None
        if start is not None:
            out.append(Interval(start, a.end_s, "in the air"))
    return tuple(out)


def _col(table: MessageTable, *names: str) -> FloatArray:
    for name in names:
        if name in table and table[name].dtype.kind in "iuf" and table[name].ndim == 1:
            return np.asarray(table[name], dtype=np.float64)
    raise KeyError(f"{table.name} has no numeric column {' or '.join(names)}")


def _optional(build: Callable[[], _T]) -> _T | None:
    """An optional signal: None when its table lacks a column (a damaged FMT renamed it)."""
    try:
        return build()
    except KeyError:
        return None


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
    """Build the :class:`AttitudeView` of a log (raises :class:`NoAttitudeError`, a
    :class:`LogError` and a KeyError, if it has no usable attitude records)."""
    return _from_dataflash(log) if log.kind == "dataflash" else _from_tlog(log)


def _att_columns(att: MessageTable, path: str, names: tuple[str, ...]) -> list[FloatArray]:
    try:
        return [_col(att, n) for n in names]
    except KeyError as exc:
        raise NoAttitudeError(f"{path}: no attitude data ({exc.args[0]})") from None


def _from_dataflash(log: FlightLog) -> AttitudeView:
    att = _attitude_table(log, "ATT")
    t = att.time_s
    rad = np.pi / 180.0
    roll_c, pitch_c, yaw_c, droll_c, dpitch_c, dyaw_c = _att_columns(
        att, log.path, ("Roll", "Pitch", "Yaw", "DesRoll", "DesPitch", "DesYaw")
    )
    yaw, yaw_des = _yaw_pair(yaw_c * rad, dyaw_c * rad)
    rate = _clean(log, "RATE") if "RATE" in log else None
    rate_cols: list[FloatArray | None] = [None] * 6
    rate_out = None
    if rate is not None:
        rt = rate
        got = _optional(
            lambda: [_col(rt, c) * rad for c in ("R", "P", "Y", "RDes", "PDes", "YDes")]
        )
        if got is None or not len(rt):
            rate = None
        else:
            rate_cols = list(got)
            rate_out = _optional(
                lambda: np.column_stack([_col(rt, c) for c in ("ROut", "POut", "YOut")])
            )
    motor_t = motors = None
    if "RCOU" in log:
        rcou = _clean(log, "RCOU")
        names = [c for c in ("C1", "C2", "C3", "C4") if c in rcou] or [
            c for c in ("Chan1", "Chan2", "Chan3", "Chan4") if c in rcou
        ]
        motors = _optional(lambda: np.column_stack([_col(rcou, c) for c in names]))
        if motors is not None and names and len(rcou):
            motor_t = rcou.time_s
        else:
            motors = None
    thr_t = thr = alt_t = alt = None
    hover = None
    if "CTUN" in log and len(log.main("CTUN")):
        ctun = _clean(log, "CTUN")
        if "ThO" in ctun:
            thr = _optional(lambda: _col(ctun, "ThO"))
            hover = log.params.get("MOT_THST_HOVER")
        else:
            thr = _optional(lambda: _col(ctun, "ThrOut") / 1000.0)
            hover = log.params.get("THR_MID", 500.0) / 1000.0
        thr_t = ctun.time_s if thr is not None else None
        alt = _optional(lambda: _col(ctun, "Alt"))
        alt_t = ctun.time_s if alt is not None else None
    acc_t = acc = None
    if "IMU" in log and len(log.main("IMU")):
        imu = _clean(log, "IMU")
        acc = _optional(lambda: np.column_stack([_col(imu, c) for c in ("AccX", "AccY", "AccZ")]))
        acc_t = imu.time_s if acc is not None else None
    armed, modes = _intervals(log, t)
    return AttitudeView(
        kind=log.kind,
        t0_s=float(t[0]),
        time_s=t,
        roll_rad=roll_c * rad,
        pitch_rad=pitch_c * rad,
        yaw_rad=yaw,
        roll_des_rad=droll_c * rad,
        pitch_des_rad=dpitch_c * rad,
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
        landed_flags=_flags_from_ev(log, armed),
        accel_time_s=acc_t,
        accel_m_s2=acc,
        params=dict(log.params),
        attitude_source="ATT",
    )


def _from_tlog(log: FlightLog) -> AttitudeView:
    att = _attitude_table(log, "ATTITUDE")
    t = att.time_s
    rad = np.pi / 180.0
    roll, pitch = _col(att, "roll"), _col(att, "pitch")
    yaw_act = _col(att, "yaw")
    if "NAV_CONTROLLER_OUTPUT" in log:
        nav = _clean(log, "NAV_CONTROLLER_OUTPUT")
        roll_des = _hold(nav.time_s, _col(nav, "nav_roll") * rad, t)
        pitch_des = _hold(nav.time_s, _col(nav, "nav_pitch") * rad, t)
        yaw_des_raw = _hold(nav.time_s, _col(nav, "nav_bearing") * rad, t)
    else:
        roll_des = pitch_des = yaw_des_raw = np.full(t.shape, np.nan)
    yaw, yaw_des = _yaw_pair(yaw_act, yaw_des_raw)
    rate_des: list[FloatArray | None] = [None, None, None]
    if "ATTITUDE_TARGET" in log:
        tgt = _clean(log, "ATTITUDE_TARGET")
        rate_des = [
            _hold(tgt.time_s, _col(tgt, c), t)
            for c in ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")
        ]
    motor_t = motors = None
    if "SERVO_OUTPUT_RAW" in log:
        servo = _clean(log, "SERVO_OUTPUT_RAW")
        motor_t = servo.time_s
        motors = np.column_stack([_col(servo, f"servo{i}_raw") for i in range(1, 5)])
    thr_t = thr = alt_t = alt = None
    if "VFR_HUD" in log:
        hud = _clean(log, "VFR_HUD")
        thr_t, thr = hud.time_s, _col(hud, "throttle") / 100.0
    if "GLOBAL_POSITION_INT" in log:
        gpi = _clean(log, "GLOBAL_POSITION_INT")
        alt_t, alt = gpi.time_s, _col(gpi, "relative_alt") / 1000.0
    hover = log.params.get("MOT_THST_HOVER")
    if hover is None and "THR_MID" in log.params:
        hover = log.params["THR_MID"] / 1000.0
    acc_t = acc = None
    for name in ("SCALED_IMU2", "RAW_IMU", "SCALED_IMU"):
        if name in log and len(log.main(name)):
            imu = _clean(log, name)
            acc_t = imu.time_s
            acc = np.column_stack([_col(imu, c) for c in ("xacc", "yacc", "zacc")]) * (
                GRAVITY_M_S2 / 1000.0
            )
            break
    armed, modes = _intervals(log, t)
    flags = None
    if "EXTENDED_SYS_STATE" in log and len(log.main("EXTENDED_SYS_STATE")):
        ess = _clean(log, "EXTENDED_SYS_STATE")
        air = np.asarray(ess["landed_state"]) > MAV_LANDED_STATE_ON_GROUND
        flags = _runs_to_intervals(ess.time_s, air)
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
        landed_flags=flags,
        accel_time_s=acc_t,
        accel_m_s2=acc,
        params=dict(log.params),
        attitude_source="ATTITUDE",
    )


def _runs_to_intervals(t: FloatArray, on: npt.NDArray[np.bool_]) -> tuple[Interval, ...]:
    out: list[Interval] = []
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(np.int8), 0]))
    for a, b in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
        out.append(Interval(float(t[a]), float(t[min(b, t.size - 1)]), "in the air"))
    return tuple(out)
