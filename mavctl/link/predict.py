"""Latency compensation: fly on the state the vehicle will have when the command lands.

Over a link with delay and jitter each telemetry sample is some milliseconds old when it
arrives, and the command computed from it takes some milliseconds more to reach the
vehicle. A sliding-mode controller that acts on old samples chatters with an amplitude
that grows with that delay. ``LatencyPredictor`` (sans I/O, no clocks of its own) takes
the sample's own time and the time it arrived, and predicts the attitude and body rates
at the moment the command it is about to compute will act, from the nominal rigid body
and the torques the bridge has already commanded. docs/link.md, "Latency compensation",
has the decisions and the measurements.

Age of a sample. The vehicle stamps each sample with its own clock and the bridge reads
its own: ``now − stamp`` is the clock offset plus the one-way delay. The offset is not
known, so the predictor keeps the smallest ``now − stamp`` seen (the offset plus the
smallest delay), allowed to rise by ``drift`` seconds per second so that it follows the
clocks; a sample's *age* is how much later than that floor it arrived. The floor is the
fastest delivery seen, so ages are measured against the link's best case: a fixed part of
the delay that every datagram shares (propagation, the peer's processing) is not seen.

Command delay. The bridge cannot see how long its command takes to arrive. The predictor
assumes the link is symmetric: the command arrives after the mean age of recent samples
(an exponential mean over about ``mean_samples`` fresh samples), unless ``command_delay_s``
is given. The age it averages is the *link's*: the adapter passes the time the datagram
arrived at the bridge's socket, so time a sample waited in the bridge's own receive queue
(a starved bridge) is not taken for link delay; and the estimate is bounded by
``max_command_delay_s`` whatever the ages (a link slower than that is not one to fly on
predictions over; the session stops predicting when it falls behind, docs/link.md).

Prediction. The target time is ``T = now − floor + command delay`` on the vehicle's clock
(monotonic in ``now``). From the sample's time to T the nominal rigid body
(ω̇ = J⁻¹(τ − ω × Jω), Θ̇ = H⁻¹ω) is integrated in steps of at most ``max_step_s`` with
the torque each earlier command applies from its own estimated arrival; disturbances and
the vehicle's motor lag are not modelled.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from mavctl.frames import Vec3, euler_rates_from_body_rates


@dataclass(frozen=True, slots=True)
class PredictorConfig:
    drift: float = 1e-4  # s/s the offset floor may rise (clock drift, route changes)
    mean_samples: int = 500  # the mean sample age weighs about this many recent samples
    command_delay_s: float | None = None  # None: the mean sample age (symmetric link)
    max_command_delay_s: float = 0.05  # the estimated command delay never exceeds this
    max_horizon_s: float = 0.25  # never predict further than this (the stale timeout)
    max_step_s: float = 0.001  # integration step
    min_horizon_s: float = 1e-6  # below this the sample is used as it is

    def __post_init__(self) -> None:
        if not (0.0 <= self.drift < 0.01):
            raise ValueError("latency compensation drift must be in [0, 0.01) s/s")
        if not (1 <= self.mean_samples <= 1_000_000):
            raise ValueError("latency compensation mean_samples must be in [1, 1000000]")
        if self.command_delay_s is not None and not (0.0 <= self.command_delay_s <= 1.0):
            raise ValueError("latency compensation command delay must be in [0, 1] s")
        if not (0.0 <= self.max_command_delay_s <= 1.0):
            raise ValueError("latency compensation max command delay must be in [0, 1] s")
        if not (0.0 < self.max_horizon_s <= 1.0):
            raise ValueError("latency compensation horizon must be in (0, 1] s")
        if not (0.0 < self.max_step_s <= 0.01):
            raise ValueError("latency compensation step must be in (0, 0.01] s")


@dataclass(slots=True)
class PredictorStats:
    samples: int = 0
    predicted: int = 0  # samples whose state was moved forward
    horizon_sum_s: float = 0.0
    horizon_max_s: float = 0.0
    clipped: int = 0  # horizon limited to max_horizon_s
    failed: int = 0  # no prediction possible (through pitch ±90°, non-finite): used as is

    @property
    def horizon_mean_s(self) -> float:
        return self.horizon_sum_s / self.predicted if self.predicted else 0.0


class LatencyPredictor:
    def __init__(self, inertia_kgm2: Vec3, config: PredictorConfig | None = None) -> None:
        self.config = config if config is not None else PredictorConfig()
        self.inertia = inertia_kgm2
        self.stats = PredictorStats()
        self._floor: float | None = None  # smallest now − stamp, drifting up
        self._floor_now = 0.0
        self._mean_age = 0.0
        self._last_target: float | None = None
        # (vehicle time from which it acts, torque) of the commands sent, oldest first
        self._commands: deque[tuple[float, Vec3]] = deque(maxlen=256)

    def observe(self, now_s: float, stamp_s: float) -> float:
        """Take a fresh sample's arrival (``now_s``: when it reached the bridge's socket,
        not when the bridge got to it); return its age (s) against the floor."""
        cfg = self.config
        offset = now_s - stamp_s
        floor = self._floor
        if floor is None:
            floor = offset
        else:
            floor += cfg.drift * (now_s - self._floor_now)
            if offset < floor:
                floor = offset
        self._floor = floor
        self._floor_now = now_s
        age = offset - floor
        n = self.stats.samples + 1
        # a running mean over the first samples, then an exponential one
        k = 1.0 / n if n < cfg.mean_samples else 1.0 / cfg.mean_samples
        self._mean_age += k * (age - self._mean_age)
        self.stats.samples = n
        return age

    def command_delay_s(self) -> float:
        cfg = self.config
        d = cfg.command_delay_s
        if d is not None:
            return d
        mean = self._mean_age
        return mean if mean < cfg.max_command_delay_s else cfg.max_command_delay_s

    def target_s(self, now_s: float) -> float:
        """Vehicle time at which a command sent now is expected to act; it never goes back
        (a lower floor or a shorter mean delay cannot move the controller's time back)."""
        floor = self._floor if self._floor is not None else 0.0
        target = now_s - floor + self.command_delay_s()
        last = self._last_target
        if last is not None and target <= last:
            target = last + 1e-6
        self._last_target = target
        return target

    def commanded(self, acts_from_s: float, torque_nm: Vec3) -> None:
        """Record a command sent, acting on the vehicle from ``acts_from_s`` (its time)."""
        cmds = self._commands
        while cmds and cmds[-1][0] >= acts_from_s:
            cmds.pop()  # an earlier estimate that this one overtakes
        cmds.append((acts_from_s, torque_nm))

    def forget(self) -> None:
        """After a gap: the commands of before it no longer act."""
        self._commands.clear()

    def predict(
        self, stamp_s: float, angles_rad: Vec3, rates_rad_s: Vec3, target_s: float
    ) -> tuple[Vec3, Vec3, float]:
        """The state at ``target_s`` from the sample at ``stamp_s``; and the horizon used."""
        cfg = self.config
        horizon = target_s - stamp_s
        if horizon < cfg.min_horizon_s:
            return angles_rad, rates_rad_s, 0.0  # nothing to predict (or clock rounding)
        st = self.stats
        if horizon > cfg.max_horizon_s:
            horizon = cfg.max_horizon_s
            st.clipped += 1
        cmds = self._commands
        while len(cmds) > 1 and cmds[1][0] <= stamp_s:
            cmds.popleft()  # superseded before this sample: never needed again
        try:
            out = self._integrate(stamp_s, angles_rad, rates_rad_s, stamp_s + horizon)
        except (ValueError, OverflowError):  # through pitch ±90°: no prediction
            out = None
        if out is None or not all(math.isfinite(v) for v in out[0] + out[1]):
            st.failed += 1
            return angles_rad, rates_rad_s, 0.0
        st.predicted += 1
        st.horizon_sum_s += horizon
        if horizon > st.horizon_max_s:
            st.horizon_max_s = horizon
        return out[0], out[1], horizon

    def _integrate(
        self, stamp_s: float, angles_rad: Vec3, rates_rad_s: Vec3, end: float
    ) -> tuple[Vec3, Vec3]:
        cmds = self._commands
        cfg = self.config
        ix, iy, iz = self.inertia
        roll, pitch, yaw = angles_rad
        p, q, r = rates_rad_s
        t = stamp_s
        k = 0
        n = len(cmds)
        torque: Vec3 = (0.0, 0.0, 0.0)
        max_step = cfg.max_step_s
        while True:
            while k < n and cmds[k][0] <= t:  # the command acting from t on
                torque = cmds[k][1]
                k += 1
            if t >= end:
                return (roll, pitch, yaw), (p, q, r)
            nxt = end if end - t <= max_step else t + max_step
            if k < n and cmds[k][0] < nxt:
                nxt = cmds[k][0]
            dt = nxt - t
            if dt > 0.0:
                tx, ty, tz = torque
                # body rates: J dω/dt = τ − ω × Jω  (diagonal J)
                dp = (tx - (iz - iy) * q * r) / ix
                dq = (ty - (ix - iz) * r * p) / iy
                dr = (tz - (iy - ix) * p * q) / iz
                p1, q1, r1 = p + dp * dt, q + dq * dt, r + dr * dt
                mid = (0.5 * (p + p1), 0.5 * (q + q1), 0.5 * (r + r1))
                droll, dpitch, dyaw = euler_rates_from_body_rates(roll, pitch, mid)
                roll += droll * dt
                pitch += dpitch * dt
                yaw += dyaw * dt
                p, q, r = p1, q1, r1
            t = nxt
