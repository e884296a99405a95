"""The air's UDP sockets: a large receive buffer, and the kernel's drops made visible."""

from __future__ import annotations

import os
import socket
import time

from testbed.emu import udp


def test_a_full_receive_buffer_drops_are_counted():
    sock = udp.bound_socket("127.0.0.1", 0, recv_buf=4096)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert udp.kernel_drops(sock) == 0
        for _ in range(200):  # nobody reads: the few-kB buffer overflows
            sender.sendto(b"x" * 500, sock.getsockname())
        time.sleep(0.05)
        queued = 0
        while True:
            try:
                sock.recv(2048)
                queued += 1
            except BlockingIOError:
                break
        drops = udp.kernel_drops(sock)
        assert drops is not None and drops > 0 and queued + drops == 200
    finally:
        sender.close()
        sock.close()


def test_sockets_get_a_large_buffer_and_are_non_blocking():
    sock = udp.bound_socket("127.0.0.1", 0)
    try:
        assert not sock.getblocking()
        size = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)  # the kernel reports twice the request
        if os.geteuid() == 0:  # SO_RCVBUFFORCE: whatever net.core.rmem_max says
            assert size >= udp.RECV_BUF
        else:
            assert size >= 200_000
    finally:
        sock.close()
