"""The node runtime: one process per radio node (home, relay or UAV).

It owns the node's timeline, radio, OLSR-style routing, routed network layer and the
services that run over it (:mod:`testbed.emu.node.services`). The harness drives it only
through the control channel (:data:`testbed.emu.protocol.ToNode`); everything
mission-related travels over the emulated air. Every periodic task is an event on the
node's timeline, in emulated seconds.

The node API the services use: :meth:`Node.send` (routed, by name), :meth:`Node.routes`,
:meth:`Node.hops`, :meth:`Node.neighbours`, :meth:`Node.now`, :attr:`Node.pos`,
:attr:`Node.step`, :meth:`Node.emit` (log), :attr:`Node.timeline` (timers).
"""

from __future__ import annotations

import logging
import os
import sys
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

from testbed import constants
from testbed.emu import confine, protocol
from testbed.emu.control import AsyncControl, ControlClosed
from testbed.emu.eventlog import EventLog
from testbed.emu.node.radio import Radio, RealtimePump
from testbed.emu.timeline import Timeline
from testbed.emu.wallclock import WallClock
from testbed.model import topology
from testbed.net import frames, origin, transfer
from testbed.net.middleware import Scheduler
from testbed.net.packets import DEFAULT_TTL, Packet, PacketError, Proto, TrafficClass, context, decode
from testbed.net.routing import OlsrState

logger = logging.getLogger(__name__)

Handler = Callable[[str, Packet], None]
TC_CONTEXT = b"T"  # what a TC's seal binds besides its payload: that it is a TC
PACKET_MAX_AGE_S = 30.0  # emulated seconds a packet may take, queues and all (at least)
TC_WINDOW = 64  # an origin's TCs that may overtake one another on the way (other paths)


@dataclass(frozen=True)
class NodeConfig:
    """What the harness tells a node in its first control message."""

    name: str
    ids: dict[str, int]
    key: bytes
    broker: tuple[str, int]
    bind: tuple[str, int]
    run_dir: Path
    isolation: str
    mode: str
    strategy: str
    agents: bool  # False: UAVs are moved along given paths, no reasoning
    replanning: str = constants.DEFAULT_REPLANNING  # isolated | share | joint (constants.REPLANNING)
    seal_seed: bytes = b""  # this node's Ed25519 seed (empty: a fresh one nobody can verify)
    public_keys: dict[str, bytes] = field(default_factory=dict)
    uid: int | None = None
    attack: dict[str, Any] | None = None
    start_t: float = 0.0  # a restarted node starts its timeline here (emulated seconds) ...
    start_step: int = 0  # ... at the start of this step
    boot: int = 0  # how many times this node was started before (0: first start)

    @classmethod
    def from_message(cls, msg: protocol.NodeConfig) -> "NodeConfig":
        return cls(
            name=msg.name,
            ids=dict(msg.ids),
            key=bytes.fromhex(msg.key),
            broker=(msg.broker[0], int(msg.broker[1])),
            bind=(msg.bind[0], int(msg.bind[1])),
            run_dir=Path(msg.run_dir),
            isolation=msg.isolation,
            mode=msg.mode,
            strategy=msg.strategy,
            agents=msg.agents,
            replanning=msg.replanning,
            seal_seed=bytes.fromhex(msg.seal_seed),
            public_keys={n: bytes.fromhex(k) for n, k in msg.public_keys.items()},
            uid=msg.uid,
            attack=msg.attack,
            start_t=msg.start_t,
            start_step=msg.start_step,
            boot=msg.boot,
        )


class Node:
    def __init__(self, config: NodeConfig, control: AsyncControl, topo: topology.Topology | None = None,
                 confinement: dict[str, bool] | None = None) -> None:
        from testbed.emu.node.services import Services  # the services import this module

        self.config, self.control = config, control
        self.confinement = dict(confinement or {})
        self.isolation: dict[str, Any] = {}
        self.name = config.name
        self.topo = topo if topo is not None else topology.load(config.run_dir / "topology.yaml")
        self.ids = config.ids
        self.names = {v: k for k, v in config.ids.items()}
        self.id = self.ids[self.name]
        self.role = (
            "home" if self.name == self.topo.home.name else "uav" if self.name in self.topo.uav_names else "relay"
        )
        self.timeline = Timeline(config.start_t)
        self.clock = WallClock(self.topo.clock.time_scale, config.start_t) if config.mode == "realtime" else None
        self.pump = RealtimePump(self.timeline, self.clock) if self.clock is not None else None
        self.step = config.start_step
        self._placed = False  # no position logged yet (a restarted node logs its first one)
        self._hello_at: float | None = None  # the emulated instant of the last HELLO sent
        self.up = True
        self.pos: tuple[int, int] = self.topo.fixed_positions.get(self.name) or self.topo.uav_starts[self.name]
        self.log = EventLog(config.run_dir / "nodes" / f"{self.name}.jsonl", self.name)
        self.scheduler = self._new_scheduler()
        self.radio = Radio(self.id, config.key, config.broker, self.timeline, self.scheduler, self._on_frame, self.pump,
                           step_seconds=self.topo.clock.step_seconds)
        self.routing = self._new_routing()
        self.counters: Counter[str] = Counter()
        self.sealer = self._new_sealer()
        r = self.topo.routing
        # Counters per stream always; emulated times too where every clock reads the same
        # (lockstep), not in realtime, where each node's is set at its step's start and
        # freezes at its end. A TC older than its hold time says nothing current; a packet
        # may wait in the queue of every hop.
        lockstep = config.mode == "lockstep"
        queue_s = 8.0 * self.topo.radio.queue_kb / self.topo.radio.bandwidth_kbps
        self.tc_hold_s = r.hold_factor * r.tc_interval
        self.tc_freshness = origin.Freshness(self.tc_hold_s if lockstep else None, window=TC_WINDOW)
        self.packet_freshness = origin.Freshness(max(PACKET_MAX_AGE_S, 8 * queue_s) if lockstep else None)
        self.handlers: dict[Proto, Handler] = {}
        self.services = Services(self)
        self.attacker: Any = None
        if config.attack is not None:  # scripts/attack.py: this node's process is compromised
            from testbed.emu.node.attacker import Attacker

            self.attacker = Attacker(self, config.attack)  # one more service: it starts with the others
        self.control_handlers: dict[type, Callable[[Any], Any]] = {
            protocol.NodeState: self._state,
            protocol.Run: self._run,
            protocol.Brief: self._brief,
            protocol.MakePlan: self._make_plan,
            protocol.Observe: self._observe,
            protocol.GetReport: self._report,
            protocol.Stop: lambda msg: protocol.Stopped(),
        }

    def _new_scheduler(self) -> Scheduler:
        radio = self.topo.radio
        return Scheduler(radio.bandwidth_kbps, int(radio.queue_kb * 1000), self.topo.middleware.mission_aware)

    def _drop_queue(self) -> None:
        """A failed radio loses what it had queued; its counters carry on."""
        fresh = self._new_scheduler()
        fresh.stats = self.scheduler.stats
        fresh.mission_window = self.scheduler.mission_window
        self.scheduler = self.radio.scheduler = fresh
        self.radio.reschedule()

    def _new_sealer(self) -> origin.Sealer:
        keys = {self.ids[n]: k for n, k in self.config.public_keys.items() if n in self.ids}
        seed = self.config.seal_seed or origin.new_keypair()[0]
        # A restarted node has forgotten its counters: it numbers its messages above every
        # one it sealed before (a boot count in the high bits, as a node that keeps only that
        # much in non-volatile memory would), so that receivers do not take them for replays.
        return origin.Sealer(self.id, seed, keys, first_counter=self.config.boot << origin.BOOT_SHIFT)

    def _new_routing(self) -> OlsrState:
        r = self.topo.routing
        return OlsrState(self.name, r.hello_interval, r.tc_interval, r.hold_factor, ids=self.ids,
                         boot=self.config.boot)

    # -- the node API ------------------------------------------------------------------
    def now(self) -> float:
        return self.timeline.now

    def emit(self, event: str, **fields: Any) -> None:
        self.log.emit(event, t=self.timeline.now, step=self.step, **fields)

    def routes(self) -> dict[str, str]:
        """Destination -> next hop, from this node's own link-state table."""
        return self.routing.routes(self.timeline.now) if self.up else {}

    def hops(self) -> dict[str, int]:
        """Destination -> number of hops on this node's route (itself excluded)."""
        return self.routing.hop_counts(self.timeline.now) if self.up else {}

    def neighbours(self) -> set[str]:
        return set(self.routing.neighbours(self.timeline.now)) if self.up else set()

    def reachable(self) -> frozenset[str]:
        return frozenset(self.routes())

    def on(self, proto: Proto, handler: Handler) -> None:
        self.handlers[proto] = handler

    def send(self, dst: str, proto: Proto, body: bytes, tclass: TrafficClass, flow: str | None = None) -> bool:
        """Send a packet to ``dst`` over the routed network; False if there is no route or no room."""
        if not self.up:
            return False
        nxt = self.routes().get(dst)
        if nxt is None:
            self.counters["no_route"] += 1
            return False
        dst_id = self.ids[dst]
        sealed = self.sealer.seal_to(dst_id, context(self.id, dst_id, tclass, proto), body, dst_id, self.timeline.now)
        packet = Packet(self.id, dst_id, DEFAULT_TTL, tclass, proto, sealed)
        return self.radio.send(frames.Kind.DATA, self.ids[nxt], packet.encode(), tclass, flow=flow,
                               what=_traffic(proto, body))

    def seal_tc(self, payload: bytes) -> bytes:
        """A TC payload of this node's, sealed for every node it floods to."""
        return self.sealer.seal(TC_CONTEXT, payload, "tc", self.timeline.now)

    # -- frames from the air -------------------------------------------------------------
    def _on_frame(self, frame: frames.Frame) -> None:
        if not self.up:
            return
        src = self.names.get(frame.src)
        if src is None:
            self.counters["unknown_src"] += 1
            return
        now = self.timeline.now
        if frame.kind == frames.Kind.HELLO:
            try:
                self.routing.on_hello(src, frame.payload, now)
            except ValueError:
                self.counters["bad_hello"] += 1
        elif frame.kind == frames.Kind.TC:
            try:
                forward = self.routing.on_tc(src, self._open_tc(frame.payload, now), now)
            except origin.AuthError:
                return  # counted by the sealer
            except ValueError:
                self.counters["bad_tc"] += 1
                return
            if forward:  # sealed by its originator: passed on as it came
                self.radio.send(frames.Kind.TC, frames.BROADCAST, frame.payload, TrafficClass.CONTROL,
                                what="tc_relayed")
        elif frame.kind == frames.Kind.DATA:
            if frame.dst != self.id:  # every hop addresses its next one: a broadcast packet would multiply
                self.counters["data_not_addressed"] += 1
                return
            self._on_packet(frame)

    def _open_tc(self, payload: bytes, now: float) -> bytes:
        """The TC inside a sealed payload, if its originator sealed it (AuthError if not).

        Copies of one flood are verified once (see origin.Sealer.verify); a copy heard within
        the TC hold time of the first is the routing's duplicate to suppress (or to take, if
        the first came from a neighbour it does not listen to). Any other TC must be fresh: a
        counter of its originator's not seen before, and (lockstep) younger than the hold time."""
        body = payload[: len(payload) - origin.OVERHEAD] if len(payload) >= origin.OVERHEAD else b""
        origin_id = self.ids.get(self.routing.codec.tc_origin(body), -1)  # ValueError: malformed
        opened = self.sealer.verify("tc", TC_CONTEXT, origin_id, payload, flood=True)
        try:
            self.tc_freshness.admit_copy(origin_id, opened.counter, opened.t, now, self.tc_hold_s)
        except origin.AuthError as err:
            self.sealer.rejected[("tc", err.reason)] += 1
            raise
        self.sealer.accepted["tc"] += 1
        return opened.body

    def _on_packet(self, frame: frames.Frame) -> None:
        try:
            packet = decode(frame.payload)
        except PacketError:
            self.counters["bad_packet"] += 1
            return
        if packet.dst == self.id:
            # Only the destination acts on a packet, so only it checks the origin's seal.
            kind = packet.proto.name.lower()
            ctx = context(packet.origin, packet.dst, packet.tclass, packet.proto)
            try:
                opened = self.sealer.open_from(kind, ctx, packet.origin, packet.body, self.packet_freshness,
                                               packet.origin, self.timeline.now)
            except origin.AuthError:
                return  # counted by the sealer
            handler = self.handlers.get(packet.proto)
            name = self.names.get(packet.origin)
            if handler is not None and name is not None:
                handler(name, replace(packet, body=opened.body))
            return
        if packet.ttl <= 1 or packet.dst not in self.names:
            self.counters["ttl_expired"] += 1
            return
        nxt = self.routes().get(self.names[packet.dst])
        if nxt is None:
            self.counters["forward_no_route"] += 1
            return
        self.counters["forwarded"] += 1
        self.radio.send(frames.Kind.DATA, self.ids[nxt], packet.hop().encode(), packet.tclass,
                        what=_traffic(packet.proto, packet.body, relayed=True))

    # -- periodic work -------------------------------------------------------------------
    def _send_hello(self) -> None:
        self._hello_at = now = self.timeline.now
        self.counters["hello_sent"] += 1
        payload = self.routing.make_hello(now, self.pos)
        self.radio.send(frames.Kind.HELLO, frames.BROADCAST, payload, TrafficClass.CONTROL, what="hello")

    def _hello_tick(self) -> None:
        # A UAV that moved sent its HELLO as the step began (_set_state); when that instant
        # is also on the HELLO grid, a second one would say the same thing again.
        if self.up and self._hello_at != self.timeline.now:
            self._send_hello()

    def _tc_tick(self) -> None:
        if self.up:
            now, h = self.timeline.now, self.topo.routing.hello_interval
            if abs(now - round(now / h) * h) < 1e-6:
                # The HELLO due at this very instant goes first: it carries our MPR set,
                # which decides who relays this TC, and a neighbour that heard of its new
                # selection only after the TC would leave the TC for the next round.
                self._hello_tick()
            payload = self.routing.make_tc(now)
            if payload is not None:
                self.radio.send(frames.Kind.TC, frames.BROADCAST, self.seal_tc(payload), TrafficClass.CONTROL,
                                what="tc")

    def _watch_tick(self) -> None:
        """Log link, MPR and route changes; a changed neighbourhood triggers a TC at once.

        Triggered TCs (as OLSR allows) spread a UAV's new links in one flood instead of up to
        one ``tc_interval`` later, so routes converge early in each data phase.
        """
        if self.up:
            changes = self.routing.pop_changes(self.timeline.now)
            for change in changes:
                self.log.emit(change.event, t=change.t, step=self.step, **change.fields)
            if any(c.event in ("link_up", "link_down") for c in changes):
                self._tc_tick()

    def _start_timers(self) -> None:
        r, tl = self.topo.routing, self.timeline
        # Every periodic task of every node falls on the instants of the HELLO grid (TC on
        # every other one): a lockstep window costs a wake-up of each node with something due
        # in it, so timers that coincide cost one window where timers apart would cost several.
        tl.every(r.hello_interval, self._hello_tick, first=0.0)
        tl.every(r.tc_interval, self._tc_tick, first=r.tc_interval / 2)  # desynchronised from HELLO
        tl.every(r.hello_interval, self._watch_tick, first=0.0)  # right after the HELLO
        self.services.start()

    # -- control channel -----------------------------------------------------------------
    async def serve(self) -> None:
        addr = await self.radio.open(self.config.bind)
        self.isolation = self._confine()
        self.emit("start", role=self.role, **({"boot": self.config.boot} if self.config.boot else {}))
        await self.control.send(protocol.Ready((addr[0], addr[1]), self.isolation))
        self._start_timers()
        dec = protocol.decoder(protocol.ToNode)
        try:
            while True:
                try:
                    msg = await self.control.recv(dec)
                except protocol.ProtocolViolation as err:
                    await self.control.send(protocol.Error(f"{self.name}: unreadable control message: {err}"))
                    continue
                handler = self.control_handlers.get(type(msg))
                if handler is None:
                    reply = protocol.Error(f"{self.name}: unexpected control message {type(msg).__name__}")
                else:
                    try:
                        reply = handler(msg)
                        if hasattr(reply, "__await__"):
                            reply = await reply
                    except (ValueError, RuntimeError) as err:  # a message this node cannot carry out
                        reply = protocol.Error(f"{self.name}: {type(msg).__name__}: {err}")
                if self.pump is not None:
                    self.pump.pump()
                if reply is not None:
                    await self.control.send(reply)
                if isinstance(msg, protocol.Stop):
                    break
        except ControlClosed:
            pass
        finally:
            self.emit("stop")
            self.radio.close()
            self.log.close()

    def _confine(self) -> dict[str, Any]:
        """Sockets and log open: give up root (``testbed.emu.confine``). The node keeps write
        access to exactly its own files: its log and stderr, opened already, and its images
        directory, which becomes its user's."""
        images = self.config.run_dir / "images" / self.name
        images.mkdir(parents=True, exist_ok=True)
        covered: list[str] = []
        if confine.privileged() and self.config.uid is not None and self.confinement.get("mount_namespace"):
            os.chown(images, self.config.uid, self.config.uid)
            # What it reads from now on (modules imported late, the ASP files) and writes.
            covered = confine.expose([*sys.path, sys.prefix, sys.base_prefix, str(images)])
            confine.drop_privileges(self.config.uid)
        else:
            confine.restrict_unprivileged()
        return {**confine.status(self.config.isolation == "netns", self.confinement.get("pid_namespace", False),
                                 self.confinement.get("mount_namespace", False)), "covered": covered}

    def _at(self, t: float | None) -> None:
        """The harness says what time it is (a step's start or end): nothing is left before it."""
        if t is not None and self.clock is None:
            self.timeline.advance(t)

    def _state(self, msg: protocol.NodeState) -> protocol.Message | None:
        self._at(msg.t)
        self._set_state(msg.step, msg.pos, msg.up)
        self.services.on_step(self.step)
        return protocol.Stated(self.step) if msg.ack else None

    def _run(self, msg: protocol.Run) -> None:
        if self.clock is None:
            raise ValueError("run: a lockstep node's time is the broker's to grant")
        self.clock.run(msg.t0, msg.t1)

    def _brief(self, msg: protocol.Brief) -> protocol.Message:
        if msg.step:  # a restarted UAV: the harness says when and where it is
            self.step = msg.step
        if msg.pos is not None:
            self.pos = (int(msg.pos[0]), int(msg.pos[1]))
        self.services.brief(msg.plan, msg.step)
        return protocol.Briefed()

    async def _make_plan(self, msg: protocol.MakePlan) -> protocol.Message:
        return await self.services.make_plan(msg.strategy)

    async def _observe(self, msg: protocol.Observe) -> protocol.Message:
        self._at(msg.t)
        return await self.services.decide(msg.step)

    def _report(self, msg: protocol.GetReport) -> protocol.Message:
        self._at(msg.t)
        report: dict[str, Any] = {
            "node": self.name,
            "step": self.step,
            "routes": self.routes(),
            "radio": dict(self.radio.counters),
            "node_counters": dict(self.counters),
            "origin_auth": self.sealer.figures(),
            "isolation": self.isolation,
            "scheduler": self.scheduler.stats.as_dict(),
            "airtime": {what: {"frames": f, "bytes": b} for what, (f, b) in sorted(self.radio.airtime.items())},
            "airtime_steps": {what: list(row) for what, row in sorted(self.radio.airtime_steps.items())},
        }
        report.update(self.services.report())
        return protocol.Report(report)

    def _set_state(self, step: int, pos: tuple[int, int] | None, up: bool) -> None:
        self.step = step
        if pos is not None:
            new = (int(pos[0]), int(pos[1]))
            moved = new != self.pos
            if moved or step == 0 or not self._placed:
                self.emit("position", pos=list(new))
                self._placed = True
            self.pos = new
            if moved and self.up:
                self._send_hello()  # queued now, first out when the data phase starts
        if up != self.up:
            self.emit("fault", kind="recover" if up else "fail")
            if not up:
                # A failed radio forgets its link state and its queue; stored pictures survive.
                self.routing = self._new_routing()
                self._drop_queue()
            self.up = up
            self.radio.enabled = up


def _traffic(proto: Proto, body: bytes, relayed: bool = False) -> str:
    """A packet's name in the radio's airtime figures: its protocol, for picture sharing the
    kind of transfer message (``sharing_chunk``, ``sharing_ack``, ...), and ``_relayed`` if
    we forward it. Every packet passes here: the names are made once, then looked up."""
    key = (proto, transfer.kind_name(body) if proto is Proto.SHARING else "", relayed)
    name = _TRAFFIC_NAMES.get(key)
    if name is None:
        name = _TRAFFIC_NAMES[key] = "_".join(x for x in (proto.name.lower(), key[1], "relayed" if relayed else "") if x)
    return name


_TRAFFIC_NAMES: dict[tuple[Proto, str, bool], str] = {}
