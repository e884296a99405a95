"""Plan exchange and joint replanning in the emulator (issue 13): plans travel as routed
packets of the mission class between the UAV nodes, over the relays when the UAVs are apart.

The held-out home outage: both agents explain it as break(base), replan, and in ``joint``
mode u1 (the smallest name) plans for both, u2 adopts its part; in ``isolated`` mode nobody
tells anybody anything. Every plan heard was sent by a UAV that logged it shared.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from emulator_helpers import events

from testbed.model import topology
from testbed.report.diagnoses import audit
from testbed.run import mission

pytestmark = pytest.mark.slow
SCENARIO = Path(__file__).resolve().parent.parent / "topologies" / "heldout" / "home-outage.yaml"


def _logs(run: Path) -> dict[str, list[dict]]:
    out = {}
    for u in ("u1", "u2"):
        out[u] = [json.loads(line) for line in (run / "nodes" / f"{u}.jsonl").read_text().splitlines()]
    return out


@pytest.mark.parametrize("mode", ["isolated", "joint"])
def test_home_outage_with_and_without_plan_exchange(tmp_path, mode):
    run = tmp_path / mode
    results = mission.run(SCENARIO, "aware", "process", run, replanning=mode)
    assert not results["failed"], results.get("error")
    assert results["replanning"] == mode
    topo = topology.load(SCENARIO)
    logs = _logs(run)
    for u in ("u1", "u2"):
        assert any("hpd(break(base),9)" in (d["explanation"] or []) for d in events(run, u, "diagnosis")), u
    assert audit(topo, logs, results["tracks"]).wrong == ()
    heard = {u: events(run, u, "plan_heard") for u in ("u1", "u2")}
    if mode == "isolated":
        assert not any(heard.values())
        assert not events(run, "u1", "plan_shared") and not events(run, "u1", "joint_plan")
        return
    assert heard["u1"] and heard["u2"]
    for u, other in (("u1", "u2"), ("u2", "u1")):
        shared = events(run, other, "plan_shared")
        assert {e["to"] for e in shared} == {u}
        # Heard no earlier than shared (the acknowledgement comes back within the same phase).
        assert min(e["step"] for e in heard[u]) >= min(e["step"] for e in shared)
    joint = events(run, "u1", "joint_plan")
    assert joint and joint[0]["members"] == ["u1", "u2"] and not events(run, "u2", "joint_plan")
    adopted = [e for e in events(run, "u2", "plan") if e.get("joint") == "u1"]
    assert adopted and set(adopted[0]["plan"]) <= set(joint[0]["plan"])
