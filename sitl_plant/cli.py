"""``sitl-plant``: the bundled quadcopter, served over MAVLink 2 on UDP.

Any MAVLink client can connect: send it a packet and it answers with everything it sends.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys

from mavctl import accel as _accel

# the compiled hot path (mavctl accel), when built for these sources, goes in front of them
# before the first hot module is imported below
_accel.install()

from mavctl import flags as link_flags
from mavctl.link import codec
from mavctl.link.faults import TO_BRIDGE, FaultConfigError
from mavctl.link.signing import KEY_LEN, SigningConfig, SigningError
from sitl_plant.scenario import ScenarioError, bundled_scenarios, load_scenario
from sitl_plant.server import Address, serve
from sitl_plant.services import MODE_BY_NAME
from sitl_plant.vehicle import (
    DEFAULT_ACCEPT_FROM,
    DEFAULT_RATES_HZ,
    HIL_STATE_QUATERNION_ID,
    MAX_RATE_HZ,
    Vehicle,
    VehicleConfig,
    plant_params_for,
)

DEFAULT_LISTEN = "127.0.0.1:14560"


def parse_address(text: str) -> Address:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    try:
        number = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad port in {text!r}") from None
    if not 0 <= number <= 65535:
        raise argparse.ArgumentTypeError(f"port out of range in {text!r}")
    return (host, number)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sitl-plant",
        description=(
            "Simulated 3DR Solo (attitude dynamics, motors, disturbances, sensors) speaking "
            "MAVLink 2 over UDP. It answers every peer that sends it a packet. Scenarios: "
            + ", ".join(bundled_scenarios())
        ),
    )
    p.add_argument(
        "--listen",
        type=parse_address,
        default=parse_address(DEFAULT_LISTEN),
        help=f"UDP address to serve (default {DEFAULT_LISTEN}; port 0 picks a free one)",
    )
    p.add_argument("--scenario", default="paper-nominal", help="bundled name or TOML file")
    p.add_argument(
        "--timing",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep: advance one control period per answered telemetry sample; "
        "realtime: follow the wall clock, hold the last command",
    )
    p.add_argument(
        "--push-to",
        type=parse_address,
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="also send everything to this address (e.g. a GCS on 127.0.0.1:14550); repeatable",
    )
    p.add_argument("--physics-hz", type=float, default=1000.0, help="RK4 rate (default 1000)")
    p.add_argument(
        "--failsafe-s",
        type=float,
        default=0.5,
        help="realtime: level the vehicle after this long without a command (default 0.5)",
    )
    p.add_argument(
        "--truth-hz",
        type=float,
        default=0.0,
        help="also stream the true state as HIL_STATE_QUATERNION at this rate (default off; "
        "`mavctl sitl` asks for it when it records)",
    )
    p.add_argument(
        "--accept-from",
        default=None,
        metavar="IDS",
        help="ground stations that may command: comma-separated SYS or SYS:COMP ids "
        "(default 255,245: the usual GCS id and MAVSDK's). Of these, one commander is bound "
        "(the first ARM, or with signing the first authenticated frame) until it disarms; "
        "every other sender gets COMMAND_ACK DENIED. Read-only requests (parameters, "
        "mission lists) are answered whoever asks",
    )
    p.add_argument(
        "--mode",
        choices=sorted(MODE_BY_NAME),
        default=None,
        help="the mode the vehicle boots in: offboard flies the setpoints it receives, "
        "stabilized holds it level (ground stations switch with DO_SET_MODE, PX4 numbering; "
        "default offboard, with --autopilot px4 stabilized)",
    )
    p.add_argument(
        "--autopilot",
        choices=("generic", "px4"),
        default="generic",
        help="what the HEARTBEAT announces: generic (default; `mavctl run` flies it with its "
        "plant profile) or px4 (MAV_AUTOPILOT_PX4: clients fly it as PX4, and OFFBOARD is "
        "refused until setpoints arrive, as PX4 does). The dynamics are the plant's either way",
    )
    link_flags.add_link_arguments(p)
    p.add_argument(
        "--signing-key-fd",
        type=int,
        default=None,
        metavar="FD",
        help="read the 32-byte signing key from this inherited file descriptor and close "
        "it (how `mavctl sitl` hands over its key: never on a command line or on disk)",
    )
    p.add_argument(
        "--exit-on-stdin-eof",
        action="store_true",
        help="stop when standard input closes (used when started by `mavctl sitl`)",
    )
    return p


def _watch_stdin(stop: asyncio.Event) -> None:
    """Set ``stop`` when standard input reaches end of file (the parent went away)."""
    loop = asyncio.get_running_loop()
    fd = sys.stdin.fileno()

    def readable() -> None:
        try:
            data = os.read(fd, 4096)
        except OSError:
            data = b""
        if not data:
            loop.remove_reader(fd)
            stop.set()

    loop.add_reader(fd, readable)


async def _main(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    params = plant_params_for(scenario, args.physics_hz)
    rates = dict(DEFAULT_RATES_HZ)
    if args.truth_hz > 0.0:
        rates[HIL_STATE_QUATERNION_ID] = min(args.truth_hz, MAX_RATE_HZ)
    accept = parse_accept_from(args.accept_from) if args.accept_from else DEFAULT_ACCEPT_FROM
    vehicle = Vehicle(
        scenario,
        params,
        VehicleConfig(
            timing=args.timing,
            failsafe_timeout_s=args.failsafe_s,
            rates_hz=rates,
            accept_from=accept,
            ground_services=True,
            boot_mode=MODE_BY_NAME[
                args.mode or ("stabilized" if args.autopilot == "px4" else "offboard")
            ],
            autopilot=codec.MAV_AUTOPILOT_PX4
            if args.autopilot == "px4"
            else codec.MAV_AUTOPILOT_GENERIC,
        ),
    )
    faults = link_flags.link_faults(args, scenario.link)
    injector = faults.injector(TO_BRIDGE) if faults.to_bridge.active else None
    signing = _signing(args)
    link_flags.attach_signing(signing, vehicle.encoder, vehicle.decoder)
    host = args.listen[0]
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"sitl-plant: warning: serving on {host}, not only this machine", file=sys.stderr)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    ready: asyncio.Future[Address] = loop.create_future()
    if args.exit_on_stdin_eof:
        _watch_stdin(stop)
    server = asyncio.create_task(
        serve(vehicle, args.listen, push_to=args.push_to, stop=stop, ready=ready, faults=injector)
    )
    waiters: set[asyncio.Future[object]] = {server, ready}  # type: ignore[arg-type]
    await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
    if ready.done():
        addr = ready.result()
        print(
            f"sitl-plant: {scenario.name} ({args.timing}) listening on {addr[0]}:{addr[1]}",
            flush=True,
        )
    stats = await server
    realtime = (
        f", {stats.realtime_late_periods} periods sent late (caught up), "
        f"{stats.realtime_skipped_periods} skipped"
        if args.timing == "realtime"
        else ""
    )
    print(
        f"sitl-plant: stopped after {vehicle.time_s:.3f} s vehicle time, "
        f"{stats.datagrams_in} datagrams in, {stats.datagrams_out} out{realtime}",
        file=sys.stderr,
    )
    print(f"sitl-plant: link {_link_summary(vehicle, injector)}", file=sys.stderr)
    return 0


def _signing(args: argparse.Namespace) -> SigningConfig | None:
    fd = args.signing_key_fd
    if fd is None:
        return link_flags.signing(args, "plant")
    if args.signing_key is not None or args.signing_passphrase is not None:
        raise SigningError("give one of --signing-key-fd, --signing-key, --signing-passphrase")
    try:
        with os.fdopen(fd, "rb", closefd=True) as f:
            key = f.read(KEY_LEN + 1)
    except OSError as exc:
        raise SigningError(f"cannot read the signing key from fd {fd}: {exc}") from None
    if len(key) != KEY_LEN:
        raise SigningError(f"fd {fd} gave {len(key)} bytes, not a {KEY_LEN}-byte key")
    state = args.signing_state
    return SigningConfig(key, args.link_id, state, args.allow_unsigned_heartbeat)


def parse_accept_from(text: str) -> frozenset[tuple[int, int | None]]:
    """``255,245:190`` -> {(255, None), (245, 190)} (``SYS:any`` is ``SYS``)."""
    out: set[tuple[int, int | None]] = set()
    for item in text.split(","):
        sys_s, sep, comp_s = item.strip().partition(":")
        try:
            sysid = int(sys_s)
            compid = None if not sep or comp_s == "any" else int(comp_s)
            if not 1 <= sysid <= 255 or (compid is not None and not 0 <= compid <= 255):
                raise ValueError
        except ValueError:
            raise ValueError(
                f"--accept-from expects SYS or SYS:COMP ids (1..255, 0..255), not {item!r}"
            ) from None
        out.add((sysid, compid))
    return frozenset(out)


def _link_summary(vehicle: Vehicle, injector: object) -> str:
    link = vehicle.link
    parts = [
        f"failsafe events {vehicle.stats.failsafe_events} "
        f"({link.failsafe_seconds:.2f} s levelling)",
        f"telemetry resends {link.telemetry_resends}",
        f"commander bound {link.commander_bindings}x, refused {link.foreign_sender} foreign + "
        f"{link.refused_commander} not the commander ({link.denied_commands} DENIED), "
        f"{link.denied_intervals} intervals denied",
        f"rejected: {vehicle.stats.commands_rejected} values, "
        f"{link.wrong_target} wrong target, {link.stale_commands} stale, "
        f"{link.future_commands} future, {link.expired_commands} expired",
        f"gap steps {link.gap_substeps}",
    ]
    d = vehicle.decoder.stats
    parts.append(
        f"decoder: {d.frames_ok} ok, {d.bad_crc} bad CRC, {d.truncated} truncated, "
        f"{d.mavlink1} MAVLink 1, {d.unknown_msgid} unknown, {d.oversized} oversized, "
        f"{d.signature_rejected} refused by signing"
    )
    verifier = vehicle.decoder.verifier
    if verifier is not None:
        parts.append(f"signing {getattr(verifier, 'stats', None)}")
    stats = getattr(injector, "stats", None)
    if stats is not None:
        parts.append(f"injected {stats}")
    delivery = getattr(injector, "delivery", None)
    if delivery is not None and delivery.sent:
        parts.append(
            f"delivered {delivery.sent} copies, late mean {delivery.late_mean_s * 1e3:.3f} ms, "
            f"max {delivery.late_max_s * 1e3:.3f} ms, {delivery.late_over_1ms} over 1 ms"
        )
    return "; ".join(parts)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return asyncio.run(_main(args))
    except (ScenarioError, SigningError, FaultConfigError) as exc:
        print(f"sitl-plant: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(
            f"sitl-plant: cannot serve on {args.listen[0]}:{args.listen[1]}: {exc}", file=sys.stderr
        )
        return 2
    except ValueError as exc:
        print(f"sitl-plant: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
