"""Pictures on a node: the camera (UAVs), store-and-forward sharing, home's received record.

Drives the pure :class:`testbed.net.sharing.Sharing` state machine with the node's emulated
time and routing view: who is reachable, at how many hops, and how far each peer is from
home (from this node's own link-state graph). Home writes every verified picture to
``images/<home>/<target>.png`` and records the step it arrived in (``received_step``). A UAV
keeps its pictures on its storage too (``images/<uav>/``, with ``index.json``: who took each
one and when), so that after a restart of its process it still holds them.
"""

from __future__ import annotations

import json
import logging
from typing import TYPE_CHECKING, Any

from testbed import files
from testbed.emu.node.service import Service
from testbed.model import world
from testbed.model.camera import make_picture, take_picture
from testbed.net.packets import Packet, Proto, TrafficClass
from testbed.net.sharing import PeerInfo, Sharing

if TYPE_CHECKING:
    from testbed.emu.node.runtime import Node

logger = logging.getLogger(__name__)

# Emulated seconds between polls of the sharing state machine when nothing arrives (on the
# default HELLO grid, see the node's timers); an arriving message (an ACK, above all) polls
# it at once, so transfers are ACK-clocked.
POLL_INTERVAL_S = 0.2
PEERS_TTL_S = 0.1  # the routing view handed to it is recomputed at most this often
INDEX = "index.json"  # a UAV's storage: target -> {taken_step, taken_by, sha256}


class SharingService(Service):
    def __init__(self, node: "Node") -> None:
        self.node = node
        self.home = node.topo.home.name
        self.sharing = Sharing(node.name, home=node.role == "home", log_chunks=False, home_name=self.home)
        self.received: dict[str, dict[str, Any]] = {}  # home: target -> record
        self.taken: dict[str, dict[str, Any]] = {}  # UAV: target -> {taken_step, taken_by}
        self.images = node.config.run_dir / "images" / node.name
        self.mission_steps: set[int] = set()
        self._index: dict[str, dict[str, Any]] = {}  # a UAV's stored pictures (see INDEX)
        self._peers_cache: tuple[float, dict[str, PeerInfo]] | None = None
        node.on(Proto.SHARING, self._on_message)

    # -- inputs ------------------------------------------------------------------------
    def on_step(self, step: int) -> None:
        """At the start of each step: take pictures at targets; open the mission window."""
        node = self.node
        if node.role == "uav":
            for target, pos in sorted(node.topo.target_positions.items()):
                if tuple(pos) == tuple(node.pos) and target not in self.taken and not self.sharing.has_target(target):
                    pic = take_picture(target, step, node.name, node.topo.images.size_kb, node.topo.seed)
                    self.sharing.add_picture(pic, node.now())
                    self.taken[target] = {"taken_step": step, "taken_by": node.name}
                    self._keep(pic)
                    node.emit("picture_taken", target=target, sha256=pic.sha256, bytes=pic.size)
                    if node.up:  # offer it at once (queued now, sent when the data phase runs)
                        self._send(self.sharing.poll(node.now(), self._peers()))
        self._set_window(step in self.mission_steps)
        self._drain_events()

    def on_plan(self, plan: dict[str, Any]) -> None:
        paths = plan.get("paths") or {}
        try:
            self.mission_steps = world.transfer_steps(self.node.topo, paths, self.node.name, linger=1)
        except (KeyError, TypeError, ValueError) as err:
            logger.warning("cannot derive mission transfer steps from the plan: %s", err)
            return
        self.node.emit("mission_window", steps=sorted(self.mission_steps))
        # The plan usually arrives during a step: apply it now, not from the next step on.
        self._set_window(self.node.step in self.mission_steps)

    def _set_window(self, active: bool) -> None:
        if active != self.node.scheduler.mission_window:
            self.node.scheduler.set_mission_window(active)
            self.node.radio.reschedule()  # background may now leave earlier (or later)

    def _on_message(self, origin: str, packet: Packet) -> None:
        now = self.node.now()
        self._send(self.sharing.on_message(origin, packet.body, now))
        self._send(self.sharing.poll(now, self._peers()))
        self._drain_events()

    # -- the floor ---------------------------------------------------------------------
    def start(self) -> None:
        if self.node.config.boot and self.node.role == "uav":
            self._restore()
        self.node.timeline.every(POLL_INTERVAL_S, self._poll, first=0.0)

    def _keep(self, pic: Any) -> None:
        """A picture on this node's storage (a UAV's also in its index, to survive a restart)."""
        files.write_bytes(self.images / f"{pic.target}.png", pic.data)
        if self.node.role == "uav":
            self._index[pic.target] = {"taken_step": pic.taken_step, "taken_by": pic.taken_by, "sha256": pic.sha256}
            files.write_json(self.images / INDEX, self._index)

    def _restore(self) -> None:
        """A restarted UAV: the pictures its storage holds (each checked against its SHA-256)."""
        try:
            index = json.loads((self.images / INDEX).read_text())
        except FileNotFoundError:
            index = {}
        except (OSError, ValueError) as err:
            self.node.emit("error", message=f"picture storage unreadable: {err}")
            index = {}
        if not isinstance(index, dict):
            self.node.emit("error", message=f"picture storage: {INDEX} is not a mapping")
            index = {}
        for target, meta in sorted(index.items()):
            try:
                pic = make_picture(target, int(meta["taken_step"]), str(meta["taken_by"]),
                                   (self.images / f"{target}.png").read_bytes())
            except (OSError, KeyError, TypeError, ValueError, AttributeError) as err:
                self.node.emit("error", message=f"stored picture {target} unreadable: {err}")
                continue
            if pic.sha256 != meta.get("sha256"):
                self.node.emit("error", message=f"stored picture {target} does not match its SHA-256")
                continue
            self.sharing.add_picture(pic, self.node.now())
            self._index[target] = meta
            if pic.taken_by == self.node.name:
                self.taken[target] = {"taken_step": pic.taken_step, "taken_by": pic.taken_by}
        self.sharing.drain_events()  # nothing new happened: they were here before the restart

    def restored(self) -> list[str]:
        return sorted(self._index) if self.node.config.boot else []

    def _poll(self) -> None:
        if self.node.up:
            self._send(self.sharing.poll(self.node.now(), self._peers()))
            self._drain_events()

    def _peers(self) -> dict[str, PeerInfo]:
        now = self.node.now()
        if self._peers_cache is None or not (self._peers_cache[0] <= now < self._peers_cache[0] + PEERS_TTL_S):
            self._peers_cache = (now, self._compute_peers(now))
        return self._peers_cache[1]

    def _compute_peers(self, now: float) -> dict[str, PeerInfo]:
        node = self.node
        hops = node.hops()
        if not hops:
            return {}
        home_hops = node.routing.distances_from(self.home, now) if self.home in hops else {}
        return {peer: PeerInfo(h, home_hops.get(peer)) for peer, h in hops.items()}

    def _send(self, messages: list[tuple[str, bytes]]) -> None:
        for peer, body in messages:
            self.node.send(peer, Proto.SHARING, body, TrafficClass.MISSION)

    def _drain_events(self) -> None:
        node = self.node
        for ev in self.sharing.drain_events():
            fields = dict(ev.fields)
            if ev.event == "picture_stored":
                self._stored(fields)
            if ev.event == "picture_received":
                fields["received_step"] = node.step
            node.log.emit(ev.event, t=ev.t, step=node.step, **fields)

    def _stored(self, fields: dict[str, Any]) -> None:
        node = self.node
        pic = self.sharing.store.get(fields.get("sha256", ""))
        if pic is None:
            return
        self._keep(pic)
        if node.role == "home" and pic.target not in self.received:
            self.received[pic.target] = {
                "received_step": node.step,
                "taken_step": pic.taken_step,
                "taken_by": pic.taken_by,
                "sha256": pic.sha256,
                "file": f"images/{node.name}/{pic.target}.png",
                "peer": fields.get("peer"),
            }

    # -- views -------------------------------------------------------------------------
    def targets(self) -> set[str]:
        return {p.target for p in self.sharing.store.values()}

    def report(self) -> dict[str, Any]:
        out: dict[str, Any] = {"transfer": self.sharing.figures(), "pictures": sorted(self.targets())}
        if self.node.role == "home":
            out["received"] = self.received
        if self.taken:
            out["taken"] = self.taken
        return out
