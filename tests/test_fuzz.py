"""Hostile datagrams at every receive path, mixed with valid traffic (bounded fuzzing).

Each receive path gets at least 100,000 generated datagrams: random bytes, truncated and
bit-flipped frames, frames with unknown ids, MAVLink 1 frames, oversized datagrams, frames
glued to garbage, well-formed frames from strangers, well-formed frames carrying NaN, inf
or absurd values, and replays of old traffic. Hypothesis draws the raw material of each
batch (bytes, a seed); a seeded generator expands it into the batch, so every failure is
reproducible and shrinks to a small input. Valid traffic is interleaved, and every valid
message must still be decoded and acted on: none lost, no exception, the loop goes on.
``bench/fuzz_atheris.py`` is the coverage-guided version for long runs.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable
from dataclasses import fields
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mavctl.link import codec
from mavctl.link.session import FLYING
from mavctl.run.control_loop import BridgeSession
from mavctl.run.runner import RunSpec, make_session
from sitl_plant.scenario import load_scenario
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for
from tools.attitude_view import AttitudeView
from tools.replay import OpenLoopRecorder

BATCH = 1000
EXAMPLES = 100  # x BATCH = 100,000 hostile datagrams per receive path
VALID_EVERY = 10  # one valid exchange per this many hostile datagrams
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
RAW = st.tuples(st.lists(st.binary(min_size=0, max_size=300), max_size=6), st.integers(0, 2**32))

VEHICLE = codec.Encoder(1, 1)
BRIDGE = codec.Encoder(255, 191)
STRANGER = codec.Encoder(42, 7)
BAD_FLOATS = (math.nan, math.inf, -math.inf, 1e30, -1e30, 1e4, 7.0)
TOTALS: dict[str, dict[str, int]] = {}


# Extreme values of every field type, for the wire formats' type codes.
_EXTREMES: dict[str, tuple[object, ...]] = {
    "B": (0, 255),
    "b": (-128, 127),
    "H": (0, 65535),
    "h": (-32768, 32767),
    "I": (0, 2**32 - 1),
    "i": (-(2**31), 2**31 - 1),
    "Q": (0, 2**64 - 1, 2**63),
    "q": (-(2**63), 2**63 - 1),
    "f": (
        3.4028234663852886e38,
        -3.4028234663852886e38,
        math.inf,
        -math.inf,
        math.nan,
        0.0,
        -0.0,
        1e-45,
    ),
    "d": (1.7976931348623157e308, -1.7976931348623157e308, math.inf, math.nan),
}


def _field_codes(fmt: str) -> list[tuple[str, int]]:
    """('f', 1) per float field; ('s', n) for a char[n] field."""
    out: list[tuple[str, int]] = []
    count = ""
    for ch in fmt.lstrip("<>=!@"):
        if ch.isdigit():
            count += ch
            continue
        n = int(count) if count else 1
        count = ""
        out += [(ch, n)] if ch == "s" else [(ch, 1)] * n
    return out


MODELLED = (
    codec.Heartbeat,
    codec.SystemTime,
    codec.Attitude,
    codec.AttitudeQuaternion,
    codec.HighresImu,
    codec.SetActuatorControlTarget,
    codec.HilActuatorControls,
    codec.SetAttitudeTarget,
    codec.CommandLong,
    codec.CommandAck,
    codec.Statustext,
    codec.HilStateQuaternion,
)


def extreme_frames(enc: codec.Encoder) -> list[bytes]:
    """CRC-valid frames of every modelled message whose fields take the extreme values of
    their types (each field cycles through its extremes, out of phase with the others)."""
    out: list[bytes] = []
    for cls in MODELLED:
        msgid = codec.message_id(cls)
        packer = codec.payload_struct(msgid)
        assert packer is not None
        codes = _field_codes(packer.format)
        for k in range(8):
            values: list[object] = []
            for j, (code, n) in enumerate(codes):
                if code == "s":
                    values.append(bytes([0xFF if k % 2 else 0x80]) * n)
                else:
                    ext = _EXTREMES[code]
                    values.append(ext[(j + k) % len(ext)])
            out.append(enc.encode(codec.RawMessage(msgid, packer.pack(*values))))
    return out


_EXTREME_CACHE: dict[int, list[bytes]] = {}


def _extreme(rng: random.Random, peer: codec.Encoder) -> bytes:
    frames = _EXTREME_CACHE.get(id(peer))
    if frames is None:
        frames = _EXTREME_CACHE[id(peer)] = extreme_frames(peer)
    return rng.choice(frames)


def _hostile_frames(rng: random.Random, peer: codec.Encoder) -> list[bytes]:
    """Well-formed frames (good CRC) that must still be refused or be harmless."""
    bad = rng.choice(BAD_FLOATS)
    return [
        _extreme(rng, peer),
        _extreme(rng, STRANGER),
        STRANGER.encode(codec.Attitude(rng.randrange(2**32), 0.1, 0.1, 0.1, 0.0, 0.0, 0.0)),
        STRANGER.encode(codec.SetActuatorControlTarget(0, (0.9,) * 8)),
        STRANGER.encode(codec.CommandLong(codec.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,) * 7)),
        peer.encode(codec.Attitude(0, bad, 0.0, 0.0, 0.0, 0.0, 0.0)),
        peer.encode(codec.Attitude(0, 0.0, 0.0, 0.0, 0.0, bad if bad != 7.0 else 2e3, 0.0)),
        peer.encode(codec.HighresImu(0, (0.0, 0.0, -9.8), (bad, 0.0, 0.0))),
        peer.encode(codec.SetActuatorControlTarget(0, (bad, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0))),
        peer.encode(codec.SetAttitudeTarget(0, (bad, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5)),
        peer.encode(codec.HilActuatorControls(0, (bad,) * 16)),
        peer.encode(codec.Statustext(6, "".join(chr(rng.randrange(32, 127)) for _ in range(40)))),
        peer.encode(codec.RawMessage(rng.choice((109, 24, 33)), bytes(rng.randrange(1, 30)))),
    ]


def hostile_batch(
    raw: tuple[list[bytes], int], valid: Callable[[random.Random], list[bytes]], peer: codec.Encoder
) -> list[bytes]:
    """BATCH datagrams built from Hypothesis' raw material."""
    blobs, seed = raw
    rng = random.Random(seed)
    pool = [f for _ in range(2) for f in valid(rng)]
    out: list[bytes] = []
    while len(out) < BATCH:
        kind = rng.randrange(12)
        base = rng.choice(pool)
        if kind == 0:
            d = rng.randbytes(rng.randrange(0, 280))
        elif kind == 1 and blobs:
            d = rng.choice(blobs)
        elif kind == 2:  # truncated frame
            d = base[: rng.randrange(0, len(base))]
        elif kind == 3:  # a flipped bit (bad CRC, or a bad length)
            b = bytearray(base)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            d = bytes(b)
        elif kind == 4:  # unknown message id with a made-up CRC
            b = bytearray(base)
            b[7:10] = rng.choice(((0xFF, 0xFF, 0x7F), (0x00, 0x10, 0x00), (0xAB, 0xCD, 0xEF)))
            d = bytes(b)
        elif kind == 5:  # MAVLink 1 frame
            n = rng.randrange(0, 40)
            d = bytes([0xFE, n, rng.randrange(256), 1, 1, rng.randrange(256)]) + rng.randbytes(
                n + 2
            )
        elif kind == 6:  # oversized
            d = rng.randbytes(rng.choice((1500, 20_000, 70_000)))
        elif kind == 7:  # garbage glued around a frame, or several frames
            d = rng.randbytes(rng.randrange(0, 20)) + base + rng.randbytes(rng.randrange(0, 20))
        elif kind == 8:
            d = rng.choice(_hostile_frames(rng, peer))
        elif kind == 9:  # magic bytes and headers only
            d = bytes(rng.choice((0xFD, 0xFE, 0x00, 0xFF)) for _ in range(rng.randrange(1, 40)))
        elif kind == 10 and blobs:  # Hypothesis' bytes inside a valid frame's body
            blob = rng.choice(blobs)
            d = base[:10] + blob + base[10 + len(blob) :]
        else:  # a replay of old valid traffic
            d = base
        out.append(d)
    return out


def _count(path: str, **kw: int) -> None:
    t = TOTALS.setdefault(path, {})
    for k, v in kw.items():
        t[k] = t.get(k, 0) + v


# ---------------------------------------------------------------------------------------
# The bridge session


def flying_session() -> BridgeSession:
    s = make_session(RunSpec(load_scenario("paper-nominal")))
    s.on_datagram(VEHICLE.encode(codec.Heartbeat(codec.MAV_TYPE_QUADROTOR)), 0.0)
    ok = codec.MAV_RESULT_ACCEPTED
    for _ in range(2):
        s.on_datagram(VEHICLE.encode(codec.CommandAck(codec.MAV_CMD_SET_MESSAGE_INTERVAL, ok)), 0)
    s.on_datagram(VEHICLE.encode(codec.CommandAck(codec.MAV_CMD_COMPONENT_ARM_DISARM, ok)), 0)
    assert s.state == FLYING
    return s


def telemetry(t_us: int, roll: float = 0.01) -> bytes:
    return VEHICLE.encode(
        codec.Attitude(t_us // 1000, roll, -roll, 0.0, 0.0, 0.0, 0.0)
    ) + VEHICLE.encode(codec.HighresImu(t_us, (0.0, 0.0, -9.81), (0.01, 0.0, 0.0)))


@FUZZ
@given(raw=RAW)
def test_bridge_session_survives_hostile_datagrams(raw: tuple[list[bytes], int]) -> None:
    s = flying_session()
    # replays of old traffic: within the half second before the valid samples (a sample
    # further ahead of the latest one than that is refused as forged, _leaps_ahead)
    batch = hostile_batch(raw, lambda rng: [telemetry(rng.randrange(600, 1000) * 1000)], VEHICLE)
    t_us = 10**6  # valid samples come after anything replayed (those are < 1 s)
    answered = 0
    decoder = codec.Decoder()
    for k, d in enumerate(batch):
        s.on_datagram(d, k * 1e-4)
        if k % VALID_EVERY == 0:
            t_us += 1000
            out = s.on_datagram(telemetry(t_us), k * 1e-4)
            cmds = [rx.msg for o in out for rx in decoder.feed(o)]
            assert len(cmds) == 1 and isinstance(cmds[0], codec.SetActuatorControlTarget)
            assert cmds[0].time_usec == t_us and codec.finite(*cmds[0].controls)
            answered += 1
    # replayed genuine telemetry newer than the latest sample is indistinguishable from
    # fresh telemetry without signing, so it may be used too; never anything older
    assert s.state == FLYING and s.stats.samples >= answered
    assert all(codec.finite(*tq) for tq in s.trace.torque_nm)
    ds = s.decoder.stats
    _count(
        "bridge",
        datagrams=len(batch),
        valid_sent=answered,
        valid_lost=0,
        rejected_values=s.stats.rejected_values,
        foreign=s.stats.foreign_sender,
        bad_crc=ds.bad_crc,
        truncated=ds.truncated,
        mavlink1=ds.mavlink1,
        unknown_msgid=ds.unknown_msgid,
        oversized=ds.oversized,
    )


# ---------------------------------------------------------------------------------------
# The vehicle


def armed_vehicle() -> Vehicle:
    sc = load_scenario("paper-nominal")
    v = Vehicle(sc, plant_params_for(sc), VehicleConfig(timing="lockstep"))
    v.on_datagram(
        BRIDGE.encode(codec.CommandLong(codec.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,) + (0.0,) * 6)),
        0.0,
    )
    assert v.armed
    return v


def answer(v: Vehicle) -> bytes:
    return BRIDGE.encode(
        codec.SetActuatorControlTarget(v.time_us, (0.01, -0.01, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0))
    )


@FUZZ
@given(raw=RAW)
def test_vehicle_survives_hostile_datagrams(raw: tuple[list[bytes], int]) -> None:
    v = armed_vehicle()
    v.step_lockstep()
    batch = hostile_batch(
        raw,
        lambda rng: [
            BRIDGE.encode(codec.SetActuatorControlTarget(0, (0.1, 0.0, 0.0, 0.5) + (0.0,) * 4))
        ],
        BRIDGE,
    )
    steps = 0
    for k, d in enumerate(batch):
        v.on_datagram(d, k * 1e-4)
        if k % VALID_EVERY == 0:
            v.on_datagram(answer(v), k * 1e-4)
            assert v.lockstep_ready  # the valid answer got through
            assert v.step_lockstep()
            steps += 1
    assert v.armed and v.stats.lockstep_steps == steps
    assert all(math.isfinite(x) for x in tuple(v.state.quat) + tuple(v.state.rate_frd_rad_s))
    ds = v.decoder.stats
    _count(
        "vehicle",
        datagrams=len(batch),
        valid_sent=steps,
        valid_lost=0,
        rejected_values=v.link.rejected_values,
        foreign=v.link.foreign_sender,
        stale_or_future=v.link.stale_commands + v.link.future_commands,
        bad_crc=ds.bad_crc,
        truncated=ds.truncated,
        mavlink1=ds.mavlink1,
        unknown_msgid=ds.unknown_msgid,
        oversized=ds.oversized,
    )


# ---------------------------------------------------------------------------------------
# The log replay's open-loop receiver


def _view() -> AttitudeView:
    t = np.linspace(0.0, 1000.0, 11)
    z = np.zeros_like(t)
    values: dict[str, Any] = {f.name: None for f in fields(AttitudeView)}
    values.update(kind="synthetic", t0_s=0.0, time_s=t)
    for name in ("roll", "pitch", "yaw", "roll_des", "pitch_des", "yaw_des"):
        values[f"{name}_rad"] = z
    return AttitudeView(**values)


VIEW = _view()


@FUZZ
@given(raw=RAW)
def test_open_loop_replay_receiver_survives_hostile_datagrams(
    raw: tuple[list[bytes], int],
) -> None:
    rec = OpenLoopRecorder("pid", VIEW)
    # replays of old traffic: within the half second before the valid samples (a sample
    # further ahead of the latest one than that is refused as forged, _leaps_ahead)
    batch = hostile_batch(raw, lambda rng: [telemetry(rng.randrange(600, 1000) * 1000)], VEHICLE)
    ms = 10**6
    sent = ignored = 0
    for k, d in enumerate(batch):
        rec.feed(d)
        if k % VALID_EVERY == 0:
            ms += 1
            decoded = rec.decoder.stats.by_name.get("ATTITUDE", 0)
            before = len(rec.rows)
            rec.feed(VEHICLE.encode(codec.Attitude(ms, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0)))
            assert rec.decoder.stats.by_name["ATTITUDE"] == decoded + 1  # still decoded
            # This receiver takes ATTITUDE from any sender and never goes back in time, so
            # a stranger's far-future frame makes it ignore later genuine ones (counted).
            ignored += len(rec.rows) == before
            sent += 1
    assert all(math.isfinite(r["torque_roll_nm"]) for r in rec.rows)
    _count("replay", datagrams=len(batch), valid_sent=sent, valid_lost=0, valid_ignored=ignored)


def test_fuzz_totals_reach_the_bound() -> None:
    """Runs after the three above (file order): each path got its 100,000 datagrams."""
    print("fuzz totals:", TOTALS)  # shown with pytest -s
    for path in ("bridge", "vehicle", "replay"):
        assert TOTALS[path]["datagrams"] >= EXAMPLES * BATCH
        assert TOTALS[path]["valid_lost"] == 0


def test_frame_inside_garbage_with_stray_magic_bytes_is_recovered() -> None:
    good = VEHICLE.encode(codec.Attitude(5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    for junk in (b"\xfe\x40", b"\xfd\x30\x00\x00\x00\x01\x01\xff\xff\x7f", b"\xfe", b"\xfd"):
        out = codec.Decoder().feed(junk + good)
        assert [type(r.msg) for r in out] == [codec.Attitude], junk
    assert struct.calcsize("<H") == 2
