"""What standard ground stations (MAVProxy, QGroundControl, MAVSDK) ask of a vehicle.

``GroundServices`` sits beside ``Vehicle`` (sans I/O, like it) and answers:

- the parameter protocol: PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET ->
  PARAM_VALUE over ``sitl_plant.params_table`` (writes change the running plant);
- missions: MISSION_REQUEST_LIST -> MISSION_COUNT 0 for missions, fences and rally points
  alike (the plant flies no missions); an upload of 0 items is acknowledged, more are
  refused (MISSION_ACK UNSUPPORTED);
- MAVFTP (FILE_TRANSFER_PROTOCOL): every request gets a NAK (file not found for opens,
  unknown command otherwise), so that clients fall back to the parameter protocol;
- commands (COMMAND_LONG and COMMAND_INT alike): REQUEST_MESSAGE (AUTOPILOT_VERSION,
  HOME_POSITION, SYS_STATUS, HEARTBEAT), REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION,
  DO_SET_MODE, and SET_MODE (anything else: UNSUPPORTED);
- REQUEST_DATA_STREAM (ArduPilot's stream groups): a rate above the current one is taken,
  a lower one (or a stop) is left alone -- a display rate never slows the control loop,
  which belongs to SET_MESSAGE_INTERVAL;
- SYS_STATUS once per HEARTBEAT.

Modes (PX4's numbering, as MAVSDK expects it from a vehicle that is not ArduPilot; the
HEARTBEAT carries ``custom_mode = main_mode << 16`` and ``base_mode`` with
CUSTOM_MODE_ENABLED):

- OFFBOARD (main mode 6): external control, the setpoints received are flown;
- STABILIZED (main mode 7): a levelling hold -- roll and pitch to zero, yaw rate to zero,
  through the vehicle's own rate loop at hover thrust; setpoints are still received (and
  still answer lockstep samples) but not flown;
- HOLD (main mode 4, sub mode 3: PX4's AUTO.LOITER, where MAVSDK's ``offboard.stop()``
  goes): the same levelling hold (the plant has no position to hold).

DO_SET_MODE takes the main mode in param2 (what MAVSDK, and MAVProxy's ``mode 6``, send).

Announced as PX4 (``VehicleConfig.autopilot``), the plant keeps PX4's rule for OFFBOARD: the
switch is refused (TEMPORARILY_REJECTED, with a STATUSTEXT) unless a setpoint was taken
within the last ``OFFBOARD_SIGNAL_S`` (PX4's COM_OF_LOSS_T default), so a client has to
start its setpoint stream first.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from mavctl import __version__
from mavctl.link import codec
from sitl_plant.params_table import ParamRefused, ParamTable

if TYPE_CHECKING:
    from sitl_plant.vehicle import Vehicle

MODE_HOLD = 4  # PX4 AUTO main mode; flown as AUTO.LOITER (sub mode 3)
MODE_OFFBOARD = 6
MODE_STABILIZED = 7
MODES = {MODE_HOLD: "HOLD", MODE_OFFBOARD: "OFFBOARD", MODE_STABILIZED: "STABILIZED"}
SUB_MODES = {MODE_HOLD: 3}
MODE_BY_NAME = {v.lower(): k for k, v in MODES.items()}

OFFBOARD_SIGNAL_S = 1.0  # PX4 (as announced): OFFBOARD needs a setpoint this recent
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_GET_HOME_POSITION = 410
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_MISSION_ACCEPTED = 0
MAV_MISSION_UNSUPPORTED = 3
# AUTOPILOT_VERSION.capabilities: MAVLink 2, COMMAND_INT, SET_ATTITUDE_TARGET, PARAM_FLOAT
CAPABILITIES = 8192 | 8 | 128 | 2
# MAVFTP (payload: seq u16, session, opcode, size, req_opcode, burst_complete, pad, offset
# u32, data)
FTP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 9
FTP_ERR_FILE_NOT_FOUND = 10
FTP_OPENS = {3, 4, 6, 11}  # ListDirectory, OpenFileRO, CreateFile, OpenFileWO
# REQUEST_DATA_STREAM groups -> the streams they raise
_STREAM_GROUPS = {
    0: ("ATTITUDE", "HIGHRES_IMU", "ATTITUDE_QUATERNION"),  # ALL
    1: ("HIGHRES_IMU",),  # RAW_SENSORS
    10: ("ATTITUDE", "ATTITUDE_QUATERNION"),  # EXTRA1
}

_ID = {
    name: codec.message_id_of(name)
    for name in (
        "PARAM_REQUEST_LIST",
        "PARAM_REQUEST_READ",
        "PARAM_SET",
        "MISSION_REQUEST_LIST",
        "MISSION_COUNT",
        "MISSION_CLEAR_ALL",
        "FILE_TRANSFER_PROTOCOL",
        "COMMAND_INT",
        "REQUEST_DATA_STREAM",
        "SET_MODE",
        "AUTOPILOT_VERSION",
        "HOME_POSITION",
        "SYS_STATUS",
        "HEARTBEAT",
        "ATTITUDE",
        "HIGHRES_IMU",
        "ATTITUDE_QUATERNION",
    )
}
# Read-only requests any ground station may make; the rest need an accepted commander.
PUBLIC_IDS = frozenset(
    _ID[n]
    for n in (
        "PARAM_REQUEST_LIST",
        "PARAM_REQUEST_READ",
        "MISSION_REQUEST_LIST",
        "FILE_TRANSFER_PROTOCOL",
    )
)

COMMAND_IDS = frozenset(
    _ID[n]
    for n in (
        "PARAM_SET",
        "COMMAND_INT",
        "REQUEST_DATA_STREAM",
        "SET_MODE",
        "MISSION_COUNT",
        "MISSION_CLEAR_ALL",
    )
)


def _version_word() -> int:
    parts = [int(p) if p.isdigit() else 0 for p in __version__.split(".")[:3]]
    parts += [0] * (3 - len(parts))
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | 0  # type 0: development


class GroundServices:
    """The ground-station protocol services of one vehicle (see the module docstring)."""

    def __init__(self, vehicle: Vehicle, mode: int = MODE_OFFBOARD) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode}")
        self.vehicle = vehicle
        self.params = ParamTable(vehicle)
        self.mode = mode
        self.counts: dict[str, int] = {}

    # --- what the vehicle asks -----------------------------------------------------------

    @property
    def holding(self) -> bool:
        """True in the levelling hold (the plant ignores the setpoints it receives)."""
        return self.mode != MODE_OFFBOARD

    @property
    def custom_mode(self) -> int:
        return (self.mode << 16) | (SUB_MODES.get(self.mode, 0) << 24)

    def with_heartbeat(self) -> list[bytes]:
        """Frames sent with every HEARTBEAT (SYS_STATUS)."""
        return [self._encode(self._sys_status())]

    def commands(self, msg: codec.Message) -> bool:
        """True for a message of this module that commands (PARAM_SET, COMMAND_INT,
        SET_MODE, REQUEST_DATA_STREAM, mission uploads): it goes through the vehicle's
        command gate, then to ``on_message``."""
        if isinstance(msg, codec.ParamSet):
            return True
        return isinstance(msg, codec.RawMessage) and msg.msgid in COMMAND_IDS

    def on_public(self, rx: codec.Received) -> bool:
        """Handle a read-only request from any sender; False when ``rx`` is not one."""
        msg = rx.msg
        # the codec models PARAM_REQUEST_READ (the bridge reads an autopilot's parameters
        # with it); the other requests are read by their wire fields
        if isinstance(msg, codec.ParamRequestRead):
            name = "PARAM_REQUEST_READ"
            f: dict[str, Any] = {
                "target_system": msg.target_system,
                "target_component": msg.target_component,
            }
        elif isinstance(msg, codec.RawMessage) and msg.msgid in PUBLIC_IDS:
            name = codec.message_name(msg.msgid)
            f = codec.raw_fields(name, msg)
        else:
            return False
        if not self._for_me(f):
            self.vehicle.link.wrong_target += 1
            return True
        self._count(name)
        if isinstance(msg, codec.ParamRequestRead):
            j = self._param_index(msg.param_id, msg.param_index)
            if j is not None:
                self._send(self.params.param_value(j))
        elif msg.msgid == _ID["PARAM_REQUEST_LIST"]:
            for i in range(len(self.params)):
                self._send(self.params.param_value(i))
        elif msg.msgid == _ID["MISSION_REQUEST_LIST"]:
            self._send(
                codec.raw_message(
                    "MISSION_COUNT",
                    count=0,
                    target_system=rx.sysid,
                    target_component=rx.compid,
                    mission_type=f["mission_type"],
                )
            )
        else:
            self._ftp_nak(rx, f)
        return True

    def on_message(self, rx: codec.Received) -> None:
        """A message from an accepted commander that the vehicle does not handle itself."""
        msg = rx.msg
        if isinstance(msg, codec.ParamSet):
            if self._for_me(
                {"target_system": msg.target_system, "target_component": msg.target_component}
            ):
                self._param_set(msg.param_id, float(msg.value))
            return
        if not isinstance(msg, codec.RawMessage):
            return
        mid = msg.msgid
        if mid == _ID["COMMAND_INT"]:
            f = codec.raw_fields("COMMAND_INT", msg)
            if self._for_me(f):
                self._count("COMMAND_INT")
                params = (
                    float(f["param1"]),
                    float(f["param2"]),
                    float(f["param3"]),
                    float(f["param4"]),
                    float(f["x"]),
                    float(f["y"]),
                    float(f["z"]),
                )
                cmd = codec.CommandLong(int(f["command"]), params)
                self.vehicle.command(cmd)
        elif mid == _ID["REQUEST_DATA_STREAM"]:
            f = codec.raw_fields("REQUEST_DATA_STREAM", msg)
            if self._for_me(f):
                self._data_stream(int(f["req_stream_id"]), int(f["req_message_rate"]), f)
        elif mid == _ID["SET_MODE"]:
            f = codec.raw_fields("SET_MODE", msg)
            if f["target_system"] in (0, self.vehicle.config.system_id):
                self._set_mode((int(f["custom_mode"]) >> 16) & 0xFF)
        elif mid in (_ID["MISSION_COUNT"], _ID["MISSION_CLEAR_ALL"]):
            f = codec.raw_fields(codec.message_name(mid), msg)
            if self._for_me(f):
                count = int(f.get("count", 0))
                result = MAV_MISSION_ACCEPTED if count == 0 else MAV_MISSION_UNSUPPORTED
                self._send(
                    codec.raw_message(
                        "MISSION_ACK",
                        target_system=rx.sysid,
                        target_component=rx.compid,
                        type=result,
                        mission_type=f["mission_type"],
                    )
                )

    def command(self, m: codec.CommandLong) -> int:
        """The result of a command the vehicle itself does not handle."""
        self._count(f"command {m.command}")
        p = m.params
        if m.command == MAV_CMD_DO_SET_MODE:
            return self._set_mode(int(p[1]))
        if m.command == MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int(p[0]))
        if m.command == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(_ID["AUTOPILOT_VERSION"])
        if m.command == MAV_CMD_GET_HOME_POSITION:
            return self._request_message(_ID["HOME_POSITION"])
        return codec.MAV_RESULT_UNSUPPORTED

    # --- internals ----------------------------------------------------------------------

    def _count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    def _for_me(self, f: dict[str, Any]) -> bool:
        cfg = self.vehicle.config
        return f.get("target_system", 0) in (0, cfg.system_id) and f.get("target_component", 0) in (
            0,
            cfg.component_id,
        )

    def _encode(self, msg: codec.Message) -> bytes:
        return self.vehicle.encoder.encode(msg)

    def _send(self, msg: codec.Message) -> None:
        self.vehicle.outbox.append(self._encode(msg))

    def _param_index(self, name: str, index: int) -> int | None:
        if index >= 0:
            return index if index < len(self.params) else None
        return self.params.index.get(name)

    def _param_set(self, name: str, value: float) -> None:
        self._count("PARAM_SET")
        i = self.params.index.get(name)
        if i is None:
            self.vehicle.say(codec.MAV_SEVERITY_WARNING, f"param {name}: no such parameter")
            return
        try:
            self.params.set(name, value)
        except ParamRefused as exc:
            self.vehicle.say(codec.MAV_SEVERITY_WARNING, f"param {exc}")
        # the current value either way: the ground station sees what holds
        self._send(self.params.param_value(i))

    def _set_mode(self, main_mode: int) -> int:
        if main_mode not in MODES:
            return codec.MAV_RESULT_DENIED
        v = self.vehicle
        if (
            main_mode == MODE_OFFBOARD
            and main_mode != self.mode
            and v.config.autopilot == codec.MAV_AUTOPILOT_PX4
        ):
            last = v.last_setpoint_taken_us
            if last is None or v.time_us - last > OFFBOARD_SIGNAL_S * 1e6:
                v.say(codec.MAV_SEVERITY_WARNING, "Switching to OFFBOARD rejected: no setpoints")
                return codec.MAV_RESULT_TEMPORARILY_REJECTED
        if main_mode != self.mode:
            self.mode = main_mode
            self.vehicle.say(codec.MAV_SEVERITY_INFO, f"mode {MODES[main_mode]}")
        return codec.MAV_RESULT_ACCEPTED

    def _data_stream(self, group: int, rate_hz: int, f: dict[str, Any]) -> None:
        self._count("REQUEST_DATA_STREAM")
        names = _STREAM_GROUPS.get(group, ())
        if not f["start_stop"] or rate_hz <= 0:
            return
        v = self.vehicle
        for name in names:
            s = v.streams.get(_ID[name])
            current_hz = 0.0 if s is None or s.interval_us <= 0 else 1e6 / s.interval_us
            if rate_hz > current_hz:
                v.set_stream_interval(_ID[name], 1e6 / rate_hz)

    def _request_message(self, msgid: int) -> int:
        if msgid == _ID["AUTOPILOT_VERSION"]:
            cfg = self.vehicle.config
            self._send(
                codec.raw_message(
                    "AUTOPILOT_VERSION",
                    capabilities=CAPABILITIES,
                    flight_sw_version=_version_word(),
                    uid=0x6D61_7663_0000_0000 | cfg.system_id,  # "mavc" + system id
                )
            )
        elif msgid == _ID["HOME_POSITION"]:
            self._send(codec.raw_message("HOME_POSITION", q=(1.0, 0.0, 0.0, 0.0), time_usec=0))
        elif msgid == _ID["SYS_STATUS"]:
            self._send(self._sys_status())
        elif msgid == _ID["HEARTBEAT"]:
            self.vehicle.outbox.extend(self.vehicle.greet())
        else:
            return codec.MAV_RESULT_UNSUPPORTED
        return codec.MAV_RESULT_ACCEPTED

    def _sys_status(self) -> codec.RawMessage:
        # sensors: 3D gyro (1), 3D accel (2), angular rate control (1024), attitude
        # stabilisation (2048), motor outputs (32768)
        sensors = 1 | 2 | 1024 | 2048 | 32768
        return codec.raw_message(
            "SYS_STATUS",
            onboard_control_sensors_present=sensors,
            onboard_control_sensors_enabled=sensors,
            onboard_control_sensors_health=sensors,
            voltage_battery=16_800,  # mV: a full 4S pack (the plant has no battery model)
            current_battery=-1,
            battery_remaining=-1,
        )

    def _ftp_nak(self, rx: codec.Received, f: dict[str, Any]) -> None:
        req = bytes(f["payload"])
        seq = req[0] | (req[1] << 8)
        session, opcode = req[2], req[3]
        err = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_OPENS else FTP_ERR_UNKNOWN_COMMAND
        head = bytes(((seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF, session, FTP_NAK, 1, opcode))
        payload = head + bytes(6) + bytes((err,))
        self._send(
            codec.raw_message(
                "FILE_TRANSFER_PROTOCOL",
                target_network=0,
                target_system=rx.sysid,
                target_component=rx.compid,
                payload=payload,
            )
        )
