"""The logged manoeuvre: its window of the log, resampled references and the logged
response."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from tools.attitude_view import AttitudeView, attitude_view
from tools.compare import LEAD_S, SHAPER_MIN_ACCEL_RAD_S2, CompareError, FloatArray, ReferenceKind
from tools.legacy_params import modern_params
from tools.logtypes import FlightLog
from tools.manoeuvres import AXES, SETTLE_S, Axis, Manoeuvre, find_manoeuvres


@dataclass(frozen=True, slots=True)
class Window:
    """One manoeuvre of a log and the slice of log time flown again."""

    index: int  # 1-based, in the order find_manoeuvres lists them
    manoeuvre: Manoeuvre
    view: AttitudeView
    params: Mapping[str, float]
    t_start_s: float  # log time of scenario time 0
    t_end_s: float
    yaw_offset_rad: float  # multiple of 2 pi removed from all yaw values (initial yaw in ±pi)
    log_path: str = ""

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    @property
    def axis(self) -> Axis:
        return self.manoeuvre.axis

    def log_times(self) -> FloatArray:
        """Log sample times (ATT) inside the window, absolute."""
        t = self.view.time_s
        return t[(t >= self.t_start_s) & (t <= self.t_end_s)]

    def actual(self, t: FloatArray) -> FloatArray:
        """Logged roll, pitch, yaw (rad, yaw on the simulation's branch) at ``t``, (n, 3)."""
        v = self.view
        return np.column_stack(
            [
                np.interp(t, v.time_s, v.roll_rad),
                np.interp(t, v.time_s, v.pitch_rad),
                np.interp(t, v.time_s, v.yaw_rad) - self.yaw_offset_rad,
            ]
        )

    def desired(self, t: FloatArray) -> FloatArray:
        """Logged desired roll, pitch, yaw (rad) linearly interpolated at ``t``, (n, 3)."""
        v = self.view
        return np.column_stack(
            [
                np.interp(t, v.time_s, v.roll_des_rad),
                np.interp(t, v.time_s, v.pitch_des_rad),
                np.interp(t, v.time_s, v.yaw_des_rad) - self.yaw_offset_rad,
            ]
        )

    def yaw_rate(self, t: FloatArray) -> FloatArray | None:
        """Logged body yaw rate (rad/s) at ``t``, or None if the log has no rates."""
        v = self.view
        if v.rate_time_s is None or v.yaw_rate_rad_s is None:
            return None
        return np.interp(t, v.rate_time_s, v.yaw_rate_rad_s)

    def command_time_s(self) -> float:
        """Reconstructed time of the step command that ArduCopter's shaper turned into the
        logged demand (log time)."""
        m = self.manoeuvre
        t = self.view.time_s
        i0 = int(np.searchsorted(t, m.start_s))
        i1 = min(i0 + 1, t.size - 1)
        axis = AXES_INDEX[m.axis]
        d = self.desired(t[[i0, i1]])[:, axis]
        moved = abs(float(d[1] - d[0]))
        key = {"roll": "ATC_ACCEL_R_MAX", "pitch": "ATC_ACCEL_P_MAX", "yaw": "ATC_ACCEL_Y_MAX"}
        accel = max(math.radians(self.params.get(key[m.axis], 0.0) / 100.0), 0.0)
        accel = max(accel, SHAPER_MIN_ACCEL_RAD_S2)
        lead = math.sqrt(2.0 * moved / accel)
        return float(min(max(t[i1] - lead, t[i0]), t[i1]))

    def reference(self, kind: ReferenceKind, rate_hz: float) -> tuple[FloatArray, FloatArray]:
        """(scenario times, (n, 3) reference) at every control sample of the window."""
        n = math.floor(self.duration_s * rate_hz) + 1
        tau = np.arange(n, dtype=np.float64) / rate_hz
        ref = self.desired(tau + self.t_start_s)
        if kind == "command":
            axis = AXES_INDEX[self.axis]
            before = float(self.desired(np.array([self.t_start_s]))[0, axis])
            after = float(self.desired(np.array([self.t_end_s]))[0, axis])
            t_cmd = self.command_time_s() - self.t_start_s
            ref[:, axis] = np.where(tau < t_cmd, before, after)
        return tau, ref

    def initial_rad(self) -> tuple[float, float, float]:
        a = self.actual(np.array([self.t_start_s]))[0]
        return (float(a[0]), float(a[1]), float(a[2]))


AXES_INDEX: Mapping[str, int] = {"roll": 0, "pitch": 1, "yaw": 2}


def load_window(
    log: FlightLog,
    number: int,
    *,
    axes: tuple[Axis, ...] = AXES,
    min_deg: float = 20.0,
    axis: Axis | None = None,
) -> Window:
    """Manoeuvre ``number`` (1-based, numbered over ``axes`` as ``mavctl log manoeuvres``
    numbers them: all axes by default), with its window. ``axis``, if given, must be the
    manoeuvre's axis."""
    try:
        view = attitude_view(log)
    except KeyError as exc:
        raise CompareError(f"{log.path}: no attitude data ({exc.args[0]})") from None
    found = find_manoeuvres(view, axes=axes, min_deg=min_deg)
    if not found:
        raise CompareError(
            f"{log.path}: no airborne {'/'.join(axes)} manoeuvre of at least {min_deg:g} deg"
        )
    if not 1 <= number <= len(found):
        raise CompareError(
            f"{log.path}: no manoeuvre {number}; there are {len(found)} "
            f"({'/'.join(axes)}, at least {min_deg:g} deg), numbered 1 to {len(found)}"
        )
    m = found[number - 1]
    if axis is not None and m.axis != axis:
        raise CompareError(
            f"{log.path}: manoeuvre {number} is a {m.axis} manoeuvre, not {axis} (numbers are "
            "those of `mavctl log manoeuvres`, all axes)"
        )
    if m.ended_by is not None:
        raise CompareError(
            f"{log.path}: manoeuvre {number} is cut by an anomaly ({m.ended_by}); the plant "
            "cannot fly it again"
        )
    t0 = max(m.start_s - LEAD_S, float(view.time_s[0]))
    t1 = min(max(m.window_end_s, m.end_s + SETTLE_S), float(view.time_s[-1]))
    yaw0 = float(np.interp(t0, view.time_s, view.yaw_rad))
    offset = 2.0 * math.pi * round(yaw0 / (2.0 * math.pi))
    return Window(number, m, view, modern_params(log.params)[0], t0, t1, offset, log.path)
