"""The wire format of the air: one frame per UDP datagram, authenticated per sender.

Pure: no sockets. Layout (big-endian, ``docs/architecture.md``)::

    offset  size  field
    0       1     magic 0x7B
    1       1     version (2)
    2       1     kind (HELLO 1, TC 2, DATA 3; SYNC 4: lockstep, to the broker only)
    3       2     src radio id (u16)
    5       2     dst radio id (u16, 0xFFFF = broadcast)
    7       4     seq (u32, strictly increasing per sender; the broker rejects repeats)
    11      8     t: the emulated time the frame left its radio (f64 seconds)
    19      2     payload length (u16)
    21      n     payload
    21+n    16    keyed BLAKE2b-128 of header and payload, keyed with the sender's key

A frame is at most ``MAX_FRAME`` bytes on the wire, so ``MAX_PAYLOAD`` = 1400 - 21 - 16.

:func:`decode` checks, in this order, and raises :class:`FrameError` with ``reason``:
``short`` (shorter than header + MAC), ``version`` (bad magic or version), ``length``
(longer than ``MAX_FRAME`` or the length field disagrees with the datagram), ``kind``
(unknown kind), ``time`` (a send time that is not a finite number), ``unknown_source`` (``key_for(src)`` gave None), ``mac`` (MAC mismatch,
compared in constant time). ``key_for=None`` skips the MAC (nodes, which accept datagrams
only from the broker, which has verified it).
"""

from __future__ import annotations

import hmac
import struct
from dataclasses import dataclass
from enum import IntEnum
from hashlib import blake2b
from typing import Callable

MAGIC = 0x7B
VERSION = 2
BROADCAST = 0xFFFF
MAX_FRAME = 1400
MAC_LEN = 16
HEADER = struct.Struct(">BBBHHIdH")
HEADER_LEN = HEADER.size  # 21
MAX_PAYLOAD = MAX_FRAME - HEADER_LEN - MAC_LEN  # 1363
MIN_FRAME = HEADER_LEN + MAC_LEN
REASONS = frozenset({"short", "version", "length", "unknown_source", "mac", "kind", "time"})


class Kind(IntEnum):
    HELLO = 1
    TC = 2
    DATA = 3
    SYNC = 4


_KINDS = {int(k): k for k in Kind}


class FrameError(ValueError):
    """A datagram is not a valid frame; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        assert reason in REASONS, reason
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


@dataclass(frozen=True, slots=True)
class Frame:
    kind: Kind
    src: int
    dst: int
    seq: int
    payload: bytes = b""
    t: float = 0.0  # emulated send time

    def __post_init__(self) -> None:
        if not 0 <= self.src <= 0xFFFF or not 0 <= self.dst <= 0xFFFF:
            raise ValueError(f"radio ids are u16, got src={self.src} dst={self.dst}")
        if not 0 <= self.seq <= 0xFFFFFFFF:
            raise ValueError(f"seq is u32, got {self.seq}")
        if len(self.payload) > MAX_PAYLOAD:
            raise ValueError(f"payload of {len(self.payload)} bytes exceeds MAX_PAYLOAD={MAX_PAYLOAD}")

    @property
    def broadcast(self) -> bool:
        return self.dst == BROADCAST


def mac(key: bytes, data: bytes) -> bytes:
    """The MAC of ``data`` (header and payload): keyed BLAKE2b with a 16-byte digest.

    BLAKE2 is a MAC by design when keyed (no HMAC construction needed), Python's builtin
    module computes it faster than OpenSSL's HMAC-SHA256 (2.0 against 2.2 us per full frame,
    0.6 against 1.6 us per HELLO), and it keeps OpenSSL out of the node processes, where
    libcrypto cost 1.7 MB of RSS in each (see testbed.emu.zygote)."""
    return blake2b(data, key=key, digest_size=MAC_LEN).digest()


def encode(frame: Frame, key: bytes) -> bytes:
    """The datagram for ``frame``, authenticated with the sender's ``key``."""
    body = HEADER.pack(MAGIC, VERSION, int(frame.kind), frame.src, frame.dst, frame.seq, frame.t, len(frame.payload))
    body += bytes(frame.payload)
    return body + mac(key, body)


def peek_header(data: bytes) -> tuple[int, int, int, int, float, int]:
    """Structural checks only; returns ``(kind, src, dst, seq, t, payload_len)``.

    Raises :class:`FrameError` for ``short``, ``version``, ``length`` and ``kind``; the broker
    uses it to find the claimed sender before it looks up that sender's key.
    """
    n = len(data)
    if n < MIN_FRAME:
        raise FrameError("short", f"{n} bytes, need at least {MIN_FRAME}")
    magic, version, kind, src, dst, seq, t, length = HEADER.unpack_from(data)
    if magic != MAGIC or version != VERSION:
        raise FrameError("version", f"magic 0x{magic:02x} version {version}")
    if n > MAX_FRAME or length != n - MIN_FRAME:
        raise FrameError("length", f"datagram of {n} bytes, payload length field {length}")
    if kind not in _KINDS:
        raise FrameError("kind", f"kind {kind}")
    if t != t or t in (float("inf"), float("-inf")):
        raise FrameError("time", f"send time {t}")
    return kind, src, dst, seq, t, length


def verify(data: bytes, key: bytes) -> bool:
    """True iff the datagram's MAC is right for ``key`` (constant-time comparison)."""
    return hmac.compare_digest(mac(key, data[:-MAC_LEN]), data[-MAC_LEN:])


def decode(data: bytes, key_for: Callable[[int], bytes | None] | None) -> Frame:
    """Parse and (unless ``key_for`` is None) authenticate one datagram."""
    data = bytes(data)
    kind, src, dst, seq, t, length = peek_header(data)
    if key_for is not None:
        key = key_for(src)
        if key is None:
            raise FrameError("unknown_source", f"src {src}")
        if not verify(data, key):
            raise FrameError("mac", f"src {src}")
    return Frame(_KINDS[kind], src, dst, seq, data[HEADER_LEN : HEADER_LEN + length], t)


def split(data: bytes) -> list[bytes]:
    """The frames of a bundle: frames back to back in one datagram (each delimited by its own
    length field). Raises :class:`FrameError` (``short`` or ``length``) if ``data`` is not a
    whole number of frames."""
    n = len(data)
    if n >= MIN_FRAME and n == MIN_FRAME + int.from_bytes(data[HEADER_LEN - 2 : HEADER_LEN], "big"):
        return [data]  # one frame: the common case
    out, off = [], 0
    while off < n:
        if n - off < MIN_FRAME:
            raise FrameError("short", f"{n - off} bytes left at offset {off}")
        end = off + MIN_FRAME + int.from_bytes(data[off + HEADER_LEN - 2 : off + HEADER_LEN], "big")
        if end > n or end - off > MAX_FRAME:
            raise FrameError("length", f"a frame at offset {off} runs past the bundle")
        out.append(data[off:end])
        off = end
    return out
