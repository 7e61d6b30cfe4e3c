"""Micro-benchmarks: controller update, plant step, MAVLink encode/decode (sections 1-3),
latency compensation (section 3b)."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from bench.common import loop_us, per_call_us
from mavctl.control.base import ControllerContext, Measurement, Reference
from mavctl.control.registry import make_controller
from mavctl.link import codec
from mavctl.link.predict import LatencyPredictor
from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec
from sitl_plant.dynamics import ideal_torque_input, initial_state, motor_input
from sitl_plant.integrator import integrate
from sitl_plant.params import PlantParams
from sitl_plant.scenario import load_scenario

CONTROLLERS = ("aqcsm", "aqcsm-tde", "smc", "pid")


def _samples() -> list[tuple[float, Measurement, Reference]]:
    """The measurements and references of a paper-nominal run (a realistic input sequence)."""
    spec = RunSpec(scenario=load_scenario("paper-nominal"))
    tr = run_inprocess(spec).session.trace
    return [
        (t, Measurement(t, a[0], a[1], a[2], w), Reference(r[0], r[1], r[2]))
        for t, a, w, r in zip(tr.time_s, tr.angle_rad, tr.rate_rad_s, tr.ref_rad, strict=True)
    ]


def controllers(runs: int) -> dict[str, Any]:
    """µs per 3-axis ``update`` over the 5001 samples of a paper-nominal run."""
    samples = _samples()
    context = ControllerContext()
    out: dict[str, Any] = {}
    for name in CONTROLLERS:
        ctl = make_controller(name, context)

        def run(ctl: Any = ctl) -> int:
            ctl.reset()
            update = ctl.update
            for t, m, r in samples:
                update(t, m, r)
            return len(samples)

        def run_diag(ctl: Any = ctl) -> int:
            ctl.reset()
            update = ctl.update
            for t, m, r in samples:
                update(t, m, r)
                ctl.diagnostics  # noqa: B018 (what the bridge reads per step)
            return len(samples)

        out[name] = {
            "update_us": loop_us(run, runs),
            "update_and_diagnostics_us": loop_us(run_diag, runs),
        }
    return out


def plant(runs: int, calls: int = 5000) -> dict[str, Any]:
    """µs per 1 ms control period of ``integrate`` (RK4 sub-steps included)."""
    out: dict[str, Any] = {}
    for physics_hz in (1000.0, 4000.0):
        params = PlantParams(physics_rate_hz=physics_hz)
        x0 = initial_state(0.1, -0.05, 0.3, (0.2, -0.1, 0.05), params=params)
        inputs = {
            "torque": ideal_torque_input((0.01, -0.02, 0.005), (0.5, 0.5, 0.5)),
            "motors": motor_input((4.0, 4.2, 3.9, 4.1), (0.5, 0.5, 0.5)),
        }
        for mode, u in inputs.items():

            def step(u: Any = u, params: PlantParams = params, x0: Any = x0) -> object:
                return integrate(x0, u, params, 0.0, 0.001)

            out[f"{mode}@{physics_hz:g}Hz"] = {
                "substeps": round(physics_hz / 1000.0),
                "period_us": per_call_us(step, calls, runs),
            }
    return out


def _hot_messages() -> dict[str, tuple[codec.Message, Any]]:
    """Each hot message as our dataclass and as the equivalent pymavlink object."""
    q = (0.99, 0.01, -0.02, 0.1)
    return {
        "ATTITUDE": (
            codec.Attitude(123456, 0.1, -0.2, 0.3, 0.01, -0.02, 0.03),
            mavlink2.MAVLink_attitude_message(123456, 0.1, -0.2, 0.3, 0.01, -0.02, 0.03),
        ),
        "HIGHRES_IMU": (
            codec.HighresImu(123456789, (0.1, -0.2, -9.8), (0.01, -0.02, 0.03)),
            mavlink2.MAVLink_highres_imu_message(
                123456789, 0.1, -0.2, -9.8, 0.01, -0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0b111111, 0
            ),
        ),
        "SET_ACTUATOR_CONTROL_TARGET": (
            codec.SetActuatorControlTarget(
                123456789, (0.01, -0.02, 0.003, 0.5, 0.0, 0.0, 0.0, 0.0)
            ),
            mavlink2.MAVLink_set_actuator_control_target_message(
                123456789, 0, 1, 1, [0.01, -0.02, 0.003, 0.5, 0.0, 0.0, 0.0, 0.0]
            ),
        ),
        "HIL_ACTUATOR_CONTROLS": (
            codec.HilActuatorControls(123456789, (0.41, 0.42, 0.43, 0.44) + (0.0,) * 12),
            mavlink2.MAVLink_hil_actuator_controls_message(
                123456789, [0.41, 0.42, 0.43, 0.44] + [0.0] * 12, 0, 0
            ),
        ),
        "SET_ATTITUDE_TARGET": (
            codec.SetAttitudeTarget(123456, q, (0.1, -0.2, 0.3), 0.5, 128),
            mavlink2.MAVLink_set_attitude_target_message(
                123456, 1, 1, 128, list(q), 0.1, -0.2, 0.3, 0.5
            ),
        ),
    }


def codec_costs(runs: int, calls: int = 20000) -> dict[str, Any]:
    """µs per message: encode (message -> framed bytes) and decode (bytes -> message)."""
    out: dict[str, Any] = {}
    enc = codec.Encoder(1, 1)
    dec = codec.Decoder()
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    for name, (ours, theirs) in _hot_messages().items():
        frame = enc.encode(ours)
        fields = [getattr(theirs, f) for f in theirs.fieldnames]
        cls = type(theirs)
        buf = theirs.pack(mav)

        def ours_encode(m: codec.Message = ours) -> object:
            return enc.encode(m)

        def ours_decode(f: bytes = frame) -> object:
            return dec.feed(f)

        def py_encode(cls: Any = cls, fields: list[Any] = fields) -> object:
            return cls(*fields).pack(mav)  # what a pymavlink sender does per message

        def py_decode(b: bytes = buf) -> object:
            return mav.parse_buffer(b)

        out[name] = {
            "frame_bytes": len(frame),
            "ours_encode_us": per_call_us(ours_encode, calls, runs),
            "ours_decode_us": per_call_us(ours_decode, calls, runs),
            "pymavlink_encode_us": per_call_us(py_encode, calls, runs),
            "pymavlink_decode_us": per_call_us(py_decode, calls, runs),
        }
    return out


def predictor(runs: int, calls: int = 20000) -> dict[str, Any]:
    """µs per fresh sample of latency compensation (observe + target + predict + record the
    command), at the horizons 5 ms of uniform jitter gives (median 3.5 ms, up to 7)."""
    out: dict[str, Any] = {}
    for horizon_ms in (1.0, 3.5, 7.0):
        p = LatencyPredictor((0.00885, 0.0155, 0.02309))
        h = horizon_ms * 1e-3
        state = {"k": 0}

        def step(p: LatencyPredictor = p, h: float = h, state: dict[str, int] = state) -> object:
            k = state["k"] = state["k"] + 1
            stamp = k * 0.001
            p.observe(stamp + h, stamp)  # every sample as late: age 0, delay = h
            target = stamp + h
            r = p.predict(stamp, (0.1, -0.05, 0.3), (0.2, -0.1, 0.05), target)
            p.commanded(target, (0.01, -0.02, 0.005))
            return r

        out[f"horizon {horizon_ms:g} ms"] = {"sample_us": per_call_us(step, calls, runs)}
    return out
