"""The plant of N vehicles as arrays: the derivative, RK4 and the sensors of the scalar path.

Every expression is written in the same order of floating-point operations as
``sitl_plant.dynamics`` / ``sitl_plant.integrator`` / ``sitl_plant.sensors`` /
``mavctl.frames``, element by element, so each vehicle's numbers are the scalar path's
(numpy's +, -, *, / and sqrt are correctly rounded like Python's; its sin, cos, atan2 and
arcsin call the same libm on machines without AVX-512 SVML dispatch, and differ by at most
an ulp where they do). A vehicle whose state stops being finite is marked ``blown`` and
taken off the batch (the caller flies it on the scalar path to learn what went wrong).
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from mavctl.airframe import thrust_coefficient_n_s2
from mavctl.frames import quat_from_euler_zyx
from sitl_plant.dynamics import hover_motor_thrusts_n
from sitl_plant.integrator import step_count
from sitl_plant.params import PlantParams
from sitl_plant.scenario import Scenario

F64 = npt.NDArray[np.float64]
B = npt.NDArray[np.bool_]
GIMBAL_LOCK_COS2 = 1e-16  # mavctl.frames._GIMBAL_LOCK_COS2
PI = math.pi
TWO_PI = 2.0 * math.pi
# omega x h = (q hz - r hy, r hx - p hz, p hy - q hx): rows picked from (p, q, r) and h
_CROSS_A = [1, 2, 0]
_CROSS_B = [2, 0, 1]
# q_dot = 0.5 q * (0, omega), per row a1 b1 + a2 b2 - a3 b3, with the quaternion rows
# extended by -qx, -qy (indices 4, 5) so that row 0, (-qx p - qy q) - qz r, fits the pattern
_Q1 = [4, 0, 0, 0]
_W1 = [0, 0, 1, 2]
_Q2 = [5, 2, 3, 1]
_W2 = [1, 2, 0, 1]
_Q3 = [3, 3, 1, 2]
_W3 = [2, 1, 2, 0]


def wrap_pi(a: F64) -> F64:
    """``mavctl.frames.wrap_pi`` element-wise (the same fmod steps)."""
    inside = (a >= -PI) & (a < PI)
    if bool(inside.all()):
        return a
    w = np.fmod(a + PI, TWO_PI)
    neg = w < 0.0
    w = np.where(neg, w + TWO_PI, w)
    w = np.where(neg & (w >= TWO_PI), 0.0, w)
    return np.where(inside, a, w - PI)


def euler_zyx(qw: F64, qx: F64, qy: F64, qz: F64) -> tuple[F64, F64, F64]:
    """``mavctl.frames.euler_zyx_from_quat`` element-wise."""
    roll_sin = 2.0 * (qw * qx + qy * qz)
    roll_cos = 1.0 - 2.0 * (qx * qx + qy * qy)
    s = 2.0 * (qw * qy - qz * qx)
    s = np.where(s > 1.0, 1.0, np.where(s < -1.0, -1.0, s))
    pitch = np.arcsin(s)
    roll = np.arctan2(roll_sin, roll_cos)
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    lock = roll_sin * roll_sin + roll_cos * roll_cos < GIMBAL_LOCK_COS2
    if bool(lock.any()):
        yaw_lock = np.arctan2(2.0 * (qw * qz - qx * qy), 1.0 - 2.0 * (qx * qx + qz * qz))
        roll = np.where(lock, 0.0, roll)
        yaw = np.where(lock, yaw_lock, yaw)
    return roll, pitch, yaw


def _col(values: Sequence[float]) -> F64:
    return np.array(values, dtype=np.float64)


def _mask(values: Sequence[bool]) -> bool | B:
    """A flag shared by every vehicle as a Python bool, else a per-vehicle mask."""
    if all(values):
        return True
    if not any(values):
        return False
    return np.array(values, dtype=bool)


class BatchPlant:
    """The state and constants of N plants (``PlantParams`` each), one control period per step.

    ``use_motors``: motor mode (thrust commands, limits, lag) for every vehicle, else ideal
    torque for every vehicle (the motor thrust states are then constant and not integrated).
    """

    def __init__(
        self,
        params: Sequence[PlantParams],
        scenarios: Sequence[Scenario],
        use_motors: bool,
        period_s: float,
    ) -> None:
        n = len(params)
        self.n = n
        self.use_motors = use_motors
        rates = {p.physics_rate_hz for p in params}
        if len(rates) != 1:
            raise ValueError("every vehicle of a batch needs the same physics rate")
        self.substeps = step_count(period_s, rates.pop())
        self.dt_s = period_s / self.substeps if self.substeps else 0.0
        inertia = [p.inertia_kgm2() for p in params]
        inverse = [p.inertia_inverse() for p in params]
        self.i = [[_col([m[a][b] for m in inertia]) for b in range(3)] for a in range(3)]
        self.j = [[_col([m[a][b] for m in inverse]) for b in range(3)] for a in range(3)]
        mixers = [p.mixer() for p in params]
        self.mix = [[_col([m[row][k] for m in mixers]) for k in range(4)] for row in range(3)]
        self.fmax = _col([p.airframe.motor_max_thrust_n for p in params])
        self.k_lag = _col([1.0 / p.airframe.motor_time_constant_s for p in params])
        self.body_gyroscopic = _mask([p.body_gyroscopic for p in params])
        self.propeller_gyroscopic = _mask([p.propeller_gyroscopic for p in params])
        self.aero_friction = _mask([p.aero_friction for p in params])
        self.motor_lag = _mask([p.motor_lag for p in params])
        self.rotor_inertia = _col([p.airframe.rotor_inertia_kgm2 for p in params])
        self.spin = [_col([p.spin_directions()[k] for p in params]) for k in range(4)]
        self.inv_kf = _col([1.0 / thrust_coefficient_n_s2(p.airframe) for p in params])
        self.k_aero = [_col([p.aero_friction_nm_s2[a] for p in params]) for a in range(3)]
        self.gravity = _col([p.airframe.gravity_m_s2 for p in params])
        # the same numbers stacked by column, for the row-wise expressions of _rates
        self.i_cols = [np.array([self.i[a][b] for a in range(3)]) for b in range(3)]
        self.j_cols = [np.array([self.j[a][b] for a in range(3)]) for b in range(3)]
        self.mix_cols = [np.array([self.mix[row][k] for row in range(3)]) for k in range(4)]
        self.k_aero_rows = np.array(self.k_aero)
        # state: rows qw qx qy qz p q r (f1 f2 f3 f4 in motor mode)
        rows = 11 if use_motors else 7
        x = np.zeros((rows, n))
        motors = np.zeros((4, n))
        for v, (sc, p) in enumerate(zip(scenarios, params, strict=True)):
            roll, pitch, yaw = sc.initial_rad
            x[0:4, v] = quat_from_euler_zyx(roll, pitch, yaw)
            motors[:, v] = hover_motor_thrusts_n(p)
        if use_motors:
            x[7:11] = motors
        self.x = x
        self.blown = np.zeros(n, dtype=bool)
        # vehicles whose first trouble was the RK4 quaternion check, and the norm it saw:
        # the scalar path raises there (sitl_plant.integrator), with that norm in its message
        self.degenerated = np.zeros(n, dtype=bool)
        self.degenerate_norm = np.zeros(n)
        # the held input of the period (set by the engine before each step)
        self.torque = np.zeros((3, n))
        self.motor_cmd = np.zeros((4, n))
        self.disturbance = np.zeros((3, n))

    # -- derivative -------------------------------------------------------------------

    def _rates(self, x: F64) -> F64:
        # Rows are stacked where the scalar code repeats one expression per axis, so one
        # numpy operation does three (or four) of its scalar ones, element by element.
        w = x[4:7]
        p, q, r = x[4], x[5], x[6]
        bg = self.body_gyroscopic
        if bg is False:
            m = 0.0 + self.disturbance
        else:
            ic0, ic1, ic2 = self.i_cols
            h = ic0 * p + ic1 * q + ic2 * r  # (hx, hy, hz) = I omega
            g = -(w[_CROSS_A] * h[_CROSS_B] - w[_CROSS_B] * h[_CROSS_A])  # -(omega x I omega)
            if bg is not True:
                g = np.where(bg, g, 0.0)
            m = g + self.disturbance
        out = np.empty_like(x)
        if self.use_motors:
            c = self.motor_cmd  # already clamped to [0, fmax] (as integrate() does)
            lag = self.motor_lag
            if lag is True:
                f = x[7:11]
                out[7:11] = (c - f) * self.k_lag
            elif lag is False:
                f = c
                out[7:11] = 0.0
            else:
                f = np.where(lag, x[7:11], c)
                out[7:11] = np.where(lag, (c - x[7:11]) * self.k_lag, 0.0)
            f1, f2, f3, f4 = f[0], f[1], f[2], f[3]
            mc = self.mix_cols
            m = m + (mc[0] * f1 + mc[1] * f2 + mc[2] * f3 + mc[3] * f4)
            pg = self.propeller_gyroscopic
            if pg is not False:
                total = np.zeros(self.n)
                for s, fi in zip(self.spin, (f1, f2, f3, f4), strict=True):
                    root = np.sqrt(np.maximum(fi, 0.0) * self.inv_kf)
                    total = np.where(fi > 0.0, total + s * root, total)
                ir = self.rotor_inertia * total
                mx, my, mz = m[0], m[1], m[2]
                if pg is True:
                    mx = mx + ir * q
                    my = my - ir * p
                else:
                    mx = np.where(pg, mx + ir * q, mx)
                    my = np.where(pg, my - ir * p, my)
                m = np.array([mx, my, mz])
        else:
            m = m + self.torque
        af = self.aero_friction
        if af is not False:
            a = m - self.k_aero_rows * w * np.abs(w)
            m = a if af is True else np.where(af, a, m)
        qe = np.concatenate((x[0:4], -x[1:3]))  # qw qx qy qz -qx -qy
        we = x[4:7]
        out[0:4] = 0.5 * (qe[_Q1] * we[_W1] + qe[_Q2] * we[_W2] - qe[_Q3] * we[_W3])
        jc0, jc1, jc2 = self.j_cols
        out[4:7] = jc0 * m[0] + jc1 * m[1] + jc2 * m[2]
        return out

    def step(self) -> None:
        """Integrate one control period with the held input (``integrate`` of the scalar path)."""
        if self.use_motors:
            c = self.motor_cmd
            bad = ~np.isfinite(c).all(axis=0)
            c = np.where(c < 0.0, 0.0, np.where(c > self.fmax, self.fmax, c))
            self.motor_cmd = c
            lag = self.motor_lag
            if lag is False:
                self.x[7:11] = c
            elif lag is not True:
                self.x[7:11] = np.where(lag, self.x[7:11], c)
        else:
            bad = ~np.isfinite(self.torque).all(axis=0)
        bad |= ~np.isfinite(self.disturbance).all(axis=0)
        if bad.any():
            self.blown |= bad
        dt = self.dt_s
        h2 = 0.5 * dt
        h6 = dt / 6.0
        x = self.x
        for _ in range(self.substeps):
            a = self._rates(x)
            b = self._rates(x + h2 * a)
            c2 = self._rates(x + h2 * b)
            d = self._rates(x + dt * c2)
            y = x + h6 * (a + 2.0 * (b + c2) + d)
            qw, qx, qy, qz = y[0], y[1], y[2], y[3]
            with np.errstate(invalid="ignore", over="ignore"):
                norm = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            ok = (norm > 0.0) & np.isfinite(norm)
            if not ok.all():
                new = ~ok & ~self.blown
                if new.any():
                    self.degenerated |= new
                    self.degenerate_norm = np.where(new, norm, self.degenerate_norm)
                self.blown |= ~ok
                norm = np.where(ok, norm, 1.0)
            inv_n = 1.0 / norm
            y[0:4] = y[0:4] * inv_n
            x = y
        self.x = x

    # -- sensors ----------------------------------------------------------------------

    def true_reading(self) -> tuple[F64, F64, F64, F64, F64, F64]:
        """The exact sensor path: Euler angles of the attitude and the body rates."""
        x = self.x
        roll, pitch, yaw = euler_zyx(x[0], x[1], x[2], x[3])
        return roll, pitch, yaw, x[4], x[5], x[6]


class SensorNoiseTable:
    """Each noisy vehicle's sensor draws for the whole flight, from its own
    ``random.Random(seed)`` in the scalar path's order (attitude x, y, z, then gyro x, y, z
    per sample), so every vehicle's noise is its scalar run's, whatever the batch."""

    def __init__(self, scenarios: Sequence[Scenario], samples: int) -> None:
        n = len(scenarios)
        self.att_sd = _col([s.sensors.attitude_noise_rad for s in scenarios])
        self.gyro_sd = _col([s.sensors.gyro_noise_rad_s for s in scenarios])
        bias = [s.sensors.gyro_bias_rad_s for s in scenarios]
        self.bias = [_col([b[a] for b in bias]) for a in range(3)]
        self.has_bias = np.array([b != (0.0, 0.0, 0.0) for b in bias])
        self.has_att = self.att_sd > 0.0
        self.has_gyro = self.gyro_sd > 0.0
        self.active = bool((self.has_att | self.has_gyro | self.has_bias).any())
        self.att = np.zeros((samples, 3, n))
        self.gyro = np.zeros((samples, 3, n))
        for v, sc in enumerate(scenarios):
            if not (self.has_att[v] or self.has_gyro[v]):
                continue
            g = random.Random(sc.sensors.seed).gauss
            a_sd, g_sd = float(self.att_sd[v]), float(self.gyro_sd[v])
            for k in range(samples):
                if self.has_att[v]:
                    self.att[k, :, v] = (g(0.0, a_sd), g(0.0, a_sd), g(0.0, a_sd))
                if self.has_gyro[v]:
                    self.gyro[k, :, v] = (g(0.0, g_sd), g(0.0, g_sd), g(0.0, g_sd))

    def reading(self, plant: BatchPlant, k: int) -> tuple[F64, F64, F64, F64, F64, F64]:
        """``SensorModel.measure`` element-wise, with sample ``k``'s draws."""
        x = plant.x
        qw, qx, qy, qz = x[0], x[1], x[2], x[3]
        ex, ey, ez = self.att[k]
        angle = np.sqrt(ex * ex + ey * ey + ez * ez)
        rot = self.has_att & (angle > 0.0)
        if bool(rot.any()):
            safe = np.where(rot, angle, 1.0)
            kk = np.sin(0.5 * safe) / safe
            bw, bx, by, bz = np.cos(0.5 * safe), ex * kk, ey * kk, ez * kk
            mw = qw * bw - qx * bx - qy * by - qz * bz
            mx = qw * bx + qx * bw + qy * bz - qz * by
            my = qw * by - qx * bz + qy * bw + qz * bx
            mz = qw * bz + qx * by - qy * bx + qz * bw
            nrm = np.sqrt(mw * mw + mx * mx + my * my + mz * mz)
            bad = rot & ~((nrm != 0.0) & np.isfinite(nrm))
            if bool(bad.any()):
                plant.blown |= bad
                nrm = np.where(bad, 1.0, nrm)
            qw = np.where(rot, mw / nrm, qw)
            qx = np.where(rot, mx / nrm, qx)
            qy = np.where(rot, my / nrm, qy)
            qz = np.where(rot, mz / nrm, qz)
        p, q, r = x[4], x[5], x[6]
        hb = self.has_bias
        p = np.where(hb, p + self.bias[0], p)
        q = np.where(hb, q + self.bias[1], q)
        r = np.where(hb, r + self.bias[2], r)
        hg = self.has_gyro
        gx, gy, gz = self.gyro[k]
        p = np.where(hg, p + gx, p)
        q = np.where(hg, q + gy, q)
        r = np.where(hg, r + gz, r)
        roll, pitch, yaw = euler_zyx(qw, qx, qy, qz)
        return roll, pitch, yaw, p, q, r
