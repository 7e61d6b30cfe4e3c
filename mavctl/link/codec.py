"""MAVLink 2 wire codec: bytes <-> small frozen dataclasses with units in their names.

This is the only module of the project that imports pymavlink. pymavlink supplies the
message metadata (wire field order, struct formats, CRC extras) of the common dialect;
framing, CRC and the hot messages are done here with pre-built ``struct`` packers, which
is several times cheaper than building pymavlink message objects.

Everything else in the project sees only the dataclasses below.
"""

from __future__ import annotations

import math
import mmap
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Final, NamedTuple, Protocol

import fastcrc
from pymavlink.dialects.v20 import common as _dialect

from mavctl.frames import Quat, Vec3

_crc16: Final = fastcrc.crc16.mcrf4xx
_BYTE: Final = tuple(bytes((i,)) for i in range(256))  # the CRC extra byte, prebuilt

MAGIC_V2: Final = 0xFD
MAGIC_V1: Final = 0xFE
HEADER_V2_LEN: Final = 10  # magic, len, incompat, compat, seq, sysid, compid, msgid (3)
SIGNATURE_LEN: Final = 13
INCOMPAT_SIGNED: Final = 0x01
MAX_PAYLOAD: Final = 255
# Largest datagram a decoder reads (anything longer is dropped and counted): a UDP
# datagram on a typical link is < 1500 bytes; this leaves room for jumbo frames.
MAX_DATAGRAM: Final = 16384

# Enumerations used by the project (values from the common dialect).
MAV_TYPE_QUADROTOR = int(_dialect.MAV_TYPE_QUADROTOR)
MAV_TYPE_GCS = int(_dialect.MAV_TYPE_GCS)
MAV_TYPE_ONBOARD_CONTROLLER = int(_dialect.MAV_TYPE_ONBOARD_CONTROLLER)
MAV_AUTOPILOT_GENERIC = int(_dialect.MAV_AUTOPILOT_GENERIC)
MAV_AUTOPILOT_INVALID = int(_dialect.MAV_AUTOPILOT_INVALID)
MAV_AUTOPILOT_ARDUPILOTMEGA = int(_dialect.MAV_AUTOPILOT_ARDUPILOTMEGA)
MAV_AUTOPILOT_PX4 = int(_dialect.MAV_AUTOPILOT_PX4)
MAV_MODE_FLAG_SAFETY_ARMED = int(_dialect.MAV_MODE_FLAG_SAFETY_ARMED)
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = int(_dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
MAV_STATE_STANDBY = int(_dialect.MAV_STATE_STANDBY)
MAV_STATE_ACTIVE = int(_dialect.MAV_STATE_ACTIVE)
MAV_STATE_CRITICAL = int(_dialect.MAV_STATE_CRITICAL)
MAV_CMD_SET_MESSAGE_INTERVAL = int(_dialect.MAV_CMD_SET_MESSAGE_INTERVAL)
MAV_CMD_COMPONENT_ARM_DISARM = int(_dialect.MAV_CMD_COMPONENT_ARM_DISARM)
MAV_CMD_DO_SET_MODE = int(_dialect.MAV_CMD_DO_SET_MODE)
MAV_PARAM_TYPE_REAL32 = int(_dialect.MAV_PARAM_TYPE_REAL32)
MAV_RESULT_ACCEPTED = int(_dialect.MAV_RESULT_ACCEPTED)
MAV_RESULT_TEMPORARILY_REJECTED = int(_dialect.MAV_RESULT_TEMPORARILY_REJECTED)
MAV_RESULT_DENIED = int(_dialect.MAV_RESULT_DENIED)
MAV_RESULT_UNSUPPORTED = int(_dialect.MAV_RESULT_UNSUPPORTED)
MAV_RESULT_FAILED = int(_dialect.MAV_RESULT_FAILED)
MAV_SEVERITY_INFO = int(_dialect.MAV_SEVERITY_INFO)
MAV_SEVERITY_NOTICE = int(_dialect.MAV_SEVERITY_NOTICE)
MAV_SEVERITY_WARNING = int(_dialect.MAV_SEVERITY_WARNING)
MAV_SEVERITY_CRITICAL = int(_dialect.MAV_SEVERITY_CRITICAL)
# SET_ATTITUDE_TARGET type_mask bits
ATTITUDE_TARGET_IGNORE_ROLL_RATE = 1
ATTITUDE_TARGET_IGNORE_PITCH_RATE = 2
ATTITUDE_TARGET_IGNORE_YAW_RATE = 4
ATTITUDE_TARGET_IGNORE_THRUST = 64
ATTITUDE_TARGET_IGNORE_ATTITUDE: Final = 128


class CodecError(Exception):
    """A message could not be encoded (bad field value)."""


# ---------------------------------------------------------------------------------------
# Messages (field names carry units; angles in rad, rates in rad/s, FRD body frame)


@dataclass(slots=True)
class Heartbeat:
    type: int = MAV_TYPE_GCS
    autopilot: int = MAV_AUTOPILOT_INVALID
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = MAV_STATE_ACTIVE

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass(slots=True)
class SystemTime:
    time_unix_usec: int
    time_boot_ms: int


@dataclass(slots=True, init=False)
class Attitude:
    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rollspeed_rad_s: float
    pitchspeed_rad_s: float
    yawspeed_rad_s: float

    def __init__(
        self,
        time_boot_ms: int,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
        rollspeed_rad_s: float,
        pitchspeed_rad_s: float,
        yawspeed_rad_s: float,
    ) -> None:
        self.time_boot_ms = time_boot_ms
        self.roll_rad = roll_rad
        self.pitch_rad = pitch_rad
        self.yaw_rad = yaw_rad
        self.rollspeed_rad_s = rollspeed_rad_s
        self.pitchspeed_rad_s = pitchspeed_rad_s
        self.yawspeed_rad_s = yawspeed_rad_s


@dataclass(slots=True, init=False)
class AttitudeQuaternion:
    time_boot_ms: int
    q_frd2ned: Quat
    rate_frd_rad_s: Vec3

    def __init__(self, time_boot_ms: int, q_frd2ned: Quat, rate_frd_rad_s: Vec3) -> None:
        self.time_boot_ms = time_boot_ms
        self.q_frd2ned = q_frd2ned
        self.rate_frd_rad_s = rate_frd_rad_s


@dataclass(slots=True, init=False)
class HighresImu:
    time_usec: int
    accel_frd_m_s2: Vec3
    gyro_frd_rad_s: Vec3
    fields_updated: int = 0b111111  # accel and gyro valid

    def __init__(
        self,
        time_usec: int,
        accel_frd_m_s2: Vec3,
        gyro_frd_rad_s: Vec3,
        fields_updated: int = 0b111111,
    ) -> None:
        self.time_usec = time_usec
        self.accel_frd_m_s2 = accel_frd_m_s2
        self.gyro_frd_rad_s = gyro_frd_rad_s
        self.fields_updated = fields_updated


@dataclass(slots=True, init=False)
class SetActuatorControlTarget:
    """Group 0 controls: roll, pitch, yaw in [-1, 1], throttle in [0, 1]."""

    time_usec: int
    controls: tuple[float, ...]  # 8 values
    group_mlx: int = 0
    target_system: int = 1
    target_component: int = 1

    def __init__(
        self,
        time_usec: int,
        controls: tuple[float, ...],
        group_mlx: int = 0,
        target_system: int = 1,
        target_component: int = 1,
    ) -> None:
        self.time_usec = time_usec
        self.controls = controls
        self.group_mlx = group_mlx
        self.target_system = target_system
        self.target_component = target_component


@dataclass(slots=True, init=False)
class HilActuatorControls:
    time_usec: int
    controls: tuple[float, ...]  # 16 values, motors 1..4 in [0, 1]
    mode: int = 0
    flags: int = 0

    def __init__(
        self, time_usec: int, controls: tuple[float, ...], mode: int = 0, flags: int = 0
    ) -> None:
        self.time_usec = time_usec
        self.controls = controls
        self.mode = mode
        self.flags = flags


@dataclass(slots=True, init=False)
class SetAttitudeTarget:
    time_boot_ms: int
    q_frd2ned: Quat
    body_rate_frd_rad_s: Vec3
    thrust: float  # normalised 0..1
    type_mask: int = 0
    target_system: int = 1
    target_component: int = 1

    def __init__(
        self,
        time_boot_ms: int,
        q_frd2ned: Quat,
        body_rate_frd_rad_s: Vec3,
        thrust: float,
        type_mask: int = 0,
        target_system: int = 1,
        target_component: int = 1,
    ) -> None:
        self.time_boot_ms = time_boot_ms
        self.q_frd2ned = q_frd2ned
        self.body_rate_frd_rad_s = body_rate_frd_rad_s
        self.thrust = thrust
        self.type_mask = type_mask
        self.target_system = target_system
        self.target_component = target_component


@dataclass(slots=True)
class CommandLong:
    command: int
    params: tuple[float, float, float, float, float, float, float]
    target_system: int = 1
    target_component: int = 1
    confirmation: int = 0


@dataclass(slots=True)
class CommandAck:
    command: int
    result: int
    target_system: int = 0
    target_component: int = 0


@dataclass(slots=True)
class Statustext:
    severity: int
    text: str


@dataclass(slots=True)
class HilStateQuaternion:
    """The simulator's true state (sent by the bundled plant when asked; attitude only)."""

    time_usec: int
    q_frd2ned: Quat
    rate_frd_rad_s: Vec3


@dataclass(slots=True)
class GlobalPositionInt:
    """Position estimate; the project reads the height above home and the climb rate."""

    time_boot_ms: int
    relative_alt_mm: int
    vz_cm_s: int  # down positive (NED)
    lat_e7: int = 0
    lon_e7: int = 0
    alt_mm: int = 0
    vx_cm_s: int = 0
    vy_cm_s: int = 0
    hdg_cdeg: int = 0


@dataclass(slots=True)
class ParamValue:
    param_id: str
    value: float
    param_type: int = MAV_PARAM_TYPE_REAL32
    param_count: int = 0
    param_index: int = 0


@dataclass(slots=True)
class ParamRequestRead:
    param_id: str
    param_index: int = -1  # -1: by name
    target_system: int = 1
    target_component: int = 1


@dataclass(slots=True)
class ParamSet:
    param_id: str
    value: float
    param_type: int = MAV_PARAM_TYPE_REAL32
    target_system: int = 1
    target_component: int = 1


@dataclass(slots=True)
class RawMessage:
    """A valid frame of a message this codec does not model."""

    msgid: int
    payload: bytes


Message = (
    Heartbeat
    | SystemTime
    | Attitude
    | AttitudeQuaternion
    | HighresImu
    | SetActuatorControlTarget
    | HilActuatorControls
    | SetAttitudeTarget
    | CommandLong
    | CommandAck
    | Statustext
    | HilStateQuaternion
    | GlobalPositionInt
    | ParamValue
    | ParamRequestRead
    | ParamSet
    | RawMessage
)


@dataclass(slots=True, init=False)
class Received:
    """A decoded message with the link header it came with."""

    msg: Message
    sysid: int
    compid: int
    seq: int
    msgid: int
    signed: bool
    frame: bytes  # the whole frame as received (for recording)

    def __init__(
        self,
        msg: Message,
        sysid: int,
        compid: int,
        seq: int,
        msgid: int,
        signed: bool,
        frame: bytes,
    ) -> None:
        self.msg = msg
        self.sysid = sysid
        self.compid = compid
        self.seq = seq
        self.msgid = msgid
        self.signed = signed
        self.frame = frame


# ---------------------------------------------------------------------------------------
# Wire specifications built once from pymavlink's metadata


@dataclass(frozen=True, slots=True)
class _Spec:
    name: str  # the MAVLink message name, e.g. "ATTITUDE"
    msgid: int
    crc_extra: int
    packer: struct.Struct
    to_wire: Callable[[Any], tuple[Any, ...]]
    from_wire: Callable[[tuple[Any, ...]], Message]
    # the packer's size and bound methods, looked up once (compiled: no lookup by name)
    size: int
    pack: Callable[..., bytes]
    unpack: Callable[[bytes], tuple[Any, ...]]


def _struct_of(name: str) -> tuple[int, int, struct.Struct]:
    cls = getattr(_dialect, f"MAVLink_{name}_message")
    return int(cls.id), int(cls.crc_extra), struct.Struct(cls.unpacker.format)


def _text(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", errors="replace")


def _build_specs() -> dict[type, _Spec]:
    specs: dict[type, _Spec] = {}

    def add(
        cls: type,
        name: str,
        to_wire: Callable[[Any], tuple[Any, ...]],
        from_wire: Callable[[tuple[Any, ...]], Message],
    ) -> None:
        msgid, extra, packer = _struct_of(name)
        specs[cls] = _Spec(
            name.upper(),
            msgid,
            extra,
            packer,
            to_wire,
            from_wire,
            packer.size,
            packer.pack,
            packer.unpack,
        )

    add(
        Heartbeat,
        "heartbeat",
        lambda m: (m.custom_mode, m.type, m.autopilot, m.base_mode, m.system_status, 3),
        lambda v: Heartbeat(v[1], v[2], v[3], v[0], v[4]),
    )
    add(
        SystemTime,
        "system_time",
        lambda m: (m.time_unix_usec, m.time_boot_ms),
        lambda v: SystemTime(v[0], v[1]),
    )
    add(
        Attitude,
        "attitude",
        lambda m: (
            m.time_boot_ms,
            m.roll_rad,
            m.pitch_rad,
            m.yaw_rad,
            m.rollspeed_rad_s,
            m.pitchspeed_rad_s,
            m.yawspeed_rad_s,
        ),
        # arguments written out: compiled, a call with *v goes through the generic call
        lambda v: Attitude(v[0], v[1], v[2], v[3], v[4], v[5], v[6]),
    )
    add(
        AttitudeQuaternion,
        "attitude_quaternion",
        lambda m: (m.time_boot_ms, *m.q_frd2ned, *m.rate_frd_rad_s, 0.0, 0.0, 0.0, 0.0),
        lambda v: AttitudeQuaternion(v[0], (v[1], v[2], v[3], v[4]), (v[5], v[6], v[7])),
    )
    add(
        HighresImu,
        "highres_imu",
        lambda m: (
            m.time_usec,
            *m.accel_frd_m_s2,
            *m.gyro_frd_rad_s,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            m.fields_updated,
            0,
        ),
        lambda v: HighresImu(v[0], (v[1], v[2], v[3]), (v[4], v[5], v[6]), v[14]),
    )
    add(
        SetActuatorControlTarget,
        "set_actuator_control_target",
        lambda m: (m.time_usec, *m.controls, m.group_mlx, m.target_system, m.target_component),
        lambda v: SetActuatorControlTarget(v[0], tuple(v[1:9]), v[9], v[10], v[11]),
    )
    add(
        HilActuatorControls,
        "hil_actuator_controls",
        lambda m: (m.time_usec, m.flags, *m.controls, m.mode),
        lambda v: HilActuatorControls(v[0], tuple(v[2:18]), v[18], v[1]),
    )
    add(
        SetAttitudeTarget,
        "set_attitude_target",
        lambda m: (
            m.time_boot_ms,
            *m.q_frd2ned,
            *m.body_rate_frd_rad_s,
            m.thrust,
            m.target_system,
            m.target_component,
            m.type_mask,
        ),
        lambda v: SetAttitudeTarget(
            v[0], (v[1], v[2], v[3], v[4]), (v[5], v[6], v[7]), v[8], v[11], v[9], v[10]
        ),
    )
    add(
        CommandLong,
        "command_long",
        lambda m: (*m.params, m.command, m.target_system, m.target_component, m.confirmation),
        lambda v: CommandLong(v[7], tuple(v[0:7]), v[8], v[9], v[10]),
    )
    add(
        CommandAck,
        "command_ack",
        lambda m: (m.command, m.result, 0, 0, m.target_system, m.target_component),
        lambda v: CommandAck(v[0], v[1], v[4], v[5]),
    )
    add(
        Statustext,
        "statustext",
        lambda m: (m.severity, m.text.encode("utf-8")[:50], 0, 0),
        lambda v: Statustext(v[0], _text(v[1])),
    )
    add(
        HilStateQuaternion,
        "hil_state_quaternion",
        lambda m: (m.time_usec, *m.q_frd2ned, *m.rate_frd_rad_s, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        lambda v: HilStateQuaternion(v[0], (v[1], v[2], v[3], v[4]), (v[5], v[6], v[7])),
    )
    add(
        GlobalPositionInt,
        "global_position_int",
        lambda m: (
            m.time_boot_ms,
            m.lat_e7,
            m.lon_e7,
            m.alt_mm,
            m.relative_alt_mm,
            m.vx_cm_s,
            m.vy_cm_s,
            m.vz_cm_s,
            m.hdg_cdeg,
        ),
        lambda v: GlobalPositionInt(v[0], v[4], v[7], v[1], v[2], v[3], v[5], v[6], v[8]),
    )
    add(
        ParamValue,
        "param_value",
        lambda m: (m.value, m.param_count, m.param_index, _param_id(m.param_id), m.param_type),
        lambda v: ParamValue(_text(v[3]), v[0], v[4], v[1], v[2]),
    )
    add(
        ParamRequestRead,
        "param_request_read",
        lambda m: (m.param_index, m.target_system, m.target_component, _param_id(m.param_id)),
        lambda v: ParamRequestRead(_text(v[3]), v[0], v[1], v[2]),
    )
    add(
        ParamSet,
        "param_set",
        lambda m: (
            m.value,
            m.target_system,
            m.target_component,
            _param_id(m.param_id),
            m.param_type,
        ),
        lambda v: ParamSet(_text(v[3]), v[0], v[4], v[1], v[2]),
    )
    return specs


def _param_id(name: str) -> bytes:
    raw = name.encode("ascii")
    if len(raw) > 16:
        raise CodecError(f"parameter name longer than 16 characters: {name!r}")
    return raw


_SPECS: Final[dict[type, _Spec]] = _build_specs()


_BY_ID: Final[dict[int, _Spec]] = {s.msgid: s for s in _SPECS.values()}
# the per-step messages' specifications, without a dict lookup per frame
_ATTITUDE_SPEC: Final = _SPECS[Attitude]
_HIGHRES_IMU_SPEC: Final = _SPECS[HighresImu]
_ACTUATOR_TARGET_SPEC: Final = _SPECS[SetActuatorControlTarget]


def _crc_extras() -> dict[int, int]:
    return {int(msgid): int(cls.crc_extra) for msgid, cls in _dialect.mavlink_map.items()}


_CRC_EXTRA: Final[dict[int, int]] = _crc_extras()


def message_id(cls: type) -> int:
    return _SPECS[cls].msgid


def name_of(msg: Message) -> str:
    """The MAVLink name of a message object ("RAW" for a frame this codec does not model)."""
    spec = _SPECS.get(type(msg))
    return spec.name if spec is not None else "RAW"


def message_name(msgid: int) -> str:
    spec = _BY_ID.get(msgid)
    if spec is not None:
        return spec.name
    name = _dialect.mavlink_map.get(msgid)
    return str(name.msgname) if name is not None else f"MSG_{msgid}"


def known_message_id(msgid: int) -> bool:
    return msgid in _CRC_EXTRA


def crc_extra(msgid: int) -> int | None:
    """The CRC extra byte of a message id of the common dialect (None: unknown)."""
    return _CRC_EXTRA.get(msgid)


def frame_crc_ok(data: bytes | bytearray | memoryview, start: int, msgid: int) -> bool:
    """True when the MAVLink 2 frame at ``data[start:]`` (whole, length byte trusted) has
    the right CRC for ``msgid``."""
    extra = _CRC_EXTRA.get(msgid)
    if extra is None:
        return False
    end = start + HEADER_V2_LEN + data[start + 1] + 2
    if end > len(data):
        return False
    crc = _crc16(_BYTE[extra], _crc16(bytes(data[start + 1 : end - 2])))
    return crc == (data[end - 2] | (data[end - 1] << 8))


def frame_length(data: bytes | bytearray | memoryview | mmap.mmap, at: int) -> int:
    """Bytes of the MAVLink frame that starts at ``data[at]``, read from its header alone
    (header, payload, CRC and a signed MAVLink 2 frame's signature): 0 when no magic byte
    is there or its header is cut short. The frame itself may run past the end of ``data``;
    its CRC is not checked (``frame_crc_ok``). ``data`` may be a mapped file (the tlog
    reader's)."""
    n = len(data)
    if at >= n:
        return 0
    magic = data[at]
    if magic == MAGIC_V2:
        if at + 3 > n:
            return 0
        signed = data[at + 2] & INCOMPAT_SIGNED
        return HEADER_V2_LEN + data[at + 1] + 2 + (SIGNATURE_LEN if signed else 0)
    if magic == MAGIC_V1:
        if at + 2 > n:
            return 0
        return data[at + 1] + 8
    return 0


class FrameAt(NamedTuple):
    """Where one whole MAVLink 2 frame lies in a buffer (``data[start:end]``, signature
    included) and its header's fields."""

    start: int
    end: int
    msgid: int
    payload_len: int  # as sent: MAVLink 2 drops the payload's trailing zeros
    seq: int
    sysid: int
    compid: int


def iter_frames(data: bytes | bytearray | memoryview, start: int = 0) -> Iterator[FrameAt]:
    """The whole MAVLink 2 frames lying back to back in ``data`` from ``start``.

    It stops at the first position that does not start one (a MAVLink 1 frame, damage, a
    frame cut short, the end): the rest, from the last frame's ``end``, is the caller's
    (``Decoder`` finds what is valid in it). CRCs are not checked (``frame_crc_ok``).
    The one framing loop of the readers that skip the dataclasses (the recorder)."""
    n = len(data)
    i = start
    while i < n:
        if data[i] != MAGIC_V2 or i + HEADER_V2_LEN > n:
            return
        plen = data[i + 1]
        end = i + HEADER_V2_LEN + plen + 2
        if data[i + 2] & INCOMPAT_SIGNED:
            end += SIGNATURE_LEN
        if end > n:
            return
        msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        yield FrameAt(i, end, msgid, plen, data[i + 4], data[i + 5], data[i + 6])
        i = end


def payload_struct(msgid: int) -> struct.Struct | None:
    """The wire struct of a message this codec models (for readers that skip the dataclass,
    e.g. the recorder); the payload must be zero-extended to its size first."""
    spec = _BY_ID.get(msgid)
    return spec.packer if spec is not None else None


# ---------------------------------------------------------------------------------------
# Encoding


class FrameSigner(Protocol):
    """What an ``Encoder`` needs to sign (``mavctl.link.signing.Signer``)."""

    def signature(self, frame: bytes) -> bytes: ...


class FrameVerifier(Protocol):
    """What a ``Decoder`` needs to verify (``mavctl.link.signing.Verifier``)."""

    def check(self, frame: bytes, signed: bool, msgid: int, sysid: int, compid: int) -> bool: ...


_FLOAT32_MAX: Final = 3.4028234663852886e38


def _float32_or_inf(value: Any) -> Any:
    if isinstance(value, float) and math.isfinite(value) and abs(value) > _FLOAT32_MAX:
        return math.copysign(math.inf, value)
    return value


class Encoder:
    """Frames messages as MAVLink 2 from one system/component, with its own sequence.

    With a ``signer`` every frame is signed (incompatibility flag 0x01 and 13 more bytes).
    """

    __slots__ = ("_seq", "component_id", "signer", "system_id")

    def __init__(self, system_id: int, component_id: int) -> None:
        if not (0 < system_id < 256 and 0 <= component_id < 256):
            raise ValueError(f"bad MAVLink ids: system {system_id}, component {component_id}")
        self.system_id = system_id
        self.component_id = component_id
        self._seq = 0
        self.signer: FrameSigner | None = None

    def encode(self, msg: Message) -> bytes:
        if isinstance(msg, RawMessage):
            extra = _CRC_EXTRA.get(msg.msgid)
            if extra is None:
                raise CodecError(f"unknown message id {msg.msgid}")
            return self._frame(msg.msgid, extra, msg.payload)
        spec = _SPECS[type(msg)]
        return self._pack(spec, spec.to_wire(msg))

    # The per-step messages, framed without building their dataclass first: each is
    # ``encode(Message(...))`` byte for byte (tests/test_fastpath.py holds them equal).

    def encode_attitude(
        self,
        time_boot_ms: int,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
        rollspeed_rad_s: float,
        pitchspeed_rad_s: float,
        yawspeed_rad_s: float,
    ) -> bytes:
        """``encode(Attitude(...))``."""
        spec = _ATTITUDE_SPEC
        try:  # the packer called with the fields themselves (no tuple to unpack)
            payload = spec.pack(
                time_boot_ms,
                roll_rad,
                pitch_rad,
                yaw_rad,
                rollspeed_rad_s,
                pitchspeed_rad_s,
                yawspeed_rad_s,
            )
        except (struct.error, OverflowError):  # the general path handles (and names) it
            return self._pack(
                spec,
                (
                    time_boot_ms,
                    roll_rad,
                    pitch_rad,
                    yaw_rad,
                    rollspeed_rad_s,
                    pitchspeed_rad_s,
                    yawspeed_rad_s,
                ),
            )
        return self._frame(spec.msgid, spec.crc_extra, payload)

    def encode_highres_imu(
        self,
        time_usec: int,
        accel_frd_m_s2: Vec3,
        gyro_frd_rad_s: Vec3,
        fields_updated: int = 0b111111,
    ) -> bytes:
        """``encode(HighresImu(...))``."""
        ax, ay, az = accel_frd_m_s2
        gx, gy, gz = gyro_frd_rad_s
        z = 0.0
        spec = _HIGHRES_IMU_SPEC
        try:
            payload = spec.pack(
                time_usec, ax, ay, az, gx, gy, gz, z, z, z, z, z, z, z, fields_updated, 0
            )
        except (struct.error, OverflowError):
            return self._pack(
                spec,
                (time_usec, ax, ay, az, gx, gy, gz, z, z, z, z, z, z, z, fields_updated, 0),
            )
        return self._frame(spec.msgid, spec.crc_extra, payload)

    def encode_actuator_control_target(
        self,
        time_usec: int,
        controls: tuple[float, ...],
        group_mlx: int = 0,
        target_system: int = 1,
        target_component: int = 1,
    ) -> bytes:
        """``encode(SetActuatorControlTarget(...))``."""
        return self._pack(
            _ACTUATOR_TARGET_SPEC,
            (time_usec, *controls, group_mlx, target_system, target_component),
        )

    def _pack(self, spec: _Spec, wire: tuple[Any, ...]) -> bytes:
        try:
            payload = spec.pack(*wire)
        except (struct.error, OverflowError):
            # A float beyond float32 (a diverging plant) goes out as +-inf, the wire's
            # own "out of range"; anything else that does not fit is a bug of the caller.
            try:
                payload = spec.packer.pack(*map(_float32_or_inf, wire))
            except (struct.error, OverflowError) as exc:
                name = next(c.__name__ for c, s in _SPECS.items() if s is spec)
                raise CodecError(f"cannot encode {name}: {exc}") from None
        return self._frame(spec.msgid, spec.crc_extra, payload)

    def _frame(self, msgid: int, crc_extra: int, payload: bytes) -> bytes:
        # MAVLink 2 truncates trailing zero bytes of the payload (at least one byte stays).
        if not payload or payload[-1] == 0:  # (most payloads end in a non-zero byte)
            payload = payload.rstrip(b"\0") or payload[:1]
        seq = self._seq
        self._seq = (seq + 1) & 0xFF
        signer = self.signer
        body = (
            _HEADER_PACK(
                MAGIC_V2,
                len(payload),
                0 if signer is None else INCOMPAT_SIGNED,
                0,
                seq,
                self.system_id,
                self.component_id,
                msgid & 0xFFFF,
                msgid >> 16,
            )
            + payload
        )
        frame = body + _CRC_PACK(_crc16(_BYTE[crc_extra], _crc16(body[1:])))
        if signer is None:
            return frame
        return frame + signer.signature(frame)


# ---------------------------------------------------------------------------------------
# Decoding


@dataclass(slots=True)
class DecodeStats:
    """Counts of what arrived; nothing is dropped without being counted."""

    datagrams: int = 0
    frames_ok: int = 0
    bad_crc: int = 0
    truncated: int = 0
    garbage_bytes: int = 0
    mavlink1: int = 0
    unknown_msgid: int = 0
    bad_payload: int = 0
    signed: int = 0
    by_name: dict[str, int] = field(default_factory=dict)
    # Counted only when they happen (listed in ``as_dict`` only when non-zero):
    oversized: int = 0  # datagrams longer than ``max_datagram`` (dropped whole)
    empty: int = 0  # zero-length datagrams
    signature_rejected: int = 0  # frames the verifier refused (details in its stats)

    def as_dict(self) -> dict[str, int | dict[str, int]]:
        extra: dict[str, int | dict[str, int]] = {
            k: v
            for k, v in (
                ("oversized", self.oversized),
                ("empty", self.empty),
                ("signature_rejected", self.signature_rejected),
            )
            if v
        }
        return extra | {
            "datagrams": self.datagrams,
            "frames_ok": self.frames_ok,
            "bad_crc": self.bad_crc,
            "truncated": self.truncated,
            "garbage_bytes": self.garbage_bytes,
            "mavlink1": self.mavlink1,
            "unknown_msgid": self.unknown_msgid,
            "bad_payload": self.bad_payload,
            "signed": self.signed,
            "by_name": dict(self.by_name),
        }


_HEADER: Final = struct.Struct("<BBBBBBBHB")
_MAGICS: Final = (MAGIC_V2, MAGIC_V1)
_CRC: Final = struct.Struct("<H")
# bound once: compiled, a method called by name is looked up on every call
_HEADER_PACK: Final = _HEADER.pack
_CRC_PACK: Final = _CRC.pack


_ZEROS: Final = tuple(bytes(n) for n in range(256))  # zero padding, prebuilt (n < 256)


def _from_payload(spec: _Spec, payload: bytes) -> Message:
    """The message in a frame's payload: MAVLink 2 drops trailing zeros, so the payload is
    zero-extended (or cut) to the wire size first. Raises what unpacking raises."""
    size = spec.size
    if len(payload) < size:
        payload = payload + _ZEROS[size - len(payload)]
    elif len(payload) > size:
        payload = payload[:size]
    return spec.from_wire(spec.unpack(payload))


class Decoder:
    """Splits datagrams into MAVLink 2 frames, checks CRCs and decodes known messages.

    Never raises on input: every malformed or foreign byte is counted in ``stats``.
    MAVLink 1 frames are counted (``mavlink1``) and decoded when their CRC holds (the
    project sends MAVLink 2 only).
    Datagrams longer than ``max_datagram`` bytes are counted and dropped unread. With a
    ``verifier`` each CRC-valid frame must also pass it (signing) to be decoded.
    """

    __slots__ = ("max_datagram", "stats", "verifier")

    def __init__(self, max_datagram: int = MAX_DATAGRAM) -> None:
        self.stats = DecodeStats()
        self.max_datagram = max_datagram
        self.verifier: FrameVerifier | None = None

    def feed(self, datagram: bytes) -> list[Received]:
        # The common datagram, whole unsigned frames of modelled messages back to back
        # (one, or a vehicle's telemetry of one period), decoded directly. Anything else,
        # or a CRC or payload that fails, takes the general path over the whole datagram,
        # which counts it: both give the same messages and counts (tests/test_fastpath.py).
        n = len(datagram)
        if self.verifier is not None or n > self.max_datagram:
            return self._feed(datagram)
        out: list[Received] = []
        names: list[str] = []
        i = 0
        while i < n:
            if n - i < HEADER_V2_LEN + 2 or datagram[i] != MAGIC_V2:
                return self._feed(datagram)
            end = i + HEADER_V2_LEN + 2 + datagram[i + 1]
            if end > n or datagram[i + 2] & INCOMPAT_SIGNED:
                return self._feed(datagram)
            msgid = datagram[i + 7] | (datagram[i + 8] << 8) | (datagram[i + 9] << 16)
            spec = _BY_ID.get(msgid)
            if spec is None or (datagram[end - 2] | (datagram[end - 1] << 8)) != _crc16(
                _BYTE[spec.crc_extra], _crc16(datagram[i + 1 : end - 2])
            ):
                return self._feed(datagram)
            try:
                msg = _from_payload(spec, datagram[i + HEADER_V2_LEN : end - 2])
            except (struct.error, ValueError, UnicodeError):
                return self._feed(datagram)
            frame = bytes(datagram[i:end])
            out.append(Received(msg, frame[5], frame[6], frame[4], msgid, False, frame))
            names.append(spec.name)
            i = end
        if not out:  # an empty datagram
            return self._feed(datagram)
        stats = self.stats
        stats.datagrams += 1
        stats.frames_ok += len(out)
        by_name = stats.by_name
        for name in names:
            by_name[name] = by_name.get(name, 0) + 1
        return out

    def _feed(self, datagram: bytes) -> list[Received]:
        """Every datagram: frames split, checked, resynchronised and counted."""
        stats = self.stats
        stats.datagrams += 1
        out: list[Received] = []
        i = 0
        n = len(datagram)
        if n > self.max_datagram or n == 0:
            if n:
                stats.oversized += 1
            else:
                stats.empty += 1
            return out
        verifier = self.verifier
        while i < n:
            magic = datagram[i]
            if magic == MAGIC_V1:
                end1 = i + 8 + (datagram[i + 1] if i + 1 < n else 0)
                if end1 > n or (end1 < n and datagram[end1] not in _MAGICS):
                    # not a whole MAVLink 1 frame followed by a frame or the end: a stray
                    # 0xFE (skipping its "length" could swallow a real frame)
                    stats.garbage_bytes += 1
                    i += 1
                    continue
                stats.mavlink1 += 1
                v1 = self._mavlink1(datagram, i, end1)
                i = end1
                if v1 is not None:
                    out.append(v1)
                continue
            if magic != MAGIC_V2:
                # resynchronise on the next magic byte
                j = datagram.find(b"\xfd", i + 1)
                k = datagram.find(b"\xfe", i + 1)
                nxt = min(x for x in (j, k, n) if x >= 0)
                stats.garbage_bytes += nxt - i
                i = nxt
                continue
            if i + HEADER_V2_LEN > n:
                stats.truncated += 1
                stats.garbage_bytes += n - i
                return out
            _, plen, incompat, _compat, seq, sysid, compid, lo, hi = _HEADER.unpack_from(
                datagram, i
            )
            msgid = lo | (hi << 16)
            signed = bool(incompat & INCOMPAT_SIGNED)
            end = i + HEADER_V2_LEN + plen + 2
            total = end + (SIGNATURE_LEN if signed else 0)
            if total > n:
                # a short frame, or a corrupted length byte: count it and resynchronise
                stats.truncated += 1
                i += 1
                continue
            extra = _CRC_EXTRA.get(msgid)
            if extra is None:
                # No CRC extra, so the frame cannot be checked: skip it only when a frame
                # or the end follows it, else treat the 0xFD as a stray byte.
                if total < n and datagram[total] not in _MAGICS:
                    stats.garbage_bytes += 1
                    i += 1
                    continue
                stats.unknown_msgid += 1
                i = total
                continue
            crc_rx = datagram[end - 2] | (datagram[end - 1] << 8)
            crc = _crc16(_BYTE[extra], _crc16(datagram[i + 1 : end - 2]))
            if crc != crc_rx:
                stats.bad_crc += 1
                i += 1  # the frame boundary is not trustworthy: resynchronise
                continue
            payload = datagram[i + HEADER_V2_LEN : end - 2]
            frame = datagram[i:total]
            i = total
            if verifier is not None and not verifier.check(
                bytes(frame), signed, msgid, sysid, compid
            ):
                stats.signature_rejected += 1
                continue
            spec = _BY_ID.get(msgid)
            msg: Message
            if spec is None:
                msg = RawMessage(msgid, bytes(payload))
            else:
                try:
                    msg = _from_payload(spec, payload)
                except (struct.error, ValueError, UnicodeError):
                    stats.bad_payload += 1
                    continue
            stats.frames_ok += 1
            if signed:
                stats.signed += 1
            name = spec.name if spec is not None else message_name(msgid)
            stats.by_name[name] = stats.by_name.get(name, 0) + 1
            out.append(Received(msg, sysid, compid, seq, msgid, signed, bytes(frame)))
        return out

    def _mavlink1(self, datagram: bytes, i: int, end: int) -> Received | None:
        """A whole MAVLink 1 frame at ``i``: decoded when its CRC holds (a ground station
        may start in MAVLink 1, e.g. its first HEARTBEAT), else only counted (``mavlink1``).
        Signing does not exist in MAVLink 1, so a verifier refuses it."""
        if end - i < 8:
            return None
        msgid = datagram[i + 5]
        extra = _CRC_EXTRA.get(msgid)
        if extra is None:
            return None
        crc_rx = datagram[end - 2] | (datagram[end - 1] << 8)
        if crc_rx != _crc16(_BYTE[extra], _crc16(datagram[i + 1 : end - 2])):
            return None
        frame = bytes(datagram[i:end])
        if self.verifier is not None and not self.verifier.check(
            frame, False, msgid, frame[3], frame[4]
        ):
            self.stats.signature_rejected += 1
            return None
        spec = _BY_ID.get(msgid)
        payload = frame[6:-2]
        msg: Message
        if spec is None:
            msg = RawMessage(msgid, payload)
        else:
            try:
                msg = _from_payload(spec, payload)
            except (struct.error, ValueError, UnicodeError):
                self.stats.bad_payload += 1
                return None
        stats = self.stats
        stats.frames_ok += 1
        name = spec.name if spec is not None else message_name(msgid)
        stats.by_name[name] = stats.by_name.get(name, 0) + 1
        return Received(msg, frame[3], frame[4], frame[2], msgid, False, frame)


def finite(*values: float) -> bool:
    """True when every value is a finite float (rejects NaN and inf)."""
    return all(map(math.isfinite, values))


# ---------------------------------------------------------------------------------------
# Any message of the common dialect as a field mapping (the plant's ground-station
# services: parameters, missions, versions; none of it on the per-step path)


@dataclass(frozen=True, slots=True)
class _Layout:
    msgid: int
    packer: struct.Struct
    fields: tuple[tuple[str, int, bool], ...]  # wire order: name, array length, is text


def _layout_of(name: str) -> _Layout:
    cls = getattr(_dialect, f"MAVLink_{name.lower()}_message", None)
    if cls is None:
        raise CodecError(f"no message {name!r} in the common dialect")
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    spec = tuple(
        (f, int(n), types[f] == "char")
        for f, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True)
    )
    return _Layout(int(cls.id), struct.Struct(cls.unpacker.format), spec)


_LAYOUTS: dict[str, _Layout] = {}
_LAYOUTS_BY_ID: dict[int, _Layout] = {}


def _layout(name: str) -> _Layout:
    lay = _LAYOUTS.get(name)
    if lay is None:
        lay = _LAYOUTS[name] = _layout_of(name)
        _LAYOUTS_BY_ID[lay.msgid] = lay
    return lay


def message_id_of(name: str) -> int:
    """The id of a common-dialect message by its MAVLink name (e.g. "PARAM_VALUE")."""
    return _layout(name).msgid


def raw_message(name: str, **values: Any) -> RawMessage:
    """A message of the common dialect from its field values (missing fields are zero;
    text fields take str, array fields sequences)."""
    lay = _layout(name)
    wire: list[Any] = []
    for f, n, text in lay.fields:
        v = values.get(f)
        if text:
            wire.append((v or "").encode("utf-8")[:n] if isinstance(v, str) else (v or b""))
        elif n:
            seq = list(v) if v is not None else []
            wire.extend((seq + [0] * n)[:n])
        else:
            wire.append(0 if v is None else v)
    try:
        return RawMessage(lay.msgid, lay.packer.pack(*wire))
    except struct.error as exc:
        raise CodecError(f"cannot encode {name}: {exc}") from None


def raw_fields(name: str, msg: RawMessage) -> dict[str, Any]:
    """The fields of a received ``RawMessage`` of message ``name`` (text decoded, arrays
    as tuples); raises ``CodecError`` when the frame is another message."""
    lay = _layout(name)
    if msg.msgid != lay.msgid:
        raise CodecError(f"message {msg.msgid} is not {name}")
    size = lay.packer.size
    payload = msg.payload[:size] + bytes(max(0, size - len(msg.payload)))
    values = lay.packer.unpack(payload)
    out: dict[str, Any] = {}
    i = 0
    for f, n, text in lay.fields:
        if text:
            out[f] = _text(values[i])
            i += 1
        elif n:
            out[f] = tuple(values[i : i + n])
            i += n
        else:
            out[f] = values[i]
            i += 1
    return out


def field_units(name: str) -> dict[str, str]:
    """The units MAVLink's definition gives the fields of message ``name`` ("ms", "rad",
    ...); fields without one and messages this dialect does not define are left out."""
    cls = getattr(_dialect, f"MAVLink_{name.lower()}_message", None)
    units = getattr(cls, "fieldunits_by_name", None) or {}
    return {str(k): str(v) for k, v in units.items() if v}


class StreamFramer:
    """Cuts a byte stream (TCP, serial) into whole MAVLink frames.

    A stream has no datagram boundaries: a frame may be split across reads and a read may
    hold many frames. ``feed`` keeps the unfinished tail and returns the whole frames of
    the stream so far as one chunk, ready for ``Decoder.feed`` (which then counts them as
    one datagram). Frames of known messages are checked by their CRC before they are cut
    out, so a corrupted length byte costs one resynchronisation, never the frames behind
    it. Bytes that belong to no frame are counted in ``garbage_bytes``.
    """

    __slots__ = ("_buf", "garbage_bytes", "max_buffer")

    def __init__(self, max_buffer: int = 1 << 20) -> None:
        self._buf = bytearray()
        self.garbage_bytes = 0
        self.max_buffer = max_buffer

    @property
    def pending(self) -> int:
        """Bytes held back: the start of a frame not yet whole."""
        return len(self._buf)

    def feed(self, data: bytes) -> bytes:
        buf = self._buf
        buf += data
        out = bytearray()
        i = 0
        n = len(buf)
        while i < n:
            magic = buf[i]
            if magic != MAGIC_V2 and magic != MAGIC_V1:
                j = i + 1
                while j < n and buf[j] != MAGIC_V2 and buf[j] != MAGIC_V1:
                    j += 1
                self.garbage_bytes += j - i
                i = j
                continue
            if i + 2 > n:
                break
            plen = buf[i + 1]
            if magic == MAGIC_V1:
                total = 8 + plen
                if i + total > n:
                    break
                msgid = buf[i + 5]
                crc_at = i + 6 + plen
                body = bytes(buf[i + 1 : crc_at])
            else:
                if i + HEADER_V2_LEN > n:
                    break
                signed = buf[i + 2] & INCOMPAT_SIGNED
                total = HEADER_V2_LEN + plen + 2 + (SIGNATURE_LEN if signed else 0)
                if i + total > n:
                    break
                msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                crc_at = i + HEADER_V2_LEN + plen
                body = bytes(buf[i + 1 : crc_at])
            extra = _CRC_EXTRA.get(msgid)
            if extra is not None:
                crc_rx = buf[crc_at] | (buf[crc_at + 1] << 8)
                if _crc16(_BYTE[extra], _crc16(body)) != crc_rx:
                    self.garbage_bytes += 1  # not a frame start: resynchronise
                    i += 1
                    continue
            elif i + total < n and buf[i + total] != MAGIC_V2 and buf[i + total] != MAGIC_V1:
                # a frame that cannot be checked is trusted only when a frame follows it
                self.garbage_bytes += 1
                i += 1
                continue
            out += buf[i : i + total]
            i += total
        del buf[:i]
        if len(buf) > self.max_buffer:  # cannot happen with valid lengths; bound it anyway
            self.garbage_bytes += len(buf)
            buf.clear()
        return bytes(out)


# ---------------------------------------------------------------------------------------
# Message metadata of a whole dialect, for the flight-log readers (tools/tlog.py): they
# decode frames in bulk with numpy and need only the wire layout, never pymavlink objects.


@dataclass(frozen=True, slots=True)
class FieldLayout:
    """One field of a message on the wire: its C type ("float", "uint8_t", "char", ...)
    and array length (0 for a scalar)."""

    name: str
    ctype: str
    array_length: int


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """The wire layout of one message of a dialect."""

    msgid: int
    name: str
    crc_extra: int
    wire_size: int  # bytes of the full (untruncated) payload
    wire_fields: tuple[FieldLayout, ...]  # in wire order (sorted by type size)
    fieldnames: tuple[str, ...]  # in declaration order (the order of a message's fields)


_DIALECT_LAYOUTS: dict[str, dict[int, MessageLayout]] = {}


def dialect_layouts(dialect: str = "ardupilotmega") -> dict[int, MessageLayout]:
    """Every message of a MAVLink 2 dialect ("ardupilotmega" or "common") by id."""
    cached = _DIALECT_LAYOUTS.get(dialect)
    if cached is not None:
        return cached
    mod: Any
    if dialect == "common":
        mod = _dialect
    elif dialect == "ardupilotmega":
        from pymavlink.dialects.v20 import ardupilotmega

        mod = ardupilotmega
    else:
        raise CodecError(f"unknown dialect {dialect!r}")
    out: dict[int, MessageLayout] = {}
    for msgid, cls in mod.mavlink_map.items():
        types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        wire = tuple(
            FieldLayout(f, types[f], int(n))
            for f, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True)
        )
        out[int(msgid)] = MessageLayout(
            int(msgid),
            str(cls.msgname),
            int(cls.crc_extra),
            int(cls.unpacker.size),
            wire,
            tuple(cls.fieldnames),
        )
    _DIALECT_LAYOUTS[dialect] = out
    return out
