"""The controller interface every attitude controller implements.

A controller is pure: it takes the sample time as an argument (``now_s``, vehicle time),
never reads clocks, opens sockets or prints. ``update`` returns body torques in N·m (FRD);
the bridge turns those into whichever MAVLink output is selected.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from mavctl.frames import Vec3

AXES: tuple[str, str, str] = ("roll", "pitch", "yaw")


@dataclass(slots=True, init=False)
class Measurement:
    """One attitude sample as the vehicle reported it."""

    time_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rate_frd_rad_s: Vec3  # body rates p, q, r

    def __init__(
        self, time_s: float, roll_rad: float, pitch_rad: float, yaw_rad: float, rate_frd_rad_s: Vec3
    ) -> None:
        self.time_s = time_s
        self.roll_rad = roll_rad
        self.pitch_rad = pitch_rad
        self.yaw_rad = yaw_rad
        self.rate_frd_rad_s = rate_frd_rad_s


@dataclass(slots=True, init=False)
class Reference:
    """Desired Euler angles (ZYX) and, for smooth references, their rates.

    Steps are allowed: controllers never differentiate the reference. ``rate_rad_s`` is
    the reference's own Euler-angle rate (dΘd/dt) when the reference is a trajectory (a
    logged manoeuvre, a ramp); it is zero for piecewise-constant references.
    """

    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    rate_rad_s: Vec3 = (0.0, 0.0, 0.0)

    def __init__(
        self,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        yaw_rad: float = 0.0,
        rate_rad_s: Vec3 = (0.0, 0.0, 0.0),
    ) -> None:
        self.roll_rad = roll_rad
        self.pitch_rad = pitch_rad
        self.yaw_rad = yaw_rad
        self.rate_rad_s = rate_rad_s


@dataclass(slots=True, init=False)
class Command:
    torque_frd_nm: Vec3

    def __init__(self, torque_frd_nm: Vec3) -> None:
        self.torque_frd_nm = torque_frd_nm


@dataclass(slots=True)
class AxisDiagnostics:
    """Internal state of one axis after an update (NaN where a controller has no such thing)."""

    error_rad: float
    sigma: float  # sliding variable (rad/s), or the rate error for PID
    sigma_dot: float  # its derivative (rad/s^2) as the controller used it
    alpha: float  # adaptive gain (N·m or N·m/s by variant), NaN if none
    torque_nm: float
    saturated: bool  # the command hit the torque limit on this axis


@dataclass(slots=True)
class Diagnostics:
    roll: AxisDiagnostics
    pitch: AxisDiagnostics
    yaw: AxisDiagnostics

    def axes(self) -> tuple[AxisDiagnostics, AxisDiagnostics, AxisDiagnostics]:
        return (self.roll, self.pitch, self.yaw)


NAN = float("nan")
EMPTY_AXIS = AxisDiagnostics(NAN, NAN, NAN, NAN, 0.0, False)
EMPTY_DIAGNOSTICS = Diagnostics(EMPTY_AXIS, EMPTY_AXIS, EMPTY_AXIS)


@dataclass(frozen=True, slots=True)
class ControllerContext:
    """What a controller may know about the vehicle it flies (the *nominal* model).

    inertia_kgm2: nominal diagonal inertia (Ixx, Iyy, Izz) of the paper's Table 1.
    torque_limit_nm: the largest torque magnitude per axis the output path can deliver;
        controllers clamp to it and report saturation.
    normalised_full_scale_nm: the torque (N·m per axis) that a normalised mix command of
        1 asks for, as ArduCopter's mixer maps it (2·a·F_max roll/pitch on an X frame,
        2·c·F_max yaw; ``mavctl.airframe.normalised_full_scale_nm``); the PID multiplies
        its normalised output by it, whatever the output path, then clamps to the limit.
    control_rate_hz: the nominal control rate (controllers use measured sample times).
    """

    inertia_kgm2: Vec3 = (8.85e-3, 15.5e-3, 23.09e-3)
    torque_limit_nm: Vec3 = (5.0, 5.0, 5.0)
    control_rate_hz: float = 1000.0
    # What an ArduCopter-style controller means by a normalised output of 1, N·m per axis
    # (independent of payload and throttle); None: the torque limit above.
    normalised_full_scale_nm: Vec3 | None = None
    options: dict[str, float | str | bool] = field(default_factory=dict)


TraceRow = tuple[Vec3, Vec3, Vec3, tuple[bool, bool, bool]]


class Controller(Protocol):
    """What every attitude controller offers the control loop (``mavctl.run.control_loop``)."""

    name: str
    # True when the torque is continuous in time (``integral`` AQCSM, PID), which makes the
    # bridge's latency compensation its default in realtime (docs/link.md)
    smooth_torque: bool

    def reset(self) -> None:
        """Forget all internal state (integrators, adaptive gains, filters)."""

    def resume(self) -> None:
        """Telemetry is back after a gap (docs/link.md, "Resuming after an outage"): keep
        what was *learnt*, forget what is differentiated or integrated over time, so the
        first command after the gap is computed as if the gap had not happened."""

    def update(self, now_s: float, measurement: Measurement, reference: Reference) -> Command:
        """Compute the torque for one sample; ``now_s`` is the sample's vehicle time."""
        ...

    def trace_row(self) -> TraceRow:
        """(σ, σ̇, α, saturated) per axis after the latest update: the trace's columns,
        the same numbers as ``diagnostics`` (NaN where the controller has no such
        thing), without building a record per step."""
        ...

    @property
    def diagnostics(self) -> Diagnostics:
        """State after the latest update."""
        ...


def clamp(value: float, limit: float) -> tuple[float, bool]:
    """Clamp ``value`` to [-limit, limit]; return (clamped, saturated)."""
    if value > limit:
        return limit, True
    if value < -limit:
        return -limit, True
    return value, False
