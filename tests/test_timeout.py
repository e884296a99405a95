"""A reasoning call out of budget is not a contradiction (issue 13, item 4).

Diagnosis on Exp-4 with a budget of one conflict: clasp stops before any explanation. The
loop keeps its previous explanation and plan, logs the diagnosis as stale with the budget
that bound, and deletes no observation; with the normal budget the same history is
explained. The budget is in conflicts (lockstep's), so this is the same on every machine.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import agent.budget
import agent.loop
from agent.diagnosis import explain, plan_paths
from agent.errors import OutOfBudget
from agent.loop import Agent
from agent.planner import plan_mission
from agent.simulator import Simulation
from testbed.model import topology

EXP4 = Path(__file__).resolve().parent.parent / "topologies" / "exp4-relay-failure.yaml"


@pytest.fixture(scope="module")
def exp4():
    topo = topology.load(EXP4)
    return topo, plan_mission(topo, deterministic=True)


def _run(topo, plan, until: int) -> dict[str, Agent]:
    sim = Simulation(topo)
    logs: dict[str, list] = {}
    agents = {}
    for u in topo.uav_names:
        out = logs.setdefault(u, [])
        agents[u] = Agent(topo, u, plan, log=lambda event, _o=out, **f: _o.append({"step": sim.step, "event": event, **f}),
                          deterministic=True)
    while sim.step < until:
        moves = {u: a.decide(sim.observe(u)) for u, a in agents.items() if sim.controlled(u)}
        sim.advance(moves)
    for a in agents.values():
        a.logs = logs[a.name]  # type: ignore[attr-defined]
    return agents


def test_a_diagnosis_out_of_budget_keeps_every_observation_and_says_the_budget_bound(exp4, monkeypatch):
    topo, plan = exp4
    monkeypatch.setattr(agent.budget, "WALL_SAFETY", 1e6)  # only the conflict limit may bind
    monkeypatch.setattr(agent.loop, "DIAGNOSIS_LIMIT_S", 1e-4)  # one conflict
    agents = _run(topo, plan, 16)
    stale = [e for a in agents.values() for e in a.logs if e["event"] == "diagnosis" and e.get("stale")]
    assert stale, "no diagnosis ran out of its one-conflict budget"
    assert all(e["bound"] == "conflicts" for e in stale)
    for a in agents.values():
        logged = [atom for e in a.logs if e["event"] == "obs" for atom in e["obs"]]
        assert a.history.observations == logged  # nothing set aside, nothing deleted
        diagnoses = [e for e in a.logs if e["event"] == "diagnosis"]
        # no explanation is only ever "the budget bound before the first one" (stale), never
        # "nothing explains this"
        assert not any("discarded" in e or (e["explanation"] is None and not e.get("stale")) for e in diagnoses)
        # The same history is explained with the normal budget: the stale one was a budget
        # matter, not a contradiction.
        if any(e.get("stale") for e in diagnoses):
            e = explain(topo, a.name, plan_paths(plan), a.history, True, agent.loop.DIAGNOSIS_LIMIT_S * 1e4)
            assert e is not None and e.optimal


def test_explain_raises_out_of_budget_only_without_any_explanation(exp4, monkeypatch):
    topo, plan = exp4
    monkeypatch.setattr(agent.budget, "WALL_SAFETY", 1e6)
    agents = _run(topo, plan, 14)
    h = agents["u1"].history
    with pytest.raises(OutOfBudget) as err:
        explain(topo, "u1", plan_paths(plan), h, True, 1e-4)
    assert err.value.bound == "conflicts"
    e = explain(topo, "u1", plan_paths(plan), h, True, 2.0)
    assert e is not None and e.bound is None
