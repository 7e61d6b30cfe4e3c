"""The bridge's side of the link, sans I/O.

``BridgeSession`` takes datagrams and times, runs the controller on each fresh telemetry
sample, and returns the datagrams to send. It never touches sockets or clocks: ``now_s``
is the adapter's monotonic clock (used for link timeouts and latency only); controller
time is the vehicle's own sample time.

Sequence: wait for the vehicle's HEARTBEAT -> request ATTITUDE and HIGHRES_IMU at the
control rate (MAV_CMD_SET_MESSAGE_INTERVAL, resent until acknowledged) -> arm
(MAV_CMD_COMPONENT_ARM_DISARM) -> fly: on each ATTITUDE + HIGHRES_IMU pair with matching
timestamps, compute the torque and send one command stamped with that sample's time ->
after the scenario's duration, disarm and finish.

The control step uses ATTITUDE's angles and HIGHRES_IMU's gyro (body rates) and
HIGHRES_IMU's ``time_usec`` as the sample time; with ``use_highres_imu=False`` it runs on
ATTITUDE alone (its rates, and ``time_boot_ms``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from mavctl.airframe import (
    Airframe,
    mix_with_limits,
    motor_outputs_from_thrusts,
)
from mavctl.control.base import Command, Controller, Measurement, Reference
from mavctl.errors import PeerError
from mavctl.frames import Vec3
from mavctl.link import codec
from mavctl.link.predict import LatencyPredictor, PredictorConfig

OUTPUTS = ("torque", "motors", "attitude-target")
TraceRow = tuple[Vec3, Vec3, Vec3, tuple[bool, bool, bool]]
ATTITUDE_ID = codec.message_id(codec.Attitude)
HIGHRES_IMU_ID = codec.message_id(codec.HighresImu)
COMMAND_ACK_ID = codec.message_id(codec.CommandAck)
# Plausibility limits of received telemetry (float32 rounding allowed for): anything
# beyond is a corrupted or hostile value, rejected and counted, never given to the
# controller. Comparisons are written so that NaN fails them too.
ANGLE_LIMIT_RAD = math.pi + 1e-3
PITCH_LIMIT_RAD = 0.5 * math.pi + 1e-3
RATE_LIMIT_RAD_S = 1000.0  # 10x the fastest spin of a diverging run in the bundled scenarios

WAIT_HEARTBEAT = "wait-heartbeat"
CONFIGURING = "configuring"
ARMING = "arming"
FLYING = "flying"
DONE = "done"


class SessionError(PeerError):
    """The vehicle refused something the bridge needs (e.g. the control rate)."""


@dataclass(frozen=True, slots=True)
class SessionConfig:
    output: str = "torque"
    control_rate_hz: float = 1000.0
    duration_s: float = 5.0  # stop after this much scenario time
    system_id: int = 255
    component_id: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER... a companion computer
    target_system: int = 1
    target_component: int = 1
    stale_timeout_s: float = 0.25  # no fresh sample for this long: stop commanding
    request_retry_s: float = 0.2  # resend unacknowledged commands this often
    use_highres_imu: bool = True
    torque_full_scale_nm: Vec3 = (5.0, 5.0, 5.0)  # must match the vehicle's (torque output)
    rate_loop_bandwidth_rad_s: Vec3 = (40.0, 40.0, 20.0)  # the vehicle's (attitude-target)
    hover_thrust_n: float | None = None  # default: nominal mass x g
    # Predict the state at the time the command acts (mavctl.link.predict); None: off
    latency_compensation: PredictorConfig | None = None
    # attitude-target: the thrust field as the vehicle reads it (ArduCopter: a climb-rate
    # demand, 0.5 = hold); None: hover thrust over the motors' full thrust
    attitude_thrust: float | None = None
    disarm_at_end: bool = True  # False: the caller ends the flight (mavctl.autopilot)

    def __post_init__(self) -> None:
        if self.output not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS}, not {self.output!r}")
        if not (0.0 < self.control_rate_hz <= 10_000.0):
            raise ValueError("control rate must be in (0, 10000] Hz")
        if self.duration_s <= 0.0:
            raise ValueError("duration must be positive")


@dataclass(slots=True)
class Trace:
    """What the bridge saw and did, columnar (one entry per control step)."""

    time_s: list[float] = field(default_factory=list)  # scenario time of the sample
    angle_rad: list[Vec3] = field(default_factory=list)
    rate_rad_s: list[Vec3] = field(default_factory=list)
    ref_rad: list[Vec3] = field(default_factory=list)
    torque_nm: list[Vec3] = field(default_factory=list)
    sigma: list[Vec3] = field(default_factory=list)
    sigma_dot: list[Vec3] = field(default_factory=list)
    alpha: list[Vec3] = field(default_factory=list)
    saturated: list[tuple[bool, bool, bool]] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)


@dataclass(slots=True)
class SessionStats:
    samples: int = 0
    commands_sent: int = 0
    stale_events: int = 0
    stale_samples_skipped: int = 0  # duplicates or older than the last used sample
    missed_periods: int = 0  # gaps in vehicle time larger than 1.5 control periods
    rejected_values: int = 0  # non-finite or implausible fields (see *_LIMIT_*)
    foreign_sender: int = 0  # frames from another system or component than the vehicle's
    unpaired_samples: int = 0  # HIGHRES_IMU without the ATTITUDE of the same time
    commands_resent: int = 0  # the latest sample came again (lockstep resend): same answer
    commands_held: int = 0  # rejected sample answered with the last torque (never the controller)
    resumes: int = 0  # control restarted after stale telemetry
    duplicate_acks: int = 0  # the same COMMAND_ACK frame received again
    config_rounds: int = 0  # message-interval requests repeated after a lost datagram
    longest_gap_s: float = 0.0  # largest gap in sample time that ended in a resume
    events: list[str] = field(default_factory=list)  # link events, for the operator
    acks: dict[str, int] = field(default_factory=dict)
    statustexts: list[str] = field(default_factory=list)


class BridgeSession:
    def __init__(
        self,
        config: SessionConfig,
        controller: Controller,
        reference_at: Callable[[float], Vec3],
        airframe: Airframe,
        torque_limit_nm: Vec3,
        reference_rate_at: Callable[[float], Vec3] | None = None,
    ) -> None:
        self.config = config
        # The reference's own Euler-angle rate (trajectories); None for step references.
        self.reference_rate_at = reference_rate_at
        self.controller = controller
        # Optional: (sigma, sigma_dot, alpha, saturated) of the last update as 3-tuples, the
        # same numbers as ``controller.diagnostics`` (see _record).
        self._trace_row: Callable[[], TraceRow] | None = getattr(controller, "trace_row", None)
        self.reference_at = reference_at
        self.airframe = airframe
        self.torque_limit_nm = torque_limit_nm
        self.encoder = codec.Encoder(config.system_id, config.component_id)
        self.decoder = codec.Decoder()
        self.state = WAIT_HEARTBEAT
        self.stats = SessionStats()
        self.trace = Trace()
        self.vehicle_armed = False
        self.stale = False
        self.error: str | None = None
        self._interval_us = round(1e6 / config.control_rate_hz)
        self._pending: dict[int, tuple[codec.CommandLong, float]] = {}  # command -> last sent
        self._intervals_needed = [ATTITUDE_ID] + (
            [HIGHRES_IMU_ID] if config.use_highres_imu else []
        )
        self._last_att: codec.Attitude | None = None
        self._last_sample_us: int | None = None
        self._t0_us: int | None = None
        self._last_fresh_s: float | None = None
        self._last_heartbeat_sent_s: float | None = None
        self._last_command: bytes | None = None  # the answer to the latest sample
        self._last_torque: Command = Command((0.0, 0.0, 0.0))  # what a held answer repeats
        self._last_rates: Vec3 = (0.0, 0.0, 0.0)
        self._rejected_att_ms: int | None = None  # ATTITUDE refused; its IMU pair is held
        # Configuration rounds: an ACK does not say which message interval it is for, so a
        # round in which a request had to be resent is ambiguous and is repeated.
        self._config_round_clean = True
        self._recent_ack_seqs: deque[int] = deque(maxlen=8)  # sequence numbers of recent ACKs
        self._stale_timeout_us = config.stale_timeout_s * 1e6
        self._resume: Callable[[], None] = resume_hook(controller)
        lc = config.latency_compensation
        self.predictor = None if lc is None else LatencyPredictor(airframe.inertia_diag(), lc)
        hover = config.hover_thrust_n
        self._hover_thrust_n = (
            hover if hover is not None else airframe.mass_kg * airframe.gravity_m_s2
        )

    # ----------------------------------------------------------------------------------

    @property
    def done(self) -> bool:
        return self.state == DONE

    @property
    def first_sample_us(self) -> int | None:
        """Vehicle time of the first control step (scenario time 0), once flying."""
        return self._t0_us

    def start(self, now_s: float) -> list[bytes]:
        """The first datagrams: our HEARTBEAT, so that the vehicle learns our address."""
        self._last_heartbeat_sent_s = now_s
        return [self.encoder.encode(self._heartbeat())]

    def on_timer(self, now_s: float) -> list[bytes]:
        """Periodic work (call every ~50 ms): heartbeats, retries, stale-telemetry check."""
        out: list[bytes] = []
        if self._last_heartbeat_sent_s is None or now_s - self._last_heartbeat_sent_s >= 1.0:
            self._last_heartbeat_sent_s = now_s
            out.append(self.encoder.encode(self._heartbeat()))
        for cmd, (msg, sent) in list(self._pending.items()):
            if now_s - sent >= self.config.request_retry_s:
                self._pending[cmd] = (msg, now_s)
                if cmd < 0:
                    self._config_round_clean = False
                out.append(self.encoder.encode(msg))
        if (
            self.state == FLYING
            and not self.stale
            and self._last_fresh_s is not None
            and now_s - self._last_fresh_s > self.config.stale_timeout_s
        ):
            self.stale = True
            self.stats.stale_events += 1
            self._event(
                f"telemetry stale for {now_s - self._last_fresh_s:.3f} s "
                f"(timeout {self.config.stale_timeout_s:g} s): commanding stopped"
            )
        return out

    def on_datagram(self, data: bytes, now_s: float) -> list[bytes]:
        out: list[bytes] = []
        sysid = self.config.target_system
        compid = self.config.target_component
        for rx in self.decoder.feed(data):
            if rx.sysid != sysid or rx.compid != compid:
                self.stats.foreign_sender += 1
                continue
            if rx.msgid == COMMAND_ACK_ID:
                # the link may duplicate a datagram: the same ACK frame counts once
                if rx.seq in self._recent_ack_seqs:
                    self.stats.duplicate_acks += 1
                    continue
                self._recent_ack_seqs.append(rx.seq)
            out.extend(self._handle(rx.msg, now_s))
        return out

    def _event(self, text: str) -> None:
        self.stats.events.append(text)

    # ----------------------------------------------------------------------------------

    def _send_command(self, command: int, params: tuple[float, ...], now_s: float) -> bytes:
        p = (tuple(params) + (0.0,) * 7)[:7]
        msg = codec.CommandLong(
            command,
            (p[0], p[1], p[2], p[3], p[4], p[5], p[6]),
            self.config.target_system,
            self.config.target_component,
        )
        key = command if command != codec.MAV_CMD_SET_MESSAGE_INTERVAL else -int(params[0])
        self._pending[key] = (msg, now_s)
        return self.encoder.encode(msg)

    def _handle(self, msg: codec.Message, now_s: float) -> list[bytes]:
        if isinstance(msg, codec.Heartbeat):
            self.vehicle_armed = msg.armed
            if self.state == WAIT_HEARTBEAT:
                self.state = CONFIGURING
                return [
                    self._send_command(
                        codec.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), self._interval_us), now_s
                    )
                    for mid in self._intervals_needed
                ]
            return []
        if isinstance(msg, codec.CommandAck):
            return self._ack(msg, now_s)
        if isinstance(msg, codec.Statustext):
            self.stats.statustexts.append(msg.text)
            return []
        if self.state != FLYING:
            return []
        if isinstance(msg, codec.Attitude):
            a, r = ANGLE_LIMIT_RAD, RATE_LIMIT_RAD_S
            if not (
                -a <= msg.roll_rad <= a
                and -PITCH_LIMIT_RAD <= msg.pitch_rad <= PITCH_LIMIT_RAD
                and -a <= msg.yaw_rad <= a
                and -r <= msg.rollspeed_rad_s <= r
                and -r <= msg.pitchspeed_rad_s <= r
                and -r <= msg.yawspeed_rad_s <= r
            ):
                self.stats.rejected_values += 1
                if not self.config.use_highres_imu:
                    return self._hold(msg.time_boot_ms * 1000, now_s)
                self._rejected_att_ms = msg.time_boot_ms
                return []
            self._rejected_att_ms = None
            self._last_att = msg
            if not self.config.use_highres_imu:
                rates = (msg.rollspeed_rad_s, msg.pitchspeed_rad_s, msg.yawspeed_rad_s)
                return self._control(msg.time_boot_ms * 1000, msg, rates, now_s)
            return []
        if isinstance(msg, codec.HighresImu) and self.config.use_highres_imu:
            if self._rejected_att_ms == msg.time_usec // 1000:
                return self._hold(msg.time_usec, now_s)  # its ATTITUDE was refused
            att = self._last_att
            if att is None or att.time_boot_ms != msg.time_usec // 1000:
                self.stats.unpaired_samples += 1
                return []
            r = RATE_LIMIT_RAD_S
            gx, gy, gz = msg.gyro_frd_rad_s
            if not (-r <= gx <= r and -r <= gy <= r and -r <= gz <= r):
                self.stats.rejected_values += 1
                return self._hold(msg.time_usec, now_s)
            return self._control(msg.time_usec, att, msg.gyro_frd_rad_s, now_s)
        return []

    def _ack(self, ack: codec.CommandAck, now_s: float) -> list[bytes]:
        name = f"{ack.command}:{ack.result}"
        self.stats.acks[name] = self.stats.acks.get(name, 0) + 1
        if ack.command == codec.MAV_CMD_SET_MESSAGE_INTERVAL:
            if self.state != CONFIGURING:
                return []
            if ack.result != codec.MAV_RESULT_ACCEPTED:
                self.error = f"the vehicle refused the message interval (result {ack.result})"
                self.state = DONE
                return []
            # An ACK does not say which message it was for: acknowledge the oldest request.
            keys = [k for k in self._pending if k < 0]
            if keys:
                del self._pending[keys[0]]
            if not any(k < 0 for k in self._pending):
                if not self._config_round_clean:
                    # a request was resent in this round: its ACKs may have been paired with
                    # the wrong requests, so ask for every interval once more
                    self._config_round_clean = True
                    self.stats.config_rounds += 1
                    return [
                        self._send_command(
                            codec.MAV_CMD_SET_MESSAGE_INTERVAL,
                            (float(mid), self._interval_us),
                            now_s,
                        )
                        for mid in self._intervals_needed
                    ]
                self.state = ARMING
                return [self._send_command(codec.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), now_s)]
            return []
        if ack.command == codec.MAV_CMD_COMPONENT_ARM_DISARM:
            self._pending.pop(codec.MAV_CMD_COMPONENT_ARM_DISARM, None)
            if self.state == ARMING:
                if ack.result != codec.MAV_RESULT_ACCEPTED:
                    self.error = f"the vehicle refused to arm (result {ack.result})"
                    self.state = DONE
                    return []
                self.state = FLYING
                self._last_fresh_s = now_s
        return []

    def _control(
        self, stamp_us: int, att: codec.Attitude, rates: Vec3, now_s: float
    ) -> list[bytes]:
        last = self._last_sample_us
        if last is not None and stamp_us <= last:
            self.stats.stale_samples_skipped += 1  # duplicate or out of order: never go back
            if stamp_us == last and self._last_command is not None:
                # The vehicle sent the latest sample again (lockstep: our answer was lost).
                self.stats.commands_resent += 1
                return [self._last_command]
            return []
        if last is not None and stamp_us - last > 1.5 * self._interval_us:
            self.stats.missed_periods += round((stamp_us - last) / self._interval_us) - 1
            if self.stale or stamp_us - last > self._stale_timeout_us:
                self._resume_after(stamp_us - last)
        self._last_sample_us = stamp_us
        if self._t0_us is None:
            self._t0_us = stamp_us
        self._last_fresh_s = now_s
        self.stale = False
        t = (stamp_us - self._t0_us) * 1e-6
        meas = Measurement(t, att.roll_rad, att.pitch_rad, att.yaw_rad, rates)
        pred = self.predictor
        target = 0.0  # vehicle time at which the command acts (when predicting)
        if pred is None:
            t_ctrl = t
            used = meas
        else:
            pred.observe(now_s, stamp_us * 1e-6)
            target = pred.target_s(now_s)
            used = self._predicted(pred, stamp_us, meas, target)
            t_ctrl = used.time_s
        ref = self.reference_at(t_ctrl)
        rate_at = self.reference_rate_at
        reference = (
            Reference(ref[0], ref[1], ref[2])
            if rate_at is None
            else Reference(ref[0], ref[1], ref[2], rate_at(t_ctrl))
        )
        cmd = self.controller.update(t_ctrl, used, reference)
        if pred is not None:
            pred.commanded(target, cmd.torque_frd_nm)
        self.stats.samples += 1
        command = self._encode_command(stamp_us, cmd, rates)
        self._last_command = command
        self._last_torque = cmd
        self._last_rates = rates
        out = [command]
        self.stats.commands_sent += 1
        # the trace compares the measured sample with the reference at its own time
        self._record(t, meas, ref if t_ctrl == t else self.reference_at(t), cmd, now_s)
        if t >= self.config.duration_s:
            self._finish(out, now_s)
        return out

    def _finish(self, out: list[bytes], now_s: float) -> None:
        if self.config.disarm_at_end:
            out.append(self._send_command(codec.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,), now_s))
        self._pending.clear()
        self.state = DONE

    def _predicted(
        self, pred: LatencyPredictor, stamp_us: int, meas: Measurement, target_s: float
    ) -> Measurement:
        """The state predicted at ``target_s``, timed in scenario time."""
        angles, rates, horizon = pred.predict(
            stamp_us * 1e-6,
            (meas.roll_rad, meas.pitch_rad, meas.yaw_rad),
            meas.rate_frd_rad_s,
            target_s,
        )
        t_ctrl = meas.time_s + horizon
        return Measurement(t_ctrl, angles[0], angles[1], angles[2], rates)

    def _hold(self, stamp_us: int, now_s: float) -> list[bytes]:
        """Answer a sample whose values were refused: repeat the last torque, stamped with
        this sample's time, so that lockstep never stalls on it; the controller never
        sees the sample. The run still ends at its duration."""
        last = self._last_sample_us
        if last is not None and stamp_us <= last:
            return []
        self._last_sample_us = stamp_us
        if self._t0_us is None:
            self._t0_us = stamp_us
        self._last_fresh_s = now_s
        command = self._encode_command(stamp_us, self._last_torque, self._last_rates)
        self._last_command = command
        self.stats.commands_held += 1
        self.stats.commands_sent += 1
        out = [command]
        if (stamp_us - self._t0_us) * 1e-6 >= self.config.duration_s:
            self._finish(out, now_s)
        return out

    def _resume_after(self, gap_us: int) -> None:
        """Fresh telemetry after a gap longer than the stale timeout: restart the
        controller's sample-to-sample history (see ``resume_hook``) before using it."""
        self._resume()
        if self.predictor is not None:
            self.predictor.forget()
        gap_s = gap_us * 1e-6
        self.stats.resumes += 1
        self.stats.longest_gap_s = max(self.stats.longest_gap_s, gap_s)
        if not self.stale:  # the timer did not see it (no timer ran during the gap)
            self.stats.stale_events += 1
        self.stale = False
        self._event(f"telemetry back after a {gap_s:.3f} s gap: control resumed")

    def _encode_command(self, stamp_us: int, cmd: Command, rates: Vec3) -> bytes:
        tq = cmd.torque_frd_nm
        output = self.config.output
        cfg = self.config
        if output == "torque":
            fs = cfg.torque_full_scale_nm
            throttle = self._hover_thrust_n / (4.0 * self.airframe.motor_max_thrust_n)
            controls = (tq[0] / fs[0], tq[1] / fs[1], tq[2] / fs[2], throttle, 0.0, 0.0, 0.0, 0.0)
            # = encode(codec.SetActuatorControlTarget(stamp_us, controls, 0, ...))
            return self.encoder.encode_actuator_control_target(
                stamp_us, controls, 0, cfg.target_system, cfg.target_component
            )
        if output == "motors":
            mix = mix_with_limits(self.airframe, tq, self._hover_thrust_n)
            outputs = motor_outputs_from_thrusts(self.airframe, mix.motor_thrust_n)
            return self.encoder.encode(
                codec.HilActuatorControls(stamp_us, tuple(outputs) + (0.0,) * 12, 0, 0)
            )
        # attitude-target: invert the vehicle's P rate loop, tau = I bw (w_sp - w)
        inertia = self.airframe.inertia_diag()
        bw = cfg.rate_loop_bandwidth_rad_s
        w_sp = tuple(rates[i] + tq[i] / (inertia[i] * bw[i]) for i in range(3))
        thrust = cfg.attitude_thrust
        if thrust is None:
            thrust = self._hover_thrust_n / (4.0 * self.airframe.motor_max_thrust_n)
        return self.encoder.encode(
            codec.SetAttitudeTarget(
                stamp_us // 1000,
                (1.0, 0.0, 0.0, 0.0),
                (w_sp[0], w_sp[1], w_sp[2]),
                thrust,
                codec.ATTITUDE_TARGET_IGNORE_ATTITUDE,
                cfg.target_system,
                cfg.target_component,
            )
        )

    def _record(self, t: float, meas: Measurement, ref: Vec3, cmd: Command, now_s: float) -> None:
        tr = self.trace
        tr.time_s.append(t)
        tr.angle_rad.append((meas.roll_rad, meas.pitch_rad, meas.yaw_rad))
        tr.rate_rad_s.append(meas.rate_frd_rad_s)
        tr.ref_rad.append(ref)
        tr.torque_nm.append(cmd.torque_frd_nm)
        row = self._trace_row
        if row is not None:
            # The controller's own columns: the same numbers as its diagnostics record,
            # without building one per step (tests/test_fastpath.py holds them equal).
            sigma, sigma_dot, alpha, saturated = row()
        else:
            axes = self.controller.diagnostics.axes()
            sigma = (axes[0].sigma, axes[1].sigma, axes[2].sigma)
            sigma_dot = (axes[0].sigma_dot, axes[1].sigma_dot, axes[2].sigma_dot)
            alpha = (axes[0].alpha, axes[1].alpha, axes[2].alpha)
            saturated = (axes[0].saturated, axes[1].saturated, axes[2].saturated)
        tr.sigma.append(sigma)
        tr.sigma_dot.append(sigma_dot)
        tr.alpha.append(alpha)
        tr.saturated.append(saturated)
        tr.wall_s.append(now_s)

    def record_latency(self, latency_s: float) -> None:
        """The adapter's measure of telemetry received -> command sent, for the last step."""
        self.trace.latency_s.append(latency_s)

    def _heartbeat(self) -> codec.Heartbeat:
        return codec.Heartbeat(
            codec.MAV_TYPE_ONBOARD_CONTROLLER,
            codec.MAV_AUTOPILOT_INVALID,
            0,
            0,
            codec.MAV_STATE_ACTIVE,
        )


def resume_hook(controller: Controller) -> Callable[[], None]:
    """What to do with a controller's state when telemetry returns after a gap.

    The decision (docs/link.md, "Resuming after an outage"): keep what the controller has
    *learnt*, forget what it *differentiates or integrates over time*, so the first
    command after the gap is computed as if the gap had not happened:

    - a controller with its own ``resume()`` method: that method;
    - AQCSM (all variants): keep the control U and the adaptive gains α; restart the σ̇
      finite-difference history, so the first sample after the gap neither integrates
      U̇ over the whole gap (``integral``: U would jump by gap × α) nor adapts α over it.
      The first torque after the gap is the held U (``integral``);
    - PID: keep the rate integrators; restart the derivative filters and the input
      shaping from the measured attitude (as on the first sample of a flight);
    - anything else: ``reset()`` (a fresh start: no torque kick, nothing kept).
    """
    own = getattr(controller, "resume", None)
    if callable(own):
        return own  # type: ignore[no-any-return]
    from mavctl.control.aqcsm import AqcsmController
    from mavctl.control.pid import PidController

    if isinstance(controller, AqcsmController):
        aqcsm = controller

        def restart_aqcsm() -> None:
            aqcsm._sigma_prev = None
            aqcsm._t_prev = None

        return restart_aqcsm
    if isinstance(controller, PidController):
        pid = controller

        def restart_pid() -> None:
            pid._last_time_s = None
            for axis in pid._pids:
                axis.primed = False
                axis.derivative = 0.0

        return restart_pid
    return controller.reset
