"""The UDP sockets of the air: the broker's and every radio's.

Both ask the kernel for a large receive buffer. A process of a run may be off the CPU for a
while (100 radios share two cores), and datagrams that arrive meanwhile beyond the default
buffer (about 200 kB: a few hundred small frames) are dropped by the kernel, silently: the
broker never sees them, so they appear in no counter, only as routing that cannot converge.
"""

from __future__ import annotations

import os
import socket

RECV_BUF = 4 << 20  # bytes asked for; the kernel caps SO_RCVBUF at net.core.rmem_max


def bound_socket(host: str, port: int, recv_buf: int = RECV_BUF) -> socket.socket:
    """A non-blocking UDP socket bound to (host, port), with the largest receive buffer the
    process may have up to ``recv_buf`` (SO_RCVBUFFORCE, which ignores rmem_max, as root)."""
    family = socket.AF_INET6 if ":" in str(host) else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
            if opt is None:
                continue
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, recv_buf)
                break
            except OSError:  # SO_RCVBUFFORCE needs CAP_NET_ADMIN
                continue
        sock.bind((str(host), int(port)))
        sock.setblocking(False)
    except BaseException:
        sock.close()
        raise
    return sock


def kernel_drops(sock: socket.socket) -> int | None:
    """Datagrams the kernel dropped at ``sock`` (its receive buffer was full), from the
    ``drops`` column of /proc/self/net/udp[6] (the process's own network namespace); None
    where that is not readable."""
    inode = os.fstat(sock.fileno()).st_ino
    for table in ("/proc/self/net/udp", "/proc/self/net/udp6"):
        try:
            with open(table) as fh:
                next(fh, None)  # the header
                for line in fh:
                    fields = line.split()
                    if len(fields) > 12 and fields[9] == str(inode):
                        return int(fields[-1])
        except OSError:
            continue
    return None
