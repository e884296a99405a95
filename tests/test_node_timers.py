"""A node's periodic control frames, in the order they leave it (no processes, no sockets)."""

from __future__ import annotations

from pathlib import Path

from emulator_helpers import write_topology

from testbed.emu.node.runtime import Node, NodeConfig


def _relay(tmp_path: Path) -> tuple[Node, list[tuple[float, str]]]:
    (tmp_path / "nodes").mkdir()
    write_topology(tmp_path / "topology.yaml")
    cfg = NodeConfig(name="r1", ids={"base": 0, "r1": 1, "u1": 2}, key=bytes(32), broker=("127.0.0.1", 9),
                     bind=("127.0.0.1", 0), run_dir=tmp_path, isolation="process", mode="lockstep",
                     strategy="aware", agents=False)
    node = Node(cfg, None)  # type: ignore[arg-type]  # no control channel: only its timers run
    sent: list[tuple[float, str]] = []
    node.radio.send = lambda kind, dst, payload, tclass, what="other": sent.append((round(node.timeline.now, 6), kind.name))  # type: ignore[method-assign]
    # r1 is base's MPR, so it originates TCs (testbed.net.routing, RFC 3626 §9.3)
    node.routing._sym = frozenset({"base"})
    node.routing._selectors["base"] = float("inf")
    return node, sent


def test_a_tc_at_an_instant_of_the_hello_grid_leaves_after_that_instants_hello(tmp_path):
    # The HELLO carries the MPR set that decides who relays the TC. The TC timer is put
    # first here: whichever timer fires first at a shared instant, the HELLO leaves first,
    # and only once.
    node, sent = _relay(tmp_path)
    node.timeline.every(0.4, node._tc_tick, first=0.2)
    node.timeline.every(0.2, node._hello_tick, first=0.0)
    node.timeline.run_until(1.01)
    assert sent == [(0.0, "HELLO"), (0.2, "HELLO"), (0.2, "TC"), (0.4, "HELLO"), (0.6, "HELLO"), (0.6, "TC"),
                    (0.8, "HELLO"), (1.0, "HELLO"), (1.0, "TC")]


class _FakeHome:
    """What home's PlanService talks to."""

    def __init__(self) -> None:
        from types import SimpleNamespace

        from testbed.emu.timeline import Timeline

        self.role, self.up, self.step = "home", True, 0
        self.topo = SimpleNamespace(uav_names=("u1", "u2"), home=SimpleNamespace(name="base"))
        self.timeline = Timeline(0.0)
        self.in_reach = {"r1", "u1", "u2"}
        self.sent: list[tuple[float, str, bytes]] = []

    def on(self, proto, handler) -> None:
        pass

    def reachable(self) -> set[str]:
        return set(self.in_reach)

    def send(self, dst, proto, body, tclass) -> None:
        from testbed.net.packets import Proto

        if proto == Proto.HOME_STATUS:
            self.sent.append((round(self.timeline.now, 6), dst, body))


def test_home_tells_a_uav_its_status_when_it_changes_and_otherwise_every_two_seconds():
    from testbed.emu.node.plan_service import PlanService

    home = _FakeHome()
    received: list[str] = []
    plans = PlanService(home, received_names=lambda: list(received))  # type: ignore[arg-type]
    plans.start()
    home.timeline.run_until(3.01)
    assert [(t, d) for t, d, _ in home.sent] == [(0.0, "u1"), (0.0, "u2"), (2.0, "u1"), (2.0, "u2")]
    home.sent.clear()
    received.append("t1")  # a picture stored: both hear of it at the next round
    home.in_reach.discard("u2")
    home.timeline.run_until(3.5)
    assert [(t, d) for t, d, _ in home.sent] == [(3.2, "u1")] and b"t1" in home.sent[0][2]
    home.sent.clear()
    home.in_reach.add("u2")  # back in reach: told at once
    home.step = 1  # a new step is news too
    home.timeline.run_until(3.7)
    assert sorted(d for _, d, _ in home.sent) == ["u1", "u2"]
