"""Coverage-guided fuzzing of the receive paths with atheris (long runs, outside the tests).

    pip install 'mavctl[fuzz]'        # atheris
    python -m bench.fuzz_atheris [--target bridge|vehicle|decoder] [libFuzzer flags...]
    python -m bench.fuzz_atheris -atheris_runs=1000000 -max_len=2048 corpus/

Each input is split into datagrams (the first byte says how many, then 2-byte lengths);
they go to the chosen receive path mixed with valid traffic, and the path must never
raise, must keep its state within bounds, and must still answer the valid traffic. Any
exception is a finding: libFuzzer stops and writes the input that caused it.
``tests/test_fuzz.py`` is the bounded version that runs with the test suite.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable

from mavctl.link import codec
from mavctl.link.session import FLYING
from mavctl.run.control_loop import BridgeSession
from mavctl.run.runner import RunSpec, make_session
from sitl_plant.scenario import load_scenario
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for

VEHICLE = codec.Encoder(1, 1)
BRIDGE = codec.Encoder(255, 191)


def split(data: bytes) -> list[bytes]:
    """An input as datagrams: count byte, then (2-byte length, bytes) records."""
    if not data:
        return []
    count, i, out = data[0] % 16 + 1, 1, []
    for _ in range(count):
        if i + 2 > len(data):
            break
        n = int.from_bytes(data[i : i + 2], "little")
        out.append(data[i + 2 : i + 2 + n])
        i += 2 + n
    if i < len(data):
        out.append(data[i:])
    return out


def _session() -> BridgeSession:
    s = make_session(RunSpec(load_scenario("paper-nominal")))
    s.on_datagram(VEHICLE.encode(codec.Heartbeat(codec.MAV_TYPE_QUADROTOR)), 0.0)
    ok = codec.MAV_RESULT_ACCEPTED
    for _ in range(2):
        s.on_datagram(VEHICLE.encode(codec.CommandAck(codec.MAV_CMD_SET_MESSAGE_INTERVAL, ok)), 0)
    s.on_datagram(VEHICLE.encode(codec.CommandAck(codec.MAV_CMD_COMPONENT_ARM_DISARM, ok)), 0)
    assert s.state == FLYING
    return s


def bridge_target() -> Callable[[bytes], None]:
    holder = [_session()]
    t = [10**6]

    def one(data: bytes) -> None:
        s = holder[0]
        for d in split(data):
            s.on_datagram(d, 0.0)
        t[0] += 1000
        pair = VEHICLE.encode(
            codec.Attitude(t[0] // 1000, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0)
        ) + VEHICLE.encode(codec.HighresImu(t[0], (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)))
        before = s.stats.commands_sent
        newest = s.first_sample_us is not None and (s.link.last_sample_us or 0) >= t[0]
        s.on_datagram(pair, 0.0)
        # fresh valid telemetry is answered, unless the input itself carried newer
        # genuine-looking telemetry (it may: unsigned frames are only checked for sanity)
        if s.state == FLYING and not newest and s.stats.commands_sent != before + 1:
            raise AssertionError("a valid sample was not answered")
        for tq in s.trace.torque_nm[-1:]:
            if not all(math.isfinite(x) for x in tq):
                raise AssertionError("non-finite torque")
        if s.done:  # the input ended the flight (it may carry valid frames): start again
            holder[0] = _session()
            t[0] = 10**6

    return one


def vehicle_target() -> Callable[[bytes], None]:
    sc = load_scenario("paper-nominal")
    v = Vehicle(sc, plant_params_for(sc), VehicleConfig(timing="lockstep"))
    arm = codec.CommandLong(codec.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,) + (0.0,) * 6)

    def one(data: bytes) -> None:
        if not v.armed:
            v.on_datagram(BRIDGE.encode(arm), 0.0)
            v.step_lockstep()
        for d in split(data):
            v.on_datagram(d, 0.0)
        v.on_datagram(
            BRIDGE.encode(
                codec.SetActuatorControlTarget(v.time_us, (0.0, 0.0, 0.0, 0.5) + (0.0,) * 4)
            ),
            0.0,
        )
        if v.lockstep_ready:
            v.step_lockstep()
        state = (*v.state.quat, *v.state.rate_frd_rad_s)
        if not all(math.isfinite(x) for x in state):
            raise AssertionError("non-finite vehicle state")

    return one


def decoder_target() -> Callable[[bytes], None]:
    good = VEHICLE.encode(codec.Attitude(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))

    def one(data: bytes) -> None:
        dec = codec.Decoder()
        dec.feed(data)
        if len(dec.feed(good)) != 1:
            raise AssertionError("a valid datagram after garbage was not decoded")
        dec.feed(data + good)  # must not raise (the frame may be lost: see docs/link.md)

    return one


TARGETS = {"bridge": bridge_target, "vehicle": vehicle_target, "decoder": decoder_target}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m bench.fuzz_atheris", add_help=True)
    p.add_argument("--target", choices=list(TARGETS), default="bridge")
    args, rest = p.parse_known_args(argv[1:])
    try:
        import atheris
    except ImportError:
        print("atheris is not installed: pip install 'mavctl[fuzz]'", file=sys.stderr)
        return 2
    atheris.instrument_all()  # coverage of everything imported (the codec, session, vehicle)
    one = TARGETS[args.target]()
    atheris.Setup([argv[0], *rest], one)
    atheris.Fuzz()
    return 0


if __name__ == "__main__":
    sys.exit(main())
