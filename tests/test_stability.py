"""Discrete-time stability bounds (mavctl.control.stability) against hand-derived values,
and the laws behaving as the bounds say."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavctl.airframe import SOLO
from mavctl.control.aqcsm import AqcsmController, AqcsmParams
from mavctl.control.base import ControllerContext, Measurement, Reference
from mavctl.control.smc import SmcController, SmcParams
from mavctl.control.stability import (
    smc_bl_min_boundary,
    smc_bl_ratio,
    smc_bl_ratios,
    tde_eigenvalues,
    tde_stable,
)
from sitl_plant.scenario import PAPER_DELTA_I

I0 = SOLO.inertia_diag()
I_TRUE = np.asarray(SOLO.inertia_kgm2) - np.asarray(PAPER_DELTA_I)


def test_smc_bl_ratio_by_hand() -> None:
    # K dt / (φ I) at 1 kHz, K = 1.24 N·m, Ixx = 8.85e-3 kg·m²:
    # φ = 0.05: 1.24e-3 / 4.425e-4 = 2.8023;  φ = 0.15: 1.24e-3 / 1.3275e-3 = 0.9341
    assert smc_bl_ratio(1.24, 0.05, 8.85e-3, 1e-3) == pytest.approx(2.80226, rel=1e-5)
    assert smc_bl_ratio(1.24, 0.15, 8.85e-3, 1e-3) == pytest.approx(0.934087, rel=1e-5)
    # the narrowest stable layer: 1.24e-3 / (2 × 8.85e-3) = 0.070056 rad/s
    assert smc_bl_min_boundary(1.24, 8.85e-3, 1e-3) == pytest.approx(0.0700565, rel=1e-5)
    # defaults inside the bound on every axis at 1 kHz and at the Solo's 400 Hz? 1 kHz only:
    r = smc_bl_ratios(SmcParams().gain_nm, SmcParams().boundary_layer, I0, 1e-3)
    assert all(0.0 < v < 2.0 for v in r)
    assert r[1] == pytest.approx(1.24e-3 / (0.15 * 15.5e-3), rel=1e-9)


def test_tde_eigenvalues_by_hand_and_under_the_papers_delta_i() -> None:
    # a diagonal true inertia twice the nominal one: E = (I0 / 2I0) / s = 0.5 / s
    doubled = np.diag([2 * v for v in I0])
    assert tde_eigenvalues(doubled, I0, (1.0, 1.0, 1.0)) == pytest.approx((0.5, 0.5, 0.5))
    assert tde_eigenvalues(doubled, I0, (2.0, 2.0, 2.0)) == pytest.approx((0.25, 0.25, 0.25))
    # nominal plant: 1 / s
    assert tde_eigenvalues(np.diag(I0), I0, (2.0, 2.0, 2.0)) == pytest.approx((0.5, 0.5, 0.5))
    # the paper's ΔI (I0 − ΔI): b̄ = 1/I gives 0.49 / 1.59 / 2.85 (unstable), 2/I halves them
    one = tde_eigenvalues(I_TRUE, I0, (1.0, 1.0, 1.0))
    two = tde_eigenvalues(I_TRUE, I0, (2.0, 2.0, 2.0))
    assert one == pytest.approx((0.49, 1.59, 2.85), abs=0.01)
    assert two == pytest.approx((0.245, 0.795, 1.425), abs=0.01)
    assert not tde_stable(one) and tde_stable(two)
    assert AqcsmParams().b_bar_scale == (2.0, 2.0, 2.0)


def _fly_one_axis(controller: SmcController, inertia: float, steps: int) -> list[float]:
    """Roll axis only: a rigid body I φ̈ = U at 1 kHz (exact ZOH), from 0.1 rad of error."""
    angle, rate, dt = 0.1, 0.0, 1e-3
    sigmas = []
    for k in range(steps):
        m = Measurement(k * dt, angle, 0.0, 0.0, (rate, 0.0, 0.0))
        u = controller.update(k * dt, m, Reference()).torque_frd_nm[0]
        acc = u / inertia
        angle += rate * dt + 0.5 * acc * dt * dt
        rate += acc * dt
        sigmas.append(controller.diagnostics.roll.sigma)
    return sigmas


@pytest.mark.parametrize(("phi", "stable"), [(0.05, False), (0.15, True)])
def test_boundary_layer_settles_only_inside_the_bound(phi: float, stable: bool) -> None:
    ctx = ControllerContext(inertia_kgm2=I0, torque_limit_nm=(5.0, 5.0, 5.0))
    ctl = SmcController(ctx, SmcParams(variant="boundary", boundary_layer=(phi, phi, phi)))
    sig = _fly_one_axis(ctl, I0[0], 2000)
    tail = np.abs(np.asarray(sig[-300:]))
    if stable:
        assert tail.max() < 1e-3
    else:  # r = 2.8: σ keeps jumping across the layer
        assert tail.max() > 0.5 * phi


def _step_run(variant: str) -> tuple[list[float], list[float]]:
    """Roll torque and σ̇ of the first samples, a -10° roll step at the third, at rest."""
    ctl = AqcsmController(ControllerContext(), AqcsmParams(variant=variant))
    torques, sigma_dots = [], []
    for k in range(5):
        ref = Reference() if k < 2 else Reference(math.radians(-10.0), 0.0, 0.0)
        m = Measurement(k * 1e-3, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0))
        torques.append(ctl.update(k * 1e-3, m, ref).torque_frd_nm[0])
        sigma_dots.append(ctl.diagnostics.roll.sigma_dot)
    return torques, sigma_dots


def test_no_step_kick_in_the_tde_variant() -> None:
    # Before: σ̇ differenced across the step was λΔ/dt = -816 rad/s², and the TDE root was
    # U = −α = −1.24 N·m for one sample. Now σ̇ leaves the reference's jump out: the
    # first torque is the law's response to σ = λΔ alone, β√|σ|/b̄ ≈ 0.016 N·m.
    u, sd = _step_run("tde")
    assert sd[2] == 0.0
    assert abs(u[2]) < 0.05
    assert abs(u[2]) <= 2 * max(abs(v) for v in u[3:]) + 1e-9  # no larger than what follows


@pytest.mark.parametrize("variant", ["tde", "direct"])
def test_sigma_dot_across_a_step_is_the_measurements(variant: str) -> None:
    # at rest the measured σ̇ is 0 on every sample, the step's sample included
    _, sd = _step_run(variant)
    assert sd == [0.0] * 5


def test_a_trajectory_keeps_its_own_motion_in_sigma_dot() -> None:
    # a reference ramp carrying its rate: σ = Θ̇d + λ(Θd − Θ) grows by λ Θ̇d dt per sample
    ctl = AqcsmController(ControllerContext(), AqcsmParams(variant="tde"))
    rate = 1.0
    for k in range(4):
        t = k * 1e-3
        m = Measurement(t, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0))
        ctl.update(t, m, Reference(rate * t, 0.0, 0.0, (rate, 0.0, 0.0)))
    assert ctl.diagnostics.roll.sigma_dot == pytest.approx(4.68 * rate, rel=1e-9)
