"""The start of a step: in lockstep no window runs before every process has applied the step.

The broker starts granting windows as soon as it is told to run the phase, over the air's
sockets, while a node reads the step's state on its control channel: a node that had not
applied it yet (a UAV at a target renders and stores its picture) would run its first
window in the old state. So the step clock sends every state, waits for every answer, and
only then runs the phase.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from emulator_helpers import write_topology

from testbed.emu import protocol
from testbed.model import topology
from testbed.run import stepper
from testbed.run.harness import Harness


class RecordingChild:
    def __init__(self, name: str, calls: list[tuple[str, str, Any]]) -> None:
        self.name, self.calls = name, calls

    def alive(self) -> bool:
        return True

    def send(self, message: Any) -> None:
        self.calls.append(("send", self.name, message))

    def expect(self, kind: type, timeout: float) -> Any:
        self.calls.append(("expect", self.name, kind))
        return kind(1)


class RecordingHarness:
    """Just what ``_broadcast_state`` talks to; every message and wait in order."""

    def __init__(self, topo: topology.Topology) -> None:
        self.topo = topo
        self.calls: list[tuple[str, str, Any]] = []
        self.broker = RecordingChild("@broker", self.calls)
        self.nodes = {name: RecordingChild(name, self.calls) for name in ("base", "r1", "u1")}


def _state_calls(tmp_path: Path, ack: bool) -> list[tuple[str, str, Any]]:
    topo = topology.load(write_topology(tmp_path / "chain.yaml"))
    h = RecordingHarness(topo)
    up = {"base": True, "r1": True, "u1": True}
    stepper._broadcast_state(h, 1, 5.0, {"u1": (8, 0)}, up, stepper.MissionOutcome(), ack=ack)  # type: ignore[arg-type]
    return h.calls


def test_lockstep_waits_for_every_process_to_apply_the_step(tmp_path) -> None:
    calls = _state_calls(tmp_path, ack=True)
    sends = [(name, msg) for kind, name, msg in calls if kind == "send"]
    assert [name for name, _ in sends] == ["@broker", "base", "r1", "u1"]
    assert isinstance(sends[0][1], protocol.AirState) and sends[0][1].ack and sends[0][1].step == 1
    assert all(isinstance(m, protocol.NodeState) and m.ack and m.step == 1 and m.t == 5.0 for _, m in sends[1:])
    assert [m.pos for _, m in sends[1:]] == [None, None, (8, 0)]  # only a UAV is told where it is
    # All the states go out first (the processes apply them in parallel), then the waits.
    assert [kind for kind, _, _ in calls] == ["send"] * 4 + ["expect"] * 4
    assert {name for kind, name, what in calls if kind == "expect" and what is protocol.Stated} == {
        "@broker", "base", "r1", "u1"
    }  # fmt: skip


def test_realtime_does_not_wait_for_a_node_that_may_be_reasoning(tmp_path) -> None:
    calls = _state_calls(tmp_path, ack=False)
    assert [kind for kind, _, _ in calls] == ["send"] * 4
    assert all(msg.ack is False for _, _, msg in calls)


def test_nodes_and_broker_answer_only_once_the_step_is_applied(tmp_path) -> None:
    topo_file = write_topology(tmp_path / "chain.yaml", uavs=[{"name": "u1", "start": [6, 0]}])
    topo = topology.load(topo_file)
    run = tmp_path / "run"
    with Harness(topo, topo_file, run, isolation="process", agents=False) as h:
        picture = run / "images" / "u1" / "t1.png"
        assert not picture.exists()
        positions = {**topo.fixed_positions, "u1": (8, 0)}
        reply = h.broker.ask(protocol.AirState(1, positions, {}, ack=True), protocol.Stated, 30)
        assert reply == protocol.Stated(1)
        # u1 arrives at t1: the picture is taken and stored before u1 says it is ready.
        reply = h.nodes["u1"].ask(protocol.NodeState(1, 0.0, True, (8, 0), ack=True), protocol.Stated, 30)
        assert reply == protocol.Stated(1)
        assert picture.stat().st_size > 1000
        # Without ack nothing answers: the next answer is the one to the report asked for.
        h.nodes["r1"].send(protocol.NodeState(1, 0.0, True))
        report = h.nodes["r1"].ask(protocol.GetReport(), protocol.Report, 30)
        assert report.report["node"] == "r1" and report.report["step"] == 1
