"""The plant's parameter table, served over the MAVLink parameter protocol.

Every entry is a REAL32 (ints too: no client has to guess a byte-wise encoding). Writable
entries change the running plant at once (``VehicleConfig`` fields through
``dataclasses.replace``, stream rates through the vehicle's SET_MESSAGE_INTERVAL path);
read-only entries (the airframe, ids, the physics rate) describe it and refuse a write.
Names are at most 16 characters (PARAM_VALUE.param_id).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from mavctl.link import codec, contract

if TYPE_CHECKING:
    from sitl_plant.vehicle import Vehicle

AXIS_SUFFIX = ("R", "P", "Y")

Getter = Callable[["Vehicle"], float]
Setter = Callable[["Vehicle", float], None]


class ParamRefused(ValueError):
    """A PARAM_SET the table does not take (read-only, out of range, non-finite)."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str
    get: Getter
    set: Setter | None  # None: read-only
    minimum: float = float("-inf")
    maximum: float = float("inf")
    description: str = ""


def _config_axis(field_name: str, axis: int) -> tuple[Getter, Setter]:
    def get(v: Vehicle) -> float:
        return float(getattr(v.config, field_name)[axis])

    def put(v: Vehicle, value: float) -> None:
        old = list(getattr(v.config, field_name))
        old[axis] = value
        changes: dict[str, object] = {field_name: (old[0], old[1], old[2])}
        v.config = replace(v.config, **changes)  # type: ignore[arg-type]

    return get, put


def _stream_rate(msgid: int) -> tuple[Getter, Setter]:
    def get(v: Vehicle) -> float:
        s = v.streams.get(msgid)
        return 0.0 if s is None or s.interval_us <= 0 else 1e6 / s.interval_us

    def put(v: Vehicle, hz: float) -> None:
        interval_us = -1.0 if hz <= 0.0 else 1e6 / hz
        if v.set_stream_interval(msgid, interval_us) != codec.MAV_RESULT_ACCEPTED:
            raise ParamRefused(f"rate {hz:g} Hz refused now")

    return get, put


def _failsafe_set(v: Vehicle, value: float) -> None:
    v.config = replace(v.config, failsafe_timeout_s=value)


def _hover_fraction(v: Vehicle) -> float:
    return v.hover_thrust_n / (4.0 * v.params.airframe.motor_max_thrust_n)


def build_specs() -> list[ParamSpec]:
    """The table, in index order."""
    from sitl_plant.vehicle import ATTITUDE_ID, ATTITUDE_QUATERNION_ID, HIGHRES_IMU_ID

    specs: list[ParamSpec] = [
        ParamSpec("SYSID_THISMAV", lambda v: float(v.config.system_id), None),
        ParamSpec("PLANT_TIMING", lambda v: 0.0 if v.config.timing == "lockstep" else 1.0, None),
        ParamSpec("PHYS_RATE_HZ", lambda v: float(v.params.physics_rate_hz), None),
        ParamSpec(
            "FS_TIMEOUT_S",
            lambda v: float(v.config.failsafe_timeout_s),
            _failsafe_set,
            0.05,
            60.0,
            "realtime: no setpoint for this long -> level (s)",
        ),
    ]
    for i, ax in enumerate(AXIS_SUFFIX):
        g, s = _config_axis("rate_loop_bandwidth_rad_s", i)
        specs.append(ParamSpec(f"RATE_BW_{ax}", g, s, 1.0, 200.0, "rate loop bandwidth (rad/s)"))
    for i, ax in enumerate(AXIS_SUFFIX):
        g, s = _config_axis("angle_loop_gain_1_s", i)
        specs.append(ParamSpec(f"ANG_P_{ax}", g, s, 0.1, 50.0, "angle loop gain (1/s)"))
    for i, name in enumerate(contract.FULL_SCALE_PARAMS):  # the bridge reads these
        g, s = _config_axis("torque_full_scale_nm", i)
        specs.append(ParamSpec(name, g, s, 0.01, 100.0, "torque at control 1 (N·m)"))
    for name, msgid in (
        ("SR_ATT_HZ", ATTITUDE_ID),
        ("SR_IMU_HZ", HIGHRES_IMU_ID),
        ("SR_ATTQ_HZ", ATTITUDE_QUATERNION_ID),
    ):
        g, s = _stream_rate(msgid)
        specs.append(ParamSpec(name, g, s, 0.0, 10_000.0, "stream rate (Hz, 0 = off)"))
    specs += [
        ParamSpec("FRAME_MASS_KG", lambda v: v.params.airframe.mass_kg, None),
        ParamSpec("FRAME_PAYLD_KG", lambda v: v.params.payload_kg, None),
        ParamSpec("FRAME_ARM_M", lambda v: v.params.airframe.arm_length_m, None),
        ParamSpec("FRAME_IXX", lambda v: v.params.airframe.inertia_kgm2[0][0], None),
        ParamSpec("FRAME_IYY", lambda v: v.params.airframe.inertia_kgm2[1][1], None),
        ParamSpec("FRAME_IZZ", lambda v: v.params.airframe.inertia_kgm2[2][2], None),
        ParamSpec("MOT_THST_MAX_N", lambda v: v.params.airframe.motor_max_thrust_n, None),
        ParamSpec("MOT_TC_S", lambda v: v.params.airframe.motor_time_constant_s, None),
        # PX4's name: SET_ATTITUDE_TARGET.thrust (normalised thrust) that holds the weight
        ParamSpec("MPC_THR_HOVER", _hover_fraction, None),
    ]
    assert all(len(p.name) <= 16 for p in specs)
    return specs


class ParamTable:
    """The table bound to one vehicle."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.specs = build_specs()
        self.index = {p.name: i for i, p in enumerate(self.specs)}
        self.sets = 0  # writes taken
        self.refused = 0  # writes refused

    def __len__(self) -> int:
        return len(self.specs)

    def value(self, i: int) -> float:
        return float(self.specs[i].get(self.vehicle))

    def set(self, name: str, value: float) -> int:
        """Write ``name``; return its index. Raises ``KeyError`` for an unknown name and
        ``ParamRefused`` for a write the table does not take."""
        i = self.index[name]
        spec = self.specs[i]
        if spec.set is None:
            self.refused += 1
            raise ParamRefused(f"{name} is read-only")
        if not codec.finite(value) or not spec.minimum <= value <= spec.maximum:
            self.refused += 1
            raise ParamRefused(f"{name} must be in [{spec.minimum:g}, {spec.maximum:g}]")
        try:
            spec.set(self.vehicle, value)
        except ParamRefused:
            self.refused += 1
            raise
        self.sets += 1
        return i

    def param_value(self, i: int) -> codec.ParamValue:
        return codec.ParamValue(
            self.specs[i].name, self.value(i), param_count=len(self.specs), param_index=i
        )
