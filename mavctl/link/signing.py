"""MAVLink 2 message signing (sans I/O apart from the optional timestamp state file).

A signed frame carries 13 more bytes after the CRC: link id (1), timestamp (6, little
endian, units of 10 µs since 2015-01-01 00:00 UTC) and the first 6 bytes of
SHA-256(secret key + frame from the magic byte through the CRC + link id + timestamp).

``Signer`` makes signatures for an ``Encoder``: its timestamps strictly increase, start
above the wall clock and above anything recorded in its state file, and are reserved
ahead in that file, so a restart (even after a crash) never reuses one.

``Verifier`` checks frames for a ``Decoder``. The order matters: it verifies the signature
*first* and only then compares and updates the per-(system, component, link id) replay
timestamp. pymavlink updates the stream's timestamp before it checks the signature, so a
single forged frame with a far-future timestamp makes every later genuine frame on that
stream look like a replay (a denial of service by anyone who can send one packet). Here a
forged frame changes nothing.

Clocks are passed in (``clock`` returns Unix seconds), so tests run on fake time.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, fields
from pathlib import Path

from mavctl.errors import ConfigError

EPOCH_2015_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z
TICKS_PER_S = 100_000  # 10 µs units
KEY_LEN = 32
SIGNATURE_LEN = 13
# A new stream whose first timestamp is more than this far behind ours is refused
# (MAVLink's rule: one minute).
NEW_STREAM_MAX_AGE_TICKS = 60 * TICKS_PER_S
# Timestamps reserved ahead in the state file (written again when they run out).
RESERVE_TICKS = 30 * TICKS_PER_S
# A signed timestamp further ahead of our own clock than this is refused (counted as
# ``future_timestamp``): accepting it would make every genuine frame of that stream a
# "replay" until the clock caught up, so a key holder with a wrong clock could lock the
# link. It exceeds RESERVE_TICKS, since a signer restarted from its state file starts up to
# that far ahead of the wall clock.
MAX_FUTURE_TICKS = 60 * TICKS_PER_S
MAX_STREAMS = 1024
HEARTBEAT_ID = 0
RADIO_STATUS_ID = 109
UNSIGNED_ALLOW_LIST = frozenset({HEARTBEAT_ID, RADIO_STATUS_ID})

Clock = Callable[[], float]
_LINK_TS = struct.Struct("<BQ")


class SigningError(ConfigError):
    """A key or state file could not be read or is malformed."""


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte secret key of a passphrase: SHA-256 of its UTF-8 bytes (as MAVProxy)."""
    if not passphrase:
        raise SigningError("the signing passphrase is empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_key(path: str | Path) -> bytes:
    """A key file: 32 raw bytes, or 64 hexadecimal digits (whitespace around is ignored)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"cannot read the signing key {p}: {exc.strerror or exc}") from None
    if len(data) == KEY_LEN:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningError(
        f"the signing key {p} must hold 32 raw bytes or 64 hex digits, not {len(data)} bytes"
    )


def ticks_of(unix_s: float) -> int:
    return int((unix_s - EPOCH_2015_UNIX_S) * TICKS_PER_S)


class TimestampFile:
    """Where a signer keeps the highest timestamp it may have used (an integer, text)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> int:
        try:
            text = self.path.read_text(encoding="ascii").strip()
        except FileNotFoundError:
            return 0
        except (OSError, UnicodeDecodeError) as exc:
            raise SigningError(f"cannot read the signing state {self.path}: {exc}") from None
        try:
            value = int(text)
        except ValueError:
            raise SigningError(f"the signing state {self.path} is not an integer") from None
        if value < 0:
            raise SigningError(f"the signing state {self.path} is negative")
        return value

    def store(self, ticks: int) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            tmp.write_text(f"{ticks}\n", encoding="ascii")
            os.replace(tmp, self.path)
        except OSError as exc:
            raise SigningError(f"cannot write the signing state {self.path}: {exc}") from None


class Signer:
    """Signs outgoing frames with one key and link id; timestamps never repeat."""

    __slots__ = ("_clock", "_key", "_last", "_reserved", "_store", "link_id", "signed")

    def __init__(
        self, key: bytes, link_id: int, clock: Clock, store: TimestampFile | None = None
    ) -> None:
        if len(key) != KEY_LEN:
            raise SigningError(f"a signing key has {KEY_LEN} bytes, not {len(key)}")
        if not 0 <= link_id <= 255:
            raise SigningError(f"the link id must be 0..255, not {link_id}")
        self._key = key
        self.link_id = link_id
        self._clock = clock
        self._store = store
        floor = store.load() if store is not None else 0
        self._last = max(floor, ticks_of(clock()))
        self._reserved = self._last
        self.signed = 0

    @property
    def last_timestamp(self) -> int:
        return self._last

    def next_timestamp(self) -> int:
        ts = ticks_of(self._clock())
        if ts <= self._last:
            ts = self._last + 1
        self._last = ts
        if ts > self._reserved and self._store is not None:
            self._reserved = ts + RESERVE_TICKS
            self._store.store(self._reserved)
        return ts

    def signature(self, frame: bytes) -> bytes:
        """The 13 signature bytes for ``frame`` (magic through CRC, signed flag already set)."""
        tail = _LINK_TS.pack(self.link_id, self.next_timestamp())[:7]
        self.signed += 1
        return tail + hashlib.sha256(self._key + frame + tail).digest()[:6]

    def close(self) -> None:
        """Record the last timestamp used (the reservation already covers it)."""
        if self._store is not None:
            self._store.store(max(self._reserved, self._last))


@dataclass(slots=True)
class SigningStats:
    accepted: int = 0
    unsigned_allowed: int = 0  # allow-listed messages that came unsigned
    unsigned_rejected: int = 0
    bad_signature: int = 0  # forged, corrupted, or signed with another key
    replayed: int = 0  # timestamp not newer than the stream's last
    stale_stream: int = 0  # a new stream starting more than a minute in the past
    streams_full: int = 0
    future_timestamp: int = 0  # more than MAX_FUTURE_TICKS ahead of our clock

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(slots=True)
class Verifier:
    """Checks signed frames: signature first, then the stream's replay timestamp."""

    key: bytes
    clock: Clock
    allow_unsigned: frozenset[int] = frozenset()
    stats: SigningStats = field(default_factory=SigningStats)
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.key) != KEY_LEN:
            raise SigningError(f"a signing key has {KEY_LEN} bytes, not {len(self.key)}")

    def check(self, frame: bytes, signed: bool, msgid: int, sysid: int, compid: int) -> bool:
        """True if the frame (whole, signature included when signed) may be used."""
        st = self.stats
        if not signed:
            if msgid in self.allow_unsigned:
                st.unsigned_allowed += 1
                return True
            st.unsigned_rejected += 1
            return False
        body = frame[:-6]
        expected = hashlib.sha256(self.key + body).digest()[:6]
        if not hmac.compare_digest(expected, frame[-6:]):
            st.bad_signature += 1
            return False  # nothing below runs for a frame we cannot authenticate
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        now = ticks_of(self.clock())
        if ts > now + MAX_FUTURE_TICKS:
            st.future_timestamp += 1
            return False  # the stream's replay timestamp is not moved
        stream = (sysid, compid, link_id)
        last = self.streams.get(stream)
        if last is None:
            if ts + NEW_STREAM_MAX_AGE_TICKS < now:
                st.stale_stream += 1
                return False
            if len(self.streams) >= MAX_STREAMS:
                st.streams_full += 1
                return False
        elif ts <= last:
            st.replayed += 1
            return False
        self.streams[stream] = ts
        st.accepted += 1
        return True


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """Signing for one endpoint, as the command line describes it."""

    key: bytes
    link_id: int = 0
    state_file: Path | None = None
    allow_unsigned_heartbeat: bool = False  # admit HEARTBEAT and RADIO_STATUS unsigned

    def signer(self, clock: Clock) -> Signer:
        store = TimestampFile(self.state_file) if self.state_file is not None else None
        return Signer(self.key, self.link_id, clock, store)

    def verifier(self, clock: Clock) -> Verifier:
        allow: Iterable[int] = UNSIGNED_ALLOW_LIST if self.allow_unsigned_heartbeat else ()
        return Verifier(self.key, clock, frozenset(allow))


def signing_config(
    key_file: str | Path | None,
    passphrase: str | None,
    *,
    link_id: int = 0,
    state_file: str | Path | None = None,
    allow_unsigned_heartbeat: bool = False,
) -> SigningConfig | None:
    """The endpoint's signing from its flags, or None when signing is off."""
    if key_file is not None and passphrase is not None:
        raise SigningError("give either a signing key file or a passphrase, not both")
    if key_file is None and passphrase is None:
        if allow_unsigned_heartbeat:
            raise SigningError("--allow-unsigned-heartbeat needs a signing key")
        return None
    key = load_key(key_file) if key_file is not None else key_from_passphrase(passphrase or "")
    return SigningConfig(
        key,
        link_id,
        Path(state_file) if state_file is not None else None,
        allow_unsigned_heartbeat,
    )
