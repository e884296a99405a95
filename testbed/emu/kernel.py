"""The only module that touches the kernel: network namespaces, veth pairs, addresses.

A small typed wrapper over pyroute2 (``netns.create`` / ``netns.remove`` / ``setns`` and
``IPRoute(netns=...)``). Every failure is a :class:`~testbed.errors.KernelError` carrying the
operation and the kernel's reason.

A run's network (:class:`RunNetwork`, names and addresses fixed by docs/architecture.md):

    tb-<run>-@air                      the air: the broker, and the air end of every veth
      tb<run>a<idx>  10.77.x.y+1/30  ─┐
    tb-<run>-<node>                    │ veth pair, one per radio node (idx = Topology.radios
      tb<run>n<idx>  10.77.x.y+2/30  ─┘ index, the order of ``nodes``)

Nothing of a run lives in the root namespace, so concurrent runs never clash. A node's only
route is its own /30, and IPv4 forwarding is switched off in the air namespace, so a process
in a node namespace can reach the air end of its own veth and nothing else: the broker is
its only way out.

Processes are started inside a namespace by :func:`spawn`: ``subprocess.Popen`` with an
argument list (never a shell) and a ``preexec_fn`` that calls pyroute2's ``setns`` on a
descriptor of the namespace opened beforehand, so the child does nothing between fork and
exec but one ``setns(2)``. Unlike ``ip netns exec`` it needs no extra program and leaves the
mount namespace alone.

Every namespace, veth and process is written to the run's registry
(:class:`testbed.run.registry.Registry`) *before* it is created, so that a SIGKILL at any
point leaves a record for ``testbed clean``. (A process's pid only exists once it is forked:
it is recorded right after ``Popen`` returns; children that must not outlive a killed
harness should also ask for ``PR_SET_PDEATHSIG``, see ``testbed.emu.procutil``.)
"""

from __future__ import annotations

import ctypes
import errno
import functools
import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import IO, Any, Mapping, Protocol, Sequence

from testbed import constants
from testbed.errors import KernelError

logger = logging.getLogger(__name__)

NETNS_DIR = "/var/run/netns"  # where ``ip netns`` and pyroute2 bind-mount named namespaces
AIR = "@air"  # no radio name starts with "@": a radio may be called "air"
PREFIXLEN = 30
MAX_NODES = 1 << 14  # /30 subnets in 10.77.0.0/16
STOP_TIMEOUT_S = 2.0  # SIGTERM grace before SIGKILL in teardown
VETH_GROUP = 77  # interface group of the air ends, for one batched delete in the run's own air namespace
_CLONE_NEWNET = 0x40000000

FileArg = int | IO[Any] | None


class RegistryLike(Protocol):
    """What :class:`RunNetwork` needs of a registry (``testbed.run.registry.Registry``)."""

    def add_namespace(self, name: str) -> None: ...
    def remove_namespace(self, name: str) -> None: ...
    def add_veth(self, name: str, namespace: str | None = None) -> None: ...
    def add_pid(self, pid: int, label: str = "", create_time: float | None = None) -> None: ...
    def remove_pid(self, pid: int) -> None: ...
    def add_planned(self, namespaces: Sequence[str] = (), veths: Sequence[tuple[str, str | None]] = ()) -> None: ...
    def remove_many(self, namespaces: Sequence[str] = (), veths: Sequence[str] = (),
                    pids: Sequence[int] = ()) -> None: ...


# -- errors ------------------------------------------------------------------------------
def _reason(err: BaseException) -> str:
    """The kernel's words for a failure (netlink or OS error)."""
    code = getattr(err, "code", None)  # pyroute2 NetlinkError
    if isinstance(code, int) and code > 0:
        return f"{os.strerror(code)} (errno {code})"
    if isinstance(err, OSError) and err.errno:
        return f"{err.strerror or os.strerror(err.errno)} (errno {err.errno})"
    return str(err) or type(err).__name__


def _errno(err: BaseException) -> int | None:
    code = getattr(err, "code", None)
    if isinstance(code, int) and code > 0:
        return code
    return err.errno if isinstance(err, OSError) else None


def _ipr(namespace: str | None):
    """An IPRoute socket inside ``namespace`` (None: this process's), never creating one.

    The socket is opened after entering the namespace with this thread only (setns), and
    the thread steps back at once: a netlink socket stays bound to the namespace it was
    created in. This avoids pyroute2's forked netns proxy, which we saw hang forever on a
    loaded machine, and costs a few milliseconds instead of a fork.
    """
    from pyroute2 import IPRoute, netns

    if namespace is None:
        return IPRoute()
    if not namespace_exists(namespace):
        raise KernelError(f"open netlink in {namespace}", "no such namespace")
    netns.pushns(namespace)
    try:
        return IPRoute()
    finally:
        netns.popns()


# -- availability ------------------------------------------------------------------------
_PROBE = """
import ctypes, os, sys
libc = ctypes.CDLL(None, use_errno=True)
if libc.unshare(0x40000000) != 0:
    sys.exit('cannot create a network namespace: ' + os.strerror(ctypes.get_errno()))
try:
    from pyroute2 import IPRoute
except ImportError as err:
    sys.exit('pyroute2 is not installed: %s' % err)
try:
    with IPRoute() as ipr:
        ipr.link('add', ifname='probe0', kind='veth', peer={'ifname': 'probe1'})
except Exception as err:
    sys.exit('cannot create a veth pair: %s' % err)
"""


@functools.lru_cache(maxsize=1)
def netns_available() -> tuple[bool, str]:
    """Can this process build a run's network? ``(ok, reason)``, the reason saying why not.

    Needs root, a writable ``/var/run/netns``, and a probe: a short-lived child process
    unshares a new network namespace and creates a veth pair in it. That namespace belongs to
    the child alone and vanishes with it, so the probe can leave nothing behind whatever
    happens to this process. Asked once per process (the probe costs half a second, and a
    batch worker asks before every run).
    """
    if not sys.platform.startswith("linux"):
        return False, f"network namespaces need Linux, this is {sys.platform}"
    if os.geteuid() != 0:
        return False, "not running as root"
    try:
        import pyroute2  # noqa: F401
    except ImportError as err:
        return False, f"pyroute2 is not installed ({err})"
    try:
        os.makedirs(NETNS_DIR, exist_ok=True)
    except OSError as err:
        return False, f"cannot create {NETNS_DIR}: {_reason(err)}"
    if not os.access(NETNS_DIR, os.W_OK):
        return False, f"{NETNS_DIR} is not writable"
    try:
        probe = subprocess.run([sys.executable, "-I", "-c", _PROBE], stdin=subprocess.DEVNULL,
                               capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as err:
        return False, f"namespace probe failed: {err}"
    if probe.returncode != 0:
        lines = (probe.stderr or "").strip().splitlines()
        return False, lines[-1] if lines else f"namespace probe exited with {probe.returncode}"
    return True, "root, network namespaces and veth pairs available"


# -- namespaces --------------------------------------------------------------------------
def list_namespaces() -> list[str]:
    """Named network namespaces (those of ``ip netns list``), sorted."""
    from pyroute2 import netns

    return sorted(netns.listnetns())


def namespace_exists(name: str) -> bool:
    return os.path.exists(os.path.join(NETNS_DIR, name))


def create_namespace(name: str) -> None:
    """Create the named namespace; KernelError if it exists or cannot be made."""
    from pyroute2 import netns

    _check_name(name)
    try:
        netns.create(name)
    except Exception as err:  # pyroute2 raises OSError subclasses or its own errors
        raise KernelError(f"create namespace {name}", _reason(err)) from None


def delete_namespace(name: str) -> bool:
    """Delete the named namespace; False if it was already gone."""
    from pyroute2 import netns

    _check_name(name)
    try:
        netns.remove(name)
    except FileNotFoundError:
        return False
    except Exception as err:
        raise KernelError(f"delete namespace {name}", _reason(err)) from None
    return True


def pids_in_namespaces(names: Sequence[str]) -> dict[str, list[int]]:
    """For each named namespace that exists, the pids of the processes inside it (one /proc scan)."""
    wanted: dict[tuple[int, int], str] = {}
    for name in names:
        try:
            st = os.stat(os.path.join(NETNS_DIR, name))
        except OSError:
            continue
        wanted[(st.st_dev, st.st_ino)] = name
    found: dict[str, list[int]] = {name: [] for name in wanted.values()}
    if not wanted:
        return found
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            st = os.stat(f"/proc/{entry}/ns/net")
        except OSError:
            continue
        name = wanted.get((st.st_dev, st.st_ino))
        if name is not None:
            found[name].append(int(entry))
    return {name: sorted(pids) for name, pids in found.items()}


def _check_name(name: str) -> None:
    if not name or "/" in name or name in (".", "..") or len(name) > 255:
        raise KernelError("namespace name", f"invalid namespace name {name!r}")


# -- links -------------------------------------------------------------------------------
def link_exists(ifname: str, namespace: str | None = None) -> bool:
    """Is there an interface ``ifname`` in ``namespace`` (None: ours)? False if the namespace is gone."""
    if namespace is not None and not namespace_exists(namespace):
        return False
    try:
        with _ipr(namespace) as ipr:
            ipr.link("get", ifname=ifname)
    except FileNotFoundError:
        return False
    except Exception as err:
        if _errno(err) == errno.ENODEV:
            return False
        raise KernelError(f"look up link {ifname}", _reason(err)) from None
    return True


def delete_link(ifname: str, namespace: str | None = None) -> bool:
    """Delete interface ``ifname`` (a veth takes its peer with it); False if already gone."""
    return bool(delete_links([ifname], namespace))


def delete_links(names: Sequence[str], namespace: str | None = None) -> list[str]:
    """Delete the named interfaces of one namespace over one socket; return those that existed."""
    if not names or (namespace is not None and not namespace_exists(namespace)):
        return []
    deleted = []
    try:
        with _ipr(namespace) as ipr:
            for name in names:
                try:
                    ipr.link("del", ifname=name)
                    deleted.append(name)
                except Exception as err:
                    if _errno(err) != errno.ENODEV:
                        raise KernelError(f"delete link {name}", _reason(err)) from None
    except KernelError:
        raise
    except FileNotFoundError:
        return deleted
    except Exception as err:
        raise KernelError(f"open netlink in {namespace}", _reason(err)) from None
    return deleted


def configure(namespace: str, ifname: str, address: str, prefixlen: int) -> None:
    """Inside ``namespace``: loopback up, ``address/prefixlen`` on ``ifname``, ``ifname`` up."""
    try:
        with _ipr(namespace) as ipr:
            _configure(ipr, namespace, ifname, address, prefixlen)
    except KernelError:
        raise
    except Exception as err:
        raise KernelError(f"open netlink in {namespace}", _reason(err)) from None


def _add_veth(ipr: Any, name: str, peer: str, peer_namespace: str) -> None:
    try:
        ipr.link("add", ifname=name, kind="veth", peer={"ifname": peer, "net_ns_fd": peer_namespace})
    except Exception as err:
        raise KernelError(f"create veth {name}/{peer}", _reason(err)) from None


def _configure(ipr: Any, namespace: str, ifname: str, address: str, prefixlen: int, lo: bool = True,
               group: int | None = None) -> None:
    try:
        index = ipr.link("get", ifname=ifname)[0]["index"]
        ipr.addr("add", index=index, address=address, prefixlen=prefixlen)
        if group is None:
            ipr.link("set", index=index, state="up", mtu=VETH_MTU)
        else:
            ipr.link("set", index=index, state="up", group=group, mtu=VETH_MTU)
        if lo:
            ipr.link("set", ifname="lo", state="up")
    except KernelError:
        raise
    except Exception as err:
        raise KernelError(f"configure {ifname} in {namespace}", _reason(err)) from None


# A lockstep window's frames travel to and from the broker as one datagram (a bundle of
# frames, testbed.emu.lockstep): an MTU as large as loopback's keeps bundles unfragmented.
VETH_MTU = 65535


def disable_forwarding(namespace: str) -> None:
    """Switch IPv4 forwarding off in ``namespace`` (a new namespace may inherit it on)."""
    code = "open('/proc/sys/net/ipv4/ip_forward', 'w').write('0')"
    proc = spawn(namespace, [sys.executable, "-I", "-S", "-c", code], stderr=subprocess.PIPE)
    _, err = proc.communicate(timeout=20)
    if proc.returncode != 0:
        lines = err.decode(errors="replace").strip().splitlines()
        raise KernelError(f"disable forwarding in {namespace}", lines[-1] if lines else f"exit {proc.returncode}")


# -- processes ---------------------------------------------------------------------------
def spawn(
    namespace: str,
    argv: Sequence[str],
    *,
    pass_fds: Sequence[int] = (),
    stdin: FileArg = subprocess.DEVNULL,
    stdout: FileArg = None,
    stderr: FileArg = None,
    env: Mapping[str, str] | None = None,
    cwd: str | os.PathLike[str] | None = None,
    text: bool = False,
    start_new_session: bool = False,
) -> subprocess.Popen:
    """Start ``argv`` (a list, no shell) inside the named network namespace.

    The keyword arguments are those of ``subprocess.Popen``; ``close_fds`` is always on, so
    the child inherits only ``pass_fds`` and its standard streams.
    """
    from pyroute2 import netns

    if isinstance(argv, (str, bytes)) or not argv:
        raise TypeError("argv must be a non-empty list of arguments, never a shell string")
    try:
        fd = os.open(os.path.join(NETNS_DIR, namespace), os.O_RDONLY | os.O_CLOEXEC)
    except OSError as err:
        raise KernelError(f"open namespace {namespace}", _reason(err)) from None

    def enter() -> None:  # runs in the child between fork and exec
        netns.setns(fd, flags=0)

    try:
        return subprocess.Popen(list(argv), pass_fds=tuple(pass_fds), preexec_fn=enter, stdin=stdin,
                                stdout=stdout, stderr=stderr, env=dict(env) if env is not None else None,
                                cwd=cwd, close_fds=True, text=text, start_new_session=start_new_session)
    except subprocess.SubprocessError as err:
        raise KernelError(f"enter namespace {namespace}", str(err)) from None
    except OSError as err:
        raise KernelError(f"start {argv[0]} in {namespace}", _reason(err)) from None
    finally:
        os.close(fd)


def enter_namespace(namespace: str) -> None:
    """Move this (single-threaded, freshly forked) process into ``namespace`` for good.

    The libc call itself rather than pyroute2's wrapper of it: every node does this right
    after the fork, and pyroute2 would be 11 MB of modules in each of them for one call.
    """
    try:
        fd = os.open(os.path.join(NETNS_DIR, namespace), os.O_RDONLY | os.O_CLOEXEC)
    except OSError as err:
        raise KernelError(f"open namespace {namespace}", _reason(err)) from None
    try:
        if ctypes.CDLL(None, use_errno=True).setns(fd, _CLONE_NEWNET) != 0:
            raise KernelError(f"enter namespace {namespace}", _reason(OSError(ctypes.get_errno(), "")))
    finally:
        os.close(fd)


def stop_processes(procs: Sequence[subprocess.Popen], timeout: float = STOP_TIMEOUT_S) -> None:
    """SIGTERM every running process, SIGKILL those still alive after ``timeout``; reap all."""
    for proc in procs:
        if proc.poll() is None:
            try:
                proc.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + timeout
    for proc in procs:
        try:
            proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def kill_pids(pids: Sequence[int]) -> None:
    """SIGKILL processes that are not our children (used only on pids found inside our namespaces)."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


# -- a run's network ---------------------------------------------------------------------
def subnet(idx: int) -> tuple[str, str]:
    """(air side, node side) addresses of node ``idx``: the /30 ``10.77.(4i >> 8).(4i & 255)``."""
    if not 0 <= idx < MAX_NODES:
        raise ValueError(f"node index {idx} outside 0..{MAX_NODES - 1}")
    base = idx * 4
    prefix = f"10.77.{base >> 8}."
    return prefix + str((base & 255) + 1), prefix + str((base & 255) + 2)


@dataclass(frozen=True)
class NodeNet:
    """One node's share of a run's network."""

    name: str
    idx: int
    namespace: str
    node_if: str
    air_if: str
    node_addr: str
    air_addr: str
    prefixlen: int = PREFIXLEN


class RunNetwork:
    """A run's namespaces and veth pairs: created in ``__enter__``, removed in ``__exit__``.

    ``nodes`` are the radio names in ``Topology.radios`` order (the index gives the veth
    names and the /30). Every planned namespace and veth is recorded in the registry in one
    write before the first is created. Teardown stops the processes started with
    :meth:`spawn` (SIGTERM, then SIGKILL after 2 s) and any other process left inside the
    run's namespaces, deletes the veths it created (one batched message: their air ends are
    in interface group :data:`VETH_GROUP` inside the run's own air namespace; then one by one
    whatever is left), then the namespaces it created, tolerating what is already gone; it
    runs on exceptions too, including a failure half-way through ``__enter__``.
    """

    def __init__(self, run_id: str, nodes: Sequence[str], registry: RegistryLike) -> None:
        if not constants.RUN_ID_RE.match(run_id):
            raise KernelError("run network", f"run id {run_id!r} is not 6 lowercase hex characters")
        if len(set(nodes)) != len(nodes):
            raise KernelError("run network", "node names are not unique")
        if len(nodes) > MAX_NODES:
            raise KernelError("run network", f"{len(nodes)} nodes, at most {MAX_NODES} fit in 10.77.0.0/16")
        for name in nodes:
            if not constants.NAME_RE.match(name):
                raise KernelError("run network", f"node name {name!r} is not a valid name")
        self.run_id = run_id
        self.registry = registry
        self.air_namespace = f"tb-{run_id}-{AIR}"
        self.nodes: dict[str, NodeNet] = {}
        for idx, name in enumerate(nodes):
            air, node = subnet(idx)
            self.nodes[name] = NodeNet(name, idx, f"tb-{run_id}-{name}", f"tb{run_id}n{idx}",
                                       f"tb{run_id}a{idx}", node, air)
        self._namespaces: list[str] = []  # created (or being created) by us, in order
        self._veths: list[tuple[str, str]] = []  # (air side name, its namespace)
        self._procs: list[subprocess.Popen] = []
        self._closed = False

    # -- lookup ----------------------------------------------------------------------------
    @property
    def namespaces(self) -> list[str]:
        """Every namespace of the run: the air one first."""
        return [self.air_namespace, *(n.namespace for n in self.nodes.values())]

    def namespace(self, name: str) -> str:
        return self._node(name).namespace

    def node_addr(self, name: str) -> str:
        return self._node(name).node_addr

    def air_addr(self, name: str) -> str:
        return self._node(name).air_addr

    def _node(self, name: str) -> NodeNet:
        try:
            return self.nodes[name]
        except KeyError:
            raise KeyError(f"no node {name!r} in run {self.run_id}") from None

    # -- life cycle --------------------------------------------------------------------------
    def __enter__(self) -> "RunNetwork":
        try:
            self._create()
        except BaseException:
            self.close(quiet=True)
            raise
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close(quiet=exc_type is not None)

    def _create(self) -> None:
        # everything is recorded, in one write, before anything is created
        self.registry.add_planned(self.namespaces, [(n.air_if, self.air_namespace) for n in self.nodes.values()])
        self._new_namespace(self.air_namespace)
        disable_forwarding(self.air_namespace)
        with self._netlink(self.air_namespace) as air:
            air.link("set", ifname="lo", state="up")
            for node in self.nodes.values():
                self._new_namespace(node.namespace)
                self.registry.add_veth(node.air_if, self.air_namespace)
                self._veths.append((node.air_if, self.air_namespace))
                _add_veth(air, node.air_if, node.node_if, node.namespace)
                _configure(air, self.air_namespace, node.air_if, node.air_addr, node.prefixlen, lo=False,
                           group=VETH_GROUP)
                with self._netlink(node.namespace) as ipr:
                    _configure(ipr, node.namespace, node.node_if, node.node_addr, node.prefixlen)
        logger.debug("run %s: %d namespaces and %d veth pairs up", self.run_id, len(self._namespaces),
                     len(self._veths))

    @staticmethod
    def _netlink(namespace: str) -> Any:
        try:
            return _ipr(namespace)
        except Exception as err:
            raise KernelError(f"open netlink in {namespace}", _reason(err)) from None

    def _new_namespace(self, name: str) -> None:
        self.registry.add_namespace(name)  # recorded first: a SIGKILL right now still leaves a record
        try:
            create_namespace(name)
        except KernelError:
            self.registry.remove_namespace(name)  # not created, so not ours (it may be someone else's)
            raise
        self._namespaces.append(name)

    def spawn(self, namespace: str, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen:
        """:func:`spawn` inside one of this run's namespaces; the process is recorded and
        stopped at teardown if still running."""
        if namespace not in self.namespaces:
            raise KernelError(f"enter namespace {namespace}", f"not a namespace of run {self.run_id}")
        proc = spawn(namespace, argv, **kwargs)
        self._procs.append(proc)
        self.registry.add_pid(proc.pid, f"{namespace}: {os.path.basename(argv[0])}")
        return proc

    def _delete_veths(self) -> None:
        """Delete our veths: first in one batch (every air end is in :data:`VETH_GROUP`, inside
        the run's own air namespace, which holds nothing else: one message instead of one
        RCU-synchronised delete per veth), then one by one whatever is still there."""
        if not self._veths:
            return
        if self.air_namespace in self._namespaces and namespace_exists(self.air_namespace):
            try:
                with _ipr(self.air_namespace) as air:
                    air.link("del", group=VETH_GROUP)
            except Exception as err:  # nothing in the group, or an old kernel: fall back below
                logger.debug("batched veth delete in %s: %s", self.air_namespace, _reason(err))
        by_ns: dict[str, list[str]] = {}
        for ifname, ns in self._veths:
            by_ns.setdefault(ns, []).append(ifname)
        for ns, names in by_ns.items():
            delete_links(names, ns)
        self.registry.remove_many(veths=[node.air_if for node in self.nodes.values()])

    def close(self, quiet: bool = False) -> None:
        """Tear down (idempotent). Raises KernelError after trying everything, unless ``quiet``."""
        if self._closed:
            return
        self._closed = True
        failures: list[KernelError] = []
        stop_processes(self._procs)
        self.registry.remove_many(pids=[proc.pid for proc in self._procs])
        for ns, stray in pids_in_namespaces(self._namespaces).items():  # anything else left inside
            if stray:
                logger.warning("run %s: killing processes %s left in %s", self.run_id, stray, ns)
                kill_pids(stray)
        try:
            self._delete_veths()
        except KernelError as err:
            failures.append(err)
        kept = set()
        for ns in reversed(self._namespaces):
            try:
                delete_namespace(ns)
            except KernelError as err:
                failures.append(err)
                kept.add(ns)
        # planned but never created (a failure half-way) is not there either
        self.registry.remove_many(namespaces=[ns for ns in self.namespaces if ns not in kept])
        if failures:
            for err in failures:
                logger.error("run %s teardown: %s", self.run_id, err)
            if not quiet:
                raise failures[0]
