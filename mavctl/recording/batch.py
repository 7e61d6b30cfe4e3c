"""What the bridge process hands the encoder on each tick, and the live sink that gets
the same messages as they are recorded."""

from __future__ import annotations

from typing import Any, Protocol


class LiveSink(Protocol):
    """Somewhere the same messages go as they are recorded (``mavctl.recording.live``)."""

    def add_channel(self, topic: str, schema_name: str, json_schema: dict[str, Any]) -> int: ...

    def log(self, channel: int, log_ns: int, data: bytes) -> None: ...

    def close(self) -> None: ...


# What the bridge process hands the encoder on each tick, as plain values (so that they
# cross a pipe with ``marshal``): (rx, tx, rows, snap, now_s).
#   rx: [(datagram, perf_counter s)], tx: [([datagram, ...], perf_counter s)]
#   rows: the new Trace rows, one list per column (time_s, angle_rad, ref_rad, torque_nm,
#         sigma, sigma_dot, alpha, saturated) and the new latency_s entries
#   snap: the session at the tick (state, stale, stale_events, error, first_sample_us,
#         missed_periods, stale_samples_skipped, rejected_values, decoder stats, health
#         events, their count[, the command's events since the last batch: (kind, text,
#         perf_counter s)]) or None
Batch = tuple[
    list[tuple[bytes, float]],
    list[tuple[list[bytes], float]],
    tuple[list[Any], ...],
    tuple[Any, ...] | None,
    float,
]
