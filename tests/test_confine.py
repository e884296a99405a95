"""Node processes are confined: a uid of their own, no capabilities, no_new_privs, a PID and a
mount namespace of their own; keys reach each node alone, never through the environment, a
command line or another node's descriptors. Read from /proc as the harness (root) sees it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from emulator_helpers import netns_or_skip, write_topology

from testbed.emu import confine, protocol
from testbed.model import topology
from testbed.run import registry
from testbed.run.harness import Harness

pytestmark = pytest.mark.slow


@pytest.fixture(autouse=True)
def _state(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(registry.STATE_ENV, str(tmp_path / "state"))


def _status(pid: int) -> dict[str, str]:
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        out[key] = value.strip()
    return out


def _ns(pid: int | str, kind: str) -> int:
    return os.stat(f"/proc/{pid}/ns/{kind}").st_ino


def _sockets(pid: int) -> set[str]:
    out = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:"):
            out.add(link)
    return out


@pytest.mark.parametrize("isolation", ["process", "netns"])
def test_nodes_are_unprivileged_and_alone(tmp_path, isolation) -> None:
    if isolation == "netns":
        netns_or_skip()
    elif os.geteuid() != 0:
        pytest.skip("confinement needs root")
    topo_file = write_topology(tmp_path / "chain.yaml")
    with Harness(topology.load(topo_file), topo_file, tmp_path / "run", isolation=isolation) as h:
        uids = set()
        secrets = [k.hex().encode() for k in h.keys.values()] + [s.hex().encode() for s, _ in h.seal_keys.values()]
        for name, child in h.nodes.items():
            pid = child.proc.pid
            st = _status(pid)
            uid = confine.node_uid(h.run_id, h.ids[name])
            assert st["Uid"].split() == [str(uid)] * 4 and st["Gid"].split() == [str(uid)] * 4, name
            assert st["Groups"] == "", name
            for cap in ("CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb"):
                assert int(st[cap], 16) == 0, (name, cap)
            assert st["NoNewPrivs"] == "1", name
            assert st["NSpid"].split()[-1] == "1", name  # pid 1 of a PID namespace of its own
            assert _ns(pid, "pid") != _ns("self", "pid") and _ns(pid, "mnt") != _ns("self", "mnt"), name
            # Its /proc shows its own PID namespace only, and the run's namespaces are out of sight.
            seen = {e for e in os.listdir(f"/proc/{pid}/root/proc") if e.isdigit()}
            assert seen <= {"1", "2", "3"} and "1" in seen, (name, seen)
            assert os.listdir(f"/proc/{pid}/root/run/netns") == [], name
            uids.add(uid)
            assert h.node_isolation[name]["uid"] == uid and h.node_isolation[name]["pid_namespace"], name
            assert (tmp_path / "run" / "images" / name).stat().st_uid == uid, name
        assert len(uids) == len(h.nodes)
        # No key in any process's environment or command line, the zygotes' included.
        for child in [h.broker, *h.nodes.values()]:
            for part in ("environ", "cmdline"):
                data = Path(f"/proc/{child.proc.pid}/{part}").read_bytes()
                assert not any(s in data for s in secrets), (child.name, part)
        for z in (h.zygote, h.reasoning_zygote):
            assert not any(s in Path(f"/proc/{z.proc.pid}/cmdline").read_bytes() for s in secrets)
        # No node holds a descriptor of another's (the zygotes' children inherit what they hold).
        socks = {name: _sockets(c.proc.pid) for name, c in h.nodes.items()}
        names = sorted(socks)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                assert not socks[a] & socks[b], (a, b)
        assert isinstance(h.nodes["u1"].ask(protocol.GetReport(), protocol.Report, 30.0), protocol.Report)


def test_uids_are_apart_per_node_and_per_run() -> None:
    assert confine.node_uid("abcdef", 0) != confine.node_uid("abcdef", 1)
    assert confine.node_uid("abcdef", 0) != confine.node_uid("000001", 0)
    assert min(confine.node_uid("000000", 0), confine.node_uid("ffffff", 65535)) > 65535  # no system account
    assert confine.node_uid("ffffff", 65535) < 2**31


def _in_child(fn) -> dict:
    """``fn()``'s dict, computed in a forked child (whatever it does to itself stays there)."""
    import json

    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            out = json.dumps(fn()).encode()
        except BaseException as err:  # noqa: BLE001 - reported to the parent
            out = json.dumps({"error": repr(err)}).encode()
        os.write(w, out)
        os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as fh:
        data = fh.read()
    os.waitpid(pid, 0)
    return json.loads(data)


def test_without_root_a_node_still_sets_no_new_privs_and_is_not_dumpable() -> None:
    """What a machine that gives no root allows, and what status() then records."""

    def unprivileged() -> dict:
        confine.restrict_unprivileged()
        return confine.status(False, False, False)

    st = _in_child(unprivileged)
    assert st["no_new_privs"] is True and st["dumpable"] is False
    assert st["pid_namespace"] is False and st["mount_namespace"] is False and st["netns"] is False
    assert st["uid"] == os.geteuid()


def test_dropping_privileges_leaves_no_capability_and_no_way_back() -> None:
    if os.geteuid() != 0:
        pytest.skip("dropping to another uid needs root")

    def dropped() -> dict:
        confine.drop_privileges(confine.node_uid("abcdef", 7))
        try:
            os.setuid(0)
            back = True
        except PermissionError:
            back = False
        return {**confine.status(False, False, False), "back_to_root": back}

    st = _in_child(dropped)
    assert st["uid"] == st["gid"] == confine.node_uid("abcdef", 7) and st["groups"] == []
    assert st["capabilities"] == "none" and st["no_new_privs"] and not st["dumpable"]
    assert st["back_to_root"] is False
