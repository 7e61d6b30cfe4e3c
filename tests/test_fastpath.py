"""The fast paths of the hot loop agree with the readable versions they stand in for."""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavctl.control.base import ControllerContext, Diagnostics, Measurement, Reference
from mavctl.control.registry import make_controller
from mavctl.link import codec
from mavctl.loop import run_inprocess
from mavctl.runner import RunSpec
from sitl_plant.dynamics import PlantInput, PlantState, derivative, initial_state, motor_input
from sitl_plant.integrator import clamp_motor_commands, integrate, rk4_step
from sitl_plant.params import PlantParams
from sitl_plant.scenario import load_scenario

floats = st.floats(allow_nan=True, allow_infinity=True, width=32)
vec3 = st.tuples(floats, floats, floats)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)


def _pair() -> tuple[codec.Encoder, codec.Encoder]:
    return codec.Encoder(1, 1), codec.Encoder(1, 1)


@given(u32, floats, floats, floats, vec3)
def test_encode_attitude_is_encode_of_the_message(
    t: int, roll: float, pitch: float, yaw: float, w: tuple[float, float, float]
) -> None:
    fast, readable = _pair()
    for _ in range(2):  # the sequence number advances the same way
        assert fast.encode_attitude(t, roll, pitch, yaw, *w) == readable.encode(
            codec.Attitude(t, roll, pitch, yaw, *w)
        )


@given(u64, vec3, vec3, st.integers(0, 0xFFFF))
def test_encode_highres_imu_is_encode_of_the_message(
    t: int, accel: tuple[float, float, float], gyro: tuple[float, float, float], fields: int
) -> None:
    fast, readable = _pair()
    assert fast.encode_highres_imu(t, accel, gyro) == readable.encode(
        codec.HighresImu(t, accel, gyro)
    )
    assert fast.encode_highres_imu(t, accel, gyro, fields) == readable.encode(
        codec.HighresImu(t, accel, gyro, fields)
    )


@given(u64, st.lists(floats, min_size=8, max_size=8), st.integers(0, 255), st.integers(0, 255))
def test_encode_actuator_control_target_is_encode_of_the_message(
    t: int, controls: list[float], system: int, component: int
) -> None:
    fast, readable = _pair()
    c = tuple(controls)
    assert fast.encode_actuator_control_target(t, c, 0, system, component) == readable.encode(
        codec.SetActuatorControlTarget(t, c, 0, system, component)
    )


def test_fast_encoders_reject_what_encode_rejects() -> None:
    enc = codec.Encoder(1, 1)
    with pytest.raises(codec.CodecError, match="Attitude"):
        enc.encode_attitude(-1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(codec.CodecError, match="HighresImu"):
        enc.encode_highres_imu(-1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(codec.CodecError, match="SetActuatorControlTarget"):
        enc.encode_actuator_control_target(-1, (0.0,) * 8)
    with pytest.raises(codec.CodecError, match="SetActuatorControlTarget"):
        enc.encode(codec.SetActuatorControlTarget(-1, (0.0,) * 8))


def _truncated_readable(payload: bytes) -> bytes:
    """MAVLink 2 payload truncation as the specification words it."""
    n = len(payload)
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    return payload[:n]


@given(st.binary(max_size=40), st.integers(0, 20))
def test_frame_truncation_matches_the_specification(head: bytes, zeros: int) -> None:
    payload = head + bytes(zeros)
    frame = codec.Encoder(1, 1)._frame(0, 50, payload)
    body = _truncated_readable(payload)
    assert frame[1] == len(body)
    assert frame[codec.HEADER_V2_LEN : codec.HEADER_V2_LEN + len(body)] == body
    # and the frame checks out with the decoder's own CRC
    (rx,) = codec.Decoder().feed(frame)
    assert rx.msgid == 0


def _message_classes() -> list[type]:
    return [*codec._SPECS, codec.RawMessage, codec.Received]


@pytest.mark.parametrize("cls", _message_classes(), ids=lambda c: c.__name__)
def test_direct_init_builds_the_same_frozen_dataclass(cls: type) -> None:
    values: dict[str, Any] = {}
    for i, f in enumerate(dataclasses.fields(cls)):
        values[f.name] = (i, f.name)  # any distinct object will do
    obj = cls(**values)
    assert dataclasses.asdict(obj) == {k: v for k, v in values.items()} or cls is codec.Received
    assert all(getattr(obj, k) is v for k, v in values.items())
    assert obj == cls(*values.values())
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(obj, next(iter(values)), 0)
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    required = {k: v for k, v in values.items() if defaults[k] is dataclasses.MISSING}
    obj = cls(**required)
    for k, d in defaults.items():
        if d is not dataclasses.MISSING:
            assert getattr(obj, k) == d
    assert dataclasses.replace(obj, **required) == obj


def _samples(n: int = 400) -> list[tuple[float, Measurement, Reference]]:
    scenario = dataclasses.replace(load_scenario("paper-disturbance"), duration_s=1.0)
    tr = run_inprocess(RunSpec(scenario=scenario)).session.trace
    out = []
    for t, a, w, r in list(zip(tr.time_s, tr.angle_rad, tr.rate_rad_s, tr.ref_rad, strict=True))[
        :n
    ]:
        out.append((t, Measurement(t, a[0], a[1], a[2], w), Reference(r[0] + 0.2, r[1], r[2])))
    return out


def _same(a: tuple[Any, ...], b: tuple[Any, ...]) -> bool:
    return all(
        (isinstance(x, float) and math.isnan(x) and isinstance(y, float) and math.isnan(y))
        or x == y
        for x, y in zip(a, b, strict=True)
    )


def _columns(d: Diagnostics) -> tuple[tuple[Any, ...], ...]:
    axes = d.axes()
    return (
        tuple(a.sigma for a in axes),
        tuple(a.sigma_dot for a in axes),
        tuple(a.alpha for a in axes),
        tuple(a.saturated for a in axes),
    )


@pytest.mark.parametrize("name", ["aqcsm", "aqcsm-tde", "aqcsm-direct", "smc", "smc-bl", "pid"])
def test_trace_row_is_diagnostics_in_columns(name: str) -> None:
    # a small torque limit, so that saturation flags are exercised too
    ctl: Any = make_controller(name, ControllerContext(torque_limit_nm=(0.02, 0.02, 0.02)))
    if name == "pid":
        assert all(
            _same(a, b) for a, b in zip(ctl.trace_row(), _columns(ctl.diagnostics), strict=True)
        )
    saturated = False
    for t, m, r in _samples():
        ctl.update(t, m, r)
        row = ctl.trace_row()
        assert all(_same(a, b) for a, b in zip(row, _columns(ctl.diagnostics), strict=True))
        saturated = saturated or any(row[3])
    assert saturated or name == "pid"  # PID saturates on its normalised output only


class _DiagnosticsOnly:
    """A controller without ``trace_row``: the session falls back to ``diagnostics``."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.name = inner.name

    def reset(self) -> None:
        self.inner.reset()

    def update(self, now_s: float, measurement: Measurement, reference: Reference) -> Any:
        return self.inner.update(now_s, measurement, reference)

    @property
    def diagnostics(self) -> Diagnostics:
        d: Diagnostics = self.inner.diagnostics
        return d


def test_session_trace_is_the_same_with_and_without_trace_row(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from mavctl import runner
    from mavctl.control.registry import make_controller as make

    scenario = dataclasses.replace(load_scenario("paper-nominal"), duration_s=0.8)
    spec = RunSpec(scenario=scenario)
    fast = run_inprocess(spec).session.trace
    monkeypatch.setattr(runner, "make_controller", lambda *a: _DiagnosticsOnly(make(*a)))
    slow_session = run_inprocess(spec).session
    assert not hasattr(slow_session.controller, "trace_row")
    slow = slow_session.trace
    for name in ("time_s", "angle_rad", "torque_nm", "sigma", "sigma_dot", "saturated"):
        assert getattr(fast, name) == getattr(slow, name)
    assert all(_same(a, b) for a, b in zip(fast.alpha, slow.alpha, strict=True))


def _readable_integrate_inputs(x: PlantState, u: PlantInput, params: PlantParams) -> PlantState:
    cmds, _ = clamp_motor_commands(params.airframe, u.motor_thrust_cmd_n)
    u = u._replace(motor_thrust_cmd_n=cmds)
    x = x._replace(f1=cmds[0], f2=cmds[1], f3=cmds[2], f4=cmds[3])
    return rk4_step(derivative, 0.0, x, u, params, 0.001)


@settings(max_examples=50)
@given(st.tuples(*[st.floats(-5.0, 15.0)] * 4), st.booleans())
def test_integrate_motor_path_matches_namedtuple_replace(
    cmds: tuple[float, float, float, float], lag: bool
) -> None:
    params = PlantParams(motor_lag=lag)
    x = initial_state(0.1, -0.2, 0.3, (0.5, -0.4, 0.3), params=params)
    u = motor_input(cmds, (0.1, 0.0, -0.1))
    out = integrate(x, u, params, 0.0, 0.001)
    assert type(out) is PlantState
    if not lag:
        assert out == _readable_integrate_inputs(x, u, params)
    assert type(derivative(0.0, x, u, params)) is PlantState


def test_struct_header_matches_the_format_string() -> None:
    frame = codec.Encoder(7, 9).encode(codec.Heartbeat())
    fields = struct.unpack("<BBBBBBBHB", frame[: codec.HEADER_V2_LEN])
    assert fields[0] == codec.MAGIC_V2 and fields[5:7] == (7, 9)
