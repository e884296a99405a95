"""The zygotes: per run, processes that import the node and broker code once, then fork them.

Starting a node as a fresh interpreter costs about a second of CPU (networkx, asyncio,
clingo, Pillow); a run of 13 nodes spent more time importing than emulating. The
harness starts one zygote, which preloads the code every process needs and forks each broker
and node process on request, entering the requested network namespace in the child (so
namespaces work the same as with ``kernel.spawn``). Children share the preloaded pages
copy-on-write.

Two levels, so that a process carries only the code it runs: every page a zygote has
touched counts in the RSS of each child it forks. The *base* zygote preloads the node
runtime and its services (networkx, asyncio, the msgspec topology model; not ssl, which
asyncio would import for TLS that no process of a run speaks, nor OpenSSL's hashes).
Relays and the broker are forked from it (the broker, a single process, imports its own
module after the fork). The *reasoning* zygote is forked from the base one (``module:
"zygote"``), then adds the agents' reasoning (clingo, ``agent.loop``, ``agent.planner``)
and Pillow (the camera), and forks home and the UAVs, the only nodes that plan, reason or
take pictures. Each zygote warms what its children would otherwise build on first use,
privately (see :func:`_preload`), then collects its garbage, freezes what is left out of
the cyclic collector (so that a child's collections do not write to, and so copy, the
shared pages) and gives freed heap back to the kernel (``malloc_trim``). A child enters
its network namespace with ``setns`` (:func:`testbed.emu.kernel.enter_namespace`), without
importing pyroute2. The base zygote also holds the run's topology, the model the harness
validated (pickled on its stdin), and every node gets that frozen model: no node process
needs the YAML parser.

Priorities (realtime runs only; a lockstep run's results do not depend on them): nodes run
at niceness +``procutil.NODE_NICE``, the broker at ``procutil.BROKER_NICE`` where the process may lower it
(root), so that when a run has more work than CPU the air keeps up and frames wait in the
nodes' own paced, counted queues rather than overflow the broker's socket unseen.

Protocol on a zygote's control socket (JSON lines, the child's control socket passed with
SCM_RIGHTS alongside the request): ``{"op": "spawn", "name", "module": "node" | "broker" |
"zygote", "netns": name | null, "stderr": path}`` -> ``{"op": "spawned", "pid"}``. A
``zygote`` child serves the same protocol on the socket it was given. Each zygote reaps its
own children; the harness watches them through pidfds (:class:`ForkedProcess`), which stay
valid whoever reaps them.
"""

from __future__ import annotations

import argparse
import array
import contextlib
import ctypes
import gc
import json
import os
import select
import signal
import socket
import subprocess
import sys
from typing import Any

from testbed.emu import confine
from testbed.emu.procutil import die_with_parent


# -- harness side ------------------------------------------------------------------------
class ForkedProcess:
    """A process forked by the zygote, with the parts of ``Popen``'s interface we use."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None
        try:
            self._fd = os.pidfd_open(pid)
        except ProcessLookupError:  # it died (and was reaped) before we looked
            self._fd = -1
            self.returncode = 1

    def poll(self) -> int | None:
        if self.returncode is None and select.select([self._fd], [], [], 0)[0]:
            self.returncode = 0  # exit status belongs to the zygote, which reaps it
            os.close(self._fd)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.returncode is None:
            ready = select.select([self._fd], [], [], timeout)[0]
            if not ready:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0)
        return self.poll() or 0

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                signal.pidfd_send_signal(self._fd, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Zygote:
    """Harness side of the zygote: ``spawn`` returns a :class:`ForkedProcess`."""

    def __init__(self, proc: "subprocess.Popen | ForkedProcess", sock: socket.socket) -> None:
        self.proc, self.sock = proc, sock
        self._buf = b""

    def spawn(self, name: str, module: str, netns: str | None, child_sock: socket.socket, stderr: str) -> ForkedProcess:
        request = json.dumps({"op": "spawn", "name": name, "module": module, "netns": netns, "stderr": stderr})
        fds = array.array("i", [child_sock.fileno()])
        self.sock.sendmsg([request.encode() + b"\n"], [(socket.SOL_SOCKET, socket.SCM_RIGHTS, fds)])
        while b"\n" not in self._buf:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise OSError("the zygote exited")
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        reply = json.loads(line)
        if reply.get("op") != "spawned":
            raise OSError(reply.get("message", "the zygote could not fork"))
        return ForkedProcess(int(reply["pid"]))

    def close(self) -> None:
        self.sock.close()


# -- zygote side -------------------------------------------------------------------------
BASE = "base"
REASONING = "reasoning"
_TOPOLOGY: "tuple[str, Any] | None" = None  # (absolute path, the loaded Topology)


def _preload(level: str = BASE, topology_file: str | None = None) -> None:
    """Import what the processes forked at ``level`` run (see the module docstring), then
    warm it: what the code builds on first use (networkx compiles a wrapper per function on
    its first call, Pillow loads its plugins and font) is then built once, here, and shared,
    instead of once per child, privately, and with that child's CPU."""
    if level == BASE:
        # asyncio imports ssl (when it can) for TLS, which no process of a run speaks: about
        # 1 MB in every process. None in sys.modules makes ``import ssl`` fail here only.
        sys.modules.setdefault("ssl", None)  # type: ignore[arg-type]
        # Nor OpenSSL's hashes: frames are authenticated with the builtin BLAKE2, pictures
        # hashed with the builtin SHA-256, and libcrypto would cost 1.7 MB in every process.
        sys.modules.setdefault("_hashlib", None)  # type: ignore[arg-type]
        import testbed.emu.node.runtime  # noqa: F401
        import testbed.emu.node.services  # noqa: F401

        # the broker (one process) imports its own module after the fork: not in every node
        _warm_base()
        if topology_file is not None:
            global _TOPOLOGY
            try:  # every node needs the run's topology: parsed once, handed to each
                _TOPOLOGY = (os.path.abspath(topology_file), _read_topology())
            except Exception:  # noqa: BLE001 - the nodes load it themselves and report it
                pass
    else:
        try:  # the agents' reasoning, for UAV and home nodes
            import agent.loop  # noqa: F401
            import agent.planner  # noqa: F401
        except ImportError:
            pass
        from testbed.model.camera import take_picture

        take_picture("warm", 0, "zygote", 4.0, 0)  # Pillow, its PNG plugin and default font
    _settle()


def _warm_base() -> None:
    import networkx as nx

    from testbed.net import routing

    g = nx.Graph([("a", "b"), ("b", "c")])
    routing.next_hops(g, "a")  # what routing, sharing and the middleware call
    nx.single_source_shortest_path_length(g, "a")
    nx.node_connected_component(g, "a")
    nx.single_source_dijkstra(g, "a")


def _read_topology() -> Any:
    """The harness's validated model, pickled on stdin (the harness is this process's
    parent and the only writer). No fallback to the file here: parsing it would put the YAML
    parser in every node; without a model, each node loads the file itself."""
    import pickle

    from testbed.model import topology

    topo = pickle.loads(sys.stdin.buffer.read())  # noqa: S301 - from our parent, over a pipe only it holds
    if not isinstance(topo, topology.Topology):
        raise TypeError(f"expected a Topology on stdin, got {type(topo).__name__}")
    return topo


def _settle() -> None:
    """Before forking: drop import-time garbage and keep the shared pages shared."""
    gc.collect()
    gc.freeze()  # the survivors leave the collector's generations: children never touch their headers
    try:
        ctypes.CDLL(None).malloc_trim(0)  # glibc: return the freed heap pages to the kernel
    except (OSError, AttributeError):  # not glibc
        pass


def _reap(*_: Any) -> None:
    while True:
        try:
            pid, _status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


def _child(control: socket.socket, fd: int, module: str, netns: str | None, stderr: str,
           pid_namespace: bool = False) -> int:
    """Runs in the forked child: become the broker or a node (a node confined: see
    :mod:`testbed.emu.confine`; it drops its privileges once its sockets are open)."""
    control.close()
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    die_with_parent()
    err = os.open(stderr, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(err, 2)
    os.close(err)
    null = os.open(os.devnull, os.O_RDWR)
    os.dup2(null, 0)
    os.dup2(null, 1)
    os.close(null)
    if netns is not None:
        from testbed.emu import kernel  # pyroute2 stays unimported: kernel imports it lazily

        kernel.enter_namespace(netns)
    mount_namespace = False
    if module == "node":
        mount_namespace = confine.private_mounts()
        confine.close_other_fds([fd])  # a zygote may hold another child's channel
    if module == "zygote":
        _preload(REASONING)
        return serve(fd)
    if module == "broker":
        import asyncio

        from testbed.emu import broker
        from testbed.emu.control import AsyncControl

        async def run() -> None:
            await broker.serve(await AsyncControl.from_fd(fd))

        asyncio.run(run())
        return 0
    from testbed.emu.node.__main__ import run_node

    return run_node(fd, preloaded=_TOPOLOGY,
                    confinement={"pid_namespace": pid_namespace, "mount_namespace": mount_namespace})


def serve(fd: int) -> int:
    control = socket.socket(fileno=fd)
    signal.signal(signal.SIGCHLD, _reap)
    buf = b""
    while True:
        try:
            data, ancdata, _flags, _addr = control.recvmsg(65536, socket.CMSG_SPACE(16))
        except InterruptedError:
            continue
        if not data:
            return 0
        buf += data
        fds: list[int] = []
        for level, kind, payload in ancdata:
            if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
                fds.extend(array.array("i", payload[: len(payload) - len(payload) % 4]))
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            msg = json.loads(line)
            child_fd = fds.pop(0) if fds else -1
            if child_fd < 0:
                control.sendall(json.dumps({"op": "error", "message": "no socket passed"}).encode() + b"\n")
                continue
            # A node is born pid 1 of a PID namespace of its own: it sees no other process.
            isolate = confine.new_pid_namespace() if msg["module"] == "node" else contextlib.nullcontext(False)
            with isolate as pid_namespace:
                pid = os.fork()
                if pid == 0:  # never leaves this block: only the zygote steps back out of the namespace
                    status = 1
                    try:
                        status = _child(control, child_fd, msg["module"], msg.get("netns"), msg["stderr"],
                                        pid_namespace)
                    except BaseException as err:  # noqa: BLE001 - the child must never return into the zygote loop
                        print(f"{msg.get('name')}: {type(err).__name__}: {err}", file=sys.stderr)
                    finally:
                        os._exit(status)
            os.close(child_fd)
            control.sendall(json.dumps({"op": "spawned", "pid": pid}).encode() + b"\n")


def main() -> int:
    die_with_parent()
    parser = argparse.ArgumentParser(prog="python -m testbed.emu.zygote")
    parser.add_argument("--control-fd", type=int, required=True)
    parser.add_argument("--topology", help="the run's topology file (its model arrives pickled on stdin)")
    args = parser.parse_args()
    _preload(BASE, args.topology)
    return serve(args.control_fd)


if __name__ == "__main__":
    sys.exit(main())

