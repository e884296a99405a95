"""OLSR-style link-state routing (RFC 3626, simplified): the pure state machine of one node.

Pure: no sockets, no clock. Every method takes ``now``, the node's emulated time in seconds
(a ``now`` older than one already seen counts as that one). The node process owns the timers: it calls
:meth:`OlsrState.make_hello` every ``hello_interval`` and :meth:`OlsrState.make_tc` every
``tc_interval``, hands every received HELLO / TC payload to :meth:`on_hello` /
:meth:`on_tc` (and re-broadcasts a TC payload unchanged when ``on_tc`` returns True), and
asks :meth:`routes` for its table. :meth:`pop_changes` yields the events for its log.

What it implements, and how it departs from the RFC
---------------------------------------------------
- Neighbour sensing (RFC 3626 §7, §8.1): a neighbour is *heard* while a HELLO from it is
  younger than the neighbour hold time, *symmetric* while its latest HELLOs list us.
  A HELLO is a complete list of the sender's links, so a HELLO that does not list us ends
  the symmetric state at once (the RFC's LOST_LINK, without a separate code).
- 2-hop neighbours (§8.2) from the symmetric neighbours' HELLOs.
- MPR selection by the RFC's greedy heuristic (§8.3.1: first the neighbours that are the
  only way to some 2-hop node, then by reachability, ties by degree, then by name so that
  the result is deterministic); the MPR set travels in the HELLO, giving each node its MPR
  selector set (§8.4).
- TC (§9): **the advertised neighbour set is the full symmetric neighbour set** (the RFC's
  ``TC_REDUNDANCY = 2``), flooded through MPRs. Only a node that some neighbour selected as
  MPR originates TCs (§9.3; one that is not keeps sending them for a topology hold time
  after its neighbourhood changes, so that its last TC never outlives its links). Every
  link of a node that has MPR selectors is known everywhere, and every shortest path has a
  version whose inner nodes are MPRs, so the routes are still exact shortest paths of the
  real link graph, with the same next hops, and the routing table is an honest picture of
  "the radios I can reach"; the relays no longer spend airtime flooding the TCs of nodes
  nobody routes through (an end of a relay chain, home beside one relay). A TC costs 2
  bytes per neighbour, well inside a frame. ANSN (advertised
  neighbour sequence number) orders the advertised sets of one origin; a separate message
  sequence number drives duplicate suppression.
- Flooding (§3.4.1): a TC is processed once per (origin, message seq), only when it comes
  from a symmetric neighbour, and it must be re-broadcast (``on_tc`` returns True) the first
  time it arrives from a neighbour that selected this node as MPR. (The RFC decides on the
  first copy only; with one interface per node that can starve the flood, so, like olsrd,
  a later copy from an MPR selector still triggers the one retransmission.) There is no TTL:
  duplicate suppression alone bounds the flood.
- Hold times: neighbour, 2-hop and MPR selector entries expire ``hold_factor *
  hello_interval`` after the HELLO that refreshed them, topology entries ``hold_factor *
  tc_interval`` after their TC, duplicate entries with the topology hold time. No HNA, MID,
  willingness or link quality.
- Routes (§10): breadth-first shortest paths with networkx over the node's own link-state
  graph (own symmetric links, 2-hop links, TC links; only its own link set defines the
  edges at this node). A link learnt from a HELLO or a TC counts only if its advertiser is
  reachable from this node over links so counted, as the RFC's topology tuples are
  directed from their advertiser: a silent radio's last TC, still held, lists links its
  neighbours have withdrawn, and must not keep it routable. Among equal-length paths, the
  next hop is the smallest neighbour name, so routes are a deterministic function of the
  graph. Cached until the graph changes.

After a radio fails, every route through it disappears no earlier than its neighbours' hold
time and no later than :attr:`OlsrState.route_hold` after its last transmission (if no TC is
lost), which is ``max(hold_tc, hold_hello + hello_interval + tc_interval)``; where it was an
MPR, its neighbours' next TCs after their hold time withdraw it, before its own TC expires.

Wire encoding (big-endian; always fits :data:`MAX_PAYLOAD`)
----------------------------------------------------------
Node references are either u16 ids (when the constructor gets a name -> id mapping, the
``Topology.radios`` index of frames.py) or ``u8 length + ASCII name``; a flag says which.

    HELLO: u8 kind=1 | u8 flags (1 = ids, 2 = has position) | [f32 x | f32 y]
           | u16 count | count * (ref | u8 code: 1 heard, 2 symmetric, 3 symmetric + MPR)
    TC:    u8 kind=2 | u8 flags (1 = ids) | ref origin | u16 msg_seq | u16 ansn
           | u16 count | count * ref

With ids, 100 neighbours take 312 bytes (HELLO) and 209 bytes (TC). Decoding raises
:class:`ValueError` on any malformed input, never anything else, and changes no state.
"""

from __future__ import annotations

import logging
import math
import struct
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Mapping

import networkx as nx

from testbed.net import frames

logger = logging.getLogger(__name__)

# A HELLO or TC fills at most one frame, with room for a TC originator's seal
# (testbed.net.origin.OVERHEAD, 76 bytes: this module stays free of the crypto library).
SEAL_ROOM = 76
MAX_PAYLOAD = frames.MAX_PAYLOAD - SEAL_ROOM

KIND_HELLO = 1
KIND_TC = 2
FLAG_IDS = 1
FLAG_POS = 2

CODE_HEARD = 1
CODE_SYM = 2
CODE_MPR = 3  # symmetric, and selected as MPR by the sender

MAX_NAME = 32
_SEQ_MOD = 1 << 16
BOOT_SEQ_STRIDE = _SEQ_MOD // 4  # where a restarted node's sequence numbers start (see OlsrState)

Position = tuple[float, float]


@dataclass(frozen=True)
class Change:
    """One event for the node's log: ``log.emit(c.event, t=c.t, step=..., **c.fields)``.

    ``event`` is one of the eventlog names ``link_up``, ``link_down`` (field ``neighbour``),
    ``mpr`` (field ``mprs``) and ``route_change`` (field ``routes``).
    """

    event: str
    t: float
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Hello:
    """A decoded HELLO."""

    pos: Position | None
    links: dict[str, int]  # neighbour -> CODE_*


@dataclass(frozen=True)
class Tc:
    """A decoded TC."""

    origin: str
    msg_seq: int
    ansn: int
    advertised: frozenset[str]


@dataclass
class _Link:
    heard_until: float
    sym_until: float
    pos: Position | None


@dataclass
class _Topo:
    ansn: int
    advertised: frozenset[str]
    until: float


@dataclass
class _Dup:
    until: float
    retransmitted: bool


def seq_newer(a: int, b: int) -> bool:
    """RFC 3626 §19: is 16-bit sequence number ``a`` newer than ``b`` (with wrap-around)?"""
    return (a > b and a - b <= _SEQ_MOD // 2) or (b > a and b - a > _SEQ_MOD // 2)


class Codec:
    """Encodes and decodes HELLO / TC payloads, with or without a name <-> id mapping."""

    def __init__(self, ids: Mapping[str, int] | None = None) -> None:
        self.ids: dict[str, int] | None = None
        self.names: dict[int, str] = {}
        if ids is not None:
            self.ids = dict(ids)
            for name, ident in self.ids.items():
                if not isinstance(ident, int) or not 0 <= ident < 0xFFFF:
                    raise ValueError(f"id of {name!r} must be an integer in 0..65534, got {ident!r}")
                if ident in self.names:
                    raise ValueError(f"id {ident} given to both {self.names[ident]!r} and {name!r}")
                self.names[ident] = name

    # -- encoding ------------------------------------------------------------------------
    def _ref(self, name: str) -> bytes:
        if self.ids is not None:
            try:
                return struct.pack("!H", self.ids[name])
            except KeyError:
                raise ValueError(f"no id for node {name!r}") from None
        raw = name.encode("ascii")
        if not 1 <= len(raw) <= MAX_NAME:
            raise ValueError(f"node name {name!r} must be 1..{MAX_NAME} ASCII characters")
        return bytes([len(raw)]) + raw

    def _flags(self) -> int:
        return FLAG_IDS if self.ids is not None else 0

    def encode_hello(self, pos: Position | None, links: Mapping[str, int]) -> bytes:
        flags = self._flags() | (FLAG_POS if pos is not None else 0)
        parts = [struct.pack("!BB", KIND_HELLO, flags)]
        if pos is not None:
            x, y = float(pos[0]), float(pos[1])
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"position must be finite, got {pos!r}")
            parts.append(struct.pack("!ff", x, y))
        parts.append(struct.pack("!H", len(links)))
        for name in sorted(links):
            parts.append(self._ref(name) + bytes([links[name]]))
        return self._bounded(b"".join(parts))

    def encode_tc(self, origin: str, msg_seq: int, ansn: int, advertised: frozenset[str] | set[str]) -> bytes:
        parts = [struct.pack("!BB", KIND_TC, self._flags()), self._ref(origin),
                 struct.pack("!HHH", msg_seq % _SEQ_MOD, ansn % _SEQ_MOD, len(advertised))]
        parts.extend(self._ref(name) for name in sorted(advertised))
        return self._bounded(b"".join(parts))

    @staticmethod
    def _bounded(data: bytes) -> bytes:
        if len(data) > MAX_PAYLOAD:
            raise ValueError(f"routing payload of {len(data)} bytes exceeds {MAX_PAYLOAD}; use ids")
        return data

    # -- decoding ------------------------------------------------------------------------
    def decode_hello(self, data: bytes) -> Hello:
        try:
            return self._decode_hello(bytes(data))
        except ValueError:
            raise
        except (struct.error, IndexError, TypeError, UnicodeDecodeError, OverflowError) as err:
            raise ValueError(f"malformed HELLO: {err}") from None

    def decode_tc(self, data: bytes) -> Tc:
        try:
            return self._decode_tc(bytes(data))
        except ValueError:
            raise
        except (struct.error, IndexError, TypeError, UnicodeDecodeError, OverflowError) as err:
            raise ValueError(f"malformed TC: {err}") from None

    def tc_origin(self, data: bytes) -> str:
        """The originator a TC payload names (checked no further): whose seal it must carry."""
        try:
            self._header(bytes(data[:2]), KIND_TC, FLAG_IDS)
            return self._read_ref(bytes(data), 2)[0]
        except ValueError:
            raise
        except (struct.error, IndexError, UnicodeDecodeError) as err:
            raise ValueError(f"malformed TC: {err}") from None

    def _header(self, data: bytes, kind: int, allowed: int) -> int:
        if len(data) > MAX_PAYLOAD:
            raise ValueError(f"payload of {len(data)} bytes is longer than {MAX_PAYLOAD}")
        if len(data) < 2:
            raise ValueError("payload too short")
        if data[0] != kind:
            raise ValueError(f"kind {data[0]} is not {kind}")
        flags = data[1]
        if flags & ~allowed:
            raise ValueError(f"unknown flags {flags:#x}")
        if bool(flags & FLAG_IDS) != (self.ids is not None):
            raise ValueError("payload uses the other node encoding (ids vs names)")
        return flags

    def _read_ref(self, data: bytes, off: int) -> tuple[str, int]:
        if self.ids is not None:
            (ident,) = struct.unpack_from("!H", data, off)
            name = self.names.get(ident)
            if name is None:
                raise ValueError(f"unknown node id {ident}")
            return name, off + 2
        length = data[off]
        if not 1 <= length <= MAX_NAME or off + 1 + length > len(data):
            raise ValueError(f"bad name length {length}")
        raw = data[off + 1 : off + 1 + length]
        if not all(33 <= b < 127 for b in raw):
            raise ValueError("node name is not printable ASCII")
        return raw.decode("ascii"), off + 1 + length

    def _decode_hello(self, data: bytes) -> Hello:
        flags = self._header(data, KIND_HELLO, FLAG_IDS | FLAG_POS)
        off = 2
        pos: Position | None = None
        if flags & FLAG_POS:
            x, y = struct.unpack_from("!ff", data, off)
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError("position is not finite")
            pos, off = (x, y), off + 8
        (count,) = struct.unpack_from("!H", data, off)
        off += 2
        links: dict[str, int] = {}
        for _ in range(count):
            name, off = self._read_ref(data, off)
            code = data[off]
            off += 1
            if code not in (CODE_HEARD, CODE_SYM, CODE_MPR):
                raise ValueError(f"unknown link code {code}")
            if name in links:
                raise ValueError(f"neighbour {name!r} listed twice")
            links[name] = code
        if off != len(data):
            raise ValueError(f"{len(data) - off} trailing bytes")
        return Hello(pos, links)

    def _decode_tc(self, data: bytes) -> Tc:
        self._header(data, KIND_TC, FLAG_IDS)
        origin, off = self._read_ref(data, 2)
        msg_seq, ansn, count = struct.unpack_from("!HHH", data, off)
        off += 6
        advertised: set[str] = set()
        for _ in range(count):
            name, off = self._read_ref(data, off)
            advertised.add(name)
        if off != len(data):
            raise ValueError(f"{len(data) - off} trailing bytes")
        return Tc(origin, msg_seq, ansn, frozenset(advertised))


class OlsrState:
    """The routing state of node ``me``; see the module docstring for the protocol.

    ``ids`` (optional) maps every node name to a u16 id used on the wire; without it names
    travel as short strings (fine for small scenarios; the payload is bounded either way).
    """

    def __init__(
        self,
        me: str,
        hello_interval: float = 0.2,
        tc_interval: float = 0.4,
        hold_factor: float = 3,
        ids: Mapping[str, int] | None = None,
        boot: int = 0,
    ) -> None:
        if hello_interval <= 0 or tc_interval <= 0 or hold_factor < 1:
            raise ValueError("intervals must be > 0 and hold_factor >= 1")
        self.me = me
        self.hello_interval, self.tc_interval = float(hello_interval), float(tc_interval)
        self.hold_hello = hold_factor * self.hello_interval
        self.hold_tc = hold_factor * self.tc_interval
        self.codec = Codec(ids)
        if ids is not None and me not in self.codec.ids:  # type: ignore[operator]
            raise ValueError(f"no id for this node {me!r}")
        self._links: dict[str, _Link] = {}
        self._sym: frozenset[str] = frozenset()
        self._two_hop: dict[str, tuple[frozenset[str], float]] = {}  # via -> (2-hop set, until)
        self._selectors: dict[str, float] = {}  # MPR selector -> until
        self._topology: dict[str, _Topo] = {}  # origin -> latest advertised set
        self._dups: dict[tuple[str, int], _Dup] = {}
        self._dup_order: deque[tuple[float, tuple[str, int]]] = deque()  # by expiry: ``now`` never goes back
        self._next_expiry = math.inf  # no neighbour, 2-hop, selector or topology entry expires before this
        self._mprs: frozenset[str] = frozenset()
        self._graph_version = 0
        self._mpr_version = -1
        self._routes_version = -1
        self._routes: dict[str, str] = {}
        self._hops_version = -1
        self._hops: dict[str, int] = {}
        self._graph_cache: tuple[int, nx.Graph] = (-1, nx.Graph())
        self._distances: tuple[int, dict[str, dict[str, int]]] = (-1, {})
        self._reported_routes: dict[str, str] = {}
        self._changes: list[Change] = []
        # A restarted node (``boot`` > 0) numbers its TCs a quarter of the sequence space on
        # from its last start: newer (RFC 3626 §19) than any it sent before, which its
        # neighbours may still hold, as long as one start sends fewer than BOOT_SEQ_STRIDE.
        self._msg_seq = self._ansn = (boot * BOOT_SEQ_STRIDE) % _SEQ_MOD
        self._last_advertised: frozenset[str] | None = None
        self._announce_until = -math.inf  # TCs go out until then even without MPR selectors
        self._now = -math.inf

    @property
    def route_hold(self) -> float:
        """Upper bound (no TC lost) on how long a dead radio's routes survive its last frame:
        its own TC's hold time, or its neighbours' hold time plus the HELLO that announces
        their new MPR sets and the TC of a newly selected MPR."""
        return max(self.hold_tc, self.hold_hello + self.hello_interval + self.tc_interval)

    # -- messages out --------------------------------------------------------------------
    def make_hello(self, now: float, pos: Position | None = None) -> bytes:
        """The HELLO to broadcast now: our position, every heard link and our MPR set."""
        now = self._advance(now)
        mprs = self._mpr_set()
        links: dict[str, int] = {}
        for name, link in self._links.items():
            if name in self._sym:
                links[name] = CODE_MPR if name in mprs else CODE_SYM
            elif link.heard_until > now:
                links[name] = CODE_HEARD
        return self.codec.encode_hello(pos, links)

    def make_tc(self, now: float) -> bytes | None:
        """The TC to broadcast now (advertising all symmetric neighbours), or None if we have
        none, or if no neighbour selected us as MPR and our neighbourhood has not changed for
        a topology hold time (RFC 3626 §9.3, below)."""
        now = self._advance(now)
        advertised = self._sym
        if advertised != self._last_advertised:
            if self._last_advertised is not None:
                self._ansn = (self._ansn + 1) % _SEQ_MOD
            self._last_advertised = advertised
            self._announce_until = now + self.hold_tc
        if not advertised:
            return None
        if not self._selectors and now >= self._announce_until:
            # Every link a shortest route needs is advertised by an MPR at one of its ends,
            # so an unselected node's flood would only cost the relays' airtime. It still
            # speaks for a hold time after a change, so that its previous TC, which others
            # hold that long, never outlives the links it lists.
            return None
        self._msg_seq = (self._msg_seq + 1) % _SEQ_MOD
        return self.codec.encode_tc(self.me, self._msg_seq, self._ansn, advertised)

    # -- messages in ---------------------------------------------------------------------
    def on_hello(self, src: str, payload: bytes, now: float) -> None:
        """Process a HELLO heard directly from ``src``; ValueError if malformed (no change then)."""
        hello = self.codec.decode_hello(payload)
        if self.codec.ids is not None and src not in self.codec.ids:
            raise ValueError(f"HELLO from unknown node {src!r}")
        now = self._advance(now)
        if src == self.me:
            return
        until = now + self.hold_hello
        self._next_expiry = min(self._next_expiry, until)
        link = self._links.get(src)
        if link is None:
            link = self._links[src] = _Link(heard_until=until, sym_until=-math.inf, pos=hello.pos)
        link.heard_until, link.pos = until, hello.pos
        code = hello.links.get(self.me)
        link.sym_until = until if code is not None else min(link.sym_until, now)
        self._update_sym(now)
        if src in self._sym:
            two = frozenset(n for n, c in hello.links.items() if c != CODE_HEARD and n != self.me)
            old = self._two_hop.get(src)
            if old is None or old[0] != two:
                self._graph_version += 1
            self._two_hop[src] = (two, until)
            if code == CODE_MPR:
                self._selectors[src] = until
            else:
                self._selectors.pop(src, None)

    def on_tc(self, from_: str, payload: bytes, now: float) -> bool:
        """Process a TC relayed by neighbour ``from_``; True if this node must re-broadcast it."""
        tc = self.codec.decode_tc(payload)
        now = self._advance(now)
        if tc.origin == self.me or from_ not in self._sym:
            return False  # RFC 3626 §3.4: only from symmetric neighbours; never our own
        key = (tc.origin, tc.msg_seq)
        dup = self._dups.get(key)
        if dup is None:
            dup = self._dups[key] = _Dup(until=now + self.hold_tc, retransmitted=False)
            self._dup_order.append((dup.until, key))
            self._process_tc(tc, now)
        if dup.retransmitted or from_ not in self._selectors:
            return False
        dup.retransmitted = True
        return True

    def _process_tc(self, tc: Tc, now: float) -> None:
        entry = self._topology.get(tc.origin)
        if entry is not None and seq_newer(entry.ansn, tc.ansn):
            return  # out of date (RFC 3626 §9.5, step 2)
        if entry is None or entry.advertised != tc.advertised:
            self._graph_version += 1
        self._topology[tc.origin] = _Topo(tc.ansn, tc.advertised, now + self.hold_tc)
        self._next_expiry = min(self._next_expiry, now + self.hold_tc)

    # -- queries -------------------------------------------------------------------------
    def neighbours(self, now: float) -> list[str]:
        """Symmetric one-hop neighbours, sorted."""
        now = self._advance(now)
        return sorted(self._sym)

    def heard(self, now: float) -> list[str]:
        """Every node heard directly (symmetric or not), sorted."""
        now = self._advance(now)
        return sorted(n for n, link in self._links.items() if link.heard_until > now)

    def heard_positions(self, now: float) -> dict[str, Position]:
        """Positions carried by the HELLOs of the nodes heard directly."""
        now = self._advance(now)
        return {n: link.pos for n, link in sorted(self._links.items())
                if link.heard_until > now and link.pos is not None}

    def two_hop(self, now: float) -> set[str]:
        """Strict 2-hop neighbours: reachable through a symmetric neighbour, not ourselves or one-hop."""
        now = self._advance(now)
        return self._strict_two_hop()

    def mprs(self, now: float) -> frozenset[str]:
        now = self._advance(now)
        return self._mpr_set()

    def mpr_selectors(self, now: float) -> frozenset[str]:
        now = self._advance(now)
        return frozenset(self._selectors)

    def graph(self, now: float) -> nx.Graph:
        """This node's link-state graph (a fresh copy)."""
        now = self._advance(now)
        return self._graph().copy()

    def distances_from(self, source: str, now: float) -> dict[str, int]:
        """Hops from ``source`` to every node it reaches, in this node's link-state graph
        (cached until the graph changes); empty if ``source`` is not in it."""
        now = self._advance(now)
        if self._distances[0] != self._graph_version:
            self._distances = (self._graph_version, {})
        cache = self._distances[1]
        if source not in cache:
            g = self._graph()
            cache[source] = nx.single_source_shortest_path_length(g, source) if source in g else {}
        return dict(cache[source])

    def routes(self, now: float) -> dict[str, str]:
        """Destination -> next hop, over this node's link-state table (a copy)."""
        now = self._advance(now)
        if self._routes_version != self._graph_version:
            self._routes = self._compute_routes()
            self._routes_version = self._graph_version
        return dict(self._routes)

    def hop_counts(self, now: float) -> dict[str, int]:
        """Destination -> number of hops of its route (same destinations as :meth:`routes`)."""
        now = self._advance(now)
        if self._hops_version != self._graph_version:
            graph = self._graph()
            self._hops = {n: d for n, d in nx.single_source_shortest_path_length(graph, self.me).items()
                          if n != self.me}
            self._hops_version = self._graph_version
        return dict(self._hops)

    def pop_changes(self, now: float) -> list[Change]:
        """Events since the last call: link_up / link_down / mpr, and route_change if the table moved."""
        routes = self.routes(now)
        self._mpr_set()
        if routes != self._reported_routes:
            self._reported_routes = routes
            self._changes.append(Change("route_change", now, {"routes": dict(sorted(routes.items()))}))
        changes, self._changes = self._changes, []
        return changes

    # -- internals -----------------------------------------------------------------------
    def _advance(self, now: float) -> float:
        """Expire whatever is older than its hold time at ``now``; return the effective now.

        Called on every message and query, so it does nothing until the earliest hold time
        has passed (entries are refreshed long before theirs, as a rule); duplicate entries
        expire in the order they were made."""
        now = max(now, self._now)  # a clock never goes back; tolerate rounding
        self._now = now
        order, dups = self._dup_order, self._dups
        while order and order[0][0] <= now:
            dups.pop(order.popleft()[1], None)
        if now < self._next_expiry:
            return now
        for name in [n for n, link in self._links.items() if link.heard_until <= now and link.sym_until <= now]:
            del self._links[name]
        self._update_sym(now)
        for via in [v for v, (_, until) in self._two_hop.items() if until <= now or v not in self._sym]:
            del self._two_hop[via]
            self._graph_version += 1
        for sel in [s for s, until in self._selectors.items() if until <= now or s not in self._sym]:
            del self._selectors[sel]
        for origin in [o for o, e in self._topology.items() if e.until <= now]:
            del self._topology[origin]
            self._graph_version += 1
        pending = [x for link in self._links.values() for x in (link.heard_until, link.sym_until) if x > now]
        pending += [until for _, until in self._two_hop.values()]
        pending += self._selectors.values()
        pending += [e.until for e in self._topology.values()]
        self._next_expiry = min(pending, default=math.inf)
        return now

    def _update_sym(self, now: float) -> None:
        sym = frozenset(n for n, link in self._links.items() if link.sym_until > now)
        if sym == self._sym:
            return
        for n in sorted(sym - self._sym):
            self._changes.append(Change("link_up", now, {"neighbour": n}))
        for n in sorted(self._sym - sym):
            self._changes.append(Change("link_down", now, {"neighbour": n}))
            self._two_hop.pop(n, None)
            self._selectors.pop(n, None)
        self._sym = sym
        self._graph_version += 1

    def _strict_two_hop(self) -> set[str]:
        reach: set[str] = set()
        for via, (two, _) in self._two_hop.items():
            if via in self._sym:
                reach |= two
        return reach - self._sym - {self.me}

    def _mpr_set(self) -> frozenset[str]:
        if self._mpr_version == self._graph_version:
            return self._mprs
        self._mpr_version = self._graph_version
        mprs = select_mprs(self.me, self._sym, {v: two for v, (two, _) in self._two_hop.items()})
        if mprs != self._mprs:
            self._changes.append(Change("mpr", self._now, {"mprs": sorted(mprs)}))
            self._mprs = mprs
        return mprs

    def _build_graph(self) -> nx.Graph:
        g = nx.Graph()
        g.add_node(self.me)
        g.add_edges_from((self.me, n) for n in self._sym)
        said: dict[str, set[str]] = {}  # advertiser -> the neighbours it lists
        for via, (two, _) in self._two_hop.items():
            said.setdefault(via, set()).update(two)
        for origin, entry in self._topology.items():
            said.setdefault(origin, set()).update(entry.advertised)
        # Only what a radio we can reach says counts (RFC 3626's topology tuples are
        # directed from their advertiser): a silent radio's last TC lists links that its
        # neighbours have already withdrawn, and must not keep it in the table.
        reached, todo = {self.me} | set(self._sym), list(self._sym)
        while todo:
            for b in said.get(todo.pop(), ()):
                if b not in reached:
                    reached.add(b)
                    todo.append(b)
        g.add_edges_from((a, b) for a in reached for b in said.get(a, ()) if self.me not in (a, b) and a != b)
        return g

    def _compute_routes(self) -> dict[str, str]:
        return next_hops(self._graph(), self.me)

    def _graph(self) -> nx.Graph:
        """The link-state graph of the current version, built once per change (read-only)."""
        if self._graph_cache[0] != self._graph_version:
            self._graph_cache = (self._graph_version, self._build_graph())
        return self._graph_cache[1]


def next_hops(graph: nx.Graph, source: str) -> dict[str, str]:
    """Shortest-path next hop from ``source`` to every reachable node, ties to the smallest name.

    The set of first hops of the shortest paths to ``d`` is the union of those to the
    shortest-path predecessors of ``d``, so the smallest one is inherited breadth-first.
    """
    if source not in graph:
        return {}
    pred, dist = nx.predecessor(graph, source, return_seen=True)
    hop: dict[str, str] = {}
    for node in sorted(dist, key=lambda n: (dist[n], n)):
        if node == source:
            continue
        hop[node] = node if dist[node] == 1 else min(hop[p] for p in pred[node])
    return hop


def select_mprs(me: str, sym: frozenset[str] | set[str], two_hop_via: Mapping[str, frozenset[str]]) -> frozenset[str]:
    """RFC 3626 §8.3.1 greedy MPR heuristic, deterministic (ties by degree, then name)."""
    cover = {n: set(two_hop_via.get(n, ())) - set(sym) - {me} for n in sym}
    uncovered: set[str] = set().union(*cover.values()) if cover else set()
    degree = {n: len(c) for n, c in cover.items()}
    mprs: set[str] = set()
    for x in sorted(uncovered):  # nodes reachable through one neighbour only
        providers = [n for n in cover if x in cover[n]]
        if len(providers) == 1:
            mprs.add(providers[0])
    for n in mprs:
        uncovered -= cover[n]
    while uncovered:
        best = max((n for n in sorted(cover) if n not in mprs),
                   key=lambda n: (len(cover[n] & uncovered), degree[n], _neg(n)))
        mprs.add(best)
        uncovered -= cover[best]
    return frozenset(mprs)


def _neg(name: str) -> tuple[int, ...]:
    """Sort key that makes ``max`` prefer the smallest name."""
    return tuple(-ord(c) for c in name) + (1,)
