"""The ``mavctl run`` command: fly a scenario against a vehicle with its profile's flight
procedure (``mavctl.run.vehicle_link``), record it and judge it."""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import math
import sys
from typing import Any

from mavctl import cli
from mavctl import flags as link_flags
from mavctl.control.aqcsm import AqcsmParams
from mavctl.link.faults import TO_VEHICLE
from mavctl.run.autopilot import Interrupted, ProcedureConfig
from mavctl.run.control_loop import (
    AttitudeSetpointSession,
    BridgeSession,
    OnboardTargetSession,
    onboard_target,
)
from mavctl.run.runner import (
    judge_record,
    judge_trace,
    make_session,
    run_metrics,
    torque_limit_for,
)
from mavctl.run.vehicle_link import (
    VehicleFlight,
    ardupilot_torque_limit_nm,
    delay_bounded_alpha_max,
    profile_spec,
    session_options,
    telemetry_ids,
)


def procedure_record(flight: VehicleFlight) -> dict[str, Any]:
    proc = flight.procedure
    return {
        "profile": proc.profile,
        "link": str(flight.endpoint),
        "requested_rate_hz": proc.requested_rate_hz,
        "granted_rate_hz": proc.granted_rate_hz,
        "handover_deg": [math.degrees(a) for a in proc.handover_rad],
        "absolute": proc.config.absolute,
        "safe_end_mode": proc.safe_end_mode,
        "steps": [s.as_dict(proc.t0_s) for s in proc.steps],
    }


def health_record(flight: VehicleFlight) -> dict[str, Any]:
    """The shared link-health keys this command knows (the rest: the session's)."""
    proc = flight.procedure
    return {
        "requested_rate_hz": proc.requested_rate_hz or 0.0,
        "granted_rate_hz": proc.granted_rate_hz or 0.0,
        "events": [
            {"t_s": s.t_s - proc.t0_s, "kind": s.kind, "detail": s.detail} for s in proc.steps
        ],
    }


async def run_vehicle(args: argparse.Namespace, stop: asyncio.Event) -> int:
    spec = cli.spec_from_args(args, "realtime")
    faults = link_flags.link_faults(args, spec.scenario.link)
    injector = faults.injector(TO_VEHICLE) if faults.to_vehicle.active else None
    pconfig = ProcedureConfig(
        profile=args.profile,
        takeoff_height_m=args.takeoff_m,
        prearm_timeout_s=args.prearm_timeout,
        takeoff_timeout_s=args.takeoff_timeout,
        absolute=args.absolute,
    )
    folder = cli.run_folder(args, spec)  # refused before the vehicle is touched
    flight = VehicleFlight(args.connect, pconfig, stop)
    link_flags.attach_signing(link_flags.signing(args, "bridge"), flight.encoder, flight.decoder)
    await flight.open(injector)
    proc = flight.procedure
    run = None
    session = None
    reason = "the flight ended"
    try:
        try:
            profile = await proc.connect()
            granted = await proc.negotiate_rate(spec.control_rate_hz, telemetry_ids(profile))
            spec = profile_spec(spec, profile, granted)
            rtt = proc.round_trip_s()
            limit = torque_limit_for(spec)
            if profile == "ardupilot":
                ol = ardupilot_torque_limit_nm(proc.state.params, spec.airframe)
                if ol is not None:
                    limit = (min(limit[0], ol[0]), min(limit[1], ol[1]), min(limit[2], ol[2]))
            bounded_gain = (
                delay_bounded_alpha_max(spec, rtt, limit)
                if profile in ("ardupilot", "px4")
                and rtt is not None
                and spec.output == "attitude-target"
                and not args.vehicle_attitude
                and args.delay_bound == "on"
                else None
            )
            if bounded_gain is not None and rtt is not None:
                bound, window = bounded_gain
                bounded: dict[str, Any] = {"alpha_max": list(bound)}
                if "alpha0" not in spec.controller_options:  # the default, kept under it
                    a0 = AqcsmParams().alpha0
                    bounded["alpha0"] = [min(a, b) for a, b in zip(a0, bound, strict=True)]
                spec = dataclasses.replace(
                    spec, controller_options=spec.controller_options | bounded
                )
                proc.step(
                    "delay-bound",
                    "AQCSM alpha_max (roll, pitch: epsilon I / tau^2; yaw: its own) = "
                    + ", ".join(f"{b:.3g}" for b in bound)
                    + f" N·m/s (tau = period {1e3 / spec.control_rate_hz:.1f} ms + command "
                    f"round trip {rtt * 1e3:.1f} ms; --option alpha_max=... overrides)"
                    + (
                        ""
                        if window
                        else "; on an axis where the delay leaves no gain window (epsilon I "
                        "/ tau^2 < lambda x torque limit) the controller's own alpha_max is kept"
                    ),
                )
            options = session_options(profile, proc.state.params, spec, args.rate_loop_bw)
            if spec.controller == "pid":
                # the PID's output is a normalised mix command scaled by the torque limit:
                # a tighter limit would scale its gains down; the vehicle shapes its own
                options.pop("torque_limit_nm", None)
            onboard = (
                onboard_target(proc.state.params)
                if profile == "ardupilot"
                and spec.output == "attitude-target"
                and not args.vehicle_attitude
                and args.onboard_target == "cancel"
                else None
            )
            session_type: type[BridgeSession] = BridgeSession
            if args.vehicle_attitude:
                session_type = AttitudeSetpointSession
            elif onboard is not None:
                session_type = OnboardTargetSession
            session = make_session(spec, session_type=session_type, **options)
            if isinstance(session, OnboardTargetSession):
                session.onboard = onboard
                assert onboard is not None
                proc.step(
                    "onboard-target",
                    "body rates move ArduCopter's own attitude target (ATC_ANG_P "
                    + ", ".join(f"{v:g}" for v in onboard.angle_p_1_s)
                    + " /s): its term is cancelled in the rates sent",
                )
            if spec.output == "attitude-target":
                bw = session.config.rate_loop_bandwidth_rad_s
                proc.step(
                    "model",
                    f"airframe {spec.airframe.name} (inertia "
                    + ", ".join(f"{v:.4f}" for v in spec.airframe.inertia_diag())
                    + " kg m²), torque limit "
                    + ", ".join(f"{v:.3f}" for v in session.torque_limit_nm)
                    + " N·m, rate-loop bandwidth "
                    + ", ".join(f"{v:.1f}" for v in bw)
                    + " rad/s",
                )
            run = cli.open_recording(args, "run", spec, folder, session)
            flight.attach(session, run.recorder)
            await proc.prepare_flight()
            result = await flight.fly_session(cli.run_timeout(args, spec), absolute=args.absolute)
            interrupted = result.interrupted
            if interrupted:
                reason = "interrupted"
        except Interrupted:
            interrupted, reason = True, "interrupted"
            result = None
        except BaseException as exc:
            reason = f"error: {exc}" if str(exc) else f"error: {exc!r}"
            raise
        finally:
            await flight.end(reason)
            flight.close()
    except BaseException as exc:
        if run is not None:
            run.manifest["procedure"] = procedure_record(flight)
            run.finish(
                session, status="failed", exit_code=cli.EXIT_FAILED, error=str(exc) or repr(exc)
            )
        raise
    if session is None or run is None:  # interrupted before the session was built
        print("mavctl: interrupted before the flight", file=sys.stderr)
        return cli.EXIT_INTERRUPTED
    cli.report_link(session)
    wall_s = result.wall_s if result is not None else flight.wall_s()
    record = run_metrics(spec, session, wall_s)
    if args.vehicle_attitude:
        record["controller"] = "vehicle-attitude"
    record["procedure"] = procedure_record(flight)
    # the procedure knows what was asked of the vehicle and what it granted (the session
    # was built at the granted rate); events of both, the procedure's first
    session_health = record.get("health") or {}
    flight_health = health_record(flight)
    record["health"] = session_health | flight_health
    record["health"]["events"] = flight_health["events"] + list(session_health.get("events", []))
    judge_record(record, judge_trace(spec, session.trace, record["health"]))
    verdict = str(record["judgement"]["verdict"])
    code: int
    try:
        cli.finish_run(args, spec, record, folder)
    except OSError as exc:
        print(f"mavctl: cannot write metrics.json: {exc.strerror or exc}", file=sys.stderr)
        code = cli.EXIT_FAILED
    else:
        code = cli.verdict_exit(record, allow_failed=args.allow_failed)
    if interrupted:
        code = cli.EXIT_INTERRUPTED
    run.manifest["procedure"] = record["procedure"]
    run.finish(session, status="interrupted" if interrupted else verdict, exit_code=code)
    if run.error:
        print(f"mavctl: the flight completed but {run.error}", file=sys.stderr)
        code = code or cli.EXIT_FAILED
    elif run.recorder is not None:
        print(f"recording: {folder}", file=sys.stderr)
    return code


__all__ = ["run_vehicle"]
