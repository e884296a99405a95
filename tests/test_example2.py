"""The paper's Example Instance 2 (topologies/exp4-relay-failure.yaml) in the simulator.

r5, r6 and r7, the only links between the northern relays and the southern ones and home,
fail between steps 5 and 6. u2, in the north, explains what it sees by exactly those three
breaks and replans. u1 is far out in the east, out of every relay's range, and learns
nothing at the failure; at step 11 its plan has u2 next to it (the data-mule meeting), u2 is
not there, and u1's simplest explanation is that u2 aborted. Later observations (u2 heard
elsewhere, the northern relays reached without home) make u1 withdraw that hypothesis for
the breaks and an unpredictable u2. Both complete the mission. Nothing in the agent knows
this scenario: the story is what the reasoning makes of the observations.

This is the story of agents that replan alone (``replanning="isolated"``, the paper's); with
plan exchange u1 hears u2's plan at their first contact and needs no unpredictable u2
(tests/test_plan_exchange.py).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import msgspec
import pytest

from agent.planner import plan_mission
from agent.simulator import Simulation, simulate
from testbed.model.topology import load

TOPOLOGY = Path(__file__).resolve().parent.parent / "topologies" / "exp4-relay-failure.yaml"
BREAKS = ["hpd(break(r5),5)", "hpd(break(r6),5)", "hpd(break(r7),5)"]
MEETING = 11  # the step at which the mission plan has u2 in range of u1, far from the relays


@lru_cache(maxsize=None)
def topo():
    return load(TOPOLOGY)


@pytest.fixture(scope="module")
def example2():
    return simulate(topo(), plan=plan_mission(topo(), deterministic=True), replanning="isolated")


def events(result, uav, kind):
    return [e for e in result.logs[uav] if e["event"] == kind]


def diagnoses(result, uav):
    return events(result, uav, "diagnosis")


def about(d, who):
    return [a for a in d["explanation"] if f"({who})" in a or f"({who}," in a]


# --- the scenario is what the story needs (checked on the plan, fault-free) ----------------
def test_the_failure_is_r5_r6_r7_between_steps_5_and_6():
    assert [(e.step, tuple(e.fail)) for e in topo().events] == [(6, ("r5", "r6", "r7"))]
    assert len(topo().relays) == 10


def test_the_plan_puts_u2_in_the_north_and_u1_out_of_reach_at_the_failure(example2):
    plan = example2.plan
    sim = Simulation(msgspec.structs.replace(topo(), events=()))
    contact, links = {}, {}
    for s in range(plan.mission_length + 1):
        if s:
            sim.advance({u: tuple(p[s]) for u, p in plan.paths.items()})
        contact[s] = {u: sim.component(u) - {u} for u in ("u1", "u2")}
        links[s] = {r for r in topo().radios if sim.linked("u2", r)}
    # u2 at step 6: in the north, linked to the northern relays and the middle row only,
    # so that home is reachable through r5-r7 alone
    assert links[6] and links[6] <= {"r5", "r6", "r7", "r8", "r9", "r10"}
    assert "base" in contact[6]["u2"]
    # u1 is alone from step 5 until the meeting, where the plan has u2 next to it
    assert all(contact[s]["u1"] == set() for s in range(5, MEETING))
    assert contact[MEETING]["u1"] == {"u2"}


# --- u2 ---------------------------------------------------------------------------------
def test_u2_explains_the_failure_by_exactly_the_three_breaks(example2):
    first = diagnoses(example2, "u2")[0]
    assert (first["step"], first["explanation"], first["moves"]) == (6, BREAKS, [])
    # what it saw: home and every southern relay gone, not only r5-r7
    unexpected = [e for e in events(example2, "u2", "unexpected") if e["step"] == 6][0]["atoms"]
    assert "obs(in_contact(u2,base),false,6)" in unexpected
    assert {f"obs(in_contact(u2,{r}),false,6)" for r in ("r5", "r6", "r7")} <= set(unexpected)


def test_u2_replans_at_once_and_keeps_the_breaks(example2):
    plans = events(example2, "u2", "plan")
    assert plans[0]["step"] == 6 and plans[0]["plan"]
    for d in diagnoses(example2, "u2"):
        assert set(BREAKS) <= set(d["explanation"]), d


# --- u1 ---------------------------------------------------------------------------------
def test_u1_is_told_nothing_at_the_failure(example2):
    # out of everyone's range, u1 sees what its plan predicted: nothing to explain
    assert all(e["step"] >= MEETING for e in events(example2, "u1", "unexpected"))


def test_u1_first_explains_u2_s_absence_by_aborted(example2):
    first = [d for d in diagnoses(example2, "u1") if about(d, "u2")][0]
    assert first is diagnoses(example2, "u1")[0]
    assert first["step"] == MEETING
    # the simplest story from where u1 is: one thing happened to u2, it aborted or its radio
    # broke (every radio may break; both are one exogenous action), nothing else: no relay is
    # in sight
    assert any(a.startswith(("hpd(aborted(u2),", "hpd(break(u2),")) for a in first["explanation"])
    assert len(first["explanation"]) == 1 and first["moves"] == []
    unexpected = [e for e in events(example2, "u1", "unexpected") if e["step"] == MEETING][0]["atoms"]
    assert f"obs(linked(u1,u2),false,{MEETING})" in unexpected
    plans = events(example2, "u1", "plan")
    assert plans[0]["step"] == MEETING and plans[0]["plan"]


def test_u1_withdraws_aborted_for_the_breaks_and_an_unpredictable_u2(example2):
    ds = diagnoses(example2, "u1")
    later = ds[1:]
    assert later
    for d in later:
        assert not any(a.startswith("hpd(aborted(") for a in d["explanation"]), d
        assert any(a.startswith("hpd(unpredictable(u2),") for a in d["explanation"]), d
        assert d["moves"], d  # with the moves u2 must have made
    last = ds[-1]["explanation"]
    for r in ("r5", "r6", "r7"):
        assert any(a.startswith(f"hpd(break({r}),") for a in last), (r, last)


def test_every_diagnosis_explains_the_whole_history(example2):
    for u in ("u1", "u2"):
        for d in diagnoses(example2, u):
            assert d["explanation"] is not None and d["since"] == 0 and not d.get("discarded"), (u, d)


# --- the mission --------------------------------------------------------------------------
def test_both_complete_the_mission_with_every_picture_home(example2):
    assert not example2.failed
    assert all(t.received_step is not None for t in example2.targets.values())
    assert example2.mission_length <= example2.plan.mission_length + 2
    for u in ("u1", "u2"):
        assert events(example2, u, "plan"), u
