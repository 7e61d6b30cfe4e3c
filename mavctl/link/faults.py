"""Seeded link faults, one direction at a time (sans I/O), and their delivery on a socket.

``FaultInjector`` takes each datagram a sender is about to send and says when (if ever)
the receiver gets it, and with which bytes: independent loss, burst loss (a two-state
Gilbert–Elliott channel), fixed delay, uniform jitter, duplication, reordering, byte
corruption and total outage windows. Both endpoints use it on what they send (the bridge
on the commands, the plant on the telemetry), so a ``LinkFaults`` with its two directions
describes the whole link; the in-process loop uses the same objects with a simulated clock.

Times are link times in seconds: whatever clock the caller passes (the in-process loop
passes vehicle time; the UDP endpoints pass seconds since they started). Outage windows
are in that clock.

Draws come from the ``random.Random`` given to the injector, in a fixed order per
datagram, so the same seed and the same traffic give the same faults.

Over real sockets a copy must leave at the time the injector drew for it, and not later:
``DelayLine`` keeps the copies in flight in deadline order; the adapters' asyncio side
(``mavctl.realtime.DelayedSender``) drives one on an event loop. Everything here is sans
I/O.
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass, field, fields

from mavctl.errors import ConfigError

TO_VEHICLE = "to_vehicle"
TO_BRIDGE = "to_bridge"
DIRECTIONS = (TO_VEHICLE, TO_BRIDGE)


class FaultConfigError(ConfigError, ValueError):
    """A link fault description is out of range."""


def _probability(name: str, value: float) -> None:
    if not (0.0 <= value <= 1.0):
        raise FaultConfigError(f"{name} must be a probability in [0, 1], not {value!r}")


@dataclass(frozen=True, slots=True)
class DirectionFaults:
    """What happens to the datagrams of one direction (probabilities per datagram)."""

    loss: float = 0.0  # independent loss
    burst_enter: float = 0.0  # Gilbert–Elliott: P(good -> bad) per datagram; 0 = no bursts
    burst_exit: float = 0.25  # P(bad -> good) per datagram (mean burst 1/burst_exit)
    burst_loss: float = 1.0  # loss probability while in the bad state
    delay_ms: float = 0.0  # fixed one-way delay
    jitter_ms: float = 0.0  # extra delay, uniform in [0, jitter_ms]
    duplicate: float = 0.0  # the datagram arrives twice (the copy gets its own jitter)
    reorder: float = 0.0  # the datagram is held back by ``reorder_ms`` (later ones overtake)
    reorder_ms: float = 3.0
    corrupt: float = 0.0  # 1 to 3 random bytes of the datagram are replaced
    outages: tuple[tuple[float, float], ...] = ()  # [start_s, end_s): everything lost

    def __post_init__(self) -> None:
        for name in ("loss", "burst_enter", "burst_exit", "burst_loss", "duplicate"):
            _probability(name, getattr(self, name))
        for name in ("reorder", "corrupt"):
            _probability(name, getattr(self, name))
        for name in ("delay_ms", "jitter_ms", "reorder_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise FaultConfigError(f"{name} must be a finite number >= 0, not {value!r}")
        for start, end in self.outages:
            if not (math.isfinite(start) and math.isfinite(end) and end > start):
                raise FaultConfigError(f"an outage needs start < end, not [{start}, {end})")

    @property
    def active(self) -> bool:
        """True when anything at all is injected."""
        return self != DirectionFaults()

    def in_outage(self, now_s: float) -> bool:
        return any(start <= now_s < end for start, end in self.outages)


NO_FAULTS = DirectionFaults()


@dataclass(frozen=True, slots=True)
class LinkFaults:
    """Both directions of the link and the seed of their draws."""

    to_vehicle: DirectionFaults = NO_FAULTS
    to_bridge: DirectionFaults = NO_FAULTS
    seed: int = 0

    @property
    def active(self) -> bool:
        return self.to_vehicle.active or self.to_bridge.active

    @classmethod
    def both(cls, faults: DirectionFaults, seed: int = 0) -> LinkFaults:
        return cls(faults, faults, seed)

    def injector(self, direction: str) -> FaultInjector:
        """A fresh injector for one direction, seeded from ``seed`` and the direction."""
        if direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of {DIRECTIONS}, not {direction!r}")
        faults = self.to_vehicle if direction == TO_VEHICLE else self.to_bridge
        return FaultInjector(faults, random.Random(f"{self.seed}:{direction}"))

    def describe(self) -> dict[str, dict[str, object]]:
        out: dict[str, dict[str, object]] = {}
        for direction in DIRECTIONS:
            d: DirectionFaults = getattr(self, direction)
            out[direction] = {
                f.name: (
                    [list(w) for w in getattr(d, f.name)]
                    if f.name == "outages"
                    else getattr(d, f.name)
                )
                for f in fields(d)
                if getattr(d, f.name) != getattr(NO_FAULTS, f.name)
            }
        return out


@dataclass(slots=True)
class FaultStats:
    """What the injector did (every datagram is counted once in ``submitted``)."""

    submitted: int = 0
    delivered: int = 0  # copies handed on, duplicates included
    lost_random: int = 0
    lost_burst: int = 0
    lost_outage: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    bursts: int = 0  # good -> bad transitions

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(slots=True)
class DeliveryStats:
    """How late the copies left against the deadlines the injector drew for them."""

    sent: int = 0
    late_sum_s: float = 0.0
    late_max_s: float = 0.0
    late_over_1ms: int = 0  # copies that left more than a millisecond after their deadline

    @property
    def late_mean_s(self) -> float:
        return self.late_sum_s / self.sent if self.sent else 0.0

    def as_dict(self) -> dict[str, float]:
        return {
            "sent": self.sent,
            "late_mean_ms": self.late_mean_s * 1e3,
            "late_max_ms": self.late_max_s * 1e3,
            "late_over_1ms": self.late_over_1ms,
        }


@dataclass(slots=True)
class FaultInjector:
    """One direction of a faulty link. ``push`` says when each copy of a datagram arrives."""

    faults: DirectionFaults
    rng: random.Random
    stats: FaultStats = field(default_factory=FaultStats)
    # how punctually the copies left (a real-socket endpoint's ``DelayedSender`` fills it)
    delivery: DeliveryStats = field(default_factory=DeliveryStats)
    _bad: bool = False

    def push(self, datagram: bytes, now_s: float) -> list[tuple[float, bytes]]:
        """(arrival time, bytes) for each copy that arrives; empty when the datagram is lost.

        Arrival times are ``now_s`` plus delay and jitter; a caller that cannot wait (a
        zero-delay link) delivers the copies right away, in the order given.
        """
        f = self.faults
        st = self.stats
        rng = self.rng
        st.submitted += 1
        if f.outages and f.in_outage(now_s):
            st.lost_outage += 1
            return []
        if f.burst_enter > 0.0:
            if self._bad:
                if rng.random() < f.burst_exit:
                    self._bad = False
            elif rng.random() < f.burst_enter:
                self._bad = True
                st.bursts += 1
            if self._bad and rng.random() < f.burst_loss:
                st.lost_burst += 1
                return []
        if f.loss > 0.0 and rng.random() < f.loss:
            st.lost_random += 1
            return []
        if f.corrupt > 0.0 and datagram and rng.random() < f.corrupt:
            st.corrupted += 1
            buf = bytearray(datagram)
            for _ in range(rng.randint(1, 3)):
                buf[rng.randrange(len(buf))] = rng.randrange(256)
            datagram = bytes(buf)
        copies = 1
        if f.duplicate > 0.0 and rng.random() < f.duplicate:
            st.duplicated += 1
            copies = 2
        out = []
        for _ in range(copies):
            at = now_s + f.delay_ms * 1e-3
            if f.jitter_ms > 0.0:
                at += rng.random() * f.jitter_ms * 1e-3
            if f.reorder > 0.0 and rng.random() < f.reorder:
                st.reordered += 1
                at += f.reorder_ms * 1e-3
            out.append((at, datagram))
        st.delivered += copies
        return out


# ---------------------------------------------------------------------------------------
# Delivery at the drawn deadlines (real sockets)


@dataclass(slots=True)
class DelayLine:
    """Copies in flight, handed on in deadline order (sans I/O; deadlines in any clock).

    Copies with equal deadlines leave in the order they were put. ``pop_due`` takes every
    copy due at ``now_s`` and counts how late each one is, against its own deadline.
    """

    stats: DeliveryStats = field(default_factory=DeliveryStats)
    _heap: list[tuple[float, int, bytes]] = field(default_factory=list)
    _seq: int = 0

    def __len__(self) -> int:
        return len(self._heap)

    def put(self, at_s: float, data: bytes) -> bool:
        """Queue a copy due at ``at_s``; True when it is now the earliest (re-arm)."""
        self._seq += 1
        heapq.heappush(self._heap, (at_s, self._seq, data))
        return self._heap[0][1] == self._seq

    def next_due_s(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now_s: float) -> list[bytes]:
        """Every copy due by ``now_s``, earliest deadline first."""
        heap = self._heap
        st = self.stats
        out = []
        while heap and heap[0][0] <= now_s:
            at, _, data = heapq.heappop(heap)
            late = now_s - at
            st.sent += 1
            st.late_sum_s += late
            if late > st.late_max_s:
                st.late_max_s = late
            if late > 1e-3:
                st.late_over_1ms += 1
            out.append(data)
        return out

    def clear(self) -> None:
        self._heap.clear()


# ---------------------------------------------------------------------------------------
# From a scenario's [link] table or command-line flags

_NUMBER_KEYS = {f.name for f in fields(DirectionFaults)} - {"outages"}
LINK_TABLE_KEYS = frozenset({"seed", "outage", *_NUMBER_KEYS, *DIRECTIONS})


def _number(table: dict[str, object], key: str, where: str) -> float:
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FaultConfigError(f"{where}: {key!r} must be a number, not {value!r}")
    return float(value)


def _direction_from(table: dict[str, object], where: str, base: DirectionFaults) -> DirectionFaults:
    changes: dict[str, object] = {}
    for key in table:
        if key in _NUMBER_KEYS:
            changes[key] = _number(table, key, where)
        elif key == "outage":
            windows = table[key]
            if not isinstance(windows, list):
                raise FaultConfigError(f"{where}: outage must be a list of [start_s, end_s]")
            parsed = []
            for w in windows:
                if (
                    not isinstance(w, list)
                    or len(w) != 2
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in w)
                ):
                    raise FaultConfigError(f"{where}: outage windows are [start_s, end_s] pairs")
                parsed.append((float(w[0]), float(w[1])))
            changes["outages"] = tuple(parsed)
        elif key not in (*DIRECTIONS, "seed"):
            allowed = sorted(LINK_TABLE_KEYS)
            raise FaultConfigError(f"{where}: unknown key {key!r}; allowed {allowed}")
    values = {f.name: getattr(base, f.name) for f in fields(base)}
    values.update(changes)
    return DirectionFaults(**values)


def link_faults_from_table(table: dict[str, object], where: str = "[link]") -> LinkFaults:
    """Parse a ``[link]`` table: keys at the top apply to both directions, and the
    sub-tables ``[link.to_vehicle]`` / ``[link.to_bridge]`` override them per direction."""
    both = _direction_from(table, where, NO_FAULTS)
    per: dict[str, DirectionFaults] = {}
    for direction in DIRECTIONS:
        sub = table.get(direction, {})
        if not isinstance(sub, dict):
            raise FaultConfigError(f"{where}.{direction} must be a table")
        for key in sub:
            if key in (*DIRECTIONS, "seed"):
                raise FaultConfigError(f"{where}.{direction}: {key!r} belongs in [link]")
        per[direction] = _direction_from(sub, f"{where}.{direction}", both)
    seed = table.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise FaultConfigError(f"{where}: seed must be an integer")
    return LinkFaults(per[TO_VEHICLE], per[TO_BRIDGE], seed)


def with_overrides(base: LinkFaults, overrides: dict[str, object], seed: int | None) -> LinkFaults:
    """``base`` with the same changes applied to both directions (command-line flags)."""
    if not overrides and seed is None:
        return base
    table: dict[str, object] = dict(overrides)
    return LinkFaults(
        _direction_from(table, "flags", base.to_vehicle),
        _direction_from(table, "flags", base.to_bridge),
        base.seed if seed is None else seed,
    )
