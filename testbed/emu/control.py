"""The control channel between the harness and its broker and node processes.

Out of the emulated air: a Unix stream socket (one end of a ``socketpair`` that the child
inherits as a file descriptor, so it works across network namespaces without any path).
Messages are the typed structs of :mod:`testbed.emu.protocol`, one JSON line each; a
receiver decodes with the decoder of the messages it accepts.
"""

from __future__ import annotations

import asyncio
import socket
from typing import Any, Callable

import msgspec

from testbed.emu import protocol

MAX_LINE = 16 * 1024 * 1024  # a plan or a statistics report fits easily


class ControlClosed(Exception):
    """The other end went away."""


def report_loop_errors(loop: asyncio.AbstractEventLoop, control: "AsyncControl", prefix: str,
                       stop: bool) -> Callable[[], bool]:
    """Tell the harness, in one line (``<prefix>: <error>``), of the first exception that
    escapes one of the loop's callbacks (a socket's reader, a timer); the traceback goes to
    stderr as before. With ``stop``, every other task is then cancelled, which ends the
    process. Returns whether it happened.

    asyncio's default handler only prints such an exception and goes on: a child left
    half-way through a lockstep window never reports the window done, and the run stalled
    silently until lockstep.STALL_S."""
    happened = False

    def handler(loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        nonlocal happened
        loop.default_exception_handler(context)
        if happened:
            return
        happened = True
        err = context.get("exception")
        what = f"{type(err).__name__}: {err}" if err is not None else str(context.get("message"))
        loop.create_task(_report(loop, control, f"{prefix}: {what}", stop))

    loop.set_exception_handler(handler)
    return lambda: happened


async def _report(loop: asyncio.AbstractEventLoop, control: "AsyncControl", line: str, stop: bool) -> None:
    try:
        await control.send(protocol.Error(line))
    except (ConnectionError, OSError):
        pass  # the harness is gone: nobody to tell
    if stop:
        me = asyncio.current_task()
        for task in asyncio.all_tasks(loop):
            if task is not me:
                task.cancel()


class AsyncControl:
    """Child side: newline-delimited JSON over an inherited socket, for asyncio code."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._reader, self._writer = reader, writer

    @classmethod
    async def from_fd(cls, fd: int) -> "AsyncControl":
        sock = socket.socket(fileno=fd)
        reader, writer = await asyncio.open_unix_connection(sock=sock, limit=MAX_LINE)
        return cls(reader, writer)

    async def recv(self, decoder: msgspec.json.Decoder) -> Any:
        """The next message; :class:`~testbed.emu.protocol.ProtocolViolation` if it is not one
        that ``decoder`` accepts."""
        line = await self._reader.readline()
        if not line:
            raise ControlClosed("control channel closed")
        return protocol.decode(decoder, line)

    async def send(self, message: protocol.Message) -> None:
        self._writer.write(protocol.encode(message))
        await self._writer.drain()

    def close(self) -> None:
        self._writer.close()


class SyncControl:
    """Harness side: blocking newline-delimited JSON with timeouts."""

    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock, self.peer = sock, peer
        self._buf = b""

    def send(self, message: protocol.Message) -> None:
        try:
            self.sock.sendall(protocol.encode(message))
        except OSError as err:
            raise ControlClosed(f"{self.peer}: {err.strerror or err}") from None

    def recv(self, timeout: float | None = None) -> Any:
        """The next message a child sends (:data:`~testbed.emu.protocol.ToHarness`)."""
        self.sock.settimeout(timeout)
        while b"\n" not in self._buf:
            try:
                chunk = self.sock.recv(1 << 16)
            except TimeoutError:
                raise TimeoutError(f"{self.peer} did not answer within {timeout} s") from None
            except OSError as err:
                raise ControlClosed(f"{self.peer}: {err.strerror or err}") from None
            if not chunk:
                raise ControlClosed(f"{self.peer} closed its control channel")
            self._buf += chunk
            if len(self._buf) > MAX_LINE:
                raise ControlClosed(f"{self.peer} sent an oversized control message")
        line, self._buf = self._buf.split(b"\n", 1)
        try:
            return protocol.decode(_TO_HARNESS, line)
        except protocol.ProtocolViolation as err:
            raise ControlClosed(f"{self.peer} sent an unreadable control message: {err}") from None

    def request(self, message: protocol.Message, timeout: float | None = None) -> Any:
        self.send(message)
        return self.recv(timeout)

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()


_TO_HARNESS = protocol.decoder(protocol.ToHarness)
