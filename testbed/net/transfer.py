"""Picture transfer: a compact binary codec, a selective-repeat sender and a reassembling inbox.

Pure: no sockets, no clocks. Time is passed in as emulated seconds (``now``); the caller
sends the bytes these objects return and feeds back the bytes it receives. Who talks to whom
is the caller's business (see :mod:`testbed.net.sharing`); every message here is at most
:data:`MAX_MESSAGE` bytes, so that it fits one routed DATA frame.

Protocol (one picture, sender S, receiver R)::

    S -> R  OFFER  sha256, size, chunk_size, target, taken_step, taken_by
    R -> S  ACK    what R already holds of that picture (maybe nothing), or DONE if stored
    S -> R  CHUNK  index, data           (many; at most ``window`` unacknowledged)
    R -> S  ACK    selective: every chunk < cum, plus a bitmap of the chunks above it
    R -> S  DONE   sha256: R verified the SHA-256 of the whole picture and stored it (or,
                   to an OFFER, R already holds a picture of the same target)

* Partial state lives in the receiver's :class:`Inbox`, keyed by the picture's SHA-256, not
  by the peer: a transfer cut by a lost link resumes, with the same or another sender, from
  the chunks already there (the OFFER's ACK tells the sender what to skip).
* Every message ends with a CRC-32, so truncated or corrupted messages are dropped by
  :func:`decode` (:class:`MessageError`, a ``ValueError``). The SHA-256 check of the whole
  picture is the last guard: a picture that fails it is never stored; the receiver discards
  its chunks, starts a new *epoch* and acknowledges nothing, and the sender starts over.
* Each ACK echoes the transmission (chunk index and attempt) that triggered it, so the
  sender knows exactly which copy arrived: RTT samples are never ambiguous, and a chunk
  sent ``dupthresh`` transmissions before an echoed one and still missing is lost (frames
  of a class travel in order), so it is retransmitted at once. A tail loss probe (the last
  chunk again, after about two RTTs without news) uncovers lost last chunks; the adaptive
  RTO (Jacobson/Karels, exponential backoff) is the backstop. The sender asks for an ACK
  every ``ack_every`` chunks and on the last chunk of each burst (flag in the CHUNK), so
  the receiver needs no timer.

Wire format (big-endian)::

    magic 0xB7 | version<<4 | kind | body ... | crc32 of everything before (4 bytes)
    INVENTORY 1  flags u8 (bit 0: sender is home; bit 1: please answer with yours),
                 count u16, count x pid (8 bytes)
    OFFER     2  sha256 (32), size u32, chunk_size u16, taken_step i32,
                 len u8 + target, len u8 + taken_by      (names as in topology files)
    CHUNK     3  flags u8 (bit 0: ack requested; bits 1-7: transmission attempt mod 128),
                 pid (8), index u32, data (1..chunk_size)
    ACK       4  pid (8), epoch u16, echo index u32 + echo attempt u8 (the CHUNK that
                 triggered this ACK; 0xFFFFFFFF: none), cum u32, nbits u16,
                 bitmap (bit j: chunk cum+1+j held)
    DONE      5  sha256 (32)

``pid`` is the first 8 bytes of the picture's SHA-256.
"""

from __future__ import annotations

import hashlib
import logging
import struct
import zlib
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Union

from testbed.model.camera import Picture
from testbed.model.topology import is_valid_name

logger = logging.getLogger(__name__)

MAX_MESSAGE = 1300  # bytes: within packets.MAX_BODY (1328), a frame's payload less the packet header and tag
MAGIC = 0xB7
VERSION = 1
INVENTORY, OFFER, CHUNK, ACK, DONE = 1, 2, 3, 4, 5
FLAG_ACK_REQ = 1
FLAG_HOME = 1
FLAG_SOLICIT = 2
NO_ECHO = 0xFFFFFFFF
CHUNK_HEADER = 2 + 1 + 8 + 4 + 4  # magic, kind, flags, pid, index, crc
CHUNK_SIZE = MAX_MESSAGE - CHUNK_HEADER  # 1281 data bytes: a CHUNK message of exactly 1300
MIN_CHUNK_SIZE = 16
MAX_PICTURE_BYTES = 1 << 28  # 256 MiB: more than any topology's images.size_kb allows
MAX_INVENTORY = (MAX_MESSAGE - 2 - 3 - 4) // 8  # 161 pictures per INVENTORY message
MAX_ACK_BITS = 8 * 1200
PID_BYTES = 8

_U32 = struct.Struct(">I")


class MessageError(ValueError):
    """A message that is not a valid transfer message; ``reason`` says what is wrong."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"malformed transfer message: {reason}")


# -- messages --------------------------------------------------------------------------
@dataclass(frozen=True)
class Inventory:
    pids: tuple[bytes, ...]  # the pictures the sender holds, verified
    home: bool = False
    solicit: bool = False  # the sender has not heard our inventory: answer with it


@dataclass(frozen=True)
class Offer:
    sha256: str  # hex
    size: int
    chunk_size: int
    target: str
    taken_step: int
    taken_by: str

    @property
    def pid(self) -> bytes:
        return bytes.fromhex(self.sha256)[:PID_BYTES]

    @property
    def n_chunks(self) -> int:
        return -(-self.size // self.chunk_size)

    def chunk_len(self, index: int) -> int:
        return min(self.chunk_size, self.size - index * self.chunk_size)


@dataclass(frozen=True)
class Chunk:
    pid: bytes
    index: int
    data: bytes = field(repr=False)
    ack_req: bool = False
    attempt: int = 0  # transmission attempt of this chunk, mod 128


@dataclass(frozen=True)
class Ack:
    pid: bytes
    epoch: int
    cum: int  # every chunk below cum is held
    extra: tuple[int, ...] = ()  # chunks above cum that are held, ascending
    echo: tuple[int, int] | None = None  # (index, attempt) of the CHUNK that triggered it


@dataclass(frozen=True)
class Done:
    sha256: str


Message = Union[Inventory, Offer, Chunk, Ack, Done]


def pid_of(sha256_hex: str) -> bytes:
    return bytes.fromhex(sha256_hex)[:PID_BYTES]


def offer_of(picture: Picture, chunk_size: int = CHUNK_SIZE) -> Offer:
    return Offer(picture.sha256, picture.size, chunk_size, picture.target, picture.taken_step, picture.taken_by)


# -- codec -----------------------------------------------------------------------------
def _name(text: str) -> bytes:
    raw = text.encode("ascii")
    if not is_valid_name(text):
        raise ValueError(f"not a valid node or target name: {text!r}")
    return bytes([len(raw)]) + raw


def encode(msg: Message) -> bytes:
    """The bytes of ``msg`` (at most :data:`MAX_MESSAGE`); ValueError if it cannot be sent."""
    if isinstance(msg, Inventory):
        if len(msg.pids) > MAX_INVENTORY or any(len(p) != PID_BYTES for p in msg.pids):
            raise ValueError("an INVENTORY holds at most MAX_INVENTORY pids of 8 bytes")
        flags = (FLAG_HOME if msg.home else 0) | (FLAG_SOLICIT if msg.solicit else 0)
        body = bytes([INVENTORY, flags]) + struct.pack(">H", len(msg.pids)) + b"".join(msg.pids)
    elif isinstance(msg, Offer):
        body = (
            bytes([OFFER])
            + bytes.fromhex(msg.sha256)
            + struct.pack(">IHi", msg.size, msg.chunk_size, msg.taken_step)
            + _name(msg.target)
            + _name(msg.taken_by)
        )
        if len(bytes.fromhex(msg.sha256)) != 32:
            raise ValueError("sha256 must be 64 hex digits")
    elif isinstance(msg, Chunk):
        if len(msg.pid) != PID_BYTES or not 1 <= len(msg.data) <= CHUNK_SIZE:
            raise ValueError("a CHUNK has an 8-byte pid and 1..CHUNK_SIZE data bytes")
        flags = (FLAG_ACK_REQ if msg.ack_req else 0) | ((msg.attempt & 0x7F) << 1)
        body = bytes([CHUNK, flags]) + msg.pid + _U32.pack(msg.index) + msg.data
    elif isinstance(msg, Ack):
        base = msg.cum + 1
        nbits = (msg.extra[-1] - base + 1) if msg.extra else 0
        if nbits > MAX_ACK_BITS or (msg.extra and msg.extra[0] < base):
            raise ValueError("ACK extra must be ascending, above cum, within MAX_ACK_BITS")
        bitmap = bytearray((nbits + 7) // 8)
        for i in msg.extra:
            j = i - base
            bitmap[j >> 3] |= 0x80 >> (j & 7)
        echo_index, echo_attempt = msg.echo if msg.echo is not None else (NO_ECHO, 0)
        if not (0 <= echo_index < NO_ECHO or msg.echo is None) or not 0 <= echo_attempt < 128:
            raise ValueError("ACK echo must be (index < 2**32 - 1, attempt < 128)")
        body = (bytes([ACK]) + msg.pid + struct.pack(">HIBIH", msg.epoch, echo_index, echo_attempt, msg.cum, nbits)
                + bytes(bitmap))
    elif isinstance(msg, Done):
        body = bytes([DONE]) + bytes.fromhex(msg.sha256)
        if len(body) != 33:
            raise ValueError("sha256 must be 64 hex digits")
    else:
        raise TypeError(f"not a transfer message: {msg!r}")
    head = bytes([MAGIC, (VERSION << 4) | body[0]]) + body[1:]
    out = head + _U32.pack(zlib.crc32(head))
    if len(out) > MAX_MESSAGE:
        raise ValueError(f"message of {len(out)} bytes exceeds MAX_MESSAGE={MAX_MESSAGE}")
    return out


KIND_NAMES = {INVENTORY: "inventory", OFFER: "offer", CHUNK: "chunk", ACK: "ack", DONE: "done"}


def kind_name(data: bytes) -> str:
    """What kind of message ``data`` is, from its header alone (for airtime accounting: no
    check of the rest); ``"unknown"`` if it is not one of ours."""
    if len(data) < 2 or data[0] != MAGIC:
        return "unknown"
    return KIND_NAMES.get(data[1] & 0x0F, "unknown")


def decode(data: bytes) -> Message:
    """Parse one message; raise :class:`MessageError` (only) on anything malformed."""
    data = bytes(data)
    if len(data) < 6:
        raise MessageError("short")
    if len(data) > MAX_MESSAGE:
        raise MessageError("long")
    if data[0] != MAGIC:
        raise MessageError("magic")
    if data[1] >> 4 != VERSION:
        raise MessageError("version")
    if _U32.unpack_from(data, len(data) - 4)[0] != zlib.crc32(data[:-4]):
        raise MessageError("crc")
    kind, body = data[1] & 0x0F, data[2:-4]
    try:
        if kind == INVENTORY:
            return _decode_inventory(body)
        if kind == OFFER:
            return _decode_offer(body)
        if kind == CHUNK:
            if len(body) < 1 + PID_BYTES + 4 + 1:
                raise MessageError("length")
            flags = body[0]
            return Chunk(body[1:9], _U32.unpack_from(body, 9)[0], body[13:], bool(flags & FLAG_ACK_REQ), flags >> 1)
        if kind == ACK:
            return _decode_ack(body)
        if kind == DONE:
            if len(body) != 32:
                raise MessageError("length")
            return Done(body.hex())
    except (struct.error, IndexError, UnicodeDecodeError):
        raise MessageError("length") from None
    raise MessageError("kind")


def _decode_inventory(body: bytes) -> Inventory:
    (count,) = struct.unpack_from(">H", body, 1)
    if len(body) != 3 + PID_BYTES * count or count > MAX_INVENTORY:
        raise MessageError("length")
    pids = tuple(body[3 + PID_BYTES * i : 3 + PID_BYTES * (i + 1)] for i in range(count))
    return Inventory(pids, bool(body[0] & FLAG_HOME), bool(body[0] & FLAG_SOLICIT))


def _decode_offer(body: bytes) -> Offer:
    sha = body[:32]
    if len(sha) != 32:
        raise MessageError("length")
    size, chunk_size, taken_step = struct.unpack_from(">IHi", body, 32)
    pos, names = 42, []
    for _ in range(2):
        n = body[pos]
        raw = body[pos + 1 : pos + 1 + n]
        if len(raw) != n:
            raise MessageError("length")
        text = raw.decode("ascii")
        if not is_valid_name(text):
            raise MessageError("name")
        names.append(text)
        pos += 1 + n
    if pos != len(body):
        raise MessageError("length")
    if not (1 <= size <= MAX_PICTURE_BYTES and MIN_CHUNK_SIZE <= chunk_size <= CHUNK_SIZE):
        raise MessageError("geometry")
    return Offer(sha.hex(), size, chunk_size, names[0], taken_step, names[1])


def _decode_ack(body: bytes) -> Ack:
    pid = body[:PID_BYTES]
    epoch, echo_index, echo_attempt, cum, nbits = struct.unpack_from(">HIBIH", body, PID_BYTES)
    bitmap = body[PID_BYTES + 13 :]
    if len(pid) != PID_BYTES or len(bitmap) != (nbits + 7) // 8 or nbits > MAX_ACK_BITS:
        raise MessageError("length")
    if echo_attempt > 127 or (echo_index == NO_ECHO and echo_attempt):
        raise MessageError("echo")
    base = cum + 1
    extra = tuple(base + j for j in range(nbits) if bitmap[j >> 3] & (0x80 >> (j & 7)))
    echo = None if echo_index == NO_ECHO else (echo_index, echo_attempt)
    return Ack(pid, epoch, cum, extra, echo)


def _as_message(msg: Message | bytes | bytearray | memoryview) -> Message:
    return decode(msg) if isinstance(msg, bytes | bytearray | memoryview) else msg


def _epoch_newer(a: int, b: int) -> bool:
    """Serial-number comparison on u16: a is newer than b."""
    return 0 < (a - b) % 65536 < 32768


# -- sender ----------------------------------------------------------------------------
@dataclass
class SenderStats:
    bytes_sent: int = 0  # every message byte this sender produced
    chunk_bytes_sent: int = 0  # data bytes inside CHUNKs (retransmissions included)
    chunks_sent: int = 0  # CHUNK messages (retransmissions included)
    chunks_retransmitted: int = 0
    fast_retransmits: int = 0  # chunks found lost from the ACKs
    probes: int = 0  # tail loss probes
    timeouts: int = 0  # RTO expiries
    offers_sent: int = 0
    acks_received: int = 0
    restarts: int = 0  # the receiver rejected the whole picture and the transfer restarted
    started_at: float | None = None
    finished_at: float | None = None

    @property
    def seconds(self) -> float | None:
        if self.started_at is None or self.finished_at is None:
            return None
        return self.finished_at - self.started_at


@dataclass
class _InFlight:
    seq: int  # transmission sequence number (over all chunks of this sender)
    sent_at: float
    attempt: int  # transmissions of this chunk before this one


class Sender:
    """Sends one picture to one receiver, selective repeat.

    Drive it with ``poll(now)`` (send what it returns, in order) whenever time passes or a
    message arrived, at the latest at ``next_wakeup()``, and ``on_message(msg, now)`` for
    every ACK/DONE from the receiver. ``done`` becomes true once the receiver confirmed a
    verified copy. ``on_chunk(index, retransmit, now)`` is called for each CHUNK that
    ``poll`` returns (for the event log).
    """

    def __init__(
        self,
        picture: Picture,
        *,
        chunk_size: int = CHUNK_SIZE,
        window: int = 16,
        ack_every: int = 2,
        start_burst: int = 4,
        rto_initial: float = 1.0,
        rto_min: float = 0.1,
        rto_max: float = 8.0,
        dupthresh: int = 1,
        offer_retry: float = 0.1,
        on_chunk: Callable[[int, bool, float], None] | None = None,
    ) -> None:
        if not MIN_CHUNK_SIZE <= chunk_size <= CHUNK_SIZE:
            raise ValueError(f"chunk_size must be in [{MIN_CHUNK_SIZE}, {CHUNK_SIZE}]")
        if window < 1 or ack_every < 1 or dupthresh < 1:
            raise ValueError("window, ack_every and dupthresh must be at least 1")
        self.picture = picture
        self.offer = offer_of(picture, chunk_size)
        self.pid = self.offer.pid
        self.n_chunks = self.offer.n_chunks
        self.window, self.ack_every, self.start_burst = window, ack_every, start_burst
        self.rto_initial, self.rto_min, self.rto_max, self.dupthresh = rto_initial, rto_min, rto_max, dupthresh
        self.offer_retry = offer_retry
        self.on_chunk = on_chunk
        self.stats = SenderStats()
        self.done = False
        self.epoch: int | None = None
        self.rto = rto_initial
        self._srtt: float | None = None
        self._rttvar = 0.0
        self._offer_bytes = encode(self.offer)
        self._acked = bytearray(self.n_chunks)
        self._n_acked = 0
        self._prefix = 0  # every chunk below is acknowledged
        self._attempts = [0] * self.n_chunks
        self._sent: dict[tuple[int, int], tuple[int, float]] = {}  # (index, attempt%128) -> (seq, t)
        self._seq = 0
        self._reset_round()

    # -- driving ---------------------------------------------------------------------
    def poll(self, now: float) -> list[bytes]:
        """The messages to send now (OFFER and/or CHUNKs), in order; [] when nothing is due."""
        if self.done:
            return []
        out: list[bytes] = []
        if self.stats.started_at is None:
            self.stats.started_at = now
        if self._handshaking:
            if self._offer_due is None or now >= self._offer_due:
                out.append(self._send_offer(now))
            if self.epoch is not None or self._opened:
                return out  # waiting for the receiver's ACK before more chunks
            limit = self.start_burst  # optimistic start: a few chunks right behind the OFFER
            self._opened = True
        else:
            limit = self.window
            self._check_timeouts(now, out)
        picks: list[tuple[int, bool]] = []
        while len(self._inflight) + len(picks) < limit:
            index = self._next_index()
            if index is None:
                break
            picks.append((index, self._attempts[index] > 0))
        if not picks and not out and self._inflight and self._srtt is not None and not self._handshaking:
            # Tail loss probe: nothing new to send and no news for about two RTTs.
            if not self._probed and now - max(self._last_send, self._last_heard) >= self._pto():
                index = max(self._inflight, key=lambda i: self._inflight[i].seq)
                del self._inflight[index]
                picks.append((index, True))
                self._probed = True
                self.stats.probes += 1
        for k, (index, retransmit) in enumerate(picks):
            self._since_req += 1
            ack_req = (retransmit or k == len(picks) - 1 or self._since_req >= self.ack_every
                       or index == self.n_chunks - 1)
            if ack_req:
                self._since_req = 0
            out.append(self._send_chunk(index, retransmit, ack_req, now))
        if not out and not self._inflight and self._next_index(peek=True) is None and not self._handshaking:
            # Everything acknowledged but no DONE yet (lost?): probe with the OFFER, whose
            # answer (ACK or DONE) says exactly what the receiver holds.
            if self._offer_due is None or now >= self._offer_due:
                out.append(self._send_offer(now))
                self._handshaking = self._opened = True
        return out

    def on_message(self, msg: Message | bytes, now: float) -> None:
        """Feed an ACK or DONE from the receiver (others, and other pictures', are ignored)."""
        msg = _as_message(msg)
        if isinstance(msg, Done) and msg.sha256 == self.offer.sha256:
            if not self.done:
                self.done = True
                self.stats.finished_at = now
        elif isinstance(msg, Ack) and msg.pid == self.pid and not self.done:
            self._on_ack(msg, now)

    def next_wakeup(self) -> float | None:
        """The latest emulated time by which ``poll`` must be called again (besides after
        every message received); None when only a message can make progress."""
        if self.done:
            return None
        times = [self._offer_due] if self._offer_due is not None else []
        if self._inflight:
            times.append(max(min(r.sent_at for r in self._inflight.values()), self._last_progress) + self.rto)
            if self._srtt is not None and not self._probed:
                times.append(max(self._last_send, self._last_heard) + self._pto())
        return min(times) if times else None

    def resume(self, now: float) -> None:
        """Start again with the handshake (after the link was cut): the receiver's ACK to the
        OFFER tells which chunks it kept, and only the others are sent."""
        if self.done:
            return
        self.rto, self._srtt, self._rttvar = self.rto_initial, None, 0.0
        self._reset_round()

    @property
    def acked_chunks(self) -> int:
        return self._n_acked

    # -- internals -------------------------------------------------------------------
    def _reset_round(self) -> None:
        self._handshaking = True
        self._opened = False  # optimistic start already sent in this handshake
        self._offer_due: float | None = None
        self._inflight: dict[int, _InFlight] = {}
        self._retx: deque[int] = deque()
        self._cursor = self._prefix
        self._highest_acked_seq = self._seq
        self._since_req = 0
        self._heard = False  # an ACK since the last timeout
        self._probed = False
        self._offer_wait = self.offer_retry if self._srtt is None else max(self.rto, self.offer_retry)
        self._last_send = self._last_heard = self._last_progress = float("-inf")

    def _pto(self) -> float:
        assert self._srtt is not None
        return max(2.0 * self._srtt, 0.01)

    def _send_offer(self, now: float) -> bytes:
        # An OFFER is small and its answer comes before any chunk: retry it sooner than
        # chunks (offer_retry, doubling up to rto_max), but never sooner than the RTO would.
        self._offer_due = now + self._offer_wait
        self._offer_wait = min(2 * self._offer_wait, self.rto_max)
        self.stats.offers_sent += 1
        self.stats.bytes_sent += len(self._offer_bytes)
        return self._offer_bytes

    def _send_chunk(self, index: int, retransmit: bool, ack_req: bool, now: float) -> bytes:
        start = index * self.offer.chunk_size
        data = self.picture.data[start : start + self.offer.chunk_size]
        self._seq += 1
        attempt = self._attempts[index]
        self._attempts[index] += 1
        self._inflight[index] = _InFlight(self._seq, now, attempt)
        self._sent[(index, attempt & 0x7F)] = (self._seq, now)
        self._last_send = now
        raw = encode(Chunk(self.pid, index, data, ack_req, attempt & 0x7F))
        st = self.stats
        st.chunks_sent += 1
        st.chunk_bytes_sent += len(data)
        st.bytes_sent += len(raw)
        if retransmit:
            st.chunks_retransmitted += 1
        if self.on_chunk is not None:
            self.on_chunk(index, retransmit, now)
        return raw

    def _next_index(self, peek: bool = False) -> int | None:
        while self._retx:
            index = self._retx[0]
            if self._acked[index] or index in self._inflight:
                self._retx.popleft()
                continue
            if not peek:
                self._retx.popleft()
            return index
        while self._cursor < self.n_chunks and (self._acked[self._cursor] or self._cursor in self._inflight):
            self._cursor += 1
        if self._cursor >= self.n_chunks:
            return None
        index = self._cursor
        if not peek:
            self._cursor += 1
        return index

    def _check_timeouts(self, now: float, out: list[bytes]) -> None:
        # As in TCP (RFC 6298), every ACK that brings news restarts the timer: chunks waiting
        # in our own transmit queue behind others must not time out while ACKs flow.
        expired = [i for i, r in self._inflight.items() if now - max(r.sent_at, self._last_progress) >= self.rto]
        if not expired:
            return
        self.stats.timeouts += 1
        if not self._heard:
            # Nothing from the receiver since the last timeout: maybe it lost our state.
            out.append(self._send_offer(now))
        self._heard = False
        self.rto = min(self.rto * 2, self.rto_max)
        # Only the oldest is sent again (RFC 6298 §5.4). Most timeouts on slow multi-hop
        # routes are a long queue, not a loss: the others' ACKs are still on their way, and
        # resending the whole window would cost every hop a window of airtime. If they were
        # lost, the ACK that echoes this retransmission shows it (frames travel in order).
        oldest = min(expired, key=lambda i: self._inflight[i].seq)
        del self._inflight[oldest]
        self._retx.append(oldest)

    def _on_ack(self, ack: Ack, now: float) -> None:
        self.stats.acks_received += 1
        if self.epoch is None or _epoch_newer(ack.epoch, self.epoch):
            if self.epoch is not None:  # the receiver rejected the picture: start over
                self.stats.restarts += 1
                self._acked = bytearray(self.n_chunks)
                self._n_acked = self._prefix = 0
                self._reset_round()
            self.epoch = ack.epoch
        elif ack.epoch != self.epoch:
            return  # a stale ACK from before a restart
        if ack.cum > self.n_chunks or (ack.extra and ack.extra[-1] >= self.n_chunks):
            return  # not about this picture's geometry
        self._heard = True
        self._last_heard = now
        if self._handshaking:
            # The reply to an OFFER says exactly what the receiver holds (it may have lost
            # chunks we thought acknowledged, e.g. after a restart of its process).
            self._acked = bytearray(self.n_chunks)
            self._n_acked = self._prefix = self._cursor = 0
            self._handshaking = False
        progress = False
        for index in (*range(self._prefix, ack.cum), *ack.extra):
            if self._acked[index]:
                continue
            self._acked[index] = 1
            self._n_acked += 1
            self._inflight.pop(index, None)
            progress = True
        while self._prefix < self.n_chunks and self._acked[self._prefix]:
            self._prefix += 1
        if progress:
            self._probed = False
            self._last_progress = now
        sent = self._sent.get(ack.echo) if ack.echo is not None else None
        if sent is None:
            return
        seq, sent_at = sent
        self._rtt_sample(now - sent_at)  # unambiguous: the echo names the very transmission
        if seq <= self._highest_acked_seq:
            return
        self._highest_acked_seq = seq
        # Frames of one class leave and travel in order, so a chunk sent before the echoed
        # one and still unacknowledged is lost (dupthresh > 1 tolerates some reordering).
        lost = [i for i, r in self._inflight.items() if r.seq + self.dupthresh <= seq]
        for index in sorted(lost, key=lambda i: self._inflight[i].seq):
            del self._inflight[index]
            self._retx.append(index)
            self.stats.fast_retransmits += 1

    def _rtt_sample(self, rtt: float) -> None:
        if self._srtt is None:
            self._srtt, self._rttvar = rtt, rtt / 2
        else:
            self._rttvar = 0.75 * self._rttvar + 0.25 * abs(self._srtt - rtt)
            self._srtt = 0.875 * self._srtt + 0.125 * rtt
        self.rto = min(max(self._srtt + 4 * self._rttvar, self.rto_min), self.rto_max)


# -- receiver --------------------------------------------------------------------------
class Reassembly:
    """The chunks of one picture received so far (one epoch)."""

    def __init__(self, offer: Offer, epoch: int, now: float) -> None:
        self.offer, self.epoch, self.first_seen = offer, epoch, now
        self.chunks: dict[int, bytes] = {}
        self.cum = 0  # first missing chunk
        self.top = -1  # highest chunk held

    @property
    def complete(self) -> bool:
        return self.cum >= self.offer.n_chunks

    def add(self, index: int, data: bytes) -> bool:
        """Keep a chunk; False if it was already there."""
        if index in self.chunks:
            return False
        self.chunks[index] = data
        self.top = max(self.top, index)
        while self.cum in self.chunks:
            self.cum += 1
        return True

    def ack(self, echo: Chunk | None = None) -> Ack:
        # Cost bounded by the span of out-of-order chunks (about a window), not the picture.
        end = min(self.top, self.cum + MAX_ACK_BITS)
        above = [i for i in range(self.cum + 1, end + 1) if i in self.chunks]
        trigger = None if echo is None else (echo.index, echo.attempt)
        return Ack(self.offer.pid, self.epoch, self.cum, tuple(above), trigger)

    def assemble(self) -> bytes:
        return b"".join(self.chunks[i] for i in range(self.offer.n_chunks))


@dataclass
class InboxStats:
    messages: int = 0
    chunks_received: int = 0
    chunks_duplicate: int = 0
    chunks_bad: int = 0  # passed the CRC but do not fit the offered geometry
    chunks_unknown: int = 0  # for a picture never offered to us
    bytes_received: int = 0
    pictures_stored: int = 0
    pictures_rejected: int = 0


@dataclass(frozen=True)
class InboxEvent:
    kind: str  # "stored" | "rejected"
    offer: Offer
    t: float
    seconds: float  # from the first OFFER of this picture to now
    picture: Picture | None = None


class Inbox:
    """The receiving end of every transfer to this node.

    ``on_message(msg, now)`` takes an OFFER or CHUNK (bytes or decoded; bytes that do not
    decode raise :class:`MessageError`) and returns the replies to send back to the peer that
    sent it. Verified pictures go into ``store`` (sha256 -> Picture, shared with the owner)
    and are announced in ``events``, as are rejected ones; the owner drains ``events``.
    """

    def __init__(self, store: dict[str, Picture] | None = None) -> None:
        self.store: dict[str, Picture] = {} if store is None else store
        self.partial: dict[str, Reassembly] = {}  # by sha256: whoever sends it, it resumes
        self.stats = InboxStats()
        self.events: list[InboxEvent] = []
        self._epochs: dict[str, int] = {}
        self._by_pid: dict[bytes, str] = {}
        self._first_seen: dict[str, float] = {}

    def on_message(self, msg: Message | bytes, now: float) -> list[bytes]:
        msg = _as_message(msg)
        self.stats.messages += 1
        if isinstance(msg, Offer):
            return self._on_offer(msg, now)
        if isinstance(msg, Chunk):
            return self._on_chunk(msg, now)
        return []

    def held_chunks(self, sha256: str) -> int:
        r = self.partial.get(sha256)
        return len(r.chunks) if r else 0

    def _on_offer(self, offer: Offer, now: float) -> list[bytes]:
        if offer.sha256 in self.store or any(p.target == offer.target for p in self.store.values()):
            # Stored, or a picture of the same target is (a second UAV over a target takes
            # its own): the mission needs one per target, so the sender is told it is done
            # and no second copy crosses the network.
            return [encode(Done(offer.sha256))]
        self._first_seen.setdefault(offer.sha256, now)
        r = self.partial.get(offer.sha256)
        if r is None or (r.offer.size, r.offer.chunk_size) != (offer.size, offer.chunk_size):
            if r is not None:  # another geometry: our chunks do not fit it, start afresh
                self._epochs[offer.sha256] = (r.epoch + 1) % 65536
            r = Reassembly(offer, self._epochs.setdefault(offer.sha256, 0), now)
            self.partial[offer.sha256] = r
        self._by_pid[offer.pid] = offer.sha256
        return [encode(r.ack())]

    def _on_chunk(self, chunk: Chunk, now: float) -> list[bytes]:
        st = self.stats
        sha = self._by_pid.get(chunk.pid)
        if sha is None:
            st.chunks_unknown += 1
            return []
        if sha in self.store:
            return [encode(Done(sha))]
        r = self.partial[sha]
        if chunk.index >= r.offer.n_chunks or len(chunk.data) != r.offer.chunk_len(chunk.index):
            st.chunks_bad += 1
            return [encode(r.ack(chunk))] if chunk.ack_req else []
        st.chunks_received += 1
        st.bytes_received += len(chunk.data)
        if not r.add(chunk.index, chunk.data):
            st.chunks_duplicate += 1
            return [encode(r.ack(chunk))] if chunk.ack_req else []
        if not r.complete:
            return [encode(r.ack(chunk))] if chunk.ack_req else []
        data = r.assemble()
        offer = r.offer
        seconds = now - self._first_seen.get(sha, r.first_seen)
        if hashlib.sha256(data).hexdigest() != sha:
            st.pictures_rejected += 1
            self.events.append(InboxEvent("rejected", offer, now, seconds))
            logger.info("picture %s failed its SHA-256 check; restarting", offer.target)
            epoch = (r.epoch + 1) % 65536
            self._epochs[sha] = epoch
            fresh = Reassembly(offer, epoch, now)
            self.partial[sha] = fresh
            return [encode(fresh.ack())]
        picture = Picture(offer.target, offer.taken_step, offer.taken_by, sha, data)
        self.store[sha] = picture
        del self.partial[sha]
        st.pictures_stored += 1
        self.events.append(InboxEvent("stored", offer, now, seconds, picture))
        return [encode(Done(sha))]

    def drain_events(self) -> list[InboxEvent]:
        events, self.events = self.events, []
        return events
