"""Store-and-forward sharing of pictures: the policy of one radio node.

Pure: no sockets, no clock; the node passes emulated time in and sends what comes out.
Every radio node (home, relays, UAVs) runs one :class:`Sharing`. It holds a store of
verified pictures (sha256 -> Picture) and, with every peer it is in contact with (the node's
routing says who is reachable, at how many hops, and each peer's distance to home):

1. exchanges INVENTORY messages (the pictures each holds): at once when contact begins or
   the store changes, in reply to a peer's first inventory (or when ours to it is stale),
   every ``inventory_interval`` seconds to a peer that holds pictures it may send us, and,
   from a node that may send a peer pictures (with a route home: only home), every
   ``inventory_retry`` seconds to that peer until it is heard from (an inventory sent to a
   peer not heard from asks for an answer). Inventories serve the nodes that have pictures
   to send, so radios that hold nothing do not keep each other up to date;
2. sends each peer the pictures it lacks (:class:`testbed.net.transfer.Sender`), at most
   ``max_active`` transfers at a time, nearest-to-home peer first (home itself first of all),
   oldest picture first (waiting up to ``inventory_wait`` seconds for the inventory of a
   peer nearer home that just came in reach, before serving farther ones, and, with no
   route to home yet, ``route_wait`` seconds after a contact begins before serving anyone:
   routes to home arrive a TC round or two after the first link, and a picture started
   towards a relay would cross that hop twice); a picture that
   a peer nearer home also holds is left to that peer to send home; with a route home, a
   node sends to home alone (a copy for anyone else would cross the radios of that route);
   a transfer whose peer is out of reach, or which a higher-priority
   one displaces, is paused and later resumes from the chunks the receiver kept;
3. receives pictures through a :class:`testbed.net.transfer.Inbox` (partial state by sha256,
   so a picture resumes from whichever peer offers it next).

Home does not forward; it records each verified picture in ``received`` and its INVENTORY
(flagged "home") is the published list of what home holds. Once a node has seen home's
inventory list a picture (or home confirmed it), it stops offering that picture to anyone.

Events for the log (names from :data:`testbed.emu.eventlog.EVENTS`) accumulate in ``events``;
drain them with :meth:`Sharing.drain_events` and write each with
``log.emit(e.event, t=e.t, step=step, **e.fields)`` (for ``picture_received`` the node adds
``received_step``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Mapping

from testbed.model.camera import Picture
from testbed.net.transfer import (
    MAX_INVENTORY,
    Ack,
    Chunk,
    Done,
    Inbox,
    Inventory,
    MessageError,
    Offer,
    Sender,
    decode,
    encode,
    pid_of,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PeerInfo:
    """What routing knows about a reachable peer."""

    hops: int
    home_hops: int | None = None  # the peer's distance to home, when known (0: it is home)


@dataclass(frozen=True)
class SharingEvent:
    event: str  # a name of testbed.emu.eventlog.EVENTS
    t: float
    fields: dict[str, Any]


@dataclass(frozen=True)
class Received:
    """Home's record of a verified picture."""

    picture: Picture
    t: float  # emulated seconds when it was verified
    peer: str  # who delivered it ("" for a picture taken here)


@dataclass
class SharingStats:
    bytes_sent: int = 0
    chunks_sent: int = 0
    chunks_retransmitted: int = 0
    offers_sent: int = 0
    inventories_sent: int = 0
    inventories_received: int = 0
    pictures_sent: int = 0  # transfers the receiver confirmed
    restarts: int = 0
    malformed: int = 0
    unexpected: int = 0  # well-formed messages nothing was waiting for
    home_claims_refused: int = 0  # inventories flagged "home" from a peer that is not home
    seconds_per_picture: list[float] = field(default_factory=list)  # sender side, confirmed transfers


class Sharing:
    """The store-and-forward state of one node. See the module docstring."""

    def __init__(
        self,
        node: str,
        *,
        home: bool = False,
        inventory_interval: float = 2.0,
        inventory_gap: float = 0.1,
        inventory_wait: float = 1.0,
        route_wait: float = 1.0,
        inventory_retry: float = 0.25,
        max_active: int = 1,
        skip_delivered: bool = True,
        log_chunks: bool = True,
        sender_options: Mapping[str, Any] | None = None,
        home_name: str | None = None,
    ) -> None:
        self.node, self.home = node, home
        # Who may speak as home (the peer names passed in are authenticated origins): None,
        # any peer whose inventory says so (the pure tests' networks, which have no seals).
        self.home_name = home_name
        self.inventory_interval, self.inventory_gap = inventory_interval, inventory_gap
        self.inventory_wait, self.inventory_retry = inventory_wait, inventory_retry
        self.route_wait = route_wait
        self.inventory_hold = 3 * inventory_interval + 1.0
        self.max_active, self.skip_delivered, self.log_chunks = max_active, skip_delivered, log_chunks
        self.sender_options = dict(sender_options or {})
        self.store: dict[str, Picture] = {}
        self.inbox = Inbox(self.store)
        self.received: dict[str, Received] = {}
        self.events: list[SharingEvent] = []
        self.stats = SharingStats()
        self._by_pid: dict[bytes, str] = {}
        self._target_of: dict[bytes, str] = {}  # pid -> target, of every picture stored or offered to us
        self._peer_has: dict[str, dict[bytes, float]] = {}  # peer -> pid -> last time known
        self._peer_known: dict[str, float] = {}  # peer -> last inventory time
        self._peer_holds: dict[str, bool] = {}  # peer -> its last inventory listed pictures
        self._homes: set[str] = set()  # peers whose inventory said "home"
        self._delivered: set[bytes] = set()  # home holds these
        self._inv_sent: dict[str, tuple[float, int]] = {}  # peer -> (time, store version)
        self._version = 0
        self._senders: dict[tuple[str, bytes], Sender] = {}
        self._paused: set[tuple[str, bytes]] = set()
        self._peers: dict[str, PeerInfo] = {}
        self._home_peers: list[str] = []  # the peers that are home (or say they are), as of the last poll
        self._held_targets: dict[str, set[str]] = {}  # peer -> targets its fresh inventory lists, this poll
        self._contact_since: dict[str, float] = {}
        self._sending_since = float("-inf")  # when the store got its first picture

    # -- inputs ----------------------------------------------------------------------
    def add_picture(self, picture: Picture, now: float) -> None:
        """A picture taken here (by this UAV's camera)."""
        if not picture.verify():
            raise ValueError("picture data does not match its sha256")
        if picture.sha256 in self.store:
            return
        self.store[picture.sha256] = picture
        self._stored(picture, "", now)

    def on_message(self, peer: str, msg: bytes, now: float) -> list[tuple[str, bytes]]:
        """A transfer message from ``peer``; returns the replies to send at once."""
        try:
            m = decode(msg)
        except MessageError as err:
            self.stats.malformed += 1
            logger.debug("%s: malformed message from %s: %s", self.node, peer, err.reason)
            return []
        if isinstance(m, Inventory):
            return self._on_inventory(peer, m, now)
        if isinstance(m, Offer | Chunk):
            replies = self.inbox.on_message(m, now)
            for ev in self.inbox.drain_events():
                if ev.kind == "stored" and ev.picture is not None:
                    self._stored(ev.picture, peer, now, seconds=ev.seconds)
                elif ev.kind == "rejected":
                    self._emit("picture_rejected", now, target=ev.offer.target, peer=peer, sha256=ev.offer.sha256)
            if isinstance(m, Offer):
                self._by_pid.setdefault(m.pid, m.sha256)
                self._target_of.setdefault(m.pid, m.target)
            return [(peer, r) for r in replies]
        if isinstance(m, Ack):
            sender = self._senders.get((peer, m.pid))
            if sender is None:
                self.stats.unexpected += 1
            else:
                sender.on_message(m, now)
            return []
        if isinstance(m, Done):
            pid = pid_of(m.sha256)
            self._peer_has.setdefault(peer, {})[pid] = now
            if peer in self._homes:
                self._delivered.add(pid)
            sender = self._senders.get((peer, pid))
            if sender is not None:
                sender.on_message(m, now)
                self._retire(peer, pid, sender, now)
            return []
        return []

    def poll(self, now: float, peers: Mapping[str, PeerInfo | tuple[int, int | None]]) -> list[tuple[str, bytes]]:
        """What to send now, as (peer, message) pairs; ``peers``: every reachable peer."""
        self._peers = {
            p: (i if isinstance(i, PeerInfo) else PeerInfo(*i)) for p, i in peers.items() if p != self.node
        }
        self._home_peers = [p for p in self._peers if self._priority(p)[0] == 0]  # once per poll, not per peer
        self._held_targets = {}  # computed once per poll, as needed
        for p in list(self._contact_since):
            if p not in self._peers:
                del self._contact_since[p]
        for p in self._peers:
            self._contact_since.setdefault(p, now)
        out: list[tuple[str, bytes]] = []
        for peer in sorted(self._peers):
            sent = self._inv_sent.get(peer)
            unknown = not self._knows(peer, now)
            if (
                sent is None
                or (now - sent[0] >= self.inventory_interval and self._may_send(peer))
                or (sent[1] != self._version and now - sent[0] >= self.inventory_gap)
                or (unknown and self._sends_to(peer) and now - sent[0] >= self.inventory_retry)  # until we hear from it
            ):
                out += [(peer, m) for m in self._inventory_messages(peer, now)]
        wanted = self._wanted(now)
        for key in list(self._senders):
            if key in wanted:
                continue
            if not self._lacks(key[0], key[1], now):
                # The peer has it now: from us (its inventory beat our DONE) or another node.
                self._retire(*key, self._senders[key], now)
            else:
                self._paused.add(key)  # out of reach or displaced: resume later
        for key in wanted:
            sender = self._senders.get(key)
            if sender is None:
                sender = self._new_sender(*key)
            elif key in self._paused:
                self._paused.discard(key)
                sender.resume(now)
            before = (sender.stats.bytes_sent, sender.stats.chunks_sent, sender.stats.chunks_retransmitted,
                      sender.stats.offers_sent)
            msgs = sender.poll(now)
            st, ss = self.stats, sender.stats
            st.bytes_sent += ss.bytes_sent - before[0]
            st.chunks_sent += ss.chunks_sent - before[1]
            st.chunks_retransmitted += ss.chunks_retransmitted - before[2]
            st.offers_sent += ss.offers_sent - before[3]
            out += [(key[0], m) for m in msgs]
        return out

    def next_wakeup(self) -> float | None:
        """The latest emulated time by which ``poll`` should run again (it should also run
        right after ``on_message``, so that freed window space is used at once)."""
        times = [t for key, s in self._senders.items() if key not in self._paused
                 if (t := s.next_wakeup()) is not None]
        for peer in self._peers:
            sent = self._inv_sent.get(peer)
            if sent is None:
                continue
            if not self._knows(peer, sent[0]) and self._sends_to(peer):
                times.append(sent[0] + self.inventory_retry)
            elif self._may_send(peer):
                times.append(sent[0] + self.inventory_interval)
        return min(times) if times else None

    # -- views -----------------------------------------------------------------------
    def inventory(self) -> list[str]:
        """The sha256 of every verified picture here, sorted."""
        return sorted(self.store)

    def has_target(self, target: str) -> bool:
        return any(p.target == target for p in self.store.values())

    def drain_events(self) -> list[SharingEvent]:
        events, self.events = self.events, []
        return events

    def figures(self) -> dict[str, Any]:
        """Transfer figures for reports (results.json)."""
        st, ib = self.stats, self.inbox.stats
        secs = st.seconds_per_picture
        return {
            "bytes_sent": st.bytes_sent,
            "chunks_sent": st.chunks_sent,
            "chunks_retransmitted": st.chunks_retransmitted,
            "pictures_sent": st.pictures_sent,
            "restarts": st.restarts,
            "seconds_per_picture": (sum(secs) / len(secs)) if secs else None,
            "bytes_received": ib.bytes_received,
            "chunks_received": ib.chunks_received,
            "chunks_duplicate": ib.chunks_duplicate,
            "pictures_stored": ib.pictures_stored,
            "pictures_rejected": ib.pictures_rejected,
            "malformed": st.malformed,
            "home_claims_refused": st.home_claims_refused,
        }

    # -- internals -------------------------------------------------------------------
    def _emit(self, event: str, t: float, **fields: Any) -> None:
        self.events.append(SharingEvent(event, t, fields))

    def _stored(self, picture: Picture, peer: str, now: float, seconds: float | None = None) -> None:
        pid = pid_of(picture.sha256)
        self._by_pid[pid] = picture.sha256
        self._target_of[pid] = picture.target
        self._version += 1
        if len(self.store) == 1:
            # The first picture: the peers did not keep us up to date while we had nothing
            # to send (see _may_send), so their inventories are only being asked for now.
            self._sending_since = now
        if peer:
            self._peer_has.setdefault(peer, {})[pid] = now  # the sender has it, of course
            self._emit("picture_stored", now, target=picture.target, peer=peer, sha256=picture.sha256,
                       seconds=None if seconds is None else round(seconds, 4))
        if self.home:
            self._delivered.add(pid)
            if picture.sha256 not in self.received:
                self.received[picture.sha256] = Received(picture, now, peer)
                self._emit("picture_received", now, target=picture.target, sha256=picture.sha256,
                           taken_step=picture.taken_step, taken_by=picture.taken_by, peer=peer)

    def _on_inventory(self, peer: str, inv: Inventory, now: float) -> list[tuple[str, bytes]]:
        self.stats.inventories_received += 1
        first = not self._knows(peer, now)
        has = self._peer_has.setdefault(peer, {})
        for pid in inv.pids:
            has[pid] = now
        self._peer_known[peer] = now
        self._peer_holds[peer] = bool(inv.pids)
        if inv.home and self.home_name is not None and peer != self.home_name:
            self.stats.home_claims_refused += 1  # what a peer claiming to be home holds is not delivered
        elif inv.home:
            self._homes.add(peer)
            self._delivered.update(inv.pids)
        sent = self._inv_sent.get(peer)
        if peer in self._peers and (
            first or sent is None or now - sent[0] >= self.inventory_interval / 2
            or (inv.solicit and now - sent[0] >= self.inventory_gap)
        ):
            return [(peer, m) for m in self._inventory_messages(peer, now)]
        return []

    def _inventory_messages(self, peer: str, now: float) -> list[bytes]:
        self._inv_sent[peer] = (now, self._version)
        pids = [pid_of(s) for s in sorted(self.store)]
        parts = [pids[i : i + MAX_INVENTORY] for i in range(0, len(pids), MAX_INVENTORY)] or [[]]
        self.stats.inventories_sent += len(parts)
        solicit = not self._knows(peer, now)
        return [encode(Inventory(tuple(part), self.home, solicit)) for part in parts]

    # An inventory serves a node that has pictures to send: it says what not to send us, and
    # that we are here to send to. So the periodic refresh goes only to a peer that holds
    # pictures and may send them to us (we are home, or hold pictures it may leave to us, or
    # it has no route home and may store them with us), and an unknown peer is asked for its
    # inventory only by a node that may send it pictures; every contact still begins with
    # one, and every change of our store is told at once. All radios to all radios, over
    # every hop between, was most of a slow relay chain's airtime (Exp-4 at 64 kbit/s: 43 %
    # of r4's).
    def _sends_to(self, peer: str) -> bool:
        """We hold pictures we may send ``peer``: to home always, to others without a route home."""
        if not self.store or self.home:
            return False
        return not self._home_peers or peer in self._home_peers

    def _may_send(self, peer: str) -> bool:
        """``peer`` holds pictures (its last inventory said so; a store never shrinks) that it
        may send us."""
        if not self._peer_holds.get(peer, False):
            return False
        info = self._peers.get(peer)
        return self.home or bool(self.store) or info is None or info.home_hops is None

    def _knows(self, peer: str, now: float) -> bool:
        known = self._peer_known.get(peer)
        return known is not None and now - known <= self.inventory_hold

    def _lacks(self, peer: str, pid: bytes, now: float) -> bool:
        t = self._peer_has.get(peer, {}).get(pid)
        return t is None or now - t > self.inventory_hold

    def _priority(self, peer: str) -> tuple[float, int, str]:
        info = self._peers[peer]
        home_hops = 0 if peer in self._homes else info.home_hops
        return (float("inf") if home_hops is None else home_hops, info.hops, peer)

    def _wanted(self, now: float) -> list[tuple[str, bytes]]:
        """The transfers to run now, best first (at most max_active)."""
        if self.home or not self.store:
            return []
        pictures = sorted(self.store.values(), key=lambda p: (p.taken_step, p.target, p.sha256))
        wanted: list[tuple[str, bytes]] = []
        home_peers = self._home_peers
        mine = min((self._peers[p].hops for p in home_peers), default=None)
        newest = max((self._contact_since.get(p, now) for p in self._peers), default=None)
        if (not home_peers and newest is not None and now - newest < self.route_wait
                and all(key in self._paused for key in self._senders)):
            return wanted  # a contact just began: home may be behind it (multi-hop routes come later)
        for peer in sorted(self._peers, key=self._priority):
            if mine is not None and peer not in home_peers:
                # With a route home of our own, pictures go home (ours, or a better-placed
                # holder's) and nowhere else: a copy for a teammate or a relay crosses the
                # same radios as the route home, and the capacity model counts one transfer.
                break
            if not self._knows(peer, now):
                # We do not know what it has yet. If it only just came in reach, wait a
                # little for its inventory rather than serve peers farther from home first.
                if now - max(self._contact_since.get(peer, now), self._sending_since) < self.inventory_wait:
                    return wanted
                continue
            for p in pictures:
                pid = pid_of(p.sha256)
                if self.skip_delivered and pid in self._delivered:
                    continue  # home confirmed it (or a picture of its target): not even home again
                if self._priority(peer)[0] == 0 and self._better_placed_holder(pid, now, mine):
                    continue  # a holder nearer home sends it there; do not double the load
                if self._lacks(peer, pid, now):
                    wanted.append((peer, pid))
                    if len(wanted) >= self.max_active:
                        return wanted
        return wanted

    def _better_placed_holder(self, pid: bytes, now: float, mine: int | None) -> bool:
        """Another reachable peer holds this picture, or one of its target (two UAVs over a
        target each take their own, and home needs one), and is nearer home than we are
        (ties: the smaller name), so it, not we, should send it home."""
        if mine is None:
            return False
        target = self._target_of.get(pid)
        for other, info in self._peers.items():
            if info.home_hops is None or info.home_hops == 0 or (info.home_hops, other) >= (mine, self.node):
                continue
            if not self._lacks(other, pid, now) or (target is not None and self._holds_target(other, target, now)):
                return True
        return False

    def _holds_target(self, peer: str, target: str, now: float) -> bool:
        """``peer``'s last inventory (still fresh) lists a picture we know to be of ``target``."""
        held = self._held_targets.get(peer)
        if held is None:
            held = self._held_targets[peer] = {self._target_of[q] for q, t in self._peer_has.get(peer, {}).items()
                                               if q in self._target_of and now - t <= self.inventory_hold}
        return target in held

    def _new_sender(self, peer: str, pid: bytes) -> Sender:
        picture = self.store[self._by_pid[pid]]

        def on_chunk(index: int, retransmit: bool, now: float, _peer: str = peer, _target: str = picture.target) -> None:
            if self.log_chunks:
                self._emit("chunk_sent", now, target=_target, peer=_peer, chunk=index, retransmit=retransmit)

        sender = Sender(picture, on_chunk=on_chunk, **self.sender_options)
        self._senders[(peer, pid)] = sender
        return sender

    def _retire(self, peer: str, pid: bytes, sender: Sender, now: float) -> None:
        self.stats.restarts += sender.stats.restarts
        if sender.done or sender.acked_chunks == sender.n_chunks:
            self.stats.pictures_sent += 1
            if sender.stats.started_at is not None:
                finished = sender.stats.finished_at if sender.stats.finished_at is not None else now
                self.stats.seconds_per_picture.append(finished - sender.stats.started_at)
        del self._senders[(peer, pid)]
        self._paused.discard((peer, pid))
