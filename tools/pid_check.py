"""The PID emulation checked against the Solo's logged rate-controller outputs.

ArduCopter logs its rate controllers' normalised outputs in RATE (ROut, POut, YOut: the
roll/pitch/yaw mix commands, ±1 full scale, about 10 Hz in the Solo log). Two checks per
manoeuvre window, per axis, both sampled at the RATE record times:

- **open loop**: the emulation (``mavctl.control.pid``, the log's own ATC_* gains) runs at
  the vehicle's 400 Hz on the logged attitude and body rates (linearly interpolated from
  ATT/RATE) against the logged desired attitude; its normalised output is compared with
  the logged one. This isolates the control law from the plant model.
- **closed loop**: the emulation flies the window on the calibrated plant (``mavctl
  compare``'s simulation, command reference) and its normalised output is compared with
  the logged one.

Numbers per axis: ``correlation`` (Pearson), ``gain_ratio`` (least-squares slope of the
emulated output on the logged one through the origin: 1 means the same size), ``slope``
and ``offset`` (the same fit with an intercept: the gain once a constant trim is taken
out), RMS of both. The logged
signals are 10 Hz samples of a 400 Hz loop, so the open-loop emulation sees the
measurement between samples only by interpolation: correlations near 1 are not to be
expected on the fast axes; the gain ratio is the more telling number.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from mavctl.control.base import ControllerContext, Measurement, Reference
from mavctl.control.pid import PidController, PidGains
from mavctl.frames import wrap_pi

FloatArray = npt.NDArray[np.float64]
AXES = ("roll", "pitch", "yaw")
RATE_HZ = 400.0


def compare_outputs(emulated: FloatArray, logged: FloatArray) -> dict[str, float | None]:
    """Correlation, gain ratio (slope of emulated on logged) and RMS of both."""
    ok = np.isfinite(emulated) & np.isfinite(logged)
    e, lg = emulated[ok], logged[ok]
    if e.size < 3:
        return {
            "correlation": None,
            "gain_ratio": None,
            "slope": None,
            "offset": None,
            "rms_emulated": None,
            "rms_logged": None,
        }
    corr = float(np.corrcoef(e, lg)[0, 1]) if np.std(e) > 0 and np.std(lg) > 0 else None
    den = float(np.dot(lg, lg))
    # Least squares with an intercept: the slope is the gain once a constant offset (a
    # logged integrator trim the emulation does not start with) is taken out.
    dl = lg - lg.mean()
    var = float(np.dot(dl, dl))
    slope = float(np.dot(e - e.mean(), dl) / var) if var > 0 else None
    offset = float(e.mean() - slope * lg.mean()) if slope is not None else None
    return {
        "correlation": corr,
        "gain_ratio": float(np.dot(e, lg) / den) if den > 0 else None,
        "slope": slope,
        "offset": offset,
        "rms_emulated": float(np.sqrt(np.mean(e**2))),
        "rms_logged": float(np.sqrt(np.mean(lg**2))),
        "samples": float(e.size),
    }


def open_loop_outputs(
    window: Any, gains: PidGains, *, reshape: bool = False
) -> tuple[FloatArray, FloatArray]:
    """(RATE times in the window, (n, 3) emulated normalised outputs at those times).

    ATT DesRoll/DesPitch/DesYaw are ArduCopter's *attitude target*
    (``Log_Write_Attitude`` logs ``attitude_control->get_att_target_euler_cd()``, i.e.
    ``_attitude_target_euler_angle``), the output of its input shaping, not the demand
    that went into it. So the emulation takes them as its target (``update_target``) with
    their time derivative as the Euler-rate feed-forward, and runs the angle and rate
    loops. ``reshape=True`` instead feeds them to ``update`` as a reference, which shapes
    them a second time: the target then lags the vehicle (about 18° in the +82° yaw turn)
    and the angle loop pulls against the turn (kept to show that error)."""
    v = window.view
    if v.rate_time_s is None or v.rate_out is None:
        raise ValueError("the log has no RATE outputs")
    t0, t1 = window.t_start_s, window.t_end_s
    grid = np.arange(t0, t1, 1.0 / RATE_HZ)
    yaw = np.unwrap(v.yaw_rad)
    yaw_des = yaw + np.array(
        [wrap_pi(float(d - a)) for d, a in zip(v.yaw_des_rad, yaw, strict=True)]
    )
    yaw_des = np.unwrap(yaw_des)
    assert v.roll_rate_rad_s is not None and v.pitch_rate_rad_s is not None
    assert v.yaw_rate_rad_s is not None
    targets = (v.roll_des_rad, v.pitch_des_rad, yaw_des)
    cols = {
        "roll": np.interp(grid, v.time_s, v.roll_rad),
        "pitch": np.interp(grid, v.time_s, v.pitch_rad),
        "yaw": np.interp(grid, v.time_s, yaw),
        "p": np.interp(grid, v.rate_time_s, v.roll_rate_rad_s),
        "q": np.interp(grid, v.rate_time_s, v.pitch_rate_rad_s),
        "r": np.interp(grid, v.rate_time_s, v.yaw_rate_rad_s),
        "roll_des": np.interp(grid, v.time_s, targets[0]),
        "pitch_des": np.interp(grid, v.time_s, targets[1]),
        "yaw_des": np.interp(grid, v.time_s, targets[2]),
    }
    # Euler rate of the target: central differences of the 10 Hz samples, interpolated.
    rates = [np.interp(grid, v.time_s, np.gradient(x, v.time_s)) for x in targets]
    ctl = PidController(ControllerContext(control_rate_hz=RATE_HZ), gains)
    out = np.zeros((grid.size, 3))
    for k, t in enumerate(grid):
        m = Measurement(
            float(t - t0),
            float(cols["roll"][k]),
            float(cols["pitch"][k]),
            float(cols["yaw"][k]),
            (float(cols["p"][k]), float(cols["q"][k]), float(cols["r"][k])),
        )
        target = (
            float(cols["roll_des"][k]),
            float(cols["pitch_des"][k]),
            float(cols["yaw_des"][k]),
        )
        if reshape:
            ctl.update(float(t - t0), m, Reference(*target))
        else:
            rate = (float(rates[0][k]), float(rates[1][k]), float(rates[2][k]))
            ctl.update_target(float(t - t0), m, target, rate)
        out[k] = ctl.normalised_output
    mask = (v.rate_time_s >= t0) & (v.rate_time_s <= t1)
    t_log = v.rate_time_s[mask]
    emulated = np.column_stack([np.interp(t_log, grid, out[:, i]) for i in range(3)])
    return t_log, emulated


def rate_loop_outputs(window: Any, gains: PidGains) -> tuple[FloatArray, FloatArray]:
    """The rate loop alone (``RatePid``, AC_PID) at 400 Hz on the logged body-rate target
    (RATE RDes/PDes/YDes) and the logged body rate: the outputs at the RATE times."""
    from mavctl.control.pid import RatePid

    v = window.view
    if v.rate_time_s is None or v.rate_out is None or v.roll_rate_des_rad_s is None:
        raise ValueError("the log has no RATE targets and outputs")
    assert v.pitch_rate_des_rad_s is not None and v.yaw_rate_des_rad_s is not None
    assert v.roll_rate_rad_s is not None and v.pitch_rate_rad_s is not None
    assert v.yaw_rate_rad_s is not None
    t0, t1 = window.t_start_s, window.t_end_s
    grid = np.arange(t0, t1, 1.0 / RATE_HZ)
    targets = (v.roll_rate_des_rad_s, v.pitch_rate_des_rad_s, v.yaw_rate_des_rad_s)
    rates = (v.roll_rate_rad_s, v.pitch_rate_rad_s, v.yaw_rate_rad_s)
    axis_gains = (gains.rate_roll, gains.rate_pitch, gains.rate_yaw)
    out = np.zeros((grid.size, 3))
    for i in range(3):
        pid = RatePid(axis_gains[i])
        tgt = np.interp(grid, v.rate_time_s, targets[i])
        meas = np.interp(grid, v.rate_time_s, rates[i])
        for k in range(grid.size):
            u = pid.update(float(tgt[k]), float(meas[k]), 1.0 / RATE_HZ, False)
            out[k, i] = min(max(u, -1.0), 1.0)
    mask = (v.rate_time_s >= t0) & (v.rate_time_s <= t1)
    t_log = v.rate_time_s[mask]
    return t_log, np.column_stack([np.interp(t_log, grid, out[:, i]) for i in range(3)])


def logged_outputs(window: Any, t_log: FloatArray) -> FloatArray:
    v = window.view
    assert v.rate_time_s is not None and v.rate_out is not None
    return np.column_stack([np.interp(t_log, v.rate_time_s, v.rate_out[:, i]) for i in range(3)])


def closed_loop_outputs(
    window: Any, run: Any, full_scale_nm: tuple[float, float, float]
) -> tuple[FloatArray, FloatArray]:
    """Normalised outputs of a simulated ``pid`` run (torque / mixer full scale), at the
    RATE times of the window."""
    v = window.view
    assert v.rate_time_s is not None
    mask = (v.rate_time_s >= window.t_start_s) & (v.rate_time_s <= window.t_end_s)
    t_log = v.rate_time_s[mask]
    tau = t_log - window.t_start_s
    emulated = np.column_stack(
        [np.interp(tau, run.time_s, run.torque_nm[:, i]) / full_scale_nm[i] for i in range(3)]
    )
    return t_log, emulated


def pid_check(window: Any, constants: Any, params: Mapping[str, float]) -> dict[str, Any]:
    """Open- and closed-loop comparison of the emulated with the logged outputs, per axis."""
    from mavctl.airframe import normalised_full_scale_nm
    from tools.compare.simulation import simulate

    gains = PidGains.from_params({k: float(v) for k, v in params.items() if k.startswith("ATC_")})
    t_open, emu_open = open_loop_outputs(window, gains)
    log_open = logged_outputs(window, t_open)
    run = simulate(window, "pid", constants, reference="command", rate_hz=RATE_HZ, output="motors")
    fs = normalised_full_scale_nm(constants.airframe())
    t_closed, emu_closed = closed_loop_outputs(window, run, fs)
    log_closed = logged_outputs(window, t_closed)
    t_rate, emu_rate = rate_loop_outputs(window, gains)
    log_rate = logged_outputs(window, t_rate)
    out: dict[str, Any] = {"rate_loop": {}, "open_loop": {}, "closed_loop": {}}
    for i, a in enumerate(AXES):
        out["rate_loop"][a] = compare_outputs(emu_rate[:, i], log_rate[:, i])
        out["open_loop"][a] = compare_outputs(emu_open[:, i], log_open[:, i])
        out["closed_loop"][a] = compare_outputs(emu_closed[:, i], log_closed[:, i])
    return out


def summary_lines(check: Mapping[str, Any]) -> list[str]:
    lines = []
    for loop in ("rate_loop", "open_loop", "closed_loop"):
        parts = []
        for a in AXES:
            m = check[loop][a]
            c, g, sl = m["correlation"], m["gain_ratio"], m.get("slope")
            cs = "–" if c is None else f"{c:.2f}"
            gs = "–" if g is None else f"{g:.2f}"
            ss = "–" if sl is None else f"{sl:.2f}"
            parts.append(f"{a} r = {cs}, gain {gs} (slope {ss})")
        lines.append(
            f"PID outputs vs logged RATE outputs, {loop.replace('_', ' ')}: " + "; ".join(parts)
        )
    return lines
