"""The wire contract: what the bridge and the vehicle must agree on, in one place.

Both ends read these numbers: the bridge (``mavctl.link.session.SessionConfig``,
``mavctl.run.control_loop``) to encode its commands, the bundled plant
(``sitl_plant.vehicle.VehicleConfig``) to decode them. A number here is a default: a run
may choose another full scale, bandwidth or rate, and then both ends must be told.

- ``TORQUE_FULL_SCALE_NM``: the torque (N·m per axis) that a normalised control of 1 in
  SET_ACTUATOR_CONTROL_TARGET asks for (the ``torque`` output). The vehicle states its own
  in the parameters ``FULL_SCALE_PARAMS``; with ``SessionConfig.check_full_scale`` the
  bridge reads them at the handshake and refuses to fly on a mismatch
  (:class:`FullScaleMismatch`), since every torque would be scaled wrong.
- ``RATE_LOOP_BANDWIDTH_RAD_S``: the bandwidth of the vehicle's P rate loop behind
  SET_ATTITUDE_TARGET body rates (the ``attitude-target`` output inverts it).
- ``BODY_RATE_LIMIT_RAD_S``: the largest plausible body rate either end accepts in
  telemetry or setpoints; beyond it a value is corrupted or hostile, rejected and counted.
- ``CONTROL_RATE_HZ``: the telemetry rate the bridge asks for by default (one command per
  sample).
"""

from __future__ import annotations

import math

from mavctl.errors import PeerError
from mavctl.exitcodes import ExitCode
from mavctl.frames import Vec3

TORQUE_FULL_SCALE_NM: Vec3 = (5.0, 5.0, 5.0)
RATE_LOOP_BANDWIDTH_RAD_S: Vec3 = (40.0, 40.0, 20.0)
BODY_RATE_LIMIT_RAD_S = 1000.0  # 10x the fastest spin of a diverging run in the scenarios
CONTROL_RATE_HZ = 1000.0
# The vehicle's parameters stating its torque full scale (roll, pitch, yaw; N·m, REAL32)
FULL_SCALE_PARAMS: tuple[str, str, str] = ("TQ_FS_R_NM", "TQ_FS_P_NM", "TQ_FS_Y_NM")
# Parameters travel as float32: a full scale is the same when it agrees to this
FULL_SCALE_REL_TOL = 1e-6
# Reads of those parameters resent (every request_retry_s) before the bridge gives up
FULL_SCALE_READS = 10


class FullScaleMismatch(PeerError):
    """The vehicle's torque full scale is not the bridge's: every command would be scaled
    wrong, so the bridge does not fly."""

    exit_code = ExitCode.CONTRACT


def full_scale_mismatch(stated: Vec3, expected: Vec3) -> FullScaleMismatch | None:
    """The error when the vehicle's ``stated`` full scale differs from ``expected``."""
    axes = ("roll", "pitch", "yaw")
    wrong = [
        f"{axes[i]} {stated[i]:g} N·m (bridge {expected[i]:g})"
        for i in range(3)
        if not math.isclose(stated[i], expected[i], rel_tol=FULL_SCALE_REL_TOL)
    ]
    if not wrong:
        return None
    return FullScaleMismatch(
        "the vehicle's torque full scale differs from the bridge's: "
        + ", ".join(wrong)
        + "; give both ends the same (--torque-full-scale / the scenario's run settings)"
    )
