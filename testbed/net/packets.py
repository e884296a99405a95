"""The routed network layer carried inside DATA frames (pure).

A DATA frame's payload is a packet: origin id u16, final destination id u16, ttl u8, traffic
class u8, protocol u8, then the body, sealed by its origin for its destination
(:mod:`testbed.net.origin`, :meth:`~testbed.net.origin.Sealer.seal_to`: body, counter,
emulated time, a tag under the key only the two can derive). Each hop looks up the next hop for the destination
in its own routing table and forwards the packet unchanged but for its TTL; the broker never
routes. The seal covers :func:`context` (origin, destination, class, protocol: everything in
the header but the TTL, which every hop changes); the destination checks it, and no relay
can alter, forge or replay a packet unseen.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from testbed.net import frames, origin
from testbed.net.middleware import TrafficClass

HEADER = struct.Struct("!HHBBB")
_CONTEXT = struct.Struct("!cHHBB")
DEFAULT_TTL = 32
OVERHEAD = HEADER.size + origin.PAIR_OVERHEAD  # 35 bytes: header and the origin's tag
MAX_BODY = frames.MAX_PAYLOAD - OVERHEAD  # 1328: what a protocol may put in one packet


class Proto(IntEnum):
    SHARING = 1  # picture inventories, chunks and acknowledgements
    PLAN = 2  # the mission plan, from home to each UAV
    PLAN_ACK = 3
    HOME_STATUS = 4  # home's list of received pictures
    TRAFFIC = 5  # background constant-bit-rate flows
    TEAM_PLAN = 6  # a UAV's current plan, to each UAV in contact (agent.teammates.HeardPlan)
    TEAM_PLAN_ACK = 7


def context(origin_id: int, dst: int, tclass: int, proto: int) -> bytes:
    """What a packet's seal binds besides its body: every header field but the TTL."""
    return _CONTEXT.pack(b"P", origin_id, dst, int(tclass), int(proto))


class PacketError(ValueError):
    pass


@dataclass(frozen=True)
class Packet:
    origin: int
    dst: int
    ttl: int
    tclass: TrafficClass
    proto: Proto
    body: bytes  # on the wire: the sealed body; handed to a protocol: the body alone

    def encode(self) -> bytes:
        return HEADER.pack(self.origin, self.dst, self.ttl, self.tclass, self.proto) + self.body

    def hop(self) -> "Packet":
        return Packet(self.origin, self.dst, self.ttl - 1, self.tclass, self.proto, self.body)


def decode(data: bytes) -> Packet:
    if len(data) < HEADER.size:
        raise PacketError("short packet")
    origin, dst, ttl, tclass, proto = HEADER.unpack_from(data)
    try:
        return Packet(origin, dst, ttl, TrafficClass(tclass), Proto(proto), data[HEADER.size :])
    except ValueError:
        raise PacketError("unknown traffic class or protocol") from None
