"""The writer child process: batches down a pipe from the bridge, files written beside the
loop, errors and the summary reported back up a pipe."""

from __future__ import annotations

import contextlib
import fcntl
import json
import marshal
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from mavctl.recording.batch import Batch
from mavctl.recording.channels import CHANNELS
from mavctl.recording.encoder import Encoder, write_all
from mavctl.recording.mcap_file import McapFile

_FRAME = struct.Struct("<IB")  # payload length, flags
_F_END = 1  # the last batch: finish the files
_F_PICKLE = 2  # payload is a pickle (a value marshal refused), else marshal
WRITER_PIPE_BYTES = 1 << 20  # asked of the kernel for the pipe to the writer
WRITER_CLOSE_TIMEOUT_S = 60.0  # for the writer to finish the files after the last batch


def _pack(batch: Batch | None) -> tuple[bytes, int]:
    try:
        return marshal.dumps(batch), 0
    except ValueError:  # e.g. a numpy scalar in the trace
        return pickle.dumps(batch, protocol=pickle.HIGHEST_PROTOCOL), _F_PICKLE


def _unpack(flags: int, payload: bytes | bytearray) -> Batch | None:
    if flags & _F_PICKLE:
        return pickle.loads(payload)  # type: ignore[no-any-return]
    return marshal.loads(payload)  # type: ignore[no-any-return]


class WriterProcess:
    """The bridge's end of the writer child: batches down a pipe, reports back up one.

    Writes never block the loop: what the pipe does not take at once stays in a backlog
    for the next tick. The child reports errors (one JSON line each) as they happen and
    its summary when it has closed the files.
    """

    def __init__(self, config: dict[str, Any], fds: tuple[int, int]) -> None:
        root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                "from mavctl.recording.writer import writer_main; raise SystemExit(writer_main())",
                json.dumps(config),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            pass_fds=fds,
            start_new_session=True,  # Ctrl-C goes to the bridge, which closes the pipe
            env=env,
            bufsize=0,
        )
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self._in = self.proc.stdin.fileno()
        self._out = self.proc.stdout.fileno()
        set_pipe_size = getattr(fcntl, "F_SETPIPE_SZ", None)
        if set_pipe_size is not None:
            with contextlib.suppress(OSError):
                fcntl.fcntl(self._in, set_pipe_size, WRITER_PIPE_BYTES)
        os.set_blocking(self._in, False)
        os.set_blocking(self._out, False)
        self._backlog = bytearray()
        self._replies = bytearray()
        self.error: str | None = None
        self.report: dict[str, Any] | None = None

    def send(self, batch: Batch | None, *, end: bool) -> None:
        if self.error is not None:
            return
        payload, flags = _pack(batch)
        self._backlog += _FRAME.pack(len(payload), flags | (_F_END if end else 0))
        self._backlog += payload
        self._drain()

    def _drain(self) -> None:
        try:
            n = os.write(self._in, self._backlog)
        except BlockingIOError:
            return
        except OSError:
            self._gone()
            return
        del self._backlog[:n]

    def poll(self) -> None:
        """Read what the child reported (never blocks)."""
        eof = False
        while True:
            try:
                data = os.read(self._out, 65536)
            except BlockingIOError:
                break
            except OSError:
                data = b""
            if not data:
                eof = True
                break
            self._replies += data
        *lines, rest = self._replies.split(b"\n")
        self._replies = bytearray(rest)
        for line in lines:
            with contextlib.suppress(ValueError):
                reply = json.loads(line)
                if reply.get("error") and self.error is None:
                    self.error = str(reply["error"])
                if "summary" in reply:
                    self.report = reply["summary"]
        # gone only if it closed its end without a summary: the summary and the end of the
        # pipe often come in one read (a long run's files take a while to finish, so the
        # child has written its summary and exited by the time this looks)
        if eof and self.report is None:
            self._gone()
        if self._backlog and self.error is None:
            self._drain()

    def close(self, batch: Batch | None) -> dict[str, Any]:
        """Send the last batch, wait for the child to finish the files; its summary."""
        deadline = time.monotonic() + WRITER_CLOSE_TIMEOUT_S
        self.poll()
        if self.error is None:
            self.send(batch, end=True)
            os.set_blocking(self._in, True)
            try:
                while self._backlog:
                    n = os.write(self._in, self._backlog)
                    del self._backlog[:n]
            except OSError:
                self._gone()
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        while self.report is None and self.proc.poll() is None:
            left = deadline - time.monotonic()
            if left <= 0:
                self.proc.kill()
                self.error = self.error or (
                    f"recording stopped: the writer did not finish the files within "
                    f"{WRITER_CLOSE_TIMEOUT_S:g} s (mavctl recover reads what it wrote)"
                )
                break
            select.select([self._out], [], [], min(left, 0.5))
            self.poll()
        self.poll()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        if self.report is None:
            self._gone()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return dict(self.report or {})

    def _gone(self) -> None:
        if self.error is None:
            code = self.proc.poll()
            how = f"exit code {code}" if code is not None else "no reply"
            self.error = (
                f"recording stopped: the writer process ended ({how}); "
                "mavctl recover reads what it wrote"
            )
        self._backlog = bytearray()


def writer_main(argv: list[str] | None = None) -> int:
    """The writer child: read batches from stdin until the last one (or EOF), write files.

    EOF without a last batch means the bridge went away (killed): the child still closes
    the files properly with what it received.
    """
    cpu0 = time.process_time()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "SIGXFSZ"):  # a file size limit fails the write instead of killing
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    args = sys.argv[1:] if argv is None else argv
    cfg = json.loads(args[0])
    mcap_out = os.fdopen(cfg["mcap_fd"], "wb", buffering=0)
    tlog_out = os.fdopen(cfg["tlog_fd"], "wb", buffering=0)
    mcap = McapFile(mcap_out, cfg["compression"], resume_at=cfg["mcap_offset"])
    for topic, (name, schema) in CHANNELS.items():
        mcap.add_channel(topic, name, schema, write=False)
    enc = Encoder(
        mcap_out,
        tlog_out,
        mcap,
        flush_interval_s=cfg["flush_interval_s"],
        unix_offset_s=cfg["unix_offset_s"],
        start_s=cfg["start_s"],
    )
    reported: list[str | None] = [None]

    def reply(record: dict[str, Any]) -> None:
        with contextlib.suppress(OSError):
            write_all(sys.stdout.buffer, (json.dumps(record) + "\n").encode())

    def report_error() -> None:
        if enc.error is not None and reported[0] is None:
            reported[0] = enc.error
            reply({"error": enc.error})

    fd = sys.stdin.fileno()
    buf = bytearray()
    ended = False
    while not ended:
        wait = max(0.0, enc.next_flush_s - time.perf_counter())
        ready, _, _ = select.select([fd], [], [], wait)
        if not ready:
            enc.flush_if_due()
            report_error()
            continue
        data = os.read(fd, 1 << 20)
        if not data:
            break
        buf += data
        pos, size = 0, len(buf)
        while size - pos >= _FRAME.size:
            n, flags = _FRAME.unpack_from(buf, pos)
            start = pos + _FRAME.size
            if size - start < n:
                break
            batch = _unpack(flags, buf[start : start + n])
            pos = start + n
            if flags & _F_END:
                enc.finish(batch)
                ended = True
                break
            if batch is not None:
                enc.feed(batch)
        del buf[:pos]
        report_error()
    if not ended:
        enc.finish(None)
    report_error()
    summary = enc.summary()
    summary["writer_cpu_s"] = round(time.process_time() - cpu0, 4)
    summary["bridge_gone"] = not ended
    reply({"summary": summary})
    return 0
