"""Background traffic: constant-bit-rate flow sources and sinks (the ``traffic:`` section).

Pure: time is passed in (emulated seconds). The source node calls ``CbrSource.poll(now)``
and sends each returned packet to the flow's destination with traffic class BACKGROUND; the
destination node feeds each received packet to ``CbrSink.on_packet(data, now, step)``.

Packet format (big-endian): magic 0xCB, version 1, len u8 + flow name, seq u32, sent-at
f64 (emulated seconds), then zero padding to ``packet_bytes``. Malformed packets raise
:class:`PacketError` (a ``ValueError``).
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass, field

from testbed.model.topology import is_valid_name

logger = logging.getLogger(__name__)

MAGIC, VERSION = 0xCB, 1
_TAIL = struct.Struct(">Id")
DEFAULT_PACKET_BYTES = 1000
MAX_PACKET_BYTES = 1300  # within packets.MAX_BODY


class PacketError(ValueError):
    pass


@dataclass(frozen=True)
class Packet:
    flow: str
    seq: int
    sent_at: float
    size: int


def encode_packet(flow: str, seq: int, sent_at: float, packet_bytes: int) -> bytes:
    raw = flow.encode("ascii")
    head = bytes([MAGIC, VERSION, len(raw)]) + raw + _TAIL.pack(seq, sent_at)
    if packet_bytes < len(head) or packet_bytes > MAX_PACKET_BYTES:
        raise ValueError(f"packet_bytes must be within [{len(head)}, {MAX_PACKET_BYTES}]")
    return head + bytes(packet_bytes - len(head))


def decode_packet(data: bytes) -> Packet:
    data = bytes(data)
    if len(data) < 3 or data[0] != MAGIC or data[1] != VERSION:
        raise PacketError("not a background traffic packet")
    n = data[2]
    end = 3 + n + _TAIL.size
    if len(data) < end:
        raise PacketError("truncated background traffic packet")
    try:
        flow = data[3 : 3 + n].decode("ascii")
    except UnicodeDecodeError:
        raise PacketError("bad flow name") from None
    if not is_valid_name(flow):
        raise PacketError("bad flow name")
    seq, sent_at = _TAIL.unpack_from(data, 3 + n)
    if not math.isfinite(sent_at):
        raise PacketError("bad timestamp")
    return Packet(flow, seq, sent_at, len(data))


class CbrSource:
    """Packets of ``packet_bytes`` at ``kbps`` (emulated time) while active.

    Packet k of an active period is due at ``t_start + k * interval``. ``poll(now)`` returns
    every packet due by ``now``; packets more than ``max_lag`` seconds overdue (the node was
    not polling) are skipped and counted, never sent in a burst.
    """

    def __init__(self, flow: str, kbps: float, *, packet_bytes: int = DEFAULT_PACKET_BYTES,
                 active: bool = True, max_lag: float = 0.5) -> None:
        if kbps <= 0:
            raise ValueError("kbps must be positive")
        encode_packet(flow, 0, 0.0, packet_bytes)  # validates the size
        self.flow, self.kbps, self.packet_bytes, self.max_lag = flow, float(kbps), packet_bytes, max_lag
        self.interval = 8.0 * packet_bytes / (1000.0 * self.kbps)
        self.active = active
        self.seq = 0
        self.sent_packets = 0
        self.sent_bytes = 0
        self.skipped = 0
        self._next: float | None = None

    def set_active(self, active: bool, now: float) -> None:
        """Start or stop the flow (the node does this at start_step and stop_step)."""
        if active and not self.active:
            self._next = now
        self.active = active

    def next_departure(self) -> float | None:
        return self._next if self.active else None

    def poll(self, now: float) -> list[bytes]:
        if not self.active:
            return []
        if self._next is None:
            self._next = now
        if now - self._next > self.max_lag:
            missed = int((now - self.max_lag - self._next) / self.interval) + 1
            self.skipped += missed
            self.seq += missed
            self._next += missed * self.interval
        out = []
        while self._next <= now + 1e-12:
            out.append(encode_packet(self.flow, self.seq % 2**32, self._next, self.packet_bytes))
            self.seq += 1
            self._next += self.interval
        self.sent_packets += len(out)
        self.sent_bytes += len(out) * self.packet_bytes
        return out


@dataclass
class SinkStep:
    packets: int = 0
    bytes: int = 0


@dataclass
class CbrSink:
    """Counts one flow's packets at its destination: bytes, loss, delay, goodput per step."""

    flow: str
    packets: int = 0
    bytes: int = 0
    duplicates: int = 0
    malformed: int = 0
    delay_sum: float = 0.0
    per_step: dict[int, SinkStep] = field(default_factory=dict)
    _seen: set[int] = field(default_factory=set, repr=False)
    _max_seq: int = -1

    def on_packet(self, data: bytes, now: float, step: int = 0) -> bool:
        """Count a received packet; False if it is malformed, of another flow or a duplicate."""
        try:
            pkt = decode_packet(data)
        except PacketError:
            self.malformed += 1
            return False
        if pkt.flow != self.flow:
            self.malformed += 1
            return False
        if pkt.seq in self._seen:
            self.duplicates += 1
            return False
        self._seen.add(pkt.seq)
        self._max_seq = max(self._max_seq, pkt.seq)
        self.packets += 1
        self.bytes += pkt.size
        self.delay_sum += max(0.0, now - pkt.sent_at)
        s = self.per_step.setdefault(step, SinkStep())
        s.packets += 1
        s.bytes += pkt.size
        return True

    @property
    def expected(self) -> int:
        """Packets the source numbered up to the newest one seen."""
        return self._max_seq + 1

    @property
    def lost(self) -> int:
        return max(0, self.expected - self.packets)

    @property
    def loss(self) -> float:
        return self.lost / self.expected if self.expected else 0.0

    @property
    def mean_delay(self) -> float | None:
        return self.delay_sum / self.packets if self.packets else None

    def goodput_kbps(self, step: int, step_seconds: float) -> float:
        s = self.per_step.get(step)
        return 0.0 if s is None else 8.0 * s.bytes / (1000.0 * step_seconds)

    def figures(self) -> dict[str, object]:
        return {"flow": self.flow, "packets": self.packets, "bytes": self.bytes, "lost": self.lost,
                "loss": round(self.loss, 4), "duplicates": self.duplicates, "malformed": self.malformed,
                "mean_delay_s": None if self.mean_delay is None else round(self.mean_delay, 4)}
