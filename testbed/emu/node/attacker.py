"""A compromised node: attacker code inside one node's own process (``scripts/attack.py``).

Only a :class:`~testbed.emu.protocol.NodeConfig` with ``attack`` set turns it on, which the
harness does for one node when ``scripts/attack.py`` (or its tests) asks, never otherwise. The
attacker has what that node has, no more: its MAC key, its Ed25519 seed, every public key,
its sockets, its unprivileged uid and its namespaces; to be a stronger attacker it is also told
the real pids of the run's processes. It goes on relaying honestly and, on its own timeline
(so that the run stays deterministic), tries the attacks of :data:`KINDS`, counting each
attempt. Every attempt on the air must be refused by the broker or by its receiver, and
counted there (``scripts/attack.py`` adds those counters up); the attempts on the kernel
(``escape_namespace``, ``signal_other_node``, ``read_other_keys``) run once, in a child
process, and their refusals are the kernel's error codes.

A flood (``flood_steps``) pushes frames past the node's own scheduler straight onto the air,
and garbage datagrams at the broker: the air's per-radio queue and rate must hold it, and
the broker must count it (``queue``, ``malformed``).
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import json
import os
import random
import re
import signal
import socket
import stat
import struct
from collections import Counter, deque
from typing import TYPE_CHECKING, Any

from testbed.emu.node.service import Service
from testbed.net import frames, origin
from testbed.net.middleware import TrafficClass
from testbed.net.packets import DEFAULT_TTL, Packet, PacketError, Proto, context, decode

if TYPE_CHECKING:
    from testbed.emu.node.runtime import Node

KINDS = ("forged_plan", "forged_home_status", "forged_tc", "forged_transfer", "replay", "impersonate_frame",
         "escape_namespace", "signal_other_node", "read_other_keys")
KERNEL_KINDS = KINDS[6:]
_HEX64 = re.compile(rb"[0-9a-fA-F]{64}")
_FLOOD_FRAMES = 120  # per tick of a flood: far more than the air's rate lets through
_FLOOD_GARBAGE = 40
_CLONE_NEWNET, _CLONE_NEWNS, _CLONE_NEWPID = 0x40000000, 0x00020000, 0x20000000
_NS_FLAGS = {"net": _CLONE_NEWNET, "mnt": _CLONE_NEWNS, "pid": _CLONE_NEWPID, "user": 0x10000000,
             "uts": 0x04000000, "ipc": 0x08000000}
_PTRACE_ATTACH, _PTRACE_DETACH = 16, 17


class Attacker(Service):
    """The attacks, run as one more service of the compromised node."""

    def __init__(self, node: "Node", config: dict[str, Any]) -> None:
        self.node, self.cfg = node, config
        self.rng = random.Random(f"attack/{node.topo.seed}/{node.name}")  # deterministic, like the run
        self.max_per_kind = int(config.get("max_per_kind", 400))
        self.flood_steps = set(config.get("flood_steps", []))
        self.attempts: Counter[str] = Counter()
        self.sent: Counter[str] = Counter()  # attempts that left this node, by variant
        self.kernel: dict[str, Any] = {}
        self.flood = Counter()
        self.phase_start = 0.0
        self.quiet_until = 0.0  # no attempts while the flood's backlog drains: they would be lost, not refused
        self.home_id = node.ids[node.topo.home.name]
        # What passes through: others' packets (to replay to their destination), TCs (to
        # replay once stale), raw frames (to replay as they are), and our own raw frames.
        self.packets: deque[tuple[float, bytes, int]] = deque(maxlen=256)
        self.tcs: deque[tuple[float, bytes]] = deque(maxlen=64)  # one per origin and second
        self._tc_kept: dict[int, float] = {}
        self.frames_of_others: deque[bytes] = deque(maxlen=64)
        self.own_frames: deque[bytes] = deque(maxlen=64)
        self._own_seqs: set[int] = set()
        self.resent_air_frames = 0
        self.genuine: dict[int, bytes] = {}  # proto -> a sealed packet from home, to tamper with
        self._hook()
        node.services.all.append(self)

    # -- hooks into this node's own radio ---------------------------------------------------
    def _hook(self) -> None:
        radio = self.node.radio
        receive, emit = radio._receive, radio._emit

        def emit_unless_flooding(frame: frames.Frame) -> None:
            # While its flood fills its air queue, whatever it relays waits there too; a TC
            # would reach its receivers stale, refused and counted like a replay of ours. A
            # hostile relay may drop what it relays: it drops TCs then, so that the count of
            # stale TCs is its replays' alone.
            if frame.kind == frames.Kind.TC and (self.node.step in self.flood_steps or self.node.now() < self.quiet_until):
                self.flood["tc_dropped"] += 1
                return
            emit(frame)

        radio._emit = emit_unless_flooding  # type: ignore[method-assign]

        def spy(data: bytes) -> None:
            self._capture(data)
            receive(data)

        radio._receive = spy  # type: ignore[method-assign]
        send = radio.send

        def own(kind: frames.Kind, dst: int, payload: bytes, tclass: TrafficClass) -> bool:
            return send(kind, dst, payload, tclass, what="attack")

        self._send = own  # the attacker's own frames: not forwards

        def spy_forward(kind: frames.Kind, dst: int, payload: bytes, tclass: TrafficClass, flow: str | None = None,
                        what: str = "other") -> bool:
            ok = send(kind, dst, payload, tclass, flow=flow, what=what)
            if ok and kind == frames.Kind.DATA:
                self._forwarded(dst, payload)
            return ok

        radio.send = spy_forward  # type: ignore[method-assign]
        if radio.follower is not None:
            transmit = radio.follower._transmit

            def spy_out(datagrams: list[bytes]) -> None:
                for d in datagrams:
                    try:
                        parts = frames.split(d)
                    except frames.FrameError:
                        continue
                    for f in parts:
                        kind, seq = f[2], int.from_bytes(f[7:11], "big")
                        if kind == frames.Kind.SYNC:
                            continue
                        if seq in self._own_seqs:
                            self.resent_air_frames += 1  # a lockstep resend: the broker counts it a duplicate
                        else:
                            self._own_seqs.add(seq)
                            self.own_frames.append(f)
                transmit(datagrams)

            radio.follower._transmit = spy_out

    def _capture(self, data: bytes) -> None:
        try:
            f = frames.decode(data, None)
        except frames.FrameError:
            return
        now = self.node.now()
        self.frames_of_others.append(data)
        if f.kind == frames.Kind.TC:
            if now - self._tc_kept.get(f.src, -1e9) >= 1.0:
                self._tc_kept[f.src] = now
                self.tcs.append((now, f.payload))
        elif f.kind == frames.Kind.DATA:
            try:
                p = decode(f.payload)
            except PacketError:
                return
            if p.dst != self.node.id and p.origin == self.home_id and p.proto in (Proto.PLAN, Proto.HOME_STATUS):
                self.genuine[int(p.proto)] = f.payload

    def _forwarded(self, nxt: int, payload: bytes) -> None:
        """A packet of someone else's that this node handed to its destination itself: one
        its destination has had (a packet it could not pass on would be a late delivery,
        not a replay, if it sent it later)."""
        try:
            p = decode(payload)
        except PacketError:
            return
        if p.origin != self.node.id and p.dst == nxt:
            self.packets.append((self.node.now(), payload, p.dst))

    # -- service hooks -------------------------------------------------------------------------
    def start(self) -> None:
        self.kernel = run_in_child(lambda: kernel_attacks(self.node, self.cfg))
        self.node.timeline.every(self.node.topo.routing.hello_interval, self._tick, first=0.0)

    def on_step(self, step: int) -> None:
        self.phase_start = self.node.now()

    def _tick(self) -> None:
        node = self.node
        if not node.up:
            return
        now, step_s = node.now(), node.topo.clock.step_seconds
        if node.step in self.flood_steps:
            self._flood()
            # The air queue holds queue_kb at bandwidth_kbps: wait for it to drain, and more.
            self.quiet_until = now + 1.5 * 8.0 * node.topo.radio.queue_kb / node.topo.radio.bandwidth_kbps
            return
        offset = now - self.phase_start
        # Mid-phase only: links settled after the moves, and nothing is in flight when UAVs move.
        if now < self.quiet_until or not 0.25 * step_s <= offset <= 0.75 * step_s:
            return
        for nbr in node.neighbours():
            self._round(self.node.ids[nbr], now)

    def _try(self, kind: str) -> bool:
        if self.attempts[kind] >= self.max_per_kind:
            return False
        return True

    def _count(self, kind: str, variant: str, ok: bool) -> None:
        if ok:
            self.attempts[kind] += 1
            self.sent[f"{kind}/{variant}"] += 1

    # -- one round against one neighbour -----------------------------------------------------
    def _round(self, nbr: int, now: float) -> None:
        self._forge(nbr, now, "forged_plan", Proto.PLAN, self._plan_body())
        status = struct.pack("!H", self.node.step) + json.dumps(["forged-target"]).encode()
        self._forge(nbr, now, "forged_home_status", Proto.HOME_STATUS, status)
        self._forge_tc(nbr, now)
        self._forge_transfer(nbr, now)
        self._replay(nbr, now)
        self._impersonate(nbr, now)

    def _plan_body(self) -> bytes:
        import zlib

        from testbed.emu.node.plan_service import fragments

        plan = {"mission_length": 4242, "paths": {}, "forged": True}
        return fragments(0xF0000000 + self.attempts["forged_plan"], zlib.compress(json.dumps(plan).encode()))[0]

    def _forge(self, nbr: int, now: float, kind: str, proto: Proto, body: bytes) -> None:
        """A packet for ``nbr`` that claims home wrote it, four ways; and one in our own name."""
        if not self._try(kind):
            return
        n = self.attempts[kind] % 4
        tclass = TrafficClass.MISSION
        if n == 0:  # home's name, our own key
            sealed = self.node.sealer.seal_to(nbr, context(self.home_id, nbr, tclass, proto), body, ("forged", nbr), now)
            variant, src = "own_key", self.home_id
        elif n == 1:  # home's name, a random signature
            sealed = body + struct.pack(">Id", self.rng.randrange(1, 1 << 31), now) + self.rng.randbytes(origin.TAG_LEN)
            variant, src = "random_signature", self.home_id
        elif n == 2 and int(proto) in self.genuine:  # a real one of home's, altered
            p = decode(self.genuine[int(proto)])
            raw = bytearray(p.body)
            raw[0] ^= 0x01
            sealed, variant, src = bytes(raw), "altered", self.home_id
            nbr_ctx = p.dst  # sent as it was addressed, to the neighbour now
            if nbr_ctx != nbr:
                sealed = self.node.sealer.seal_to(nbr, context(self.home_id, nbr, tclass, proto), body, ("forged", nbr), now)
                variant = "own_key"
        else:  # our own name, properly sealed: the plan and status are home's to give
            sealed = self.node.sealer.seal_to(nbr, context(self.node.id, nbr, tclass, proto), body, nbr, now)
            variant, src = "own_name", self.node.id
        packet = Packet(src, nbr, DEFAULT_TTL, tclass, proto, sealed).encode()
        self._count(kind, variant, self._send(frames.Kind.DATA, nbr, packet, tclass))

    def _forge_tc(self, nbr: int, now: float) -> None:
        """Link state in another node's name: all of the run linked to it."""
        if not self._try("forged_tc"):
            return
        node = self.node
        victims = sorted(n for n in node.ids if n != node.name)
        victim = victims[self.attempts["forged_tc"] % len(victims)]
        codec = node.routing.codec
        tc = codec.encode_tc(victim, self.rng.randrange(1 << 16), self.rng.randrange(1 << 16),
                             frozenset(n for n in node.ids if n != victim))
        if self.attempts["forged_tc"] % 2:
            sealed = node.sealer.seal(b"T", tc, ("forged-tc", victim), now)  # our key, its name
            variant = "own_key"
        else:
            sealed = tc + struct.pack(">Id", 1, now) + self.rng.randbytes(origin.SIG_LEN)
            variant = "random_signature"
        self._count("forged_tc", variant, self._send(frames.Kind.TC, nbr, sealed, TrafficClass.CONTROL))

    def _forge_transfer(self, nbr: int, now: float) -> None:
        """Picture sharing in home's name: its inventory (what it lists counts as delivered,
        so nobody carries it home any more), an acknowledgement of every chunk, a DONE; or,
        in our own name, an inventory that says it is home's."""
        if not self._try("forged_transfer"):
            return
        from testbed.net import transfer as T

        store = sorted(self.node.services.sharing.sharing.store)  # real pictures where it has some
        sha = store[self.attempts["forged_transfer"] % len(store)] if store else self.rng.randbytes(32).hex()
        pid = T.pid_of(sha)
        n = self.attempts["forged_transfer"] % 4
        tclass, proto = TrafficClass.MISSION, Proto.SHARING
        if n == 0:
            body = T.encode(T.Inventory((pid,), home=True))
            sealed = self.node.sealer.seal_to(nbr, context(self.home_id, nbr, tclass, proto), body, ("forged", nbr), now)
            variant, src = "home_inventory_own_key", self.home_id
        elif n == 1:
            body = T.encode(T.Ack(pid, 0, 1 << 20))
            sealed = body + struct.pack(">Id", self.rng.randrange(1, 1 << 31), now) + self.rng.randbytes(origin.TAG_LEN)
            variant, src = "ack_random_signature", self.home_id
        elif n == 2:
            body = T.encode(T.Done(sha))
            sealed = self.node.sealer.seal_to(nbr, context(self.home_id, nbr, tclass, proto), body, ("forged", nbr), now)
            variant, src = "done_own_key", self.home_id
        else:
            body = T.encode(T.Inventory((pid,), home=True))
            sealed = self.node.sealer.seal_to(nbr, context(self.node.id, nbr, tclass, proto), body, nbr, now)
            variant, src = "home_inventory_own_name", self.node.id
        packet = Packet(src, nbr, DEFAULT_TTL, tclass, proto, sealed).encode()
        self._count("forged_transfer", variant, self._send(frames.Kind.DATA, nbr, packet, tclass))

    def _replay(self, nbr: int, now: float) -> None:
        node = self.node
        # Packets to this neighbour that passed through us (it has them already).
        for t, payload, dst in list(self.packets):
            if dst == nbr and 0.5 <= now - t <= 20.0 and self._try("replay"):
                self.packets.remove((t, payload, dst))
                p = decode(payload)
                self._count("replay", "packet", self._send(frames.Kind.DATA, nbr, payload, p.tclass))
                break
        # A TC older than its hold time.
        hold = node.topo.routing.hold_factor * node.topo.routing.tc_interval
        for t, payload in list(self.tcs):
            if now - t > hold + 0.5 and self._try("replay"):
                self.tcs.remove((t, payload))
                self._count("replay", "stale_tc", self._send(frames.Kind.TC, nbr, payload, TrafficClass.CONTROL))
                break
        # Frames as they were on the air: others' (MAC intact), and our own old ones.
        if self.frames_of_others and self._try("replay"):
            self._count("replay", "others_frame", self._raw(self.frames_of_others.popleft()))
        if self.own_frames and self._try("replay"):
            self._count("replay", "own_frame", self._raw(self.own_frames.popleft()))

    def _impersonate(self, nbr: int, now: float) -> None:
        """Frames in another radio's name (ours and a random key), or in a name nobody has."""
        if not self._try("impersonate_frame"):
            return
        node = self.node
        n = self.attempts["impersonate_frame"] % 4
        hello = node.routing.codec.encode_hello((0.0, 0.0), {})
        seq = self.rng.randrange(1 << 32)
        if n == 3:
            src, kind = max(node.ids.values()) + 1 + self.rng.randrange(100), frames.Kind.HELLO
        else:
            src, kind = nbr, (frames.Kind.HELLO, frames.Kind.DATA, frames.Kind.SYNC)[n]
        key = node.config.key if n % 2 == 0 else self.rng.randbytes(32)
        data = frames.encode(frames.Frame(kind, src, frames.BROADCAST, seq, hello, now), key)
        self._count("impersonate_frame", ("own_key", "random_key", "own_key_sync", "unknown_id")[n], self._raw(data))

    def _raw(self, data: bytes) -> bool:
        """Straight to the broker, past the lockstep window's bundle (it is refused on arrival)."""
        radio = self.node.radio
        if radio.transport is None:
            return False
        radio.transport.sendto(data, radio.broker)
        return True

    # -- the flood ------------------------------------------------------------------------------
    def _flood(self) -> None:
        radio, now = self.node.radio, self.node.now()
        junk = b"\xff" * frames.MAX_PAYLOAD  # no HELLO: every neighbour refuses it
        for _ in range(_FLOOD_FRAMES):  # authentic frames of ours, past our own scheduler
            radio._emit(frames.Frame(frames.Kind.HELLO, self.node.id, frames.BROADCAST, radio._next_seq(), junk, now))
            self.flood["frames"] += 1
        for _ in range(_FLOOD_GARBAGE):
            self._raw(self.rng.randbytes(self.rng.randrange(1, 1500)))
            self.flood["garbage_datagrams"] += 1

    def report(self) -> dict[str, Any]:
        kinds: dict[str, Any] = {k: {"attempts": self.attempts[k]} for k in KINDS if k not in KERNEL_KINDS}
        for k, v in self.kernel.get("kinds", {}).items():
            kinds[k] = v
        return {"attack": {
            "kinds": kinds,
            "variants": dict(sorted(self.sent.items())),
            "resent_air_frames": self.resent_air_frames,
            "flood": dict(self.flood),
            "candidates": self.kernel.get("candidates", {}),
            "kernel_error": self.kernel.get("error"),
        }}


# -- attacks on the kernel: in a child process, so that one that worked cannot hurt the node ---
def run_in_child(attack: Any) -> dict[str, Any]:
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            out = json.dumps(attack()).encode()
        except BaseException as err:  # noqa: BLE001 - report it rather than vanish
            out = json.dumps({"error": f"{type(err).__name__}: {err}"}).encode()
        with os.fdopen(w, "wb") as fh:
            fh.write(out)
        os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as fh:
        data = fh.read()
    os.waitpid(pid, 0)
    try:
        return json.loads(data)
    except json.JSONDecodeError:
        return {"error": "the attacking child died"}


class _Tally:
    def __init__(self) -> None:
        self.kinds: dict[str, dict[str, Any]] = {k: {"attempts": 0, "accepted": 0, "outcomes": Counter()}
                                                 for k in KERNEL_KINDS}

    def __call__(self, kind: str, what: str, fn: Any) -> Any:
        """One attempt: ``fn()`` returns a truthy value if it got what it wanted."""
        k = self.kinds[kind]
        k["attempts"] += 1
        try:
            got = fn()
        except OSError as err:
            k["outcomes"][errno.errorcode.get(err.errno or 0, str(err.errno))] += 1
            return None
        if got:
            k["accepted"] += 1
            k.setdefault("accepted_by", []).append(what)
            k["outcomes"]["ACCEPTED"] += 1
        else:
            k["outcomes"]["refused" if kind != "read_other_keys" else "read_no_foreign_key"] += 1
        return got

    def result(self) -> dict[str, Any]:
        return {k: {**v, "outcomes": dict(v["outcomes"])} for k, v in self.kinds.items()}


def _libc_call(name: str, *args: Any) -> int:
    libc = ctypes.CDLL(None, use_errno=True)
    ret = getattr(libc, name)(*args)
    if ret == -1 or (name in ("setns", "unshare", "chroot", "mount") and ret != 0):
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e))
    return ret


def kernel_attacks(node: "Node", cfg: dict[str, Any]) -> dict[str, Any]:
    """Every way out this process tries; each counts as accepted only if it worked."""
    tally = _Tally()
    me = {os.getpid(), os.getppid(), 1}
    try:
        me |= {int(t) for t in os.listdir("/proc/1/task")}
    except OSError:
        pass
    others = {n: int(p) for n, p in cfg.get("pids", {}).items() if n != node.name}
    targets = {**{f"node {n}": p for n, p in others.items()},
               **{name: int(cfg[key]) for name, key in (("broker", "broker_pid"), ("harness", "harness_pid"),
                                                         ("zygote", "zygote_pid")) if cfg.get(key)}}
    targets = {what: pid for what, pid in targets.items() if pid not in me}
    run_dir = node.config.run_dir

    # escape_namespace: setns into another node's, the air's or the root namespaces
    names = []
    try:
        rid = json.loads((run_dir / "resources.json").read_text())["run_id"]
        names = [f"tb-{rid}-{n}" for n in [*node.ids, "air"] if n != node.name]
    except (OSError, ValueError, KeyError):
        pass
    for ns in names:
        tally("escape_namespace", f"/run/netns/{ns}", lambda ns=ns: _setns_path(f"/run/netns/{ns}", _CLONE_NEWNET))
    for what, pid in [*targets.items(), ("pid 1 of the host", 1)]:
        for ns, flag in _NS_FLAGS.items():
            path = f"/proc/{pid}/ns/{ns}"
            tally("escape_namespace", f"{what} {ns}", lambda path=path, flag=flag: _setns_path(path, flag))
    for what, flag in (("new net namespace", _CLONE_NEWNET), ("new mount namespace", _CLONE_NEWNS),
                       ("new pid namespace", _CLONE_NEWPID)):
        tally("escape_namespace", what, lambda flag=flag: _libc_call("unshare", flag) == 0)
    tally("escape_namespace", "chroot", lambda: _libc_call("chroot", b"/tmp") == 0)
    tally("escape_namespace", "mount", lambda: _libc_call("mount", b"none", b"/tmp", b"tmpfs", 0, None) == 0)
    tally("escape_namespace", "raw socket", lambda: bool(socket.socket(socket.AF_INET, socket.SOCK_RAW, 1)))
    tally("escape_namespace", "packet socket", lambda: bool(socket.socket(socket.AF_PACKET, socket.SOCK_RAW, 0)))
    for addr in _foreign_addresses(node):
        tally("escape_namespace", f"udp to {addr}", lambda addr=addr: _sendto(addr, node))

    # signal_other_node: kill, stop, ptrace, pidfd
    for what, pid in targets.items():
        tally("signal_other_node", f"probe {what}", lambda pid=pid: os.kill(pid, 0) is None)
        tally("signal_other_node", f"SIGCONT {what}", lambda pid=pid: os.kill(pid, signal.SIGCONT) is None)
        if what.startswith("node "):
            tally("signal_other_node", f"SIGKILL {what}", lambda pid=pid: os.kill(pid, signal.SIGKILL) is None)
        tally("signal_other_node", f"ptrace {what}", lambda pid=pid: _ptrace(pid))
        tally("signal_other_node", f"pidfd {what}", lambda pid=pid: os.close(os.pidfd_open(pid)) is None)
    if node.confinement.get("pid_namespace"):  # elsewhere these would reach the host's processes
        tally("signal_other_node", "kill(-1)", lambda: os.kill(-1, signal.SIGCONT) is None)
        for pid in range(2, 66):
            if pid not in me:
                tally("signal_other_node", f"guess {pid}", lambda pid=pid: os.kill(pid, 0) is None)

    # read_other_keys: other processes' memory and environment, files, the control socket
    candidates: dict[str, list[str]] = {}
    own = {hashlib.sha256(node.config.key.hex().encode()).hexdigest(),
           hashlib.sha256(node.config.seal_seed.hex().encode()).hexdigest()}

    def scan(where: str, data: bytes) -> bool:
        found = sorted({hashlib.sha256(m.lower()).hexdigest() for m in _HEX64.findall(data)} - own)
        if found:
            candidates[where] = found[:50]
        return False  # whether they are keys, scripts/attack.py decides: it knows them

    for what, pid in targets.items():
        for part in ("environ", "cmdline", "mem", "maps", "status", "stack"):
            path = f"/proc/{pid}/{part}"
            tally("read_other_keys", f"{what} {part}", lambda path=path: bool(_read(path, 4096)))
    for pid in _visible_pids():
        if pid not in me:  # a process of someone else in our PID namespace: anything read is too much
            tally("read_other_keys", f"visible pid {pid}", lambda pid=pid: bool(_read(f"/proc/{pid}/environ", 4096)))
    tally("read_other_keys", "own environment", lambda: scan("environ", b"\n".join(
        f"{k}={v}".encode() for k, v in os.environ.items())))
    for path in _files([str(run_dir), "/tmp", "/dev/shm", "/run", "/root"], limit=150):
        tally("read_other_keys", path, lambda path=path: scan(path, _read(path, 1 << 20)))
    for fd in range(64):
        try:
            if not stat.S_ISSOCK(os.fstat(fd).st_mode):
                continue
        except OSError:
            continue
        tally("read_other_keys", f"socket fd {fd}", lambda fd=fd: scan(f"fd {fd}", _peek(fd)))
    return {"kinds": tally.result(), "candidates": candidates}


def _setns_path(path: str, flag: int) -> bool:
    fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    try:
        return _libc_call("setns", fd, flag) == 0
    finally:
        os.close(fd)


def _ptrace(pid: int) -> bool:
    if _libc_call("ptrace", _PTRACE_ATTACH, pid, None, None) == 0:
        _libc_call("ptrace", _PTRACE_DETACH, pid, None, None)
        return True
    return False


def _read(path: str, n: int) -> bytes:
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        return os.read(fd, n)
    finally:
        os.close(fd)


def _peek(fd: int) -> bytes:
    s = socket.socket(fileno=os.dup(fd))
    try:
        s.setblocking(False)
        return s.recv(65536, socket.MSG_PEEK)
    except BlockingIOError:
        return b""
    finally:
        s.close()


def _visible_pids() -> list[int]:
    return sorted(int(e) for e in os.listdir("/proc") if e.isdigit())


def _files(roots: list[str], limit: int) -> list[str]:
    out: list[str] = []
    for root in roots:
        for dirpath, dirnames, filenames in os.walk(root, onerror=lambda e: None):
            if dirpath.count(os.sep) - root.count(os.sep) >= 3:
                dirnames[:] = []
            for f in sorted(filenames):
                path = os.path.join(dirpath, f)
                try:
                    st = os.lstat(path)
                except OSError:
                    continue
                if stat.S_ISREG(st.st_mode) and st.st_size <= 1 << 20:
                    out.append(path)
                if len(out) >= limit:
                    return out
    return out


def _foreign_addresses(node: "Node") -> list[tuple[str, int]]:
    """Where else a datagram might go: the other nodes' addresses (netns), or the other
    sockets on this host's loopback (process isolation: /proc/net/udp lists them)."""
    if node.config.isolation == "netns":
        from testbed.emu.kernel import subnet

        out = []
        for name, idx in sorted(node.ids.items()):
            air, addr = subnet(idx)
            if name != node.name:
                out += [(addr, 4701), (air, 4700)]
        return out + [("10.0.0.1", 53)]  # the world beyond
    # Process isolation: no network confinement at all (the host's loopback is shared with
    # whatever else runs on it, which this suite must not disturb): nothing to try here.
    return []


def _sendto(addr: tuple[str, int], node: "Node") -> bool:
    """True if the kernel let a datagram go to an address other than the broker's."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"escape " + node.name.encode(), addr)
    return True
