"""``mavctl run``: the bridge against a vehicle over any transport, with its profile's
flight procedure around the flight (``mavctl.run.autopilot``).

Order: open the link -> HEARTBEAT, profile -> stream rate negotiated -> the session is
built for the granted rate (and the recording started; what came before is replayed into
it) -> mode, arming, take-off, hand-over -> the session flies the scenario -> the safe end
(always: done, Ctrl-C, an error).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from mavctl.airframe import Airframe, FrameLayout
from mavctl.errors import LinkError
from mavctl.frames import (
    Vec3,
)
from mavctl.link import codec
from mavctl.link.faults import FaultInjector
from mavctl.link.session import ATTITUDE_ID, FLYING, HIGHRES_IMU_ID, TIMER_S
from mavctl.link.transport import Endpoint, Link, open_link
from mavctl.realtime import DelayedSender, quiet_gc
from mavctl.run.autopilot import (
    Interrupted,
    Procedure,
    ProcedureConfig,
    relative_reference,
)
from mavctl.run.bridge import BridgeError, LinkRecorder
from mavctl.run.control_loop import (
    BridgeSession,
    OnboardTargetSession,
)
from mavctl.run.runner import RunSpec

# ArduPilot's SITL multicopter model ("--model quad", libraries/SITL/SIM_Frame): mass
# 3.0 kg, diagonal 0.35 m, PLUS frame (FRAME_CLASS 1, FRAME_TYPE 0), hover throttle 0.39;
# no inertia given, so SITL takes 50 % of the mass on a ring of the half diagonal:
# Ixx = Iyy = m/4 (d/2)^2, Izz = m/2 (d/2)^2. Assumed here: thrust linear in the
# (linearised) throttle, so a motor's full thrust is its hover share / 0.39. Yaw: SITL's
# motor model gives each rotor a reaction torque of radians(40) = 0.70 (taken as N·m
# about the same inertia) per unit of command, here as a reaction per newton of thrust;
# the motor lag is the Solo's (SITL slews its motors instead).
_SITL_MASS_KG = 3.0
_SITL_MOTOR_MAX_N = _SITL_MASS_KG * 9.80665 / 4.0 / 0.39
_SITL_YAW_NM_PER_COMMAND = math.radians(40.0)
_SITL_HALF_DIAGONAL_M = 0.35 / 2.0
_SITL_IXX = _SITL_MASS_KG * 0.25 * _SITL_HALF_DIAGONAL_M**2
ARDUCOPTER_SITL_QUAD = Airframe(
    name="ArduCopter SITL quad",
    mass_kg=_SITL_MASS_KG,
    arm_length_m=_SITL_HALF_DIAGONAL_M,
    inertia_kgm2=(
        (_SITL_IXX, 0.0, 0.0),
        (0.0, _SITL_IXX, 0.0),
        (0.0, 0.0, 2.0 * _SITL_IXX),
    ),
    layout=FrameLayout.PLUS,
    motor_max_thrust_n=_SITL_MOTOR_MAX_N,
    yaw_torque_per_thrust_m=_SITL_YAW_NM_PER_COMMAND / _SITL_MOTOR_MAX_N,
)


def ardupilot_rate_bandwidth(params: dict[str, float], airframe: Airframe) -> tuple[float, ...]:
    """The bandwidth (rad/s) of ArduCopter's P rate loop per axis, for the bridge's torque ->
    body-rate inversion: ATC_RAT_*_P (normalised output per rad/s) x the torque one unit
    of output makes (the mixer scales a unit command to half a motor's thrust range on
    each side) / inertia."""
    inertia = airframe.inertia_diag()
    f = airframe.motor_max_thrust_n
    lever = (
        airframe.arm_length_m
        if airframe.layout == FrameLayout.PLUS
        else (airframe.arm_length_m / math.sqrt(2.0))
    )
    roll_nm = 2.0 * 0.5 * f * lever * (1.0 if airframe.layout == FrameLayout.PLUS else 2.0)
    yaw_nm = 4.0 * 0.5 * f * airframe.yaw_torque_per_thrust_m
    gains = (
        params.get("ATC_RAT_RLL_P", 0.135),
        params.get("ATC_RAT_PIT_P", 0.135),
        params.get("ATC_RAT_YAW_P", 0.18),
    )
    per_unit = (roll_nm, roll_nm, yaw_nm)
    return tuple(gains[i] * per_unit[i] / inertia[i] for i in range(3))


class EventRecorder(LinkRecorder, Protocol):
    """A recorder that also keeps the procedure's steps (``mavctl.recording.Recorder``)."""

    def on_event(self, kind: str, text: str, t_s: float) -> None: ...


# The procedure's steps go to the recording's /events as ``procedure:<kind>``; its echo of
# a STATUSTEXT (``vehicle-says``) does not: the message itself is recorded as ``statustext``
STEP_EVENT_PREFIX = "procedure:"
NOT_RECORDED_STEPS = frozenset({"vehicle-says"})


@dataclass(slots=True)
class FlightResult:
    wall_s: float
    interrupted: bool


class VehicleFlight:
    """One link to one vehicle, owned by the procedure, then the session, then the
    procedure again."""

    def __init__(
        self,
        endpoint: Endpoint,
        config: ProcedureConfig,
        stop: asyncio.Event,
        *,
        log: Callable[[str], None] | None = None,
        system_id: int = 255,
        component_id: int = 191,
    ) -> None:
        self.endpoint = endpoint
        self.stop = stop
        self.encoder = codec.Encoder(system_id, component_id)
        self.decoder = codec.Decoder()
        self.link: Link | None = None
        self.session: BridgeSession | None = None
        self.recorder: EventRecorder | None = None
        self._early: list[tuple[bool, bytes, float]] = []  # (tx, data, t) before recording
        self._session_flying = False
        self._quiet = codec.Decoder()  # the procedure's view while the session owns the link
        self.first_step_s: float | None = None
        self.last_step_s: float | None = None
        self.procedure = Procedure(
            config, self.encoder, self.decoder, self._send, stop, log=log, note=self._note
        )
        self._notes: list[tuple[str, str, float]] = []  # steps before the recording
        self._delayed: DelayedSender | None = None
        self._timer: asyncio.Task[None] | None = None

    # --- link -------------------------------------------------------------------------

    async def open(self, faults: FaultInjector | None = None) -> None:
        """Open the link; ``faults`` (tests, demonstrations) is applied to what we send."""
        self.link = await open_link(self.endpoint, self._rx)
        if faults is not None:
            self._delayed = DelayedSender(faults, self.link.send, t0_s=time.monotonic())

    def close(self) -> None:
        if self._delayed is not None:
            self._delayed.close()
            self._delayed = None
        if self.link is not None:
            self.link.close()

    def _send(self, data: bytes) -> None:
        t = time.perf_counter()
        if self.recorder is not None:
            self.recorder.on_tx([data], t)
        elif self.session is None:
            self._early.append((True, data, t))
        if self._delayed is not None:
            self._delayed.submit(data)
        elif self.link is not None:
            self.link.send(data)

    def _rx(self, chunk: bytes, t_rx: float) -> None:
        if self.recorder is not None:
            self.recorder.on_rx(chunk, t_rx)
        elif self.session is None:
            self._early.append((False, chunk, t_rx))
        session = self.session
        if session is None or not self._session_flying:
            self.procedure.on_chunk(chunk, t_rx)
            return
        # the session flies; the procedure keeps its view of the vehicle (the safe end
        # needs the present heading) through a decoder of its own
        proc = self.procedure
        for rx in self._quiet.feed(chunk):
            if (rx.sysid, rx.compid) == proc.target:
                proc.on_message(rx.msg)
        out = session.on_datagram(chunk, time.monotonic())
        self._send_all(out)
        if session.answered:
            t_tx = time.perf_counter()
            session.record_latency(t_tx - t_rx)
            if self.first_step_s is None:
                self.first_step_s = t_rx
            self.last_step_s = t_tx
        if session.state == FLYING and proc.hold_running:
            asyncio.get_running_loop().create_task(proc.stop_hold())

    def _send_all(self, datagrams: list[bytes]) -> None:
        for d in datagrams:
            self._send(d)

    def _note(self, kind: str, detail: str) -> None:
        """A procedure step, for the recording (its clock is ``perf_counter``, as the
        frames'): written at once once it is attached, replayed into it at ``attach``."""
        if kind in NOT_RECORDED_STEPS:
            return
        t = time.perf_counter()
        if self.recorder is not None:
            self.recorder.on_event(STEP_EVENT_PREFIX + kind, detail, t)
        elif self.session is None:
            self._notes.append((kind, detail, t))

    # --- phases -----------------------------------------------------------------------

    def attach(self, session: BridgeSession, recorder: EventRecorder | None) -> None:
        """The session built for the granted rate, and the recording (replays what came
        before it); the procedure now signs and counts with the session's codec."""
        self.session = session
        self.recorder = recorder
        session.encoder.signer = self.encoder.signer
        session.decoder.verifier = self.decoder.verifier
        self.procedure.encoder = session.encoder
        self.procedure.decoder = session.decoder
        if recorder is not None:
            for tx, data, t in self._early:
                if tx:
                    recorder.on_tx([data], t)
                else:
                    recorder.on_rx(data, t)
            for kind, detail, t in self._notes:
                recorder.on_event(STEP_EVENT_PREFIX + kind, detail, t)
        self._early.clear()
        self._notes.clear()
        self._timer = asyncio.get_running_loop().create_task(self._tick())

    async def _tick(self) -> None:
        while True:
            session = self.session
            wait = TIMER_S  # the recorder's tick at least
            if session is not None and self._session_flying and not session.done:
                wait = min(wait, session.next_timer() - time.monotonic())
            await asyncio.sleep(max(0.0, wait))
            session = self.session
            if session is None:
                continue
            if self._session_flying and not session.done:
                self._send_all(session.handle_timer(time.monotonic()))
            if self.recorder is not None:
                self.recorder.on_timer(session)

    async def fly_session(self, timeout_s: float, *, absolute: bool) -> FlightResult:
        session = self.session
        assert session is not None and self.link is not None
        if not absolute:
            # (a trajectory's own reference rates do not change with a constant offset)
            session.reference_at = relative_reference(
                session.reference_at, self.procedure.handover_rad
            )
        if isinstance(session, OnboardTargetSession):
            # the vehicle's attitude target at hand-over: the level attitude it was holding
            session.start_target(self.procedure.hold_quat())
        self._session_flying = True
        self._send_all(session.start(time.monotonic()))
        hb = self.procedure.heartbeat_frame
        if hb is not None:  # the vehicle is known: no need to wait for its next HEARTBEAT
            self._send_all(session.on_datagram(hb, time.monotonic()))
        deadline = time.monotonic() + timeout_s
        with quiet_gc():
            while not session.done:
                if self.stop.is_set():
                    return FlightResult(self.wall_s(), True)
                if self.link.closed.done():
                    raise LinkError(str(self.link.closed.result()))
                if time.monotonic() > deadline:
                    raise BridgeError(
                        f"no end within {timeout_s:g} s (state {session.state}, "
                        f"{session.stats.samples} samples)"
                    )
                await asyncio.sleep(0.02)
        self._session_flying = False
        if session.error:
            raise BridgeError(session.error)
        return FlightResult(self.wall_s(), False)

    def wall_s(self) -> float:
        if self.first_step_s is None or self.last_step_s is None:
            return 0.0
        return self.last_step_s - self.first_step_s

    async def end(self, reason: str) -> None:
        """The safe end (bounded), then the timer stops."""
        self._session_flying = False
        try:
            await asyncio.wait_for(
                self.procedure.safe_end(reason), self.procedure.config.end_timeout_s * 3
            )
        except (TimeoutError, Interrupted):
            self.procedure.step("end", f"{reason}: the safe end timed out")
        finally:
            if self._timer is not None:
                self._timer.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await self._timer
                self._timer = None


def profile_spec(spec: RunSpec, profile: str, granted_hz: float) -> RunSpec:
    """The run as the profile flies it: the granted rate, the vehicle's airframe."""
    airframe = ARDUCOPTER_SITL_QUAD if profile == "ardupilot" else spec.airframe
    physics = max(spec.physics_rate_hz, granted_hz)
    return dataclasses.replace(
        spec, control_rate_hz=granted_hz, airframe=airframe, physics_rate_hz=physics
    )


def ardupilot_torque_limit_nm(params: dict[str, float], airframe: Airframe) -> Vec3 | None:
    """The torque the vehicle lets a rate setpoint make: ArduCopter shapes body-rate
    setpoints with its angular-acceleration limits ATC_ACCEL_{R,P,Y}_MAX (centidegrees per
    s²), so more torque than inertia x that limit is never delivered."""
    names = ("ATC_ACCEL_R_MAX", "ATC_ACCEL_P_MAX", "ATC_ACCEL_Y_MAX")
    if not all(params.get(n, 0.0) > 0.0 for n in names):
        return None
    inertia = airframe.inertia_diag()
    lim = tuple(inertia[i] * math.radians(params[n] / 100.0) for i, n in enumerate(names))
    return (lim[0], lim[1], lim[2])


def session_options(
    profile: str,
    params: dict[str, float],
    spec: RunSpec,
    rate_loop_bw: tuple[float, float, float] | None = None,
) -> dict[str, Any]:
    """What the profile changes in the session (``rate_loop_bw``: given by the operator)."""
    out = _profile_options(profile, params, spec)
    if rate_loop_bw is not None:
        out["rate_loop_bandwidth_rad_s"] = rate_loop_bw
    return out


def _profile_options(profile: str, params: dict[str, float], spec: RunSpec) -> dict[str, Any]:
    if profile == "ardupilot":
        limit = ardupilot_torque_limit_nm(params, spec.airframe)
        thrust_as_throttle = int(params.get("GUID_OPTIONS", 0)) & 8
        return {
            "use_highres_imu": False,  # ATTITUDE alone: its own rates and time stamp
            "attitude_thrust": params.get("MOT_THST_HOVER", 0.5) if thrust_as_throttle else 0.5,
            "disarm_at_end": False,
            "rate_loop_bandwidth_rad_s": ardupilot_rate_bandwidth(params, spec.airframe),
        } | ({} if limit is None else {"torque_limit_nm": limit})
    if profile == "px4":
        return {
            "use_highres_imu": False,
            "attitude_thrust": params.get("MPC_THR_HOVER", 0.5),
            "disarm_at_end": False,
        }
    return {}


# AQCSM's integral law drives the torque's rate of change, U' = alpha Phi, |Phi| <= 1
DELAY_BOUNDED_CONTROLLERS = ("aqcsm", "aqcsm-integral")
# Roll and pitch only: in yaw the lower end below did not hold (flown on ArduCopter: alpha
# 1.2-1.5 N·m/s overshot a 30 deg step by 113-136 % at 50 Hz and 200 Hz + 20 ms, where its
# own 10 had not); decided from those benchmark flights, not derived
DELAY_BOUNDED_AXES = (0, 1)


def delay_bounded_alpha_max(
    spec: RunSpec, round_trip_s: float, torque_limit_nm: Vec3
) -> tuple[Vec3, bool] | None:
    """AQCSM's gain bound for a loop with delay on roll and pitch (yaw keeps the
    controller's own alpha_max: ``DELAY_BOUNDED_AXES``), and whether the loop leaves the
    law a window of gains on those axes (an axis without one keeps its own alpha_max).

    Upper end, real sliding: sampled with period T and delayed, the law holds |sigma| only
    to the order of alpha tau^2 / I (tau the loop's delay). Its adaptation lowers alpha
    only while |sigma| < epsilon, so with alpha_max tau^2 / I > epsilon it ratchets alpha
    up to alpha_max and holds it there, and the loop limit-cycles at that gain (measured
    on ArduCopter: alpha at its bound of 10 N·m/s for the whole flight, sigma swinging
    +-0.2 rad/s at 5-7 Hz). So alpha_max <= epsilon I / tau^2.

    Lower end, authority: alpha is the torque's largest rate of change; the torque must
    be able to swing over its range (the output path's limit) within the sliding
    surface's time constant 1/lambda, so alpha_max >= lambda x torque limit. Where the
    delay leaves no window (epsilon I / tau^2 < lambda x limit) no gain meets both and
    the bound is not applied: flown there, the bound made things worse (roll 65 %
    overshoot at 200 Hz + 20 ms; the lower end in yaw, 1.2-1.5 N·m/s, overshot 123-136 %
    at 50 Hz and at 200 Hz + 20 ms where alpha_max 10 had not).

    tau = the control period + the command round trip measured by the procedure. None:
    not an AQCSM integral law, or a bound given by the operator (``--option
    alpha_max``)."""
    if spec.controller not in DELAY_BOUNDED_CONTROLLERS:
        return None
    if "alpha_max" in spec.controller_options:
        return None
    from mavctl.control.aqcsm import AqcsmParams

    prm = AqcsmParams()
    opts = spec.controller_options

    def triple(name: str, default: Vec3) -> Vec3:
        v = opts.get(name, default)
        t = tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else (float(v),) * 3
        return (t[0], t[1], t[2])

    eps, lam = triple("epsilon", prm.epsilon), triple("lambda_", prm.lambda_)
    tau = 1.0 / spec.control_rate_hz + max(0.0, round_trip_s)
    inertia = spec.airframe.inertia_diag()
    window = True
    out = []
    for i in range(3):
        hi = eps[i] * inertia[i] / (tau * tau)
        lo = lam[i] * torque_limit_nm[i]
        if i not in DELAY_BOUNDED_AXES:
            out.append(prm.alpha_max[i])
        elif hi < lo:
            window = False
            out.append(prm.alpha_max[i])
        else:
            out.append(max(prm.alpha_min[i], min(prm.alpha_max[i], hi)))
    return (out[0], out[1], out[2]), window


def telemetry_ids(profile: str) -> list[int]:
    return [ATTITUDE_ID] if profile in ("ardupilot", "px4") else [ATTITUDE_ID, HIGHRES_IMU_ID]
