"""ArduCopter-style attitude controller: the structure of AC_AttitudeControl (Copter 4.0).

Two cascaded loops per axis, as the 3DR Solo flew them:

1. Input shaping. The attitude *target* does not jump to the reference: an Euler-rate target
   is shaped towards it by a square-root controller with time constant ``ATC_INPUT_TC`` and
   the acceleration limits ``ATC_ACCEL_*_MAX`` (translated to Euler axes), the yaw rate is
   slew-limited by ``ATC_SLEW_YAW``, and the target is integrated forward in time. The
   shaped rate, mapped to body rates with H (paper Eq. 2), is the rate feed-forward.
2. Angle loop. The Euler attitude error (target - measured), mapped to the body frame with
   H, goes through a square-root controller (``ATC_ANG_*_P`` with deceleration limit
   ``ATC_ACCEL_*_MAX / 2``) to a body-rate correction; feed-forward and the yaw-coupling
   term are added, giving the body-rate target.
3. Rate loop (AC_PID). Target filter (FLTT), error filter (FLTE), derivative of the filtered
   error with its own filter (FLTD), integrator clamped to IMAX that may only shrink while
   the output is saturated, and an optional target feed-forward (``ATC_RAT_*_FF``). The sum
   is ArduCopter's normalised motor-mix command, clamped to [-1, 1].

The normalised command is mapped to torque as ArduCopter's mixer maps it: multiplied by
``ControllerContext.normalised_full_scale_nm`` (2·a·F_max roll/pitch, 2·c·F_max yaw, the
same with any payload), then clamped to ``ControllerContext.torque_limit_nm`` (what the
output path can deliver; a clamp is reported as saturation). The controller uses measured
sample times (``now_s`` differences); the first-order filters use the exact discretisation
``alpha = 1 - exp(-2 pi f dt)`` for any ``dt``.
See docs/pid.md for what was modelled and what was simplified.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace

from mavctl.control.base import (
    EMPTY_DIAGNOSTICS,
    AxisDiagnostics,
    Command,
    ControllerContext,
    Diagnostics,
    Measurement,
    Reference,
)
from mavctl.frames import Vec3, body_rates_from_euler_rates, euler_rates_from_body_rates, wrap_pi

CDEG_TO_RAD = math.pi / 18000.0
DEG_TO_RAD = math.pi / 180.0
TWO_PI = 2.0 * math.pi

# Clamps AC_AttitudeControl applies to the angle loop's deceleration limit (ATC_ACCEL_*_MAX / 2).
ACCEL_RP_CONTROLLER_MIN_RAD_S2 = math.radians(40.0)
ACCEL_RP_CONTROLLER_MAX_RAD_S2 = math.radians(720.0)
ACCEL_Y_CONTROLLER_MIN_RAD_S2 = math.radians(10.0)
ACCEL_Y_CONTROLLER_MAX_RAD_S2 = math.radians(120.0)
# Above this thrust-vector (roll/pitch) error the feed-forward is faded out and yaw is held.
THRUST_ERROR_ANGLE_RAD = math.radians(30.0)
# The yaw-coupling term uses the roll/pitch error clamped to this.
YAW_COUPLING_ERROR_MAX_RAD = math.pi / 4.0
# Smallest input time constant the shaping accepts (ArduCopter's floor).
INPUT_TC_MIN_S = 0.01
# A gap longer than this between samples (a link dropout) is integrated as this long.
MAX_DT_S = 0.1
# Filter gains are reused while dt stays within this of the dt they were computed for.
DT_CACHE_TOLERANCE_S = 1e-9
# Output range of the rate loop (ArduCopter's normalised roll/pitch/yaw mix command).
OUTPUT_LIMIT = 1.0


@dataclass(frozen=True, slots=True)
class AxisRateGains:
    """Rate-loop (AC_PID) gains of one axis, in ArduCopter's units.

    The output is the normalised motor-mix command (dimensionless, +-1 full authority), so
    ``p`` is per rad/s, ``i`` per rad, ``d`` per rad/s^2, ``ff`` per rad/s. A filter
    frequency of 0 Hz disables that filter, as in ArduCopter.
    """

    p: float  # ATC_RAT_{RLL,PIT,YAW}_P
    i: float  # ATC_RAT_{RLL,PIT,YAW}_I
    d: float  # ATC_RAT_{RLL,PIT,YAW}_D
    ff: float  # ATC_RAT_{RLL,PIT,YAW}_FF
    imax: float  # ATC_RAT_{RLL,PIT,YAW}_IMAX (normalised output)
    filt_t_hz: float  # ATC_RAT_{RLL,PIT,YAW}_FLTT, target filter
    filt_e_hz: float  # ATC_RAT_{RLL,PIT,YAW}_FLTE, error filter
    filt_d_hz: float  # ATC_RAT_{RLL,PIT,YAW}_FLTD, derivative filter


# Names of ArduCopter 3.3 and older (other PID scaling, centidegree rate limits).
LEGACY_PARAM_NAMES = (
    "RATE_RLL_P",
    "RATE_PIT_P",
    "RATE_YAW_P",
    "STB_RLL_P",
    "STB_PIT_P",
    "STB_YAW_P",
    "ATC_ACCEL_RP_MAX",
    "ATC_RATE_RP_MAX",
)

_RATE_SUFFIX = {
    "p": "P",
    "i": "I",
    "d": "D",
    "ff": "FF",
    "imax": "IMAX",
    "filt_t_hz": "FLTT",
    "filt_e_hz": "FLTE",
    "filt_d_hz": "FLTD",
}


@dataclass(frozen=True, slots=True)
class PidGains:
    """Attitude-controller parameters, in ArduCopter's own units.

    Defaults are the 3DR Solo's (OpenSolo ArduCopter 4.0.1) as recorded in the PARM records
    of ``solo_opensolo-4.0.1_guided_yaw_turns.BIN``; the log stores float32, these are the
    shortest decimals that round to the logged values.
    """

    angle_roll_p: float = 9.5  # ATC_ANG_RLL_P, rad/s per rad
    angle_pitch_p: float = 8.0  # ATC_ANG_PIT_P, rad/s per rad
    angle_yaw_p: float = 7.0  # ATC_ANG_YAW_P, rad/s per rad
    accel_roll_max_cdeg_s2: float = 36000.0  # ATC_ACCEL_R_MAX, 0 disables shaping limits
    accel_pitch_max_cdeg_s2: float = 36000.0  # ATC_ACCEL_P_MAX
    accel_yaw_max_cdeg_s2: float = 7000.0  # ATC_ACCEL_Y_MAX
    input_tc_s: float = 0.25  # ATC_INPUT_TC
    slew_yaw_cdeg_s: float = 6000.0  # ATC_SLEW_YAW, 0 disables
    rate_roll_max_deg_s: float = 0.0  # ATC_RATE_R_MAX, 0 disables
    rate_pitch_max_deg_s: float = 0.0  # ATC_RATE_P_MAX, 0 disables
    rate_yaw_max_deg_s: float = 0.0  # ATC_RATE_Y_MAX, 0 disables
    rate_ff_enabled: bool = True  # ATC_RATE_FF_ENAB (input shaping and rate feed-forward)
    rate_roll: AxisRateGains = AxisRateGains(
        p=0.091,  # ATC_RAT_RLL_P
        i=0.091,  # ATC_RAT_RLL_I
        d=0.0065,  # ATC_RAT_RLL_D
        ff=0.0,  # ATC_RAT_RLL_FF
        imax=0.666,  # ATC_RAT_RLL_IMAX
        filt_t_hz=20.0,  # ATC_RAT_RLL_FLTT
        filt_e_hz=0.0,  # ATC_RAT_RLL_FLTE
        filt_d_hz=20.0,  # ATC_RAT_RLL_FLTD
    )
    rate_pitch: AxisRateGains = AxisRateGains(
        p=0.103,  # ATC_RAT_PIT_P
        i=0.103,  # ATC_RAT_PIT_I
        d=0.0088,  # ATC_RAT_PIT_D
        ff=0.0,  # ATC_RAT_PIT_FF
        imax=0.666,  # ATC_RAT_PIT_IMAX
        filt_t_hz=20.0,  # ATC_RAT_PIT_FLTT
        filt_e_hz=0.0,  # ATC_RAT_PIT_FLTE
        filt_d_hz=20.0,  # ATC_RAT_PIT_FLTD
    )
    rate_yaw: AxisRateGains = AxisRateGains(
        p=0.5949,  # ATC_RAT_YAW_P
        i=0.0594,  # ATC_RAT_YAW_I
        d=0.0,  # ATC_RAT_YAW_D
        ff=0.0,  # ATC_RAT_YAW_FF
        imax=0.222,  # ATC_RAT_YAW_IMAX
        filt_t_hz=20.0,  # ATC_RAT_YAW_FLTT
        filt_e_hz=7.6,  # ATC_RAT_YAW_FLTE
        filt_d_hz=0.0,  # ATC_RAT_YAW_FLTD
    )

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, AxisRateGains):
                checks = [(f"{f.name}.{g.name}", getattr(value, g.name)) for g in fields(value)]
            else:
                checks = [(f.name, value)]
            for path, v in checks:
                if not math.isfinite(float(v)) or float(v) < 0.0:
                    raise ValueError(f"PidGains.{path} must be finite and >= 0, got {v!r}")

    @staticmethod
    def param_names() -> dict[str, str]:
        """ArduCopter parameter name -> dotted field path (``rate_yaw.p``) for every field."""
        names = {
            "ATC_ANG_RLL_P": "angle_roll_p",
            "ATC_ANG_PIT_P": "angle_pitch_p",
            "ATC_ANG_YAW_P": "angle_yaw_p",
            "ATC_ACCEL_R_MAX": "accel_roll_max_cdeg_s2",
            "ATC_ACCEL_P_MAX": "accel_pitch_max_cdeg_s2",
            "ATC_ACCEL_Y_MAX": "accel_yaw_max_cdeg_s2",
            "ATC_INPUT_TC": "input_tc_s",
            "ATC_SLEW_YAW": "slew_yaw_cdeg_s",
            "ATC_RATE_R_MAX": "rate_roll_max_deg_s",
            "ATC_RATE_P_MAX": "rate_pitch_max_deg_s",
            "ATC_RATE_Y_MAX": "rate_yaw_max_deg_s",
            "ATC_RATE_FF_ENAB": "rate_ff_enabled",
        }
        for axis, tag in (("roll", "RLL"), ("pitch", "PIT"), ("yaw", "YAW")):
            for field_name, suffix in _RATE_SUFFIX.items():
                names[f"ATC_RAT_{tag}_{suffix}"] = f"rate_{axis}.{field_name}"
        return names

    @classmethod
    def from_params(
        cls,
        params: Mapping[str, float],
        *,
        base: PidGains | None = None,
        require_all: bool = False,
    ) -> PidGains:
        """Gains from ArduCopter parameters ``{name: value}`` (e.g. a log's PARM records).

        Names this controller does not use are ignored. Parameter sets of the older
        attitude controller (``RATE_RLL_P``, ``STB_RLL_P``, ``ATC_RATE_RP_MAX`` in cdeg/s,
        ...) are refused with ``ValueError`` rather than half-applied. A missing name keeps
        its value from ``base`` (the Solo defaults if None), unless ``require_all`` is set,
        in which case a ``KeyError`` lists every missing name.
        """
        legacy = sorted(n for n in LEGACY_PARAM_NAMES if n in params)
        if legacy:
            raise ValueError(
                "parameters use the ArduCopter 3.3-and-older attitude controller "
                f"({', '.join(legacy)}), whose names and units differ; not supported"
            )
        names = cls.param_names()
        missing = sorted(n for n in names if n not in params)
        if require_all and missing:
            raise KeyError(f"missing ArduCopter parameters: {', '.join(missing)}")
        gains = base if base is not None else cls()
        top: dict[str, float | bool] = {}
        axes: dict[str, dict[str, float]] = {}
        for name, path in names.items():
            if name not in params:
                continue
            value = float(params[name])
            if not math.isfinite(value):
                raise ValueError(f"parameter {name} is not finite: {value!r}")
            if "." in path:
                axis, field_name = path.split(".")
                axes.setdefault(axis, {})[field_name] = value
            elif path == "rate_ff_enabled":
                top[path] = value != 0.0
            else:
                top[path] = value
        rate_updates = {
            axis: replace(getattr(gains, axis), **values) for axis, values in axes.items()
        }
        return replace(gains, **top, **rate_updates)  # type: ignore[arg-type]


SOLO_GAINS = PidGains()


def gains_from_options(options: Mapping[str, float | str | bool]) -> PidGains:
    """Solo gains with any ``ATC_*`` entries of ``ControllerContext.options`` applied."""
    names = PidGains.param_names()
    overrides: dict[str, float] = {}
    for key, value in options.items():
        if key in names:
            try:
                overrides[key] = float(value)
            except ValueError:
                raise ValueError(f"option {key} must be a number, got {value!r}") from None
        elif key.startswith("ATC_"):
            raise ValueError(f"option {key} is not a parameter the pid controller uses")
    return PidGains.from_params(overrides) if overrides else SOLO_GAINS


def sqrt_controller(error: float, p: float, accel_max: float, dt_s: float) -> float:
    """ArduCopter's square-root controller: a rate that stops ``error`` at ``accel_max``.

    Linear (``p * error``) near zero, ``sqrt(2 a |e|)`` far from it, continuous in value and
    slope at ``|e| = a / p^2``. With ``dt_s > 0`` the rate is limited so that one step does
    not overshoot the error.
    """
    if accel_max <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * accel_max * abs(error)), error)
    else:
        linear_dist = accel_max / (p * p)
        if error > linear_dist:
            rate = math.sqrt(2.0 * accel_max * (error - 0.5 * linear_dist))
        elif error < -linear_dist:
            rate = -math.sqrt(2.0 * accel_max * (-error - 0.5 * linear_dist))
        else:
            rate = error * p
    if dt_s > 0.0:
        limit = abs(error) / dt_s
        if rate > limit:
            return limit
        if rate < -limit:
            return -limit
    return rate


def shape_angle(
    error: float, input_tc_s: float, accel_max: float, rate_prev: float, dt_s: float
) -> float:
    """Next shaped rate towards ``error`` (ArduCopter's input_shaping_angle).

    A square-root approach with time constant ``input_tc_s``, with the change from
    ``rate_prev`` limited to ``accel_max * dt_s``.
    """
    desired = sqrt_controller(error, 1.0 / max(input_tc_s, INPUT_TC_MIN_S), accel_max, dt_s)
    if accel_max > 0.0:
        delta = accel_max * dt_s
        if desired > rate_prev + delta:
            return rate_prev + delta
        if desired < rate_prev - delta:
            return rate_prev - delta
    return desired


def euler_accel_limit(roll_rad: float, pitch_rad: float, accel_max: Vec3) -> Vec3:
    """Body-axis acceleration limits translated to Euler axes (ArduCopter's euler_accel_limit).

    Each Euler axis gets the largest acceleration that keeps every body axis it loads within
    that axis's limit (sines and cosines floored at 0.1). If any limit is 0 (disabled) the
    limits pass unchanged.
    """
    ax, ay, az = accel_max
    if ax <= 0.0 or ay <= 0.0 or az <= 0.0:
        return accel_max
    sin_phi = abs(math.sin(roll_rad))
    cos_phi = abs(math.cos(roll_rad))
    sin_theta = abs(math.sin(pitch_rad))
    # Floors at 0.1 (the absolute values are already <= 1).
    sin_phi = sin_phi if sin_phi > 0.1 else 0.1
    cos_phi = cos_phi if cos_phi > 0.1 else 0.1
    sin_theta = sin_theta if sin_theta > 0.1 else 0.1
    y_from_z = az / sin_phi
    z_from_x = ax / sin_theta
    z_from_y = ay / sin_phi
    z_from_z = az / cos_phi
    acc_y = ay / cos_phi
    acc_y = acc_y if acc_y < y_from_z else y_from_z
    acc_z = z_from_x if z_from_x < z_from_y else z_from_y
    acc_z = acc_z if acc_z < z_from_z else z_from_z
    return (ax, acc_y, acc_z)


def ang_vel_limit(rate: Vec3, roll_max: float, pitch_max: float, yaw_max: float) -> Vec3:
    """Limit a body rate (rad/s); roll and pitch share an ellipse when both limits are set."""
    x, y, z = rate
    if roll_max > 0.0 and pitch_max > 0.0:
        nx, ny = x / roll_max, y / pitch_max
        length = math.sqrt(nx * nx + ny * ny)
        if length > 1.0:
            x, y = nx * roll_max / length, ny * pitch_max / length
    else:
        if roll_max > 0.0:
            x = min(max(x, -roll_max), roll_max)
        if pitch_max > 0.0:
            y = min(max(y, -pitch_max), pitch_max)
    if yaw_max > 0.0:
        z = min(max(z, -yaw_max), yaw_max)
    return (x, y, z)


def lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    """Exact first-order low-pass step gain for a sample interval ``dt_s`` (1 if disabled)."""
    if cutoff_hz <= 0.0:
        return 1.0
    return 1.0 - math.exp(-TWO_PI * cutoff_hz * dt_s)


class RatePid:
    """One axis of ArduCopter's rate loop (AC_PID.update_all), with measured ``dt``.

    State after ``update``: ``target`` (filtered target), ``error`` (filtered error, what P
    acts on), ``derivative`` (filtered), ``integrator`` (normalised output units).
    """

    __slots__ = ("_alphas", "_dt_s", "_g", "derivative", "error", "integrator", "primed", "target")

    def __init__(self, gains: AxisRateGains) -> None:
        self._g = gains
        # Filter gains for the latest dt (recomputed only when dt changes).
        self._dt_s = -1.0
        self._alphas = (1.0, 1.0, 1.0)
        self.target = 0.0
        self.error = 0.0
        self.derivative = 0.0
        self.integrator = 0.0
        self.primed = False

    def reset(self) -> None:
        self.target = 0.0
        self.error = 0.0
        self.derivative = 0.0
        self.integrator = 0.0
        self.primed = False

    def restart(self) -> None:
        """Keep the integrator; start the filters again at the next input (no derivative)."""
        self.primed = False
        self.derivative = 0.0

    def update(self, target: float, measurement: float, dt_s: float, limited: bool) -> float:
        """Normalised output for one sample. ``limited``: the output was saturated last time,
        so the integrator may only move towards zero."""
        g = self._g
        if not self.primed or dt_s <= 0.0:
            # First sample (or no elapsed time): start the filters at the input, no derivative.
            if not self.primed:
                self.target = target
                self.error = target - measurement
                self.derivative = 0.0
                self.primed = True
        else:
            if abs(dt_s - self._dt_s) > DT_CACHE_TOLERANCE_S:
                self._dt_s = dt_s
                self._alphas = (
                    lowpass_alpha(g.filt_t_hz, dt_s),
                    lowpass_alpha(g.filt_e_hz, dt_s),
                    lowpass_alpha(g.filt_d_hz, dt_s),
                )
            alpha_t, alpha_e, alpha_d = self._alphas
            error_last = self.error
            self.target += alpha_t * (target - self.target)
            self.error += alpha_e * ((self.target - measurement) - self.error)
            derivative = (self.error - error_last) / dt_s
            self.derivative += alpha_d * (derivative - self.derivative)
            if g.i == 0.0:
                self.integrator = 0.0
            else:
                integ = self.integrator
                error = self.error
                if not limited or (integ > 0.0 > error) or (integ < 0.0 < error):
                    integ += error * g.i * dt_s
                    imax = g.imax
                    self.integrator = imax if integ > imax else (-imax if integ < -imax else integ)
        return g.p * self.error + self.integrator + g.d * self.derivative + g.ff * self.target


class PidController:
    """ArduCopter 4.0-style attitude controller (registry name ``"pid"``).

    ``update`` returns body torques: the rate loop's normalised output in [-1, 1] times
    ``context.normalised_full_scale_nm`` per axis, clamped to ``context.torque_limit_nm``.
    Diagnostics per axis: ``error_rad`` is the reference tracking error
    ``wrap(reference - measured)`` (Euler), ``sigma`` the filtered body-rate error the
    rate PID acts on (rad/s), ``sigma_dot`` and ``alpha`` NaN, ``saturated`` whether the
    normalised output hit +-1 or the torque its limit.

    Without ``gains`` the Solo's are used, with any ``ATC_*`` entries of
    ``context.options`` (ArduCopter names and units) applied.
    """

    name = "pid"

    def __init__(self, context: ControllerContext, gains: PidGains | None = None) -> None:
        self.context = context
        self.smooth_torque = True  # filtered, slew-limited: latency compensation's model holds
        if gains is None:
            gains = gains_from_options(context.options)
        self.gains = gains
        g = self.gains
        for limit in context.torque_limit_nm:
            if not (limit > 0.0 and math.isfinite(limit)):
                raise ValueError(f"torque limits must be positive and finite: {limit!r}")
        # ArduCopter's rate-loop output is a normalised motor-mix command: 1 asks for the
        # mixer's full scale (context.normalised_full_scale_nm, 2·a·F_max / 2·c·F_max), the
        # torque is then clamped to what the output path can deliver (torque_limit_nm).
        scale = context.normalised_full_scale_nm
        self._full_scale_nm: Vec3 = scale if scale is not None else context.torque_limit_nm
        self._torque_limit_nm: Vec3 = context.torque_limit_nm
        for value in self._full_scale_nm:
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"normalised full scale must be positive and finite: {value!r}")
        self._accel_max_rad_s2: Vec3 = (
            g.accel_roll_max_cdeg_s2 * CDEG_TO_RAD,
            g.accel_pitch_max_cdeg_s2 * CDEG_TO_RAD,
            g.accel_yaw_max_cdeg_s2 * CDEG_TO_RAD,
        )
        ar, ap, ay = self._accel_max_rad_s2
        self._angle_accel_rad_s2: Vec3 = (
            min(max(0.5 * ar, ACCEL_RP_CONTROLLER_MIN_RAD_S2), ACCEL_RP_CONTROLLER_MAX_RAD_S2),
            min(max(0.5 * ap, ACCEL_RP_CONTROLLER_MIN_RAD_S2), ACCEL_RP_CONTROLLER_MAX_RAD_S2),
            min(max(0.5 * ay, ACCEL_Y_CONTROLLER_MIN_RAD_S2), ACCEL_Y_CONTROLLER_MAX_RAD_S2),
        )
        self._rate_max_rad_s: Vec3 = (
            g.rate_roll_max_deg_s * DEG_TO_RAD,
            g.rate_pitch_max_deg_s * DEG_TO_RAD,
            g.rate_yaw_max_deg_s * DEG_TO_RAD,
        )
        self._rate_limited = any(v > 0.0 for v in self._rate_max_rad_s)
        self._slew_yaw_rad_s = g.slew_yaw_cdeg_s * CDEG_TO_RAD
        self._pids = (RatePid(g.rate_roll), RatePid(g.rate_pitch), RatePid(g.rate_yaw))
        self.reset()

    def reset(self) -> None:
        for pid in self._pids:
            pid.reset()
        self._last_time_s: float | None = None
        self._target_euler_rad: Vec3 = (0.0, 0.0, 0.0)
        self._target_euler_rate_rad_s: Vec3 = (0.0, 0.0, 0.0)
        self._rate_target_frd_rad_s: Vec3 = (0.0, 0.0, 0.0)
        self._output: Vec3 = (0.0, 0.0, 0.0)
        self._saturated: tuple[bool, bool, bool] = (False, False, False)
        self._measurement: Measurement | None = None
        self._reference = Reference()
        self._command = Command((0.0, 0.0, 0.0))
        self._diagnostics: Diagnostics | None = None

    def resume(self) -> None:
        """Telemetry back after a gap: keep the rate integrators; restart the derivative
        filters and the input shaping from the measured attitude (as on the first sample
        of a flight)."""
        self._last_time_s = None
        for axis in self._pids:
            axis.restart()

    # Read-only views of the constants and the internal state (for tests, plots,
    # comparisons and the batched engine).
    @property
    def full_scale_nm(self) -> Vec3:
        """The torque a normalised output of 1 asks for, per axis."""
        return self._full_scale_nm

    @property
    def torque_limit_nm(self) -> Vec3:
        return self._torque_limit_nm

    @property
    def accel_max_rad_s2(self) -> Vec3:
        """ATC_ACCEL_{R,P,Y}_MAX in rad/s² (0: no shaping)."""
        return self._accel_max_rad_s2

    @property
    def angle_accel_rad_s2(self) -> Vec3:
        """The angle loop's acceleration limits (half the above, bounded)."""
        return self._angle_accel_rad_s2

    @property
    def rate_max_rad_s(self) -> Vec3:
        """ATC_RATE_{R,P,Y}_MAX in rad/s (0: none)."""
        return self._rate_max_rad_s

    @property
    def rate_limited(self) -> bool:
        """Any axis has a rate limit."""
        return self._rate_limited

    @property
    def slew_yaw_rad_s(self) -> float:
        """ATC_SLEW_YAW in rad/s."""
        return self._slew_yaw_rad_s

    @property
    def attitude_target_rad(self) -> Vec3:
        """The shaped Euler attitude target (roll, pitch, yaw) the angle loop tracks."""
        return self._target_euler_rad

    @property
    def target_euler_rate_rad_s(self) -> Vec3:
        """The shaped Euler-rate target (the feed-forward before mapping with H)."""
        return self._target_euler_rate_rad_s

    @property
    def rate_target_frd_rad_s(self) -> Vec3:
        """The body-rate target given to the rate loop at the latest update."""
        return self._rate_target_frd_rad_s

    @property
    def normalised_output(self) -> Vec3:
        """The rate loop's output in [-1, 1] per axis (before the torque mapping)."""
        return self._output

    @property
    def integrators(self) -> Vec3:
        """The rate-loop integrators (normalised output units)."""
        a, b, c = self._pids
        return (a.integrator, b.integrator, c.integrator)

    def trace_row(self) -> tuple[Vec3, Vec3, Vec3, tuple[bool, bool, bool]]:
        """(σ, σ̇, α, saturated) per axis after the latest update: ``diagnostics`` in columns."""
        nan = math.nan
        if self._measurement is None:
            return (nan, nan, nan), (nan, nan, nan), (nan, nan, nan), (False, False, False)
        r, p, y = self._pids
        return (r.error, p.error, y.error), (nan, nan, nan), (nan, nan, nan), self._saturated

    @property
    def diagnostics(self) -> Diagnostics:
        if self._diagnostics is None:
            nan = math.nan
            r, p, y = self._pids
            m, ref = self._measurement, self._reference
            if m is None:
                return EMPTY_DIAGNOSTICS  # no update since start or reset
            er = wrap_pi(ref.roll_rad - m.roll_rad)
            ep = wrap_pi(ref.pitch_rad - m.pitch_rad)
            ey = wrap_pi(ref.yaw_rad - m.yaw_rad)
            tx, ty, tz = self._command.torque_frd_nm
            sr, sp, sy = self._saturated
            self._diagnostics = Diagnostics(
                AxisDiagnostics(er, r.error, nan, nan, tx, sr),
                AxisDiagnostics(ep, p.error, nan, nan, ty, sp),
                AxisDiagnostics(ey, y.error, nan, nan, tz, sy),
            )
        return self._diagnostics

    def update(self, now_s: float, measurement: Measurement, reference: Reference) -> Command:
        roll = measurement.roll_rad
        pitch = measurement.pitch_rad
        yaw = measurement.yaw_rad
        gx, gy, gz = measurement.rate_frd_rad_s
        ref_r = reference.roll_rad
        ref_p = reference.pitch_rad
        ref_y = reference.yaw_rad
        check = now_s + roll + pitch + yaw + gx + gy + gz + ref_r + ref_p + ref_y
        if check - check != 0.0:
            # A non-finite input: command nothing and keep the state (as AC_PID does).
            self._command = Command((0.0, 0.0, 0.0))
            self._saturated = (False, False, False)
            self._diagnostics = None
            return self._command

        g = self.gains
        last = self._last_time_s
        if last is None:
            # First sample: start the target at the measured attitude, at rest (no kick).
            dt = 0.0
            tr, tp, ty = roll, pitch, yaw
            vr = vp = vy = 0.0
        else:
            dt = now_s - last
            if dt <= 0.0:
                return self._command  # repeated or out-of-order sample: nothing new to do
            if dt > MAX_DT_S:
                dt = MAX_DT_S
            # Advance the target by the elapsed time at the previously shaped rate.
            tr, tp, ty = self._target_euler_rad
            vr, vp, vy = self._target_euler_rate_rad_s
            tr += vr * dt
            tp += vp * dt
            ty = wrap_pi(ty + vy * dt)
        self._last_time_s = now_s

        # 1. Input shaping of the attitude target.
        if g.rate_ff_enabled:
            acc_r, acc_p, acc_y = euler_accel_limit(tr, tp, self._accel_max_rad_s2)
            tc = g.input_tc_s
            vr = shape_angle(wrap_pi(ref_r - tr), tc, acc_r, vr, dt)
            vp = shape_angle(wrap_pi(ref_p - tp), tc, acc_p, vp, dt)
            vy = shape_angle(wrap_pi(ref_y - ty), tc, acc_y, vy, dt)
            slew = self._slew_yaw_rad_s
            if slew > 0.0:
                vy = slew if vy > slew else (-slew if vy < -slew else vy)
            if self._rate_limited:
                mr, mp, my = self._rate_max_rad_s
                ff_target = ang_vel_limit(
                    body_rates_from_euler_rates(tr, tp, (vr, vp, vy)), mr, mp, my
                )
                vr, vp, vy = euler_rates_from_body_rates(tr, tp, ff_target)
        else:
            tr, tp, ty = ref_r, ref_p, ref_y
            vr = vp = vy = 0.0
        self._target_euler_rad = (tr, tp, ty)
        self._target_euler_rate_rad_s = (vr, vp, vy)
        return self._run_attitude(dt, measurement, reference, tr, tp, ty, vr, vp, vy)

    def update_target(
        self,
        now_s: float,
        measurement: Measurement,
        target_rad: Vec3,
        target_euler_rate_rad_s: Vec3,
    ) -> Command:
        """One update from an already shaped attitude target, skipping the input shaping.

        ``target_rad`` is the attitude target the angle loop tracks (Euler, what
        ArduCopter logs as ATT DesRoll/DesPitch/DesYaw: ``_attitude_target_euler_angle``,
        the output of its input shaping), ``target_euler_rate_rad_s`` its Euler rate (the
        feed-forward). Feeding a logged DesYaw to ``update`` instead shapes it a second time,
        which lags the target behind the vehicle. The diagnostics' reference is the target.
        """
        tr, tp, ty = target_rad
        vr, vp, vy = target_euler_rate_rad_s
        check = now_s + sum(measurement.rate_frd_rad_s) + tr + tp + ty + vr + vp + vy
        check += measurement.roll_rad + measurement.pitch_rad + measurement.yaw_rad
        if check - check != 0.0:
            self._command = Command((0.0, 0.0, 0.0))
            self._saturated = (False, False, False)
            self._diagnostics = None
            return self._command
        last = self._last_time_s
        if last is None:
            dt = 0.0
        else:
            dt = now_s - last
            if dt <= 0.0:
                return self._command
            if dt > MAX_DT_S:
                dt = MAX_DT_S
        self._last_time_s = now_s
        ty = wrap_pi(ty)
        self._target_euler_rad = (tr, tp, ty)
        self._target_euler_rate_rad_s = (vr, vp, vy)
        reference = Reference(tr, tp, ty)
        return self._run_attitude(dt, measurement, reference, tr, tp, ty, vr, vp, vy)

    def _run_attitude(
        self,
        dt: float,
        measurement: Measurement,
        reference: Reference,
        tr: float,
        tp: float,
        ty: float,
        vr: float,
        vp: float,
        vy: float,
    ) -> Command:
        """Angle loop and rate loop on the attitude target (tr, tp, ty) with Euler-rate
        feed-forward (vr, vp, vy); the torque command."""
        g = self.gains
        roll = measurement.roll_rad
        pitch = measurement.pitch_rad
        yaw = measurement.yaw_rad
        gx, gy, gz = measurement.rate_frd_rad_s

        # 2. Angle loop: Euler error mapped to body axes with H, square-root controller.
        ex, ey, ez = body_rates_from_euler_rates(
            roll, pitch, (wrap_pi(tr - roll), wrap_pi(tp - pitch), wrap_pi(ty - yaw))
        )
        acc_r, acc_p, acc_y = self._angle_accel_rad_s2
        wx = sqrt_controller(ex, g.angle_roll_p, acc_r, dt)
        wy = sqrt_controller(ey, g.angle_pitch_p, acc_p, dt)
        wz = sqrt_controller(ez, g.angle_yaw_p, acc_y, dt)
        # Keep roll/pitch errors fixed in the body while it yaws.
        cy = YAW_COUPLING_ERROR_MAX_RAD
        wx += (cy if ey > cy else (-cy if ey < -cy else ey)) * gz
        wy -= (cy if ex > cy else (-cy if ex < -cy else ex)) * gz
        if self._rate_limited:
            mr, mp, my = self._rate_max_rad_s
            wx, wy, wz = ang_vel_limit((wx, wy, wz), mr, mp, my)
        # Feed-forward of the shaped target, in the vehicle's body frame.
        fx, fy, fz = body_rates_from_euler_rates(roll, pitch, (vr, vp, vy))
        thrust_error = math.sqrt(ex * ex + ey * ey)
        if thrust_error > 2.0 * THRUST_ERROR_ANGLE_RAD:
            wz = gz
        elif thrust_error > THRUST_ERROR_ANGLE_RAD:
            scale = 1.0 - (thrust_error - THRUST_ERROR_ANGLE_RAD) / THRUST_ERROR_ANGLE_RAD
            wx += fx * scale
            wy += fy * scale
            wz = gz * (1.0 - scale) + (wz + fz) * scale
        else:
            wx += fx
            wy += fy
            wz += fz
        self._rate_target_frd_rad_s = (wx, wy, wz)

        # 3. Rate loop, normalised output, torque mapping.
        pid_r, pid_p, pid_y = self._pids
        sat_r, sat_p, sat_y = self._saturated
        ur = pid_r.update(wx, gx, dt, sat_r)
        up = pid_p.update(wy, gy, dt, sat_p)
        uy = pid_y.update(wz, gz, dt, sat_y)
        lim = OUTPUT_LIMIT
        sat_r = ur > lim or ur < -lim
        sat_p = up > lim or up < -lim
        sat_y = uy > lim or uy < -lim
        if sat_r:
            ur = math.copysign(lim, ur)
        if sat_p:
            up = math.copysign(lim, up)
        if sat_y:
            uy = math.copysign(lim, uy)
        self._output = (ur, up, uy)
        self._measurement = measurement
        self._reference = reference
        # Torque = normalised output x full scale, clamped to the output path's limit; a
        # clamp counts as saturation (ArduCopter's motors.limit flags come from the mixer).
        kr, kp, ky = self._full_scale_nm
        lr, lp, ly = self._torque_limit_nm
        tr, tp, ty = ur * kr, up * kp, uy * ky
        if tr > lr or tr < -lr:
            tr, sat_r = math.copysign(lr, tr), True
        if tp > lp or tp < -lp:
            tp, sat_p = math.copysign(lp, tp), True
        if ty > ly or ty < -ly:
            ty, sat_y = math.copysign(ly, ty), True
        self._saturated = (sat_r, sat_p, sat_y)
        self._command = Command((tr, tp, ty))
        self._diagnostics = None
        return self._command
