"""The control loop, sans I/O: reference, prediction, the controller, the trace, and the
command encoded for the selected output.

``ControlLoop`` answers the events of the link (``mavctl.link.session.LinkSession``): a
``SampleReady`` becomes one command datagram stamped with the sample's time, a
``SampleHeld`` repeats the last torque, a ``SampleRepeated`` resends the last datagram, and
``TelemetryResumed`` restarts the controller's sample-to-sample history
(``Controller.resume``) and the predictor's. It never reads clocks or touches sockets.

``BridgeSession`` is the two together, the one object every adapter drives the same way
(``mavctl.run.bridge`` over UDP, ``mavctl.run.loop`` in process, ``mavctl.run.netloop`` through a
simulated network): ``start(now)``, ``on_datagram(data, now, ...)``, ``next_timer()`` /
``handle_timer(now)``, each returning the datagrams to send in order; ``answered`` says
whether the last datagram was answered with a command (for the adapter's latency measure).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from mavctl.airframe import Airframe, mix_with_limits, motor_outputs_from_thrusts
from mavctl.control.base import Command, Controller, Measurement, Reference
from mavctl.errors import PeerError
from mavctl.frames import (
    Quat,
    Vec3,
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_euler_zyx,
    quat_multiply,
    quat_normalize,
    quat_to_rotation_vector,
)
from mavctl.link import codec
from mavctl.link.predict import LatencyPredictor
from mavctl.link.session import (
    DONE,
    LinkEvent,
    LinkHealth,
    LinkSession,
    SampleHeld,
    SampleReady,
    Send,
    SessionConfig,
    SessionStats,
    TelemetryResumed,
)
from mavctl.trace import Column, Spill, column


class Trace:
    """What the bridge saw and did, columnar (one entry per control step): compact
    ``mavctl.trace.Column`` arrays, not lists of tuples; ``spill_to`` moves full chunks to
    a file so a long run's memory stays bounded."""

    __slots__ = (
        "alpha",
        "angle_rad",
        "latency_s",
        "rate_rad_s",
        "ref_rad",
        "saturated",
        "sigma",
        "sigma_dot",
        "time_s",
        "torque_nm",
        "wall_s",
    )

    def __init__(
        self,
        time_s: Sequence[float] | Column | None = None,  # scenario time of the sample
        angle_rad: Sequence[Vec3] | Column | None = None,
        rate_rad_s: Sequence[Vec3] | Column | None = None,
        ref_rad: Sequence[Vec3] | Column | None = None,
        torque_nm: Sequence[Vec3] | Column | None = None,
        sigma: Sequence[Vec3] | Column | None = None,
        sigma_dot: Sequence[Vec3] | Column | None = None,
        alpha: Sequence[Vec3] | Column | None = None,
        saturated: Sequence[tuple[bool, bool, bool]] | Column | None = None,
        latency_s: Sequence[float] | Column | None = None,
        wall_s: Sequence[float] | Column | None = None,
    ) -> None:
        self.time_s = column(time_s, 1)
        self.angle_rad = column(angle_rad, 3)
        self.rate_rad_s = column(rate_rad_s, 3)
        self.ref_rad = column(ref_rad, 3)
        self.torque_nm = column(torque_nm, 3)
        self.sigma = column(sigma, 3)
        self.sigma_dot = column(sigma_dot, 3)
        self.alpha = column(alpha, 3)
        self.saturated = column(saturated, 3, "b")
        self.latency_s = column(latency_s, 1)
        self.wall_s = column(wall_s, 1)

    def columns(self) -> list[Column]:
        # named one by one: a class compiled by mypyc (mavctl accel) has no __slots__ to read
        return [
            self.alpha,
            self.angle_rad,
            self.latency_s,
            self.rate_rad_s,
            self.ref_rad,
            self.saturated,
            self.sigma,
            self.sigma_dot,
            self.time_s,
            self.torque_nm,
            self.wall_s,
        ]

    def spill_to(self, spill: Spill) -> None:
        """From now on full chunks go to ``spill`` (the adapter's file)."""
        for c in self.columns():
            c.spill = spill

    def memory_bytes(self) -> int:
        return sum(c.memory_bytes() for c in self.columns())


class StepReference:
    """A step reference as a function of time: ``initial`` before ``times[0]``, then
    ``angles[k]`` from ``times[k]`` on (a scenario's ``reference_at``, the same tuples,
    looked up here so that the per-step call stays in compiled code)."""

    __slots__ = ("angles", "initial", "times")

    def __init__(self, initial: Vec3, times: tuple[float, ...], angles: tuple[Vec3, ...]) -> None:
        if len(times) != len(angles):
            raise ValueError("a step reference needs one angle triple per step time")
        self.initial = initial
        self.times = times
        self.angles = angles

    def __call__(self, t_s: float) -> Vec3:
        k = bisect_right(self.times, t_s)
        return self.angles[k - 1] if k else self.initial


class ControlLoop:
    """The answers to the link's samples: reference, prediction, controller, trace, and
    the command encoded for ``config.output`` with the link's ``encoder``."""

    def __init__(
        self,
        config: SessionConfig,
        controller: Controller,
        reference_at: Callable[[float], Vec3],
        airframe: Airframe,
        torque_limit_nm: Vec3,
        encoder: codec.Encoder,
        reference_rate_at: Callable[[float], Vec3] | None = None,
    ) -> None:
        self.config = config
        self.controller = controller
        self.reference_at = reference_at
        # The reference's own Euler-angle rate (trajectories); None for step references.
        self.reference_rate_at = reference_rate_at
        self.airframe = airframe
        self.torque_limit_nm = torque_limit_nm
        self.encoder = encoder
        self.trace = Trace()
        lc = config.latency_compensation
        self.predictor = None if lc is None else LatencyPredictor(airframe.inertia_diag(), lc)
        self.last_command: bytes | None = None  # the answer to the latest sample
        self._last_torque: Command = Command((0.0, 0.0, 0.0))  # what a held answer repeats
        self._last_rates: Vec3 = (0.0, 0.0, 0.0)
        # the measurement the latest command was computed on (predicted, when predicting)
        self.last_measurement: Measurement | None = None
        hover = config.hover_thrust_n
        self._hover_thrust_n = (
            hover if hover is not None else airframe.mass_kg * airframe.gravity_m_s2
        )

    @property
    def hover_thrust_n(self) -> float:
        """The collective thrust the outputs hold (N): the configured or mass x g."""
        return self._hover_thrust_n

    def step(self, ev: SampleReady) -> bytes:
        """The command answering a fresh sample (and its row of the trace)."""
        t = ev.time_s
        att = ev.attitude
        rates = ev.rates_frd_rad_s
        meas = Measurement(t, att.roll_rad, att.pitch_rad, att.yaw_rad, rates)
        pred = self.predictor
        target = 0.0  # vehicle time at which the command acts (when predicting)
        if pred is None:
            t_ctrl = t
            used = meas
        else:
            # the link's delivery time: what the sample waited in our own queue is ours
            pred.observe(ev.arrival_s, ev.stamp_us * 1e-6)
            target = pred.target_s(ev.now_s)
            if ev.predict:
                used = self._predicted(pred, ev.stamp_us, meas, target)
            else:
                used = meas  # behind: fly on the sample as it is (prediction suspended)
            t_ctrl = used.time_s
        ref = self.reference_at(t_ctrl)
        rate_at = self.reference_rate_at
        reference = (
            Reference(ref[0], ref[1], ref[2])
            if rate_at is None
            else Reference(ref[0], ref[1], ref[2], rate_at(t_ctrl))
        )
        cmd = self.controller.update(t_ctrl, used, reference)
        self.last_measurement = used
        if pred is not None:
            pred.commanded(target, cmd.torque_frd_nm)
        command = self.encode_command(ev.stamp_us, t, cmd, rates)
        self.last_command = command
        self._last_torque = cmd
        self._last_rates = rates
        # the trace compares the measured sample with the reference at its own time
        self._record(t, meas, ref if t_ctrl == t else self.reference_at(t), cmd, ev.now_s)
        return command

    def hold(self, ev: SampleHeld) -> bytes:
        """The answer to a refused sample: the last torque, stamped with its time."""
        command = self.encode_command(ev.stamp_us, ev.time_s, self._last_torque, self._last_rates)
        self.last_command = command
        return command

    def resume(self, ev: TelemetryResumed) -> None:
        """Telemetry back after a gap: keep what the controller learnt, restart what it
        differentiates or integrates over time (docs/link.md, "Resuming after an
        outage"), and the predictor's history."""
        self.controller.resume()
        if self.predictor is not None:
            self.predictor.forget()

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

    def encode_command(self, stamp_us: int, time_s: float, cmd: Command, rates: Vec3) -> bytes:
        """The datagram carrying ``cmd`` for the sample stamped ``stamp_us`` (scenario time
        ``time_s``), in the selected output."""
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
        # The controller's own columns: the same numbers as its diagnostics record,
        # without building one per step (tests/test_fastpath.py holds them equal).
        sigma, sigma_dot, alpha, saturated = self.controller.trace_row()
        tr.sigma.append(sigma)
        tr.sigma_dot.append(sigma_dot)
        tr.alpha.append(alpha)
        tr.saturated.append(saturated)
        tr.wall_s.append(now_s)


class BridgeSession:
    """The link's protocol and the control loop together: what the adapters drive.

    Each call returns the datagrams to send, in order; the link's messages and the
    loop's commands are encoded here with one encoder, in the order of the events."""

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
        self.link = LinkSession(config)
        self.control = self._make_control(
            config,
            controller,
            reference_at,
            airframe,
            torque_limit_nm,
            self.link.encoder,
            reference_rate_at,
        )
        self.encoder = self.link.encoder
        self.decoder = self.link.decoder
        self.stats: SessionStats = self.link.stats
        self.trace: Trace = self.control.trace
        self.controller = controller
        self.predictor = self.control.predictor
        self.torque_limit_nm = torque_limit_nm
        self.answered = False  # the latest datagram was answered with a command

    def _make_control(
        self,
        config: SessionConfig,
        controller: Controller,
        reference_at: Callable[[float], Vec3],
        airframe: Airframe,
        torque_limit_nm: Vec3,
        encoder: codec.Encoder,
        reference_rate_at: Callable[[float], Vec3] | None,
    ) -> ControlLoop:
        """The control loop (another one answers samples differently: the yardstick
        that sends the reference attitude, ``mavctl.vehicle_link``)."""
        return ControlLoop(
            config, controller, reference_at, airframe, torque_limit_nm, encoder, reference_rate_at
        )

    # --- the adapters' calls ------------------------------------------------------------

    def start(self, now_s: float) -> list[bytes]:
        """The first datagrams: our HEARTBEAT, so that the vehicle learns our address."""
        return self._answer(self.link.start(now_s))

    def on_datagram(
        self, data: bytes, now_s: float, queued_s: float = 0.0, newer_queued: bool = False
    ) -> list[bytes]:
        """One datagram from the vehicle (``queued_s``, ``newer_queued``: see
        ``LinkSession.on_datagram``); the datagrams answering it."""
        events = self.link.on_datagram(data, now_s, queued_s, newer_queued)
        # the two cases of nearly every datagram, without the general walk: nothing to
        # answer (the ATTITUDE of a pair), one sample answered with one command
        n = len(events)
        if n == 0:
            self.answered = False
            return []
        if n == 1:
            ev = events[0]
            if isinstance(ev, SampleReady):
                self.answered = True
                return [self.control.step(ev)]
        return self._answer(events)

    def next_timer(self) -> float:
        """The bridge time at which ``handle_timer`` is due next."""
        return self.link.next_timer()

    def handle_timer(self, now_s: float) -> list[bytes]:
        """The link's timed work (heartbeats, retries, stale telemetry)."""
        return self._answer(self.link.handle_timer(now_s))

    def _answer(self, events: list[LinkEvent]) -> list[bytes]:
        out: list[bytes] = []
        answered = False
        control = self.control
        for ev in events:
            if isinstance(ev, SampleReady):
                out.append(control.step(ev))
                answered = True
            elif isinstance(ev, Send):
                out.append(self.encoder.encode(ev.message))
            elif isinstance(ev, SampleHeld):
                out.append(control.hold(ev))
                answered = True
            elif isinstance(ev, TelemetryResumed):
                control.resume(ev)
            else:  # SampleRepeated
                last = control.last_command
                if last is not None:
                    out.append(last)
        self.answered = answered
        return out

    def record_latency(self, latency_s: float) -> None:
        """The adapter's measure of telemetry received -> command sent, for the last step."""
        self.trace.latency_s.append(latency_s)

    # --- the link's state, for the adapters and the records ------------------------------

    @property
    def last_measurement(self) -> Measurement | None:
        """The measurement the latest command was computed on (predicted, when predicting)."""
        return self.control.last_measurement

    @property
    def state(self) -> str:
        return self.link.state

    @property
    def done(self) -> bool:
        return self.link.state == DONE

    @property
    def error(self) -> str | None:
        return self.link.error

    @property
    def failure(self) -> PeerError | None:
        """The failure behind ``error`` as the exception to raise, when the link has one."""
        return self.link.failure

    @property
    def stale(self) -> bool:
        return self.link.stale

    @property
    def vehicle_armed(self) -> bool:
        return self.link.vehicle_armed

    @property
    def first_sample_us(self) -> int | None:
        return self.link.first_sample_us

    @property
    def health(self) -> LinkHealth:
        return self.link.health

    @property
    def health_events(self) -> list[dict[str, float | str]]:
        return self.link.health_events

    @property
    def vehicle_failsafe_s(self) -> float | None:
        return self.link.vehicle_failsafe_s

    @vehicle_failsafe_s.setter
    def vehicle_failsafe_s(self, value: float | None) -> None:
        self.link.vehicle_failsafe_s = value

    @property
    def reference_at(self) -> Callable[[float], Vec3]:
        return self.control.reference_at

    @reference_at.setter
    def reference_at(self, fn: Callable[[float], Vec3]) -> None:
        self.control.reference_at = fn


# --- control loops that answer samples otherwise (mavctl run against an autopilot) ------
# They live here, beside ControlLoop and BridgeSession, so that the compiled build
# (mavctl accel) compiles them with their bases: a class compiled by mypyc cannot be
# extended by an interpreted one.

_IGNORE_BODY_RATES = (
    codec.ATTITUDE_TARGET_IGNORE_ROLL_RATE
    | codec.ATTITUDE_TARGET_IGNORE_PITCH_RATE
    | codec.ATTITUDE_TARGET_IGNORE_YAW_RATE
)


class AttitudeSetpointLoop(ControlLoop):
    """The yardstick: the vehicle's own attitude controller flies the references. Each
    sample is answered with the reference attitude as a quaternion SET_ATTITUDE_TARGET
    (body rates ignored); the controller's torque is recorded but not sent."""

    def encode_command(self, stamp_us: int, time_s: float, cmd: Command, rates: Vec3) -> bytes:
        ref = self.reference_at(time_s)
        cfg = self.config
        thrust = 0.5 if cfg.attitude_thrust is None else cfg.attitude_thrust
        return self.encoder.encode(
            codec.SetAttitudeTarget(
                stamp_us // 1000,
                quat_from_euler_zyx(ref[0], ref[1], ref[2]),
                (0.0, 0.0, 0.0),
                thrust,
                _IGNORE_BODY_RATES,
                cfg.target_system,
                cfg.target_component,
            )
        )


@dataclass(frozen=True, slots=True)
class OnboardTarget:
    """What ArduCopter does with a body-rate SET_ATTITUDE_TARGET (AC_AttitudeControl's
    ``input_rate_bf_roll_pitch_yaw`` with rate feed-forward, ATC_RATE_FF_ENAB = 1): the
    rate is slewed by the acceleration limits ATC_ACCEL_*_MAX and *integrated into an
    attitude target*; the rate loop is then fed that rate plus ATC_ANG_*_P x (target -
    attitude). A body rate is not passed to the rate loop as it is."""

    angle_p_1_s: Vec3  # ATC_ANG_RLL_P, ATC_ANG_PIT_P, ATC_ANG_YAW_P
    accel_max_rad_s2: Vec3 | None  # ATC_ACCEL_*_MAX; None: no slew


def onboard_target(params: dict[str, float]) -> OnboardTarget | None:
    """The onboard attitude target model, from the vehicle's parameters; None when its
    rate feed-forward is off (the target is then moved by the rate alone, with no feed-
    forward: not modelled)."""
    if params.get("ATC_RATE_FF_ENAB", 1.0) < 0.5:
        return None
    p = (
        params.get("ATC_ANG_RLL_P", 4.5),
        params.get("ATC_ANG_PIT_P", 4.5),
        params.get("ATC_ANG_YAW_P", 4.5),
    )
    names = ("ATC_ACCEL_R_MAX", "ATC_ACCEL_P_MAX", "ATC_ACCEL_Y_MAX")
    acc = tuple(math.radians(params.get(n, 0.0) / 100.0) for n in names)
    return OnboardTarget(p, (acc[0], acc[1], acc[2]) if all(a > 0.0 for a in acc) else None)


class OnboardTargetLoop(ControlLoop):
    """Body rates for ArduCopter that make its rate loop see the rate the torque mapping
    means (``w + tau / (I bw)``, the P rate loop the mapping inverts).

    ArduCopter integrates each body rate it is sent into its own attitude target and adds
    ATC_ANG_P x (target - attitude) to it: sent as they are, the rate setpoints made the
    vehicle add a hidden integral of the controller's torque (4.5 /s) to it. This session
    keeps a copy of that target (integrating what it sends, slewed as the vehicle slews
    it, from the level attitude the vehicle was holding at hand-over) and sends
    ``w_sp = w + tau / (I bw) - ATC_ANG_P x (target - attitude)``, so the onboard angle
    term cancels; the target's error itself stays a first-order filter of the torque."""

    onboard: OnboardTarget | None = None
    onboard_q: Quat | None = None  # the modelled onboard target (FRD -> NED)
    _sent_rate: Vec3 = (0.0, 0.0, 0.0)  # the rate after the vehicle's slew
    _sent_us: int | None = None

    def start_target(self, q0: Quat) -> None:
        self.onboard_q = q0
        self._sent_rate = (0.0, 0.0, 0.0)
        self._sent_us = None

    def encode_command(self, stamp_us: int, time_s: float, cmd: Command, rates: Vec3) -> bytes:
        model, q_t, meas = self.onboard, self.onboard_q, self.last_measurement
        if model is None or q_t is None or meas is None:
            return super().encode_command(stamp_us, time_s, cmd, rates)
        # the target as it stands, the last rate having acted since it was sent
        if self._sent_us is not None:
            dt = max(0.0, (stamp_us - self._sent_us) * 1e-6)
            w = self._sent_rate
            n = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
            if n > 0.0 and dt > 0.0:
                q_t = quat_normalize(quat_multiply(q_t, quat_from_axis_angle(w, n * dt)))
        q_meas = quat_from_euler_zyx(meas.roll_rad, meas.pitch_rad, meas.yaw_rad)
        err = quat_to_rotation_vector(quat_multiply(quat_conjugate(q_meas), q_t))
        inertia = self.airframe.inertia_diag()
        bw = self.config.rate_loop_bandwidth_rad_s
        kp = model.angle_p_1_s
        tq = cmd.torque_frd_nm
        want = [rates[i] + tq[i] / (inertia[i] * bw[i]) - kp[i] * err[i] for i in range(3)]
        acc = model.accel_max_rad_s2
        period_s = 1.0 / self.config.control_rate_hz
        if acc is not None:  # the vehicle slews it so: keep the copy true
            for i in range(3):
                step = acc[i] * period_s
                want[i] = self._sent_rate[i] + max(-step, min(step, want[i] - self._sent_rate[i]))
        self.onboard_q, self._sent_us = q_t, stamp_us
        self._sent_rate = (want[0], want[1], want[2])
        thrust = self.config.attitude_thrust
        if thrust is None:
            thrust = self.hover_thrust_n / (4.0 * self.airframe.motor_max_thrust_n)
        return self.encoder.encode(
            codec.SetAttitudeTarget(
                stamp_us // 1000,
                (1.0, 0.0, 0.0, 0.0),
                self._sent_rate,
                thrust,
                codec.ATTITUDE_TARGET_IGNORE_ATTITUDE,
                self.config.target_system,
                self.config.target_component,
            )
        )


class OnboardTargetSession(BridgeSession):
    """The bridge session whose control loop is ``OnboardTargetLoop``; ``onboard``,
    ``onboard_q`` and ``start_target`` are the loop's."""

    def _make_control(
        self,
        config: SessionConfig,
        controller: Controller,
        reference_at: Callable[[float], Vec3],
        airframe: Airframe,
        torque_limit_nm: Vec3,
        encoder: codec.Encoder,
        reference_rate_at: Callable[[float], Vec3] | None,
    ) -> ControlLoop:
        return OnboardTargetLoop(
            config, controller, reference_at, airframe, torque_limit_nm, encoder, reference_rate_at
        )

    def _loop(self) -> OnboardTargetLoop:
        loop = self.control
        assert isinstance(loop, OnboardTargetLoop)
        return loop

    @property
    def onboard(self) -> OnboardTarget | None:
        return self._loop().onboard

    @onboard.setter
    def onboard(self, model: OnboardTarget | None) -> None:
        self._loop().onboard = model

    @property
    def onboard_q(self) -> Quat | None:
        return self._loop().onboard_q

    def start_target(self, q0: Quat) -> None:
        self._loop().start_target(q0)


class AttitudeSetpointSession(BridgeSession):
    """The bridge session of the yardstick (``AttitudeSetpointLoop``)."""

    def _make_control(
        self,
        config: SessionConfig,
        controller: Controller,
        reference_at: Callable[[float], Vec3],
        airframe: Airframe,
        torque_limit_nm: Vec3,
        encoder: codec.Encoder,
        reference_rate_at: Callable[[float], Vec3] | None,
    ) -> ControlLoop:
        return AttitudeSetpointLoop(
            config, controller, reference_at, airframe, torque_limit_nm, encoder, reference_rate_at
        )
