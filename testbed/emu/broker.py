"""The air: one asyncio process with one UDP socket that carries every radio's frames.

Run as ``python -m testbed.emu.broker --control-fd N`` (the harness passes one end of a
socketpair; see :mod:`testbed.emu.control`). It does no routing: it models the shared medium.

Control ops (``docs/architecture.md``); only ``config``, ``register``, ``stats`` and ``sync``
are answered (``sync``: once the current data phase has run to its end, the lockstep barrier):

* ``config``: ``radios`` ``{name: {id, key (hex), addr | null}}``, the radio parameters
  (``range``, ``bandwidth_kbps``, ``delay_ms``, ``loss``, ``loss_edge``, ``queue_kb``, either
  at top level or inside ``radio``), ``seed``, ``time_scale``, ``bind`` ``[host, port]``
  (default ``["127.0.0.1", 0]``), optional ``log`` (a JSON-lines event log). Answer
  ``{"op": "ready", "addr": [host, port]}`` with the bound address, or ``{"op": "error"}``.
* ``register``: ``{"radios": {name: [host, port]}}`` (or the names at top level). Registering
  a radio again (a restarted node) also resets its replay window. Answer ``{"op": "registered"}``.
* ``state``: ``{step, positions: {name: [x, y]}, up: {name: bool}}``; radios left out keep
  their previous value. The neighbour lists of the step are computed here, once.
* ``run``: ``{step, t0, t1}`` runs the emulated clock from t0 to t1, then it freezes.
* ``stats``: answer ``{"op": "stats", "t", "step", "radios": {name: counters}, "global": {...}}``
  (``global.kernel_dropped``: datagrams the kernel dropped at the broker's full socket).
* ``stop``: close the socket and exit.

The path of a datagram. It must parse (:func:`testbed.net.frames.peek_header`), name a
configured and registered source, carry that radio's MAC and a sequence number larger than
any accepted before from it (else: dropped and counted as ``malformed``, ``unknown_source``,
``unauthenticated`` or ``replay``). A frame from a radio that is down is dropped (``down``).
It then enters the sender's drop-tail transmit queue of ``queue_kb`` kB (kB = 1000 bytes;
the queue counts the frame being transmitted; overflow: ``queue``). The queue drains at
``bandwidth_kbps`` (kbit = 1000 bits) of whole frame bytes on the wire, in emulated time:
a frame finishes at ``max(now, previous finish) + 8 * len / (1000 * bandwidth_kbps)``.
When it finishes, with the links of the step in force *then*: a broadcast frame goes to
every up radio in range, a unicast frame only to its ``dst`` if that radio is a neighbour
(else ``out_of_range``); each copy is lost with the link's probability
(:func:`testbed.model.links.link_loss`, drawn from ``random.Random(seed)``; ``loss``) and is
sent ``delay_ms`` (emulated) later, byte for byte, to the receiver's registered address
(a receiver that is down or unregistered by then: ``down``). While the clock is frozen
nothing finishes and nothing is delivered.

Counters per radio: ``sent_frames/bytes`` (authenticated frames the radio handed to the
air), ``tx_frames/bytes`` (finished transmission), ``forwarded_frames/bytes`` (copies of its
frames delivered to others), ``delivered_frames/bytes`` (frames it received), ``queue_bytes``
(current backlog) and ``dropped`` by cause (:data:`CAUSES`). Drops of a frame are counted
on its sender (``loss``: once per lost copy); ``malformed`` datagrams on the radio whose
registered address sent them, and ``unauthenticated`` / ``replay`` on the claimed sender.
``global`` counts every datagram and each rejection reason, whoever sent it.

Cost per frame is O(1) plus O(neighbours) for a broadcast: the neighbour lists are built
once per ``state``. Due events are carried out by a single wall-clock timer (only ever
brought forward) and after each batch of datagrams read from the socket, so in wall time a
delivery may leave up to one batch's processing late; its emulated time, and thus every
rate, is unaffected.
"""

from __future__ import annotations

import argparse
import asyncio
import heapq
import hmac
import os
import random
import socket
import struct
import sys
from collections import Counter, deque
from dataclasses import dataclass
from hashlib import blake2b as _blake2b
from typing import Any, Callable, Mapping, Sequence

from testbed.emu import udp
from testbed.emu.control import AsyncControl, ControlClosed
from testbed.emu.wallclock import EmuClock
from testbed.model.links import LinkParams, link_graph
from testbed.net import frames

CAUSES = ("queue", "loss", "out_of_range", "down", "malformed", "unauthenticated", "replay", "unknown_source")
RECV_BATCH = 512  # datagrams read per readiness callback
_BCAST = frames.BROADCAST
_MIN, _MAX, _MAC = frames.MIN_FRAME, frames.MAX_FRAME, frames.MAC_LEN
_unpack = struct.Struct(">BBBHHIH").unpack_from
_KINDS = frozenset(int(k) for k in frames.Kind)
_compare, _push = hmac.compare_digest, heapq.heappush


@dataclass(frozen=True)
class AirParams:
    range: float
    bandwidth_kbps: float = 512.0
    delay_ms: float = 5.0
    loss: float = 0.0
    loss_edge: float = 0.0
    queue_kb: float = 256.0

    @classmethod
    def from_message(cls, msg: Mapping[str, Any]) -> "AirParams":
        src = msg.get("radio") if isinstance(msg.get("radio"), Mapping) else msg
        fields = ("range", "bandwidth_kbps", "delay_ms", "loss", "loss_edge", "queue_kb")
        p = cls(**{f: float(src[f]) for f in fields if src.get(f) is not None})
        if not (p.bandwidth_kbps > 0 and p.queue_kb > 0 and p.delay_ms >= 0):
            raise ValueError("bandwidth_kbps and queue_kb must be > 0, delay_ms >= 0")
        LinkParams(p.range, p.loss, p.loss_edge)  # validates range and losses
        return p


class Radio:
    __slots__ = (
        "name", "id", "key", "addr", "up", "pos", "last_seq", "busy_until", "backlog",
        "sent_frames", "sent_bytes", "tx_frames", "tx_bytes", "forwarded_frames", "forwarded_bytes",
        "delivered_frames", "delivered_bytes", "dropped", "nbrs", "nbr_loss", "receivers", "lossy", "queue",
    )  # fmt: skip

    def __init__(self, name: str, rid: int, key: bytes, addr: tuple[str, int] | None) -> None:
        self.name, self.id, self.key, self.addr = name, rid, key, addr
        self.up, self.pos = True, None
        self.last_seq = -1
        self.busy_until = 0.0  # emulated time at which the last accepted frame finishes
        self.backlog = 0  # bytes queued, the frame in transmission included
        self.queue: deque[tuple[float, int]] = deque()  # (finish time, bytes) of those frames
        self.sent_frames = self.sent_bytes = self.tx_frames = self.tx_bytes = 0
        self.forwarded_frames = self.forwarded_bytes = self.delivered_frames = self.delivered_bytes = 0
        self.dropped: Counter[str] = Counter()
        self.nbrs: list[tuple[Radio, float]] = []  # (receiver, loss) for this step
        self.nbr_loss: dict[int, tuple[Radio, float]] = {}
        self.receivers: tuple[Radio, ...] = ()  # the same radios, for loss-free broadcasts
        self.lossy = False

    def counters(self, now: float) -> dict[str, Any]:
        while self.queue and self.queue[0][0] <= now:
            self.backlog -= self.queue.popleft()[1]
        return {
            "id": self.id,
            "up": self.up,
            "sent_frames": self.sent_frames,
            "sent_bytes": self.sent_bytes,
            "tx_frames": self.tx_frames,
            "tx_bytes": self.tx_bytes,
            "forwarded_frames": self.forwarded_frames,
            "forwarded_bytes": self.forwarded_bytes,
            "delivered_frames": self.delivered_frames,
            "delivered_bytes": self.delivered_bytes,
            "queue_bytes": self.backlog,
            "neighbours": len(self.nbrs),
            "dropped": {c: self.dropped[c] for c in CAUSES},
        }


def _addr(value: Any) -> tuple[str, int] | None:
    if value is None:
        return None
    host, port = value
    return (str(host), int(port))


class Air:
    """The medium: queues, links, loss and delay. Sockets are outside: ``send(data, addr)``."""

    def __init__(
        self,
        radios: Mapping[str, Mapping[str, Any]],
        params: AirParams,
        seed: int,
        clock: EmuClock,
        send: Callable[[bytes, tuple[str, int]], None],
    ) -> None:
        self.params, self.clock, self._send = params, clock, send
        self.link = LinkParams(params.range, params.loss, params.loss_edge)
        self.rng = random.Random(seed)
        self.by_name: dict[str, Radio] = {}
        self.by_id: dict[int, Radio] = {}
        for name, spec in radios.items():
            rid = int(spec["id"])
            if not 0 <= rid < _BCAST or rid in self.by_id:
                raise ValueError(f"radio {name}: id {rid} is not a unique u16 below 0xFFFF")
            r = Radio(name, rid, bytes.fromhex(spec["key"]), _addr(spec.get("addr")))
            self.by_name[name], self.by_id[rid] = r, r
        self.by_addr: dict[tuple[str, int], Radio] = {r.addr: r for r in self.by_name.values() if r.addr}
        self.step = -1
        self.glob: Counter[str] = Counter()
        self._sec_per_byte = 8.0 / (1000.0 * params.bandwidth_kbps)
        self._queue_bytes = int(params.queue_kb * 1000)
        self._delay = params.delay_ms / 1000.0
        self.datagrams = 0
        self._heap: list[tuple[float, int, Radio, bytes, int]] = []  # transmissions, by finish time
        self._rx: deque[tuple[float, Radio, bytes, Sequence[Radio]]] = deque()  # deliveries, in time order
        self._n = 0
        self._timer: asyncio.TimerHandle | None = None
        self._timer_t = 0.0  # the emulated time the timer is for
        clock.add_listener(self._on_clock)

    # -- control -----------------------------------------------------------------------------
    def register(self, addrs: Mapping[str, Any]) -> None:
        for name, value in addrs.items():
            r = self.by_name.get(name)
            if r is None:
                raise ValueError(f"register: unknown radio {name!r}")
            if r.addr is not None:
                self.by_addr.pop(r.addr, None)
            r.addr = _addr(value)
            r.last_seq = -1  # a (re)started node counts its frames from scratch
            if r.addr is not None:
                self.by_addr[r.addr] = r

    def set_state(self, step: int, positions: Mapping[str, Any], up: Mapping[str, bool]) -> None:
        for name, pos in positions.items():
            if name in self.by_name:
                self.by_name[name].pos = (pos[0], pos[1])
        for name, value in up.items():
            if name in self.by_name:
                self.by_name[name].up = bool(value)
        self.step = step
        placed = {r.name: r.pos for r in self.by_name.values() if r.pos is not None}
        g = link_graph(placed, {n: self.by_name[n].up for n in placed}, self.link)
        for r in self.by_name.values():
            if r.name in g:
                nbrs = sorted(((self.by_name[n], g.edges[r.name, n]["loss"]) for n in g.adj[r.name]), key=lambda x: x[0].id)
            else:
                nbrs = []
            r.nbrs = nbrs
            r.nbr_loss = {rcv.id: (rcv, loss) for rcv, loss in nbrs}
            r.receivers = tuple(rcv for rcv, _ in nbrs)
            r.lossy = any(loss for _, loss in nbrs)

    def stats(self) -> dict[str, Any]:
        now = self.clock.now()
        return {
            "op": "stats",
            "t": now,
            "step": self.step,
            "radios": {name: r.counters(now) for name, r in self.by_name.items()},
            "global": {"datagrams": self.datagrams, **self.glob},
        }

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self.clock.remove_listener(self._on_clock)

    # -- the datagram path (hot: keep it flat) -----------------------------------------------
    def datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """One datagram arrived at the broker's socket."""
        self.datagrams += 1
        n = len(data)
        if n < _MIN or n > _MAX:
            self._malformed(data, addr)
            return
        magic, version, kind, src, dst, seq, length = _unpack(data)
        if magic != 0x7B or version != 1 or length != n - _MIN or kind not in _KINDS:
            self._malformed(data, addr)
            return
        r = self.by_id.get(src)
        if r is None or r.addr is None:
            self.glob["unknown_source"] += 1
            a = self.by_addr.get(addr)
            if a is not None:
                a.dropped["unknown_source"] += 1
            return
        # frames.mac, inline: one Python frame less per datagram
        if not _compare(_blake2b(data[:-_MAC], key=r.key, digest_size=_MAC).digest(), data[-_MAC:]):
            self.glob["unauthenticated"] += 1
            r.dropped["unauthenticated"] += 1
            return
        if seq <= r.last_seq:
            self.glob["replay"] += 1
            r.dropped["replay"] += 1
            return
        r.last_seq = seq
        r.sent_frames += 1
        r.sent_bytes += n
        if not r.up:
            r.dropped["down"] += 1
            return
        now = self.clock.now()
        q = r.queue
        while q and q[0][0] <= now:  # frames that have finished by now leave the queue
            r.backlog -= q.popleft()[1]
        if r.backlog + n > self._queue_bytes:
            r.dropped["queue"] += 1
            return
        r.backlog += n
        start = r.busy_until if r.busy_until > now else now
        r.busy_until = finish = start + n * self._sec_per_byte
        q.append((finish, n))
        self._n += 1
        heap = self._heap
        _push(heap, (finish, self._n, r, data, dst))
        if self._timer is None or heap[0][1] == self._n:
            self._arm()

    def poll(self) -> None:
        """Carry out whatever is due (the socket reader calls it after each batch)."""
        now = self.clock.now()
        if (self._heap and self._heap[0][0] <= now) or (self._rx and self._rx[0][0] <= now):
            self._process(now)

    def _malformed(self, data: bytes, addr: tuple[str, int]) -> None:
        self.glob["malformed"] += 1
        try:
            frames.peek_header(data)
        except frames.FrameError as err:
            self.glob[f"malformed_{err.reason}"] += 1
        a = self.by_addr.get(addr)
        if a is not None:
            a.dropped["malformed"] += 1

    # -- scheduling in emulated time ---------------------------------------------------------
    # Transmissions finish in a heap (senders interleave); deliveries come out of finished
    # transmissions in time order and all wait the same delay, so they form a FIFO.
    def _on_clock(self) -> None:
        # The clock started or froze: wall deadlines changed, so start over with the timer.
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._process(self.clock.now())

    def _fire(self) -> None:
        self._timer = None
        self._process(self.clock.now())

    def _next_event(self) -> float | None:
        t_tx = self._heap[0][0] if self._heap else None
        t_rx = self._rx[0][0] if self._rx else None
        if t_tx is None:
            return t_rx
        return t_tx if t_rx is None or t_tx <= t_rx else t_rx

    def _arm(self) -> None:
        """Keep one wall-clock timer no later than the earliest event (none while frozen).

        A timer is never postponed, only brought forward: one that fires early just finds
        nothing due and re-arms, which is cheaper than re-arming on every frame."""
        t = self._next_event()
        if t is None or (self._timer is not None and self._timer_t <= t):
            return
        when = self.clock.wall_deadline(t)
        if when is None:
            return  # frozen before t: the clock listener re-arms when it runs again
        if self._timer is not None:
            self._timer.cancel()
        self._timer = asyncio.get_running_loop().call_at(when, self._fire)
        self._timer_t = t

    def _process(self, now: float) -> None:
        heap, rx, pop, popleft = self._heap, self._rx, heapq.heappop, self._rx.popleft
        while True:
            if heap and heap[0][0] <= now and (not rx or heap[0][0] <= rx[0][0]):
                t, _, r, data, dst = pop(heap)
                self._tx_done(t, r, data, dst)
            elif rx and rx[0][0] <= now:
                _, r, data, receivers = popleft()
                self._deliver(r, data, receivers)
            else:
                break
        self._arm()

    def _tx_done(self, t: float, r: Radio, data: bytes, dst: int) -> None:
        n = len(data)
        if not r.up:
            r.dropped["down"] += 1
            return
        r.tx_frames += 1
        r.tx_bytes += n
        if dst == _BCAST:
            if r.lossy:
                rand = self.rng.random
                receivers = []
                for rcv, loss in r.nbrs:
                    if loss and rand() < loss:
                        r.dropped["loss"] += 1
                    else:
                        receivers.append(rcv)
            else:
                receivers = r.receivers
            if not receivers:
                return
        else:
            hit = r.nbr_loss.get(dst)
            if hit is None:
                r.dropped["out_of_range"] += 1
                return
            rcv, loss = hit
            if loss and self.rng.random() < loss:
                r.dropped["loss"] += 1
                return
            receivers = (rcv,)
        if self._delay:
            self._rx.append((t + self._delay, r, data, receivers))
        else:
            self._deliver(r, data, receivers)

    def _deliver(self, r: Radio, data: bytes, receivers: Sequence[Radio]) -> None:
        n = len(data)
        send = self._send
        for rcv in receivers:
            if not rcv.up or rcv.addr is None:
                r.dropped["down"] += 1
                continue
            try:
                send(data, rcv.addr)
            except OSError:  # full socket buffer or an unreachable receiver: lost in the air
                self.glob["send_errors"] += 1
                continue
            r.forwarded_frames += 1
            r.forwarded_bytes += n
            rcv.delivered_frames += 1
            rcv.delivered_bytes += n


class Broker:
    """The broker process's state: socket, clock and :class:`Air`; ``handle`` one control op."""

    def __init__(self) -> None:
        self.air: Air | None = None
        self.clock: EmuClock | None = None
        self.sock: socket.socket | None = None
        self.log = None
        self.stopped = asyncio.Event()

    def configure(self, msg: Mapping[str, Any]) -> dict[str, Any]:
        if self.air is not None:
            raise ValueError("config: already configured")
        params = AirParams.from_message(msg)
        self.clock = EmuClock(float(msg.get("time_scale", 10.0)))
        host, port = msg.get("bind") or ("127.0.0.1", 0)
        sock = udp.bound_socket(str(host), int(port))
        try:
            self.air = Air(msg["radios"], params, int(msg.get("seed", 0)), self.clock, self._sendto(sock))
        except BaseException:
            sock.close()
            raise
        self.sock = sock
        asyncio.get_running_loop().add_reader(sock.fileno(), self._readable)
        addr = sock.getsockname()[:2]
        if msg.get("log"):
            from testbed.emu.eventlog import EventLog

            self.log = EventLog(msg["log"], "broker")
            self.log.emit("start", t=self.clock.now(), step=-1, role="broker", isolation=None, addr=list(addr))
        return {"op": "ready", "addr": [addr[0], addr[1]]}

    @staticmethod
    def _sendto(sock: socket.socket) -> Callable[[bytes, tuple[str, int]], None]:
        return sock.sendto

    def _readable(self) -> None:
        recv, air = self.sock.recvfrom, self.air  # type: ignore[union-attr]
        for _ in range(RECV_BATCH):
            try:
                data, addr = recv(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. an ICMP error reported on the socket
                air.glob["recv_errors"] += 1  # type: ignore[union-attr]
                continue
            try:
                air.datagram(data, addr)  # type: ignore[union-attr]
            except Exception as err:  # never let one datagram take the air down
                air.glob["internal_errors"] += 1  # type: ignore[union-attr]
                if air.glob["internal_errors"] == 1:  # type: ignore[union-attr]
                    print(f"broker: internal error on a datagram: {err!r}", file=sys.stderr)
        air.poll()  # type: ignore[union-attr]

    def handle(self, msg: Mapping[str, Any]) -> dict[str, Any] | None:
        """Apply one control message; the answer to send back, if the op has one."""
        op = msg.get("op")
        if op == "config":
            return self.configure(msg)
        if op == "stop":
            self.stopped.set()
            return None
        air, clock = self.air, self.clock
        if air is None or clock is None:
            raise ValueError(f"{op}: the broker is not configured yet")
        if op == "register":
            radios = msg["radios"] if isinstance(msg.get("radios"), Mapping) else {k: v for k, v in msg.items() if k != "op"}
            air.register(radios)
            return {"op": "registered"}
        if op == "state":
            air.set_state(int(msg.get("step", air.step)), msg.get("positions") or {}, msg.get("up") or {})
            return {"op": "stated", "step": air.step} if msg.get("ack") else None
        if op == "run":
            air.step = int(msg.get("step", air.step))
            clock.run(float(msg["t0"]), float(msg["t1"]))
            return None
        if op == "stats":
            stats = air.stats()
            # Datagrams lost before the broker could read them: a run short of CPU shows here.
            stats["global"]["kernel_dropped"] = udp.kernel_drops(self.sock) if self.sock is not None else None
            return stats
        raise ValueError(f"unknown control op {op!r}")

    def close(self) -> None:
        if self.sock is not None:
            try:
                asyncio.get_running_loop().remove_reader(self.sock.fileno())
            except RuntimeError:
                pass
            self.sock.close()
            self.sock = None
        if self.air is not None:
            self.air.close()
        if self.log is not None:
            self.log.emit("stop", t=self.clock.now() if self.clock else 0.0, step=self.air.step if self.air else -1)
            self.log.close()
            self.log = None


async def serve(control: AsyncControl) -> None:
    """Answer control messages until ``stop`` or until the harness goes away."""
    broker = Broker()
    try:
        while not broker.stopped.is_set():
            try:
                msg = await control.recv()
            except ControlClosed:
                return  # the harness is gone: so is the air
            except ValueError as err:  # not JSON: say so, keep the air up
                print(f"broker: unreadable control message: {err}", file=sys.stderr)
                continue
            if not isinstance(msg, dict):
                print(f"broker: control message is not an object: {msg!r:.80}", file=sys.stderr)
                continue
            if msg.get("op") == "sync" and broker.clock is not None:
                # Lockstep barrier: answer once this data phase has run to its end.
                await broker.clock.sleep_until(broker.clock.end)
                await control.send({"op": "synced", "t": broker.clock.now()})
                continue
            try:
                reply = broker.handle(msg)
            except (KeyError, TypeError, ValueError, AttributeError, OSError) as err:
                text = f"{msg.get('op')}: {err.__class__.__name__}: {err}"
                if msg.get("op") in ("config", "register", "stats"):
                    reply = {"op": "error", "message": text}
                else:  # ops that have no answer: the harness would not read one
                    print(f"broker: bad control message: {text}", file=sys.stderr)
                    reply = None
            if reply is not None:
                await control.send(reply)
    finally:
        broker.close()
        control.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m testbed.emu.broker", description="the emulated air (UDP)")
    parser.add_argument("--control-fd", type=int, required=True, help="inherited control socket")
    args = parser.parse_args(argv)
    try:
        os.fstat(args.control_fd)
    except OSError:
        parser.error(f"--control-fd {args.control_fd} is not an open file descriptor")

    async def run() -> None:
        await serve(await AsyncControl.from_fd(args.control_fd))

    try:
        asyncio.run(run())
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
