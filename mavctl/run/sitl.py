"""The UDP closed loop against the bundled plant: start ``sitl-plant`` as a child process
on 127.0.0.1, fly a session against it, stop it. Used by ``mavctl sitl`` and by every
command that runs scenarios over the real socket path (``paper``, ``compare``).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mavctl.link.faults import FaultInjector
from mavctl.run.bridge import BridgeError, LinkRecorder, run_bridge
from mavctl.run.control_loop import BridgeSession
from mavctl.run.runner import RunSpec, make_session

PLANT_START_TIMEOUT_S = 30.0


class PlantStartError(BridgeError):
    """The bundled plant did not come up."""


@dataclass(slots=True)
class SitlResult:
    session: BridgeSession
    wall_s: float
    interrupted: bool
    plant_stderr: str


def default_timeout_s(spec: RunSpec) -> float:
    return 60.0 + 20.0 * spec.scenario.duration_s


async def start_plant(
    spec: RunSpec,
    scenario_arg: str | Path | None = None,
    *,
    truth_hz: float = 0.0,
    extra_args: list[str] | None = None,
    signing_key: bytes | None = None,
) -> tuple[asyncio.subprocess.Process, tuple[str, int]]:
    """Start ``sitl-plant`` for ``spec`` on a free port of 127.0.0.1; return it and its address.

    ``scenario_arg`` is what the child loads (a bundled name or a TOML path); by default the
    scenario's own source. ``truth_hz`` > 0 makes it stream its true state too.
    ``signing_key`` is handed over through an inherited pipe (``--signing-key-fd``): it is
    never on the child's command line nor on disk.
    """
    arg = scenario_arg if scenario_arg is not None else spec.scenario.source
    cmd = [
        sys.executable,
        "-m",
        "sitl_plant.cli",
        "--listen",
        "127.0.0.1:0",
        "--scenario",
        str(arg).removeprefix("bundled:"),
        "--timing",
        spec.timing,
        "--physics-hz",
        str(spec.physics_rate_hz),
        "--exit-on-stdin-eof",
    ]
    if truth_hz > 0.0:
        cmd += ["--truth-hz", str(truth_hz)]
    cmd += extra_args or []
    pass_fds: tuple[int, ...] = ()
    if signing_key is not None:
        read_fd, write_fd = os.pipe()
        try:
            os.write(write_fd, signing_key)  # 32 bytes: fits any pipe buffer
        finally:
            os.close(write_fd)
        cmd += ["--signing-key-fd", str(read_fd)]
        pass_fds = (read_fd,)
    try:
        proc = await asyncio.create_subprocess_exec(
            *cmd,
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
            pass_fds=pass_fds,
            # out of the terminal's process group: Ctrl-C goes to mavctl, which decides how
            # the flight ends; the plant exits when its stdin closes (mavctl ended, however)
            start_new_session=True,
        )
    finally:
        for fd in pass_fds:
            os.close(fd)
    assert proc.stdout is not None
    try:
        line = await asyncio.wait_for(proc.stdout.readline(), PLANT_START_TIMEOUT_S)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        raise PlantStartError(
            f"the plant did not start within {PLANT_START_TIMEOUT_S:g} s"
        ) from None
    text = line.decode(errors="replace").strip()
    if "listening on" not in text:
        err = b""
        if proc.stderr is not None:
            with contextlib.suppress(TimeoutError):
                err = await asyncio.wait_for(proc.stderr.read(), 5.0)
        await proc.wait()
        detail = err.decode(errors="replace").strip().splitlines()
        raise PlantStartError(f"the plant failed to start: {detail[-1] if detail else text}")
    host, _, port = text.rpartition(" ")[2].rpartition(":")
    return proc, (host, int(port))


async def _plant_exit(proc: asyncio.subprocess.Process, stderr: list[str]) -> str:
    """Wait for the plant to exit on its own; its status and its last error line."""
    code = await proc.wait()
    err = b""
    if proc.stderr is not None:
        with contextlib.suppress(TimeoutError):
            err = await asyncio.wait_for(proc.stderr.read(), 2.0)
    text = err.decode(errors="replace")
    stderr.append(text)
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    how = f"was killed by signal {-code}" if code < 0 else f"exited with status {code}"
    return f"the plant {how} during the flight" + (f": {lines[-1]}" if lines else "")


async def stop_plant(proc: asyncio.subprocess.Process) -> str:
    """Close the child's stdin (it exits on EOF), escalate if needed; return its stderr."""
    if proc.stdin is not None:
        proc.stdin.close()
    try:
        await asyncio.wait_for(proc.wait(), 5.0)
    except TimeoutError:
        proc.terminate()
        try:
            await asyncio.wait_for(proc.wait(), 5.0)
        except TimeoutError:
            proc.kill()
            await proc.wait()
    err = b""
    if proc.stderr is not None:
        with contextlib.suppress(TimeoutError):
            err = await asyncio.wait_for(proc.stderr.read(), 2.0)
    return err.decode(errors="replace")


async def run_sitl(
    spec: RunSpec,
    *,
    session: BridgeSession | None = None,
    timeout_s: float | None = None,
    scenario_arg: str | Path | None = None,
    recorder: LinkRecorder | None = None,
    truth_hz: float = 0.0,
    plant_args: list[str] | None = None,
    faults: FaultInjector | None = None,
    stop: asyncio.Event | None = None,
    on_plant: Callable[[asyncio.subprocess.Process], None] | None = None,
    signing_key: bytes | None = None,
) -> SitlResult:
    """Fly ``spec`` against a fresh bundled plant over UDP on 127.0.0.1.

    ``recorder`` records the link (see ``mavctl.recording``); ``truth_hz`` > 0 asks the plant
    for its true state (HIL_STATE_QUATERNION) at that rate; ``plant_args`` are more
    ``sitl-plant`` flags (link faults, signing), ``faults`` what the bridge injects on its
    own commands. ``stop`` (see ``run_bridge``): set by the caller's signal handler; set
    while the plant is starting, the plant is stopped again and the run ends interrupted.
    ``on_plant`` is called with the plant's process once it listens (benchmarks use its pid).
    ``signing_key``: the plant signs with it (handed over by pipe); the session's own
    encoder and decoder must already sign with the same key.
    """
    # the plant is another process, configured apart: the handshake checks its full scale
    session = session if session is not None else make_session(spec, check_full_scale=True)
    args = [
        "--accept-from",
        f"255,245,{session.config.system_id}:{session.config.component_id}",
        *(plant_args or []),
    ]
    proc, addr = await start_plant(
        spec, scenario_arg, truth_hz=truth_hz, extra_args=args, signing_key=signing_key
    )
    early: list[str] = []  # the plant's stderr when it ended on its own
    exited = asyncio.ensure_future(_plant_exit(proc, early))
    try:
        if on_plant is not None:
            on_plant(proc)
        result = await run_bridge(
            session,
            addr,
            timeout_s=timeout_s if timeout_s is not None else default_timeout_s(spec),
            recorder=recorder,
            faults=faults,
            stop=stop,
            peer_exit=exited,
        )
    finally:
        if not exited.done():
            exited.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await exited
        stderr = early[0] if early else await stop_plant(proc)
    return SitlResult(session, result.wall_s, result.interrupted, stderr)
