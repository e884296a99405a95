"""Confinement of a node process: its own PID and mount namespaces, no privileges.

:mod:`testbed.emu.kernel` owns the kernel objects of a run's network; this module owns the
credentials and namespaces of one process. A zygote forks each node as the first process
(pid 1) of a PID namespace of its own (:func:`new_pid_namespace`); the child then takes a
private mount namespace with a ``/proc`` of that PID namespace and no ``/run/netns``
(:func:`private_mounts`), opens its sockets and its files, and gives up root for good
(:func:`drop_privileges`): an unprivileged uid of its own, no supplementary groups, every
capability gone (bounding set included), ``no_new_privs``, not dumpable. It then sees no
other process of the run, cannot signal or ptrace one, and cannot enter another namespace.

Without root none of the namespaces can be made: the node keeps its user and only sets
``no_new_privs`` and non-dumpable. :func:`status` says what the process actually got
(``results.json`` records it per node).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
from typing import Any, Iterator

CLONE_NEWNS = 0x00020000
CLONE_NEWPID = 0x20000000
MS_NOSUID, MS_NODEV, MS_NOEXEC = 0x2, 0x4, 0x8
MS_BIND, MS_REC, MS_PRIVATE = 0x1000, 0x4000, 0x40000
MNT_DETACH = 0x2
PR_SET_DUMPABLE = 4
PR_CAPBSET_DROP = 24
PR_SET_NO_NEW_PRIVS = 38
PR_CAP_AMBIENT, PR_CAP_AMBIENT_CLEAR_ALL = 47, 4
_LINUX_CAPABILITY_VERSION_3 = 0x20080522
NETNS_DIR = "/run/netns"

_libc: Any = None


class ConfineError(OSError):
    """A confinement step that should have worked did not (the process must not go on)."""


def _c() -> Any:
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(None, use_errno=True)
    return _libc


def _check(ret: int, what: str) -> None:
    if ret != 0:
        err = ctypes.get_errno()
        raise ConfineError(err, f"{what}: {os.strerror(err)}")


def privileged() -> bool:
    return os.geteuid() == 0


# -- in the zygote ----------------------------------------------------------------------------
@contextlib.contextmanager
def new_pid_namespace() -> Iterator[bool]:
    """Within the block, the next process this (single-threaded) process forks is pid 1 of a
    new PID namespace; afterwards its children are born in its own again. Yields whether it
    could (root only)."""
    if not privileged():
        yield False
        return
    own = os.open("/proc/self/ns/pid", os.O_RDONLY | os.O_CLOEXEC)
    try:
        if _c().unshare(CLONE_NEWPID) != 0:
            yield False
            return
        try:
            yield True
        finally:  # back to our own: a second fork into that namespace would be its second process
            _check(_c().setns(own, CLONE_NEWPID), "setns back to the zygote's PID namespace")
    finally:
        os.close(own)


# -- in the node, before it serves ------------------------------------------------------------
def private_mounts() -> bool:
    """A mount namespace of this process's own: nothing it mounts is seen outside, ``/proc``
    shows its PID namespace only, and the run's named network namespaces are gone from view
    (their bind mounts detached here, so that they do not outlive their namespaces)."""
    if not privileged():
        return False
    libc = _c()
    _check(libc.unshare(CLONE_NEWNS), "unshare a mount namespace")
    _check(libc.mount(None, b"/", None, MS_REC | MS_PRIVATE, None), "make / private")
    if os.getpid() == 1:  # in a PID namespace of its own: a /proc of it
        _check(libc.mount(b"proc", b"/proc", b"proc", MS_NOSUID | MS_NODEV | MS_NOEXEC, None), "mount /proc")
    netns = os.path.realpath(NETNS_DIR).encode()
    if os.path.isdir(netns):
        libc.umount2(netns, MNT_DETACH)  # EINVAL if it is no mount point: covered below anyway
        _check(libc.mount(b"tmpfs", netns, b"tmpfs", MS_NOSUID | MS_NODEV | MS_NOEXEC, b"size=4k,mode=0555"),
               "hide the named network namespaces")
    return True


def expose(paths: list[str]) -> list[str]:
    """Make ``paths`` reachable by any user in this mount namespace (root, before dropping):
    where a directory on the way is closed to others (``/root`` holding the interpreter,
    pytest's ``/tmp/pytest-of-root``), cover it here with a tmpfs that holds only the way on,
    bind-mounted from the real one. Nothing changes outside; what else the closed directory
    held stays out of sight. Returns the directories covered."""
    tree: dict[str, Any] = {}
    for p in paths:
        if os.path.isabs(p) and os.path.exists(p):
            node = tree
            for part in os.path.realpath(p).split(os.sep)[1:]:
                node = node.setdefault(part, {})
    covered: list[str] = []
    _expose(os.sep, tree, covered)
    return covered


def _expose(path: str, children: dict[str, Any], covered: list[str]) -> None:
    if children and not os.stat(path).st_mode & 0o001:  # others may not pass through it
        fds = {name: os.open(os.path.join(path, name), os.O_PATH | os.O_CLOEXEC) for name in children}
        try:
            _check(_c().mount(b"tmpfs", path.encode(), b"tmpfs", MS_NOSUID | MS_NODEV, b"size=16k,mode=0755"),
                   f"cover {path}")
            for name, fd in fds.items():
                target = os.path.join(path, name)
                if os.path.isdir(f"/proc/self/fd/{fd}"):
                    os.mkdir(target)
                else:
                    open(target, "x").close()
                _check(_c().mount(f"/proc/self/fd/{fd}".encode(), target.encode(), None, MS_BIND | MS_REC, None),
                       f"bind {target}")
        finally:
            for fd in fds.values():
                os.close(fd)
        covered.append(path)
    for name, sub in children.items():
        _expose(os.path.join(path, name), sub, covered)


def close_other_fds(keep: list[int]) -> None:
    """Close every descriptor but stdin, stdout, stderr and ``keep``: a zygote's children
    inherit what it had open, which may be another child's channel."""
    high = 3
    for fd in sorted(set(keep)):
        if fd > high:
            os.closerange(high, fd)
        high = max(high, fd + 1)
    os.closerange(high, os.sysconf("SC_OPEN_MAX") if os.sysconf("SC_OPEN_MAX") > 0 else 4096)


def node_uid(run_id: str, index: int) -> int:
    """The uid of node ``index`` of run ``run_id``: its own, unused by any account (far above
    the system's ranges), and different for concurrent runs but by chance (1 in 4000)."""
    return 1_000_000 + (int(run_id, 16) % 4000) * 65536 + index


def drop_privileges(uid: int) -> None:
    """Become ``uid`` (and gid ``uid``) with no capability left and no way to regain one."""
    libc = _c()
    last = _last_cap()
    os.setgroups([])
    for cap in range(last + 1):  # before the uid changes: dropping needs CAP_SETPCAP
        _check(libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0), f"drop capability {cap} from the bounding set")
    libc.prctl(PR_CAP_AMBIENT, PR_CAP_AMBIENT_CLEAR_ALL, 0, 0, 0)
    _check(libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0), "set no_new_privs")
    os.setresgid(uid, uid, uid)
    os.setresuid(uid, uid, uid)  # clears the permitted and effective sets
    _clear_capabilities()  # and the inheritable one, which a uid change keeps
    _check(libc.prctl(PR_SET_DUMPABLE, 0, 0, 0, 0), "make the process non-dumpable")
    if os.getuid() != uid or os.geteuid() != uid:
        raise ConfineError(0, f"still uid {os.geteuid()} after dropping to {uid}")


def restrict_unprivileged() -> None:
    """What a process that is not root can still do to itself."""
    libc = _c()
    _check(libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0), "set no_new_privs")
    _check(libc.prctl(PR_SET_DUMPABLE, 0, 0, 0, 0), "make the process non-dumpable")


def _last_cap() -> int:
    try:
        with open("/proc/sys/kernel/cap_last_cap") as fh:
            return int(fh.read())
    except (OSError, ValueError):
        return 40


class _CapHeader(ctypes.Structure):
    _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]


class _CapData(ctypes.Structure):
    _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32), ("inheritable", ctypes.c_uint32)]


def _clear_capabilities() -> None:
    header = _CapHeader(_LINUX_CAPABILITY_VERSION_3, 0)
    data = (_CapData * 2)()
    _check(_c().capset(ctypes.byref(header), data), "clear every capability")


# -- what it got ------------------------------------------------------------------------------
def status(netns: bool, pid_namespace: bool, mount_namespace: bool) -> dict[str, Any]:
    """The confinement this process has, read back from the kernel where it can be."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                fields[key] = value.strip()
    except OSError:
        pass
    caps = {k: int(fields.get(k, "0") or "0", 16) for k in ("CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb")}
    return {
        "uid": os.geteuid(),
        "gid": os.getegid(),
        "groups": os.getgroups(),
        "netns": netns,
        "pid_namespace": pid_namespace and os.getpid() == 1,
        "mount_namespace": mount_namespace,
        "capabilities": "none" if not any(caps.values()) else {k: hex(v) for k, v in caps.items()},
        "no_new_privs": fields.get("NoNewPrivs") == "1",
        "dumpable": _c().prctl(3, 0, 0, 0, 0) == 1,  # PR_GET_DUMPABLE
    }
