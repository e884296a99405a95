"""Origin authentication: a message signed by its originator, verifiable by every receiver.

Pure: no sockets, no clock (emulated time is passed in). The hop-by-hop MAC of a frame
(:mod:`testbed.net.frames`) says which radio put it on the air; a message that crosses
several hops (a routed packet, a flooded TC) also carries this *seal* of the node that wrote
it, so that a relay cannot forge, alter or replay what it passes on. Ed25519 (PyNaCl, i.e.
libsodium): each node holds its own 32-byte seed and every node's public key.

A sealed message is ``body | counter u32 | t f64 | signature (64 bytes)``. The signature
covers ``DOMAIN | context | body | counter | t``, where ``context`` is what the caller's
layer binds to the message besides its body (its kind, and the header fields no relay may
change: for a packet its origin, destination, class and protocol, not its TTL). ``counter``
counts the origin's messages of one *stream* (a packet's (origin, destination) pair, an
origin's TCs) from 1; ``t`` is the origin's emulated time when it sealed it.

Freshness (:class:`Freshness`): per stream, a receiver refuses a counter it has seen
(``replay``) or that is ``window`` or more below the highest one seen (``stale``), as
IPsec's anti-replay window does (RFC 4303, 3.4.3): messages of one stream may overtake one
another (traffic classes, other paths) without being lost. Where the clocks agree (lockstep:
every process reads the same virtual time) it also refuses a message older than
``max_age_s`` or more than ``future_s`` ahead of its own clock (``stale``, ``future``), which
bounds how long a relay can hold one back.

Nothing here decides anything from a signature's bytes (they differ with each run's random
keys); a lockstep run stays a function of its scenario, strategy and seed.

A message for one destination (a routed packet) needs no signature that everybody can
check: :meth:`Sealer.seal_to` puts a 16-byte keyed BLAKE2b in its place, under a key that
only its origin and its destination can derive (X25519 of one's secret and the other's
public key, both converted from their Ed25519 keys). Home's public key is still what a UAV
checks home's plan against, no relay can compute the key, and a packet costs 28 bytes
instead of 76 (which let Exp-3's four pictures cross three hops within their step again).

A new message kind gets all of this by choosing a context and a stream: see
:class:`Sealer`, the one object a node holds.
"""

from __future__ import annotations

import hmac
import math
import struct
from collections import Counter, OrderedDict
from dataclasses import dataclass
from hashlib import blake2b
from typing import Hashable, Mapping

from nacl import bindings as _sodium
from nacl.exceptions import BadSignatureError

DOMAIN = b"tb-origin/1"
SEED_LEN = 32
PUBLIC_LEN = 32
SIG_LEN = 64
_TRAILER = struct.Struct(">Id")
TRAILER_LEN = _TRAILER.size  # 12
OVERHEAD = TRAILER_LEN + SIG_LEN  # 76 bytes per signed message (a TC)
TAG_LEN = 16
PAIR_OVERHEAD = TRAILER_LEN + TAG_LEN  # 28 bytes per message for one destination (a packet)
WINDOW = 4096  # counters per stream that may arrive out of order
REASONS = ("short", "unknown_origin", "signature", "stale", "future", "replay")
_MAX_COUNTER = 0xFFFFFFFF
# A restarted node starts its counters at boot << BOOT_SHIFT: 16 million messages per stream
# and start, 255 restarts.
BOOT_SHIFT = 24
_RECENT = 512  # verified floods remembered (about two TC intervals at 100 radios)


class AuthError(ValueError):
    """A sealed message refused; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        assert reason in REASONS, reason
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


def new_keypair() -> tuple[bytes, bytes]:
    """A fresh (seed, public key): the seed goes to its node alone, the public key to all."""
    import secrets

    seed = secrets.token_bytes(SEED_LEN)
    return seed, public_key(seed)


def public_key(seed: bytes) -> bytes:
    return _sodium.crypto_sign_seed_keypair(seed)[0]


@dataclass(frozen=True, slots=True)
class Opened:
    """A message whose seal checked out."""

    body: bytes
    counter: int
    t: float


def split(sealed: bytes, overhead: int = OVERHEAD) -> tuple[bytes, int, float, bytes]:
    """``(body, counter, t, signature or tag)``; AuthError ``short`` if it cannot be a
    sealed message (``overhead``: :data:`OVERHEAD` signed, :data:`PAIR_OVERHEAD` tagged)."""
    if len(sealed) < overhead:
        raise AuthError("short", f"{len(sealed)} bytes, a seal alone is {overhead}")
    end = len(sealed) - overhead
    counter, t = _TRAILER.unpack_from(sealed, end)
    return sealed[:end], counter, t, sealed[end + TRAILER_LEN :]


class Window:
    """The anti-replay window of one stream: the highest counter seen and a bitmap below it."""

    __slots__ = ("top", "seen")

    def __init__(self) -> None:
        self.top = 0  # counters start at 1
        self.seen = 0  # bit i: counter top - i was seen

    def admit(self, counter: int, size: int = WINDOW) -> str | None:
        """Record ``counter``; the refusal reason (``replay``, ``stale``) or None."""
        if counter > self.top:
            shift = counter - self.top
            self.seen = ((self.seen << shift) | 1) & ((1 << size) - 1) if shift < size else 1
            self.top = counter
            return None
        back = self.top - counter
        if back >= size or counter == 0:
            return "stale"
        bit = 1 << back
        if self.seen & bit:
            return "replay"
        self.seen |= bit
        return None


class Freshness:
    """Per-stream windows and an age limit in emulated seconds (see the module docstring)."""

    def __init__(self, max_age_s: float | None, future_s: float = 1.0, window: int = WINDOW) -> None:
        if not ((max_age_s is None or max_age_s > 0) and future_s >= 0 and window > 0):
            raise ValueError("max_age_s must be > 0 (or None), future_s >= 0, window > 0")
        self.max_age_s, self.future_s, self.window = max_age_s, future_s, window
        self.streams: dict[Hashable, Window] = {}
        self._first: dict[Hashable, dict[int, float]] = {}  # admit_copy: counter -> when first admitted

    def check_time(self, t: float, now: float) -> None:
        """``max_age_s`` None: the clocks of origin and receiver do not agree closely enough
        to judge by them (realtime runs); counters alone decide."""
        if not math.isfinite(t):
            raise AuthError("stale", f"sealed at {t}")
        if self.max_age_s is None:
            return
        if t < now - self.max_age_s:
            raise AuthError("stale", f"sealed at {t}, now {now}, max age {self.max_age_s} s")
        if t > now + self.future_s:
            raise AuthError("future", f"sealed at {t}, now {now}")

    def admit(self, stream: Hashable, counter: int, t: float, now: float) -> None:
        """Raise AuthError unless the message is fresh; a fresh one is recorded as seen."""
        self.check_time(t, now)
        w = self.streams.get(stream)
        if w is None:
            w = self.streams[stream] = Window()
        reason = w.admit(counter, self.window)
        if reason is not None:
            raise AuthError(reason, f"counter {counter} of stream {stream!r} (highest {w.top})")

    def admit_copy(self, stream: Hashable, counter: int, t: float, now: float, hold_s: float) -> bool:
        """:meth:`admit` for a message that arrives in several copies (a flood): a counter
        first admitted within ``hold_s`` of ``now`` (the receiver's own clock) is a copy
        (True), which the caller's duplicate check takes; one admitted longer ago is a
        ``replay``. A new counter is admitted and recorded (False)."""
        self.check_time(t, now)
        first = self._first.setdefault(stream, {})
        seen = first.get(counter)
        if seen is not None and now - seen <= hold_s:
            return True
        for c in [c for c, at in first.items() if now - at > hold_s]:
            del first[c]  # the window alone refuses those from now on
        self.admit(stream, counter, t, now)
        first[counter] = now
        return False


class Sealer:
    """One node's origin authentication: seals what it originates, opens what others sealed.

    ``keys`` maps every origin id to its public key; ``seed`` is this node's own. Counters of
    refusals by ``(kind, reason)`` are in :attr:`rejected`, messages accepted by kind in
    :attr:`accepted`.
    """

    def __init__(self, me: int, seed: bytes, keys: Mapping[int, bytes], first_counter: int = 0) -> None:
        if len(seed) != SEED_LEN:
            raise ValueError(f"an Ed25519 seed is {SEED_LEN} bytes, got {len(seed)}")
        pk, self._sk = _sodium.crypto_sign_seed_keypair(seed)
        self.me = me
        self.keys = {int(k): bytes(v) for k, v in keys.items()}
        if self.keys.get(me) not in (None, pk):
            raise ValueError(f"the public key given for origin {me} is not this seed's")
        self.keys[me] = pk
        self._xsk = _sodium.crypto_sign_ed25519_sk_to_curve25519(self._sk)
        self._pair_keys: dict[int, bytes] = {}  # peer -> the key only it and this node can derive
        if not 0 <= first_counter < _MAX_COUNTER:
            raise ValueError(f"first_counter must be in [0, {_MAX_COUNTER}), got {first_counter}")
        self._first_counter = first_counter  # every stream counts from first_counter + 1
        self._counters: dict[Hashable, int] = {}
        self._recent: OrderedDict[bytes, bytes] = OrderedDict()  # signature -> digest of what it signed
        self.rejected: Counter[tuple[str, str]] = Counter()
        self.accepted: Counter[str] = Counter()

    def _trailer(self, stream: Hashable, t: float) -> bytes:
        counter = self._counters.get(stream, self._first_counter) + 1
        if counter > _MAX_COUNTER:
            raise OverflowError(f"stream {stream!r} ran out of counters")
        self._counters[stream] = counter
        return _TRAILER.pack(counter, t)

    def seal(self, context: bytes, body: bytes, stream: Hashable, t: float) -> bytes:
        """``body`` signed by this node for every receiver, numbered within ``stream``, stamped ``t``."""
        trailer = self._trailer(stream, t)
        sig = _sodium.crypto_sign(DOMAIN + context + body + trailer, self._sk)[:SIG_LEN]
        return body + trailer + sig

    def pair_key(self, peer: int) -> bytes:
        """The key this node shares with ``peer`` alone (AuthError ``unknown_origin``)."""
        key = self._pair_keys.get(peer)
        if key is None:
            pk = self.keys.get(peer)
            if pk is None:
                raise AuthError("unknown_origin", f"origin {peer}")
            try:
                shared = _sodium.crypto_scalarmult(self._xsk, _sodium.crypto_sign_ed25519_pk_to_curve25519(pk))
            except Exception:  # noqa: BLE001 - libsodium refuses a point of low order: no key
                raise AuthError("unknown_origin", f"origin {peer}: unusable public key") from None
            lo, hi = sorted((self.me, peer))
            key = self._pair_keys[peer] = blake2b(DOMAIN + b"/pair" + shared + struct.pack(">II", lo, hi),
                                                  digest_size=32).digest()
        return key

    def seal_to(self, dst: int, context: bytes, body: bytes, stream: Hashable, t: float) -> bytes:
        """``body`` for ``dst`` alone: tagged under the key only it and this node can derive."""
        trailer = self._trailer(stream, t)
        tag = blake2b(context + body + trailer, key=self.pair_key(dst), digest_size=TAG_LEN).digest()
        return body + trailer + tag

    def open_from(self, kind: str, context: bytes, origin: int, sealed: bytes, fresh: Freshness,
                  stream: Hashable, now: float) -> Opened:
        """The message :meth:`seal_to` made at ``origin`` for this node, if it is exactly that
        and fresh (raises AuthError, counted in :attr:`rejected`)."""
        try:
            body, counter, t, tag = split(sealed, PAIR_OVERHEAD)
            key = self.pair_key(origin)
            signed = sealed[: len(sealed) - TAG_LEN]
            if not hmac.compare_digest(blake2b(context + signed, key=key, digest_size=TAG_LEN).digest(), tag):
                raise AuthError("signature", f"origin {origin}")
            fresh.admit(stream, counter, t, now)
        except AuthError as err:
            self.rejected[(kind, err.reason)] += 1
            raise
        self.accepted[kind] += 1
        return Opened(body, counter, t)

    def verify(self, kind: str, context: bytes, origin: int, sealed: bytes, flood: bool = False) -> Opened:
        """The message, if ``origin`` sealed exactly it (signature only: no freshness).

        ``flood``: copies of it will arrive from several neighbours; a copy identical to one
        verified lately (same signature, same digest of the signed bytes) is not verified
        again, and one that differs is."""
        try:
            body, counter, t, sig = split(sealed)
            key = self.keys.get(origin)
            if key is None:
                raise AuthError("unknown_origin", f"origin {origin}")
            signed = DOMAIN + context + sealed[: len(sealed) - SIG_LEN]
            digest = blake2b(signed, digest_size=16).digest() if flood else b""
            if not flood or self._recent.get(sig) != digest:
                try:
                    _sodium.crypto_sign_open(sig + signed, key)
                except BadSignatureError:
                    raise AuthError("signature", f"origin {origin}") from None
                if flood:
                    self._remember(sig, digest)
        except AuthError as err:
            self.rejected[(kind, err.reason)] += 1
            raise
        return Opened(body, counter, t)

    def open(self, kind: str, context: bytes, origin: int, sealed: bytes, fresh: Freshness,
             stream: Hashable, now: float) -> Opened:
        """Verify the seal, then admit the message through ``fresh`` (raises AuthError)."""
        opened = self.verify(kind, context, origin, sealed)
        try:
            fresh.admit(stream, opened.counter, opened.t, now)
        except AuthError as err:
            self.rejected[(kind, err.reason)] += 1
            raise
        self.accepted[kind] += 1
        return opened

    def _remember(self, sig: bytes, digest: bytes) -> None:
        self._recent[sig] = digest
        if len(self._recent) > _RECENT:
            self._recent.popitem(last=False)

    def figures(self) -> dict[str, int]:
        """``{kind}_{reason}`` refusals and ``{kind}_accepted`` counts, for reports."""
        out = {f"{kind}_{reason}": n for (kind, reason), n in sorted(self.rejected.items())}
        out.update({f"{kind}_accepted": n for kind, n in sorted(self.accepted.items())})
        return out
