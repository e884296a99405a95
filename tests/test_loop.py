"""The agent control loop end to end in the simulator: an abort and a divert on the corridor,
the loop over a World, and the events it logs (the paper's Example Instance 2 is in
test_example2.py)."""

from __future__ import annotations

from dataclasses import replace

import pytest
from corridor import corridor

from agent.loop import Agent
from agent.simulator import Simulation, plan_from_paths, simulate
from testbed.emu.eventlog import EVENTS
from testbed.model import world
from testbed.model.topology import parse

PATHS = {
    "u1": [(0, 0), (2, 0), (4, 0), (6, 0), (8, 0), (10, 0), (12, 0)],
    "u2": [(0, 0), (0, 2), (2, 2), (4, 2), (4, 4), (6, 4), (8, 4), (10, 4), (12, 4)],
}


def diagnoses(result, uav):
    return [e for e in result.logs[uav] if e["event"] == "diagnosis"]


def test_an_aborted_partner_is_explained_and_its_pictures_fetched():
    topo = corridor({"step": 5, "abort": "u2"})
    r = simulate(topo, plan=plan_from_paths(corridor(), PATHS))
    first = diagnoses(r, "u1")[0]
    assert (first["step"], first["explanation"]) == (6, ["hpd(aborted(u2),5)"])
    assert not r.failed
    assert r.targets["t3"].taken_by == "u2"  # the picture u2 took before it stopped
    assert r.targets["t2"].taken_by == "u1"  # u1 took over u2's last target
    assert (6, 4) not in r.paths["u1"]


def test_a_diverted_partner_is_unpredictable_and_the_mission_still_completes():
    topo = corridor({"step": 3, "divert": "u2", "to": [10, 2]})
    r = simulate(topo, plan=plan_from_paths(corridor(), PATHS))
    assert diagnoses(r, "u1")[0]["explanation"] == ["hpd(unpredictable(u2),3)"]
    assert not r.failed


def test_a_uav_whose_radio_comes_back_replans_from_where_it_is():
    # u2's radio is down at steps 3-5: nobody asks its agent, so it hovers at (4, 2) while P
    # (M) flies on without it. At 6 P's next waypoint is three moves away: that is a
    # discrepancy, logged, and the agent replans from where it is instead of asking the
    # world for an impossible move (the simulator raised, the emulator's UAV hovered for good).
    topo = corridor({"step": 3, "fail": ["u2"]}, {"step": 6, "recover": ["u2"]})
    r = simulate(topo, plan=plan_from_paths(corridor(), PATHS))
    off = [e for e in r.logs["u2"] if e["event"] == "off_course"]
    assert [(e["step"], e["pos"], e["waypoint"], e["plan_step"]) for e in off] == [(6, [4, 2], [10, 4], 0)]
    replans = [e for e in r.logs["u2"] if e["event"] == "plan" and e["step"] == 6]
    assert replans and replans[0]["plan"][0].startswith("o(move(u2,") and replans[0]["plan"][0].endswith(",6)")
    assert all(world.path_problem(topo, path) is None for path in r.paths.values())
    assert r.paths["u2"][3:7] == [(4, 2)] * 4 and r.paths["u2"][7] != (4, 2)  # it flies again at once
    assert not r.failed


def test_a_teammate_whose_radio_was_down_is_expected_where_it_hovered():
    # u2's radio is down at steps 3-5 (break(u2) explains its silence to u1). In the world it
    # hovers meanwhile, nobody asking its agent; if u1's model had it fly on along its plan, the
    # plan it shares once its radio works (from where it hovered) would contradict that model
    # outright: the monitor found no course of events at all ("inconsistent").
    topo = corridor({"step": 3, "fail": ["u2"]}, {"step": 6, "recover": ["u2"]})
    r = simulate(topo)
    assert [e["explanation"] for e in diagnoses(r, "u1")][0] == ["hpd(break(u2),3)"]
    unexpected = [a for e in r.logs["u1"] if e["event"] == "unexpected" for a in e["atoms"]]
    assert any(a.startswith("obs(in_contact(u1,u2),true,") for a in unexpected)  # it was heard again
    assert "inconsistent" not in unexpected
    assert not r.failed


def test_every_event_is_documented_and_every_reasoning_call_is_timed():
    topo = corridor({"step": 4, "fail": ["r2"]})
    r = simulate(topo, plan=plan_from_paths(corridor(), PATHS))
    for log in r.logs.values():
        for e in log:
            assert e["event"] in EVENTS
        calls = [e for e in log if e["event"] == "solver"]
        assert all(set(e) >= {"call", "ground_seconds", "solve_seconds"} for e in calls)
        kinds = [e["call"] for e in calls]
        assert kinds.count("monitor") == sum(e["event"] == "obs" for e in log)
        assert kinds.count("diagnosis") == len([e for e in log if e["event"] == "diagnosis"])
        # A member adopting its part of a joint plan made no reasoning call of its own.
        assert kinds.count("replan") == len([e for e in log if e["event"] == "plan" and "joint" not in e])
        for e in log:
            if e["event"] == "obs":
                assert all(a.startswith("obs(") for a in e["obs"])
            if e["event"] == "diagnosis":
                assert isinstance(e["seconds"], float) and all(isinstance(a, str) for a in e["explanation"])


class OneUavWorld:
    """A World over the simulator for a single UAV."""

    def __init__(self, sim: Simulation, uav: str) -> None:
        self.sim, self.uav = sim, uav

    @property
    def step(self) -> int:
        return self.sim.step

    def observe(self):
        return self.sim.observe(self.uav)

    def execute(self, move):
        self.sim.advance({self.uav: move})


def test_run_loops_until_the_goal_is_achieved():
    topo = corridor(uavs=("u1",), targets=(("t1", 12, 0),))
    plan = plan_from_paths(topo, {"u1": PATHS["u1"]})
    events = []
    agent = Agent(topo, "u1", plan, log=lambda event, **f: events.append(event), deterministic=True)
    world = OneUavWorld(Simulation(topo), "u1")
    agent.run(world)
    assert agent.goal_achieved
    assert world.sim.received == {"t1": 6} and world.step == 6
    assert events.count("goal") == 1 and "unexpected" not in events


def test_decide_follows_the_plan_when_nothing_is_unexpected():
    topo = corridor()
    plan = plan_from_paths(topo, PATHS)
    agent = Agent(topo, "u1", plan, deterministic=True)
    sim = Simulation(topo)
    assert agent.decide(sim.observe("u1")) == (2, 0)
    assert not agent.goal_achieved
    with pytest.raises(ValueError):
        agent.decide(sim.observe("u1"))  # the same step twice


class UndeliveredWorld(OneUavWorld):
    """The simulator, except that the network never delivers: home's list stays empty (while
    routes still reach it) until the UAV brings its picture to home's waypoint itself."""

    def __init__(self, sim, uav):
        super().__init__(sim, uav)
        self.carried: set[str] = set()

    def observe(self):
        o = super().observe()
        if o.pos == self.sim.topo.home.pos:
            self.carried |= set(o.own_pictures)
        return replace(o, home_received=frozenset(self.carried))


def test_an_agent_stalled_by_a_network_that_does_not_deliver_carries_its_pictures_home():
    # The model says t1 reaches home over r2, r1 as soon as u1 is at t1: u1's replans are
    # empty (nothing left to do) while home's own list goes on lacking t1. Instead of
    # hovering to the end, the agent gives up on the others, then on the network.
    topo = parse(
        {
            "name": "corridor-stall",
            "map": {"width": 12, "height": 4, "spacing": 2},
            "radio": {"range": 4.0},
            "home": {"name": "base", "pos": [0, 0]},
            "relays": [{"name": "r1", "pos": [4, 0]}, {"name": "r2", "pos": [8, 0]}],
            "uavs": [{"name": "u1"}],
            "targets": [{"name": "t1", "pos": [12, 0]}],
            "clock": {"max_steps": 40},
        }
    )
    plan = plan_from_paths(topo, {"u1": PATHS["u1"]})
    events = []
    agent = Agent(topo, "u1", plan, log=lambda event, **f: events.append((event, f)), deterministic=True)
    world = UndeliveredWorld(Simulation(topo), "u1")
    agent.run(world)
    stalls = [f["mode"] for e, f in events if e == "stalled"]
    assert stalls == ["alone", "carry"]
    assert agent.goal_achieved and world.carried == {"t1"}
    assert world.step < topo.clock.max_steps
