"""ArduCopter SITL in a child process: the peer of ``mavctl run`` in the slow tests and in
``bench.ardupilot``.

The SITL build lives outside the project, in ``$MAVCTL_ARDUPILOT_DIR`` or else
``../shared/ardupilot`` beside the checkout (``start-sitl`` and ``arducopter``).
``ArduCopterSitl`` starts one instance in its own process group, with its SERIAL0 as a
TCP server on 5760 + 10 * instance (an instance whose port is free) and optionally
SERIAL1 as a UDP client, and kills the whole group when stopped.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
from pathlib import Path
from types import TracebackType

from mavctl.errors import PeerError

ENV_DIR = "MAVCTL_ARDUPILOT_DIR"
BASE_TCP_PORT = 5760
INSTANCES = range(30, 90)


class NoFreeInstance(PeerError):
    """Every instance's SERIAL0 port is taken."""


def sitl_dir() -> Path:
    """Where the ArduCopter SITL build is: ``$MAVCTL_ARDUPILOT_DIR``, else
    ``../shared/ardupilot`` beside the checkout."""
    env = os.environ.get(ENV_DIR)
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[3] / "shared" / "ardupilot"


def available(folder: Path) -> bool:
    return (folder / "start-sitl").exists() and (folder / "arducopter").exists()


def tcp_port(instance: int) -> int:
    return BASE_TCP_PORT + 10 * instance


def free_instance() -> int:
    """An instance number whose SERIAL0 port is free (SITL listens on every address)."""
    for instance in INSTANCES:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("0.0.0.0", tcp_port(instance)))
            except OSError:
                continue
            return instance
    raise NoFreeInstance("no free port for an ArduCopter SITL instance")


class ArduCopterSitl:
    """One ArduCopter SITL instance working in ``folder`` (its log: ``folder/sitl.log``).

    ``serial1``: SERIAL1's device (e.g. ``udpclient:127.0.0.1:PORT``), or None for the
    build's default. Use it as a context manager, or call ``stop``.
    """

    def __init__(
        self, folder: Path, *, serial1: str | None = None, home: Path | None = None
    ) -> None:
        start = (home or sitl_dir()) / "start-sitl"
        self.instance = free_instance()
        self.tcp_port = tcp_port(self.instance)
        self.log = folder / "sitl.log"
        env = dict(
            os.environ,
            SITL_TCP="1",
            SITL_INSTANCE=str(self.instance),
            SITL_WORKDIR=str(folder / "sitl"),
        )
        cmd = [str(start)] + ([] if serial1 is None else ["--serial1", serial1])
        with self.log.open("wb") as log:
            self.proc = subprocess.Popen(
                cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )

    def stop(self) -> None:
        """Kill the instance's whole process group and reap it."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=10)

    def __enter__(self) -> ArduCopterSitl:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
