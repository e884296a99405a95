"""The zygote: one process per run that imports the node and broker code once, then forks them.

Starting a node as a fresh interpreter costs about a second of CPU (pydantic models,
networkx, clingo, Pillow); a run of 13 nodes spent more time importing than emulating. The
harness starts one zygote, which preloads everything and forks each broker and node process
on request, entering the requested network namespace in the child (so namespaces work the
same as with ``kernel.spawn``). Children share the preloaded pages copy-on-write.

Protocol on the zygote's control socket (JSON lines, the child's control socket passed
with SCM_RIGHTS alongside the request): ``{"op": "spawn", "name", "module": "node" |
"broker", "netns": name | null, "stderr": path}`` -> ``{"op": "spawned", "pid"}``.
The zygote reaps its children; the harness watches them through pidfds
(:class:`ForkedProcess`), which stay valid whoever reaps them.
"""

from __future__ import annotations

import argparse
import array
import asyncio
import json
import os
import select
import signal
import socket
import subprocess
import sys
from typing import Any

from testbed.procutil import die_with_parent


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

    def __init__(self, proc: subprocess.Popen, sock: socket.socket) -> None:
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
def _preload() -> None:
    import testbed.broker  # noqa: F401
    import testbed.node.runtime  # noqa: F401
    import testbed.node.services  # noqa: F401

    try:  # the agents' reasoning, for UAV and home nodes
        import agent.loop  # noqa: F401
        import agent.planner  # noqa: F401
    except ImportError:
        pass


def _reap(*_: Any) -> None:
    while True:
        try:
            pid, _status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


def _child(control: socket.socket, fd: int, module: str, netns: str | None, stderr: str) -> int:
    """Runs in the forked child: become the broker or a node."""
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
        from testbed import kernel

        kernel.enter_namespace(netns)
    if module == "broker":
        from testbed.broker import serve
        from testbed.control import AsyncControl

        async def run() -> None:
            await serve(await AsyncControl.from_fd(fd))

        asyncio.run(run())
        return 0
    from testbed.node.__main__ import run_node

    return run_node(fd)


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
            pid = os.fork()
            if pid == 0:
                status = 1
                try:
                    status = _child(control, child_fd, msg["module"], msg.get("netns"), msg["stderr"])
                except BaseException as err:  # noqa: BLE001 - the child must never return into the zygote loop
                    print(f"{msg.get('name')}: {type(err).__name__}: {err}", file=sys.stderr)
                finally:
                    os._exit(status)
            os.close(child_fd)
            control.sendall(json.dumps({"op": "spawned", "pid": pid}).encode() + b"\n")


def main() -> int:
    die_with_parent()
    parser = argparse.ArgumentParser(prog="python -m testbed.zygote")
    parser.add_argument("--control-fd", type=int, required=True)
    args = parser.parse_args()
    _preload()
    return serve(args.control_fd)


if __name__ == "__main__":
    sys.exit(main())
