"""The attack suite (scripts/attack.py): a compromised relay gets nothing accepted, every refusal
is counted by the broker or the receiver, and the mission completes, flood and all."""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import pytest
from emulator_helpers import namespaces_left, netns_or_skip

from testbed.emu.node.attacker import KERNEL_KINDS, KINDS
from testbed.run import mission, registry

pytestmark = pytest.mark.slow
SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "attack.py"
NETWORK_KINDS = [k for k in KINDS if k not in KERNEL_KINDS]


def _script():
    spec = importlib.util.spec_from_file_location("attack_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


attack = _script()


@pytest.fixture(scope="module")
def netns_attack(tmp_path_factory) -> dict:
    netns_or_skip()
    tmp = tmp_path_factory.mktemp("attack")
    old = os.environ.get(registry.STATE_ENV)
    os.environ[registry.STATE_ENV] = str(tmp / "state")  # this module's own run index
    try:
        out = attack.run(tmp / "netns", "netns")
    finally:
        if old is None:
            os.environ.pop(registry.STATE_ENV, None)
        else:
            os.environ[registry.STATE_ENV] = old
    out["run_dir"] = tmp / "netns" / "run"
    return out


def test_the_mission_completes_under_attack_with_over_a_thousand_attempts(netns_attack) -> None:
    assert netns_attack["mission"]["completed"], netns_attack["mission"]
    assert netns_attack["mission"]["crashed"] == []
    assert netns_attack["attempts"] >= 1000
    assert netns_attack["accepted"] == 0
    assert netns_attack["kernel_error"] is None
    assert namespaces_left(netns_attack["run_dir"]) == set()


@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_of_attack_is_tried_and_refused(netns_attack, kind) -> None:
    k = netns_attack["kinds"][kind]
    assert k["attempts"] > 0
    assert k["accepted"] == 0, k
    if kind in NETWORK_KINDS:  # each attempt refused, and counted, exactly once somewhere
        assert k["refused_counted"] == k["attempts"], k
    else:
        assert "ACCEPTED" not in k["outcomes"], k


def test_the_flood_is_held_by_the_air_and_counted(netns_attack) -> None:
    f = netns_attack["flood"]
    assert f["frames"] > 0 and f["air_queue_drops"] > 0
    assert f["air_queue_drops"] < f["frames"]  # the air let its rate through, no more
    assert f["malformed"] >= f["garbage_datagrams"] > 0
    assert f["refused_by_neighbours"] > 0  # the junk that got through was refused


def test_the_compromised_node_was_confined(netns_attack) -> None:
    iso = netns_attack["isolation"]
    assert iso["uid"] != 0 and iso["capabilities"] == "none" and iso["no_new_privs"]
    assert iso["pid_namespace"] and iso["mount_namespace"] and iso["netns"]


def test_in_process_isolation_the_node_is_confined_all_the_same(tmp_path, monkeypatch) -> None:
    if os.geteuid() != 0:
        pytest.skip("PID and mount namespaces and a uid of its own need root")
    monkeypatch.setenv(registry.STATE_ENV, str(tmp_path / "state"))
    out = attack.run(tmp_path / "proc", "process", max_per_kind=150)
    assert out["mission"]["completed"], out["mission"]
    assert out["accepted"] == 0, {k: v for k, v in out["kinds"].items() if v["accepted"]}
    assert all(out["kinds"][k]["attempts"] > 0 for k in KINDS)
    assert out["isolation"]["pid_namespace"] and not out["isolation"]["netns"]


def test_a_mission_without_an_attacker_refuses_nothing(tmp_path, monkeypatch) -> None:
    """No false alarms: the counters the suite adds up stay at zero in an honest run."""
    monkeypatch.setenv(registry.STATE_ENV, str(tmp_path / "state"))
    topo = tmp_path / "attack.yaml"
    topo.write_text(attack.SCENARIO)
    results = mission.run(topo, "aware", "auto", tmp_path / "run")
    assert not results["failed"]
    for name, node in results["nodes"].items():
        refused = {k: v for k, v in node["origin_auth"].items() if not k.endswith("_accepted")}
        assert refused == {}, (name, refused)
        assert not {k for k in node["node_counters"] if "untrusted" in k or k.startswith("bad_")}, name
    glob = results["broker"]["global"]
    assert all(glob.get(c, 0) == 0 for c in ("spoofed", "unauthenticated", "unknown_source", "malformed"))
    tally = attack.tally(results, attack.ATTACKER, set(), tmp_path / "run")
    assert tally["attempts"] == 0


def test_the_tally_counts_what_nobody_refused_as_accepted(tmp_path) -> None:
    """The suite can fail: an attempt without a refusal, a key found, a forged plan taken."""
    (tmp_path / "nodes").mkdir()
    (tmp_path / "nodes" / "u1.jsonl").write_text(json.dumps({"event": "plan_received", "steps": 4242}) + "\n")
    results = {
        "failed": False,
        "nodes": {
            "r1": {"attack": {"kinds": {"forged_tc": {"attempts": 5}, "forged_plan": {"attempts": 2},
                                        "read_other_keys": {"attempts": 3, "accepted": 0, "outcomes": {}}},
                              "candidates": {"/tmp/x": ["d1"]}}},
            "u1": {"origin_auth": {"tc_signature": 3, "plan_signature": 2}},
        },
        "broker": {"global": {}, "radios": {}},
    }
    out = attack.tally(results, "r1", {"d1"}, tmp_path)
    assert out["kinds"]["forged_tc"]["accepted"] == 2
    assert out["kinds"]["read_other_keys"]["accepted"] == 1
    assert out["kinds"]["forged_plan"]["accepted"] == 1  # refused twice, yet one was taken
    assert out["accepted"] == 4
