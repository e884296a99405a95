"""The start of a step: in lockstep the data phase runs only once every process applied the step.

Each process starts its emulated clock when its ``run`` message arrives. A node still busy
applying the step then (a UAV at a target renders and stores its picture) would start late
and run behind the others for the whole step, which cost 3 points of one-hop goodput at
2048 kbit/s.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from emulator_helpers import write_topology

from testbed.model import topology
from testbed.run import stepper
from testbed.run.harness import Harness


class RecordingHarness:
    """Just what ``_broadcast_state`` talks to; every message and wait in order."""

    def __init__(self, topo: topology.Topology) -> None:
        self.topo = topo
        self.nodes = {name: None for name in ("base", "r1", "u1")}
        self.calls: list[tuple[str, str, dict[str, Any]]] = []

    def alive(self, name: str) -> bool:
        return True

    def send(self, name: str, message: dict[str, Any]) -> None:
        self.calls.append(("send", name, message))

    def expect(self, name: str, op: str, timeout: float) -> dict[str, Any]:
        self.calls.append(("expect", name, {"op": op}))
        return {"op": op}


def _state_calls(tmp_path: Path, ack: bool) -> list[tuple[str, str, dict[str, Any]]]:
    topo = topology.load(write_topology(tmp_path / "chain.yaml"))
    h = RecordingHarness(topo)
    up = {"base": True, "r1": True, "u1": True}
    stepper._broadcast_state(h, 1, {"u1": (8, 0)}, up, stepper.MissionOutcome(), ack=ack)  # type: ignore[arg-type]
    return h.calls


def test_lockstep_waits_for_every_process_to_apply_the_step(tmp_path) -> None:
    calls = _state_calls(tmp_path, ack=True)
    sends = [(name, msg) for kind, name, msg in calls if kind == "send"]
    assert [name for name, _ in sends] == ["broker", "base", "r1", "u1"]
    assert all(msg["op"] == "state" and msg["ack"] is True and msg["step"] == 1 for _, msg in sends)
    # All the states go out first (the processes apply them in parallel), then the waits.
    kinds = [kind for kind, _, _ in calls]
    assert kinds == ["send"] * 4 + ["expect"] * 4
    assert {name for kind, name, msg in calls if kind == "expect" and msg["op"] == "stated"} == {
        "broker", "base", "r1", "u1"
    }  # fmt: skip


def test_realtime_does_not_wait_for_a_node_that_may_be_reasoning(tmp_path) -> None:
    calls = _state_calls(tmp_path, ack=False)
    assert [kind for kind, _, _ in calls] == ["send"] * 4
    assert all(msg["ack"] is False for _, _, msg in calls)


def test_nodes_and_broker_answer_only_once_the_step_is_applied(tmp_path) -> None:
    topo_file = write_topology(tmp_path / "chain.yaml", uavs=[{"name": "u1", "start": [6, 0]}])
    topo = topology.load(topo_file)
    run = tmp_path / "run"
    with Harness(topo, topo_file, run, isolation="process", agents=False) as h:
        picture = run / "images" / "u1" / "t1.png"
        assert not picture.exists()
        positions = {**{k: list(v) for k, v in topo.fixed_positions.items()}, "u1": [8, 0]}
        reply = h.request("broker", {"op": "state", "step": 1, "positions": positions, "up": {}, "ack": True}, 30)
        assert reply == {"op": "stated", "step": 1}
        # u1 arrives at t1: the picture is taken and stored before u1 says it is ready.
        reply = h.request("u1", {"op": "state", "step": 1, "pos": [8, 0], "up": True, "ack": True}, 30)
        assert reply == {"op": "stated", "step": 1}
        assert picture.stat().st_size > 1000
        # Without ack nothing answers: the next answer is the one to the report asked for.
        h.send("r1", {"op": "state", "step": 1, "up": True})
        assert h.request("r1", {"op": "report"}, 30)["op"] == "report"
