"""The in-process world: the shared semantics, and fault-free runs that execute the plan."""

from __future__ import annotations

import pytest
from corridor import THREE_TARGETS
from corridor import corridor as shared_corridor

from agent.planner import plan_mission
from agent.simulator import Simulation, simulate
from testbed.model.topology import load


def corridor(*events: dict):
    return shared_corridor(*events, targets=THREE_TARGETS[:2])


def fly(sim: Simulation, path: list[tuple[int, int]], uav: str = "u1") -> None:
    for p in path:
        sim.advance({uav: p})


def test_contact_is_connectivity_over_links_in_range():
    sim = Simulation(corridor())
    o = sim.observe("u1")
    assert o.reachable == {"base", "r1", "r2", "u2"}  # r2 only through r1
    assert o.uav_positions == {"u2": (0, 0)}
    assert o.home_received == frozenset()
    fly(sim, [(2, 0), (4, 0), (6, 0), (8, 0), (10, 0), (12, 0)])
    o = sim.observe("u1")
    assert o.reachable == {"base", "r1", "r2", "u2"}
    assert o.uav_positions == {}  # u2 at home is far away: not heard directly


def test_pictures_are_taken_at_targets_and_shared_instantly_in_contact():
    sim = Simulation(corridor())
    fly(sim, [(2, 0), (4, 0), (6, 0), (8, 0), (10, 0), (12, 0)])
    assert sim.taken["t1"] == (6, "u1")
    assert sim.received["t1"] == 6
    assert "t1" in sim.observe("u2").own_pictures  # u2 at home is in contact too


def test_a_failed_radio_neither_links_nor_relays_and_home_is_then_unobserved():
    sim = Simulation(corridor({"step": 3, "fail": ["r1"]}))
    fly(sim, [(2, 0), (4, 0), (6, 0)])
    assert not sim.up["r1"]
    o = sim.observe("u1")
    assert o.reachable == {"r2"}
    assert o.home_received is None


def test_relays_store_and_forward():
    # Home is down while t1 is taken; r2 keeps the picture and home gets it on recovery.
    sim = Simulation(corridor({"step": 0, "fail": ["base"]}, {"step": 9, "recover": ["base"]}))
    fly(sim, [(2, 0), (4, 0), (6, 0), (8, 0), (10, 0), (12, 0), (12, 2), (12, 4)])
    assert "t1" in sim.has["r2"] and "t1" not in sim.received
    sim.advance({})
    assert sim.received == {"t1": 9}


def test_an_aborted_uav_hovers_from_its_step_on_and_is_no_longer_asked():
    sim = Simulation(corridor({"step": 2, "abort": "u1"}))
    fly(sim, [(2, 0), (4, 0)])
    assert sim.pos["u1"] == (4, 0) and not sim.controlled("u1")
    fly(sim, [(6, 0), (8, 0)])
    assert sim.pos["u1"] == (4, 0)


def test_a_diverted_uav_flies_a_shortest_path_to_its_point_and_hovers():
    sim = Simulation(corridor({"step": 1, "divert": "u2", "to": [4, 4]}))
    for _ in range(6):
        sim.advance({"u2": (0, 0)})
    assert sim.paths["u2"][:2] == [(0, 0), (0, 0)]
    assert [abs(a[0] - b[0]) + abs(a[1] - b[1]) for a, b in zip(sim.paths["u2"][1:5], sim.paths["u2"][2:6])] == [2, 2, 2, 2]
    assert sim.pos["u2"] == (4, 4)


def test_a_move_to_a_non_neighbour_is_refused():
    sim = Simulation(corridor())
    with pytest.raises(ValueError, match="cannot move"):
        sim.advance({"u1": (4, 0)})


@pytest.mark.parametrize("scenario", ["exp1-static-mule", "exp2-data-mule"])
def test_a_fault_free_run_executes_exactly_the_plan(scenario):
    topo = load(f"topologies/{scenario}.yaml")
    plan = plan_mission(topo, deterministic=True)
    r = simulate(topo, plan=plan)
    assert not r.failed
    assert r.mission_length == plan.mission_length
    assert r.total_staleness == plan.total_staleness
    for t, p in plan.targets.items():
        got = r.targets[t]
        assert (got.taken_step, got.received_step, got.taken_by) == (p.taken_step, p.received_step, p.taken_by)
    assert r.paths == {u: list(p) for u, p in plan.paths.items()}
    events = {e["event"] for log in r.logs.values() for e in log}
    assert "unexpected" not in events and "diagnosis" not in events
