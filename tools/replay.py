"""Play a flight log as a live MAVLink vehicle over UDP, optionally with a controller
listening in open loop.

* ``.tlog``: every valid frame is re-sent byte for byte (MAVLink 1 or 2, as recorded), one
  datagram per frame, at its recorded time.
* ``.BIN``: converted to MAVLink 2 through :mod:`mavctl.link.codec` (system 1, component 1):
  ATTITUDE at each ATT record (body rates from RATE, interpolated to the ATT times),
  HIGHRES_IMU at each IMU record (gyro and accelerometer), HEARTBEAT once per second of log
  time (armed flag and ArduCopter custom mode from the log).

Timing: datagram ``i`` leaves at ``(t_i - t_first) / speed`` after the start; speed 0 sends
as fast as possible (yielding to the event loop after every datagram).

Open loop (``--bridge CONTROLLER``): the ATTITUDE stream, as MAVLink 2 datagrams from the
codec (for a tlog the recorded ATTITUDE re-encoded, since the codec speaks MAVLink 2 only),
is decoded again and handed to the controller with the logged desired attitude
(interpolated to each sample) as its reference. Nothing is armed or commanded; what the
controller would have commanded is written to ``openloop.csv`` and ``openloop.json``.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import json
import math
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import numpy.typing as npt

from mavctl.airframe import SOLO, torque_authority_nm
from mavctl.control.base import ControllerContext, Measurement, Reference
from mavctl.control.registry import REGISTRY, make_controller
from mavctl.errors import UsageError
from mavctl.exitcodes import for_verdict
from mavctl.frames import wrap_pi
from mavctl.judge import verdict_line
from mavctl.link import codec
from tools.attitude_view import AttitudeView, attitude_view
from tools.logtypes import COPTER_MODES, FlightLog, LogError, read_log
from tools.tlog import TIMESTAMP_BYTES

FloatArray = npt.NDArray[np.float64]
Address = tuple[str, int]
EXIT_OK = 0
EXIT_BAD_INPUT = 2
MAV_AUTOPILOT_ARDUPILOTMEGA = 3  # common dialect MAV_AUTOPILOT enum
HEARTBEAT_INTERVAL_S = 1.0
PROGRESS_INTERVAL_S = 10.0  # of log time between progress lines
_MODE_NUMBERS = {name: number for number, name in COPTER_MODES.items()}


SPEED0_MAX_RATE_HZ = 10_000.0
"""``--speed 0`` pace (datagrams/s): below the rate a pymavlink client parses (about
56,000-100,000 messages/s on the benchmark machine, bench/bench_logs.py), so a
``recv_match`` loop keeps up; ``--max-rate`` changes it."""
PACE_BATCH = 16
"""Datagrams sent between two pacing waits at ``--speed 0``."""


class ReplayError(UsageError):
    """The replay cannot run (bad address, empty slice, unusable log)."""


@dataclass(frozen=True, slots=True)
class Datagram:
    time_s: float  # log time
    data: bytes
    name: str


# ---------------------------------------------------------------------------------------
# What to send


def tlog_datagrams(log: FlightLog, data: bytes) -> list[Datagram]:
    """Every valid frame of a tlog, as recorded, in file order."""
    rows: list[tuple[int, float, str]] = []
    for name, table in log.messages.items():
        rows += zip(table.offsets.tolist(), table.time_s.tolist(), [name] * len(table), strict=True)
    rows.sort()
    out = []
    for ofs, t, name in rows:
        at = ofs + TIMESTAMP_BYTES
        n = codec.frame_length(data, at)
        if not n:  # pragma: no cover - the reader only lists frames
            continue
        out.append(Datagram(t, data[at : at + n], name))
    return out


def _mode_at(view: AttitudeView, t: float) -> int:
    return _MODE_NUMBERS.get(view.mode_at(t), 0)


TIME_BOOT_MAX_S = (2**32 - 1) / 1000.0  # the largest time ATTITUDE.time_boot_ms can carry


def time_boot_offset_s(view: AttitudeView) -> float:
    """What is taken off the view's times to make ATTITUDE.time_boot_ms: a uint32 of
    milliseconds holds a DataFlash log's times since boot (0 here), not a tlog's Unix times,
    which are sent relative to the first sample."""
    t = view.time_s
    return float(t[0]) if t.size and float(t[0]) > TIME_BOOT_MAX_S else 0.0


def attitude_messages(view: AttitudeView) -> list[tuple[float, codec.Attitude]]:
    """ATTITUDE at every attitude sample of the view (rates interpolated onto its times)."""
    t = view.time_s
    if view.rate_time_s is not None and view.roll_rate_rad_s is not None:
        rates = [
            np.interp(t, view.rate_time_s, r)
            for r in (view.roll_rate_rad_s, view.pitch_rate_rad_s, view.yaw_rate_rad_s)
            if r is not None
        ]
    else:
        rates = [np.zeros_like(t)] * 3
    offset_s = time_boot_offset_s(view)
    out = []
    for i in range(t.size):
        values = (float(view.roll_rad[i]), float(view.pitch_rad[i]), float(view.yaw_rad[i]))
        p, q, r = (float(rates[0][i]), float(rates[1][i]), float(rates[2][i]))
        if not all(math.isfinite(v) for v in (*values, p, q, r)):
            continue
        out.append(
            (
                float(t[i]),
                codec.Attitude(
                    min(max(0, round((t[i] - offset_s) * 1000.0)), 2**32 - 1),
                    values[0],
                    values[1],
                    wrap_pi(values[2]),
                    p,
                    q,
                    r,
                ),
            )
        )
    return out


def dataflash_datagrams(log: FlightLog, view: AttitudeView) -> list[Datagram]:
    """ATTITUDE / HIGHRES_IMU / HEARTBEAT of a DataFlash log, MAVLink 2, in time order."""
    enc = codec.Encoder(1, 1)
    items: list[tuple[float, int, codec.Message]] = []
    items += [(t, 1, m) for t, m in attitude_messages(view)]
    imu_cols = ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ")
    if "IMU" in log and all(c in log["IMU"] for c in imu_cols):
        imu = log.main("IMU")
        ok = np.isfinite(imu.time_s) & (imu.time_s >= 0.0) & (imu.time_s < 1e12)
        imu = imu.select(ok)
        cols = [np.asarray(imu[c], dtype=np.float64) for c in ("GyrX", "GyrY", "GyrZ")]
        acc = [np.asarray(imu[c], dtype=np.float64) for c in ("AccX", "AccY", "AccZ")]
        for i, t in enumerate(imu.time_s.tolist()):
            g = (float(cols[0][i]), float(cols[1][i]), float(cols[2][i]))
            a = (float(acc[0][i]), float(acc[1][i]), float(acc[2][i]))
            items.append((t, 2, codec.HighresImu(max(0, round(t * 1e6)), a, g)))
    t0, t1 = float(view.time_s[0]), float(view.time_s[-1])
    for t in np.arange(t0, t1 + 1e-9, HEARTBEAT_INTERVAL_S).tolist():
        armed = bool(view.is_armed(np.array([t]))[0])
        base = codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            codec.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        )
        status = codec.MAV_STATE_ACTIVE if armed else codec.MAV_STATE_STANDBY
        hb = codec.Heartbeat(
            codec.MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, base, _mode_at(view, t), status
        )
        items.append((t, 0, hb))
    items.sort(key=lambda x: (x[0], x[1]))
    return [Datagram(t, enc.encode(m), codec.name_of(m)) for t, _, m in items]


def datagrams_for(log: FlightLog) -> list[Datagram]:
    if log.kind == "tlog":
        try:
            data = Path(log.path).read_bytes()
        except OSError as exc:
            raise LogError(f"{log.path}: cannot read: {exc.strerror or exc}") from exc
        return tlog_datagrams(log, data)
    return dataflash_datagrams(log, _view(log))


def _view(log: FlightLog) -> AttitudeView:
    try:
        return attitude_view(log)
    except KeyError as exc:
        raise ReplayError(f"{log.path}: no attitude data ({exc.args[0]})") from None


def select(
    datagrams: Sequence[Datagram], start_rel_s: float, duration_s: float | None, t0: float
) -> list[Datagram]:
    """The datagrams from ``start_rel_s`` (seconds after ``t0``) for ``duration_s``."""
    lo = t0 + start_rel_s
    hi = math.inf if duration_s is None else lo + duration_s
    return [d for d in datagrams if lo <= d.time_s < hi]


# ---------------------------------------------------------------------------------------
# Sending


@dataclass(slots=True)
class ReplayStats:
    datagrams: int = 0
    bytes: int = 0
    by_name: dict[str, int] = field(default_factory=dict)
    send_errors: int = 0
    log_span_s: float = 0.0
    wall_s: float = 0.0


class _Sender(asyncio.DatagramProtocol):
    def __init__(self, peer: asyncio.Future[Address] | None) -> None:
        self.peer = peer
        self.errors = 0

    def datagram_received(self, data: bytes, addr: Address) -> None:
        if self.peer is not None and not self.peer.done():
            self.peer.set_result(addr)

    def error_received(self, exc: Exception) -> None:
        self.errors += 1  # ICMP port unreachable: nobody listens yet; keep going


async def replay(
    datagrams: Sequence[Datagram],
    *,
    connect: Address | None = None,
    listen: Address | None = None,
    speed: float = 1.0,
    progress: Callable[[str], None] | None = None,
    on_listening: Callable[[Address], None] | None = None,
    max_rate_hz: float = SPEED0_MAX_RATE_HZ,
) -> ReplayStats:
    """Send ``datagrams`` to ``connect``, or to the first peer that sends to ``listen``.

    ``speed`` 0 sends without the log's timing but paced at ``max_rate_hz`` datagrams per
    second (UDP has no back-pressure: a receiver that reads slower loses the excess)."""
    if (connect is None) == (listen is None):
        raise ReplayError("give exactly one of --connect and --listen")
    if not (speed >= 0.0 and math.isfinite(speed)):
        raise ReplayError(f"speed must be 0 (as fast as possible) or positive, not {speed}")
    if not datagrams:
        raise ReplayError("nothing to replay in the selected time range")
    if not (max_rate_hz > 0.0 and math.isfinite(max_rate_hz)):
        raise ReplayError(f"--max-rate must be a positive number, not {max_rate_hz}")
    loop = asyncio.get_running_loop()
    peer: asyncio.Future[Address] | None = loop.create_future() if listen is not None else None
    try:
        if listen is not None:
            transport, proto = await loop.create_datagram_endpoint(
                lambda: _Sender(peer), local_addr=listen
            )
        else:
            assert connect is not None
            transport, proto = await loop.create_datagram_endpoint(
                lambda: _Sender(None), remote_addr=connect
            )
    except (OSError, UnicodeError) as exc:
        where = listen if listen is not None else connect
        assert where is not None
        raise ReplayError(f"cannot use {where[0]}:{where[1]}: {exc}") from None
    stats = ReplayStats()
    try:
        target: Address | None = None
        if peer is not None:
            bound = transport.get_extra_info("sockname")
            if on_listening is not None:
                on_listening((str(bound[0]), int(bound[1])))
            if progress is not None:
                progress(f"listening on {bound[0]}:{bound[1]}; waiting for a peer's first packet")
            target = await peer
        t_first = datagrams[0].time_s
        t_last = datagrams[-1].time_s
        wall0 = loop.time()
        next_progress = t_first
        for i, d in enumerate(datagrams):
            if speed > 0.0:
                delay = wall0 + (d.time_s - t_first) / speed - loop.time()
                await asyncio.sleep(max(0.0, delay))
            elif i % PACE_BATCH == 0:
                await asyncio.sleep(max(0.0, wall0 + i / max_rate_hz - loop.time()))
            if target is None:
                transport.sendto(d.data)
            else:
                transport.sendto(d.data, target)
            stats.datagrams += 1
            stats.bytes += len(d.data)
            stats.by_name[d.name] = stats.by_name.get(d.name, 0) + 1
            if progress is not None and d.time_s >= next_progress:
                progress(
                    f"{d.time_s - t_first:7.1f} / {t_last - t_first:.1f} s of log, "
                    f"{stats.datagrams} datagrams"
                )
                next_progress = d.time_s + PROGRESS_INTERVAL_S
        stats.log_span_s = t_last - t_first
        stats.wall_s = loop.time() - wall0
    finally:
        stats.send_errors = proto.errors
        transport.close()
    return stats


# ---------------------------------------------------------------------------------------
# Open loop


@dataclass(slots=True)
class OpenLoopRecorder:
    """A controller fed from MAVLink 2 ATTITUDE datagrams, against the logged reference.

    Sans I/O: :meth:`feed` takes datagrams; rows accumulate in :attr:`rows`.
    """

    controller_name: str
    view: AttitudeView
    decoder: codec.Decoder = field(default_factory=codec.Decoder)
    rows: list[dict[str, float]] = field(default_factory=list)
    torque_limit_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _controller: Any = None
    _t0_ms: int | None = None
    _last_ms: int | None = None
    _offset_s: float | None = None
    # ATTITUDE is taken only from this system (the replayed vehicle); others are counted
    source_system: int = 1
    rejected_foreign: int = 0
    rejected_values: int = 0

    def __post_init__(self) -> None:
        limit = torque_authority_nm(SOLO, SOLO.mass_kg * SOLO.gravity_m_s2)
        self.torque_limit_nm = limit
        context = ControllerContext(
            inertia_kgm2=SOLO.inertia_diag(), torque_limit_nm=limit, control_rate_hz=10.0
        )
        self._controller = make_controller(self.controller_name, context, {})

    def feed(self, datagram: bytes) -> None:
        for rx in self.decoder.feed(datagram):
            if isinstance(rx.msg, codec.Attitude):
                if rx.sysid != self.source_system:
                    self.rejected_foreign += 1
                    continue
                a = rx.msg
                if not codec.finite(
                    a.roll_rad,
                    a.pitch_rad,
                    a.yaw_rad,
                    a.rollspeed_rad_s,
                    a.pitchspeed_rad_s,
                    a.yawspeed_rad_s,
                ):
                    self.rejected_values += 1  # never fed to the controller
                    continue
                self._step(a)

    def _step(self, att: codec.Attitude) -> None:
        ms = att.time_boot_ms
        if self._last_ms is not None and ms <= self._last_ms:
            return
        if self._offset_s is None:
            self._offset_s = time_boot_offset_s(self.view)
        self._last_ms = ms
        if self._t0_ms is None:
            self._t0_ms = ms
        t_log = ms / 1000.0 + (self._offset_s or 0.0)
        v = self.view
        des = [float(np.interp(t_log, v.time_s, d)) for d in (v.roll_des_rad, v.pitch_des_rad)]
        yaw_des = float(np.interp(t_log, v.time_s, v.yaw_des_rad))
        yaw_act = float(np.interp(t_log, v.time_s, v.yaw_rad))
        ref = Reference(des[0], des[1], att.yaw_rad + wrap_pi(yaw_des - yaw_act))
        t = (ms - self._t0_ms) / 1000.0
        rates = (att.rollspeed_rad_s, att.pitchspeed_rad_s, att.yawspeed_rad_s)
        meas = Measurement(t, att.roll_rad, att.pitch_rad, att.yaw_rad, rates)
        if not all(math.isfinite(x) for x in (ref.roll_rad, ref.pitch_rad, ref.yaw_rad)):
            return
        cmd = self._controller.update(t, meas, ref)
        d = self._controller.diagnostics
        tq = cmd.torque_frd_nm
        row = {
            "log_time_s": t_log,
            "time_s": t,
            "roll_deg": math.degrees(att.roll_rad),
            "pitch_deg": math.degrees(att.pitch_rad),
            "yaw_deg": math.degrees(att.yaw_rad),
            "roll_ref_deg": math.degrees(ref.roll_rad),
            "pitch_ref_deg": math.degrees(ref.pitch_rad),
            "yaw_ref_deg": math.degrees(ref.yaw_rad),
            "torque_roll_nm": tq[0],
            "torque_pitch_nm": tq[1],
            "torque_yaw_nm": tq[2],
            "sat_roll": float(d.roll.saturated),
            "sat_pitch": float(d.pitch.saturated),
            "sat_yaw": float(d.yaw.saturated),
        }
        if v.rate_out is not None and v.rate_time_s is not None:
            for j, axis in enumerate(("roll", "pitch", "yaw")):
                logged = float(np.interp(t_log, v.rate_time_s, v.rate_out[:, j]))
                row[f"logged_out_{axis}"] = logged
        self.rows.append(row)

    def judgement(self) -> dict[str, Any]:
        """The flight judge (mavctl.judge) on the logged attitude against the reference the
        controller was given, with the controller's saturation: the logged flight as this
        controller saw it (its commands were not flown)."""
        from mavctl.judge import judge_flight

        def cols(fmt: str) -> FloatArray:
            deg = [[r[fmt.format(a)] for a in ("roll", "pitch", "yaw")] for r in self.rows]
            return np.radians(np.asarray(deg, dtype=np.float64)).reshape(-1, 3)

        sat = np.array(
            [[r[f"sat_{a}"] for a in ("roll", "pitch", "yaw")] for r in self.rows], dtype=bool
        ).reshape(-1, 3)
        t = np.array([r["time_s"] for r in self.rows], dtype=np.float64)
        return judge_flight(t, cols("{}_ref_deg"), cols("{}_deg"), saturated=sat).as_dict()

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "controller": self.controller_name,
            "samples": len(self.rows),
            "torque_limit_nm": list(self.torque_limit_nm),
            "decoder": self.decoder.stats.as_dict(),
            "rejected_foreign": self.rejected_foreign,
            "rejected_values": self.rejected_values,
        }
        if self.rows:
            for axis in ("roll", "pitch", "yaw"):
                tq = np.array([r[f"torque_{axis}_nm"] for r in self.rows])
                sat = np.array([r[f"sat_{axis}"] for r in self.rows])
                out[axis] = {
                    "torque_rms_nm": float(np.sqrt(np.mean(tq**2))),
                    "torque_peak_nm": float(np.abs(tq).max()),
                    "saturated_fraction": float(sat.mean()),
                }
                key = f"logged_out_{axis}"
                if key in self.rows[0]:
                    logged = np.array([r[key] for r in self.rows])
                    norm = tq / self.torque_limit_nm["rpy".index(axis[0])]
                    if np.std(logged) > 0 and np.std(norm) > 0:
                        out[axis]["correlation_with_logged_output"] = float(
                            np.corrcoef(norm, logged)[0, 1]
                        )
        out["judgement"] = self.judgement()
        return out

    def write(self, out_dir: Path) -> list[Path]:
        out_dir.mkdir(parents=True, exist_ok=True)
        csv_path = out_dir / "openloop.csv"
        with csv_path.open("w", newline="") as fh:
            if self.rows:
                writer = csv.DictWriter(fh, fieldnames=list(self.rows[0]))
                writer.writeheader()
                writer.writerows(self.rows)
        json_path = out_dir / "openloop.json"
        json_path.write_text(json.dumps(self.summary(), indent=2) + "\n", encoding="utf-8")
        return [csv_path, json_path]


def open_loop_datagrams(view: AttitudeView, lo: float, hi: float) -> Iterable[bytes]:
    """The ATTITUDE stream of a view between log times ``lo`` and ``hi``, as MAVLink 2."""
    enc = codec.Encoder(1, 1)
    for t, msg in attitude_messages(view):
        if lo <= t < hi:
            yield enc.encode(msg)


# ---------------------------------------------------------------------------------------
# Command line


def _address(text: str) -> Address:
    from sitl_plant.cli import parse_address

    return parse_address(text)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="mavctl replay",
        description="Play a .tlog (frames as recorded) or a .BIN (as ATTITUDE, HIGHRES_IMU, "
        "HEARTBEAT) as a live MAVLink vehicle over UDP, optionally with a controller "
        "computing in open loop what it would have commanded.",
    )
    p.add_argument("file", type=Path)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--connect", type=_address, metavar="HOST:PORT", help="send to this")
    where.add_argument(
        "--listen",
        type=_address,
        metavar="HOST:PORT",
        help="bind here; send to the first peer that sends a packet",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="1 = real time, 0 = without the log's timing, paced at --max-rate",
    )
    p.add_argument(
        "--max-rate",
        type=float,
        default=SPEED0_MAX_RATE_HZ,
        metavar="HZ",
        help=f"datagrams per second at --speed 0 (default {SPEED0_MAX_RATE_HZ:g})",
    )
    p.add_argument("--start", type=float, default=0.0, help="seconds after the log's start")
    p.add_argument("--duration", type=float, default=None, help="seconds of log to play")
    p.add_argument(
        "--bridge",
        choices=list(REGISTRY),
        default=None,
        metavar="CONTROLLER",
        help="record what this controller would have commanded (open loop) into --out",
    )
    p.add_argument("--out", type=Path, default=None, help="folder for openloop.csv/json")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument(
        "--allow-failed",
        action="store_true",
        help="--bridge: exit 0 even when the flight judge says the flight failed",
    )
    return p


def main(argv: list[str] | None = None, *, err: TextIO | None = None) -> int:
    err = err if err is not None else sys.stderr
    args = build_parser().parse_args(argv)
    code = EXIT_OK
    try:
        if args.bridge is not None and args.out is None:
            raise ReplayError("--bridge needs --out DIR")
        if args.connect is None and args.listen is None and args.bridge is None:
            raise ReplayError("give --connect HOST:PORT or --listen HOST:PORT (or --bridge)")
        if args.duration is not None and args.duration <= 0:
            raise ReplayError("--duration must be positive")
        log = read_log(args.file)
        t0 = log.time_range_s[0]
        if log.kind != "tlog":
            t0 = float(_view(log).time_s[0])
        chosen = select(datagrams_for(log), args.start, args.duration, t0)

        def say(text: str) -> None:
            if not args.quiet:
                print(f"mavctl replay: {text}", file=err, flush=True)

        if args.connect is not None or args.listen is not None:
            stats = asyncio.run(
                replay(
                    chosen,
                    connect=args.connect,
                    listen=args.listen,
                    speed=args.speed,
                    progress=say,
                    max_rate_hz=args.max_rate,
                )
            )
            kinds = ", ".join(f"{k} {v}" for k, v in sorted(stats.by_name.items())[:8])
            say(
                f"sent {stats.datagrams} datagrams ({stats.bytes} bytes) over "
                f"{stats.log_span_s:.1f} s of log: {kinds}"
            )
            if args.speed == 0.0:
                rate = stats.datagrams / stats.wall_s if stats.wall_s > 0 else float("inf")
                print(
                    f"mavctl replay: warning: --speed 0 sent {stats.datagrams} datagrams in "
                    f"{stats.wall_s:.2f} s ({rate:,.0f}/s, paced at most {args.max_rate:g}/s); "
                    "UDP has no back-pressure, a receiver reading slower loses the excess "
                    f"({stats.send_errors} send errors seen)",
                    file=err,
                )
        if args.bridge is not None:
            view = _view(log)
            vt0 = float(view.time_s[0])
            lo = vt0 + args.start
            hi = math.inf if args.duration is None else lo + args.duration
            rec = OpenLoopRecorder(args.bridge, view)
            for d in open_loop_datagrams(view, lo, hi):
                rec.feed(d)
            if not rec.rows:
                if not np.isfinite(view.roll_des_rad).any():
                    raise ReplayError(
                        f"{args.file}: the log holds no attitude demand (desired roll, pitch, "
                        "yaw) to give the controller; --bridge needs one (DataFlash ATT, or a "
                        "tlog with NAV_CONTROLLER_OUTPUT)"
                    )
                raise ReplayError("no attitude sample in the selected time range")
            files = rec.write(args.out)
            say(f"{args.bridge} in open loop: {len(rec.rows)} samples -> {files[0]}")
            judgement = json.loads(files[1].read_text(encoding="utf-8"))["judgement"]
            print(f"mavctl replay: {verdict_line(judgement)}", file=err)
            code = for_verdict(judgement["verdict"], allow_failed=args.allow_failed)
    except (LogError, ReplayError, ValueError) as exc:
        print(f"mavctl replay: {exc}", file=err)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"mavctl replay: {exc.strerror or exc}: {exc.filename or ''}", file=err)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("mavctl replay: interrupted", file=err)
        return 130
    return int(code)
