"""Small helpers every child process of a run uses at start-up."""

from __future__ import annotations

import ctypes
import signal

PR_SET_PDEATHSIG = 1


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
