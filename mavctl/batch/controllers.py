"""Every attitude controller for N vehicles at once, as arrays.

Each batched controller is built from the scalar controllers ``make_controller`` makes (one
per vehicle, with that vehicle's options), and reads their parameter dataclasses and the
constants they derive at construction (torque limits, the PID's output mapping), so a
changed default or mapping reaches the batch without being copied here. The update is the
scalar ``update`` written element-wise, in the same order of floating-point operations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from mavctl.batch.plant import F64, B, wrap_pi
from mavctl.control import pid as pidmod
from mavctl.control.aqcsm import AqcsmController
from mavctl.control.pid import PidController
from mavctl.control.smc import SmcController

NAN = math.nan


class Blown(Exception):
    """Internal: an input the scalar path refuses (raise there) reached a vehicle."""


def _cols(rows: Sequence[Sequence[float]]) -> list[F64]:
    """Per axis, the per-vehicle values of 3-tuples."""
    return [np.array([row[a] for row in rows], dtype=np.float64) for a in range(3)]


def _one(values: Sequence[Any], what: str) -> Any:
    first = values[0]
    if any(v != first for v in values):
        raise ValueError(f"a batch needs one {what} for every vehicle")
    return first


def euler_rates(roll: F64, pitch: F64, p: F64, q: F64, r: F64, blown: B) -> tuple[F64, F64, F64]:
    """``mavctl.frames.euler_rates_from_body_rates``; vehicles at pitch ±90° are marked."""
    cf, sf = np.cos(roll), np.sin(roll)
    ct, st = np.cos(pitch), np.sin(pitch)
    singular = np.abs(ct) < 1e-9
    if bool(singular.any()):
        blown |= singular
        ct = np.where(singular, 1.0, ct)
    tt = st / ct
    return p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct


def body_rates(roll: F64, pitch: F64, dr: F64, dp: F64, dy: F64) -> tuple[F64, F64, F64]:
    """``mavctl.frames.body_rates_from_euler_rates``."""
    cf, sf = np.cos(roll), np.sin(roll)
    ct, st = np.cos(pitch), np.sin(pitch)
    return dr - st * dy, cf * dp + ct * sf * dy, -sf * dp + ct * cf * dy


def qc_ratio(sigma_dot: F64, sigma: F64, beta: F64) -> F64:
    root = beta * np.sqrt(np.abs(sigma))
    den = np.abs(sigma_dot) + root
    zero = den == 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (sigma_dot + np.copysign(root, sigma)) / np.where(zero, 1.0, den)
    return np.where(zero, 0.0, out)


def solve_tde(f_hat: F64, b: F64, alpha: F64, sigma: F64, beta: F64) -> F64:
    g = np.copysign(beta * np.sqrt(np.abs(sigma)), sigma)
    a = np.abs(g)
    k = b * alpha
    tol = 1e-9 * np.maximum(1.0, alpha)
    c = f_hat * a - k * g
    p1 = f_hat - a - k
    disc1 = p1 * p1 + 4.0 * c
    r1 = np.sqrt(np.where(disc1 >= 0.0, disc1, 0.0))
    p2 = f_hat + a + k
    disc2 = p2 * p2 - 4.0 * c
    r2 = np.sqrt(np.where(disc2 >= 0.0, disc2, 0.0))
    fallback = f_hat / b
    u = np.where(fallback > alpha, alpha, np.where(fallback < -alpha, -alpha, fallback))
    found = np.zeros(f_hat.shape, dtype=bool)
    y1, y2 = 0.5 * (p1 + r1), 0.5 * (p1 - r1)
    y3, y4 = 0.5 * (p2 - r2), 0.5 * (p2 + r2)
    for y, valid in (
        (y1, (disc1 >= 0.0) & (y1 >= 0.0)),
        (y2, (disc1 >= 0.0) & (y2 >= 0.0)),
        (y3, (disc2 >= 0.0) & (y3 < 0.0)),
        (y4, (disc2 >= 0.0) & (y4 < 0.0)),
    ):
        cand = (f_hat - y) / b
        ok = valid & ~found & (np.abs(cand - alpha * qc_ratio(y, sigma, beta)) <= tol)
        u = np.where(ok, cand, u)
        found |= ok
    return u


class BatchAqcsm:
    def __init__(self, controllers: Sequence[AqcsmController]) -> None:
        prms = [c.params for c in controllers]
        self.variant = _one([p.variant for p in prms], "AQCSM variant")
        self.full = _one([p.kinematics for p in prms], "AQCSM kinematics") == "full"
        self.adapt = _one([p.adapt for p in prms], "AQCSM adapt setting")
        self.lam = _cols([p.lambda_ for p in prms])
        self.beta = _cols([p.beta for p in prms])
        self.limit = _cols([c.context.torque_limit_nm for c in controllers])
        self.alpha_lo = _cols([p.alpha_min for p in prms])
        self.alpha_hi = _cols([p.alpha_max for p in prms])
        self.omega_bar = _cols([p.omega_bar for p in prms])
        self.epsilon = _cols([p.epsilon for p in prms])
        self.eta = _cols([p.eta for p in prms])
        self.b = _cols([c.b_bar for c in controllers])  # the controller's own b̄ (b_bar_scale / I)
        self.max_step_s = np.array(
            [
                p.max_step_periods / c.context.control_rate_hz
                for p, c in zip(prms, controllers, strict=True)
            ]
        )
        n = len(controllers)
        self.alpha = _cols([p.alpha0 for p in prms])
        self.u = [np.zeros(n) for _ in range(3)]
        self.sigma_prev: list[F64] | None = None
        self.t_prev: float | None = None
        self.ref_prev: list[F64] | None = None
        self.sigma_dot = [np.zeros(n) for _ in range(3)]
        self.sat = [np.zeros(n, dtype=bool) for _ in range(3)]

    def update(
        self, now_s: float, m: Sequence[F64], ref: F64, ref_rate: F64, blown: B
    ) -> tuple[list[F64], list[F64]]:
        roll, pitch, yaw, p, q, r = m
        dtheta = euler_rates(roll, pitch, p, q, r, blown) if self.full else (p, q, r)
        e = (ref[0] - roll, ref[1] - pitch, wrap_pi(ref[2] - yaw))
        dt = 0.0 if self.t_prev is None else now_s - self.t_prev
        first = self.sigma_prev is None or dt <= 0.0
        h = np.where(dt <= self.max_step_s, dt, self.max_step_s)
        # tde and direct: the reference's jump beyond its own rate is left out of σ̇
        ref_now = [ref[0], ref[1], ref[2]]
        ref_prev = self.ref_prev
        self.ref_prev = ref_now
        unkick = self.variant != "integral" and ref_prev is not None and not first
        sigmas = []
        for i in range(3):
            sigma = ref_rate[i] - dtheta[i] + self.lam[i] * e[i]
            sigmas.append(sigma)
            if first or self.sigma_prev is None:
                sigma_dot = np.zeros_like(sigma)
            else:
                sigma_dot = (sigma - self.sigma_prev[i]) / dt
            if unkick and ref_prev is not None:
                jump = ref_now[i] - ref_prev[i]
                if i == 2:
                    jump = wrap_pi(jump)
                jump = jump - ref_rate[i] * dt
                sigma_dot = sigma_dot - self.lam[i] * jump / dt
            alpha = self.alpha[i]
            beta = self.beta[i]
            if self.variant == "integral":
                u = self.u[i]
                if not first:
                    u = u + h * alpha * qc_ratio(sigma_dot, sigma, beta)
            elif self.variant == "tde":
                b = self.b[i]
                if first:
                    u = alpha * qc_ratio(np.zeros_like(sigma), sigma, beta)
                else:
                    u = solve_tde(sigma_dot + b * self.u[i], b, alpha, sigma, beta)
            else:
                u = alpha * qc_ratio(sigma_dot, sigma, beta)
            limit = self.limit[i]
            hi = u > limit
            lo = u < -limit
            u = np.where(hi, limit, np.where(lo, -limit, u))
            self.u[i] = u
            self.sat[i] = hi | lo
            self.sigma_dot[i] = sigma_dot
            if self.adapt and not first:
                abs_s = np.abs(sigma)
                lo_a = self.alpha_lo[i]
                rate = np.where(
                    alpha > lo_a,
                    self.omega_bar[i] * abs_s * np.where(abs_s > self.epsilon[i], 1.0, -1.0),
                    self.eta[i],
                )
                alpha = alpha + h * rate
                hi_a = self.alpha_hi[i]
                self.alpha[i] = np.where(alpha < lo_a, lo_a, np.where(alpha > hi_a, hi_a, alpha))
        self.sigma_prev = sigmas
        self.t_prev = now_s
        return self.u, sigmas

    def columns(self) -> tuple[list[F64], list[B]]:
        """(α, saturated) per axis after the latest update."""
        return self.alpha, self.sat


class BatchSmc:
    def __init__(self, controllers: Sequence[SmcController]) -> None:
        prms = [c.params for c in controllers]
        self.boundary = _one([p.variant for p in prms], "SMC variant") == "boundary"
        self.lam = _cols([p.lambda_ for p in prms])
        self.gain = _cols([p.gain_nm for p in prms])
        self.phi = _cols([p.boundary_layer for p in prms])
        self.limit = _cols([c.torque_limit_nm for c in controllers])
        n = len(controllers)
        self.nan = [np.full(n, NAN) for _ in range(3)]
        self.sat = [np.zeros(n, dtype=bool) for _ in range(3)]

    def update(
        self, now_s: float, m: Sequence[F64], ref: F64, ref_rate: F64, blown: B
    ) -> tuple[list[F64], list[F64]]:
        roll, pitch, yaw, p, q, r = m
        dtheta = euler_rates(roll, pitch, p, q, r, blown)
        e = (ref[0] - roll, ref[1] - pitch, wrap_pi(ref[2] - yaw))
        torques, sigmas = [], []
        for i in range(3):
            sigma = ref_rate[i] - dtheta[i] + self.lam[i] * e[i]
            if self.boundary:
                s = sigma / self.phi[i]
                s = np.where(s > 1.0, 1.0, np.where(s < -1.0, -1.0, s))
            else:
                s = np.where(sigma > 0.0, 1.0, np.where(sigma < 0.0, -1.0, 0.0))
            u = self.gain[i] * s
            limit = self.limit[i]
            sat = np.abs(u) > limit
            u = np.where(sat, np.where(u > 0, limit, -limit), u)
            self.sat[i] = sat
            torques.append(u)
            sigmas.append(sigma)
        return torques, sigmas

    def columns(self) -> tuple[list[F64], list[B]]:
        return self.nan, self.sat


def _sqrt_controller(error: F64, p: F64, accel_max: F64, dt_s: float, simple: bool = False) -> F64:
    """``mavctl.control.pid.sqrt_controller`` element-wise. ``simple``: every vehicle has
    ``accel_max > 0`` and ``p != 0``, so only the square-root branch can be taken."""
    linear_dist = accel_max / (p * p)
    if simple:
        up = np.sqrt(2.0 * accel_max * (error - 0.5 * linear_dist))
        down = -np.sqrt(2.0 * accel_max * (-error - 0.5 * linear_dist))
        rate = np.where(error > linear_dist, up, np.where(error < -linear_dist, down, error * p))
    else:
        up = np.sqrt(np.maximum(2.0 * accel_max * (error - 0.5 * linear_dist), 0.0))
        down = -np.sqrt(np.maximum(2.0 * accel_max * (-error - 0.5 * linear_dist), 0.0))
        zero_p = np.copysign(np.sqrt(2.0 * accel_max * np.abs(error)), error)
        shaped = np.where(error > linear_dist, up, np.where(error < -linear_dist, down, error * p))
        rate = np.where(accel_max <= 0.0, error * p, np.where(p == 0.0, zero_p, shaped))
    if dt_s > 0.0:
        limit = np.abs(error) / dt_s
        rate = np.where(rate > limit, limit, np.where(rate < -limit, -limit, rate))
    return rate


def _shape_angle(
    error: F64, p: F64, accel_max: F64, rate_prev: F64, dt_s: float, simple: bool = False
) -> F64:
    """``shape_angle`` with ``p = 1 / max(input_tc_s, INPUT_TC_MIN_S)`` precomputed."""
    desired = _sqrt_controller(error, p, accel_max, dt_s, simple)
    delta = accel_max * dt_s
    hi = rate_prev + delta
    lo = rate_prev - delta
    limited = np.where(desired > hi, hi, np.where(desired < lo, lo, desired))
    return limited if simple else np.where(accel_max > 0.0, limited, desired)


def _ang_vel_limit(x: F64, y: F64, z: F64, rmax: F64, pmax: F64, ymax: F64) -> tuple[F64, F64, F64]:
    both = (rmax > 0.0) & (pmax > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        nx, ny = x / rmax, y / pmax
        length = np.sqrt(nx * nx + ny * ny)
        ex = nx * rmax / length
        ey = ny * pmax / length
    over = both & (length > 1.0)
    cx = np.where(rmax > 0.0, np.minimum(np.maximum(x, -rmax), rmax), x)
    cy = np.where(pmax > 0.0, np.minimum(np.maximum(y, -pmax), pmax), y)
    x2 = np.where(both, np.where(over, ex, x), cx)
    y2 = np.where(both, np.where(over, ey, y), cy)
    z2 = np.where(ymax > 0.0, np.minimum(np.maximum(z, -ymax), ymax), z)
    return x2, y2, z2


class BatchPid:
    def __init__(self, controllers: Sequence[PidController]) -> None:
        gains = [c.gains for c in controllers]
        n = len(controllers)
        self.n = n
        self.ff_enabled = np.array([g.rate_ff_enabled for g in gains])
        self.accel_max = _cols([c.accel_max_rad_s2 for c in controllers])
        self.accel_ok = (
            (self.accel_max[0] > 0.0) & (self.accel_max[1] > 0.0) & (self.accel_max[2] > 0.0)
        )
        self.angle_accel = _cols([c.angle_accel_rad_s2 for c in controllers])
        self.rate_max = _cols([c.rate_max_rad_s for c in controllers])
        self.rate_limited = np.array([c.rate_limited for c in controllers])
        self.any_rate_limited = bool(self.rate_limited.any())
        self.slew = np.array([c.slew_yaw_rad_s for c in controllers])
        self.input_p = np.array([1.0 / max(g.input_tc_s, pidmod.INPUT_TC_MIN_S) for g in gains])
        self.angle_p = _cols([(g.angle_roll_p, g.angle_pitch_p, g.angle_yaw_p) for g in gains])
        self.full_scale = _cols([c.full_scale_nm for c in controllers])
        self.torque_limit = _cols([c.torque_limit_nm for c in controllers])
        axes = [[g.rate_roll, g.rate_pitch, g.rate_yaw] for g in gains]
        self.rate_gains = [[a[i] for a in axes] for i in range(3)]

        def col(i: int, name: str) -> F64:
            return np.array([getattr(a, name) for a in self.rate_gains[i]], dtype=np.float64)

        self.kp = [col(i, "p") for i in range(3)]
        self.ki = [col(i, "i") for i in range(3)]
        self.kd = [col(i, "d") for i in range(3)]
        self.kff = [col(i, "ff") for i in range(3)]
        self.imax = [col(i, "imax") for i in range(3)]
        self.i_zero = [k == 0.0 for k in self.ki]
        self.filt = [[col(i, f) for f in ("filt_t_hz", "filt_e_hz", "filt_d_hz")] for i in range(3)]
        # Branches no vehicle of the batch can take are not computed (the values are equal).
        self.shaping_simple = bool(self.accel_ok.all())  # euler_accel_limit keeps them > 0
        self.angle_simple = [
            bool((k != 0.0).all() and (a > 0.0).all())
            for k, a in zip(self.angle_p, self.angle_accel, strict=True)
        ]
        self.all_ff = bool(self.ff_enabled.all())
        self.all_slew = bool((self.slew > 0.0).all())
        self.no_slew = bool((self.slew <= 0.0).all())
        self.no_i_zero = [not bool(z.any()) for z in self.i_zero]
        self.alphas: list[list[F64]] | None = None
        self.alphas_dt = -1.0
        self.last_time: float | None = None
        z = [np.zeros(n) for _ in range(3)]
        self.tgt = list(z)
        self.tgt_rate = [np.zeros(n) for _ in range(3)]
        self.f_target = [np.zeros(n) for _ in range(3)]
        self.f_error = [np.zeros(n) for _ in range(3)]
        self.f_deriv = [np.zeros(n) for _ in range(3)]
        self.integ = [np.zeros(n) for _ in range(3)]
        self.primed = False
        self.sat = [np.zeros(n, dtype=bool) for _ in range(3)]
        self.nan = [np.full(n, NAN) for _ in range(3)]

    def _lowpass(self, dt_s: float) -> list[list[F64]]:
        if self.alphas is None or abs(dt_s - self.alphas_dt) > pidmod.DT_CACHE_TOLERANCE_S:
            self.alphas_dt = dt_s
            self.alphas = [
                [
                    np.array([pidmod.lowpass_alpha(float(f), dt_s) for f in self.filt[i][j]])
                    for j in range(3)
                ]
                for i in range(3)
            ]
        return self.alphas

    def update(
        self, now_s: float, m: Sequence[F64], ref: F64, ref_rate: F64, blown: B
    ) -> tuple[list[F64], list[F64]]:
        roll, pitch, yaw, gx, gy, gz = m
        last = self.last_time
        if last is None:
            dt = 0.0
            tr, tp, ty = roll, pitch, yaw
            vr = vp = vy = np.zeros(self.n)
        else:
            dt = now_s - last
            if dt <= 0.0:
                raise Blown("repeated sample time")
            if dt > pidmod.MAX_DT_S:
                dt = pidmod.MAX_DT_S
            tr, tp, ty = self.tgt
            vr, vp, vy = self.tgt_rate
            tr = tr + vr * dt
            tp = tp + vp * dt
            ty = wrap_pi(ty + vy * dt)
        self.last_time = now_s
        ref_r, ref_p, ref_y = ref

        # 1. input shaping
        acc_r, acc_p, acc_y = self._euler_accel_limit(tr, tp)
        ip = self.input_p
        simple = self.shaping_simple
        svr = _shape_angle(wrap_pi(ref_r - tr), ip, acc_r, vr, dt, simple)
        svp = _shape_angle(wrap_pi(ref_p - tp), ip, acc_p, vp, dt, simple)
        svy = _shape_angle(wrap_pi(ref_y - ty), ip, acc_y, vy, dt, simple)
        slew = self.slew
        if not self.no_slew:
            slewed = np.where(svy > slew, slew, np.where(svy < -slew, -slew, svy))
            svy = slewed if self.all_slew else np.where(slew > 0.0, slewed, svy)
        if self.any_rate_limited:
            mr, mp, my = self.rate_max
            bx, by, bz = body_rates(tr, tp, svr, svp, svy)
            lx, ly, lz = _ang_vel_limit(bx, by, bz, mr, mp, my)
            er, ep, ey_ = euler_rates(tr, tp, lx, ly, lz, blown)
            rl = self.rate_limited
            svr, svp, svy = np.where(rl, er, svr), np.where(rl, ep, svp), np.where(rl, ey_, svy)
        if self.all_ff:
            vr, vp, vy = svr, svp, svy
        else:
            ff = self.ff_enabled
            tr = np.where(ff, tr, ref_r)
            tp = np.where(ff, tp, ref_p)
            ty = np.where(ff, ty, ref_y)
            vr = np.where(ff, svr, 0.0)
            vp = np.where(ff, svp, 0.0)
            vy = np.where(ff, svy, 0.0)
        self.tgt = [tr, tp, ty]
        self.tgt_rate = [vr, vp, vy]

        # 2. angle loop
        ex, ey, ez = body_rates(
            roll, pitch, wrap_pi(tr - roll), wrap_pi(tp - pitch), wrap_pi(ty - yaw)
        )
        a_r, a_p, a_y = self.angle_accel
        asim = self.angle_simple
        wx = _sqrt_controller(ex, self.angle_p[0], a_r, dt, asim[0])
        wy = _sqrt_controller(ey, self.angle_p[1], a_p, dt, asim[1])
        wz = _sqrt_controller(ez, self.angle_p[2], a_y, dt, asim[2])
        cy = pidmod.YAW_COUPLING_ERROR_MAX_RAD
        wx = wx + np.where(ey > cy, cy, np.where(ey < -cy, -cy, ey)) * gz
        wy = wy - np.where(ex > cy, cy, np.where(ex < -cy, -cy, ex)) * gz
        if self.any_rate_limited:
            mr, mp, my = self.rate_max
            lx, ly, lz = _ang_vel_limit(wx, wy, wz, mr, mp, my)
            rl = self.rate_limited
            wx, wy, wz = np.where(rl, lx, wx), np.where(rl, ly, wy), np.where(rl, lz, wz)
        fx, fy, fz = body_rates(roll, pitch, vr, vp, vy)
        thrust_error = np.sqrt(ex * ex + ey * ey)
        te = pidmod.THRUST_ERROR_ANGLE_RAD
        far = thrust_error > 2.0 * te
        mid = thrust_error > te
        scale = 1.0 - (thrust_error - te) / te
        wx_n = np.where(far, wx, np.where(mid, wx + fx * scale, wx + fx))
        wy_n = np.where(far, wy, np.where(mid, wy + fy * scale, wy + fy))
        wz_n = np.where(far, gz, np.where(mid, gz * (1.0 - scale) + (wz + fz) * scale, wz + fz))

        # 3. rate loop
        outs = []
        for i, (target, meas) in enumerate(((wx_n, gx), (wy_n, gy), (wz_n, gz))):
            if not self.primed:
                self.f_target[i] = target
                self.f_error[i] = target - meas
                self.f_deriv[i] = np.zeros(self.n)
            else:
                alpha_t, alpha_e, alpha_d = self._lowpass(dt)[i]
                error_last = self.f_error[i]
                ft = self.f_target[i] + alpha_t * (target - self.f_target[i])
                fe = error_last + alpha_e * ((ft - meas) - error_last)
                derivative = (fe - error_last) / dt
                self.f_deriv[i] = self.f_deriv[i] + alpha_d * (derivative - self.f_deriv[i])
                self.f_target[i] = ft
                self.f_error[i] = fe
                integ = self.integ[i]
                limited = self.sat[i]
                move = ~limited | ((integ > 0.0) & (fe < 0.0)) | ((integ < 0.0) & (fe > 0.0))
                grown = integ + fe * self.ki[i] * dt
                imax = self.imax[i]
                grown = np.where(grown > imax, imax, np.where(grown < -imax, -imax, grown))
                integ = np.where(move, grown, integ)
                self.integ[i] = integ if self.no_i_zero[i] else np.where(self.i_zero[i], 0.0, integ)
            out = (
                self.kp[i] * self.f_error[i]
                + self.integ[i]
                + self.kd[i] * self.f_deriv[i]
                + self.kff[i] * self.f_target[i]
            )
            outs.append(out)
        self.primed = True
        lim = pidmod.OUTPUT_LIMIT
        torques = []
        for i, out in enumerate(outs):
            sat = (out > lim) | (out < -lim)
            out = np.where(sat, np.copysign(lim, out), out)
            # torque = output x full scale, clamped to the path's limit (a clamp saturates)
            tq = out * self.full_scale[i]
            tl = self.torque_limit[i]
            clamp = (tq > tl) | (tq < -tl)
            tq = np.where(clamp, np.copysign(tl, tq), tq)
            self.sat[i] = sat | clamp
            torques.append(tq)
        return torques, [self.f_error[0], self.f_error[1], self.f_error[2]]

    def _euler_accel_limit(self, roll: F64, pitch: F64) -> tuple[F64, F64, F64]:
        ax, ay, az = self.accel_max
        sin_phi = np.abs(np.sin(roll))
        cos_phi = np.abs(np.cos(roll))
        sin_theta = np.abs(np.sin(pitch))
        sin_phi = np.where(sin_phi > 0.1, sin_phi, 0.1)
        cos_phi = np.where(cos_phi > 0.1, cos_phi, 0.1)
        sin_theta = np.where(sin_theta > 0.1, sin_theta, 0.1)
        y_from_z = az / sin_phi
        z_from_x = ax / sin_theta
        z_from_y = ay / sin_phi
        z_from_z = az / cos_phi
        acc_y = ay / cos_phi
        acc_y = np.where(acc_y < y_from_z, acc_y, y_from_z)
        acc_z = np.where(z_from_x < z_from_y, z_from_x, z_from_y)
        acc_z = np.where(acc_z < z_from_z, acc_z, z_from_z)
        ok = self.accel_ok
        return ax, np.where(ok, acc_y, ay), np.where(ok, acc_z, az)

    def columns(self) -> tuple[list[F64], list[B]]:
        return self.nan, self.sat


def batch_controller(controllers: Sequence[Any]) -> BatchAqcsm | BatchSmc | BatchPid:
    """The batched form of these scalar controllers (all of one class)."""
    kinds = {type(c) for c in controllers}
    if len(kinds) != 1:
        raise ValueError("a batch needs one controller type")
    kind = kinds.pop()
    if kind is AqcsmController:
        return BatchAqcsm(controllers)
    if kind is SmcController:
        return BatchSmc(controllers)
    if kind is PidController:
        return BatchPid(controllers)
    raise ValueError(f"no batched form of {kind.__name__}")
