"""Extreme field values at every encoder, and hostile datagrams at the recorder's path.

Every modelled message is framed with the extreme values of each field type (integer
limits, float32 limits, inf, NaN, -0.0, denormals) and must decode, re-encode and record
without an exception. The recorder (the encoder that turns the link into run.mcap and
traffic.tlog) gets the same 100,000 hostile datagrams per direction as the other receive
paths (tests/test_fuzz.py), the extreme frames among them: none may raise, none may be
dropped unrecorded.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given

from mavctl.link import codec
from mavctl.recording.recorder import Recorder
from mavctl.run.runner import RunSpec, make_session
from sitl_plant.scenario import load_scenario
from tests.test_fuzz import (
    BRIDGE,
    FUZZ,
    MODELLED,
    RAW,
    VEHICLE,
    _count,
    extreme_frames,
    hostile_batch,
    telemetry,
)

HUGE = (1e39, -1e300, math.inf, -math.inf, math.nan, 5e-324)


def test_every_extreme_frame_decodes_and_re_encodes() -> None:
    frames = extreme_frames(VEHICLE)
    dec = codec.Decoder()
    got = [rx.msg for f in frames for rx in dec.feed(f)]
    assert len(got) == len(frames) == 8 * len(MODELLED)
    enc = codec.Encoder(1, 1)
    for msg in got:
        again = dec.feed(enc.encode(msg))
        assert len(again) == 1 and type(again[0].msg) is type(msg)


@pytest.mark.parametrize("cls", MODELLED, ids=lambda c: c.__name__)
def test_each_encoder_takes_out_of_range_floats_and_refuses_bad_ints_cleanly(cls: type) -> None:
    """A diverging plant's state (floats beyond float32) goes out as +-inf; an integer that
    does not fit is a CodecError, never OverflowError or struct.error."""
    enc = codec.Encoder(1, 1)
    base = codec.Decoder().feed(extreme_frames(VEHICLE)[8 * MODELLED.index(cls)])[0].msg
    for huge in HUGE:
        # a float field takes a float, a vector field a tuple: the value's type is the field's
        changes: dict[str, Any] = {}
        for f in dataclasses.fields(base):
            v = getattr(base, f.name)
            if isinstance(v, float):
                changes[f.name] = huge
            elif isinstance(v, tuple) and v and isinstance(v[0], float):
                changes[f.name] = (huge,) * len(v)
        if not changes:
            continue
        frame = enc.encode(dataclasses.replace(base, **changes))
        assert len(codec.Decoder().feed(frame)) == 1
    ints = [f.name for f in dataclasses.fields(base) if type(getattr(base, f.name)) is int]
    for name in ints:
        with pytest.raises(codec.CodecError):
            too_wide: dict[str, Any] = {name: 2**70}
            enc.encode(dataclasses.replace(base, **too_wide))
    # the per-step fast paths too
    for huge in HUGE:
        enc.encode_attitude(1, huge, huge, huge, huge, huge, huge)
        enc.encode_highres_imu(1, (huge,) * 3, (huge,) * 3)
        enc.encode_actuator_control_target(1, (huge,) * 8)


_SESSION = make_session(RunSpec(load_scenario("paper-nominal")))
_TMP = Path(tempfile.mkdtemp(prefix="mavctl-fuzz-recorder-"))
_RUNS = [0]


@FUZZ
@given(raw=RAW)
def test_recorder_survives_hostile_datagrams(raw: tuple[list[bytes], int]) -> None:
    """Both directions: what the vehicle sent (rx) and what the bridge sent (tx)."""
    _RUNS[0] += 1
    folder = _TMP / f"run{_RUNS[0]}"
    rec = Recorder(folder, in_process=True, flush_interval_s=1e9, clock=lambda: 0.0)
    rx = hostile_batch(raw, lambda rng: [telemetry(rng.randrange(0, 2000) * 1000)], VEHICLE)
    tx = hostile_batch(
        raw,
        lambda rng: [BRIDGE.encode_actuator_control_target(rng.randrange(2000) * 1000, (0.1,) * 8)],
        BRIDGE,
    )
    for k, (a, b) in enumerate(zip(rx, tx, strict=True)):
        rec.on_rx(a, k * 1e-4)
        rec.on_tx([b], k * 1e-4)
        if k % 100 == 99:
            rec.on_timer(_SESSION)
    rec.close(_SESSION)
    enc = rec._encoder
    assert enc is not None and enc.unrecordable == 0 and enc.error is None
    summary = rec.summary()
    assert summary["complete"], summary
    _count("recorder", datagrams=len(rx) + len(tx), implausible=enc.implausible)
    for p in folder.iterdir():
        p.unlink()
    folder.rmdir()
