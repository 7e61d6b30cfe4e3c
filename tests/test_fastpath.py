"""The fast paths of the hot loop agree with the readable versions they stand in for."""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavctl.airframe import (
    SOLO,
    Airframe,
    FrameLayout,
    MixResult,
    _compute_inverse,
    _compute_mixer,
    _mixing,
    inverse_mixer_matrix,
    mix_with_limits,
    mixer_matrix,
    motor_outputs_from_thrusts,
    thrusts_from_motor_outputs,
    wrench_from_motor_thrusts,
)
from mavctl.control.base import (
    ControllerContext,
    Diagnostics,
    Measurement,
    Reference,
)
from mavctl.control.registry import make_controller
from mavctl.link import codec
from mavctl.run.control_loop import StepReference
from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec
from sitl_plant.dynamics import (
    PlantInput,
    PlantState,
    derivative,
    ideal_torque_input,
    initial_state,
    motor_input,
)
from sitl_plant.integrator import clamp_motor_commands, integrate, rk4_step
from sitl_plant.params import PlantParams
from sitl_plant.reference import derivative_reference, mix_with_limits_reference, rk4_reference
from sitl_plant.scenario import bundled_scenarios, load_scenario
from sitl_plant.sensors import SensorModel, SensorParams, SensorReading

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


# --- plant, mixer, sensors and controllers: the fast versions against readable ones --------


def _bits(value: Any) -> str:
    """repr tells -0.0 from 0.0 and shows NaN, so equal reprs mean bit-identical floats."""
    return repr(value)


_AIRFRAMES = (
    SOLO,
    Airframe(layout=FrameLayout.PLUS),
    Airframe(arm_length_m=0.31, yaw_torque_per_thrust_m=0.011, motor_max_thrust_n=9.5),
)
torques = st.floats(-1e6, 1e6, allow_nan=False) | st.sampled_from([0.0, -0.0, 1e-310, -1e300])


@settings(max_examples=300)
@given(st.sampled_from(_AIRFRAMES), torques, torques, torques, st.floats(-10.0, 60.0))
def test_mix_with_limits_matches_the_readable_mixer(
    airframe: Airframe, tx: float, ty: float, tz: float, thrust: float
) -> None:
    got = mix_with_limits(airframe, (tx, ty, tz), thrust)
    want = mix_with_limits_reference(airframe, (tx, ty, tz), thrust)
    assert type(got) is MixResult
    assert _bits(
        (
            got.motor_thrust_n,
            got.torque_frd_nm,
            got.thrust_n,
            got.saturated,
            got.saturated_axes,
            got.thrust_limited,
        )
    ) == _bits(want)


def test_mixer_matrices_are_cached_per_airframe_value() -> None:
    for airframe in _AIRFRAMES:
        assert mixer_matrix(airframe) == _compute_mixer(airframe)
        assert inverse_mixer_matrix(airframe) == _compute_inverse(_compute_mixer(airframe))
    twin = dataclasses.replace(SOLO)  # equal, not identical: the same entry
    assert _mixing(twin) is _mixing(SOLO)
    other = dataclasses.replace(SOLO, arm_length_m=0.3)
    assert mixer_matrix(other) != mixer_matrix(SOLO)
    with pytest.raises(ValueError, match="non-finite"):
        mix_with_limits(SOLO, (math.nan, 0.0, 0.0), 10.0)


@given(st.tuples(*[st.floats(-20.0, 20.0)] * 4))
def test_motor_output_conversions_match_the_generators(f: tuple[float, ...]) -> None:
    k = 1.0 / SOLO.motor_max_thrust_n
    fmax = SOLO.motor_max_thrust_n
    assert motor_outputs_from_thrusts(SOLO, f) == tuple(min(max(v * k, 0.0), 1.0) for v in f)
    assert thrusts_from_motor_outputs(SOLO, f) == tuple(min(max(v, 0.0), 1.0) * fmax for v in f)
    m = _compute_mixer(SOLO)
    v = tuple(r[0] * f[0] + r[1] * f[1] + r[2] * f[2] + r[3] * f[3] for r in m)
    assert wrench_from_motor_thrusts(SOLO, (f[0], f[1], f[2], f[3])) == ((v[0], v[1], v[2]), v[3])
    with pytest.raises(ValueError, match="expected 4"):
        motor_outputs_from_thrusts(SOLO, f[:3])


small = st.floats(-3.0, 3.0)


@settings(max_examples=200)
@given(
    st.tuples(small, small, small),
    st.tuples(small, small, small),
    st.tuples(*[st.floats(-2.0, 12.0)] * 4),
    st.tuples(small, small, small),
    st.booleans(),
    st.tuples(*[st.booleans()] * 4),
)
def test_plant_step_matches_the_readable_derivative_and_rk4(
    angles: tuple[float, float, float],
    rates: tuple[float, float, float],
    motors: tuple[float, float, float, float],
    torque: tuple[float, float, float],
    use_motors: bool,
    flags: tuple[bool, bool, bool, bool],
) -> None:
    params = PlantParams(
        body_gyroscopic=flags[0],
        propeller_gyroscopic=flags[1],
        aero_friction=flags[2],
        motor_lag=flags[3],
        payload_kg=0.3,
        inertia_delta_kgm2=((1e-3, 2e-4, 0.0), (2e-4, -1e-3, 1e-4), (0.0, 1e-4, 2e-3)),
    )
    x = initial_state(*angles, rates, params=params, motor_thrust_n=(3.0, 4.0, 5.0, 6.0))
    u = (
        motor_input(motors, (0.1, -0.2, 0.05))
        if use_motors
        else ideal_torque_input(torque, (0.1, -0.2, 0.05))
    )
    assert _bits(derivative(0.0, x, u, params)) == _bits(derivative_reference(x, u, params))
    assert type(derivative(0.0, x, u, params)) is PlantState
    if use_motors:  # what integrate() does first
        cmds, _ = clamp_motor_commands(params.airframe, u.motor_thrust_cmd_n)
        u = u._replace(motor_thrust_cmd_n=cmds)
        if not params.motor_lag:
            x = x._replace(f1=cmds[0], f2=cmds[1], f3=cmds[2], f4=cmds[3])
    want = rk4_reference(rk4_reference(x, u, params, 0.0005), u, params, 0.0005)
    params2 = dataclasses.replace(params, physics_rate_hz=2000.0)
    got = integrate(x, u, params2, 0.0, 0.001)
    assert type(got) is PlantState
    assert _bits(got) == _bits(want)
    # the generic path (any derivative function) gives the same step
    generic = rk4_step(lambda t, s, uu, pp: derivative(t, s, uu, pp), 0.0, x, u, params, 0.0005)
    assert _bits(generic) == _bits(rk4_step(derivative, 0.0, x, u, params, 0.0005))


@given(st.tuples(*[st.floats(allow_nan=True, allow_infinity=True)] * 4))
def test_clamp_motor_commands_matches_the_loop(cmds: tuple[float, float, float, float]) -> None:
    fmax = SOLO.motor_max_thrust_n
    if not all(math.isfinite(c) for c in cmds):
        with pytest.raises(ValueError, match="not finite"):
            clamp_motor_commands(SOLO, cmds)
        return
    out = tuple(0.0 if c < 0.0 else (fmax if c > fmax else c) for c in cmds)
    flags = tuple(o != c for o, c in zip(out, cmds, strict=True))
    assert _bits(clamp_motor_commands(SOLO, cmds)) == _bits((out, flags))


@pytest.mark.parametrize("bias", [(0.0, 0.0, 0.0), (-0.0, 0.0, 0.0), (0.01, 0.0, -0.02)])
def test_exact_sensor_path_is_the_general_one(bias: tuple[float, float, float]) -> None:
    params = PlantParams()
    x = initial_state(0.3, -0.2, 2.9, (0.4, -0.5, 0.6), params=params)
    fast = SensorModel(SensorParams(gyro_bias_rad_s=bias))
    general = SensorModel(SensorParams(gyro_bias_rad_s=bias))
    general._exact = False  # force the branches the fast path stands in for
    a, b = fast.measure(x), general.measure(x)
    assert type(a) is SensorReading and _bits(a) == _bits(b)


def test_aqcsm_follows_a_replaced_params_object() -> None:
    from mavctl.control.aqcsm import AqcsmController, AqcsmParams

    ctx = ControllerContext()
    changed = AqcsmParams(lambda_=(3.0, 4.0, 5.0), beta=(2.0, 2.0, 2.0), omega_bar=(50.0,) * 3)
    swapped = AqcsmController(ctx)
    swapped.params = changed
    fresh = AqcsmController(ctx, changed)
    for t, m, r in _samples(200):
        assert swapped.update(t, m, r) == fresh.update(t, m, r)
        assert swapped.trace_row() == fresh.trace_row()


def _decode_both(datagram: bytes) -> tuple[Any, Any]:
    fast, general = codec.Decoder(), codec.Decoder()
    return (
        (fast.feed(datagram), fast.stats.as_dict()),
        (general._feed(datagram), general.stats.as_dict()),
    )


def _sample_frames() -> list[bytes]:
    enc = codec.Encoder(7, 3)
    return [
        enc.encode_attitude(123, 0.1, -0.2, 3.0, 0.01, 0.02, -0.03),
        enc.encode_highres_imu(10**12, (0.0, 0.1, -9.8), (1e-3, -2e-3, 3e-3)),
        enc.encode_actuator_control_target(5000, (0.1, -0.2, 0.3, 0.5, 0.0, 0.0, 0.0, 0.0)),
        enc.encode(codec.Heartbeat()),
        enc.encode(codec.Statustext(6, "armed")),
        enc.encode(codec.CommandAck(511, 0)),
        enc.encode(codec.RawMessage(0x123, b"\x01\x02")) if codec.known_message_id(0x123) else b"",
    ]


@given(
    st.sampled_from(range(7)),
    st.lists(st.tuples(st.integers(0, 200), st.integers(0, 255)), max_size=3),
    st.integers(-3, 3),
)
def test_single_frame_fast_path_decodes_like_the_general_path(
    which: int, flips: list[tuple[int, int]], resize: int
) -> None:
    frame = bytearray(_sample_frames()[which])
    for pos, value in flips:  # corrupt bytes (header, payload or CRC)
        if frame:
            frame[pos % len(frame)] = value
    if resize > 0:
        frame += bytes(resize)
    elif resize < 0:
        del frame[resize:]
    fast, general = _decode_both(bytes(frame))
    assert fast == general


def test_fast_path_takes_the_common_frames() -> None:
    for frame in _sample_frames()[:3]:
        dec = codec.Decoder()
        (rx,) = dec.feed(frame)
        assert rx.frame == frame and rx.sysid == 7 and rx.compid == 3
        assert dec.stats.frames_ok == 1 and dec.stats.datagrams == 1
        assert _decode_both(frame)[0] == _decode_both(frame)[1]


@given(
    st.lists(st.sampled_from(range(6)), min_size=1, max_size=4),
    st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)), max_size=2),
)
def test_multi_frame_fast_path_decodes_like_the_general_path(
    which: list[int], flips: list[tuple[int, int]]
) -> None:
    frames = _sample_frames()
    datagram = bytearray(b"".join(frames[w] for w in which))
    for pos, value in flips:
        datagram[pos % len(datagram)] = value
    fast, general = _decode_both(bytes(datagram))
    assert fast == general


# --- the step reference the control loop looks up (mavctl.run.control_loop.StepReference)


@pytest.mark.parametrize("name", bundled_scenarios())
def test_step_reference_is_the_scenarios_reference(name: str) -> None:
    sc = load_scenario(name)
    ref = StepReference(sc.initial_rad, *sc.reference_timeline())
    times, _ = sc.reference_timeline()
    probes = [0.0, -1.0, sc.duration_s, sc.duration_s + 1.0]
    for t in times:  # each step time exactly, and the floats on either side of it
        probes += [t, math.nextafter(t, -math.inf), math.nextafter(t, math.inf)]
    probes += [sc.duration_s * k / 97 for k in range(98)]
    for t in probes:
        assert ref(t) == sc.reference_at(t), (name, t)


def test_step_reference_refuses_mismatched_steps() -> None:
    with pytest.raises(ValueError, match="one angle triple per step time"):
        StepReference((0.0, 0.0, 0.0), (0.5, 1.0), ((0.1, 0.0, 0.0),))


def test_session_flies_the_step_reference() -> None:
    spec = RunSpec(scenario=load_scenario("paper-nominal"))
    r = run_inprocess(spec)
    assert isinstance(r.session.reference_at, StepReference)
    ref = r.session.trace.ref_rad
    t = r.session.trace.time_s
    assert all(ref[i] == spec.scenario.reference_at(t[i]) for i in range(0, len(t), 50))
