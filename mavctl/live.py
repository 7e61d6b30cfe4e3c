"""Live view: the recorder's channels served over the Foxglove WebSocket protocol.

Uses ``foxglove-sdk`` (``pip install 'mavctl[live]'``), which runs its WebSocket server on
its own threads. The recorder hands every message it writes to ``FoxgloveLive.log`` on its
timer (every ~50 ms), so the live view lags the vehicle by at most that; messages are
dropped by the SDK, not queued by the bridge, when no app is connected.

Open the Foxglove app, "Open connection", ``ws://127.0.0.1:8765``.
"""

from __future__ import annotations

import json
from typing import Any

DEFAULT_PORT = 8765


class LiveUnavailable(Exception):
    """The foxglove-sdk package is not installed."""


class FoxgloveLive:
    """A ``mavctl.recording.LiveSink`` backed by a foxglove-sdk WebSocket server."""

    def __init__(self, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> None:
        try:
            import foxglove
        except ImportError:
            raise LiveUnavailable(
                "the live view needs the foxglove-sdk package: pip install 'mavctl[live]'"
            ) from None
        self._foxglove = foxglove
        self.context = foxglove.Context()
        self.server = foxglove.start_server(
            name="mavctl", host=host, port=port, context=self.context
        )
        self.port: int = int(self.server.port)
        self.host = host
        self._channels: list[Any] = []

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def add_channel(self, topic: str, schema_name: str, json_schema: dict[str, Any]) -> int:
        fg = self._foxglove
        schema = fg.Schema(
            name=schema_name, encoding="jsonschema", data=json.dumps(json_schema).encode()
        )
        channel = fg.Channel(topic, schema=schema, message_encoding="json", context=self.context)
        self._channels.append(channel)
        return len(self._channels) - 1

    def log(self, channel: int, log_ns: int, data: bytes) -> None:
        ch = self._channels[channel]
        if ch.has_sinks():
            ch.log(data, log_time=log_ns)

    def close(self) -> None:
        for ch in self._channels:
            ch.close()
        self.server.stop()
