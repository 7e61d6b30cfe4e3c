"""Bit-identity fingerprints of lockstep runs (a guard for performance work).

``python -m bench.identity record FILE`` runs a grid of in-process lockstep runs (every
bundled scenario, several controllers and all three output modes, plus one scenario with
sensor noise) and writes, per run, a SHA-256 of every datagram each side sent (in order),
of the bridge's trace, of the vehicle's final state and counters, and of the metrics record
without its wall-clock fields. ``python -m bench.identity check FILE`` recomputes them and
lists every run that differs. Same fingerprints = same bytes on the wire and the same
trajectory.

``python -m bench.identity metrics DIR_A DIR_B`` compares two folders of
``mavctl sitl --json`` outputs (one JSON per run) on every number except the wall-clock
ones.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from mavctl.run import loop as loop_module
from mavctl.run.control_loop import BridgeSession
from mavctl.run.fingerprint import noisy_scenario, strip_wall, trajectory
from mavctl.run.runner import RunSpec
from mavctl.run.runner import make_session as runner_make_session
from sitl_plant.scenario import bundled_scenarios, load_scenario
from sitl_plant.vehicle import Vehicle

CONTROLLERS = ("aqcsm", "aqcsm-tde", "aqcsm-direct", "smc", "smc-bl", "pid")
OUTPUTS = ("torque", "motors", "attitude-target")


def _hashing(fn: Callable[..., list[bytes]], h: Any) -> Callable[..., list[bytes]]:
    def wrapped(*args: Any, **kwargs: Any) -> list[bytes]:
        out = fn(*args, **kwargs)
        for d in out:
            h.update(len(d).to_bytes(4, "little"))
            h.update(d)
        return out

    return wrapped


def fingerprint(spec: RunSpec) -> dict[str, str]:
    """Run ``spec`` in-process and fingerprint everything it produced."""
    to_vehicle = hashlib.sha256()
    to_bridge = hashlib.sha256()
    make_session = runner_make_session  # what mavctl.run.loop uses
    make_vehicle = loop_module.make_vehicle

    def session_factory(s: RunSpec) -> BridgeSession:
        session = make_session(s)
        for name in ("start", "handle_timer", "on_datagram"):
            setattr(session, name, _hashing(getattr(session, name), to_vehicle))
        return session

    def vehicle_factory(s: RunSpec) -> Vehicle:
        vehicle = make_vehicle(s)
        for name in ("greet", "on_datagram", "step_lockstep"):
            setattr(vehicle, name, _hashing(getattr(vehicle, name), to_bridge))
        return vehicle

    setattr(loop_module, "make_session", session_factory)  # noqa: B010
    setattr(loop_module, "make_vehicle", vehicle_factory)  # noqa: B010
    try:
        result = loop_module.run_inprocess(spec)
    finally:
        setattr(loop_module, "make_session", make_session)  # noqa: B010
        setattr(loop_module, "make_vehicle", make_vehicle)  # noqa: B010
    return {
        "to_vehicle": to_vehicle.hexdigest(),
        "to_bridge": to_bridge.hexdigest(),
        **trajectory(result),
    }


def grid(tmp: Path) -> Iterator[tuple[str, RunSpec]]:
    for name in bundled_scenarios():
        scenario = load_scenario(name)
        controllers = CONTROLLERS if name in ("paper-nominal", "paper-disturbance") else ("aqcsm",)
        for controller in controllers:
            for output in OUTPUTS:
                yield (
                    f"{name}/{controller}/{output}",
                    RunSpec(scenario=scenario, controller=controller, output=output),
                )
    scenario = noisy_scenario(tmp)
    for controller in CONTROLLERS:
        for output in OUTPUTS:
            yield (
                f"noisy/{controller}/{output}",
                RunSpec(scenario=scenario, controller=controller, output=output),
            )
    scenario = load_scenario("paper-nominal")
    for rate in (250.0, 400.0, 2000.0):
        yield (
            f"paper-nominal/aqcsm/torque@{rate:g}Hz",
            RunSpec(scenario=scenario, control_rate_hz=rate, physics_rate_hz=max(rate, 1000.0)),
        )


def compute() -> dict[str, dict[str, str]]:
    with tempfile.TemporaryDirectory() as tmp:
        return {key: fingerprint(spec) for key, spec in grid(Path(tmp))}


def compare_metrics(dir_a: Path, dir_b: Path) -> list[str]:
    """Differences between two folders of ``mavctl sitl --json`` outputs (wall fields aside)."""
    problems = []
    for a in sorted(dir_a.glob("*.json")):
        b = dir_b / a.name
        if not b.exists():
            problems.append(f"{a.name}: missing in {dir_b}")
            continue
        ra = strip_wall(json.loads(a.read_text()))
        rb = strip_wall(json.loads(b.read_text()))
        if ra != rb:
            problems.append(f"{a.name}: differs")
    return problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.identity", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    for name in ("record", "check"):
        sub.add_parser(name).add_argument("file", type=Path)
    pm = sub.add_parser("metrics")
    pm.add_argument("dir_a", type=Path)
    pm.add_argument("dir_b", type=Path)
    args = p.parse_args(argv)
    from mavctl import accel

    if args.command != "metrics" and accel.state().active:
        # it wraps the endpoints' methods, which compiled classes do not allow; the
        # compiled build has its own bit-identity check (mavctl accel build)
        print("bench.identity fingerprints the sources: run it with MAVCTL_PURE=1")
        return 2
    if args.command == "metrics":
        problems = compare_metrics(args.dir_a, args.dir_b)
        n = len(list(args.dir_a.glob("*.json")))
        for line in problems:
            print(line)
        print(f"{n - len(problems)}/{n} metrics records identical")
        return 1 if problems else 0
    prints = compute()
    if args.command == "record":
        args.file.write_text(json.dumps(prints, indent=1, sort_keys=True) + "\n")
        print(f"{len(prints)} runs fingerprinted into {args.file}")
        return 0
    ref = json.loads(args.file.read_text())
    bad = [k for k in sorted(set(ref) | set(prints)) if ref.get(k) != prints.get(k)]
    for k in bad:
        diff = [
            f
            for f in ("to_vehicle", "to_bridge", "trace", "vehicle", "metrics")
            if ref.get(k, {}).get(f) != prints.get(k, {}).get(f)
        ]
        print(f"DIFFERS {k}: {', '.join(diff)}")
    print(f"{len(prints) - len(bad)}/{len(prints)} runs bit-identical")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
