"""Links to a vehicle, named as the MAVLink ecosystem names them.

- ``udpout:HOST:PORT`` (also bare ``HOST:PORT``): send to the vehicle at HOST:PORT from an
  ephemeral port; only datagrams from that address are read.
- ``udpin:HOST:PORT``: listen on HOST:PORT; the first peer that speaks is the vehicle and
  is answered (ArduPilot SITL's UDP client output, a companion's telemetry port).
- ``tcp:HOST:PORT``: connect to a TCP server (ArduPilot SITL's SERIAL0).
- ``/dev/X[,BAUD]`` or ``serial:/dev/X[,BAUD]``: a serial port (default 57600 baud), raw.

Host names are resolved once, when the link opens (``localhost`` becomes 127.0.0.1), so
that replies are matched against the address they really come from. Byte streams (TCP,
serial) go through ``codec.StreamFramer``: the receiver always gets whole frames.

Every link hands what it receives to ``on_receive(chunk, t_s)`` (a chunk of whole frames,
``t_s`` = ``time.perf_counter()`` at arrival) and sends with ``send(frame)``.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import termios
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

from mavctl.errors import LinkError
from mavctl.link import codec

KINDS = ("udpout", "udpin", "tcp", "serial")
DEFAULT_BAUD = 57600
_BAUDS = {
    b: getattr(termios, f"B{b}")
    for b in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1500000)
    if hasattr(termios, f"B{b}")
}
Receive = Callable[[bytes, float], None]


class TransportError(LinkError):
    """A link that cannot be named or opened (bad address, refused, no such device)."""


@dataclass(frozen=True, slots=True)
class Endpoint:
    kind: str  # one of KINDS
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_endpoint(text: str) -> Endpoint:
    """``udpout:H:P``, ``udpin:H:P``, ``tcp:H:P``, ``/dev/X[,BAUD]``, ``serial:/dev/X[,BAUD]``
    or bare ``H:P`` (udpout). TransportError with the reason otherwise."""
    text = text.strip()
    if text.startswith("serial:"):
        text = text[len("serial:") :]
        if not text:
            raise TransportError("serial: needs a device, e.g. serial:/dev/ttyUSB0,115200")
    if text.startswith("/"):
        device, _, baud_text = text.partition(",")
        baud = DEFAULT_BAUD
        if baud_text:
            try:
                baud = int(baud_text)
            except ValueError:
                raise TransportError(f"bad baud rate {baud_text!r} in {text!r}") from None
            if baud not in _BAUDS:
                raise TransportError(
                    f"unsupported baud rate {baud}; one of {', '.join(map(str, _BAUDS))}"
                )
        return Endpoint("serial", device=device, baud=baud)
    kind = "udpout"
    head, sep, rest = text.partition(":")
    if sep and head in ("udpout", "udpin", "tcp", "udp"):
        kind = "udpout" if head == "udp" else head
        text = rest
    host, sep, port_text = text.rpartition(":")
    if not sep or not host:
        raise TransportError(
            f"expected [udpout:|udpin:|tcp:]HOST:PORT or /dev/X[,BAUD], got {text!r}"
        )
    try:
        port = int(port_text)
    except ValueError:
        raise TransportError(f"bad port {port_text!r} in {text!r}") from None
    if not (0 < port < 65536) and not (kind == "udpin" and port == 0):
        raise TransportError(f"port out of range: {port}")
    return Endpoint(kind, host=host, port=port)


def resolve(endpoint: Endpoint) -> Endpoint:
    """The endpoint with its host name resolved to one IPv4 address (once)."""
    if endpoint.kind == "serial":
        return endpoint
    try:
        infos = socket.getaddrinfo(endpoint.host, endpoint.port, socket.AF_INET)
    except socket.gaierror as exc:
        raise TransportError(f"cannot resolve {endpoint.host!r}: {exc.strerror}") from None
    address = str(infos[0][4][0])
    return Endpoint(endpoint.kind, address, endpoint.port, endpoint.device, endpoint.baud)


class Link:
    """An open link: ``send`` one frame (or datagram), ``close``; counts foreign traffic."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.peer: tuple[str, int] | None = None
        self.foreign = 0  # datagrams from others than the vehicle (UDP)
        self.framer: codec.StreamFramer | None = None
        self.closed = asyncio.get_running_loop().create_future()  # set when the peer leaves

    def send(self, data: bytes) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _lost(self, reason: str) -> None:
        if not self.closed.done():
            self.closed.set_result(reason)


class _Udp(Link, asyncio.DatagramProtocol):
    def __init__(self, endpoint: Endpoint, on_receive: Receive) -> None:
        Link.__init__(self, endpoint)
        self.on_receive = on_receive
        self.transport: asyncio.DatagramTransport | None = None
        if endpoint.kind == "udpout":
            self.peer = (endpoint.host, endpoint.port)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.peer is None:
            self.peer = (addr[0], addr[1])  # udpin: the first one that speaks
        elif addr[0] != self.peer[0] or addr[1] != self.peer[1]:
            self.foreign += 1
            return
        self.on_receive(data, time.perf_counter())

    def error_received(self, exc: Exception) -> None:
        pass  # ICMP port unreachable while the vehicle is not up yet: keep trying

    def send(self, data: bytes) -> None:
        t = self.transport
        if t is not None and self.peer is not None and not t.is_closing():
            t.sendto(data, self.peer)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


class _Tcp(Link, asyncio.Protocol):
    def __init__(self, endpoint: Endpoint, on_receive: Receive) -> None:
        Link.__init__(self, endpoint)
        self.on_receive = on_receive
        self.framer = codec.StreamFramer()
        self.transport: asyncio.Transport | None = None
        self.peer = (endpoint.host, endpoint.port)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)
        sock = self.transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def data_received(self, data: bytes) -> None:
        assert self.framer is not None
        frames = self.framer.feed(data)
        if frames:
            self.on_receive(frames, time.perf_counter())

    def connection_lost(self, exc: Exception | None) -> None:
        self._lost(f"the TCP connection to {self.endpoint.host}:{self.endpoint.port} closed")

    def send(self, data: bytes) -> None:
        t = self.transport
        if t is not None and not t.is_closing():
            t.write(data)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


class _Serial(Link):
    def __init__(self, endpoint: Endpoint, on_receive: Receive) -> None:
        super().__init__(endpoint)
        self.on_receive = on_receive
        self.framer = codec.StreamFramer()
        self._loop = asyncio.get_running_loop()
        self._out = bytearray()
        try:
            self.fd = os.open(endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise TransportError(f"cannot open {endpoint.device}: {exc.strerror or exc}") from None
        try:
            attrs = termios.tcgetattr(self.fd)
            # raw mode: no echo, no line discipline, 8 data bits, no parity
            attrs[0] = 0  # iflag
            attrs[1] = 0  # oflag
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # cflag
            attrs[3] = 0  # lflag
            attrs[4] = attrs[5] = _BAUDS[endpoint.baud]
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(self.fd)
            raise TransportError(f"{endpoint.device} is not a serial port: {exc}") from None
        self._loop.add_reader(self.fd, self._readable)
        self._open = True

    def _readable(self) -> None:
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return
        except OSError as exc:
            self._lost(f"{self.endpoint.device}: {exc.strerror or exc}")
            self.close()
            return
        if not data:
            return
        assert self.framer is not None
        frames = self.framer.feed(data)
        if frames:
            self.on_receive(frames, time.perf_counter())

    def send(self, data: bytes) -> None:
        if not self._open:
            return
        if self._out:
            self._out += data
            return
        try:
            n = os.write(self.fd, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            self._lost(f"{self.endpoint.device}: {exc.strerror or exc}")
            return
        if n < len(data):
            self._out += data[n:]
            self._loop.add_writer(self.fd, self._writable)

    def _writable(self) -> None:
        try:
            n = os.write(self.fd, self._out)
        except BlockingIOError:
            return
        except OSError as exc:
            self._lost(f"{self.endpoint.device}: {exc.strerror or exc}")
            self._loop.remove_writer(self.fd)
            return
        del self._out[:n]
        if not self._out:
            self._loop.remove_writer(self.fd)

    def close(self) -> None:
        if not self._open:
            return
        self._open = False
        self._loop.remove_reader(self.fd)
        self._loop.remove_writer(self.fd)
        os.close(self.fd)


async def open_link(endpoint: Endpoint, on_receive: Receive, *, timeout_s: float = 10.0) -> Link:
    """Open the link named by ``endpoint`` (its host resolved once, here)."""
    endpoint = resolve(endpoint)
    loop = asyncio.get_running_loop()
    if endpoint.kind == "serial":
        return _Serial(endpoint, on_receive)
    if endpoint.kind == "tcp":
        try:
            _, proto = await asyncio.wait_for(
                loop.create_connection(
                    lambda: _Tcp(endpoint, on_receive), endpoint.host, endpoint.port
                ),
                timeout_s,
            )
        except (OSError, TimeoutError) as exc:
            reason = getattr(exc, "strerror", None) or "timed out"
            raise TransportError(
                f"cannot connect to tcp:{endpoint.host}:{endpoint.port}: {reason}"
            ) from None
        return proto
    local = ("127.0.0.1", 0) if endpoint.kind == "udpout" else (endpoint.host, endpoint.port)
    if endpoint.kind == "udpout" and not endpoint.host.startswith("127."):
        local = ("0.0.0.0", 0)
    try:
        _, udp = await loop.create_datagram_endpoint(
            lambda: _Udp(endpoint, on_receive), local_addr=local
        )
    except OSError as exc:
        raise TransportError(f"cannot open {endpoint}: {exc.strerror or exc}") from None
    return udp
