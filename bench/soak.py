"""Soak: a long realtime flight at 1 kHz through ``mavctl sitl``, resident memory sampled.

    python -m bench.soak                      # 1 hour (the target: < 300 MB resident)
    python -m bench.soak --minutes 5          # the short variant
    python -m bench.soak --minutes 5 --every-s 30 --no-record

It writes a scenario of that length (a 10° roll/pitch step and back every 20 s), runs
``python -m mavctl.cli sitl --timing realtime`` on it (recording on, as by default: the
writer process is measured too), and reads VmRSS of the bridge, of the plant child and of
the recording writer from /proc every ``--every-s`` seconds (default 60). Output: a JSON
file (``--json``, default bench/results/soak-<minutes>min.json) and a table on stdout,
with the machine's load and CPU model. The bridge's peak is the whole run's (``ru_maxrss``
from ``wait4``, so the end-of-run metrics count), not only the samples'. Linux only (/proc).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from mavctl.cli import realtime_sitl_command

LIMIT_MB = 300.0


def scenario_toml(duration_s: float) -> str:
    lines = [
        'name = "soak"',
        'description = "long realtime soak: a 10 deg step and back every 20 s"',
        f"duration_s = {duration_s:.1f}",
    ]
    t = 0.5
    sign = 1.0
    while t < duration_s - 1.0:
        lines += [
            "[[reference]]",
            f"time_s = {t:.1f}",
            f"roll_deg = {10.0 * sign:.1f}",
            f"pitch_deg = {-10.0 * sign:.1f}",
        ]
        t += 10.0
        sign = 0.0 if sign else 1.0
    return "\n".join(lines) + "\n"


def _drain(stream: Any, parts: list[str]) -> None:
    for line in stream:
        parts.append(line)


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            text = Path(f"/proc/{pid}/task/{task}/children").read_text().split()
            out += [int(c) for c in text]
    except OSError:
        pass
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def sample(pid: int, t0: float) -> dict[str, Any]:
    row: dict[str, Any] = {"t_s": round(time.monotonic() - t0, 1), "bridge_mb": rss_mb(pid)}
    for child in children(pid):
        cmd = cmdline(child)
        key = "plant_mb" if "sitl_plant" in cmd else "writer_mb" if "writer" in cmd else None
        if key is not None:
            row[key] = rss_mb(child)
    row["load_1min"] = os.getloadavg()[0]
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__.split("\n")[0])
    p.add_argument("--minutes", type=float, default=60.0)
    p.add_argument("--every-s", type=float, default=60.0, help="RSS sampling period")
    p.add_argument("--controller", default="aqcsm")
    p.add_argument("--no-record", action="store_true", help="pass --no-record to mavctl sitl")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if not Path("/proc/self/status").exists():
        print("bench.soak: needs /proc (Linux)", file=sys.stderr)
        return 2
    duration_s = args.minutes * 60.0
    out_json = args.json or Path("bench/results") / f"soak-{args.minutes:g}min.json"
    with tempfile.TemporaryDirectory(prefix="mavctl-soak-") as tmp:
        scenario = Path(tmp) / "soak.toml"
        scenario.write_text(scenario_toml(duration_s), encoding="utf-8")
        cmd = realtime_sitl_command(
            scenario, Path(tmp) / "run", "--controller", args.controller, "--json"
        )
        if args.no_record:
            cmd.append("--no-record")
        load_before = os.getloadavg()
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # drained by threads, so the child never blocks on a full pipe while we watch it
        out_parts: list[str] = []
        err_parts: list[str] = []
        readers = [
            threading.Thread(target=_drain, args=(proc.stdout, out_parts), daemon=True),
            threading.Thread(target=_drain, args=(proc.stderr, err_parts), daemon=True),
        ]
        for r in readers:
            r.start()
        samples: list[dict[str, Any]] = []
        next_s = t0 + min(5.0, args.every_s)  # one early sample, then every period
        while True:
            # wait4, not Popen.wait: its rusage holds the child's peak resident memory
            # (ru_maxrss), which a sample each minute can miss (the end-of-run metrics)
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            now = time.monotonic()
            if now >= next_s:
                samples.append(sample(proc.pid, t0))
                print(json.dumps(samples[-1]), file=sys.stderr, flush=True)
                next_s = now + args.every_s
            time.sleep(max(0.05, min(0.5, next_s - time.monotonic())))
        proc.returncode = os.waitstatus_to_exitcode(status)
        for r in readers:
            r.join()
        stdout, stderr = "".join(out_parts), "".join(err_parts)
        bridge_hwm_mb = usage.ru_maxrss / 1024.0  # KiB on Linux
        wall_s = time.monotonic() - t0
        metrics: dict[str, Any] = {}
        with contextlib.suppress(json.JSONDecodeError):
            metrics = json.loads(stdout) if stdout.strip() else {}
    sampled_peak = max((s.get("bridge_mb") or 0.0 for s in samples), default=0.0)
    # the whole run's peak: ru_maxrss of the bridge (or of a child of it it waited for, if
    # larger: the plant and the writer stay far below the bridge)
    peak = max(sampled_peak, bridge_hwm_mb)
    total = max(
        (sum(s.get(k) or 0.0 for k in ("bridge_mb", "plant_mb", "writer_mb")) for s in samples),
        default=0.0,
    )
    first = next((s["bridge_mb"] for s in samples if s.get("bridge_mb")), None)
    result = {
        "minutes": args.minutes,
        "exit_status": proc.returncode,
        "stderr_tail": stderr.strip().splitlines()[-5:],
        "wall_s": wall_s,
        "steps": metrics.get("steps"),
        "verdict": (metrics.get("judgement") or {}).get("verdict"),
        "bridge_rss_mb_first": first,
        "bridge_rss_mb_peak": peak,
        "bridge_rss_mb_peak_sampled": sampled_peak,
        "bridge_rss_mb_peak_whole_run": bridge_hwm_mb,
        "all_processes_rss_mb_peak": total,
        "limit_mb": LIMIT_MB,
        "under_limit": peak < LIMIT_MB,
        "samples": samples,
        "load_before": load_before,
        "load_after": os.getloadavg(),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "command": " ".join(cmd[2:]),
    }
    out_json.parent.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(
        f"soak {args.minutes:g} min realtime 1 kHz: exit {proc.returncode}, "
        f"verdict {result['verdict']}, {result['steps']} steps in {wall_s:.0f} s"
    )
    print(
        f"cpu {result['cpu']} x{result['cores']}, load before {load_before[0]:.2f}, "
        f"after {result['load_after'][0]:.2f}"
    )
    print("   t s   bridge MB   plant MB   writer MB   load")
    for s in samples:
        print(
            f"{s['t_s']:6.0f}   {s.get('bridge_mb') or 0:9.1f}   {s.get('plant_mb') or 0:8.1f}"
            f"   {s.get('writer_mb') or 0:9.1f}   {s['load_1min']:.2f}"
        )
    print(
        f"bridge peak {peak:.1f} MB over the whole run, end-of-run metrics included "
        f"(ru_maxrss; the samples' largest {sampled_peak:.1f} MB; limit {LIMIT_MB:g}): "
        f"{'ok' if peak < LIMIT_MB else 'OVER'}"
    )
    print(f"json: {out_json}")
    return 0 if proc.returncode == 0 and peak < LIMIT_MB else 1


if __name__ == "__main__":
    sys.exit(main())
