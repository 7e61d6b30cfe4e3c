"""The recorder the bridge service calls: datagrams kept on the hot path, batches handed
to the encoder on the timer."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, Protocol

from mavctl.link import codec
from mavctl.link.session import SessionStats
from mavctl.recording import FLUSH_INTERVAL_S, MCAP_NAME, TLOG_NAME, RecordingError
from mavctl.recording.batch import Batch, LiveSink
from mavctl.recording.channels import CHANNELS
from mavctl.recording.encoder import Encoder
from mavctl.recording.mcap_file import McapFile, default_compression
from mavctl.recording.writer import WriterProcess
from mavctl.trace import Column

Opener = Callable[[Path], IO[bytes]]


def _open_raw(path: Path) -> IO[bytes]:
    return open(path, "wb", buffering=0)


_NO_ROWS: tuple[list[Any], ...] = ()


MAX_NEW_HEALTH_EVENTS = 32  # health events handed over per tick at most


class RecordedTrace(Protocol):
    """The columns of the bridge's trace the recorder reads (``run.control_loop.Trace``)."""

    @property
    def time_s(self) -> Column: ...
    @property
    def angle_rad(self) -> Column: ...
    @property
    def ref_rad(self) -> Column: ...
    @property
    def torque_nm(self) -> Column: ...
    @property
    def sigma(self) -> Column: ...
    @property
    def sigma_dot(self) -> Column: ...
    @property
    def alpha(self) -> Column: ...
    @property
    def saturated(self) -> Column: ...
    @property
    def latency_s(self) -> Column: ...


class RecordedSession(Protocol):
    """What the recorder reads of the bridge session (``run.control_loop.BridgeSession``):
    the link's state and counters, and the trace."""

    @property
    def stats(self) -> SessionStats: ...
    @property
    def decoder(self) -> codec.Decoder: ...
    @property
    def state(self) -> str: ...
    @property
    def stale(self) -> bool: ...
    @property
    def error(self) -> str | None: ...
    @property
    def first_sample_us(self) -> int | None: ...
    @property
    def health_events(self) -> list[dict[str, float | str]]: ...
    @property
    def trace(self) -> RecordedTrace: ...


def _snapshot(session: RecordedSession) -> tuple[Any, ...]:
    st = session.stats
    decoder = {k: v for k, v in session.decoder.stats.as_dict().items() if k != "by_name"}
    return (
        session.state,
        session.stale,
        st.stale_events,
        session.error,
        session.first_sample_us or 0,
        st.missed_periods,
        st.stale_samples_skipped,
        st.rejected_values,
        decoder,
        # the link-health events (the list grows; the encoder writes the new ones)
        [(e["kind"], e["detail"]) for e in session.health_events[-MAX_NEW_HEALTH_EVENTS:]],
        len(session.health_events),
    )


class Recorder:
    """Records one run into ``run.mcap`` and ``traffic.tlog`` (see ``mavctl.recording``).

    In the bridge process it only keeps the datagrams and, on the timer, hands them with
    the new trace rows to the encoder: by default a writer child process
    (``python -c 'mavctl.recording.writer.writer_main()'``), so that decoding, JSON, compression
    and file writes run beside the loop instead of on its critical path. With a live sink
    or a custom ``opener`` (or ``in_process=True``) the same encoder runs in this process
    on the timer.

    The files are created (and the MCAP header, schemas and channels written) here, before
    the loop: an unwritable folder raises ``RecordingError`` at once.
    """

    def __init__(
        self,
        folder: Path,
        *,
        compression: str | None = None,
        flush_interval_s: float = FLUSH_INTERVAL_S,
        live: LiveSink | None = None,
        opener: Opener = _open_raw,
        clock: Callable[[], float] = time.perf_counter,
        in_process: bool | None = None,
    ) -> None:
        self.folder = Path(folder)
        self.flush_interval_s = flush_interval_s
        self.live = live
        self.closed = False
        self._clock = clock
        self.in_process = (
            in_process if in_process is not None else live is not None or opener is not _open_raw
        )
        unix_offset_s = time.time() - clock()  # wall (Unix) time = clock + offset
        comp = compression or default_compression()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            mcap_out = opener(self.folder / MCAP_NAME)
            tlog_out = opener(self.folder / TLOG_NAME)
            mcap = McapFile(mcap_out, comp)
            self.topics: dict[str, int] = {}
            for topic, (name, schema) in CHANNELS.items():
                self.topics[topic] = mcap.add_channel(topic, name, schema)
        except OSError as exc:
            raise RecordingError(
                f"cannot record into {self.folder}: {exc.strerror or exc}"
            ) from None
        self.compression = mcap.compression or "none"
        self._rx: list[tuple[bytes, float]] = []
        self._tx: list[tuple[list[bytes], float]] = []
        self._events: list[tuple[str, str, float]] = []  # on_event's, for the next batch
        self._trace_cursor = 0
        self._latency_cursor = 0
        self._encoder: Encoder | None = None
        self._writer: WriterProcess | None = None
        self._report: dict[str, Any] | None = None
        start_s = clock()
        if self.in_process:
            self._encoder = Encoder(
                mcap_out,
                tlog_out,
                mcap,
                flush_interval_s=flush_interval_s,
                unix_offset_s=unix_offset_s,
                start_s=start_s,
                live=live,
                clock=clock,
            )
            return
        config = {
            "mcap_fd": mcap_out.fileno(),
            "tlog_fd": tlog_out.fileno(),
            "mcap_offset": mcap.offset,
            "compression": comp,
            "flush_interval_s": flush_interval_s,
            "unix_offset_s": unix_offset_s,
            "start_s": start_s,
        }
        try:
            self._writer = WriterProcess(config, (mcap_out.fileno(), tlog_out.fileno()))
        except OSError as exc:
            raise RecordingError(
                f"cannot start the recording writer: {exc.strerror or exc}"
            ) from None
        finally:
            for f in (mcap_out, tlog_out):  # the writer has its own copies
                with contextlib.suppress(OSError):
                    f.close()

    @property
    def error(self) -> str | None:
        """Why the recording stopped (``None`` while it is fine)."""
        if self._encoder is not None:
            return self._encoder.error
        assert self._writer is not None
        return self._writer.error

    @property
    def writer_pid(self) -> int | None:
        """The writer child's process id (``None`` when encoding in this process)."""
        return self._writer.proc.pid if self._writer is not None else None

    # --- the hot path ------------------------------------------------------------------

    def on_rx(self, datagram: bytes, t_s: float) -> None:
        self._rx.append((datagram, t_s))

    def on_tx(self, datagrams: list[bytes], t_s: float) -> None:
        self._tx.append((datagrams, t_s))

    def on_event(self, kind: str, text: str, t_s: float) -> None:
        """An event of the command around the flight (``mavctl run``'s procedure steps) at
        ``t_s`` (the recorder's clock): written to ``/events`` with the next batch."""
        self._events.append((kind, text, t_s))

    # --- the timer ---------------------------------------------------------------------

    def on_timer(self, session: RecordedSession) -> None:
        if self._writer is not None:
            self._writer.poll()
        if self.error is not None or self.closed:
            self._rx.clear()
            self._tx.clear()
            self._events.clear()
            return
        batch = self._batch(session)
        if self._encoder is not None:
            self._encoder.feed(batch)
        else:
            assert self._writer is not None
            self._writer.send(batch, end=False)

    def close(self, session: RecordedSession | None = None) -> None:
        """Hand over what is left; the encoder writes the MCAP summary and closes the files."""
        if self.closed:
            return
        self.closed = True
        batch = self._batch(session) if session is not None else None
        if self._encoder is not None:
            self._encoder.finish(batch)
            self._report = self._encoder.summary()
            if self.live is not None:
                self.live.close()
        else:
            assert self._writer is not None
            self._report = self._writer.close(batch)

    def summary(self) -> dict[str, Any]:
        """What the manifest says about the recording."""
        if self._encoder is not None:
            report = self._encoder.summary()
        else:
            report = dict(self._report or {})
        out: dict[str, Any] = {
            "mcap": MCAP_NAME,
            "tlog": TLOG_NAME,
            "compression": self.compression,
            "writer": "in-process" if self.in_process else "child process",
        }
        out.update(report)
        out["complete"] = bool(report.get("complete")) and self.closed and self.error is None
        out["error"] = self.error
        return out

    def _batch(self, session: RecordedSession) -> Batch:
        rx, self._rx = self._rx, []
        tx, self._tx = self._tx, []
        tr = session.trace
        start, end = self._trace_cursor, len(tr.time_s)
        lat_start, lat_end = self._latency_cursor, len(tr.latency_s)
        rows = _NO_ROWS
        if end > start or lat_end > lat_start:
            self._trace_cursor, self._latency_cursor = end, lat_end
            rows = (
                tr.time_s[start:end],
                tr.angle_rad[start:end],
                tr.ref_rad[start:end],
                tr.torque_nm[start:end],
                tr.sigma[start:end],
                tr.sigma_dot[start:end],
                tr.alpha[start:end],
                tr.saturated[start:end],
                tr.latency_s[lat_start:lat_end],
            )
        snap = _snapshot(session)
        if self._events:
            events, self._events = self._events, []
            snap += (events,)
        return rx, tx, rows, snap, self._clock()
