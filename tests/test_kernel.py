"""RunNetwork against the real kernel: namespaces, veth pairs, addresses, isolation, teardown.

Needs root and network namespaces; skipped (with the reason) elsewhere.
"""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys

import pytest

from testbed.emu import kernel
from testbed.errors import KernelError
from testbed.run import registry as run_registry

if os.geteuid() != 0:
    pytest.skip("needs root for network namespaces", allow_module_level=True)
_OK, _WHY = kernel.netns_available()
if not _OK:
    pytest.skip(f"network namespaces unavailable: {_WHY}", allow_module_level=True)

pytestmark = pytest.mark.netns


@pytest.fixture
def run(tmp_path, monkeypatch):
    """A fresh run id and registry; afterwards, no namespace of that run may be left."""
    monkeypatch.setenv(run_registry.STATE_ENV, str(tmp_path / "state"))
    run_id = secrets.token_hex(3)
    registry = run_registry.Registry(tmp_path / "run", run_id)
    yield run_id, registry
    left = [ns for ns in kernel.list_namespaces() if ns.startswith(f"tb-{run_id}-")]
    for ns in left:  # never leave debris, even when the test failed
        kernel.delete_namespace(ns)
    registry.close()
    assert not left, f"left behind: {left}"


def _links(namespace: str) -> set[str]:
    from pyroute2 import IPRoute

    with IPRoute(netns=namespace, flags=0) as ipr:
        return {link.get("ifname") for link in ipr.get_links()}


def _addrs(namespace: str) -> set[str]:
    from pyroute2 import IPRoute

    with IPRoute(netns=namespace, flags=0) as ipr:
        return {f"{a.get('address')}/{a['prefixlen']}" for a in ipr.get_addr(family=2)}


def test_netns_available_says_why() -> None:
    ok, reason = kernel.netns_available()
    assert ok and reason


def test_subnet_follows_the_architecture() -> None:
    assert kernel.subnet(0) == ("10.77.0.1", "10.77.0.2")
    assert kernel.subnet(1) == ("10.77.0.5", "10.77.0.6")
    assert kernel.subnet(64) == ("10.77.1.1", "10.77.1.2")
    with pytest.raises(ValueError):
        kernel.subnet(1 << 14)


def test_run_network_creates_and_removes_namespaces_and_veths(run) -> None:
    run_id, registry = run
    with kernel.RunNetwork(run_id, ["base", "r1", "u1"], registry) as net:
        names = {f"tb-{run_id}-{n}" for n in ("@air", "base", "r1", "u1")}
        assert names <= set(kernel.list_namespaces())
        assert net.namespaces[0] == net.air_namespace == f"tb-{run_id}-@air"
        assert _links(net.air_namespace) == {"lo", f"tb{run_id}a0", f"tb{run_id}a1", f"tb{run_id}a2"}
        assert _links(net.namespace("r1")) == {"lo", f"tb{run_id}n1"}
        assert _addrs(net.namespace("r1")) == {"127.0.0.1/8", "10.77.0.6/30"}
        assert "10.77.0.9/30" in _addrs(net.air_namespace)
        assert (net.node_addr("u1"), net.air_addr("u1")) == ("10.77.0.10", "10.77.0.9")
        recorded = json.loads(registry.path.read_text())
        assert {n["name"] for n in recorded["namespaces"]} == names
        assert {v["name"] for v in recorded["veths"]} == {f"tb{run_id}a{i}" for i in range(3)}
    # only this run's: other runs on the machine may create and remove theirs meanwhile
    assert not [n for n in kernel.list_namespaces() if n.startswith(f"tb-{run_id}-")]
    recorded = json.loads(registry.path.read_text())
    assert all(e["removed"] for key in ("namespaces", "veths", "pids") for e in recorded[key])


_RECEIVER = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind((sys.argv[1], int(sys.argv[2])))
s.settimeout(float(sys.argv[3]))
print("bound", flush=True)
try:
    data, peer = s.recvfrom(100)
    print("got", data.decode(), peer[0], flush=True)
except socket.timeout:
    print("nothing", flush=True)
"""

_SENDER = """
import json, socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
out = {}
for target in sys.argv[1:]:
    host, port = target.split(":")
    try:
        s.sendto(b"probe", (host, int(port)))
        out[target] = "sent"
    except OSError as err:
        out[target] = err.errno
print(json.dumps(out))
"""


def _receiver(net, namespace: str, host: str, port: int, timeout: float) -> subprocess.Popen:
    proc = net.spawn(namespace, [sys.executable, "-c", _RECEIVER, host, str(port), str(timeout)],
                     stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "bound"
    return proc


def test_a_node_reaches_the_air_side_but_no_other_node(run) -> None:
    run_id, registry = run
    with kernel.RunNetwork(run_id, ["a", "b"], registry) as net:
        air = _receiver(net, net.air_namespace, "0.0.0.0", 4700, 5.0)
        other = _receiver(net, net.namespace("b"), net.node_addr("b"), 4701, 1.5)
        targets = [f"{net.air_addr('a')}:4700", f"{net.node_addr('b')}:4701", f"{net.air_addr('b')}:4700"]
        sender = net.spawn(net.namespace("a"), [sys.executable, "-c", _SENDER, *targets],
                           stdout=subprocess.PIPE, text=True)
        result = json.loads(sender.communicate(timeout=10)[0])
        assert result[targets[0]] == "sent"
        assert result[targets[1]] == 101 and result[targets[2]] == 101  # ENETUNREACH: no route at all
        assert air.communicate(timeout=10)[0].split() == ["got", "probe", net.node_addr("a")]
        assert other.communicate(timeout=10)[0].strip() == "nothing"

        # even a node that routes everything through the air cannot get past it: no forwarding
        from pyroute2 import IPRoute

        with IPRoute(netns=net.namespace("a"), flags=0) as ipr:
            ipr.route("add", dst="0.0.0.0/0", gateway=net.air_addr("a"))
        other = _receiver(net, net.namespace("b"), net.node_addr("b"), 4701, 1.5)
        sender = net.spawn(net.namespace("a"), [sys.executable, "-c", _SENDER, f"{net.node_addr('b')}:4701"],
                           stdout=subprocess.PIPE, text=True)
        assert json.loads(sender.communicate(timeout=10)[0]) == {f"{net.node_addr('b')}:4701": "sent"}
        assert other.communicate(timeout=10)[0].strip() == "nothing"


def test_an_exception_inside_the_context_removes_everything(run) -> None:
    run_id, registry = run
    with pytest.raises(RuntimeError, match="boom"):
        with kernel.RunNetwork(run_id, ["a", "b"], registry) as net:
            sleeper = net.spawn(net.namespace("a"), [sys.executable, "-c", "import time; time.sleep(60)"])
            raise RuntimeError("boom")
    assert not [ns for ns in kernel.list_namespaces() if ns.startswith(f"tb-{run_id}-")]
    assert sleeper.poll() is not None  # stopped and reaped


def test_a_failure_half_way_removes_what_was_made_and_not_what_was_there(run) -> None:
    run_id, registry = run
    foreign = f"tb-{run_id}-b"
    kernel.create_namespace(foreign)  # someone else's namespace in the way of node b
    try:
        with pytest.raises(KernelError) as err:
            with kernel.RunNetwork(run_id, ["a", "b", "c"], registry):
                pass
        assert "File exists" in err.value.reason and err.value.operation == f"create namespace {foreign}"
        assert [ns for ns in kernel.list_namespaces() if ns.startswith(f"tb-{run_id}-")] == [foreign]
        recorded = json.loads(registry.path.read_text())
        assert all(n["removed"] for n in recorded["namespaces"])
    finally:
        kernel.delete_namespace(foreign)


def test_spawn_checks_its_arguments(run) -> None:
    run_id, registry = run
    with kernel.RunNetwork(run_id, ["a"], registry) as net:
        with pytest.raises(TypeError):
            net.spawn(net.namespace("a"), "echo hi")  # type: ignore[arg-type]
        with pytest.raises(KernelError):
            net.spawn("tb-000000-nope", ["true"])
        with pytest.raises(KernelError):
            kernel.spawn(f"tb-{run_id}-missing", ["true"])
        with pytest.raises(KernelError, match="No such file"):
            net.spawn(net.namespace("a"), ["/nonexistent/program"])
        with pytest.raises(KeyError):
            net.node_addr("zz")


def test_bad_run_ids_and_names_are_refused() -> None:
    with pytest.raises(KernelError):
        kernel.RunNetwork("XYZ", ["a"], None)  # type: ignore[arg-type]
    with pytest.raises(KernelError):
        kernel.RunNetwork("abcdef", ["a", "a"], None)  # type: ignore[arg-type]
    # A radio may be called "air": the air's namespace is "@air", which no radio name can be.
    net = kernel.RunNetwork("abcdef", ["air"], None)  # type: ignore[arg-type]
    assert net.air_namespace == "tb-abcdef-@air" and net.namespace("air") == "tb-abcdef-air"
    with pytest.raises(KernelError):
        kernel.RunNetwork("abcdef", ["../etc"], None)  # type: ignore[arg-type]


def test_deleting_what_is_gone_is_tolerated() -> None:
    name = f"tb-{secrets.token_hex(3)}-gone"
    assert kernel.delete_namespace(name) is False
    assert kernel.delete_link("tbnothere0", name) is False
    assert kernel.delete_link("tbnothere0") is False
    assert kernel.link_exists("lo") and not kernel.link_exists("tbnothere0")
