"""A run: everything one mission needs, created in ``__enter__`` and torn down in ``__exit__``.

The harness creates the run directory, the network (namespaces and veth pairs, or nothing in
process isolation), the broker and one node process per radio, each with its own control
channel. It records every resource in the run's registry *before* creating it, so that
``testbed clean`` can remove exactly what a killed harness left. The step clock
(:mod:`testbed.run.stepper`) then drives the mission through this object.
"""

from __future__ import annotations

import logging
import os
import pickle
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from testbed import constants
from testbed.emu import confine, kernel, protocol
from testbed.emu.control import ControlClosed, SyncControl
from testbed.emu.zygote import ForkedProcess, Zygote
from testbed.errors import InputError, ReportedError, RunError
from testbed.model.topology import Topology
from testbed.net import origin
from testbed.run import registry, rundir

logger = logging.getLogger(__name__)

BROKER_PORT, NODE_PORT = 4700, 4701
START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 2.0
LAST_WORDS_S = 0.2  # a stopped child's channel: what is in it is there already
_closing = 0  # harnesses of this process that are tearing their runs down (see closing())


def closing() -> bool:
    """True while a harness of this process tears its run down (namespaces, processes): an
    interrupt raised then would leave part of it behind, so a batch worker's stop signal lets
    the teardown finish (testbed.run.runs)."""
    return _closing > 0


@dataclass
class Child:
    """A broker or node process and its control channel: the harness's handle on it."""

    name: str
    proc: ForkedProcess
    control: SyncControl
    stderr_path: Path

    def alive(self) -> bool:
        return self.proc.poll() is None

    def send(self, message: protocol.Message) -> None:
        try:
            self.control.send(message)
        except ControlClosed as err:
            raise RunError(f"{self.name}: {err}{self.stderr_tail()}") from None

    def recv(self, timeout: float | None, action: bool = False) -> Any:
        """The next answer; an :class:`~testbed.emu.protocol.Error` is a ReportedError. Unless an
        ``action`` is awaited, an Action is a realtime agent's late answer: skipped."""
        try:
            reply = self.control.recv(timeout)
            while isinstance(reply, protocol.Action) and not action:
                reply = self.control.recv(timeout)
        except (ControlClosed, TimeoutError) as err:
            raise RunError(f"{self.name}: {err}{self.stderr_tail()}") from None
        if isinstance(reply, protocol.Error):
            raise ReportedError(f"{self.name}: {reply.message}")
        return reply

    def last_words(self) -> str | None:
        """What a child that has stopped said last, if that was an error (a node that hit a bug
        says so before it stops, testbed.emu.node.__main__.fail_loudly); None if it said nothing."""
        words = None
        try:
            while True:  # its messages to the end of the channel: it writes nothing more
                reply = self.control.recv(LAST_WORDS_S)
                if isinstance(reply, protocol.Error):
                    words = reply.message
        except (ControlClosed, TimeoutError):
            return words

    def ask(self, message: protocol.Message, kind: type, timeout: float | None = 60.0) -> Any:
        """Send ``message`` and return the answer, which must be a ``kind``."""
        self.send(message)
        return self.expect(kind, timeout)

    def expect(self, kind: type, timeout: float | None) -> Any:
        """The next answer, which must be a ``kind``."""
        reply = self.recv(timeout, action=kind is protocol.Action)
        if not isinstance(reply, kind):
            raise RunError(f"{self.name}: expected {kind.__name__}, got {type(reply).__name__}")
        return reply

    def stderr_tail(self) -> str:
        try:
            lines = self.stderr_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return f" (last stderr line: {lines[-1].strip()})" if lines else ""


@dataclass
class Harness:
    topo: Topology
    topology_file: Path
    out: Path
    strategy: str = "aware"
    isolation: str = "auto"  # auto | netns | process
    agents: bool = True
    replanning: str = constants.DEFAULT_REPLANNING  # isolated | share | joint
    attack: dict[str, Any] | None = None  # scripts/attack.py: {"node": relay, ...} runs its attacker code
    isolation_used: str = field(init=False, default="")
    isolation_reason: str = field(init=False, default="")
    run_id: str = field(init=False, default_factory=lambda: secrets.token_hex(3))
    broker: Child | None = field(init=False, default=None)
    nodes: dict[str, Child] = field(init=False, default_factory=dict)
    keys: dict[str, bytes] = field(init=False, default_factory=dict)
    seal_keys: dict[str, tuple[bytes, bytes]] = field(init=False, default_factory=dict)  # (seed, public)
    ids: dict[str, int] = field(init=False, default_factory=dict)
    node_isolation: dict[str, dict[str, Any]] = field(init=False, default_factory=dict)
    boots: dict[str, int] = field(init=False, default_factory=dict)  # node -> times restarted
    _stack: ExitStack = field(init=False, default_factory=ExitStack)
    network: Any = field(init=False, default=None)
    registry: Any = field(init=False, default=None)
    zygote: Any = field(init=False, default=None)
    reasoning_zygote: Any = field(init=False, default=None)

    # -- set-up --------------------------------------------------------------------------
    def __enter__(self) -> "Harness":
        try:
            self._choose_isolation()
            rundir.create(self.out)
            shutil.copyfile(self.topology_file, self.out / "topology.yaml")
            self.registry = registry.Registry(self.out, self.run_id)
            self._stack.callback(self.registry.close)
            self.ids = {name: i for i, name in enumerate(self.topo.radios)}
            self.keys = {name: secrets.token_bytes(32) for name in self.topo.radios}
            self.seal_keys = {name: origin.new_keypair() for name in self.topo.radios}
            self._start_zygote()  # it imports the node code while the network is built
            if self.isolation_used == "netns":
                self.network = self._stack.enter_context(
                    kernel.RunNetwork(self.run_id, list(self.topo.radios), self.registry)
                )
            self._start_reasoning_zygote()
            self._stack.callback(self._stop_children)
            self._start_broker()
            self._start_nodes()
        except BaseException:
            self._close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._close()

    def _close(self) -> None:
        global _closing
        _closing += 1
        try:
            self._stack.close()
        finally:
            _closing -= 1

    def _choose_isolation(self) -> None:
        if self.isolation == "process":
            self.isolation_used, self.isolation_reason = "process", "requested"
            return
        ok, reason = kernel.netns_available()
        if self.isolation == "netns" and not ok:
            raise InputError(f"--isolation netns: network namespaces are not available here ({reason})")
        if self.isolation == "auto":
            self.isolation_used = "netns" if ok else "process"
            self.isolation_reason = "namespaces available" if ok else reason
        else:
            self.isolation_used = self.isolation
            self.isolation_reason = "requested"

    def _start_zygote(self) -> None:
        """The process that preloads the node code once and forks every child of the run."""
        parent_sock, child_sock = socket.socketpair()
        argv = [sys.executable, "-P", "-m", "testbed.emu.zygote", "--control-fd", str(child_sock.fileno()),
                "--topology", str(self.out / "topology.yaml")]
        with open(self.out / "nodes" / f"{constants.ZYGOTE}.stderr", "wb") as err:
            try:
                proc = subprocess.Popen(argv, pass_fds=(child_sock.fileno(),), stdin=subprocess.PIPE,
                                        stdout=subprocess.DEVNULL, stderr=err, env=same_code_env())
            finally:
                child_sock.close()
        # The model this harness validated, so that the zygote (and every node) needs no YAML
        # parser: 0.7 MB less in each process.
        try:
            assert proc.stdin is not None
            proc.stdin.write(pickle.dumps(self.topo))
            proc.stdin.close()
        except BrokenPipeError:  # it died at once: the first spawn reports it
            pass
        self.registry.add_pid(proc.pid, constants.ZYGOTE)
        self.zygote = Zygote(proc, parent_sock)
        self._stop_at_exit(self.zygote)

    def _start_reasoning_zygote(self) -> None:
        """The second-level zygote, forked from the first, that adds the agents' reasoning
        (clingo) and Pillow and forks home and the UAVs: relays never hold those pages. It
        imports while the broker and the relays start; it exits when its channel closes."""
        parent_sock, child_sock = socket.socketpair()
        label = constants.REASONING_ZYGOTE
        try:
            proc = self.zygote.spawn(label, "zygote", None, child_sock, str(self.out / "nodes" / f"{label}.stderr"))
        except OSError as err:
            raise RunError(f"cannot start {label}: {err}") from None
        finally:
            child_sock.close()
        self.registry.add_pid(proc.pid, label)
        self.reasoning_zygote = Zygote(proc, parent_sock)
        self._stop_at_exit(self.reasoning_zygote)

    def _stop_at_exit(self, zygote: Zygote) -> None:
        """At teardown: close the zygote's channel (it exits then), kill it if it lingers."""

        def stop() -> None:
            zygote.close()
            try:
                zygote.proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                zygote.proc.kill()
                zygote.proc.wait()
            self.registry.remove_pid(zygote.proc.pid)

        self._stack.callback(stop)

    def _reasons(self, name: str) -> bool:
        """Home plans, UAVs reason and take pictures: forked from the reasoning zygote."""
        return name == self.topo.home.name or name in self.topo.uav_names

    def _spawn(self, name: str, module: str, namespace: str | None) -> Child:
        """Fork a child of the run; ``name`` is a radio's, or an ``@`` name of the emulator's."""
        parent_sock, child_sock = socket.socketpair()
        stderr_path = self.out / "nodes" / f"{name}.stderr"
        zygote = self.reasoning_zygote if module == "node" and self._reasons(name) else self.zygote
        try:
            proc = zygote.spawn(name, module, namespace, child_sock, str(stderr_path))
        except OSError as err:
            raise RunError(f"cannot start {name}: {err}") from None
        finally:
            child_sock.close()
        self.registry.add_pid(proc.pid, name)
        return Child(name, proc, SyncControl(parent_sock, name), stderr_path)

    def _start_broker(self) -> None:
        netns = self.isolation_used == "netns"
        self.broker = self._spawn(constants.BROKER, "broker", self.network.air_namespace if netns else None)
        radio = self.topo.radio
        config = protocol.BrokerConfig(
            bind=("0.0.0.0", BROKER_PORT) if netns else ("127.0.0.1", 0),
            radios={
                name: protocol.RadioEntry(
                    self.ids[name], self.keys[name].hex(), (self.network.node_addr(name), NODE_PORT) if netns else None
                )
                for name in self.topo.radios
            },
            range=radio.range,
            bandwidth_kbps=radio.bandwidth_kbps,
            delay_ms=radio.delay_ms,
            loss=radio.loss,
            loss_edge=radio.loss_edge,
            queue_kb=radio.queue_kb,
            seed=self.topo.seed,
            mode=self.topo.clock.mode,
            time_scale=self.topo.clock.time_scale,
            log=str(self.out / "nodes" / f"{constants.BROKER}.jsonl"),
        )
        reply = self.broker.ask(config, protocol.Ready, START_TIMEOUT_S)
        self.broker_addr = tuple(reply.addr)

    def _start_nodes(self) -> None:
        netns = self.isolation_used == "netns"
        spawned = {}
        # relays first: the reasoning zygote is still importing while they fork
        for name in sorted(self.topo.radios, key=self._reasons):
            ns = self.network.namespace(name) if netns else None
            spawned[name] = self._spawn(name, "node", ns)
        self.nodes = children = {name: spawned[name] for name in self.topo.radios}
        public = {name: pair[1].hex() for name, pair in self.seal_keys.items()}
        attacked = self.attack.get("node") if self.attack else None
        if attacked is not None and attacked not in children:
            raise InputError(f"attack: no node {attacked!r} in scenario {self.topo.name}")
        for name, child in children.items():
            attack = None
            if name == attacked:  # what a compromised node could learn by looking (pids: stronger)
                attack = {**(self.attack or {}), "pids": {n: c.proc.pid for n, c in children.items()},
                          "broker_pid": self.broker.proc.pid if self.broker else None, "harness_pid": os.getpid(),
                          "zygote_pid": self.zygote.proc.pid}
            child.send(self._node_config(name, public, attack))
        addrs = {}
        for name, child in children.items():
            ready = child.expect(protocol.Ready, START_TIMEOUT_S)
            addrs[name] = ready.addr
            self.node_isolation[name] = dict(ready.isolation)
        if not netns:
            self.broker.ask(protocol.Register(addrs), protocol.Registered, START_TIMEOUT_S)

    def _node_config(self, name: str, public: dict[str, str], attack: dict[str, Any] | None = None,
                     start_t: float = 0.0, start_step: int = 0, boot: int = 0) -> protocol.NodeConfig:
        netns = self.isolation_used == "netns"
        return protocol.NodeConfig(
            name=name,
            ids=self.ids,
            key=self.keys[name].hex(),
            broker=(self.network.air_addr(name), BROKER_PORT) if netns else self.broker_addr,
            bind=(self.network.node_addr(name), NODE_PORT) if netns else ("127.0.0.1", 0),
            run_dir=str(self.out.resolve()),
            isolation=self.isolation_used,
            mode=self.topo.clock.mode,
            strategy=self.strategy,
            agents=self.agents,
            replanning=self.replanning,
            seal_seed=self.seal_keys[name][0].hex(),
            public_keys=public,
            uid=confine.node_uid(self.run_id, self.ids[name]),
            attack=attack,
            start_t=start_t,
            start_step=start_step,
            boot=boot,
        )

    def restart(self, name: str, step: int, start_t: float) -> Child:
        """Kill node ``name``'s process (if it still runs) and start a fresh one in its place.

        The new process has only what a node is given at start: its configuration and keys
        (the same radio, address and namespace), its timeline starting at ``start_t``
        (emulated seconds: the start of ``step``), and its own stored files. The
        broker learns its address again. Briefing it is the step clock's job.
        """
        old = self.nodes[name]
        if old.proc.poll() is None:
            old.proc.kill()
            try:
                old.proc.wait(START_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                raise RunError(f"{name}: did not die within {START_TIMEOUT_S:.0f} s of SIGKILL") from None
        old.control.close()
        self.registry.remove_pid(old.proc.pid)
        self.boots[name] = self.boots.get(name, 0) + 1
        ns = self.network.namespace(name) if self.isolation_used == "netns" else None
        child = self.nodes[name] = self._spawn(name, "node", ns)
        public = {n: pair[1].hex() for n, pair in self.seal_keys.items()}
        child.send(self._node_config(name, public, start_t=start_t, start_step=step, boot=self.boots[name]))
        ready = child.expect(protocol.Ready, START_TIMEOUT_S)
        self.node_isolation[name] = dict(ready.isolation)
        assert self.broker is not None
        # Also in netns (the same address): the broker then counts its frames from scratch.
        self.broker.ask(protocol.Register({name: ready.addr}), protocol.Registered, START_TIMEOUT_S)
        return child

    # -- talking to children ----------------------------------------------------------------
    def children(self) -> list[Child]:
        """The broker and every node, the broker first."""
        return [c for c in [self.broker, *self.nodes.values()] if c is not None]

    # -- teardown ------------------------------------------------------------------------
    def _stop_children(self) -> None:
        """Ask every child to stop, then terminate and kill what is left: within a few seconds."""
        children = [c for c in [*self.nodes.values(), self.broker] if c is not None]
        for child in children:
            if child.proc.poll() is None:
                try:
                    child.control.send(protocol.Stop())
                except ControlClosed:
                    pass
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for child in children:
                remaining = deadline - time.monotonic()
                if child.proc.poll() is None and remaining > 0:
                    try:
                        child.proc.wait(remaining)
                    except subprocess.TimeoutExpired:
                        pass
            for child in children:
                if child.proc.poll() is None:
                    child.proc.send_signal(sig)
            deadline = time.monotonic() + 1.0
        for child in children:
            try:
                child.proc.wait(1.0)
            except subprocess.TimeoutExpired:
                logger.warning("%s (pid %d) did not exit", child.name, child.proc.pid)
                continue
            child.control.close()
            self.registry.remove_pid(child.proc.pid)
        self.nodes, self.broker = {}, None


def same_code_env() -> dict[str, str]:
    """The environment of the zygote, so that every node runs the very code this harness runs.

    ``python -m`` puts the current directory first on ``sys.path``: started from inside
    another checkout, the nodes would import its ``testbed``, ``agent`` and ``asp`` beside
    this harness's own. The zygote is started with ``-P`` (no such entry), and the folder
    this ``testbed`` was imported from goes first on its ``PYTHONPATH`` unless it is a
    site directory anyway."""
    import site

    import testbed

    root = str(Path(testbed.__file__).resolve().parents[1])
    env = dict(os.environ)
    sites = {str(Path(p).resolve()) for p in (*site.getsitepackages(), site.getusersitepackages())}
    if root not in sites:
        env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    return env
