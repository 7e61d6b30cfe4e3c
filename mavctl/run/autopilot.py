"""Flying a real autopilot: profiles chosen from the HEARTBEAT and their flight procedures.

The bridge session (``mavctl.link.session``) knows how to fly a controller on telemetry;
it does not know what a given autopilot needs around that: which stream rates its
scheduler can serve, when it will arm, which mode obeys external setpoints, how it takes
off, and how to leave it safely. A *profile* holds that knowledge; ``Procedure`` runs its
steps over a link (``mavctl.link.transport``) before and after the session flies:

- ``ardupilot`` (HEARTBEAT autopilot = ArduPilot): read its parameters; negotiate the
  stream rate (the requested rate, then the rates its scheduler loop ``SCHED_LOOP_RATE``
  divides evenly, until one is acknowledged; the controller then runs at the granted
  rate); set GUIDED_NOGPS (custom mode 20); arm, retrying while the pre-arm checks fail and
  printing the vehicle's reasons (bounded); take off with attitude-quaternion setpoints
  whose thrust is a climb-rate demand (0.5 = hold; ``GUID_OPTIONS`` bit 3: throttle) to the
  given height, and hand over; at the end, whatever the reason (done, Ctrl-C, an error),
  hand the vehicle to a holding mode (BRAKE, else LOITER, else ALT_HOLD) while a level
  attitude setpoint is streamed, so no rate setpoint is ever left to run out.
- ``px4`` (autopilot = PX4): stream the setpoints first, then OFFBOARD, then arm; the end
  hands over to HOLD (AUTO.LOITER). Not flown against a real PX4 here.
- ``plant`` (this project's ``sitl-plant``: generic autopilot, quadrotor) and ``generic``:
  the session's own sequence (stream rate, arm, fly, disarm); nothing before or after.

Every step is printed on stderr and kept in ``steps`` (the run's metrics and recording).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from mavctl.errors import LinkError, PeerError
from mavctl.frames import Vec3, quat_from_euler_zyx, wrap_pi
from mavctl.link import codec

PROFILES = ("auto", "ardupilot", "px4", "plant", "generic")
# ArduCopter custom modes
COPTER_STABILIZE = 0
COPTER_ALT_HOLD = 2
COPTER_LOITER = 5
COPTER_BRAKE = 17
COPTER_GUIDED_NOGPS = 20
COPTER_MODES = {
    0: "STABILIZE",
    2: "ALT_HOLD",
    4: "GUIDED",
    5: "LOITER",
    9: "LAND",
    17: "BRAKE",
    20: "GUIDED_NOGPS",
}
# PX4 custom mode: main mode in bits 16..23, sub mode in 24..31
PX4_OFFBOARD = 6 << 16
PX4_AUTO_LOITER = (4 << 16) | (3 << 24)
GUID_OPTIONS_THRUST_AS_THROTTLE = 8  # ArduCopter GUID_OPTIONS bit 3
IGNORE_BODY_RATES = (
    codec.ATTITUDE_TARGET_IGNORE_ROLL_RATE
    | codec.ATTITUDE_TARGET_IGNORE_PITCH_RATE
    | codec.ATTITUDE_TARGET_IGNORE_YAW_RATE
)
ARDUPILOT_PARAMS = (
    "SCHED_LOOP_RATE",
    "GUID_OPTIONS",
    "GUID_TIMEOUT",
    "WPNAV_SPEED_UP",
    "FRAME_CLASS",
    "FRAME_TYPE",
    "MOT_THST_HOVER",
    "ATC_RAT_RLL_P",
    "ATC_RAT_PIT_P",
    "ATC_RAT_YAW_P",
    "ATC_ACCEL_R_MAX",
    "ATC_ACCEL_P_MAX",
    "ATC_ACCEL_Y_MAX",
    "ATC_ANG_RLL_P",
    "ATC_ANG_PIT_P",
    "ATC_ANG_YAW_P",
    "ATC_RATE_FF_ENAB",
)
PX4_PARAMS = ("MPC_THR_HOVER",)  # hover thrust over full thrust: SET_ATTITUDE_TARGET.thrust
PX4_OFFBOARD_LEAD_S = 0.5  # setpoints streamed this long before OFFBOARD is asked for
HOLD_SETPOINT_HZ = 50.0
ROUND_TRIP_SAMPLES = 8  # the granted interval asked for again, to time the round trip


class ProcedureError(PeerError):
    """The vehicle did not do what a step of the flight procedure needs."""


class Interrupted(Exception):
    """The operator stopped the run (SIGINT/SIGTERM) during a procedure step."""


def profile_for(hb: codec.Heartbeat) -> str:
    """The profile of a vehicle from its HEARTBEAT."""
    if hb.autopilot == codec.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    if hb.autopilot == codec.MAV_AUTOPILOT_PX4:
        return "px4"
    if hb.autopilot == codec.MAV_AUTOPILOT_GENERIC and hb.type == codec.MAV_TYPE_QUADROTOR:
        return "plant"
    return "generic"


def candidate_rates_hz(requested_hz: float, loop_hz: float | None) -> list[float]:
    """The stream rates to ask for, fastest first: the requested one, then the rates the
    vehicle's scheduler loop divides evenly (an uneven rate arrives unevenly), or, when the
    loop rate is unknown, a fixed ladder."""
    if loop_hz and loop_hz > 0:
        ladder = [loop_hz / n for n in range(1, 41) if loop_hz / n >= 20.0]
    else:
        ladder = [500.0, 400.0, 250.0, 200.0, 100.0, 50.0]
    out = [requested_hz]
    out += [r for r in ladder if r < requested_hz - 1e-9]
    return out


@dataclass(frozen=True, slots=True)
class ProcedureConfig:
    profile: str = "auto"
    takeoff_height_m: float = 3.0  # hand over at this height above home (ardupilot, px4)
    climb_rate_m_s: float = 1.0
    heartbeat_timeout_s: float = 15.0
    prearm_timeout_s: float = 90.0
    step_timeout_s: float = 10.0  # one command, a mode change
    takeoff_timeout_s: float = 30.0
    end_timeout_s: float = 8.0
    absolute: bool = False  # references as given (else relative to hand-over attitude)


@dataclass(slots=True)
class Step:
    t_s: float  # monotonic
    kind: str
    detail: str

    def as_dict(self, t0_s: float) -> dict[str, Any]:
        return {"t_s": round(self.t_s - t0_s, 3), "kind": self.kind, "detail": self.detail}


@dataclass(slots=True)
class VehicleState:
    heartbeat: codec.Heartbeat | None = None
    attitude: codec.Attitude | None = None
    position: codec.GlobalPositionInt | None = None
    attitude_count: int = 0
    acks: dict[int, int] = field(default_factory=dict)  # command -> last result
    params: dict[str, float] = field(default_factory=dict)
    statustexts: list[str] = field(default_factory=list)


class Procedure:
    """The steps around a flight, over one link. Feed it what arrives (``on_chunk``)
    while it owns the link; ``send`` puts frames on the link."""

    def __init__(
        self,
        config: ProcedureConfig,
        encoder: codec.Encoder,
        decoder: codec.Decoder,
        send: Callable[[bytes], None],
        stop: asyncio.Event,
        *,
        target_system: int = 1,
        target_component: int = 1,
        note: Callable[[str, str], None] | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config
        self.encoder = encoder
        self.decoder = decoder
        self._send = send
        self.stop = stop
        self.target = (target_system, target_component)
        self.state = VehicleState()
        self.steps: list[Step] = []
        self.t0_s = time.monotonic()
        self.profile = config.profile
        self.granted_rate_hz: float | None = None
        self.heartbeat_frame: bytes | None = None  # the vehicle's latest, as received
        self.echo_statustext = False  # once armed: every STATUSTEXT is a step
        self.requested_rate_hz: float | None = None
        self.handover_rad: Vec3 = (0.0, 0.0, 0.0)
        self.commanding = False  # we armed it or put it in our mode: the end must be safe
        self.safe_end_mode: str | None = None
        self._note = note
        self._log = log if log is not None else _stderr
        self._changed = asyncio.Event()
        self._hold: asyncio.Task[None] | None = None
        self._hold_thrust = 0.5
        self._px4_hover = 0.5  # MPC_THR_HOVER when the vehicle has it
        self._hold_yaw_rad = 0.0
        self._statustext_seen = 0
        self.round_trips_s: list[float] = []  # COMMAND_LONG -> its COMMAND_ACK

    # --- link -------------------------------------------------------------------------

    def on_chunk(self, chunk: bytes, t_s: float) -> None:
        for rx in self.decoder.feed(chunk):
            if (rx.sysid, rx.compid) != self.target:
                continue
            if isinstance(rx.msg, codec.Heartbeat):
                self.heartbeat_frame = rx.frame
            self.on_message(rx.msg)
        self._changed.set()

    def on_message(self, m: codec.Message) -> None:
        st = self.state
        if isinstance(m, codec.Heartbeat):
            st.heartbeat = m
        elif isinstance(m, codec.Attitude):
            st.attitude = m
            st.attitude_count += 1
        elif isinstance(m, codec.GlobalPositionInt):
            st.position = m
        elif isinstance(m, codec.CommandAck):
            st.acks[m.command] = m.result
        elif isinstance(m, codec.ParamValue):
            st.params[m.param_id] = m.value
        elif isinstance(m, codec.Statustext):
            st.statustexts.append(m.text)
            if self.echo_statustext:
                self.step("vehicle-says", m.text)

    def send(self, msg: codec.Message) -> None:
        self._send(self.encoder.encode(msg))

    def step(self, kind: str, detail: str) -> None:
        """A step of the procedure: on stderr and in the run's record."""
        self.steps.append(Step(time.monotonic(), kind, detail))
        self._log(f"mavctl: {kind}: {detail}")
        if self._note is not None:
            self._note(kind, detail)

    async def _wait(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        """Until ``ready()`` (checked on each arrival) or the time-out; Interrupted on stop."""
        deadline = time.monotonic() + timeout_s
        while not ready():
            if self.stop.is_set():
                raise Interrupted
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self._changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._changed.wait(), min(left, 0.1))
        return True

    def _new_statustexts(self) -> list[str]:
        texts = self.state.statustexts[self._statustext_seen :]
        self._statustext_seen = len(self.state.statustexts)
        return texts

    async def command(
        self, command: int, params: tuple[float, ...], *, retries: int = 3
    ) -> int | None:
        """Send COMMAND_LONG until its COMMAND_ACK arrives; the result, None on time-out."""
        p = (tuple(float(x) for x in params) + (0.0,) * 7)[:7]
        msg = codec.CommandLong(command, (p[0], p[1], p[2], p[3], p[4], p[5], p[6]), *self.target)
        per_try = self.config.step_timeout_s / max(1, retries)
        for _ in range(retries):
            self.state.acks.pop(command, None)
            sent = time.monotonic()
            self.send(msg)
            if await self._wait(lambda: command in self.state.acks, per_try):
                self.round_trips_s.append(time.monotonic() - sent)
                return self.state.acks[command]
        return None

    def round_trip_s(self) -> float | None:
        """The median command round trip measured so far (None before any ACK)."""
        if not self.round_trips_s:
            return None
        return sorted(self.round_trips_s)[len(self.round_trips_s) // 2]

    async def read_params(self, names: tuple[str, ...]) -> dict[str, float]:
        for _ in range(3):
            missing = [n for n in names if n not in self.state.params]
            if not missing:
                break
            for name in missing:
                self.send(codec.ParamRequestRead(name, -1, *self.target))
            await self._wait(lambda: all(n in self.state.params for n in names), 1.0)
        return {n: self.state.params[n] for n in names if n in self.state.params}

    def heartbeat_out(self) -> None:
        self.send(
            codec.Heartbeat(
                codec.MAV_TYPE_ONBOARD_CONTROLLER,
                codec.MAV_AUTOPILOT_INVALID,
                0,
                0,
                codec.MAV_STATE_ACTIVE,
            )
        )

    # --- steps before the flight ------------------------------------------------------

    async def connect(self) -> str:
        """Wait for the vehicle's HEARTBEAT; choose the profile."""
        self.heartbeat_out()
        ok = await self._wait(
            lambda: self.state.heartbeat is not None, self.config.heartbeat_timeout_s
        )
        hb = self.state.heartbeat
        if not ok or hb is None:
            raise LinkError(
                f"no HEARTBEAT from system {self.target[0]} component {self.target[1]} "
                f"within {self.config.heartbeat_timeout_s:g} s"
            )
        detected = profile_for(hb)
        if self.profile == "auto":
            self.profile = detected
        self.step(
            "vehicle",
            f"HEARTBEAT type {hb.type} autopilot {hb.autopilot} mode {hb.custom_mode} "
            f"{'armed' if hb.armed else 'disarmed'}: profile {self.profile}"
            + ("" if detected == self.profile else f" (forced; detected {detected})"),
        )
        return self.profile

    async def negotiate_rate(self, requested_hz: float, message_ids: list[int]) -> float:
        """Request the telemetry at ``requested_hz``; fall back to the fastest rate granted."""
        self.requested_rate_hz = requested_hz
        loop_hz: float | None = None
        if self.profile == "ardupilot":
            params = await self.read_params(ARDUPILOT_PARAMS)
            self.step(
                "parameters",
                ", ".join(f"{k}={v:g}" for k, v in params.items())
                + (
                    ""
                    if len(params) == len(ARDUPILOT_PARAMS)
                    else f" (no answer for {sorted(set(ARDUPILOT_PARAMS) - set(params))})"
                ),
            )
            loop_hz = params.get("SCHED_LOOP_RATE")
        elif self.profile == "px4":
            params = await self.read_params(PX4_PARAMS)
            self._px4_hover = params.get("MPC_THR_HOVER", 0.5)
            self.step(
                "parameters",
                f"MPC_THR_HOVER={self._px4_hover:g}"
                + ("" if params else " (no answer: 0.5 assumed)"),
            )
        refused: list[str] = []
        for rate in candidate_rates_hz(requested_hz, loop_hz):
            interval_us = round(1e6 / rate)
            results = []
            for mid in message_ids:
                res = await self.command(codec.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, interval_us))
                results.append(res)
                if res != codec.MAV_RESULT_ACCEPTED:
                    break
            if all(r == codec.MAV_RESULT_ACCEPTED for r in results):
                # the same request again, for the command round trip (idempotent)
                for _ in range(ROUND_TRIP_SAMPLES):
                    await self.command(
                        codec.MAV_CMD_SET_MESSAGE_INTERVAL, (message_ids[0], interval_us)
                    )
                texts = [t for t in self._new_statustexts() if "rate" in t.lower()]
                self.granted_rate_hz = rate
                self.step(
                    "stream-rate",
                    f"requested {requested_hz:g} Hz"
                    + (f", refused {', '.join(refused)}" if refused else "")
                    + f"; granted {rate:g} Hz (interval {interval_us} us)"
                    + self._round_trip_text()
                    + (f"; vehicle: {' '.join(texts)}" if texts else ""),
                )
                return rate
            res = results[-1]
            refused.append(f"{rate:g} Hz ({'no answer' if res is None else f'result {res}'})")
        raise ProcedureError(
            f"the vehicle granted none of the stream rates asked for: {', '.join(refused)}"
        )

    def _round_trip_text(self) -> str:
        rtt = self.round_trip_s()
        if rtt is None:
            return ""
        n = len(self.round_trips_s)
        return f"; command round trip {rtt * 1e3:.1f} ms (median of {n})"

    async def prepare_flight(self) -> None:
        """Mode, arming, take-off and hand-over, as the profile needs."""
        if self.profile == "ardupilot":
            await self._ardupilot_takeoff()
        elif self.profile == "px4":
            await self._px4_offboard()
        else:
            self.step("hand-over", f"profile {self.profile}: the session arms and flies")
            return
        att = self.state.attitude
        if att is not None:
            self.handover_rad = (att.roll_rad, att.pitch_rad, att.yaw_rad)
        r, p, y = (math.degrees(a) for a in self.handover_rad)
        self.step(
            "hand-over",
            f"attitude roll {r:.2f} pitch {p:.2f} yaw {y:.2f} deg"
            + ("; references absolute" if self.config.absolute else "; references relative to it"),
        )

    def _mode_params(self, custom_mode: int) -> tuple[float, ...]:
        """DO_SET_MODE's parameters: ArduPilot takes the custom mode in param2; PX4 its main
        mode in param2 and its sub mode in param3 (the custom mode's bytes 2 and 3)."""
        flag = float(codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.profile == "px4":
            return (flag, float((custom_mode >> 16) & 0xFF), float((custom_mode >> 24) & 0xFF))
        return (flag, float(custom_mode))

    async def _set_mode(self, custom_mode: int, name: str) -> bool:
        res = await self.command(codec.MAV_CMD_DO_SET_MODE, self._mode_params(custom_mode))
        if res != codec.MAV_RESULT_ACCEPTED:
            texts = self._new_statustexts()
            self.step(
                "mode",
                f"{name} refused ({'no answer' if res is None else f'result {res}'})"
                + (f": {' | '.join(texts)}" if texts else ""),
            )
            return False
        ok = await self._wait(
            lambda: (
                self.state.heartbeat is not None and self.state.heartbeat.custom_mode == custom_mode
            ),
            self.config.step_timeout_s,
        )
        self.step("mode", f"{name} {'set' if ok else 'acknowledged but not reported'}")
        return ok

    async def _keep_mode(self, custom_mode: int, name: str) -> None:
        """Set the mode again if the vehicle left it (while it boots, ArduCopter may fall
        back to its start-up mode)."""
        hb = self.state.heartbeat
        if hb is not None and hb.custom_mode != custom_mode:
            self.step(
                "mode",
                f"the vehicle is in {COPTER_MODES.get(hb.custom_mode, hb.custom_mode)}"
                if self.profile == "ardupilot"
                else f"the vehicle is in custom mode {hb.custom_mode}",
            )
            if not await self._set_mode(custom_mode, name):
                raise ProcedureError(f"the vehicle refused {name}")

    async def _arm(self, custom_mode: int, name: str) -> None:
        """ARM in the given mode, retried while the pre-arm checks fail; the vehicle's
        reasons printed."""
        deadline = time.monotonic() + self.config.prearm_timeout_s
        reasons: list[str] = []
        tries = 0
        self._new_statustexts()
        while True:
            tries += 1
            await self._keep_mode(custom_mode, name)
            res = await self.command(codec.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), retries=1)
            if res == codec.MAV_RESULT_ACCEPTED:
                ok = await self._wait(
                    lambda: self.state.heartbeat is not None and self.state.heartbeat.armed,
                    self.config.step_timeout_s,
                )
                if ok:
                    self.commanding = True
                    self.step("arm", f"armed (attempt {tries})")
                    self._new_statustexts()
                    self.echo_statustext = True
                    await self._keep_mode(custom_mode, name)
                    return
            for text in self._new_statustexts():
                if text not in reasons and ("arm" in text.lower() or "check" in text.lower()):
                    reasons.append(text)
                    self.step("pre-arm", text)
            if time.monotonic() >= deadline:
                raise ProcedureError(
                    f"the vehicle did not arm within {self.config.prearm_timeout_s:g} s "
                    f"({tries} attempts; last result {res}); its reasons: "
                    + (" | ".join(reasons[-3:]) if reasons else "none given")
                )
            self.heartbeat_out()
            await self._wait(lambda: False, 1.0)

    def _stamp_ms(self) -> int:
        """A setpoint's time stamp: the vehicle's time of its latest ATTITUDE, as the
        session stamps its commands (never ahead of the vehicle's clock), else ours."""
        att = self.state.attitude
        if att is not None:
            return att.time_boot_ms & 0xFFFFFFFF
        return int((time.monotonic() - self.t0_s) * 1000) & 0xFFFFFFFF

    def _level_setpoint(self, thrust: float) -> codec.SetAttitudeTarget:
        q = quat_from_euler_zyx(0.0, 0.0, self._hold_yaw_rad)
        return codec.SetAttitudeTarget(
            self._stamp_ms(),
            q,
            (0.0, 0.0, 0.0),
            thrust,
            IGNORE_BODY_RATES,
            *self.target,
        )

    def hold_quat(self) -> tuple[float, float, float, float]:
        """The attitude the hold streams (level at the held heading), FRD -> NED."""
        return quat_from_euler_zyx(0.0, 0.0, self._hold_yaw_rad)

    @property
    def hold_running(self) -> bool:
        """A holding stream (``start_hold``) has been started and not stopped."""
        return self._hold is not None

    def start_hold(self, thrust: float) -> None:
        """Stream a level attitude at the present heading with ``thrust`` (50 Hz)."""
        att = self.state.attitude
        self._hold_yaw_rad = att.yaw_rad if att is not None else 0.0
        self._hold_thrust = thrust
        # the first one now: whatever is sent next (a mode change) follows a level attitude
        self.send(self._level_setpoint(thrust))
        if self._hold is None or self._hold.done():
            self._hold = asyncio.get_running_loop().create_task(self._hold_loop())

    def set_hold_thrust(self, thrust: float) -> None:
        self._hold_thrust = thrust

    async def stop_hold(self) -> None:
        task, self._hold = self._hold, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def _hold_loop(self) -> None:
        period = 1.0 / HOLD_SETPOINT_HZ
        last_hb = 0.0
        while True:
            self.send(self._level_setpoint(self._hold_thrust))
            now = time.monotonic()
            if now - last_hb >= 1.0:
                last_hb = now
                self.heartbeat_out()
            await asyncio.sleep(period)

    def _thrust(self, climb_m_s: float) -> float:
        """The SET_ATTITUDE_TARGET thrust of a climb rate, in the vehicle's semantics."""
        params = self.state.params
        if int(params.get("GUID_OPTIONS", 0)) & GUID_OPTIONS_THRUST_AS_THROTTLE:
            hover = params.get("MOT_THST_HOVER", 0.5)
            return min(1.0, max(0.0, hover + 0.1 * climb_m_s))
        speed_up = params.get("WPNAV_SPEED_UP", 250.0) / 100.0
        return min(1.0, max(0.0, 0.5 + 0.5 * climb_m_s / max(speed_up, 0.1)))

    def _armed(self) -> bool:
        hb = self.state.heartbeat
        return hb is not None and hb.armed

    def _height_m(self) -> float | None:
        pos = self.state.position
        return None if pos is None else pos.relative_alt_mm * 1e-3

    async def _ardupilot_takeoff(self) -> None:
        cfg = self.config
        await self.command(codec.MAV_CMD_SET_MESSAGE_INTERVAL, (33, 100_000))  # position 10 Hz
        hb = self.state.heartbeat
        flying = (
            hb is not None and hb.armed and (self._height_m() or 0.0) >= 0.8 * cfg.takeoff_height_m
        )
        if not await self._set_mode(COPTER_GUIDED_NOGPS, "GUIDED_NOGPS"):
            raise ProcedureError("the vehicle refused GUIDED_NOGPS (custom mode 20)")
        self.commanding = True
        if flying:
            self.start_hold(self._thrust(0.0))
            self.step("take-off", f"already flying at {self._height_m():.1f} m: no take-off")
        else:
            await self._arm(COPTER_GUIDED_NOGPS, "GUIDED_NOGPS")
            semantics = (
                "throttle"
                if int(self.state.params.get("GUID_OPTIONS", 0)) & GUID_OPTIONS_THRUST_AS_THROTTLE
                else "climb rate (0.5 = hold)"
            )
            thrust = self._thrust(cfg.climb_rate_m_s)
            self.start_hold(thrust)
            self.step(
                "take-off",
                f"climbing at {cfg.climb_rate_m_s:g} m/s to {cfg.takeoff_height_m:g} m "
                f"(thrust {thrust:.3f} as {semantics})",
            )
            ok = await self._wait(
                lambda: (self._height_m() or 0.0) >= cfg.takeoff_height_m or not self._armed(),
                cfg.takeoff_timeout_s,
            )
            if not self._armed():
                raise ProcedureError("the vehicle disarmed during the take-off")
            if not ok:
                h = self._height_m()
                height = "unknown" if h is None else f"{h:.2f} m"
                raise ProcedureError(
                    f"take-off did not reach {cfg.takeoff_height_m:g} m within "
                    f"{cfg.takeoff_timeout_s:g} s (height {height})"
                )
            self.set_hold_thrust(self._thrust(0.0))
        # settle: the climb has stopped and the attitude is level for a second
        since: list[float] = []

        def settled() -> bool:
            pos, att = self.state.position, self.state.attitude
            if pos is None or att is None:
                return False
            calm = (
                abs(pos.vz_cm_s) < 30
                and abs(att.roll_rad) < math.radians(2.0)
                and abs(att.pitch_rad) < math.radians(2.0)
                and abs(att.rollspeed_rad_s) < 0.05
                and abs(att.pitchspeed_rad_s) < 0.05
                and abs(att.yawspeed_rad_s) < 0.05
            )
            now = time.monotonic()
            if not calm:
                since.clear()
                return False
            if not since:
                since.append(now)
            return now - since[0] >= 1.0

        ok = await self._wait(settled, cfg.takeoff_timeout_s)
        h = self._height_m()
        self.step(
            "take-off",
            f"{'holding' if ok else 'not settled, handing over anyway'} at "
            f"{'?' if h is None else f'{h:.2f}'} m",
        )

    async def _px4_offboard(self) -> None:
        # PX4 switches to OFFBOARD only while setpoints arrive: the stream comes first
        self.start_hold(self._px4_hover)
        self.step(
            "setpoints",
            f"level attitude at {HOLD_SETPOINT_HZ:g} Hz, thrust {self._px4_hover:g} "
            f"(MPC_THR_HOVER), {PX4_OFFBOARD_LEAD_S:g} s before OFFBOARD",
        )
        await self._wait(lambda: False, PX4_OFFBOARD_LEAD_S)
        if not await self._set_mode(PX4_OFFBOARD, "OFFBOARD"):
            raise ProcedureError("the vehicle refused OFFBOARD")
        self.commanding = True
        await self._arm(PX4_OFFBOARD, "OFFBOARD")
        self.step(
            "take-off",
            f"none: thrust {self._px4_hover:g} (hover, normalised thrust); the vehicle is "
            "handed over where it is",
        )

    # --- the end ----------------------------------------------------------------------

    async def safe_end(self, reason: str) -> None:
        """Hand the vehicle to a holding mode while a level setpoint is streamed (ArduPilot,
        PX4); the plant and generic vehicles are disarmed (the session's own end)."""
        # a signal may have set the stop event: the end must still run
        stop, self.stop = self.stop, asyncio.Event()
        try:
            if not self.commanding:
                await self.stop_hold()
                if self.profile in ("plant", "generic") and self.state.heartbeat is not None:
                    await self._disarm_end(reason)
                return
            await self._hold_end(reason)
        finally:
            self.stop = stop
            await self.stop_hold()

    async def _disarm_end(self, reason: str) -> None:
        if not self._armed():
            self.step("end", f"{reason}: the vehicle is disarmed")
            return
        res = await self.command(codec.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))
        self.step(
            "end",
            f"{reason}: disarmed"
            if res == codec.MAV_RESULT_ACCEPTED
            else f"{reason}: disarm {'not answered' if res is None else f'refused (result {res})'}",
        )

    async def _hold_end(self, reason: str) -> None:
        self.commanding = False
        hb = self.state.heartbeat
        if hb is not None and not hb.armed and self.profile == "ardupilot":
            self.step("end", f"{reason}: the vehicle is disarmed")
            return
        self.start_hold(self._thrust(0.0) if self.profile == "ardupilot" else self._px4_hover)
        modes = (
            [(COPTER_BRAKE, "BRAKE"), (COPTER_LOITER, "LOITER"), (COPTER_ALT_HOLD, "ALT_HOLD")]
            if self.profile == "ardupilot"
            else [(PX4_AUTO_LOITER, "HOLD")]
        )
        for mode, name in modes:
            if await self._set_mode(mode, name):
                self.safe_end_mode = name
                self.step("end", f"{reason}: the vehicle holds in {name}")
                return
        self.step(
            "end",
            f"{reason}: no holding mode was accepted; the vehicle keeps the last "
            "level attitude setpoint until its guided time-out",
        )


def relative_reference(base: Callable[[float], Vec3], offset_rad: Vec3) -> Callable[[float], Vec3]:
    """``base`` shifted by the hand-over attitude (yaw wrapped to [-pi, pi])."""
    o0, o1, o2 = offset_rad

    def at(t: float) -> Vec3:
        r = base(t)
        return (r[0] + o0, r[1] + o1, wrap_pi(r[2] + o2))

    return at


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)
