"""The encoder: batches -> MCAP messages and tlog records (in the writer child, or in
the bridge process with a live sink)."""

from __future__ import annotations

import contextlib
import errno
import json
import math
import struct
import time
from collections.abc import Callable
from typing import IO, Any

from mavctl.frames import euler_zyx_from_quat, quat_from_euler_zyx, quat_multiply
from mavctl.link import codec
from mavctl.link.codec import frame_crc_ok
from mavctl.recording.batch import Batch, LiveSink
from mavctl.recording.channels import CHANNELS
from mavctl.recording.mcap_file import McapFile

# ... and a chunk is closed once it holds this many bytes of messages, so that what a crash
# can cost stays bounded however fast the loop runs (lockstep over UDP flies up to ~8x real
# time, in-process far more)
CHUNK_BYTES = 1 << 20
LINK_STATS_INTERVAL_S = 0.25  # wall time between /link/stats messages
_TLOG_STAMP = struct.Struct(">Q")

# ---------------------------------------------------------------------------------------
# JSON encoders (fixed templates: far cheaper than json.dumps of dicts)

_F = "%.9g"  # exact for the float32 wire values, 9 significant digits for the rest
_ATT = (
    '{"time_boot_ms":%d,"roll_rad":%.9g,"pitch_rad":%.9g,"yaw_rad":%.9g,'
    '"rate_frd_rad_s":{"x":%.9g,"y":%.9g,"z":%.9g}}'
)
_IMU = (
    '{"time_usec":%d,"accel_frd_m_s2":{"x":%.9g,"y":%.9g,"z":%.9g},'
    '"gyro_frd_rad_s":{"x":%.9g,"y":%.9g,"z":%.9g}}'
)
_AX = (
    '{"ref_rad":%.9g,"error_rad":%.9g,"sigma":%.9g,"sigma_dot":%.9g,"alpha":%.9g,'
    '"torque_nm":%.9g,"saturated":%s}'
)
_CTRL = '{"t_s":%.9g,"roll":' + _AX + ',"pitch":' + _AX + ',"yaw":' + _AX + "}"
_TRUTH = (
    '{"time_usec":%d,"q_frd2ned":{"w":%.9g,"x":%.9g,"y":%.9g,"z":%.9g},"roll_rad":%.9g,'
    '"pitch_rad":%.9g,"yaw_rad":%.9g,"rate_frd_rad_s":{"x":%.9g,"y":%.9g,"z":%.9g}}'
)
_SACT = (
    '{"message":"SET_ACTUATOR_CONTROL_TARGET","time_usec":%d,"controls":['
    + ",".join([_F] * 8)
    + "]}"
)
_HILACT = (
    '{"message":"HIL_ACTUATOR_CONTROLS","time_usec":%d,"controls":[' + ",".join([_F] * 16) + "]}"
)
_SATT = (
    '{"message":"SET_ATTITUDE_TARGET","time_usec":%d,'
    '"body_rate_frd_rad_s":{"x":%.9g,"y":%.9g,"z":%.9g},"thrust":%.9g}'
)
_PI = math.pi
_TAU = 2.0 * math.pi
# The messages read straight off the wire (no dataclass): msgid -> (struct, kind)
_K_ATT, _K_IMU, _K_TRUTH, _K_SACT, _K_HILACT, _K_SATT = range(6)
_HOT: dict[int, tuple[struct.Struct, int]] = {}
for _cls, _kind in (
    (codec.Attitude, _K_ATT),
    (codec.HighresImu, _K_IMU),
    (codec.HilStateQuaternion, _K_TRUTH),
    (codec.SetActuatorControlTarget, _K_SACT),
    (codec.HilActuatorControls, _K_HILACT),
    (codec.SetAttitudeTarget, _K_SATT),
):
    _st = codec.payload_struct(codec.message_id(_cls))
    if _st is not None:
        _HOT[codec.message_id(_cls)] = (_st, _kind)
_BOOL = ("false", "true")
# Vehicle times beyond this (µs, ~31 years) are not plausible: the frame is kept in the
# tlog but not plotted (counted in ``implausible``), so an MCAP log time never overflows.
MAX_VEHICLE_US = 10**15


def _json(text: str) -> bytes:
    """JSON has no NaN or infinity: write them as null (keys never contain these words)."""
    if "nan" in text or "inf" in text:
        text = text.replace("-inf", "null").replace("inf", "null").replace("nan", "null")
    return text.encode()


def _event(kind: str, text: str, severity: int | None = None, vehicle_us: int = 0) -> bytes:
    d: dict[str, Any] = {"kind": kind, "text": text}
    if severity is not None:
        d["severity"] = severity
    d["vehicle_time_us"] = vehicle_us
    return json.dumps(d).encode()


_TF = (
    '{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":"world","child_frame_id":"base_link",'
    '"translation":{"x":0,"y":0,"z":1},"rotation":{"x":%.9g,"y":%.9g,"z":%.9g,"w":%.9g}}'
)
_H = math.sqrt(0.5)


def _transform(log_ns: int, roll_rad: float, pitch_rad: float, yaw_rad: float) -> bytes:
    """foxglove.FrameTransform of an attitude: NED/FRD (MAVLink) turned into ENU/FLU
    (Foxglove): q_enu_flu = q(NED->ENU) * q_ned_frd * q(FRD->FLU)."""
    q = quat_multiply((0.0, _H, _H, 0.0), quat_from_euler_zyx(roll_rad, pitch_rad, yaw_rad))
    w, x, y, z = quat_multiply(q, (0.0, 1.0, 0.0, 0.0))
    return _json(_TF % (log_ns // 1_000_000_000, log_ns % 1_000_000_000, x, y, z, w))


_LOG_LEVEL = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}  # MAV_SEVERITY -> foxglove.Log


def _log(log_ns: int, severity: int, text: str) -> bytes:
    return json.dumps(
        {
            "timestamp": {"sec": log_ns // 1_000_000_000, "nsec": log_ns % 1_000_000_000},
            "level": _LOG_LEVEL.get(severity, 2),
            "message": text,
            "name": "vehicle",
            "file": "",
            "line": 0,
        }
    ).encode()


class Encoder:
    """Turns batches into ``run.mcap`` and ``traffic.tlog`` (in the writer, or in-process).

    It decodes the frames with its own decoder (the session's statistics stay untouched),
    encodes JSON with fixed templates, appends MCAP messages to the open chunk and tlog
    records to a buffer; at least every ``flush_interval_s`` the chunk is closed,
    compressed and written, and the tlog buffer is written.
    """

    def __init__(
        self,
        mcap_out: IO[bytes],
        tlog_out: IO[bytes],
        mcap: McapFile,
        *,
        flush_interval_s: float,
        unix_offset_s: float,
        start_s: float,
        live: LiveSink | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self._mcap_out = mcap_out
        self._tlog_out = tlog_out
        self.mcap = mcap
        self.flush_interval_s = flush_interval_s
        self.chunk_bytes = CHUNK_BYTES  # a chunk closes at this size too
        self.live = live
        self.error: str | None = None
        self.closed = False
        self._clock = clock
        self._unix_offset_s = unix_offset_s
        t = {ch.topic: ch.id for ch in mcap.channels}
        self._live_ids: dict[int, int] = {}
        if live is not None:
            for topic, cid in t.items():
                name, schema = CHANNELS[topic]
                self._live_ids[cid] = live.add_channel(topic, name, schema)
        self._ch_att = t["/telemetry/attitude"]
        self._ch_imu = t["/telemetry/imu"]
        self._ch_cmd = t["/command"]
        self._ch_ctrl = t["/controller"]
        self._ch_truth = t["/plant/truth"]
        self._ch_link = t["/link/stats"]
        self._ch_event = t["/events"]
        self._ch_log = t["/log"]
        self._ch_tf = t["/tf"]
        self._wall_minus_vehicle_ns: int | None = None  # at the latest ATTITUDE's arrival
        self._rx_decoder = codec.Decoder()
        self._tx_decoder = codec.Decoder()
        self._tlog = bytearray()
        self._tlog_bytes = 0
        self._pending: list[tuple[int, int, int, bytes]] = []  # log ns, publish ns, ch, data
        self._vehicle_us = 0
        self.implausible = 0  # hot frames with a vehicle time beyond MAX_VEHICLE_US
        self.unrecordable = 0  # datagrams that raised while being recorded (should be 0)
        self._steps_total = 0
        self._latency: list[float] = []
        self._state: str | None = None
        self._stale = False
        self._stale_events = 0
        self._health_events = 0  # link-health events written so far
        self._vehicle_armed: bool | None = None
        self._vehicle_failsafe = False
        self._last_seq: dict[int, int] = {}
        self.seq_lost = 0
        self.rx_frames = 0
        self.tx_frames = 0
        self._last_flush = clock()
        self._last_stats = start_s
        self._stats_rx = 0
        self._stats_tx = 0
        self._stats_steps = 0
        self._stats_vehicle_us = 0

    @property
    def next_flush_s(self) -> float:
        return self._last_flush + self.flush_interval_s

    def feed(self, batch: Batch) -> None:
        if self.error is not None or self.closed:
            return
        rx, tx, rows, snap, now = batch
        self._collect(rx, tx, rows, snap)
        if snap is not None and now - self._last_stats >= LINK_STATS_INTERVAL_S:
            self._link_stats(snap, now)
        self._emit()
        self.flush_if_due()

    def flush_if_due(self) -> None:
        if self._clock() >= self.next_flush_s or self.mcap.pending_bytes >= self.chunk_bytes:
            self.flush()

    def flush(self) -> None:
        """Write what is buffered (a whole chunk and the tlog records) to the files."""
        self._last_flush = self._clock()
        if self.error is not None:
            return
        try:
            self.mcap.flush_chunk()
            if self._tlog:
                write_all(self._tlog_out, self._tlog)
                self._tlog_bytes += len(self._tlog)
                self._tlog = bytearray()
        except OSError as exc:
            self._fail(exc)

    def finish(self, batch: Batch | None) -> None:
        """Record the last batch, write the MCAP summary, close both files."""
        if self.closed:
            return
        if self.error is None and batch is not None:
            rx, tx, rows, snap, now = batch
            self._collect(rx, tx, rows, snap)
            if snap is not None:
                self._link_stats(snap, now)
            self._emit()
        self.flush()
        if self.error is None:
            try:
                self.mcap.write_summary()
            except OSError as exc:
                self._fail(exc)
        self.closed = True
        for f in (self._mcap_out, self._tlog_out):
            with contextlib.suppress(OSError):
                f.close()

    def summary(self) -> dict[str, Any]:
        extra = {
            k: v
            for k, v in (("implausible", self.implausible), ("unrecordable", self.unrecordable))
            if v
        }
        return extra | {
            "messages": self.mcap.message_count,
            "chunks": len(self.mcap.chunk_indexes),
            "channel_messages": {
                ch.topic: self.mcap.channel_counts.get(ch.id, 0) for ch in self.mcap.channels
            },
            "tlog_frames_in": self.rx_frames,
            "tlog_frames_out": self.tx_frames,
            "mcap_bytes": self.mcap.good_offset,
            "tlog_bytes": self._tlog_bytes,
            "complete": self.closed and self.error is None,
            "error": self.error,
        }

    # --- internals ---------------------------------------------------------------------

    def _fail(self, exc: OSError) -> None:
        self.error = f"recording stopped: {exc.strerror or exc}"
        # Cut the MCAP file back to its last whole chunk and try to close it properly.
        mcap = self.mcap
        with contextlib.suppress(OSError, ValueError, AttributeError):
            self._mcap_out.truncate(mcap.good_offset)
            self._mcap_out.seek(mcap.good_offset)
            mcap.offset = mcap.good_offset
            mcap.write_summary()
        with contextlib.suppress(OSError, ValueError, AttributeError):
            self._mcap_out.truncate(mcap.good_offset)
        self._tlog = bytearray()

    def _collect(
        self,
        rx: list[tuple[bytes, float]],
        tx: list[tuple[list[bytes], float]],
        rows: tuple[list[Any], ...],
        snap: tuple[Any, ...] | None,
    ) -> None:
        offset_s = self._unix_offset_s
        # frames in and out, merged by arrival time so that the tlog is in order
        batch: list[tuple[float, int, bytes]] = [(t, 0, d) for d, t in rx]
        for datagrams, t in tx:
            batch.extend((t, 1, d) for d in datagrams)
        if rx and tx:
            batch.sort(key=_arrival)
        for t, direction, data in batch:
            unix_us = int((t + offset_s) * 1e6)
            try:
                self._datagram(data, direction, unix_us)
            except (struct.error, OverflowError, ValueError):
                # a value no check above foresaw: the datagram is lost, not the recording
                self.unrecordable += 1
        if rows:
            self._steps(rows, snap[4] if snap is not None else 0)
        if snap is not None:
            self._session_events(snap)

    def _datagram(self, data: bytes, direction: int, unix_us: int) -> None:
        """Split one datagram into frames: tlog records, and the messages that are plotted."""
        tlog = self._tlog
        pending = self._pending
        ts = _TLOG_STAMP.pack(unix_us)
        pub_ns = unix_us * 1000
        hot = _HOT
        last_seq = self._last_seq
        pos = 0  # where the whole MAVLink 2 frames end so far
        for i, end, msgid, plen, seq, sysid, compid in codec.iter_frames(data):
            pos = end
            tlog += ts
            tlog += data[i:end]
            if direction:
                self.tx_frames += 1
            else:
                self.rx_frames += 1
                key = (sysid << 8) | compid
                last = last_seq.get(key)
                if last is not None and (seq - last - 1) & 0xFF:
                    self.seq_lost += (seq - last - 1) & 0xFF
                last_seq[key] = seq
            entry = hot.get(msgid)
            if entry is None:
                self._slow_frame(data[i:end], direction, pub_ns)
                continue
            st, kind = entry
            if not frame_crc_ok(data, i, msgid):
                self._slow_frame(data[i:end], direction, pub_ns)  # counted, not plotted
                continue
            start = i + codec.HEADER_V2_LEN
            if plen >= st.size:
                v = st.unpack_from(data, start)
            else:
                v = st.unpack(data[start : start + plen] + bytes(st.size - plen))
            if v[0] > MAX_VEHICLE_US:
                self.implausible += 1
                continue
            # log time = publish time = the wall clock at arrival (or sending)
            if direction == 0:
                if kind == _K_ATT:
                    self._vehicle_us = v[0] * 1000
                    self._wall_minus_vehicle_ns = pub_ns - v[0] * 1_000_000
                    pending.append((pub_ns, pub_ns, self._ch_att, _json(_ATT % v)))
                    if math.isfinite(v[1] + v[2] + v[3]):  # no pose for a vehicle's inf/NaN
                        tf = _transform(pub_ns, *v[1:4])
                        pending.append((pub_ns, pub_ns, self._ch_tf, tf))
                elif kind == _K_IMU:
                    self._vehicle_us = v[0]
                    pending.append((pub_ns, pub_ns, self._ch_imu, _json(_IMU % v[:7])))
                elif kind == _K_TRUTH:
                    self._vehicle_us = v[0]
                    q = (v[1], v[2], v[3], v[4])
                    text = _TRUTH % (v[0], *q, *euler_zyx_from_quat(q), v[5], v[6], v[7])
                    pending.append((pub_ns, pub_ns, self._ch_truth, _json(text)))
            elif kind == _K_SACT:
                pending.append((pub_ns, pub_ns, self._ch_cmd, _json(_SACT % v[:9])))
            elif kind == _K_HILACT:
                text = _HILACT % (v[0], *v[2:18])
                pending.append((pub_ns, pub_ns, self._ch_cmd, _json(text)))
            elif kind == _K_SATT:
                text = _SATT % (v[0] * 1000, v[5], v[6], v[7], v[8])
                pending.append((pub_ns, pub_ns, self._ch_cmd, _json(text)))
        if pos < len(data):  # MAVLink 1, damage or a frame cut short
            self._slow(data[pos:], direction, ts, pub_ns)

    def _slow(self, rest: bytes, direction: int, ts: bytes, pub_ns: int) -> None:
        """Bytes the fast path cannot frame: the codec's decoder finds what is valid."""
        decoder = self._tx_decoder if direction else self._rx_decoder
        for r in decoder.feed(rest):
            self._tlog += ts
            self._tlog += r.frame
            if direction:
                self.tx_frames += 1
                self._tx_message(r.msg)
            else:
                self.rx_frames += 1
                self._rx_message(r, pub_ns)

    def _slow_frame(self, frame: bytes, direction: int, pub_ns: int) -> None:
        decoder = self._tx_decoder if direction else self._rx_decoder
        for r in decoder.feed(frame):
            if direction:
                self._tx_message(r.msg)
            else:
                self._rx_message(r, pub_ns)

    def _rx_message(self, r: codec.Received, pub_ns: int) -> None:
        m = r.msg
        pending = self._pending
        if isinstance(m, codec.SystemTime):
            if m.time_boot_ms * 1000 <= MAX_VEHICLE_US:
                self._vehicle_us = max(self._vehicle_us, m.time_boot_ms * 1000)
        elif isinstance(m, codec.Heartbeat):
            armed = m.armed
            if armed != self._vehicle_armed:
                if self._vehicle_armed is not None or armed:
                    self._add_event("armed" if armed else "disarmed", "vehicle heartbeat")
                self._vehicle_armed = armed
            failsafe = m.system_status == codec.MAV_STATE_CRITICAL
            if failsafe != self._vehicle_failsafe:
                self._vehicle_failsafe = failsafe
                self._add_event(
                    "failsafe" if failsafe else "failsafe-cleared", "vehicle state critical"
                )
        elif isinstance(m, codec.Statustext):
            kind = "failsafe" if m.text.startswith("failsafe") else "statustext"
            event = _event(kind, m.text, m.severity, self._vehicle_us)
            pending.append((pub_ns, pub_ns, self._ch_event, event))
            pending.append((pub_ns, pub_ns, self._ch_log, _log(pub_ns, m.severity, m.text)))
        elif isinstance(m, codec.CommandAck):
            self._add_event("ack", f"command {m.command} result {m.result}")

    def _tx_message(self, m: codec.Message) -> None:
        if isinstance(m, codec.CommandLong):
            name = {
                codec.MAV_CMD_COMPONENT_ARM_DISARM: "arm" if m.params[0] >= 0.5 else "disarm",
                codec.MAV_CMD_SET_MESSAGE_INTERVAL: "set-message-interval",
            }.get(m.command, f"command-{m.command}")
            self._add_event("command", f"{name} {list(m.params[:2])}")

    def _add_event(self, kind: str, text: str, severity: int | None = None) -> None:
        now = time.time_ns()
        event = _event(kind, text, severity, self._vehicle_us)
        self._pending.append((now, now, self._ch_event, event))

    def _steps(self, rows: tuple[list[Any], ...], t0: int) -> None:
        (times, angle, ref, torque, sigma, sigma_dot, alpha, saturated, latency) = rows
        self._steps_total += len(times)
        self._latency.extend(latency)
        if not times:
            return
        offset = self._wall_minus_vehicle_ns
        if offset is None:  # no ATTITUDE yet: the steps are placed at the wall clock now
            offset = time.time_ns() - (t0 + round(times[-1] * 1e6)) * 1000
        ch_ctrl = self._ch_ctrl
        append = self._pending.append
        b = _BOOL
        pi, tau = _PI, _TAU
        for t, a, r, tq, sg, sd, al, sat in zip(
            times, angle, ref, torque, sigma, sigma_dot, alpha, saturated, strict=True
        ):
            log_ns = (t0 + round(t * 1e6)) * 1000 + offset
            text = _CTRL % (
                t,
                r[0],
                (r[0] - a[0] + pi) % tau - pi,
                sg[0],
                sd[0],
                al[0],
                tq[0],
                b[sat[0]],
                r[1],
                (r[1] - a[1] + pi) % tau - pi,
                sg[1],
                sd[1],
                al[1],
                tq[1],
                b[sat[1]],
                r[2],
                (r[2] - a[2] + pi) % tau - pi,
                sg[2],
                sd[2],
                al[2],
                tq[2],
                b[sat[2]],
            )
            append((log_ns, log_ns, ch_ctrl, _json(text)))

    def _session_events(self, snap: tuple[Any, ...]) -> None:
        state, stale, stale_events, error = snap[0], snap[1], snap[2], snap[3]
        if state != self._state:
            self._add_event("state", f"bridge {state}")
            self._state = state
        if stale_events != self._stale_events:
            self._add_event("stale-telemetry", f"no fresh sample ({stale_events} so far)")
            self._stale_events = stale_events
        if self._stale and not stale:
            self._add_event("telemetry-back", "fresh samples again")
        self._stale = stale
        if len(snap) > 10 and snap[10] != self._health_events:
            new, total = snap[9], snap[10]
            for kind, detail in new[max(0, len(new) - (total - self._health_events)) :]:
                self._add_event(f"health:{kind}", detail)  # docs/link.md, the health record
            self._health_events = total
        if error and self._state != "error":
            self._add_event("error", error)
            self._state = "error"
        if len(snap) > 11:  # the command's own events (Recorder.on_event), at their time
            for kind, text, t in snap[11]:
                log_ns = int((t + self._unix_offset_s) * 1e9)
                event = _event(kind, text, None, self._vehicle_us)
                self._pending.append((log_ns, log_ns, self._ch_event, event))

    def _link_stats(self, snap: tuple[Any, ...], now: float) -> None:
        dt = now - self._last_stats
        self._last_stats = now
        if dt <= 0.0:
            return
        steps = self._steps_total
        lat, self._latency = self._latency, []
        vehicle_us = self._vehicle_us
        record = {
            "rx_frames_per_s": (self.rx_frames - self._stats_rx) / dt,
            "tx_frames_per_s": (self.tx_frames - self._stats_tx) / dt,
            "steps_per_s": (steps - self._stats_steps) / dt,
            "realtime_factor": (vehicle_us - self._stats_vehicle_us) * 1e-6 / dt,
            "latency_ms_mean": (sum(lat) / len(lat) * 1e3) if lat else None,
            "latency_ms_max": (max(lat) * 1e3) if lat else None,
            "seq_lost": self.seq_lost,
            "missed_periods": snap[5],
            "stale_events": snap[2],
            "samples_skipped": snap[6],
            "rejected_values": snap[7],
            "decoder": snap[8],
        }
        self._stats_rx, self._stats_tx, self._stats_steps = self.rx_frames, self.tx_frames, steps
        self._stats_vehicle_us = vehicle_us
        now = time.time_ns()
        record["vehicle_time_us"] = vehicle_us
        self._pending.append((now, now, self._ch_link, json.dumps(record).encode()))

    def _emit(self) -> None:
        pending = self._pending
        if not pending:
            return
        self._pending = []
        pending.sort()
        self.mcap.add_many(pending)
        live = self.live
        if live is not None:
            ids = self._live_ids
            for log_ns, _, ch, data in pending:
                live.log(ids[ch], log_ns, data)


def _arrival(item: tuple[float, int, bytes]) -> float:
    return item[0]


def write_all(out: IO[bytes], data: bytes | bytearray) -> None:
    view = memoryview(data)
    while view:
        n = out.write(view)
        if n is None or n <= 0:
            raise OSError(errno.EIO, "short write")
        view = view[n:]
