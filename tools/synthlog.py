"""Synthesised flight logs with known content, for tests and for trying the tools.

:func:`dataflash_bytes` writes an ArduCopter-4-style DataFlash log (FMT, PARM, MODE, EV,
MSG, ATT, RATE, RCOU, CTUN, IMU) from a :class:`Flight`; :func:`tlog_bytes` writes a
MAVLink telemetry log (HEARTBEAT, ATTITUDE, NAV_CONTROLLER_OUTPUT, VFR_HUD,
GLOBAL_POSITION_INT, SERVO_OUTPUT_RAW) with the project's codec. The scenario builders
give flights whose expected analysis is known:

* :func:`step_flight` -- instantaneous yaw demand steps (AUTO waypoint yaw changes) with a
  second-order response of known natural frequency and damping; its
  :attr:`Flight.expected` holds each step's time to 90 % and overshoot;
* :func:`motor_failure_flight` -- a normal yaw turn, then one motor at full output and its
  opposite at minimum: yaw spins up to thousands of deg/s, roll passes 90°, height is lost;
* :func:`ground_flight` -- armed at full throttle on the ground (height under 0.6 m) with a
  +10° roll demand;
* :func:`old_param_flight` -- a :func:`step_flight` carrying ArduCopter 3.3 parameter names.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
HEADER = b"\xa3\x95"
EV_ARMED, EV_DISARMED, EV_LAND_COMPLETE, EV_NOT_LANDED = 10, 11, 18, 28


@dataclass(frozen=True)
class Flight:
    """Signals at common sample times (s since boot), degrees, µs, metres."""

    time_s: FloatArray
    roll_deg: FloatArray
    pitch_deg: FloatArray
    yaw_deg: FloatArray  # unwrapped; written wrapped to 0..360
    des_roll_deg: FloatArray
    des_pitch_deg: FloatArray
    des_yaw_deg: FloatArray
    rate_deg_s: FloatArray  # (n, 3) body rates
    rate_des_deg_s: FloatArray  # (n, 3)
    motors_us: FloatArray  # (n, 4)
    throttle: FloatArray
    alt_m: FloatArray
    accel_m_s2: FloatArray  # (n, 3)
    events: tuple[tuple[float, int], ...]
    modes: tuple[tuple[float, int], ...]
    params: dict[str, float]
    messages: tuple[str, ...] = ("ArduCopter V4.0.1 (synthetic)", "Frame: QUAD/X")
    expected: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------
# DataFlash


_TYPES = {
    "PARM": (129, "QNf", "TimeUS,Name,Value"),
    "MODE": (130, "QMB", "TimeUS,Mode,ModeNum"),
    "EV": (131, "QB", "TimeUS,Id"),
    "MSG": (132, "QZ", "TimeUS,Message"),
    "ATT": (133, "Qffffff", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw"),
    "RATE": (134, "Qfffffffff", "TimeUS,RDes,R,ROut,PDes,P,POut,YDes,Y,YOut"),
    "RCOU": (135, "QHHHH", "TimeUS,C1,C2,C3,C4"),
    "CTUN": (136, "Qff", "TimeUS,ThO,Alt"),
    "IMU": (137, "Qfff", "TimeUS,AccX,AccY,AccZ"),
}


def _rec(name: str, *values: Any) -> bytes:
    type_id, fmt, _ = _TYPES[name]
    packed = []
    for c, v in zip(fmt, values, strict=True):
        if c in "NZ":
            packed.append(str(v).encode()[: 16 if c == "N" else 64])
        else:
            packed.append(v)
    pyfmt = "<" + "".join({"N": "16s", "Z": "64s", "M": "b"}.get(c, c) for c in fmt)
    return HEADER + bytes([type_id]) + struct.pack(pyfmt, *packed)


def dataflash_bytes(f: Flight) -> bytes:
    """The flight as a DataFlash log, records in time order."""
    out: list[bytes] = []
    sizes = {"Q": 8, "f": 4, "H": 2, "B": 1, "M": 1, "N": 16, "Z": 64, "n": 4}
    types = {"FMT": (0x80, "BBnNZ", "Type,Length,Name,Format,Columns"), **_TYPES}
    for name, (type_id, fmt, cols) in types.items():
        length = 3 + sum(sizes[c] for c in fmt)
        out.append(
            HEADER
            + bytes([0x80])
            + struct.pack(
                "<BB4s16s64s", type_id, length, name.encode(), fmt.encode(), cols.encode()
            )
        )
    t0_us = int(f.time_s[0] * 1e6) - 1000
    for k, text in enumerate(f.messages):
        out.append(_rec("MSG", t0_us + k, text))
    for name, value in sorted(f.params.items()):
        out.append(_rec("PARM", t0_us, name, float(value)))
    timed: list[tuple[float, int, bytes]] = []
    for t, ev in f.events:
        timed.append((t, 0, _rec("EV", int(t * 1e6), ev)))
    for t, mode in f.modes:
        timed.append((t, 0, _rec("MODE", int(t * 1e6), mode, mode)))
    for i, t in enumerate(f.time_s.tolist()):
        us = round(t * 1e6)
        timed.append(
            (
                t,
                1,
                _rec(
                    "ATT",
                    us,
                    f.des_roll_deg[i],
                    f.roll_deg[i],
                    f.des_pitch_deg[i],
                    f.pitch_deg[i],
                    f.des_yaw_deg[i] % 360.0,
                    f.yaw_deg[i] % 360.0,
                ),
            )
        )
        r, rd = f.rate_deg_s[i], f.rate_des_deg_s[i]
        timed.append((t, 2, _rec("RATE", us, rd[0], r[0], 0.0, rd[1], r[1], 0.0, rd[2], r[2], 0.0)))
        m = np.clip(np.round(f.motors_us[i]), 0, 65535).astype(int).tolist()
        timed.append((t, 3, _rec("RCOU", us, *m)))
        timed.append((t, 4, _rec("CTUN", us, f.throttle[i], f.alt_m[i])))
        a = f.accel_m_s2[i]
        timed.append((t, 5, _rec("IMU", us, a[0], a[1], a[2])))
    timed.sort(key=lambda x: (x[0], x[1]))
    out += [b for _, _, b in timed]
    return b"".join(out)


# ---------------------------------------------------------------------------------------
# tlog


def tlog_bytes(f: Flight, *, attitude_hz: float, unix_t0_s: float = 1.7e9) -> bytes:
    """The flight as a tlog, ATTITUDE (and the rest) at ``attitude_hz``: MAVLink 2 frames
    from system 1, component 1 (one sequence), each behind its 8-byte reception time."""
    from mavctl.link import codec

    link = codec.Encoder(1, 1)
    out: list[bytes] = []
    t = f.time_s
    step = max(1, round((t.size - 1) / max((t[-1] - t[0]) * attitude_hz, 1.0)))

    def armed_at(x: float) -> bool:
        state = False
        for te, ev in f.events:
            if te <= x:
                state = ev == EV_ARMED or (state and ev != EV_DISARMED)
        return state

    def frame(name: str, **values: Any) -> bytes:
        return link.encode(codec.raw_message(name, **values))

    mode = f.modes[0][1] if f.modes else 0
    for i in range(0, t.size, step):
        x = float(t[i])
        for tm, m in f.modes:
            if tm <= x:
                mode = m
        stamp = struct.pack(">Q", int((unix_t0_s + x) * 1e6))
        base = 1 | (128 if armed_at(x) else 0)
        rates = np.radians(f.rate_deg_s[i]).tolist()
        des_yaw = f.des_yaw_deg[i] % 360.0
        frames = [
            frame(
                "HEARTBEAT",
                type=2,
                autopilot=3,
                base_mode=base,
                custom_mode=mode,
                system_status=4,
                mavlink_version=3,
            ),
            frame(
                "ATTITUDE",
                time_boot_ms=int(x * 1000),
                roll=float(np.radians(f.roll_deg[i])),
                pitch=float(np.radians(f.pitch_deg[i])),
                yaw=float(np.radians(((f.yaw_deg[i] + 180.0) % 360.0) - 180.0)),
                rollspeed=rates[0],
                pitchspeed=rates[1],
                yawspeed=rates[2],
            ),
            frame(
                "NAV_CONTROLLER_OUTPUT",
                nav_roll=float(f.des_roll_deg[i]),
                nav_pitch=float(f.des_pitch_deg[i]),
                nav_bearing=round(des_yaw) - (360 if des_yaw > 180 else 0),
            ),
            frame("VFR_HUD", throttle=int(f.throttle[i] * 100), alt=float(f.alt_m[i])),
            frame(
                "GLOBAL_POSITION_INT",
                time_boot_ms=int(x * 1000),
                relative_alt=int(f.alt_m[i] * 1000),
            ),
            frame(
                "SERVO_OUTPUT_RAW",
                time_usec=int(x * 1e6) & 0xFFFFFFFF,
                **{f"servo{k + 1}_raw": int(v) for k, v in enumerate(f.motors_us[i])},
            ),
        ]
        out += [stamp + one for one in frames]
    return b"".join(out)


# ---------------------------------------------------------------------------------------
# Scenarios


def _base(duration_s: float, rate_hz: float, *, t_boot_s: float = 20.0) -> dict[str, Any]:
    n = int(duration_s * rate_hz) + 1
    t = t_boot_s + np.arange(n) / rate_hz
    zeros = np.zeros(n)
    return {
        "time_s": t,
        "roll_deg": zeros.copy(),
        "pitch_deg": zeros.copy(),
        "yaw_deg": zeros.copy(),
        "des_roll_deg": zeros.copy(),
        "des_pitch_deg": zeros.copy(),
        "des_yaw_deg": zeros.copy(),
        "rate_deg_s": np.zeros((n, 3)),
        "rate_des_deg_s": np.zeros((n, 3)),
        "motors_us": np.full((n, 4), 1500.0),
        "throttle": np.full(n, 0.45),
        "alt_m": np.full(n, 10.0),
        "accel_m_s2": np.tile([0.0, 0.0, -9.80665], (n, 1)),
        "params": {
            "MOT_THST_HOVER": 0.45,
            "FRAME_CLASS": 1.0,
            "FRAME_TYPE": 1.0,
            "MOT_PWM_MIN": 1000.0,
            "MOT_PWM_MAX": 2000.0,
            "ATC_ACCEL_Y_MAX": 27000.0,
        },
    }


def _takeoff(sig: dict[str, Any], t_arm: float, t_air: float, t_land: float) -> None:
    """Height 0 until t_air, climbing to the logged height, down again at t_land."""
    t = sig["time_s"]
    h = sig["alt_m"]
    climb = np.clip((t - t_air) / 2.0, 0.0, 1.0) * np.clip((t_land - t) / 2.0, 0.0, 1.0)
    sig["alt_m"] = h * climb
    sig["throttle"] = np.where((t >= t_arm) & (t <= t_land + 1.0), sig["throttle"], 0.0)


def second_order(
    t: FloatArray, demand: FloatArray, omega_rad_s: float, zeta: float, *, substeps: int = 50
) -> tuple[FloatArray, FloatArray]:
    """Angle and rate of ``x'' = w^2 (d - x) - 2 zeta w x'`` driven by the held ``demand``
    (integrated finely between samples)."""
    x, v = float(demand[0]), 0.0
    xs, vs = np.empty(t.size), np.empty(t.size)
    xs[0], vs[0] = x, v
    for i in range(1, t.size):
        h = (t[i] - t[i - 1]) / substeps
        d = float(demand[i - 1])
        for _ in range(substeps):
            a = omega_rad_s**2 * (d - x) - 2.0 * zeta * omega_rad_s * v
            v += a * h
            x += v * h
        xs[i], vs[i] = x, v
    return xs, vs


def step_response_figures(omega_rad_s: float, zeta: float) -> tuple[float, float]:
    """Time to 90 % and overshoot (%) of the underdamped unit step response, analytically:
    ``1 - exp(-zeta w t) (cos(wd t) + zeta / sqrt(1 - zeta^2) sin(wd t))``."""
    root = float(np.sqrt(1.0 - zeta**2))
    wd = omega_rad_s * root
    t = np.arange(0.0, 20.0 / omega_rad_s, 1e-5)
    x = 1.0 - np.exp(-zeta * omega_rad_s * t) * (np.cos(wd * t) + zeta / root * np.sin(wd * t))
    t90 = float(t[np.flatnonzero(x >= 0.9)[0]])
    return t90, 100.0 * float(np.exp(-zeta * np.pi / root))


def step_flight(
    steps: tuple[tuple[float, float], ...] = ((10.0, 60.0), (25.0, -45.0), (40.0, 90.0)),
    *,
    omega_rad_s: float = 1.6,
    zeta: float = 0.6,
    rate_hz: float = 25.0,
    duration_s: float = 60.0,
) -> Flight:
    """Hover in AUTO with instantaneous yaw demand steps (s after arming, deg)."""
    sig = _base(duration_s, rate_hz)
    t = sig["time_s"]
    t_arm, t_air, t_land = t[0] + 1.0, t[0] + 3.0, t[-1] - 4.0
    _takeoff(sig, t_arm, t_air, t_land)
    demand = np.zeros(t.size)
    for at, deg in steps:
        demand = demand + np.where(t >= t[0] + at, deg, 0.0)
    yaw, yaw_rate = second_order(t, demand, omega_rad_s, zeta)
    sig["des_yaw_deg"], sig["yaw_deg"] = demand, yaw
    sig["rate_deg_s"][:, 2] = yaw_rate
    sig["rate_des_deg_s"][:, 2] = yaw_rate
    t90, over = step_response_figures(omega_rad_s, zeta)
    return Flight(
        **{k: v for k, v in sig.items() if k != "params"},
        events=(
            (t_arm, EV_ARMED),
            (t_air, EV_NOT_LANDED),
            (t_land + 2.0, EV_LAND_COMPLETE),
            (t_land + 3.0, EV_DISARMED),
        ),
        modes=((t[0], 3),),
        params=sig["params"],
        expected={"t90_s": t90, "overshoot_pct": over, "steps": steps, "rate_hz": rate_hz},
    )


def motor_failure_flight(rate_hz: float = 25.0) -> Flight:
    """A normal +60° yaw turn at 10 s, then at 20 s motor 1 fails to full and motor 2 (its
    opposite on an X frame) to minimum: yaw spins up, roll passes 90°, height is lost."""
    sig = _base(40.0, rate_hz)
    t = sig["time_s"]
    t_arm, t_air = t[0] + 1.0, t[0] + 3.0
    _takeoff(sig, t_arm, t_air, t[-1] + 10.0)
    ramp = np.clip((t - (t[0] + 10.0)) / 1.0, 0.0, 1.0) * 60.0  # slewed turn, 60 deg/s
    yaw, yaw_rate = second_order(t, ramp, 4.0, 0.8)
    t_fail = t[0] + 20.0
    after = t >= t_fail
    dt_after = np.where(after, t - t_fail, 0.0)
    spin_rate = np.minimum(3400.0, 1200.0 * dt_after)  # deg/s
    yaw = yaw + np.cumsum(spin_rate) / rate_hz
    yaw_rate = np.where(after, spin_rate, yaw_rate)
    sig["des_yaw_deg"] = ramp  # the demand stays put ...
    sig["yaw_deg"] = yaw  # ... while the vehicle spins
    sig["roll_deg"] = np.where(after, np.minimum(150.0, 40.0 * dt_after), 0.0)
    sig["rate_deg_s"][:, 2] = yaw_rate
    sig["rate_deg_s"][:, 0] = np.where(after & (sig["roll_deg"] < 150.0), 40.0, 0.0)
    sig["rate_des_deg_s"][:, 2] = np.where(after, 0.0, yaw_rate)
    sig["motors_us"][after, 0] = 2000.0
    sig["motors_us"][after, 1] = 1000.0
    h0 = float(sig["alt_m"][np.searchsorted(t, t_fail)])
    fall = np.maximum(0.0, h0 - 0.5 * 9.0 * dt_after**2)
    sig["alt_m"] = np.where(after, fall, sig["alt_m"])
    return Flight(
        **{k: v for k, v in sig.items() if k != "params"},
        events=((t_arm, EV_ARMED), (t_air, EV_NOT_LANDED)),
        modes=((t[0], 5),),
        params=sig["params"],
        expected={"failure_s": float(t_fail), "turn_s": float(t[0] + 10.0)},
    )


def ground_flight(rate_hz: float = 25.0) -> Flight:
    """Armed on the ground for 44 s at full throttle, height never above 0.6 m, a +10° roll
    demand at 20 s; no land-detector events (only height evidence)."""
    sig = _base(50.0, rate_hz)
    t = sig["time_s"]
    sig["throttle"] = np.full(t.size, 1.0)
    sig["alt_m"] = 0.3 + 0.3 * np.sin(t)  # baro noise, under 0.6 m
    step = np.clip((t - (t[0] + 20.0)) / 0.5, 0.0, 1.0) * 10.0
    sig["des_roll_deg"] = step
    sig["roll_deg"], _ = second_order(t, step, 6.0, 0.7)
    return Flight(
        **{k: v for k, v in sig.items() if k != "params"},
        events=((t[0] + 2.0, EV_ARMED), (t[0] + 46.0, EV_DISARMED)),
        modes=((t[0], 0),),
        params=sig["params"],
    )


def old_param_flight() -> Flight:
    """:func:`step_flight` with ArduCopter 3.3's parameter names instead of 4.x's."""
    f = step_flight()
    params = {
        "RATE_RLL_P": 0.15,
        "RATE_RLL_I": 0.1,
        "RATE_RLL_D": 0.004,
        "RATE_RLL_IMAX": 2000.0,
        "RATE_PIT_P": 0.15,
        "RATE_PIT_I": 0.1,
        "RATE_PIT_D": 0.004,
        "RATE_YAW_P": 0.2,
        "RATE_YAW_I": 0.02,
        "RATE_YAW_IMAX": 1000.0,
        "STB_RLL_P": 4.5,
        "STB_PIT_P": 4.5,
        "STB_YAW_P": 4.5,
        "ATC_ACCEL_RP_MAX": 126000.0,
        "ATC_ACCEL_Y_MAX": 36000.0,
        "ATC_RATE_RP_MAX": 18000.0,
        "THR_MID": 450.0,
        "FRAME": 1.0,
    }
    return replace(f, params=params, messages=("APM:Copter V3.3 (synthetic)", "Frame: QUAD"))
