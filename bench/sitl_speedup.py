"""Yardstick: ArduCopter SITL's top speed-up on this machine (../shared/ardupilot;
``python -m bench`` section ``sitl_speedup``).

Starts ``start-sitl`` with ``SITL_SPEEDUP`` (default 100: above what it reaches, so it runs
flat out), asks for SYSTEM_TIME at 10 Hz and compares the vehicle's boot clock with the
wall clock over a window after start-up. The SITL process is ended by its process id.
Skipped (with the reason) when the folder is absent.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
CANDIDATES = (ROOT / ".." / "shared" / "ardupilot", ROOT / "shared" / "ardupilot")


def _folder() -> Path | None:
    for c in CANDIDATES:
        if (c / "start-sitl").exists() and (c / "arducopter").exists():
            return c.resolve()
    return None


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def speedup(
    requested: float = 100.0, warmup_s: float = 3.0, window_s: float = 8.0
) -> dict[str, Any]:
    folder = _folder()
    if folder is None:
        return {"skipped": "../shared/ardupilot (start-sitl, arducopter) is not present"}
    from pymavlink import mavutil

    port = _free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    env = dict(os.environ, SITL_UDP_PORT=str(port), SITL_SPEEDUP=f"{requested:g}")
    proc = subprocess.Popen(
        [str(folder / "start-sitl")],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        hb = conn.wait_heartbeat(timeout=30)
        if hb is None:
            return {"error": "no HEARTBEAT from ArduCopter SITL within 30 s"}
        conn.mav.command_long_send(
            conn.target_system, conn.target_component, 511, 0, 2, 100000, 0, 0, 0, 0, 0
        )
        samples: list[tuple[float, int]] = []
        t_start = time.monotonic()
        while time.monotonic() - t_start < warmup_s + window_s:
            msg = conn.recv_match(type="SYSTEM_TIME", blocking=True, timeout=1.0)
            if msg is not None:
                samples.append((time.monotonic(), int(msg.time_boot_ms)))
        use = [s for s in samples if s[0] - t_start >= warmup_s]
        if len(use) < 2:
            return {"error": "too few SYSTEM_TIME messages from ArduCopter SITL"}
        (w0, b0), (w1, b1) = use[0], use[-1]
        return {
            "requested_speedup": requested,
            "window_wall_s": w1 - w0,
            "simulated_s": (b1 - b0) / 1000.0,
            "speedup": (b1 - b0) / 1000.0 / (w1 - w0),
            "binary": str(folder / "arducopter"),
        }
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        conn.close()
