"""The simulated vehicle's MAVLink behaviour, sans I/O.

``Vehicle`` owns the plant state and speaks MAVLink 2 through ``mavctl.link.codec``. It
never opens sockets or reads clocks: the adapter (``sitl_plant.server`` for UDP, or
``mavctl.run.loop`` in-process) hands it datagrams and times and sends what it returns.

Timing:
- lockstep: the simulation advances one control period (the ATTITUDE stream interval)
  only when the command answering the latest telemetry has arrived. A command answers a
  telemetry sample when its timestamp equals the sample's (``time_usec`` of HIGHRES_IMU for
  SET_ACTUATOR_CONTROL_TARGET and HIL_ACTUATOR_CONTROLS, ``time_boot_ms`` of ATTITUDE for
  SET_ATTITUDE_TARGET). Time is frozen until the vehicle is armed, so scenario time and
  vehicle time coincide.
- realtime: the adapter calls ``advance_to`` with the wall-clock simulation time; the last
  command is held; with no command for ``failsafe_timeout_s`` the vehicle levels itself.

Command paths:
- SET_ACTUATOR_CONTROL_TARGET group 0: controls[0..2] are roll, pitch, yaw torques
  normalised by ``torque_full_scale_nm`` and applied directly (the paper's ideal torque
  input); controls[3] is throttle (recorded only: the plant is attitude-only).
- HIL_ACTUATOR_CONTROLS: controls[0..3] are motor outputs 0..1 through the motor model.
- SET_ATTITUDE_TARGET: body rates (or an attitude quaternion) + thrust, flown by the
  vehicle's own rate loop into the motor model, like ArduCopter GUIDED_NOGPS.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Final

from mavctl.airframe import (
    SOLO,
    FrameLayout,
    mix_with_limits,
    thrusts_from_motor_outputs,
    torque_authority_nm,
)
from mavctl.frames import (
    Vec3,
    euler_zyx_from_quat,
    quat_conjugate,
    quat_from_euler_zyx,
    quat_multiply,
    quat_rotate,
    quat_to_rotation_vector,
    wrap_pi,
)
from mavctl.link import codec, contract
from sitl_plant.dynamics import PlantInput, PlantState, initial_state
from sitl_plant.integrator import integrate
from sitl_plant.params import PlantParams
from sitl_plant.scenario import Scenario
from sitl_plant.sensors import SensorModel, SensorParams
from sitl_plant.services import GroundServices

LOCKSTEP: Final = "lockstep"
REALTIME: Final = "realtime"
ZERO3: Vec3 = (0.0, 0.0, 0.0)
# PlantInput(*fields) without the NamedTuple's Python-level __new__ (the same tuple)
_new: Final = tuple.__new__

# Streams the vehicle can send, with their default rates (Hz).
DEFAULT_RATES_HZ: dict[int, float] = {
    codec.message_id(codec.Heartbeat): 1.0,
    codec.message_id(codec.SystemTime): 1.0,
    codec.message_id(codec.Attitude): 50.0,
    codec.message_id(codec.AttitudeQuaternion): 10.0,
    codec.message_id(codec.HighresImu): 50.0,
}
ATTITUDE_ID: Final = codec.message_id(codec.Attitude)
HIGHRES_IMU_ID: Final = codec.message_id(codec.HighresImu)
HEARTBEAT_ID: Final = codec.message_id(codec.Heartbeat)
SYSTEM_TIME_ID: Final = codec.message_id(codec.SystemTime)
ATTITUDE_QUATERNION_ID: Final = codec.message_id(codec.AttitudeQuaternion)
# Ground truth for recordings: not streamed unless ``VehicleConfig.rates_hz`` lists it.
HIL_STATE_QUATERNION_ID: Final = codec.message_id(codec.HilStateQuaternion)
MAX_RATE_HZ = 10_000.0
# Received setpoints beyond these are corrupted or hostile: rejected and counted, never
# flown. (Controls slightly beyond +-1 are clipped and reported as saturation.)
CONTROL_LIMIT: Final = 10.0
BODY_RATE_LIMIT_RAD_S: Final = contract.BODY_RATE_LIMIT_RAD_S  # both ends refuse beyond it
# Ground-station system ids that may command by default: 255 (the usual GCS id, also the
# bridge's), 245 (MAVSDK's default). Entries are (system id, component id or None = any).
DEFAULT_ACCEPT_FROM: frozenset[tuple[int, int | None]] = frozenset({(255, None), (245, None)})
COMMAND_MESSAGES: Final = (
    codec.CommandLong,
    codec.SetActuatorControlTarget,
    codec.HilActuatorControls,
    codec.SetAttitudeTarget,
)
# Message-interval floors: the control streams may run up to MAX_RATE_HZ, the others
# (HEARTBEAT, SYSTEM_TIME, ATTITUDE_QUATERNION, HIL_STATE_QUATERNION) up to 1 kHz.
CONTROL_STREAM_FLOOR_US = round(1e6 / MAX_RATE_HZ)
OTHER_STREAM_FLOOR_US = 1000
# The streams a SET_MESSAGE_INTERVAL may configure together: at most this many bytes per
# second for one copy (frame sizes as signed frames). The default 1 kHz set is ~0.13 MB/s.
STREAM_BUDGET_B_S = 1_500_000
# The vehicle's own rate loop (SET_ATTITUDE_TARGET, levelling) runs at least this often
# (1 kHz), whatever the telemetry period.
INNER_LOOP_US: Final = 1000


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """How the simulated vehicle behaves on the link (units in names)."""

    timing: str = LOCKSTEP
    system_id: int = 1
    component_id: int = 1
    # the wire contract (mavctl.link.contract); the parameters TQ_FS_* state the full scale
    torque_full_scale_nm: Vec3 = contract.TORQUE_FULL_SCALE_NM  # ideal torque at |control| = 1
    failsafe_timeout_s: float = 0.5  # realtime: no command for this long -> level
    rate_loop_bandwidth_rad_s: Vec3 = contract.RATE_LOOP_BANDWIDTH_RAD_S  # SET_ATTITUDE_TARGET
    angle_loop_gain_1_s: Vec3 = (6.0, 6.0, 4.0)  # attitude quaternion / failsafe levelling
    saturation_report_interval_s: float = 1.0
    rates_hz: dict[int, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    # Commands are taken only from these (system id, component id or None = any), and,
    # once bound (first ARM; with signing, first authenticated frame), only from the one
    # commander; see ``Vehicle.commander``.
    accept_from: frozenset[tuple[int, int | None]] = DEFAULT_ACCEPT_FROM
    # lockstep: the latest telemetry unanswered for this long (adapter's clock) is sent again
    lockstep_resend_s: float = 0.05
    # realtime: a setpoint stamped longer ago than this (vehicle time) is refused, counted
    max_setpoint_age_s: float = 0.5
    # realtime: time is integrated in steps of at most this, the failsafe checked before
    # each, so a gap after a stall becomes failsafe periods instead of one long step
    max_integration_step_s: float = 0.01
    # Ground-station services (parameters, missions, modes...: sitl_plant.services) and the
    # mode the vehicle boots in (PX4 main mode: 6 OFFBOARD, 7 STABILIZED).
    ground_services: bool = False
    boot_mode: int = 6
    # The HEARTBEAT's autopilot: generic (this plant), or PX4 (MAV_AUTOPILOT_PX4) for
    # clients that fly PX4: OFFBOARD is then refused unless setpoints arrive (see
    # ``sitl_plant.services``). The plant's dynamics and modes are the same either way.
    autopilot: int = codec.MAV_AUTOPILOT_GENERIC

    def __post_init__(self) -> None:
        if self.timing not in (LOCKSTEP, REALTIME):
            raise ValueError(f"timing must be {LOCKSTEP!r} or {REALTIME!r}, not {self.timing!r}")
        if self.failsafe_timeout_s <= 0.0:
            raise ValueError("failsafe timeout must be positive")
        if self.max_setpoint_age_s <= 0.0:
            raise ValueError("max setpoint age must be positive")
        if self.autopilot not in (codec.MAV_AUTOPILOT_GENERIC, codec.MAV_AUTOPILOT_PX4):
            raise ValueError("autopilot must be MAV_AUTOPILOT_GENERIC or MAV_AUTOPILOT_PX4")
        if not (0.0 < self.max_integration_step_s <= 1.0):
            raise ValueError("max integration step must be in (0, 1] s")


@dataclass(slots=True)
class VehicleStats:
    commands: int = 0
    commands_rejected: int = 0
    lockstep_steps: int = 0
    torque_saturated_steps: int = 0
    motor_saturated_steps: int = 0
    failsafe_events: int = 0
    statustexts: int = 0


@dataclass(slots=True)
class VehicleLinkStats:
    """What the vehicle refused or repeated on the link (all counts)."""

    foreign_sender: int = 0  # command frames from ids outside ``accept_from``
    refused_commander: int = 0  # command frames from an accepted id, not the bound commander
    denied_commands: int = 0  # COMMAND_ACK DENIED sent for the two above
    denied_intervals: int = 0  # SET_MESSAGE_INTERVAL beyond a floor or the stream budget
    commander_bindings: int = 0  # times a commander was bound
    wrong_target: int = 0  # commands addressed to another system/component
    rejected_values: int = 0  # non-finite or implausible setpoint fields
    stale_commands: int = 0  # setpoints older than the latest one taken
    future_commands: int = 0  # setpoints stamped after the vehicle's current time
    expired_commands: int = 0  # realtime: setpoints older than max_setpoint_age_s
    gap_substeps: int = 0  # realtime: extra integration steps a long advance was cut into
    duplicate_commands: int = 0  # the same COMMAND_LONG frame again (answered once)
    telemetry_resends: int = 0  # lockstep: the latest sample sent again, unanswered
    failsafe_seconds: float = 0.0  # vehicle time spent levelling itself


@dataclass(slots=True)
class _Stream:
    interval_us: int
    next_due_us: int = 0


class Vehicle:
    """A simulated quadcopter (attitude only) that speaks MAVLink 2."""

    def __init__(
        self,
        scenario: Scenario,
        params: PlantParams,
        config: VehicleConfig | None = None,
        rng: random.Random | None = None,
    ) -> None:
        self.scenario = scenario
        self._disturbed = bool(scenario.disturbances)
        self.params = params
        self.config = config if config is not None else VehicleConfig()
        self.encoder = codec.Encoder(self.config.system_id, self.config.component_id)
        self.decoder = codec.Decoder()
        noise = scenario.sensors
        self.sensors = SensorModel(
            SensorParams(
                attitude_noise_rad=noise.attitude_noise_rad,
                gyro_noise_rad_s=noise.gyro_noise_rad_s,
                gyro_bias_rad_s=noise.gyro_bias_rad_s,
                seed=noise.seed,
            ),
            rng if rng is not None else random.Random(noise.seed),
        )
        roll, pitch, yaw = scenario.initial_rad
        self.state: PlantState = initial_state(roll, pitch, yaw, params=params)
        self.stats = VehicleStats()
        self.link = VehicleLinkStats()
        self.time_us = 0  # vehicle (boot) time
        self.armed = False
        self.arm_time_us = 0
        self.failsafe = False
        self.streams: dict[int, _Stream] = {
            msgid: _Stream(round(1e6 / hz)) for msgid, hz in self.config.rates_hz.items()
        }
        self._hover_thrust_n = params.total_mass_kg * params.airframe.gravity_m_s2
        # The command being flown
        self._use_motors = False
        self._torque_cmd: Vec3 = ZERO3
        self._motor_cmd_n: tuple[float, float, float, float] = _hover_split(self._hover_thrust_n)
        self._rate_target: Vec3 | None = None  # SET_ATTITUDE_TARGET / failsafe
        self._attitude_target: tuple[float, float, float, float] | None = None
        self._thrust_n = self._hover_thrust_n
        self._last_command_us: int | None = None
        self.last_setpoint_taken_us: int | None = None  # vehicle time of the latest setpoint
        # lockstep bookkeeping
        self._awaiting_stamp_us: int | None = None
        self._answered = False
        self._first_telemetry_pending = False
        self._last_setpoint_us = -1  # stamp of the latest setpoint taken
        self._sample_frames: list[bytes] = []  # lockstep: the latest ATTITUDE + HIGHRES_IMU
        self._sample_sent_s: float | None = None  # adapter time they were (re)sent
        self._last_rx_s: float | None = None  # adapter time of the latest datagram
        self._recent_commands: deque[bytes] = deque(maxlen=16)  # latest COMMAND_LONG frames
        self._last_saturation_report_us = -(10**12)
        self.last_saturated = False
        self.outbox: list[bytes] = []
        # Replies for the sender of the datagram being handled only (refusals): the
        # adapter sends them to that address, not to every peer.
        self.direct: list[bytes] = []
        # The one peer commands are taken from: (adapter's source, system id, component id).
        self.commander: tuple[object, int, int] | None = None
        self.last_authenticated = False  # the latest datagram held a verified signed frame
        self._source: object = None
        self._sender = (0, 0)  # realtime: setpoint stamps are ordered per sender
        self._stamps: dict[tuple[int, int], int] = {}
        self._foreign_lag_us: dict[tuple[int, int], int] = {}  # senders of another clock
        cfg = self.config
        self.services = GroundServices(self, cfg.boot_mode) if cfg.ground_services else None

    # ----------------------------------------------------------------------------------
    # Properties the adapters use

    @property
    def time_s(self) -> float:
        return self.time_us * 1e-6

    @property
    def scenario_time_s(self) -> float:
        return (self.time_us - self.arm_time_us) * 1e-6

    @property
    def period_us(self) -> int:
        """The control period: the ATTITUDE stream's interval."""
        return self.streams[ATTITUDE_ID].interval_us

    @property
    def lockstep_ready(self) -> bool:
        """True when a lockstep step may run (armed and the latest telemetry was answered)."""
        return (
            self.config.timing == LOCKSTEP
            and self.armed
            and (self._first_telemetry_pending or self._answered)
        )

    # ----------------------------------------------------------------------------------
    # Inputs

    def on_datagram(self, data: bytes, wall_s: float, source: object = None) -> list[bytes]:
        """Handle one received datagram; return the datagrams to send right away (to every
        peer). ``source`` names the sender (the UDP adapter passes its address): commands
        are taken from one bound source only. Replies meant for that sender alone are left
        in ``direct``."""
        self._last_rx_s = wall_s
        self._source = source
        self.last_authenticated = False
        self.direct = []
        for rx in self.decoder.feed(data):
            self._handle(rx, wall_s)
        out, self.outbox = self.outbox, []
        return out

    def greet(self) -> list[bytes]:
        """A HEARTBEAT for a peer that just appeared (the adapter calls it once per peer)."""
        return [self.encoder.encode(self._heartbeat())]

    @property
    def signing(self) -> bool:
        return self.decoder.verifier is not None

    def accepts_id(self, sysid: int, compid: int) -> bool:
        """True when (sysid, compid) is one of the ground stations that may command."""
        acc = self.config.accept_from
        return (sysid, None) in acc or (sysid, compid) in acc

    def release_commander(self) -> None:
        """Forget the bound commander (after a flight); the next ARM binds again."""
        self.commander = None

    def _may_command(self, rx: codec.Received) -> bool:
        """Who may command: an accepted id, and once a commander is bound only that one
        (same source, same ids). Binding: the first authenticated frame with signing on,
        else the first ARM. Refused COMMAND_LONGs get COMMAND_ACK DENIED (to the sender)."""
        msg = rx.msg
        who = (self._source, rx.sysid, rx.compid)
        if not self.accepts_id(rx.sysid, rx.compid):
            self.link.foreign_sender += 1
            return self._refuse(rx)
        if self.commander is None:
            arming = (
                isinstance(msg, codec.CommandLong)
                and msg.command == codec.MAV_CMD_COMPONENT_ARM_DISARM
                and msg.params[0] == 1.0
            )
            if arming and not self.signing:
                self.commander = who
                self.link.commander_bindings += 1
            return True
        if who != self.commander:
            self.link.refused_commander += 1
            return self._refuse(rx)
        return True

    def _refuse(self, rx: codec.Received) -> bool:
        msg = rx.msg
        if isinstance(msg, codec.CommandLong):
            self.link.denied_commands += 1
            ack = codec.CommandAck(msg.command, codec.MAV_RESULT_DENIED, rx.sysid, rx.compid)
            self.direct.append(self.encoder.encode(ack))
        return False

    def _handle(self, rx: codec.Received, wall_s: float) -> None:
        msg = rx.msg
        cfg = self.config
        services = self.services
        if services is not None and services.on_public(rx):
            return  # read-only requests (parameters, mission lists): whoever asks
        if rx.signed and self.signing:
            self.last_authenticated = True
            if self.commander is None and self.accepts_id(rx.sysid, rx.compid):
                self.commander = (self._source, rx.sysid, rx.compid)
                self.link.commander_bindings += 1
        if not isinstance(msg, COMMAND_MESSAGES) and not (
            services is not None and services.commands(msg)
        ):
            return  # heartbeats and the rest: nothing to act on
        if not self._may_command(rx):
            return
        self._sender = (rx.sysid, rx.compid)
        if isinstance(msg, codec.SetActuatorControlTarget):  # every step's: read directly
            target: int | None = msg.target_system
            component = msg.target_component
        else:
            target = getattr(msg, "target_system", None)
            component = getattr(msg, "target_component", 0)
        if target is not None and (
            target not in (0, cfg.system_id) or component not in (0, cfg.component_id)
        ):
            self.link.wrong_target += 1
            return
        if isinstance(msg, codec.CommandLong):
            # a datagram the link duplicated: the very same frame (same sequence number)
            # is answered once, so that every ACK answers one distinct request
            if rx.frame in self._recent_commands:
                self.link.duplicate_commands += 1
                return
            self._recent_commands.append(rx.frame)
            self._command_long(msg)
        elif isinstance(msg, codec.SetActuatorControlTarget):
            self._actuator_target(msg)
        elif isinstance(msg, codec.HilActuatorControls):
            self._hil_actuators(msg)
        elif isinstance(msg, codec.SetAttitudeTarget):
            self._attitude_target_msg(msg)
        elif services is not None:
            services.on_message(rx)

    def _fresh(self, stamp_us: int) -> bool:
        """A setpoint older than the latest one taken never replaces it (reordering); one
        stamped later than the vehicle's own time answers no sample and is refused too.

        Realtime: stamps are ordered per sender. A sender whose first setpoint is stamped
        further ahead of the vehicle's time than ``max_setpoint_age_s`` stamps another clock
        (MAVSDK stamps its host's uptime): its setpoints are never compared with vehicle
        time; their age is their lag beyond the smallest lag seen from that sender."""
        cfg = self.config
        if cfg.timing == REALTIME:
            key = self._sender
            if stamp_us < self._stamps.get(key, -1):
                self.link.stale_commands += 1
                return False
            best = self._foreign_lag_us.get(key)
            ahead_us = stamp_us - self.time_us
            if best is None and key not in self._stamps and ahead_us > cfg.max_setpoint_age_s * 1e6:
                best = self._foreign_lag_us[key] = -ahead_us
            if best is not None:
                lag = self.time_us - stamp_us
                if lag < best:
                    self._foreign_lag_us[key] = best = lag
                if lag - best > cfg.max_setpoint_age_s * 1e6:
                    self.link.expired_commands += 1
                    return False
                return True
        if stamp_us < self._last_setpoint_us:
            self.link.stale_commands += 1
            return False
        if stamp_us > self.time_us:
            self.link.future_commands += 1
            return False
        if cfg.timing == REALTIME and self.time_us - stamp_us > cfg.max_setpoint_age_s * 1e6:
            self.link.expired_commands += 1  # answers a sample of long ago: not flown
            return False
        return True

    def _accept(self, stamp_us: int, *, ms_resolution: bool = False) -> None:
        self._last_setpoint_us = stamp_us
        self._stamps[self._sender] = stamp_us
        self.stats.commands += 1
        self._last_command_us = self.last_setpoint_taken_us = self.time_us
        if self.failsafe:
            self.failsafe = False
            self._say(codec.MAV_SEVERITY_NOTICE, "setpoints back: failsafe cleared")
        awaiting = self._awaiting_stamp_us
        if awaiting is None:
            return
        if (ms_resolution and stamp_us // 1000 == awaiting // 1000) or stamp_us == awaiting:
            self._answered = True

    def _reject(self) -> None:
        self.stats.commands_rejected += 1
        self.link.rejected_values += 1

    def _actuator_target(self, m: codec.SetActuatorControlTarget) -> None:
        ctl = m.controls
        lim = CONTROL_LIMIT
        if (
            m.group_mlx != 0
            or len(ctl) < 4
            or not (-lim <= ctl[0] <= lim and -lim <= ctl[1] <= lim and -lim <= ctl[2] <= lim)
            or not -lim <= ctl[3] <= lim
        ):
            self._reject()
            return
        if not self._fresh(m.time_usec):
            return
        fs = self.config.torque_full_scale_nm
        sat = False
        torque = []
        for i in range(3):
            c = m.controls[i]
            if c > 1.0 or c < -1.0:
                sat = True
                c = 1.0 if c > 1.0 else -1.0
            torque.append(c * fs[i])
        self._torque_cmd = (torque[0], torque[1], torque[2])
        self._use_motors = False
        self._rate_target = None
        self._attitude_target = None
        if sat:
            self.stats.torque_saturated_steps += 1
            self._report_saturation("torque command beyond full scale: clipped to +-1")
        self._accept(m.time_usec)

    def _hil_actuators(self, m: codec.HilActuatorControls) -> None:
        lim = CONTROL_LIMIT
        if len(m.controls) < 4 or not all(-lim <= v <= lim for v in m.controls[:4]):
            self._reject()
            return
        if not self._fresh(m.time_usec):
            return
        outputs = [min(1.0, max(0.0, c)) for c in m.controls[:4]]
        if any(o != c for o, c in zip(outputs, m.controls[:4], strict=True)):
            self.stats.motor_saturated_steps += 1
            self._report_saturation("motor output outside 0..1: clipped")
        elif any(o >= 1.0 or o <= 0.0 for o in outputs):
            self.stats.motor_saturated_steps += 1
            self._report_saturation("motor at its limit (0 or 1)")
        thrusts = thrusts_from_motor_outputs(self.params.airframe, tuple(outputs))
        self._motor_cmd_n = (thrusts[0], thrusts[1], thrusts[2], thrusts[3])
        self._use_motors = True
        self._rate_target = None
        self._attitude_target = None
        self._accept(m.time_usec)

    def _attitude_target_msg(self, m: codec.SetAttitudeTarget) -> None:
        r = BODY_RATE_LIMIT_RAD_S
        if not codec.finite(*m.q_frd2ned, m.thrust) or not all(
            -r <= w <= r for w in m.body_rate_frd_rad_s
        ):
            self._reject()
            return
        if not self._fresh(m.time_boot_ms * 1000):
            return
        mask = m.type_mask
        if mask & codec.ATTITUDE_TARGET_IGNORE_ATTITUDE:
            self._attitude_target = None
            self._rate_target = m.body_rate_frd_rad_s
        else:
            qn = math.sqrt(sum(v * v for v in m.q_frd2ned))
            if abs(qn - 1.0) > 1e-3:
                self._reject()
                return
            self._attitude_target = m.q_frd2ned
            self._rate_target = None
        if not mask & codec.ATTITUDE_TARGET_IGNORE_THRUST:
            thrust = min(1.0, max(0.0, m.thrust))
            fmax = self.params.airframe.motor_max_thrust_n
            self._thrust_n = thrust * 4.0 * fmax
        self._use_motors = True
        self._accept(m.time_boot_ms * 1000, ms_resolution=True)

    def _command_long(self, m: codec.CommandLong) -> None:
        result = codec.MAV_RESULT_UNSUPPORTED
        if m.command == codec.MAV_CMD_COMPONENT_ARM_DISARM:
            # param1 is 1 (arm) or 0 (disarm); anything else (NaN, 0.7) is refused
            arm = m.params[0] == 1.0
            if not arm and m.params[0] != 0.0:
                result = codec.MAV_RESULT_DENIED
            elif arm and not self.armed:
                self._arm()
                result = codec.MAV_RESULT_ACCEPTED
            elif not arm and self.armed:
                self.armed = False
                self._say(codec.MAV_SEVERITY_INFO, "disarmed")
                self._end_flight()
                result = codec.MAV_RESULT_ACCEPTED
            else:
                result = codec.MAV_RESULT_ACCEPTED
        elif m.command == codec.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(m.params[0], m.params[1])
        elif self.services is not None:
            result = self.services.command(m)
        to = self._sender if self.services is not None else (0, 0)  # ground stations: ACK by id
        self.outbox.append(self.encoder.encode(codec.CommandAck(m.command, result, *to)))

    def command(self, m: codec.CommandLong) -> None:
        """Handle a command (COMMAND_LONG, or a COMMAND_INT converted to it) and ACK it."""
        self._command_long(m)

    def set_stream_interval(self, msgid: int, interval_us: float) -> int:
        """SET_MESSAGE_INTERVAL's effect (0: default rate, < 0: off); a MAV_RESULT."""
        return self._set_interval(float(msgid), interval_us)

    def say(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT with the next datagram."""
        self._say(severity, text)

    def _end_flight(self) -> None:
        """After a disarm: the commander is released and the streams go back to the
        configured rates (a rate raised for one flight does not outlive it)."""
        self.release_commander()
        self.streams = {
            msgid: _Stream(round(1e6 / hz), self.time_us)
            for msgid, hz in self.config.rates_hz.items()
        }

    def stream_bytes_per_s(self, streams: dict[int, _Stream] | None = None) -> float:
        """What one copy of the configured streams costs, bytes/s (signed frame sizes)."""
        total = 0.0
        for msgid, st in (streams if streams is not None else self.streams).items():
            if st.interval_us > 0:
                total += _FRAME_BYTES.get(msgid, 80) * 1e6 / st.interval_us
        return total

    def _set_interval(self, msgid_f: float, interval_us_f: float) -> int:
        result = self._set_interval_checked(msgid_f, interval_us_f)
        if result == codec.MAV_RESULT_DENIED:
            self.link.denied_intervals += 1
        return result

    def _set_interval_checked(self, msgid_f: float, interval_us_f: float) -> int:
        if not codec.finite(msgid_f, interval_us_f) or not (
            0.0 <= msgid_f < 2**24 and -1e9 <= interval_us_f <= 1e9
        ):
            return codec.MAV_RESULT_DENIED
        msgid = int(msgid_f)
        if msgid not in DEFAULT_RATES_HZ:
            return codec.MAV_RESULT_UNSUPPORTED
        if self.armed and self.config.timing == LOCKSTEP and msgid == ATTITUDE_ID:
            return codec.MAV_RESULT_DENIED  # the lockstep period is fixed once flying
        if interval_us_f == 0.0:
            interval_us = round(1e6 / DEFAULT_RATES_HZ[msgid])
        elif interval_us_f < 0.0:
            interval_us = 0  # disabled
        else:
            interval_us = round(interval_us_f)
            control = msgid in (ATTITUDE_ID, HIGHRES_IMU_ID)
            if interval_us < (CONTROL_STREAM_FLOOR_US if control else OTHER_STREAM_FLOOR_US):
                return codec.MAV_RESULT_DENIED
        if interval_us == 0 and msgid == ATTITUDE_ID:
            return codec.MAV_RESULT_DENIED  # ATTITUDE is the loop's clock
        proposed = dict(self.streams)
        proposed[msgid] = _Stream(interval_us, self.time_us)
        if self.stream_bytes_per_s(proposed) > STREAM_BUDGET_B_S:
            return codec.MAV_RESULT_DENIED
        self.streams[msgid] = proposed[msgid]
        return codec.MAV_RESULT_ACCEPTED

    def _arm(self) -> None:
        self.armed = True
        self.arm_time_us = self.time_us
        self._last_command_us = self.time_us
        self._first_telemetry_pending = True
        for s in self.streams.values():
            s.next_due_us = self.time_us
        self._say(codec.MAV_SEVERITY_INFO, "armed")

    # ----------------------------------------------------------------------------------
    # Time

    def step_lockstep(self) -> list[bytes]:
        """Advance one control period (unless this is the first sample) and emit telemetry."""
        if not self.lockstep_ready:
            return []
        if self._first_telemetry_pending:
            self._first_telemetry_pending = False
        else:
            self._integrate(self.period_us)
            self.stats.lockstep_steps += 1
        self._answered = False
        out = self._emit_due()
        self._awaiting_stamp_us = self.time_us
        self._sample_sent_s = self._last_rx_s
        return out

    def on_timer(self, wall_s: float) -> list[bytes]:
        """Lockstep: send the latest sample again when it has gone unanswered for
        ``lockstep_resend_s`` (a datagram was lost); the adapter calls this on its timer."""
        if (
            self.config.timing != LOCKSTEP
            or not self.armed
            or self._answered
            or not self._sample_frames
        ):
            return []
        sent = self._sample_sent_s
        if sent is None:
            self._sample_sent_s = wall_s  # no time known for the step: start the clock now
            return []
        if wall_s - sent < self.config.lockstep_resend_s:
            return []
        self._sample_sent_s = wall_s
        self.link.telemetry_resends += 1
        return list(self._sample_frames)

    def advance_to(self, time_s: float) -> list[bytes]:
        """Realtime: integrate up to ``time_s`` (vehicle time) and emit what is due."""
        target_us = round(time_s * 1e6)
        if target_us > self.time_us:
            if self.armed:
                step_us = max(1, round(self.config.max_integration_step_s * 1e6))
                while target_us - self.time_us > step_us:  # a gap (a stall): bounded steps
                    self.link.gap_substeps += 1
                    self._check_failsafe(self.time_us + step_us)
                    self._integrate(step_us)
                self._check_failsafe(target_us)
                self._integrate(target_us - self.time_us)
            else:
                self.time_us = target_us
        out = self._emit_due()
        self._awaiting_stamp_us = self.time_us
        return out

    def idle_heartbeat(self) -> list[bytes]:
        """A heartbeat while time is frozen (lockstep before arming), on the adapter's timer."""
        return [self.encoder.encode(self._heartbeat())]

    def _check_failsafe(self, now_us: int) -> None:
        if self.failsafe:
            self.link.failsafe_seconds += (now_us - self.time_us) * 1e-6
        last = self._last_command_us if self._last_command_us is not None else self.arm_time_us
        if not self.failsafe and now_us - last > self.config.failsafe_timeout_s * 1e6:
            self.failsafe = True
            self.stats.failsafe_events += 1
            self._say(codec.MAV_SEVERITY_CRITICAL, "failsafe: setpoint lost, levelling")

    def _integrate(self, duration_us: int) -> None:
        if duration_us > INNER_LOOP_US and self._own_loop_flies():
            # the vehicle's own rate loop runs at its own rate, not at the telemetry rate
            n = -(-duration_us // INNER_LOOP_US)
            for k in range(n):
                self._integrate_once(duration_us * (k + 1) // n - duration_us * k // n)
            return
        self._integrate_once(duration_us)

    def _own_loop_flies(self) -> bool:
        return (
            self.failsafe
            or (self.services is not None and self.services.holding)
            or (
                self._use_motors
                and (self._rate_target is not None or self._attitude_target is not None)
            )
        )

    def _integrate_once(self, duration_us: int) -> None:
        t0 = (self.time_us - self.arm_time_us) * 1e-6
        u = self._plant_input(t0)
        self.state = integrate(self.state, u, self.params, t0, duration_us * 1e-6)
        self.time_us += duration_us

    def _plant_input(self, t_s: float) -> PlantInput:
        # (no disturbances: the zero vector the sum over none gives, without the call)
        disturbance = self.scenario.disturbance_at(t_s) if self._disturbed else (0.0, 0.0, 0.0)
        if self.failsafe or (self.services is not None and self.services.holding):
            # Level: roll and pitch to zero, hold yaw, through the motors.
            _, _, yaw = euler_zyx_from_quat(self.state.quat)
            rates = self._rates_for_attitude(quat_from_euler_zyx(0.0, 0.0, yaw))
            return self._motor_input(self._rate_loop(rates), self._hover_thrust_n, disturbance)
        if not self._use_motors:
            return _new(PlantInput, (self._torque_cmd, _hover_split(0.0), disturbance, False))
        if self._attitude_target is not None:
            rates = self._rates_for_attitude(self._attitude_target)
            return self._motor_input(self._rate_loop(rates), self._thrust_n, disturbance)
        if self._rate_target is not None:
            return self._motor_input(
                self._rate_loop(self._rate_target), self._thrust_n, disturbance
            )
        cmds = self._motor_cmd_n
        return _new(PlantInput, (ZERO3, cmds, disturbance, True))

    def _motor_input(self, torque: Vec3, thrust_n: float, disturbance: Vec3) -> PlantInput:
        mix = mix_with_limits(self.params.airframe, torque, thrust_n)
        if mix.saturated:
            self.stats.motor_saturated_steps += 1
            self._report_saturation("motor mix saturated")
        m = mix.motor_thrust_n
        return _new(PlantInput, (ZERO3, (m[0], m[1], m[2], m[3]), disturbance, True))

    def _rates_for_attitude(self, q_target: tuple[float, float, float, float]) -> Vec3:
        q = self.state.quat
        q_err = quat_multiply(quat_conjugate(q), q_target)  # body-frame error rotation
        rv = quat_to_rotation_vector(q_err)
        k = self.config.angle_loop_gain_1_s
        return (k[0] * rv[0], k[1] * rv[1], k[2] * rv[2])

    def _rate_loop(self, rate_target: Vec3) -> Vec3:
        """The vehicle's own rate loop: torque = I·bw·(ω_target − ω) (P, nominal inertia)."""
        inertia = self.params.airframe.inertia_diag()
        bw = self.config.rate_loop_bandwidth_rad_s
        w = self.state.rate_frd_rad_s
        return (
            inertia[0] * bw[0] * (rate_target[0] - w[0]),
            inertia[1] * bw[1] * (rate_target[1] - w[1]),
            inertia[2] * bw[2] * (rate_target[2] - w[2]),
        )

    # ----------------------------------------------------------------------------------
    # Outputs

    def _emit_due(self) -> list[bytes]:
        out = self.outbox
        self.outbox = []
        now = self.time_us
        reading = None
        # ATTITUDE first, then HIGHRES_IMU: the bridge runs its controller on the pair.
        for msgid in (
            HEARTBEAT_ID,
            SYSTEM_TIME_ID,
            ATTITUDE_ID,
            HIGHRES_IMU_ID,
            ATTITUDE_QUATERNION_ID,
            HIL_STATE_QUATERNION_ID,
        ):
            stream = self.streams.get(msgid)
            if stream is None or stream.interval_us <= 0 or now < stream.next_due_us:
                continue
            stream.next_due_us += stream.interval_us
            if stream.next_due_us <= now:  # fell behind: do not send a burst
                stream.next_due_us = now + stream.interval_us
            if msgid == HEARTBEAT_ID:
                out.append(self.encoder.encode(self._heartbeat()))
                if self.services is not None:
                    out.extend(self.services.with_heartbeat())
                continue
            if msgid == SYSTEM_TIME_ID:
                out.append(self.encoder.encode(codec.SystemTime(0, now // 1000)))
                continue
            if msgid == HIL_STATE_QUATERNION_ID:
                st = self.state
                truth = codec.HilStateQuaternion(now, st.quat, st.rate_frd_rad_s)
                out.append(self.encoder.encode(truth))
                continue
            if reading is None:
                reading = self.sensors.measure(self.state)
            if msgid == ATTITUDE_ID:
                w = reading.rate_frd_rad_s
                frame = self.encoder.encode_attitude(  # = encode(codec.Attitude(...))
                    now // 1000,
                    reading.roll_rad,
                    reading.pitch_rad,
                    wrap_pi(reading.yaw_rad),
                    w[0],
                    w[1],
                    w[2],
                )
                out.append(frame)
                self._sample_frames = [frame]
            elif msgid == HIGHRES_IMU_ID:
                g = self.params.airframe.gravity_m_s2
                st = self.state
                q = (st[0], st[1], st[2], st[3])  # = st.quat, without the property
                accel = quat_rotate(quat_conjugate(q), (0.0, 0.0, -g))
                # = encode(codec.HighresImu(now, accel, reading.rate_frd_rad_s))
                frame = self.encoder.encode_highres_imu(now, accel, reading.rate_frd_rad_s)
                out.append(frame)
                self._sample_frames.append(frame)
            else:
                out.append(
                    self.encoder.encode(
                        codec.AttitudeQuaternion(
                            now // 1000, reading.q_frd2ned, reading.rate_frd_rad_s
                        )
                    )
                )
        if self.outbox:  # (queued while emitting: rare)
            out.extend(self.outbox)
            self.outbox = []
        return out

    def _heartbeat(self) -> codec.Heartbeat:
        base = codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= codec.MAV_MODE_FLAG_SAFETY_ARMED
        status = codec.MAV_STATE_ACTIVE if self.armed else codec.MAV_STATE_STANDBY
        if self.failsafe:
            status = codec.MAV_STATE_CRITICAL
        mode = self.services.custom_mode if self.services is not None else 0
        return codec.Heartbeat(codec.MAV_TYPE_QUADROTOR, self.config.autopilot, base, mode, status)

    def _say(self, severity: int, text: str) -> None:
        self.stats.statustexts += 1
        self.outbox.append(self.encoder.encode(codec.Statustext(severity, text)))

    def _report_saturation(self, text: str) -> None:
        self.last_saturated = True
        interval_us = self.config.saturation_report_interval_s * 1e6
        if self.time_us - self._last_saturation_report_us >= interval_us:
            self._last_saturation_report_us = self.time_us
            self._say(codec.MAV_SEVERITY_WARNING, f"saturation: {text}")

    @property
    def hover_thrust_n(self) -> float:
        """The thrust that holds the vehicle's weight (N)."""
        return self._hover_thrust_n

    def torque_authority_nm(self) -> Vec3:
        return torque_authority_nm(self.params.airframe, self._hover_thrust_n)


def plant_params_for(scenario: Scenario, physics_rate_hz: float = 1000.0) -> PlantParams:
    """The plant of a scenario: the Solo airframe with the scenario's changes applied."""
    airframe = SOLO
    changes = scenario.plant
    if changes.layout is not None:
        airframe = replace(airframe, layout=FrameLayout(changes.layout))
    if changes.airframe_overrides:
        airframe = replace(airframe, **dict(changes.airframe_overrides))  # type: ignore[arg-type]
    kwargs: dict[str, object] = {}
    for name in ("propeller_gyroscopic", "aero_friction", "motor_lag"):
        value = getattr(changes, name)
        if value is not None:
            kwargs[name] = value
    return PlantParams(
        airframe=airframe,
        payload_kg=changes.payload_kg,
        inertia_delta_kgm2=changes.inertia_delta_kgm2,
        physics_rate_hz=physics_rate_hz,
        **kwargs,  # type: ignore[arg-type]
    )


# Signed frame sizes of the streams (header 10 + payload + CRC 2 + signature 13), bytes.
_FRAME_BYTES: dict[int, int] = {
    HEARTBEAT_ID: 34,
    SYSTEM_TIME_ID: 37,
    ATTITUDE_ID: 53,
    ATTITUDE_QUATERNION_ID: 73,
    HIGHRES_IMU_ID: 88,
    HIL_STATE_QUATERNION_ID: 89,
}


def _hover_split(total_n: float) -> tuple[float, float, float, float]:
    f = total_n / 4.0
    return (f, f, f, f)
