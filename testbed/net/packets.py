"""The routed network layer carried inside DATA frames (pure).

A DATA frame's payload is a packet: origin id u16, final destination id u16, ttl u8, traffic
class u8, protocol u8, then the body. Each hop looks up the next hop for the destination in
its own routing table and forwards; the broker never routes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from testbed.net.middleware import TrafficClass

HEADER = struct.Struct("!HHBBB")
DEFAULT_TTL = 32


class Proto(IntEnum):
    SHARING = 1  # picture inventories, chunks and acknowledgements
    PLAN = 2  # the mission plan, from home to each UAV
    PLAN_ACK = 3
    HOME_STATUS = 4  # home's list of received pictures
    TRAFFIC = 5  # background constant-bit-rate flows
    TEAM_PLAN = 6  # a UAV's current plan, to each UAV in contact (agent.teammates.HeardPlan)
    TEAM_PLAN_ACK = 7


class PacketError(ValueError):
    pass


@dataclass(frozen=True)
class Packet:
    origin: int
    dst: int
    ttl: int
    tclass: TrafficClass
    proto: Proto
    body: bytes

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
