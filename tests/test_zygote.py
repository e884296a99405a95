"""The run's two zygotes: relays and the broker forked from the base one, without the agents'
reasoning (clingo) and Pillow; home and the UAVs forked from the reasoning zygote, with them.

What a process has loaded is read from ``/proc/PID/maps``: clingo, Pillow and ssl are
extension modules, so a process that imported them maps their shared libraries.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from emulator_helpers import netns_or_skip, write_topology

from testbed.emu import kernel, protocol
from testbed.errors import KernelError
from testbed.model import topology
from testbed.run import registry
from testbed.run.harness import Harness

pytestmark = pytest.mark.slow


@pytest.fixture(autouse=True)
def _state(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(registry.STATE_ENV, str(tmp_path / "state"))  # this test's own run index


def _maps(pid: int) -> str:
    return Path(f"/proc/{pid}/maps").read_text()


def _ppid(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.mark.parametrize("isolation", ["process", "netns"])
def test_relays_do_not_carry_the_reasoning_home_and_uavs_do(tmp_path, isolation) -> None:
    if isolation == "netns":
        netns_or_skip()
    topo_file = write_topology(tmp_path / "chain.yaml")
    topo = topology.load(topo_file)
    run = tmp_path / "run"
    with Harness(topo, topo_file, run, isolation=isolation) as h:
        base, reasoning = h.zygote.proc.pid, h.reasoning_zygote.proc.pid
        assert _ppid(reasoning) == base
        assert _ppid(h.broker.proc.pid) == base
        assert _ppid(h.nodes["r1"].proc.pid) == base
        assert _ppid(h.nodes["base"].proc.pid) == reasoning
        assert _ppid(h.nodes["u1"].proc.pid) == reasoning

        relay = _maps(h.nodes["r1"].proc.pid)
        assert "clingo" not in relay and "/PIL/" not in relay
        for name in ("base", "u1"):
            maps = _maps(h.nodes[name].proc.pid)
            assert "clingo" in maps and "/PIL/" in maps, name
        for child in [h.broker, *h.nodes.values()]:
            maps = _maps(child.proc.pid)
            assert "/_ssl." not in maps and "libcrypto" not in maps, child.name  # no OpenSSL at all
            # The harness's validated topology arrived pickled: nobody parsed the YAML again.
            assert "yaml/_yaml" not in maps, child.name

        if isolation == "netns":  # each node entered its own namespace
            for name, child in h.nodes.items():
                ns = os.path.join(kernel.NETNS_DIR, h.network.namespace(name))
                assert os.stat(f"/proc/{child.proc.pid}/ns/net").st_ino == os.stat(ns).st_ino, name

        # Lockstep: results do not depend on priorities, so nobody is reniced (only realtime
        # runs put the air before the nodes).
        mine = os.getpriority(os.PRIO_PROCESS, 0)
        for child in [h.broker, *h.nodes.values()]:
            assert os.getpriority(os.PRIO_PROCESS, child.proc.pid) == mine, child.name

        for name in ("r1", "u1"):  # the nodes serve
            assert isinstance(h.nodes[name].ask(protocol.GetReport(), protocol.Report, 30.0), protocol.Report)

        record = json.loads((run / "resources.json").read_text())
        assert {p["label"] for p in record["pids"]} >= {"@zygote", "@zygote-reasoning", "@broker", "base", "r1", "u1"}
        pids = [p["pid"] for p in record["pids"]]
    assert [pid for pid in pids if _running(pid)] == []
    assert all(p.get("removed") for p in json.loads((run / "resources.json").read_text())["pids"])


def test_entering_a_missing_namespace_is_a_one_line_kernel_error_without_pyroute2() -> None:
    name = "tb-no-such-namespace"
    with pytest.raises(KernelError) as err:
        kernel.enter_namespace(name)
    assert str(err.value).startswith(f"open namespace {name}: ") and "\n" not in str(err.value)
    code = "import sys; from testbed.emu import kernel\ntry: kernel.enter_namespace('x')\nexcept Exception: pass\nprint('pyroute2' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_the_node_code_and_the_topology_model_import_neither_pydantic_nor_yaml() -> None:
    # What the base zygote preloads is in every one of a run's processes: the scenario model
    # is msgspec, not pydantic (4.9 MB per node at 100 radios); the harness alone reads YAML.
    probe = (
        "import sys; import testbed.emu.node.runtime, testbed.emu.node.services, testbed.model.topology; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'pydantic', 'pydantic_core', 'yaml', '_yaml'}))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
