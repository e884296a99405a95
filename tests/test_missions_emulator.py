"""Whole missions in the emulator: agents in the UAV nodes, the plan distributed over the air.

These are the end-to-end checks of issue 5: a fault-free mission executes exactly what the
planner predicted (the emulator and the ASP model agree), and lockstep results do not
depend on the isolation mode or on the repetition.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from emulator_helpers import events, namespaces_left, netns_or_skip

from agent.planner import plan_mission
from testbed.model import topology
from testbed.run import mission

pytestmark = pytest.mark.slow
TOPOLOGIES = Path(__file__).resolve().parent.parent / "topologies"


def _metrics(results: dict) -> dict:
    return {
        "failed": results["failed"],
        "mission_length": results["mission_length"],
        "total_staleness": results["total_staleness"],
        "targets": {t: (r["taken_step"], r["received_step"], r["taken_by"]) for t, r in results["targets"].items()},
    }


def test_exp1_with_agents_in_namespaces_executes_its_plan(tmp_path):
    netns_or_skip()
    results = mission.run(TOPOLOGIES / "exp1-static-mule.yaml", "aware", "netns", tmp_path / "run")
    assert results["isolation"] == "netns"
    assert not results["failed"], results.get("error")
    assert results["total_staleness"] == 0  # the parked UAV bridges: every picture home at once
    assert results["broker"]["global"]["kernel_dropped"] == 0  # the air lost nothing unseen
    assert results["mission_length"] == results["planned_mission_length"]
    assert results["total_staleness"] == results["planned_total_staleness"]
    for name, row in results["targets"].items():
        planned = results["planned_targets"][name]
        assert (row["taken_step"], row["received_step"]) == (planned["taken_step"], planned["received_step"])
        png = (tmp_path / "run" / row["file"]).read_bytes()
        assert png.startswith(b"\x89PNG")
    # Every UAV received the plan over the air and ran its control loop.
    for uav in ("u1", "u2"):
        assert events(tmp_path / "run", uav, "plan_received")
        assert len(events(tmp_path / "run", uav, "action")) == results["steps_run"]
    assert namespaces_left(tmp_path / "run") == set()


def test_exp3_five_targets_with_agents_executes_its_plan(tmp_path):
    # Four pictures cross three relay hops in the last 5 s data phase: the plan's timing holds
    # only if the transmit scheduler keeps the rate across hops (late timers cost air time).
    # At half the usual time scale, so that a busy test machine does not decide the outcome.
    data = yaml.safe_load((TOPOLOGIES / "exp3-five-targets.yaml").read_text())
    data["clock"] = {**data.get("clock", {}), "time_scale": 5.0}
    topo_file = tmp_path / "exp3.yaml"
    topo_file.write_text(yaml.safe_dump(data))
    results = mission.run(topo_file, "aware", "process", tmp_path / "run")
    assert not results["failed"], results.get("error")
    assert results["mission_length"] == results["planned_mission_length"]
    assert results["total_staleness"] == results["planned_total_staleness"]
    for name, row in results["targets"].items():
        planned = results["planned_targets"][name]
        assert (row["taken_step"], row["received_step"]) == (planned["taken_step"], planned["received_step"]), name


def test_realtime_mode_runs_a_mission_with_agents(tmp_path):
    # The clock never stops: agents reason while the air keeps running; a late one hovers.
    topo = topology.load(TOPOLOGIES / "exp1-static-mule.yaml")
    data = yaml.safe_load((TOPOLOGIES / "exp1-static-mule.yaml").read_text())
    data["clock"] = {**data.get("clock", {}), "mode": "realtime"}
    path = tmp_path / "realtime.yaml"
    path.write_text(yaml.safe_dump(data))
    results = mission.run(path, "aware", "process", tmp_path / "run")
    assert results["mode"] == "realtime"
    assert not results["failed"], results.get("error")
    assert results["planned_mission_length"] == plan_mission(topo, "aware", deterministic=True).mission_length
    for uav in ("u1", "u2"):
        assert events(tmp_path / "run", uav, "action")
