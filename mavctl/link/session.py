"""The bridge's side of the MAVLink link, sans I/O: the protocol, not the control.

``LinkSession`` takes datagrams and times and returns *events*: the messages to send
(``Send``) and what the control loop has to do (``SampleReady``: a fresh sample to answer;
``SampleHeld``: a refused sample, answered with the last command; ``SampleRepeated``: the
latest sample again, answered with the same datagram; ``TelemetryResumed``: fresh
telemetry after a gap). It never touches sockets, clocks or controllers: ``now_s`` is the
adapter's monotonic clock (used for link timeouts and latency only); controller time is
the vehicle's own sample time. The control loop (``mavctl.run.control_loop``) answers the
events; ``mavctl.run.control_loop.BridgeSession`` puts the two together for the adapters.

Timers: ``next_timer()`` is when the session wants ``handle_timer(now)`` called next (its
time-outs are checked on a ``TIMER_S`` tick): heartbeats, retries, stale telemetry.

Sequence: wait for the vehicle's HEARTBEAT -> (``check_full_scale``: read the vehicle's
torque full scale, ``mavctl.link.contract``, and refuse a mismatch) -> request ATTITUDE and
HIGHRES_IMU at the control rate (MAV_CMD_SET_MESSAGE_INTERVAL, resent until acknowledged)
-> arm (MAV_CMD_COMPONENT_ARM_DISARM) -> fly: each ATTITUDE + HIGHRES_IMU pair with
matching timestamps is one ``SampleReady`` -> after the scenario's duration, disarm and
finish.

Realtime (``SessionConfig.realtime``): the vehicle's clock runs on without the bridge, so
the session also watches itself. A sample older than the stale time-out when the bridge
gets to it is dropped, never answered. When samples wait in the bridge's own queue or the
loop runs under the rate it asked for, the session is *behind*: it stops predicting, and
if that lasts it asks the vehicle for a lower rate (SET_MESSAGE_INTERVAL, read from its
ACK). Each step is an event of ``health`` (docs/link.md, "When the bridge falls behind").

The control step uses ATTITUDE's angles and HIGHRES_IMU's gyro (body rates) and
HIGHRES_IMU's ``time_usec`` as the sample time; with ``use_highres_imu=False`` it runs on
ATTITUDE alone (its rates, and ``time_boot_ms``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Final

from mavctl.errors import PeerError
from mavctl.frames import Vec3
from mavctl.link import codec, contract
from mavctl.link.predict import PredictorConfig

OUTPUTS = ("torque", "motors", "attitude-target")
ATTITUDE_ID: Final = codec.message_id(codec.Attitude)
HIGHRES_IMU_ID: Final = codec.message_id(codec.HighresImu)
# A sample may lead the latest one by the time that passed plus this much (realtime), or by
# this much / 100 periods (lockstep); further is refused (see BridgeSession._leaps_ahead).
MAX_SAMPLE_LEAD_S: Final = 0.5
COMMAND_ACK_ID: Final = codec.message_id(codec.CommandAck)
# Plausibility limits of received telemetry (float32 rounding allowed for): anything
# beyond is a corrupted or hostile value, rejected and counted, never given to the
# controller. Comparisons are written so that NaN fails them too.
ANGLE_LIMIT_RAD: Final = math.pi + 1e-3
PITCH_LIMIT_RAD: Final = 0.5 * math.pi + 1e-3
RATE_LIMIT_RAD_S: Final = contract.BODY_RATE_LIMIT_RAD_S

WAIT_HEARTBEAT: Final = "wait-heartbeat"
CHECKING: Final = "checking"  # reading the vehicle's wire contract (check_full_scale)
CONFIGURING: Final = "configuring"
ARMING: Final = "arming"
FLYING: Final = "flying"
DONE: Final = "done"
TIMER_S: Final = 0.05  # the tick on which the session's time-outs are checked (next_timer)


class SessionError(PeerError):
    """The vehicle refused something the bridge needs (e.g. the control rate)."""


@dataclass(frozen=True, slots=True)
class SessionConfig:
    output: str = "torque"
    control_rate_hz: float = contract.CONTROL_RATE_HZ
    duration_s: float = 5.0  # stop after this much scenario time
    system_id: int = 255
    component_id: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER... a companion computer
    target_system: int = 1
    target_component: int = 1
    stale_timeout_s: float = 0.25  # no fresh sample for this long: stop commanding
    request_retry_s: float = 0.2  # resend unacknowledged commands this often
    use_highres_imu: bool = True
    # the wire contract (mavctl.link.contract): must match the vehicle's
    torque_full_scale_nm: Vec3 = contract.TORQUE_FULL_SCALE_NM  # torque output
    rate_loop_bandwidth_rad_s: Vec3 = contract.RATE_LOOP_BANDWIDTH_RAD_S  # attitude-target
    # torque output: read the vehicle's full scale (its TQ_FS_* parameters) before
    # configuring, and refuse to fly on a mismatch (contract.FullScaleMismatch)
    check_full_scale: bool = False
    hover_thrust_n: float | None = None  # default: nominal mass x g
    # Predict the state at the time the command acts (mavctl.link.predict); None: off
    latency_compensation: PredictorConfig | None = None
    # attitude-target: the thrust field as the vehicle reads it (ArduCopter: a climb-rate
    # demand, 0.5 = hold); None: hover thrust over the motors' full thrust
    attitude_thrust: float | None = None
    disarm_at_end: bool = True  # False: the caller ends the flight (mavctl.run.autopilot)
    # Realtime only: falling behind (docs/link.md, "When the bridge falls behind")
    realtime: bool = False
    behind_wait_s: float = 0.02  # samples older than this on average when handled: behind
    max_answer_age_s: float = 0.05  # an older sample is dropped (late), not answered
    behind_rate_fraction: float = 0.8  # answered under this share of samples received: behind
    rate_window_s: float = 0.5  # vehicle time over which that share is counted
    recover_s: float = 1.0  # no sign of being behind for this long: caught up
    reduce_rate_after_s: float = 0.5  # behind this long (bridge time): ask for half the rate
    min_rate_hz: float = 100.0  # never ask for less than this

    def __post_init__(self) -> None:
        if self.output not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS}, not {self.output!r}")
        if not (0.0 < self.control_rate_hz <= 10_000.0):
            raise ValueError("control rate must be in (0, 10000] Hz")
        if self.duration_s <= 0.0:
            raise ValueError("duration must be positive")
        if not (0.0 < self.behind_wait_s <= self.stale_timeout_s):
            raise ValueError("behind_wait_s must be in (0, stale_timeout_s]")
        if not (0.0 < self.max_answer_age_s <= self.stale_timeout_s):
            raise ValueError("max_answer_age_s must be in (0, stale_timeout_s]")
        if not (0.0 < self.behind_rate_fraction <= 1.0):
            raise ValueError("behind_rate_fraction must be in (0, 1]")
        if self.rate_window_s <= 0.0 or self.recover_s <= 0.0 or self.reduce_rate_after_s <= 0:
            raise ValueError("rate window, recovery and rate-reduction times must be positive")
        if self.min_rate_hz <= 0.0:
            raise ValueError("min_rate_hz must be positive")


MAX_HEALTH_EVENTS = 200  # later events are counted, not kept


@dataclass(slots=True)
class LinkHealth:
    """How well the link and the bridge kept up (metrics.json ``health``; the flight judge
    reads it). Times are the bridge's clock (``now_s``)."""

    stale_s: float = 0.0  # no fresh sample for longer than the stale time-out, from then
    failsafe_s: float = 0.0  # the vehicle said it was in failsafe (its STATUSTEXT)
    behind_s: float = 0.0  # the bridge was behind (queued samples, rate under the asked)
    dropped_stale_samples: int = 0  # older than the stale time-out: dropped, not answered
    superseded_samples: int = 0  # a newer sample already waited behind: skipped
    dropped_late_samples: int = 0  # older than max_answer_age_s (not yet stale): dropped
    prediction_suspended_s: float = 0.0  # latency compensation off because behind
    requested_rate_hz: float = 0.0  # the rate the run asked for
    granted_rate_hz: float = 0.0  # the rate the vehicle last acknowledged
    max_queue_wait_s: float = 0.0  # longest a sample waited in the bridge's own queue
    events_dropped: int = 0  # events beyond MAX_HEALTH_EVENTS
    # {"t_s": seconds since the session started, "kind": ..., "detail": ...}
    events: list[dict[str, float | str]] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        return {
            "stale_s": self.stale_s,
            "failsafe_s": self.failsafe_s,
            "behind_s": self.behind_s,
            "dropped_stale_samples": self.dropped_stale_samples,
            "superseded_samples": self.superseded_samples,
            "dropped_late_samples": self.dropped_late_samples,
            "prediction_suspended_s": self.prediction_suspended_s,
            "requested_rate_hz": self.requested_rate_hz,
            "granted_rate_hz": self.granted_rate_hz,
            "max_queue_wait_s": self.max_queue_wait_s,
            "events_dropped": self.events_dropped,
            "events": [dict(e) for e in self.events],
        }


@dataclass(slots=True)
class SessionStats:
    samples: int = 0
    commands_sent: int = 0
    stale_events: int = 0
    stale_samples_skipped: int = 0  # duplicates or older than the last used sample
    missed_periods: int = 0  # gaps in vehicle time larger than 1.5 control periods
    rejected_values: int = 0  # non-finite or implausible fields (see *_LIMIT_*)
    future_samples: int = 0  # samples further ahead than can be true (``_leaps_ahead``)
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


# ---------------------------------------------------------------------------------------
# Events: what the session asks of the control loop and of the adapter, in order


@dataclass(slots=True)
class Send:
    """A message of the protocol to send (encoded by the caller, in the order of events,
    with the session's ``encoder``: the sequence numbers follow the order on the wire)."""

    message: codec.Message


@dataclass(slots=True, init=False)
class SampleReady:
    """A fresh, plausible sample: answer it with one command stamped ``stamp_us``."""

    stamp_us: int  # vehicle time of the sample
    time_s: float  # scenario time (since the first control step)
    attitude: codec.Attitude
    rates_frd_rad_s: Vec3
    now_s: float  # bridge time when handled
    arrival_s: float  # bridge time when the link delivered it (now_s minus our queue wait)
    predict: bool  # latency compensation allowed (off while the bridge is behind)

    def __init__(
        self,
        stamp_us: int,
        time_s: float,
        attitude: codec.Attitude,
        rates_frd_rad_s: Vec3,
        now_s: float,
        arrival_s: float,
        predict: bool,
    ) -> None:
        self.stamp_us = stamp_us
        self.time_s = time_s
        self.attitude = attitude
        self.rates_frd_rad_s = rates_frd_rad_s
        self.now_s = now_s
        self.arrival_s = arrival_s
        self.predict = predict


@dataclass(slots=True, init=False)
class SampleHeld:
    """A sample whose values were refused: answer with the last command, stamped
    ``stamp_us``, so that lockstep never stalls on it; the controller never sees it."""

    stamp_us: int
    time_s: float

    def __init__(self, stamp_us: int, time_s: float) -> None:
        self.stamp_us = stamp_us
        self.time_s = time_s


@dataclass(slots=True)
class SampleRepeated:
    """The vehicle sent the latest sample again (lockstep: our answer was lost): send the
    same answer again."""


@dataclass(slots=True)
class TelemetryResumed:
    """Fresh telemetry after a gap longer than the stale time-out: the control loop
    restarts its sample-to-sample history (``Controller.resume``) before the next
    sample."""

    gap_s: float


LinkEvent = Send | SampleReady | SampleHeld | SampleRepeated | TelemetryResumed
_REPEATED: Final = SampleRepeated()


class LinkSession:
    """The MAVLink protocol of the bridge: handshake, pairing, stale telemetry, falling
    behind; events out (see the module's docstring)."""

    def __init__(self, config: SessionConfig) -> None:
        self.config = config
        self.encoder = codec.Encoder(config.system_id, config.component_id)
        self.decoder = codec.Decoder()
        self.state = WAIT_HEARTBEAT
        self.stats = SessionStats()
        self.vehicle_armed = False
        self.stale = False
        self.error: str | None = None
        # the failure behind ``error`` as an exception the adapters raise (None: theirs)
        self.failure: PeerError | None = None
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
        self._timer_at = TIMER_S  # when handle_timer is due next (bridge time)
        self._answered = False  # the latest sample has an answer (resent if it comes again)
        self._rejected_att_ms: int | None = None  # ATTITUDE refused; its IMU pair is held
        # Configuration rounds: an ACK does not say which message interval it is for, so a
        # round in which a request had to be resent is ambiguous and is repeated.
        self._config_round_clean = True
        self._recent_ack_seqs: deque[int] = deque(maxlen=8)  # sequence numbers of recent ACKs
        self._queued_s = 0.0  # the queue wait of the datagram being handled
        self._newer_queued = False  # another datagram waits behind it
        self._stale_timeout_us = config.stale_timeout_s * 1e6
        self._predicting = config.latency_compensation is not None
        # the vehicle's torque full scale as it states it (check_full_scale), per axis
        self._stated_full_scale: list[float | None] = [None, None, None]
        self._param_requests: dict[str, tuple[codec.ParamRequestRead, float]] = {}
        self._param_rounds = 0  # rounds of parameter reads resent without every answer
        self._health = LinkHealth(
            requested_rate_hz=config.control_rate_hz, granted_rate_hz=config.control_rate_hz
        )
        self._now_s = 0.0  # the latest bridge time seen
        self._start_s: float | None = None  # bridge time of start(): health events from it
        # the vehicle's own count of its failsafe time, when the adapter has it
        self.vehicle_failsafe_s: float | None = None
        self._stale_since_s: float | None = None
        self._failsafe_since_s: float | None = None
        # realtime: the clock offset floor (smallest arrival - stamp), as the predictor's
        self._floor_s: float | None = None
        self._floor_now_s = 0.0
        self._wait_mean_s = 0.0  # exponential mean of the queue wait of recent samples
        self._behind_since_s: float | None = None
        self._behind_sign_s: float | None = None  # last time a sign of being behind showed
        self._suspended_since_s: float | None = None
        self._dropping = False  # inside a run of dropped samples (one event per run)
        self._window_start_us: int | None = None
        self._window_samples = 0  # answered in the window
        self._window_skipped = 0  # skipped by the bridge itself (superseded, late, stale)
        self._rate_request: float | None = None  # asked for, not yet acknowledged (Hz)
        self._rate_acks = 0
        self._rate_refused = False
        self._last_rate_change_s: float | None = None

    # ----------------------------------------------------------------------------------

    @property
    def done(self) -> bool:
        return self.state == DONE

    @property
    def first_sample_us(self) -> int | None:
        """Vehicle time of the first control step (scenario time 0), once flying."""
        return self._t0_us

    @property
    def last_sample_us(self) -> int | None:
        """Vehicle time of the newest sample taken (None before the first)."""
        return self._last_sample_us

    @property
    def health(self) -> LinkHealth:
        """The health record so far (open intervals counted up to the latest time seen)."""
        h = self._health
        now = self._now_s
        out = LinkHealth(
            stale_s=h.stale_s,
            failsafe_s=h.failsafe_s,
            behind_s=h.behind_s,
            dropped_stale_samples=h.dropped_stale_samples,
            superseded_samples=h.superseded_samples,
            dropped_late_samples=h.dropped_late_samples,
            prediction_suspended_s=h.prediction_suspended_s,
            requested_rate_hz=h.requested_rate_hz,
            granted_rate_hz=h.granted_rate_hz,
            max_queue_wait_s=h.max_queue_wait_s,
            events_dropped=h.events_dropped,
            events=list(h.events),
        )
        if self._stale_since_s is not None:
            out.stale_s += max(0.0, now - self._stale_since_s)
        if self._failsafe_since_s is not None:
            out.failsafe_s += max(0.0, now - self._failsafe_since_s)
        if self.vehicle_failsafe_s is not None and self.vehicle_failsafe_s > out.failsafe_s:
            out.failsafe_s = self.vehicle_failsafe_s
        if self._behind_since_s is not None:
            out.behind_s += max(0.0, now - self._behind_since_s)
        if self._suspended_since_s is not None:
            out.prediction_suspended_s += max(0.0, now - self._suspended_since_s)
        return out

    @property
    def health_events(self) -> list[dict[str, float | str]]:
        """The health events so far (the list itself: read, do not change)."""
        return self._health.events

    def _health_event(self, kind: str, detail: str) -> None:
        h = self._health
        if len(h.events) >= MAX_HEALTH_EVENTS:
            h.events_dropped += 1
            return
        t = self._now_s - self._start_s if self._start_s is not None else self._now_s
        h.events.append({"t_s": t, "kind": kind, "detail": detail})

    def start(self, now_s: float) -> list[LinkEvent]:
        """The first message: our HEARTBEAT, so that the vehicle learns our address."""
        self._last_heartbeat_sent_s = now_s
        self._start_s = now_s
        self._now_s = now_s
        self._timer_at = now_s + TIMER_S
        return [Send(self._heartbeat())]

    def next_timer(self) -> float:
        """The bridge time at which ``handle_timer`` is due next."""
        return self._timer_at

    def handle_timer(self, now_s: float) -> list[LinkEvent]:
        """The timed work: heartbeats, retries, the stale-telemetry check."""
        out: list[LinkEvent] = []
        self._timer_at = now_s + TIMER_S
        if now_s > self._now_s:
            self._now_s = now_s
        if self._last_heartbeat_sent_s is None or now_s - self._last_heartbeat_sent_s >= 1.0:
            self._last_heartbeat_sent_s = now_s
            out.append(Send(self._heartbeat()))
        for cmd, (msg, sent) in list(self._pending.items()):
            if now_s - sent >= self.config.request_retry_s:
                self._pending[cmd] = (msg, now_s)
                if cmd < 0:
                    self._config_round_clean = False
                out.append(Send(msg))
        resend = [
            (name, req)
            for name, (req, sent) in self._param_requests.items()
            if now_s - sent >= self.config.request_retry_s
        ]
        if resend:
            self._param_rounds += 1
            if self._param_rounds > contract.FULL_SCALE_READS:
                self._contract_unanswered()
                return out
            for name, req in resend:
                self._param_requests[name] = (req, now_s)
                out.append(Send(req))
        if (
            self.state == FLYING
            and not self.stale
            and self._last_fresh_s is not None
            and now_s - self._last_fresh_s > self.config.stale_timeout_s
        ):
            self.stale = True
            self.stats.stale_events += 1
            self._stale_since_s = self._last_fresh_s + self.config.stale_timeout_s
            self._health_event("stale", f"no fresh sample for {self.config.stale_timeout_s:g} s")
            self._event(
                f"telemetry stale for {now_s - self._last_fresh_s:.3f} s "
                f"(timeout {self.config.stale_timeout_s:g} s): commanding stopped"
            )
        if self.state == FLYING and self.config.realtime:
            self._check_recovered(now_s)
        return out

    def on_datagram(
        self, data: bytes, now_s: float, queued_s: float = 0.0, newer_queued: bool = False
    ) -> list[LinkEvent]:
        """Handle one datagram. ``queued_s``: how long it waited in the bridge's own receive
        queue before ``now_s``; ``newer_queued``: another datagram waits behind it (the
        adapter's measures; 0 and False when it cannot tell)."""
        out: list[LinkEvent] = []
        if now_s > self._now_s:
            self._now_s = now_s
        self._queued_s = queued_s if queued_s > 0.0 else 0.0
        self._newer_queued = newer_queued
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
            self._handle(rx.msg, now_s, out)
        return out

    def _event(self, text: str) -> None:
        self.stats.events.append(text)

    # ----------------------------------------------------------------------------------

    def _send_command(self, command: int, params: tuple[float, ...], now_s: float) -> Send:
        p = (tuple(params) + (0.0,) * 7)[:7]
        msg = codec.CommandLong(
            command,
            (p[0], p[1], p[2], p[3], p[4], p[5], p[6]),
            self.config.target_system,
            self.config.target_component,
        )
        key = command if command != codec.MAV_CMD_SET_MESSAGE_INTERVAL else -int(params[0])
        self._pending[key] = (msg, now_s)
        return Send(msg)

    def _configure(self, now_s: float, out: list[LinkEvent]) -> None:
        self.state = CONFIGURING
        for mid in self._intervals_needed:
            out.append(
                self._send_command(
                    codec.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), self._interval_us), now_s
                )
            )

    def _handle(self, msg: codec.Message, now_s: float, out: list[LinkEvent]) -> None:
        # the two messages of every sample first
        if isinstance(msg, codec.Attitude):
            if self.state != FLYING:
                return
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
                    self._hold(msg.time_boot_ms * 1000, now_s, out)
                    return
                self._rejected_att_ms = msg.time_boot_ms
                return
            self._rejected_att_ms = None
            self._last_att = msg
            if not self.config.use_highres_imu:
                rates = (msg.rollspeed_rad_s, msg.pitchspeed_rad_s, msg.yawspeed_rad_s)
                self._sample(msg.time_boot_ms * 1000, msg, rates, now_s, out)
            return
        if isinstance(msg, codec.HighresImu):
            if self.state != FLYING or not self.config.use_highres_imu:
                return
            if self._rejected_att_ms == msg.time_usec // 1000:
                self._hold(msg.time_usec, now_s, out)  # its ATTITUDE was refused
                return
            att = self._last_att
            if att is None or att.time_boot_ms != msg.time_usec // 1000:
                self.stats.unpaired_samples += 1
                return
            r = RATE_LIMIT_RAD_S
            gx, gy, gz = msg.gyro_frd_rad_s
            if not (-r <= gx <= r and -r <= gy <= r and -r <= gz <= r):
                self.stats.rejected_values += 1
                self._hold(msg.time_usec, now_s, out)
                return
            self._sample(msg.time_usec, att, msg.gyro_frd_rad_s, now_s, out)
            return
        if isinstance(msg, codec.Heartbeat):
            self.vehicle_armed = msg.armed
            if self.state == WAIT_HEARTBEAT:
                if self.config.check_full_scale and self.config.output == "torque":
                    self._read_contract(now_s, out)
                else:
                    self._configure(now_s, out)
            return
        if isinstance(msg, codec.CommandAck):
            self._ack(msg, now_s, out)
            return
        if isinstance(msg, codec.Statustext):
            self.stats.statustexts.append(msg.text)
            self._vehicle_text(msg.text)
            return
        if isinstance(msg, codec.ParamValue) and self.state == CHECKING:
            self._contract_value(msg, now_s, out)

    def _ack(self, ack: codec.CommandAck, now_s: float, out: list[LinkEvent]) -> None:
        name = f"{ack.command}:{ack.result}"
        self.stats.acks[name] = self.stats.acks.get(name, 0) + 1
        if ack.command == codec.MAV_CMD_SET_MESSAGE_INTERVAL:
            if self.state == FLYING and self._rate_request is not None:
                self._rate_ack(ack)
                return
            if self.state != CONFIGURING:
                return
            if ack.result != codec.MAV_RESULT_ACCEPTED:
                self.error = f"the vehicle refused the message interval (result {ack.result})"
                self.state = DONE
                return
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
                    self._configure(now_s, out)
                    return
                self.state = ARMING
                out.append(self._send_command(codec.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), now_s))
            return
        if ack.command == codec.MAV_CMD_COMPONENT_ARM_DISARM:
            self._pending.pop(codec.MAV_CMD_COMPONENT_ARM_DISARM, None)
            if self.state == ARMING:
                if ack.result != codec.MAV_RESULT_ACCEPTED:
                    self.error = f"the vehicle refused to arm (result {ack.result})"
                    self.state = DONE
                    return
                self.state = FLYING
                self._last_fresh_s = now_s

    # ----------------------------------------------------------------------------------
    # The wire contract (mavctl.link.contract): the vehicle states its torque full scale

    def _read_contract(self, now_s: float, out: list[LinkEvent]) -> None:
        self.state = CHECKING
        cfg = self.config
        for name in contract.FULL_SCALE_PARAMS:
            req = codec.ParamRequestRead(name, -1, cfg.target_system, cfg.target_component)
            self._param_requests[name] = (req, now_s)
            out.append(Send(req))

    def _contract_unanswered(self) -> None:
        missing = ", ".join(sorted(self._param_requests))
        self._param_requests.clear()
        self.failure = contract.FullScaleMismatch(
            f"the vehicle does not state its torque full scale ({missing} unanswered after "
            f"{contract.FULL_SCALE_READS + 1} reads): it cannot be checked, so the bridge "
            "does not fly the torque output on it"
        )
        self.error = str(self.failure)
        self.state = DONE

    def _contract_value(self, msg: codec.ParamValue, now_s: float, out: list[LinkEvent]) -> None:
        name = msg.param_id
        if name not in contract.FULL_SCALE_PARAMS:
            return
        self._param_requests.pop(name, None)
        self._stated_full_scale[contract.FULL_SCALE_PARAMS.index(name)] = msg.value
        a, b, c = self._stated_full_scale
        if a is None or b is None or c is None:
            return
        mismatch = contract.full_scale_mismatch((a, b, c), self.config.torque_full_scale_nm)
        if mismatch is not None:
            self.failure = mismatch
            self.error = str(mismatch)
            self.state = DONE
            return
        self._event(f"the vehicle's torque full scale {a:g}, {b:g}, {c:g} N·m: as the bridge's")
        self._configure(now_s, out)

    # ----------------------------------------------------------------------------------
    # Samples

    def _sample(
        self, stamp_us: int, att: codec.Attitude, rates: Vec3, now_s: float, out: list[LinkEvent]
    ) -> None:
        last = self._last_sample_us
        if last is not None and stamp_us <= last:
            self.stats.stale_samples_skipped += 1  # duplicate or out of order: never go back
            if stamp_us == last and self._answered:
                # The vehicle sent the latest sample again (lockstep: our answer was lost).
                self.stats.commands_resent += 1
                out.append(_REPEATED)
            return
        if last is not None and self._leaps_ahead(stamp_us, last, now_s):
            return
        if self.config.realtime:
            if self._too_old(stamp_us, now_s):
                return  # dropped: answering it would fly the vehicle on the past
            if self._newer_queued:
                # a newer sample waits behind this one: answer that one instead
                self._health.superseded_samples += 1
                self._window_skipped += 1
                return
        if last is not None and stamp_us - last > 1.5 * self._interval_us:
            self.stats.missed_periods += round((stamp_us - last) / self._interval_us) - 1
            if self.stale or stamp_us - last > self._stale_timeout_us:
                self._resume_after(stamp_us - last, out)
        self._last_sample_us = stamp_us
        t0 = self._t0_us
        if t0 is None:
            t0 = self._t0_us = stamp_us
        self._last_fresh_s = now_s
        self.stale = False
        t = (stamp_us - t0) * 1e-6
        out.append(
            SampleReady(
                stamp_us,
                t,
                att,
                rates,
                now_s,
                now_s - self._queued_s,
                self._behind_since_s is None,
            )
        )
        self._answered = True
        self.stats.samples += 1
        self.stats.commands_sent += 1
        if self.config.realtime:
            self._watch_rate(stamp_us, now_s, out)
        if t >= self.config.duration_s:
            self._finish(out, now_s)

    def _finish(self, out: list[LinkEvent], now_s: float) -> None:
        if self.config.disarm_at_end:
            out.append(self._send_command(codec.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,), now_s))
        self._pending.clear()
        self.state = DONE

    def _hold(self, stamp_us: int, now_s: float, out: list[LinkEvent]) -> None:
        """A sample whose values were refused: ``SampleHeld`` (the last torque, stamped
        with this sample's time), so that lockstep never stalls on it; the controller never
        sees the sample. The run still ends at its duration."""
        last = self._last_sample_us
        if last is not None and (stamp_us <= last or self._leaps_ahead(stamp_us, last, now_s)):
            return
        self._last_sample_us = stamp_us
        t0 = self._t0_us
        if t0 is None:
            t0 = self._t0_us = stamp_us
        self._last_fresh_s = now_s
        t = (stamp_us - t0) * 1e-6
        out.append(SampleHeld(stamp_us, t))
        self._answered = True
        self.stats.commands_held += 1
        self.stats.commands_sent += 1
        if t >= self.config.duration_s:
            self._finish(out, now_s)

    def _resume_after(self, gap_us: int, out: list[LinkEvent]) -> None:
        """Fresh telemetry after a gap longer than the stale timeout: the control loop
        restarts its controller's sample-to-sample history before using it."""
        gap_s = gap_us * 1e-6
        out.append(TelemetryResumed(gap_s))
        self.stats.resumes += 1
        self.stats.longest_gap_s = max(self.stats.longest_gap_s, gap_s)
        if not self.stale:  # the timer did not see it (no timer ran during the gap)
            self.stats.stale_events += 1
        self.stale = False
        if self._stale_since_s is not None:
            self._health.stale_s += max(0.0, self._now_s - self._stale_since_s)
            self._stale_since_s = None
        self._window_start_us = None  # the gap is no measure of the loop's rate
        self._event(f"telemetry back after a {gap_s:.3f} s gap: control resumed")
        self._health_event("telemetry-back", f"after a {gap_s:.3f} s gap in vehicle time")

    # ----------------------------------------------------------------------------------
    # Realtime: stale samples, falling behind, lower rates (docs/link.md)

    def _leaps_ahead(self, stamp_us: int, last_us: int, now_s: float) -> bool:
        """A sample further ahead of the latest one than can be true is forged or corrupt:
        realtime, more than the time that passed here since that one plus
        ``MAX_SAMPLE_LEAD_S``; lockstep (one period per answer), more than
        ``MAX_SAMPLE_LEAD_S`` or 100 periods. Refused and counted (``future_samples``):
        taken, it would end the scenario early and make every genuine sample look old."""
        lead_us = max(MAX_SAMPLE_LEAD_S * 1e6, 100 * self._interval_us)
        if self.config.realtime and self._last_fresh_s is not None:
            lead_us = MAX_SAMPLE_LEAD_S * 1e6 + 1.01e6 * max(0.0, now_s - self._last_fresh_s)
        if stamp_us - last_us <= lead_us:
            return False
        self.stats.future_samples += 1
        return True

    def _too_old(self, stamp_us: int, now_s: float) -> bool:
        """Track the clock-offset floor and the queue wait; True (counted) when the sample
        is older than the stale time-out: its link age plus its wait in our queue."""
        queued = self._queued_s
        arrival = now_s - queued
        offset = arrival - stamp_us * 1e-6
        floor = self._floor_s
        if floor is None:
            floor = offset
        else:
            floor += 1e-4 * (arrival - self._floor_now_s)  # clocks may drift apart
            if offset < floor:
                floor = offset
        self._floor_s = floor
        self._floor_now_s = arrival
        h = self._health
        if queued > h.max_queue_wait_s:
            h.max_queue_wait_s = queued
        age = offset - floor + queued
        # the mean age, the link's part and ours: without the adapter's queue measure
        # (queued = 0) a backlog still shows here, as age over the link's best delivery
        self._wait_mean_s += (age - self._wait_mean_s) / 32.0
        if self._wait_mean_s > self.config.behind_wait_s:
            self._behind_sign(
                now_s,
                f"samples {self._wait_mean_s * 1e3:.1f} ms old on average when handled "
                f"({queued * 1e3:.1f} ms of it in the bridge's queue)",
            )
        cfg = self.config
        if age <= cfg.max_answer_age_s:
            self._dropping = False
            return False
        self._window_skipped += 1
        if age <= cfg.stale_timeout_s:
            # late, not yet stale: a command on it would act on a state long gone
            h.dropped_late_samples += 1
            self._behind_sign(now_s, f"samples {age * 1e3:.1f} ms old when handled")
            return True
        h.dropped_stale_samples += 1
        if not self._dropping:
            self._dropping = True
            self._health_event(
                "dropped-stale",
                f"samples {age:.3f} s old (stale time-out "
                f"{self.config.stale_timeout_s:g} s): dropped, not answered",
            )
        self._behind_sign(now_s, "samples older than the stale time-out")
        return True

    def _behind_sign(self, now_s: float, why: str) -> None:
        self._behind_sign_s = now_s
        if self._behind_since_s is not None:
            return
        self._behind_since_s = now_s
        self._health_event("behind", why)
        self._event(f"bridge behind: {why}")
        if self._predicting and self._suspended_since_s is None:
            self._suspended_since_s = now_s
            self._health_event("prediction-suspended", "latency compensation off while behind")

    def _check_recovered(self, now_s: float) -> None:
        since = self._behind_since_s
        sign = self._behind_sign_s
        if since is None or sign is None or now_s - sign < self.config.recover_s:
            return
        h = self._health
        h.behind_s += now_s - since
        self._behind_since_s = None
        self._health_event("caught-up", f"no sign of falling behind for {now_s - sign:.3f} s")
        self._event("bridge caught up")
        if self._suspended_since_s is not None:
            h.prediction_suspended_s += now_s - self._suspended_since_s
            self._suspended_since_s = None
            self._health_event("prediction-resumed", "latency compensation on again")

    def _watch_rate(self, stamp_us: int, now_s: float, out: list[LinkEvent]) -> None:
        """Count controlled samples per window of vehicle time; behind when under the
        rate granted; behind for long enough: ask for half the rate."""
        cfg = self.config
        start = self._window_start_us
        if start is None:
            self._window_start_us = stamp_us
            self._window_samples = 0
            self._window_skipped = 0
        else:
            self._window_samples += 1
            span_us = stamp_us - start
            if span_us >= cfg.rate_window_s * 1e6:
                # the loop's rate against what reached the bridge: samples the link lost or
                # reordered are the link's, the ones the bridge skipped are its own
                answered = self._window_samples
                got = answered + self._window_skipped
                if answered < cfg.behind_rate_fraction * got:
                    rate = answered / (span_us * 1e-6)
                    self._behind_sign(
                        now_s,
                        f"loop at {rate:.0f} Hz: {answered} of {got} samples received answered",
                    )
                self._window_start_us = stamp_us
                self._window_samples = 0
                self._window_skipped = 0
        self._check_recovered(now_s)
        since = self._behind_since_s
        if since is None or self._rate_request is not None or self._rate_refused:
            return
        ref = since if self._last_rate_change_s is None else max(since, self._last_rate_change_s)
        sign = self._behind_sign_s
        if sign is None or sign - ref < cfg.reduce_rate_after_s:
            return  # not behind for long enough, or only at the start (a stall's backlog)
        granted = self._health.granted_rate_hz
        lower = max(cfg.min_rate_hz, 0.5 * granted)
        if lower >= granted:
            return
        self._request_rate(lower, now_s, out)

    def _request_rate(self, rate_hz: float, now_s: float, out: list[LinkEvent]) -> None:
        self._rate_request = rate_hz
        self._rate_acks = 0
        self._last_rate_change_s = now_s
        interval_us = round(1e6 / rate_hz)
        self._health_event("rate-requested", f"{rate_hz:g} Hz (interval {interval_us} us)")
        self._event(f"bridge behind: asking the vehicle for {rate_hz:g} Hz")
        for mid in self._intervals_needed:
            out.append(
                self._send_command(
                    codec.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), interval_us), now_s
                )
            )

    def _rate_ack(self, ack: codec.CommandAck) -> None:
        rate = self._rate_request
        assert rate is not None
        keys = [k for k in self._pending if k < 0]
        if keys:
            del self._pending[keys[0]]
        if ack.result != codec.MAV_RESULT_ACCEPTED:
            for k in keys[1:]:
                del self._pending[k]
            self._rate_request = None
            self._rate_refused = True
            self._health_event("rate-refused", f"{rate:g} Hz: result {ack.result}")
            self._event(f"the vehicle refused {rate:g} Hz (result {ack.result})")
            return
        self._rate_acks += 1
        if self._rate_acks < len(self._intervals_needed):
            return
        self._rate_request = None
        self._interval_us = round(1e6 / rate)
        self._health.granted_rate_hz = rate
        self._window_start_us = None
        self._last_rate_change_s = self._now_s
        self._health_event("rate-granted", f"{rate:g} Hz")
        self._event(f"the vehicle streams at {rate:g} Hz now")

    def _vehicle_text(self, text: str) -> None:
        """The vehicle's own word on its failsafe (``sitl_plant`` and ArduPilot-like)."""
        low = text.lower()
        if "failsafe" not in low:
            return
        if "clear" in low or "back" in low:
            if self._failsafe_since_s is not None:
                self._health.failsafe_s += max(0.0, self._now_s - self._failsafe_since_s)
                self._failsafe_since_s = None
                self._health_event("failsafe-cleared", text)
        elif self._failsafe_since_s is None:
            self._failsafe_since_s = self._now_s
            self._health_event("failsafe", text)

    def _heartbeat(self) -> codec.Heartbeat:
        return codec.Heartbeat(
            codec.MAV_TYPE_ONBOARD_CONTROLLER,
            codec.MAV_AUTOPILOT_INVALID,
            0,
            0,
            codec.MAV_STATE_ACTIVE,
        )
