"""The live view against a Foxglove WebSocket client written here (127.0.0.1): the
subprotocol it claims (foxglove.sdk.v1) gets every channel advertised on connecting and the
messages of a subscription; the one it does not (foxglove.websocket.v1) is refused with
HTTP 400, and said once per client host however often the client retries."""

from __future__ import annotations

import base64
import io
import json
import os
import socket
import struct
import time
from typing import Any

import pytest

from mavctl.recording.channels import CHANNELS

pytest.importorskip("foxglove", reason="the live view needs foxglove-sdk (the test extra)")
from mavctl.recording.live import SUBPROTOCOL, FoxgloveLive

TIMEOUT_S = 10.0


class WsClient:
    """The client half of RFC 6455, enough for the Foxglove protocol: text and binary
    frames, masked sends, no fragmentation or extensions."""

    def __init__(self, port: int, subprotocol: str) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT_S)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {subprotocol}\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                break
            head += chunk
        self.status_line, _, rest = head.partition(b"\r\n")
        self.headers = rest.split(b"\r\n\r\n", 1)[0].decode("latin-1").lower()
        self._buf = head.split(b"\r\n\r\n", 1)[1] if b"\r\n\r\n" in head else b""

    @property
    def status(self) -> int:
        return int(self.status_line.split()[1])

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def recv(self) -> tuple[int, bytes]:
        b0, b1 = self._read(2)
        n = b1 & 0x7F
        if n == 126:
            (n,) = struct.unpack(">H", self._read(2))
        elif n == 127:
            (n,) = struct.unpack(">Q", self._read(8))
        return b0 & 0x0F, self._read(n)

    def send_text(self, text: str) -> None:
        data = text.encode()
        mask = os.urandom(4)
        n = len(data)
        head = bytes((0x81,)) + (
            bytes((0x80 | n,)) if n < 126 else bytes((0x80 | 126,)) + struct.pack(">H", n)
        )
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(data)))

    def json_until(self, op: str) -> dict[str, Any]:
        deadline = time.monotonic() + TIMEOUT_S
        while time.monotonic() < deadline:
            opcode, data = self.recv()
            if opcode == 1:
                msg = json.loads(data)
                if msg.get("op") == op:
                    return msg  # type: ignore[no-any-return]
        raise AssertionError(f"no {op!r} message")

    def close(self) -> None:
        self.sock.close()


def test_sdk_subprotocol_client_sees_every_channel_and_its_messages() -> None:
    live = FoxgloveLive(port=0)
    try:
        client = WsClient(live.port, SUBPROTOCOL)
        try:
            assert client.status == 101 and SUBPROTOCOL in client.headers
            client.json_until("serverInfo")
            adv = client.json_until("advertise")
            by_topic = {c["topic"]: c for c in adv["channels"]}
            # advertised on connecting: the server had them before any client arrived
            assert set(by_topic) == set(CHANNELS)
            assert by_topic["/tf"]["schemaName"] == "foxglove.FrameTransform"
            ch = by_topic["/telemetry/attitude"]
            client.send_text(
                json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": ch["id"]}]})
            )
            index = live.topics.index("/telemetry/attitude")
            payload = b'{"time_boot_ms":5}'
            deadline = time.monotonic() + TIMEOUT_S
            got = None
            while got is None and time.monotonic() < deadline:
                live.log(index, 1_700_000_000_000_000_000, payload)  # until subscribed
                client.sock.settimeout(0.2)
                try:
                    opcode, data = client.recv()
                except TimeoutError:
                    continue
                if opcode == 2 and data[0] == 1:  # binary: MessageData
                    got = data
            assert got is not None, "no message data for the subscription"
            sub_id, log_ns = struct.unpack_from("<IQ", got, 1)
            assert sub_id == 7 and log_ns == 1_700_000_000_000_000_000
            assert got[13:] == payload
        finally:
            client.close()
    finally:
        live.close()


def test_legacy_subprotocol_is_refused_with_one_line_per_client() -> None:
    notices = io.StringIO()
    live = FoxgloveLive(port=0, notice_stream=notices)
    try:
        for _ in range(3):  # a client retrying
            client = WsClient(live.port, "foxglove.websocket.v1")
            assert client.status == 400
            client.close()
        deadline = time.monotonic() + TIMEOUT_S
        while live.notice.attempts < 3 and time.monotonic() < deadline:
            time.sleep(0.01)  # polling the SDK's log thread, not waiting for an event
        assert live.notice.attempts == 3
        lines = notices.getvalue().splitlines()
        assert len(lines) == 1 and "refused a client at 127.0.0.1" in lines[0]
        assert SUBPROTOCOL in lines[0]
    finally:
        live.close()
