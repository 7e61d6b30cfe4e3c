"""Recording a run: ``run.mcap`` (Foxglove), ``traffic.tlog`` (MAVLink tools), a manifest.

``Recorder`` is what the bridge service calls (``mavctl.run.bridge.LinkRecorder``). On the hot
path it only keeps references to the datagrams that pass (``on_rx``/``on_tx``: one list
append each). On the service's timer (every ~50 ms) it slices the new rows of the
session's ``Trace`` and a few session fields, and hands them with the datagrams to the
encoder as one ``marshal``-ed batch down a pipe to a writer child process (never
blocking: what the pipe does not take waits for the next tick). The writer decodes the
frames with its own decoder (the session's statistics stay untouched), encodes JSON with
fixed templates, appends MCAP messages to the open chunk and tlog records to a buffer. At
least every ``flush_interval_s`` (0.5 s), and as soon as it holds ``CHUNK_BYTES`` (1 MiB)
of messages after a batch, the chunk is closed, compressed and written, and the tlog buffer
is written. When the pipe reaches EOF (the last batch, or the bridge was
killed) the writer writes the summary and footer. With a live sink (or a custom opener)
the same encoder runs in the bridge process on the timer instead.

MCAP layout: schemas and channels are written once, outside chunks, before any message
(by the bridge process, so that an unwritable folder fails before the loop); then chunks,
each followed by its message indexes. A file cut anywhere keeps every whole chunk before
the cut; ``mavctl.recording.recover`` reads such a file record by record.

Log times are the wall clock at the sample (Unix ns): when the bridge received a frame or
sent one; a controller step at its sample's vehicle time carried onto the wall clock by the
latest ATTITUDE's arrival. Publish time equals log time (never later). Vehicle time is a
field of every sample (``time_boot_ms``, ``time_usec``, ``t_s``, events' ``vehicle_time_us``).
``/tf`` (foxglove.FrameTransform, ENU world to FLU body, from each ATTITUDE) drives
Foxglove's 3D panel.

Disk errors never stop the loop: the first ``OSError`` marks the recording failed
(``Recorder.error``; the writer reports it up its pipe), the MCAP file is cut back to the
last whole chunk and, if there is room, closed with a summary; nothing more is written.
If the writer itself dies, the bridge notices at its next tick, flies on, and reports it.

The modules, one concept each: ``channels`` (topics and their JSON schemas), ``mcap_file``
(the chunked MCAP writer), ``batch`` (what the bridge hands over per tick; the live sink),
``encoder`` (batches to MCAP messages and tlog records), ``writer`` (the writer child and
its pipes), ``recorder`` (what the bridge calls), ``manifest`` (``manifest.json``),
``folder`` (one run folder: manifest + recorder); beside them ``recover`` (a damaged MCAP
file read back), ``plot`` (``mavctl plot``) and ``live`` (the Foxglove live view). This
module holds the files' names and the recording's error.
"""

from __future__ import annotations

from mavctl.errors import MavctlError

MCAP_NAME = "run.mcap"
TLOG_NAME = "traffic.tlog"
MANIFEST_NAME = "manifest.json"
FLUSH_INTERVAL_S = 0.5  # data reaches the OS at least this often (the issue asks for 1 s)
TRUTH_RATE_HZ = 50.0  # HIL_STATE_QUATERNION rate asked of the bundled plant


class RecordingError(MavctlError):
    """The run folder or its files cannot be written (raised before the loop starts)."""
