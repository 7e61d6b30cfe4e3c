"""Live view: the recorder's channels served over the Foxglove WebSocket protocol.

Uses ``foxglove-sdk`` (``pip install 'mavctl[live]'``), which runs its WebSocket server on
its own threads. The recorder hands every message it writes to ``FoxgloveLive.log`` on its
timer (every ~50 ms), so the live view lags the vehicle by at most that; messages are
dropped by the SDK, not queued by the bridge, when no app is connected.

Protocol: the server speaks the WebSocket subprotocol ``foxglove.sdk.v1`` only (what the
SDK implements: the Foxglove app since 2.x). A client that offers only the older
``foxglove.websocket.v1`` (older Foxglove Studio, Lichtblick, the ``foxglove-websocket``
Python server's clients) is refused with HTTP 400; mavctl says so once per client host,
not once per attempt (``RefusalNotice``).

Every channel of the recording is advertised when the server starts, before any client
can connect, so a subscription never names a channel the server does not know yet.

Open the Foxglove app, "Open connection", ``ws://127.0.0.1:8765``; the layout
``docs/foxglove-layout.json`` lays the run's channels out (plots, 3D, log).
"""

from __future__ import annotations

import json
import logging
import re
import sys
from typing import IO, Any

DEFAULT_PORT = 8765
SUBPROTOCOL = "foxglove.sdk.v1"
_SERVER_LOGGER = "foxglove.websocket.server"
_REFUSED = re.compile(r"Dropping client (?P<host>\[[^\]]*\]|[^:\s]+):\d+: handshake failed")


class LiveUnavailable(Exception):
    """The foxglove-sdk package is not installed."""


class RefusalNotice(logging.Filter):
    """Turns the SDK's "Dropping client HOST:PORT: handshake failed" (one per attempt, and
    a client retries every few seconds) into one line per client host on ``stream``."""

    def __init__(self, stream: IO[str] | None = None) -> None:
        super().__init__()
        self.stream = stream
        self.refused_hosts: list[str] = []
        self.attempts = 0

    def filter(self, record: logging.LogRecord) -> bool:
        m = _REFUSED.search(record.getMessage())
        if m is None:
            return True
        self.attempts += 1
        host = m.group("host")
        if host not in self.refused_hosts:
            self.refused_hosts.append(host)
            out = self.stream if self.stream is not None else sys.stderr
            print(
                f"mavctl: live view: refused a client at {host}: it does not speak the "
                f"{SUBPROTOCOL} WebSocket subprotocol (Foxglove app 2.x or later does; "
                "foxglove.websocket.v1 clients cannot connect); its further attempts are "
                "not shown",
                file=out,
                flush=True,
            )
        return False


class FoxgloveLive:
    """A ``mavctl.recording.batch.LiveSink`` backed by a foxglove-sdk WebSocket server.

    The recording's channels (``mavctl.recording.channels.CHANNELS``, or ``channels``) are created
    first and the server started after them; ``add_channel`` returns the existing channel
    of a topic (and creates any other)."""

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        channels: dict[str, tuple[str, dict[str, Any]]] | None = None,
        notice_stream: IO[str] | None = None,
    ) -> None:
        try:
            import foxglove
        except ImportError:
            raise LiveUnavailable(
                "the live view needs the foxglove-sdk package: pip install 'mavctl[live]'"
            ) from None
        if channels is None:
            from mavctl.recording.channels import CHANNELS

            channels = CHANNELS
        self._foxglove = foxglove
        self.context = foxglove.Context()
        self._channels: list[Any] = []
        self._by_topic: dict[str, int] = {}
        for topic, (name, schema) in channels.items():
            self._create(topic, name, schema)
        self.notice = RefusalNotice(notice_stream)
        logging.getLogger(_SERVER_LOGGER).addFilter(self.notice)
        self.server = foxglove.start_server(
            name="mavctl", host=host, port=port, context=self.context
        )
        self.port: int = int(self.server.port)
        self.host = host

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    @property
    def topics(self) -> list[str]:
        return list(self._by_topic)

    def _create(self, topic: str, schema_name: str, json_schema: dict[str, Any]) -> int:
        fg = self._foxglove
        schema = fg.Schema(
            name=schema_name, encoding="jsonschema", data=json.dumps(json_schema).encode()
        )
        channel = fg.Channel(topic, schema=schema, message_encoding="json", context=self.context)
        self._channels.append(channel)
        self._by_topic[topic] = len(self._channels) - 1
        return len(self._channels) - 1

    def add_channel(self, topic: str, schema_name: str, json_schema: dict[str, Any]) -> int:
        known = self._by_topic.get(topic)
        if known is not None:
            return known
        return self._create(topic, schema_name, json_schema)

    def has_subscriber(self) -> bool:
        """True once a client subscribed to any channel."""
        return any(ch.has_sinks() for ch in self._channels)

    def log(self, channel: int, log_ns: int, data: bytes) -> None:
        ch = self._channels[channel]
        if ch.has_sinks():
            ch.log(data, log_time=log_ns)

    def close(self) -> None:
        for ch in self._channels:
            ch.close()
        self.server.stop()
        logging.getLogger(_SERVER_LOGGER).removeFilter(self.notice)
