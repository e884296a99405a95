"""Small helpers every child process of a run uses at start-up."""

from __future__ import annotations

import ctypes
import os
import signal

PR_SET_PDEATHSIG = 1
NODE_NICE = 10  # added to a node's niceness (realtime)
BROKER_NICE = -10  # added to the broker's, where the process may (root; realtime)


def die_with_parent() -> None:
    """Ask the kernel to SIGKILL this process when the harness that started it dies.

    So a SIGKILLed harness leaves no running broker or node; only kernel objects (namespaces)
    can survive it, and those are in the run's registry for ``testbed clean``.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass  # not Linux: the harness's own teardown still applies


def realtime_priority(broker: bool) -> None:
    """Realtime runs: the air before the nodes, so that it keeps up when the nodes have more
    work than the machine has CPU (``testbed.emu.zygote``'s docstring says why)."""
    try:
        os.nice(BROKER_NICE if broker else NODE_NICE)
    except PermissionError:  # not root: the nodes' own niceness still favours the air
        pass
