"""Fly a logged manoeuvre again on the plant and compare controllers with the logged PID.

For one manoeuvre of a flight log (:func:`tools.manoeuvres.find_manoeuvres`):

1. a **window** from :data:`LEAD_S` before its start to :data:`tools.manoeuvres.SETTLE_S`
   after its end (the manoeuvre finder's IAE interval, plus a lead-in);
2. the plant starts from the logged attitude at the window start (body rates zero);
3. the reference is the logged desired attitude, **linearly interpolated from the log's
   samples (about 10 Hz on the Solo) to every control sample** (400 Hz by default), written
   into a scenario TOML as one step per control period, each step half a period before its
   sample so that no sample falls on a step edge;
4. each controller flies it (UDP lockstep against ``sitl-plant`` via
   :func:`mavctl.run.sitl.run_sitl`, or in-process via :func:`mavctl.run.loop.run_inprocess`, which
   gives the same trajectory);
5. tracking is measured against the **logged** desired attitude on the **log's time axis**
   (simulated signals are interpolated onto the log's sample times), exactly like the
   logged PID's own tracking.

Two references exist because ArduCopter logs its attitude *target* after input shaping
(``ATT.DesYaw`` is the shaped target: slew- and acceleration-limited). A controller without
input shaping (AQCSM, SMC) is given that shaped trajectory (``shaped``). The ``pid``
controller shapes its input itself, as ArduCopter does, so feeding it the shaped target
shapes twice; it is given the **command** that produced it instead (``command``): the
logged demand held at its value before the manoeuvre, stepping to its final value at the
reconstructed command time (the first moving sample minus the time the shaper needs to
cover the first logged change at ``ATC_ACCEL_Y_MAX``). ``auto`` picks ``command`` for
``pid`` and ``shaped`` for every other controller. Only the manoeuvre's axis is
reconstructed; the other two axes always follow the logged (shaped) demand.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from mavctl.airframe import SOLO, Airframe, FrameLayout
from mavctl.errors import UsageError
from mavctl.exitcodes import ExitCode, for_verdict
from mavctl.judge import worst
from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec, judge_run, trace_arrays
from mavctl.run.sitl import run_sitl
from sitl_plant.scenario import (
    AIRFRAME_OVERRIDE_KEYS,
    PlantChanges,
    ReferenceStep,
    Scenario,
    load_scenario,
)
from tools.attitude_view import AttitudeView, attitude_view
from tools.legacy_params import modern_params
from tools.logtypes import FlightLog, LogError
from tools.manoeuvres import AXES, SETTLE_S, Axis, Manoeuvre, find_manoeuvres

FloatArray = npt.NDArray[np.float64]
ReferenceKind = Literal["shaped", "command"]
REFERENCE_CHOICES = ("auto", "shaped", "command")
TRANSPORTS = ("udp", "inprocess")
LEAD_S = 1.0
"""Seconds of the log flown before the manoeuvre starts (the plant settles into hover)."""
DEFAULT_RATE_HZ = 400.0
"""Control rate: ArduCopter's main loop on the Solo (SCHED_LOOP_RATE 400)."""
DEFAULT_OUTPUT = "motors"
"""Output path closest to the real vehicle: X mixer, motor limits and lag."""
DEFAULT_CONTROLLERS = ("aqcsm", "smc", "pid")
SHAPER_MIN_ACCEL_RAD_S2 = math.radians(10.0)
DEG = 180.0 / math.pi


class CompareError(UsageError):
    """The comparison cannot be made (no such manoeuvre, unusable log, bad constants)."""


# ---------------------------------------------------------------------------------------
# Plant constants


@dataclass(frozen=True, slots=True)
class PlantConstants:
    """The airframe constants the log does not give, with where each value came from."""

    yaw_torque_per_thrust_m: float
    motor_time_constant_s: float
    motor_max_thrust_n: float
    source: str = "defaults"
    layout: str = "x"
    airframe_name: str = "3DR Solo"

    def overrides(self) -> tuple[tuple[str, float], ...]:
        return tuple((k, float(getattr(self, k))) for k in AIRFRAME_OVERRIDE_KEYS)

    def airframe(self) -> Airframe:
        try:
            return replace(
                SOLO,
                name=self.airframe_name,
                layout=FrameLayout.PLUS if self.layout == "plus" else FrameLayout.X,
                yaw_torque_per_thrust_m=self.yaw_torque_per_thrust_m,
                motor_time_constant_s=self.motor_time_constant_s,
                motor_max_thrust_n=self.motor_max_thrust_n,
            )
        except ValueError as exc:
            raise CompareError(f"bad plant constants: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def default_constants(log: FlightLog) -> PlantConstants:
    """The project's Solo assumptions; the motor maximum from the log's hover throttle.

    ``MOT_THST_HOVER`` is the hover thrust as a fraction of the maximum (ArduCopter
    linearises thrust with MOT_THST_EXPO), so one motor's maximum is ``m g / (4 hover)``.
    """
    hover = modern_params(log.params)[0].get("MOT_THST_HOVER")
    fmax = SOLO.motor_max_thrust_n
    source = "airframe defaults"
    if hover is not None and 0.05 < hover < 0.95:
        fmax = SOLO.mass_kg * SOLO.gravity_m_s2 / (4.0 * hover)
        source = f"airframe defaults; motor_max_thrust_n from MOT_THST_HOVER {hover:.3f}"
    name = "3DR Solo" if is_solo(log) else f"quad {layout_of(log)} (Solo mass and inertia)"
    return PlantConstants(
        SOLO.yaw_torque_per_thrust_m,
        SOLO.motor_time_constant_s,
        fmax,
        source=source,
        layout=layout_of(log),
        airframe_name=name,
    )


def constants_from_json(path: Path, base: PlantConstants) -> PlantConstants:
    """Constants from a compare.json (its fitted values if any, else the ones it used)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise CompareError(f"{path}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise CompareError(f"{path}: not JSON: {exc}") from None
    block: Any = None
    if isinstance(data, dict):
        fit = data.get("fit")
        block = fit.get("fitted") if isinstance(fit, dict) else None
        if block is None:
            block = data.get("plant")
    if not isinstance(block, dict):
        raise CompareError(f"{path}: no 'fit.fitted' or 'plant' constants in it")
    values: dict[str, Any] = {}
    for key in AIRFRAME_OVERRIDE_KEYS:
        v = block.get(key, getattr(base, key))
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise CompareError(f"{path}: {key} must be a number, not {v!r}")
        values[key] = float(v)
    return replace(base, **values, source=f"from {path}")


# ---------------------------------------------------------------------------------------
# The logged manoeuvre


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


# ---------------------------------------------------------------------------------------
# Scenario


def scenario_for(
    window: Window, kind: ReferenceKind, rate_hz: float, constants: PlantConstants, output: str
) -> Scenario:
    """The scenario of a window (reference steps at the control rate, plant constants)."""
    tau, ref = window.reference(kind, rate_hz)
    half = 0.5 / rate_hz
    # The shaped (logged) reference is a trajectory: each step also carries the
    # reference's own rate (forward difference over one control period), which AQCSM and
    # SMC feed forward (ė = Θ̇d − Θ̇). The command reference is a true step: no rate.
    rates = np.zeros_like(ref)
    if kind == "shaped" and tau.size > 1:
        rates[:-1] = np.diff(ref, axis=0) * rate_hz
    steps: list[ReferenceStep] = []
    last: tuple[float, ...] | None = None
    for k in range(tau.size):
        value = (float(ref[k, 0]), float(ref[k, 1]), float(ref[k, 2]))
        rate = (float(rates[k, 0]), float(rates[k, 1]), float(rates[k, 2]))
        if value + rate == last:
            continue
        t_k = 0.0 if k == 0 else float(tau[k]) - half
        if kind == "shaped":
            steps.append(ReferenceStep(t_k, *value, *rate))
        else:
            steps.append(ReferenceStep(t_k, *value))
        last = value + rate
    m = window.manoeuvre
    return Scenario(
        name=f"log-{window.axis}-{window.index}-{kind}",
        description=(
            f"{window.axis} manoeuvre {window.index} ({m.magnitude_deg:+.1f} deg at "
            f"{m.start_rel_s:.2f} s) of {Path(window.log_path).name}, {kind} reference"
        ),
        duration_s=window.duration_s,
        initial_rad=window.initial_rad(),
        references=tuple(steps),
        plant=PlantChanges(layout=constants.layout, airframe_overrides=constants.overrides()),
        output=output,
        source="compare",
    )


def _toml_float(x: float) -> str:
    return repr(float(x))


def write_scenario_toml(scenario: Scenario, path: Path, log_path: str) -> None:
    """Write ``scenario`` as a TOML file that :func:`load_scenario` reads back."""
    lines = [
        f"# Generated from {log_path}: the logged desired attitude, linearly interpolated",
        "# to the control rate (one step per control period, half a period early).",
        f"name = {json.dumps(scenario.name)}",
        f"description = {json.dumps(scenario.description)}",
        f"duration_s = {_toml_float(scenario.duration_s)}",
    ]
    if scenario.output is not None:
        lines.append(f"output = {json.dumps(scenario.output)}")
    r, p, y = scenario.initial_rad
    lines += [
        "",
        "[initial]",
        f"roll_deg = {_toml_float(math.degrees(r))}",
        f"pitch_deg = {_toml_float(math.degrees(p))}",
        f"yaw_deg = {_toml_float(math.degrees(y))}",
        "",
        "[plant]",
        f'layout = "{scenario.plant.layout or "x"}"',
        "",
        "[plant.airframe]",
    ]
    lines += [f"{k} = {_toml_float(v)}" for k, v in scenario.plant.airframe_overrides]
    for s in scenario.references:
        lines += ["", "[[reference]]", f"time_s = {_toml_float(s.time_s)}"]
        for key, value in (("roll_deg", s.roll_rad), ("pitch_deg", s.pitch_rad)):
            if value is not None:
                lines.append(f"{key} = {_toml_float(math.degrees(value))}")
        if s.yaw_rad is not None:
            lines.append(f"yaw_deg = {_toml_float(math.degrees(s.yaw_rad))}")
        for key, value in (
            ("roll_rate_deg_s", s.roll_rate_rad_s),
            ("pitch_rate_deg_s", s.pitch_rate_rad_s),
            ("yaw_rate_deg_s", s.yaw_rate_rad_s),
        ):
            if value is not None:
                lines.append(f"{key} = {_toml_float(math.degrees(value))}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


# ---------------------------------------------------------------------------------------
# Simulation


VALIDATION_MAX_RMS_DEG = 3.0
"""The validation gate: ``pid`` with the log's own gains must reproduce the logged angle of
the manoeuvre's axis to this RMS (deg) over the window, or compare prints no ratios (the
Solo's turns: 0.8-1.0 deg with the default constants, 0.3-0.6 deg fitted)."""


def chattering_per_s(run: SimRun, axis: Axis) -> float:
    """Sign changes per second of the axis torque (ignoring values under 1 % of its peak):
    chattering of a switching law, which IAE does not show."""
    tq = run.torque_nm[:, AXES_INDEX[axis]]
    if tq.size < 2 or run.time_s[-1] <= run.time_s[0]:
        return 0.0
    peak = float(np.abs(tq).max())
    sig = np.sign(np.where(np.abs(tq) >= 0.01 * peak, tq, 0.0))
    sig = sig[sig != 0]
    flips = int(np.count_nonzero(sig[1:] != sig[:-1])) if sig.size > 1 else 0
    return flips / float(run.time_s[-1] - run.time_s[0])


def is_solo(log: FlightLog) -> bool:
    """The log is a 3DR Solo's (board CubeSolo, or Solo/OpenSolo firmware text)."""
    text = " ".join(s for s in (log.board, log.firmware) if s).lower()
    return "solo" in text


def airframe_notes(log: FlightLog) -> list[str]:
    """What the plant assumes about this log's airframe; raises for frames it cannot fly."""
    frame = log.frame or ""
    params = log.params
    cls = int(params.get("FRAME_CLASS", 1))
    if cls != 1 or (frame and not frame.upper().startswith("QUAD")):
        raise CompareError(f"{log.path}: frame {frame or cls!r}: the plant flies quadcopters only")
    if is_solo(log):
        return []
    return [
        f"not a Solo log (frame {frame or 'unknown'}): the plant uses the Solo's mass, "
        "inertia and arm length (assumptions); the motor maximum comes from the log's hover "
        "throttle"
    ]


def layout_of(log: FlightLog) -> str:
    typ = int(log.params.get("FRAME_TYPE", log.params.get("FRAME", 1)))
    return "plus" if typ == 0 else "x"


def resolve_reference(choice: str, controller: str) -> ReferenceKind:
    if choice == "auto":
        return "command" if controller == "pid" else "shaped"
    if choice not in ("shaped", "command"):
        raise CompareError(f"reference must be one of {REFERENCE_CHOICES}, not {choice!r}")
    return "command" if choice == "command" else "shaped"


def controller_options(controller: str, params: Mapping[str, float]) -> dict[str, Any]:
    """The log's own gains for ``pid`` as the registry's ArduCopter names (3.4+; older
    names are mapped first by :func:`tools.legacy_params.modern_params`). Only the names
    the PID uses are passed (the log holds other ATC_* names too, ATC_ANGLE_BOOST say)."""
    if controller != "pid":
        return {}
    from mavctl.control.pid import PidGains

    mapped, _ = modern_params(params)
    used = PidGains.param_names()
    return {k: float(v) for k, v in mapped.items() if k in used}


@dataclass(slots=True)
class SimRun:
    """One flight of a window on the plant, as the bridge saw it (scenario time)."""

    controller: str
    reference: ReferenceKind
    transport: str
    time_s: FloatArray
    angle_rad: FloatArray  # (n, 3), yaw unwrapped onto the reference's branch
    rate_rad_s: FloatArray  # (n, 3) body rates
    torque_nm: FloatArray  # (n, 3)
    saturated_fraction: float
    wall_s: float
    judgement: dict[str, Any] | None = None  # mavctl.judge, as in a metrics record


def _spec(
    window: Window,
    scenario: Scenario,
    controller: str,
    constants: PlantConstants,
    rate_hz: float,
    output: str,
) -> RunSpec:
    return RunSpec(
        scenario=scenario,
        controller=controller,
        output=output,
        timing="lockstep",
        control_rate_hz=rate_hz,
        physics_rate_hz=max(1000.0, rate_hz),
        controller_options=controller_options(controller, window.params),
        airframe=constants.airframe(),
    )


def _sim_run(
    controller: str, kind: ReferenceKind, transport: str, trace: Any, wall: float, spec: RunSpec
) -> SimRun:
    judgement = judge_run(spec, trace_arrays(trace)).as_dict()
    t = np.asarray(trace.time_s, dtype=np.float64)
    ang = np.asarray(trace.angle_rad, dtype=np.float64).reshape(-1, 3)
    ref = np.asarray(trace.ref_rad, dtype=np.float64).reshape(-1, 3)
    if t.size == 0:
        raise CompareError(f"{controller}: the run produced no control step")
    yaw = np.unwrap(ang[:, 2])
    yaw += 2.0 * math.pi * round(float(ref[0, 2] - yaw[0]) / (2.0 * math.pi))
    ang = np.column_stack([ang[:, 0], ang[:, 1], yaw])
    sat = np.asarray(trace.saturated, dtype=bool).reshape(-1, 3)
    return SimRun(
        controller=controller,
        reference=kind,
        transport=transport,
        time_s=t,
        angle_rad=ang,
        rate_rad_s=np.asarray(trace.rate_rad_s, dtype=np.float64).reshape(-1, 3),
        torque_nm=np.asarray(trace.torque_nm, dtype=np.float64).reshape(-1, 3),
        saturated_fraction=float(sat.any(axis=1).mean()) if sat.size else 0.0,
        wall_s=wall,
        judgement=judgement,
    )


def simulate(
    window: Window,
    controller: str,
    constants: PlantConstants,
    *,
    reference: ReferenceKind,
    rate_hz: float = DEFAULT_RATE_HZ,
    output: str = DEFAULT_OUTPUT,
    transport: str = "inprocess",
    scenario_path: Path | None = None,
    timeout_s: float | None = None,
) -> SimRun:
    """Fly ``window`` with ``controller``; over UDP the plant loads ``scenario_path``."""
    scenario = scenario_for(window, reference, rate_hz, constants, output)
    if transport == "udp":
        if scenario_path is None:
            raise CompareError("a UDP run needs a scenario file for the plant")
        write_scenario_toml(scenario, scenario_path, window.log_path)
        loaded = load_scenario(str(scenario_path))  # what the plant flies, read back
        spec = _spec(window, loaded, controller, constants, rate_hz, output)
        result = asyncio.run(run_sitl(spec, scenario_arg=scenario_path, timeout_s=timeout_s))
        return _sim_run(controller, reference, transport, result.session.trace, result.wall_s, spec)
    if transport != "inprocess":
        raise CompareError(f"transport must be one of {TRANSPORTS}, not {transport!r}")
    if scenario_path is not None:
        write_scenario_toml(scenario, scenario_path, window.log_path)
        scenario = load_scenario(str(scenario_path))
    spec = _spec(window, scenario, controller, constants, rate_hz, output)
    res = run_inprocess(spec)
    return _sim_run(controller, reference, transport, res.session.trace, res.wall_s, spec)


# ---------------------------------------------------------------------------------------
# Metrics on the log's time axis


@dataclass(frozen=True, slots=True)
class Tracking:
    """Tracking of the logged demand on one axis, sampled at the log's times."""

    time_s: FloatArray  # relative to the manoeuvre start
    angle_rad: FloatArray
    error_rad: FloatArray  # logged desired - actual
    rate_error_rad_s: FloatArray | None  # d/dt(logged desired yaw) - body yaw rate


def _trapz(y: FloatArray, t: FloatArray) -> float:
    if t.size < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def desired_rate(window: Window, t_abs: FloatArray) -> FloatArray:
    """Derivative of the logged desired angle of the window's axis (rad/s) at ``t_abs``."""
    v = window.view
    axis = AXES_INDEX[window.axis]
    des = (v.roll_des_rad, v.pitch_des_rad, v.yaw_des_rad)[axis]
    d = np.gradient(des, v.time_s) if v.time_s.size > 1 else np.zeros_like(des)
    return np.interp(t_abs, v.time_s, d)


def logged_tracking(window: Window) -> Tracking:
    t = window.log_times()
    axis = AXES_INDEX[window.axis]
    actual = window.actual(t)[:, axis]
    err = window.desired(t)[:, axis] - actual
    rate = window.yaw_rate(t) if window.axis == "yaw" else None
    rate_err = None if rate is None else desired_rate(window, t) - rate
    return Tracking(t - window.manoeuvre.start_s, actual, err, rate_err)


def sim_tracking(window: Window, run: SimRun) -> Tracking:
    t = window.log_times()
    tau = t - window.t_start_s
    axis = AXES_INDEX[window.axis]
    actual = np.interp(tau, run.time_s, run.angle_rad[:, axis])
    err = window.desired(t)[:, axis] - actual
    rate_err = None
    if window.axis == "yaw":
        rate_err = desired_rate(window, t) - np.interp(tau, run.time_s, run.rate_rad_s[:, 2])
    return Tracking(t - window.manoeuvre.start_s, actual, err, rate_err)


def own_response(window: Window, run: SimRun) -> dict[str, float | None]:
    """t90 and overshoot of a simulated run on its own time base (every control step, not
    the log's samples), from its own angle at the manoeuvre start: the controller's
    response, not the reference's (on the log's 10 Hz grid every controller tracking the
    same shaped ramp reached 90 % on the same sample)."""
    m = window.manoeuvre
    axis = AXES_INDEX[window.axis]
    rel = run.time_s + window.t_start_s - m.start_s
    mask = (rel >= 0.0) & (rel <= metric_end_s(window) - m.start_s)
    if not bool(mask.any()) or m.magnitude_deg == 0.0:
        return {"time_to_90pct_s": None, "overshoot_pct": None}
    angle = run.angle_rad[mask, axis]
    base = float(np.interp(0.0, rel, run.angle_rad[:, axis]))
    progress = (angle - base) * DEG / m.magnitude_deg
    reached = np.flatnonzero(progress >= 0.9)
    after = rel[mask] >= m.end_s - m.start_s
    return {
        "time_to_90pct_s": float(rel[mask][reached[0]]) if reached.size else None,
        "overshoot_pct": (
            max(0.0, float(progress[after].max() - 1.0) * 100.0) if bool(after.any()) else None
        ),
    }


def metric_end_s(window: Window) -> float:
    """End of the metric interval (log time): the logged response's window (until it
    settled, or its cap), the manoeuvre finder's interval."""
    m = window.manoeuvre
    end = m.window_end_s if math.isfinite(m.window_end_s) else m.end_s + SETTLE_S
    return min(end, window.t_end_s)


def tracking_metrics(window: Window, tr: Tracking) -> dict[str, float | None]:
    """IAE, RMS and peak of the error from the manoeuvre start to SETTLE_S after its end
    (the manoeuvre finder's interval), t90 and overshoot; degrees."""
    m = window.manoeuvre
    mask = (tr.time_s >= 0.0) & (tr.time_s <= metric_end_s(window) - m.start_s)
    t, e = tr.time_s[mask], np.abs(tr.error_rad[mask]) * DEG
    # t90 and overshoot on this response's own change: from its own angle at the start
    base = float(tr.angle_rad[mask][0]) if bool(mask.any()) else 0.0
    progress = (tr.angle_rad[mask] - base) * DEG / m.magnitude_deg
    reached = np.flatnonzero(progress >= 0.9)
    after = t >= m.end_s - m.start_s
    out: dict[str, float | None] = {
        "iae_deg_s": _trapz(e, t),
        "rms_error_deg": float(np.sqrt(np.mean(e**2))) if e.size else None,
        "max_error_deg": float(e.max()) if e.size else None,
        "time_to_90pct_s": float(t[reached[0]]) if reached.size else None,
        "overshoot_pct": (
            max(0.0, float(progress[after].max() - 1.0) * 100.0) if bool(after.any()) else None
        ),
    }
    if tr.rate_error_rad_s is not None:
        re = np.abs(tr.rate_error_rad_s[mask]) * DEG
        out["rate_iae_deg"] = _trapz(re, t)
        out["rate_rms_error_deg_s"] = float(np.sqrt(np.mean(re**2))) if re.size else None
    return out


def rms_difference_deg(logged: Tracking, sim: Tracking) -> float:
    """RMS over the whole window of (logged error - simulated error), deg: plant validation."""
    d = (logged.error_rad - sim.error_rad) * DEG
    return float(np.sqrt(np.mean(d**2))) if d.size else float("nan")


# ---------------------------------------------------------------------------------------
# The whole comparison


@dataclass(slots=True)
class CompareResult:
    record: dict[str, Any]
    runs: dict[str, SimRun] = field(default_factory=dict)
    validation_runs: dict[str, SimRun] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)


def validate(
    window: Window,
    constants: PlantConstants,
    *,
    rate_hz: float,
    output: str,
    references: Sequence[ReferenceKind] = ("command", "shaped"),
) -> tuple[dict[str, Any], dict[str, SimRun]]:
    """``pid`` with the log's gains on the plant, in-process: RMS of logged vs simulated
    yaw tracking error for each reference."""
    logged = logged_tracking(window)
    out: dict[str, Any] = {}
    runs: dict[str, SimRun] = {}
    for kind in references:
        run = simulate(window, "pid", constants, reference=kind, rate_hz=rate_hz, output=output)
        runs[kind] = run
        out[kind] = {
            "rms_error_difference_deg": rms_difference_deg(logged, sim_tracking(window, run))
        }
    return out, runs


def run_compare(
    log: FlightLog,
    number: int,
    out_dir: Path,
    *,
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    axis: Axis | None = None,
    reference: str = "auto",
    transport: str = "udp",
    rate_hz: float = DEFAULT_RATE_HZ,
    output: str = DEFAULT_OUTPUT,
    constants: PlantConstants | None = None,
    fit: bool = False,
    fit_evaluations: int = 40,
    figures: bool = True,
    progress: Any = None,
    force: bool = False,
) -> CompareResult:
    """Compare ``controllers`` with the logged PID on manoeuvre ``number``; write outputs."""
    from tools import fit as fitting

    def say(text: str) -> None:
        if progress is not None:
            progress(text)

    window = load_window(log, number, axis=axis)
    base = constants if constants is not None else default_constants(log)
    warnings: list[str] = list(airframe_notes(log))
    warnings += modern_params(log.params)[1]
    out_dir.mkdir(parents=True, exist_ok=True)
    used = base
    fit_record: dict[str, Any] | None = None
    say("validating the plant: pid with the log's gains")
    before, _ = validate(window, base, rate_hz=rate_hz, output=output)
    validation: dict[str, Any] = {"before_fit": before, "constants_before": base.to_dict()}
    if fit:
        say(f"fitting plant constants (at most {fit_evaluations} simulations)")
        result = fitting.fit_plant(
            window, base, rate_hz=rate_hz, output=output, max_evaluations=fit_evaluations
        )
        used = result.constants
        fit_record = result.to_dict()
        after, _ = validate(window, used, rate_hz=rate_hz, output=output)
        validation["after_fit"] = after
        for name in result.at_bound():
            warnings.append(
                f"fitted {name} = {getattr(used, name):.4g} sits at its bound "
                f"{fitting.BOUNDS[name]}: the log does not determine it"
            )
    final = validation.get("after_fit", validation["before_fit"])
    ref_kind = resolve_reference(reference, "pid")
    val_rms = float(final[ref_kind]["rms_error_difference_deg"])
    gate_ok = math.isfinite(val_rms) and val_rms <= VALIDATION_MAX_RMS_DEG
    validation["gate"] = {
        "reference": ref_kind,
        "rms_error_difference_deg": val_rms,
        "threshold_deg": VALIDATION_MAX_RMS_DEG,
        "passed": gate_ok,
        "forced": force and not gate_ok,
    }
    if not gate_ok:
        warnings.append(
            f"the log's own PID on the plant does not reproduce the log: RMS {val_rms:.2f} deg "
            f"> {VALIDATION_MAX_RMS_DEG:g} deg; "
            + ("ratios printed anyway (--force)" if force else "no ratios (--force to see them)")
        )
    ratios = gate_ok or force
    logged = logged_tracking(window)
    record: dict[str, Any] = {
        "log": log.path,
        "firmware": log.firmware,
        "frame": log.frame,
        "manoeuvre": {"number": number, **window.manoeuvre.to_dict()},
        "window": {
            "start_s": window.t_start_s,
            "end_s": window.t_end_s,
            "lead_s": window.manoeuvre.start_s - window.t_start_s,
            "log_samples": int(window.log_times().size),
            "command_time_s": window.command_time_s(),
        },
        "control_rate_hz": rate_hz,
        "output": output,
        "transport": transport,
        "interpolation": (
            "logged desired attitude (ATT, about 10 Hz) linearly interpolated to every "
            f"control sample ({rate_hz:g} Hz); simulated signals interpolated back onto the "
            "log's ATT sample times for every metric"
        ),
        "plant": used.to_dict(),
        "validation": validation,
        "fit": fit_record,
        "logged": tracking_metrics(window, logged),
        "controllers": {},
        "warnings": warnings,
        "ratios_shown": ratios,
        "airframe": used.airframe().name,
    }
    if window.view.rate_out is not None:  # the PID emulation against the logged outputs
        from tools.pid_check import pid_check

        record["pid_check"] = pid_check(window, used, window.params)
    res = CompareResult(record)
    for name in controllers:
        kind = resolve_reference(reference, name)
        say(f"flying {name} ({kind} reference, {transport})")
        path = out_dir / f"scenario-{kind}.toml"
        run = simulate(
            window,
            name,
            used,
            reference=kind,
            rate_hz=rate_hz,
            output=output,
            transport=transport,
            scenario_path=path,
        )
        res.runs[name] = run
        tr = sim_tracking(window, run)
        metrics = tracking_metrics(window, tr)
        metrics.update(own_response(window, run))
        logged_iae = record["logged"]["iae_deg_s"]
        record["controllers"][name] = {
            "reference": kind,
            "scenario": path.name,
            "steps": int(run.time_s.size),
            "wall_s": run.wall_s,
            "saturated_fraction": run.saturated_fraction,
            "peak_torque_nm": float(np.abs(run.torque_nm[:, AXES_INDEX[window.axis]]).max()),
            "torque_sign_changes_per_s": chattering_per_s(run, window.axis),
            **metrics,
            "iae_vs_logged_pid": (
                metrics["iae_deg_s"] / logged_iae
                if ratios and logged_iae and metrics["iae_deg_s"] is not None
                else None
            ),
            "rms_difference_to_log_deg": rms_difference_deg(logged, tr),
            "judgement": run.judgement,
        }
    record["generated_s"] = time.time()
    path = out_dir / "compare.json"
    path.write_text(json.dumps(_jsonable(record), indent=2) + "\n", encoding="utf-8")
    res.files.append(path)
    if figures:
        say("drawing the figures")
        res.files += write_figures(window, logged, res.runs, out_dir)
    say("writing the report")
    res.files.append(write_report(record, out_dir, res.files))
    return res


# ---------------------------------------------------------------------------------------
# Figures and report

_COLOURS = {"aqcsm": "tab:blue", "smc": "tab:orange", "pid": "tab:green"}


def write_figures(
    window: Window, logged: Tracking, runs: Mapping[str, SimRun], out_dir: Path
) -> list[Path]:
    """tracking_errors.png (rate and angle errors, as in the paper's last figure) and
    angles.png (roll, pitch, yaw: logged desired, logged actual, each controller)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = window.manoeuvre
    axis = window.axis
    files: list[Path] = []
    sims = {name: sim_tracking(window, run) for name, run in runs.items()}
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 6.0), sharex=True)
    ax_rate, ax_err = axes
    if logged.rate_error_rad_s is not None:
        ax_rate.plot(
            logged.time_s, logged.rate_error_rad_s * DEG, "k.-", label="logged (ArduCopter PID)"
        )
    ax_err.plot(logged.time_s, logged.error_rad * DEG, "k.-", label="logged (ArduCopter PID)")
    for name, run in runs.items():
        colour = _COLOURS.get(name)
        t_rel = run.time_s + window.t_start_s - m.start_s
        des = window.desired(run.time_s + window.t_start_s)[:, AXES_INDEX[axis]]
        err = (des - run.angle_rad[:, AXES_INDEX[axis]]) * DEG
        label = f"{name} (sim, {run.reference} ref)"
        ax_err.plot(t_rel, err, color=colour, lw=1.0, label=label)
        tr = sims[name]
        if tr.rate_error_rad_s is not None and axis == "yaw":
            rate_des = desired_rate(window, run.time_s + window.t_start_s)
            ax_rate.plot(
                t_rel, (rate_des - run.rate_rad_s[:, 2]) * DEG, color=colour, lw=1.0, label=label
            )
    ax_rate.set_ylabel(f"{axis}-rate error (deg/s)")
    ax_err.set_ylabel(f"{axis} error (deg)")
    ax_err.set_xlabel("time since manoeuvre start (s)")
    for a in axes:
        a.axvspan(0.0, m.end_s - m.start_s, color="0.9", zorder=0)
        a.grid(True, lw=0.3)
    ax_rate.legend(fontsize=7, loc="best", framealpha=0.6)
    ax_rate.set_title(
        f"{Path(window.log_path).name}: {axis} manoeuvre {window.index} "
        f"({m.magnitude_deg:+.1f} deg); errors vs the logged demand",
        fontsize=9,
    )
    fig.tight_layout()
    path = out_dir / "tracking_errors.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)

    fig, axes = plt.subplots(3, 1, figsize=(8.0, 7.5), sharex=True)
    t_log = window.log_times()
    t_rel_log = t_log - m.start_s
    act = window.actual(t_log) * DEG
    des = window.desired(t_log) * DEG
    for i, name in enumerate(("roll", "pitch", "yaw")):
        a = axes[i]
        a.plot(t_rel_log, des[:, i], "k--", lw=1.0, label="logged desired")
        a.plot(t_rel_log, act[:, i], "k.-", lw=1.0, label="logged actual")
        for cname, run in runs.items():
            t_rel = run.time_s + window.t_start_s - m.start_s
            a.plot(
                t_rel,
                run.angle_rad[:, i] * DEG,
                color=_COLOURS.get(cname),
                lw=1.0,
                label=f"{cname} (sim)",
            )
        a.set_ylabel(f"{name} (deg)")
        a.grid(True, lw=0.3)
    axes[0].legend(fontsize=7, loc="best", framealpha=0.6)
    axes[2].set_xlabel("time since manoeuvre start (s)")
    fig.tight_layout()
    path = out_dir / "angles.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)
    return files


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def write_report(record: Mapping[str, Any], out_dir: Path, files: Sequence[Path]) -> Path:
    """report.md: what was flown, plant validation, fit, and each controller's tracking."""
    m = record["manoeuvre"]
    axis = m["axis"]
    lines = [
        f"# {Path(record['log']).name}: {axis} manoeuvre {m['number']}",
        "",
        f"Firmware {record.get('firmware') or 'unknown'}, "
        f"frame {record.get('frame') or 'unknown'}. "
        f"Manoeuvre {m['magnitude_deg']:+.1f} deg from {m['start_rel_s']:.2f} s to "
        f"{m['end_rel_s']:.2f} s (mode {m['mode']}); window from "
        f"{record['window']['lead_s']:.2f} s before its start to 1.5 s after its end, "
        f"{record['window']['log_samples']} log samples.",
        "",
        f"Plant: output `{record['output']}`, control {record['control_rate_hz']:g} Hz, "
        f"{record['transport']} lockstep. Timing: {record['interpolation']}.",
        "",
        "## Plant validation",
        "",
        "`pid` with the log's own ATC_* gains against the logged reference; RMS over the "
        "window of (logged tracking error - simulated tracking error), i.e. of the difference "
        "between the logged and the simulated angle:",
        "",
        "| constants | command reference (deg) | shaped reference (deg) |",
        "|---|---|---|",
    ]
    val = record["validation"]
    for key, label in (("before_fit", "before fit"), ("after_fit", "after fit")):
        if key in val:
            v = val[key]
            lines.append(
                f"| {label} | {_fmt(v['command']['rms_error_difference_deg'])} | "
                f"{_fmt(v['shaped']['rms_error_difference_deg'])} |"
            )
    lines += [
        "",
        "The command reference is the step that ArduCopter's input shaper turned into the logged "
        "(shaped) demand; feeding `pid` the shaped demand shapes it twice.",
        "",
        "Constants used for the comparison: "
        + ", ".join(
            f"{k} = {record['plant'][k]:.5g}"
            for k in ("yaw_torque_per_thrust_m", "motor_time_constant_s", "motor_max_thrust_n")
        )
        + f" ({record['plant']['source']}).",
        "",
    ]
    fit = record.get("fit")
    if fit:
        lines += [
            "## Fit",
            "",
            f"Least squares ({fit['method']}) on the yaw residual of `pid` (command "
            f"reference), {fit['evaluations']} simulations: RMS {fit['rms_before_deg']:.3f} -> "
            f"{fit['rms_after_deg']:.3f} deg ({fit['improvement_pct']:.1f} % lower).",
            "",
            "| constant | start | fitted | bounds |",
            "|---|---|---|---|",
        ]
        for k in fit["fitted_names"]:
            v = fit["fitted"][k]
            lo, hi = fit["bounds"][k]
            lines.append(f"| {k} | {fit['initial'][k]:.5g} | {v:.5g} | [{lo:g}, {hi:g}] |")
        lines.append("")
    lg = record["logged"]
    lines += [
        "## Tracking of the logged demand",
        "",
        "From the manoeuvre start to 1.5 s after its end, on the log's sample times "
        f"(errors vs the logged desired {axis}; rate error vs its time derivative):",
        "",
        "| controller | reference | IAE deg·s | IAE / logged | RMS deg | max deg | t90 s | "
        "overshoot % | rate IAE deg | saturated % |",
        "|---|---|---|---|---|---|---|---|---|---|",
        f"| logged ArduCopter PID | - | {_fmt(lg['iae_deg_s'])} | 1.00 | "
        f"{_fmt(lg['rms_error_deg'])} | {_fmt(lg['max_error_deg'])} | "
        f"{_fmt(lg['time_to_90pct_s'])} | {_fmt(lg['overshoot_pct'], 1)} | "
        f"{_fmt(lg.get('rate_iae_deg'))} | - |",
    ]
    for name, c in record["controllers"].items():
        lines.append(
            f"| {name} (sim) | {c['reference']} | {_fmt(c['iae_deg_s'])} | "
            f"{_fmt(c['iae_vs_logged_pid'])} | {_fmt(c['rms_error_deg'])} | "
            f"{_fmt(c['max_error_deg'])} | {_fmt(c['time_to_90pct_s'])} | "
            f"{_fmt(c['overshoot_pct'], 1)} | {_fmt(c.get('rate_iae_deg'))} | "
            f"{_fmt(100.0 * c['saturated_fraction'], 1)} |"
        )
    lines += ["", "Files: " + ", ".join(f"`{f.name}`" for f in files), ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.floating):
        return _jsonable(float(value))
    if isinstance(value, np.integer):
        return int(value)
    return value


__all__ = [
    "CompareError",
    "LogError",
    "PlantConstants",
    "Window",
    "default_constants",
    "load_window",
    "run_compare",
    "simulate",
]


# ---------------------------------------------------------------------------------------
# Command line

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


def build_parser() -> Any:
    import argparse

    from mavctl.control.registry import REGISTRY
    from mavctl.link.session import OUTPUTS

    class _Parser(argparse.ArgumentParser):
        def error(self, message: str) -> Any:
            self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")

    def controllers(text: str) -> tuple[str, ...]:
        names = tuple(n.strip() for n in text.split(",") if n.strip())
        bad = [n for n in names if n not in REGISTRY]
        if not names or bad:
            raise argparse.ArgumentTypeError(
                f"unknown controller(s) {', '.join(bad) or '(none)'}; known: {', '.join(REGISTRY)}"
            )
        return names

    p = _Parser(
        prog="mavctl compare",
        description="Fly a logged manoeuvre again on the bundled plant (from the logged "
        "initial attitude, against the logged desired attitude) with each controller, and "
        "compare their tracking with the logged ArduCopter PID on the log's time axis. Writes "
        "compare.json, tracking_errors.png, angles.png, report.md and the scenario TOMLs.",
    )
    p.add_argument("file", type=Path)
    p.add_argument(
        "--manoeuvre",
        type=int,
        required=True,
        metavar="N",
        help="1-based, in the order `mavctl log manoeuvres` lists them",
    )
    p.add_argument(
        "--axis",
        choices=("roll", "pitch", "yaw"),
        default=None,
        help="optional check: manoeuvre N must be on this axis",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="print ratios to the logged PID even when the log's own PID does not reproduce "
        f"the log (validation RMS above {VALIDATION_MAX_RMS_DEG:g} deg)",
    )
    p.add_argument(
        "--controllers",
        type=controllers,
        default=DEFAULT_CONTROLLERS,
        help="comma separated (default aqcsm,smc,pid)",
    )
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument(
        "--reference",
        choices=REFERENCE_CHOICES,
        default="auto",
        help="auto (default): command for pid, shaped for the others",
    )
    p.add_argument(
        "--transport",
        choices=TRANSPORTS,
        default="udp",
        help="udp (default): sitl-plant child, lockstep; inprocess: same, no sockets",
    )
    p.add_argument(
        "--output",
        choices=OUTPUTS,
        default=DEFAULT_OUTPUT,
        help="actuator path (default motors: X mixer, motor limits and lag)",
    )
    p.add_argument(
        "--rate-hz",
        type=float,
        default=DEFAULT_RATE_HZ,
        help="control rate (default 400, the Solo's loop)",
    )
    p.add_argument(
        "--fit",
        action="store_true",
        help="fit yaw_torque_per_thrust_m and motor_time_constant_s first",
    )
    p.add_argument(
        "--fit-evaluations", type=int, default=40, help="simulation budget of the fit (default 40)"
    )
    p.add_argument(
        "--plant",
        type=Path,
        default=None,
        metavar="COMPARE_JSON",
        help="take the plant constants from an earlier compare.json (its fit)",
    )
    p.add_argument("--yaw-torque-per-thrust", type=float, default=None, metavar="M")
    p.add_argument("--motor-time-constant", type=float, default=None, metavar="S")
    p.add_argument("--motor-max-thrust", type=float, default=None, metavar="N")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.add_argument(
        "--allow-failed",
        action="store_true",
        help="exit 0 even when the flight judge says a controller's flight failed",
    )
    return p


def main(argv: list[str] | None = None) -> int:

    from mavctl.run.bridge import BridgeError
    from sitl_plant.scenario import ScenarioError
    from tools.logtypes import read_log

    args = build_parser().parse_args(argv)
    try:
        if not args.rate_hz > 0.0:
            raise CompareError("--rate-hz must be positive")
        log = read_log(args.file)
        constants = default_constants(log)
        if args.plant is not None:
            constants = constants_from_json(args.plant, constants)
        given = {
            "yaw_torque_per_thrust_m": args.yaw_torque_per_thrust,
            "motor_time_constant_s": args.motor_time_constant,
            "motor_max_thrust_n": args.motor_max_thrust,
        }
        given = {k: v for k, v in given.items() if v is not None}
        if given:
            constants = replace(constants, **given, source=constants.source + "; command line")
        constants.airframe()  # validates

        def say(text: str) -> None:
            if not args.quiet:
                print(f"mavctl compare: {text}", file=sys.stderr, flush=True)

        result = run_compare(
            log,
            args.manoeuvre,
            args.out,
            controllers=args.controllers,
            axis=args.axis,
            reference=args.reference,
            transport=args.transport,
            rate_hz=args.rate_hz,
            output=args.output,
            constants=constants,
            fit=args.fit,
            fit_evaluations=args.fit_evaluations,
            figures=not args.no_figures,
            progress=say,
            force=args.force,
        )
    except (LogError, CompareError, ScenarioError, ValueError) as exc:
        print(f"mavctl compare: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BridgeError as exc:
        print(f"mavctl compare: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as exc:
        print(f"mavctl compare: {exc.strerror or exc}: {exc.filename or ''}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("mavctl compare: interrupted", file=sys.stderr)
        return 130
    rec = result.record
    print(_summary(rec))
    for w in rec.get("warnings", []):
        print(f"mavctl compare: warning: {w}", file=sys.stderr)
    code = _judged_exit(rec, allow_failed=args.allow_failed)
    if code == ExitCode.OK and not rec["validation"]["gate"]["passed"]:
        return int(ExitCode.ERROR)  # the comparison is not valid: the log's PID misses it
    return code


def _judged_exit(rec: Mapping[str, Any], *, allow_failed: bool) -> int:
    """Exit 3 when the flight judge says a controller's flight failed (mavctl.exitcodes);
    every flight that was not ok is named on stderr."""
    verdicts = []
    for name, c in rec["controllers"].items():
        j = c.get("judgement") or {}
        verdict = str(j.get("verdict", "failed"))
        verdicts.append(verdict)
        if verdict != "ok":
            reasons = "; ".join(j.get("reasons") or ["not judged"])
            print(f"mavctl compare: {name}: flight {verdict}: {reasons}", file=sys.stderr)
    return int(for_verdict(worst(verdicts), allow_failed=allow_failed))


def _summary(rec: Mapping[str, Any]) -> str:
    m = rec["manoeuvre"]
    lines = [
        f"{Path(rec['log']).name} {m['axis']} manoeuvre {m['number']} ({m['magnitude_deg']:+.1f} "
        f"deg at {m['start_rel_s']:.2f} s), {rec['output']}, {rec['control_rate_hz']:g} Hz, "
        f"{rec['transport']}",
    ]
    val = rec["validation"]
    for key in ("before_fit", "after_fit"):
        if key in val:
            lines.append(
                f"plant validation ({key.replace('_', ' ')}): pid vs log, RMS of the error "
                f"difference {val[key]['command']['rms_error_difference_deg']:.3f} deg "
                f"(command reference), {val[key]['shaped']['rms_error_difference_deg']:.3f} "
                "deg (shaped)"
            )
    if rec.get("pid_check"):
        from tools.pid_check import summary_lines

        lines += summary_lines(rec["pid_check"])
    fit = rec.get("fit")
    if fit:
        vals = ", ".join(f"{k} = {fit['fitted'][k]:.5g}" for k in fit["fitted_names"])
        lines.append(
            f"fit: {vals}; RMS {fit['rms_before_deg']:.3f} -> {fit['rms_after_deg']:.3f} deg "
            f"({fit['evaluations']} simulations)"
        )
    lg = rec["logged"]
    gate = rec["validation"]["gate"]
    lines.append(
        f"validation gate: RMS {gate['rms_error_difference_deg']:.2f} deg "
        f"({'within' if gate['passed'] else 'ABOVE'} {gate['threshold_deg']:g} deg)"
        + ("" if rec.get("ratios_shown", True) else "; ratios withheld (--force shows them)")
    )

    def num(v: Any, width: int, digits: int = 2) -> str:
        return f"{'-':>{width}}" if v is None else f"{v:{width}.{digits}f}"

    lines.append(
        f"{'controller':<12} {'ref':<8} {'IAE deg·s':>10} {'x logged':>9} {'RMS deg':>8} "
        f"{'t90 s':>6} {'over %':>7} {'sat %':>6} {'flips/s':>8} verdict"
    )
    lines.append(
        f"{'logged PID':<12} {'-':<8} {lg['iae_deg_s']:10.2f} "
        f"{num(1.0 if rec.get('ratios_shown', True) else None, 9)} "
        f"{num(lg['rms_error_deg'], 8)} {num(lg['time_to_90pct_s'], 6)} "
        f"{num(lg['overshoot_pct'], 7, 1)} {'-':>6} {'-':>8}"
    )
    for name, c in rec["controllers"].items():
        lines.append(
            f"{name:<12} {c['reference']:<8} {c['iae_deg_s']:10.2f} "
            f"{num(c['iae_vs_logged_pid'], 9)} {num(c['rms_error_deg'], 8)} "
            f"{num(c['time_to_90pct_s'], 6)} {num(c['overshoot_pct'], 7, 1)} "
            f"{100.0 * c['saturated_fraction']:6.1f} {c['torque_sign_changes_per_s']:8.1f} "
            f"{(c.get('judgement') or {}).get('verdict', '-')}"
        )
    return "\n".join(lines)
