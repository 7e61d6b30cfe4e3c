"""What recording costs: the closed-loop rate with and without ``run.mcap``/``traffic.tlog``.

Run as ``python -m bench.bench_recording``; writes ``bench/results_recording.json`` and
prints a summary. Lockstep ``paper-nominal`` (5 s of vehicle time at 1 kHz) over UDP against
the bundled plant, the way ``mavctl sitl`` flies it; runs with and without a recorder
alternate so that a busy machine penalises both alike. The rate is control steps per wall
second from the first step to the last (the loop's own measure).

It also measures the recorder's CPU time per control step, by feeding a recorder the
datagrams and trace of one run: in the bridge process (what the loop pays) and in the
writer process (decoding, JSON, compression, writes: beside the loop). These numbers do
not depend much on how loaded the machine is. ``--in-process`` measures the encoder
running in the bridge process instead (the mode used with ``--foxglove``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from mavctl.recording import TRUTH_RATE_HZ
from mavctl.recording.recorder import Recorder
from mavctl.run.control_loop import BridgeSession
from mavctl.run.runner import RunSpec, make_session
from mavctl.run.sitl import run_sitl
from sitl_plant.scenario import load_scenario

RESULTS = Path(__file__).resolve().parent / "results_recording.json"


def _spec(scenario: str) -> RunSpec:
    return RunSpec(scenario=load_scenario(scenario), timing="lockstep")


async def _one(
    spec: RunSpec, record: bool, compression: str, in_process: bool
) -> tuple[float, int]:
    session = make_session(spec)
    with tempfile.TemporaryDirectory() as tmp:
        recorder = (
            Recorder(Path(tmp), compression=compression, in_process=in_process) if record else None
        )
        result = await run_sitl(
            spec,
            session=session,
            recorder=recorder,
            truth_hz=TRUTH_RATE_HZ if record else 0.0,
        )
        if recorder is not None:
            recorder.close(session)
    steps = len(session.trace.time_s)
    return steps / result.wall_s, steps


class _Tap:
    """Keeps what a recorder would have been given, to replay it into one later."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, Any, float, int]] = []
        self.session: BridgeSession | None = None

    def on_rx(self, datagram: bytes, t_s: float) -> None:
        self.calls.append(("rx", datagram, t_s, self._steps()))

    def on_tx(self, datagrams: list[bytes], t_s: float) -> None:
        self.calls.append(("tx", datagrams, t_s, self._steps()))

    def on_timer(self, session: BridgeSession) -> None:
        self.session = session
        self.calls.append(("timer", None, 0.0, self._steps()))

    def _steps(self) -> int:
        return len(self.session.trace.time_s) if self.session is not None else 0


def recorder_cpu_us_per_step(
    spec: RunSpec, compression: str, in_process: bool
) -> tuple[float, float]:
    """CPU µs per control step replaying one run: (bridge process, writer process)."""
    session = make_session(spec)
    tap = _Tap()
    tap.session = session
    asyncio.run(run_sitl(spec, session=session, recorder=tap, truth_hz=TRUTH_RATE_HZ))
    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(Path(tmp), compression=compression, in_process=in_process)
        c0 = time.process_time()
        for kind, data, t_s, _ in tap.calls:
            if kind == "rx":
                rec.on_rx(data, t_s)
            elif kind == "tx":
                rec.on_tx(data, t_s)
            else:
                rec.on_timer(session)
        rec.close(session)
        cpu = time.process_time() - c0
        writer = float(rec.summary().get("writer_cpu_s") or 0.0)
    steps = max(1, len(session.trace.time_s))
    return cpu / steps * 1e6, writer / steps * 1e6


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--scenario", default="paper-nominal")
    p.add_argument("--repeats", type=int, default=7, help="runs of each kind (default 7)")
    p.add_argument("--compression", default="zstd", choices=("zstd", "lz4", "none"))
    p.add_argument(
        "--in-process", action="store_true", help="encode in the bridge process (no writer)"
    )
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    spec = _spec(args.scenario)
    rates: dict[str, list[float]] = {"without": [], "with": []}
    steps = 0
    asyncio.run(
        _one(spec, False, args.compression, args.in_process)
    )  # warm up (imports, page cache)
    for _ in range(args.repeats):
        for kind in ("without", "with"):
            rate, steps = asyncio.run(_one(spec, kind == "with", args.compression, args.in_process))
            rates[kind].append(rate)
    cpu, writer_cpu = recorder_cpu_us_per_step(spec, args.compression, args.in_process)
    med = {k: statistics.median(v) for k, v in rates.items()}
    best = {k: max(v) for k, v in rates.items()}
    result = {
        "benchmark": "recording",
        "scenario": args.scenario,
        "timing": "lockstep",
        "steps_per_run": steps,
        "repeats": args.repeats,
        "compression": args.compression,
        "writer": "in-process" if args.in_process else "child process",
        "rate_hz": {k: [round(x, 1) for x in v] for k, v in rates.items()},
        "median_rate_hz": {k: round(v, 1) for k, v in med.items()},
        "best_rate_hz": {k: round(v, 1) for k, v in best.items()},
        "cost_pct_median": round(100.0 * (1.0 - med["with"] / med["without"]), 1),
        "cost_pct_best": round(100.0 * (1.0 - best["with"] / best["without"]), 1),
        "recorder_cpu_us_per_step": round(cpu, 2),
        "writer_cpu_us_per_step": round(writer_cpu, 2),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "cpus": os.cpu_count(),
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(
        f"closed loop ({args.scenario}, lockstep, {steps} steps): without recording "
        f"{med['without']:.0f} Hz, with {med['with']:.0f} Hz (median of {args.repeats}); "
        f"cost {result['cost_pct_median']} % (best runs: {result['cost_pct_best']} %); "
        f"recorder CPU {cpu:.1f} µs/step in the bridge, {writer_cpu:.1f} µs/step in the "
        f"writer; load average {result['load_average'][0]} on {os.cpu_count()} CPUs "
        f"-> {args.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
