"""Whole missions in the pure simulator, every scenario in topologies/, both strategies.

What issue 5 asks the missions to show, checked on the reference semantics (the emulator
runs the same agents on the same topologies): every mission completes; the network-aware
plan beats the unaware one on total staleness and is never longer; a fault-free mission
executes exactly what its plan predicted; Exp-1's aware staleness is 0; and Exp-4 tells the
paper's Example Instance 2 story in the agents' own logs (diagnosis of the three breaks,
replanning, hypotheses kept or revised as later observations come in).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import pytest

from agent.simulator import SimResult, simulate
from testbed.model.topology import load

TOPOLOGIES = sorted(p.stem for p in (Path(__file__).resolve().parent.parent / "topologies").glob("*.yaml"))
EXPERIMENTS = ("exp1-static-mule", "exp2-data-mule", "exp3-five-targets", "exp4-relay-failure")
STRATEGIES = ("aware", "unaware")
BREAKS = ["hpd(break(r5),5)", "hpd(break(r6),5)", "hpd(break(r7),5)"]


@lru_cache(maxsize=None)
def topo(name: str):
    return load(Path(__file__).resolve().parent.parent / "topologies" / f"{name}.yaml")


@lru_cache(maxsize=None)
def run(name: str, strategy: str) -> SimResult:
    return simulate(topo(name), strategy, deterministic=True)


def events(r: SimResult, uav: str, kind: str) -> list[dict]:
    return [e for e in r.logs.get(uav, []) if e["event"] == kind]


def test_the_four_experiments_are_there():
    assert set(EXPERIMENTS) <= set(TOPOLOGIES)


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("name", TOPOLOGIES)
def test_every_mission_completes(name, strategy):
    r = run(name, strategy)
    assert not r.failed, f"{name}/{strategy}: {r.targets}"
    assert all(t.received_step is not None for t in r.targets.values())


@pytest.mark.parametrize("name", TOPOLOGIES)
def test_aware_is_never_longer_nor_staler_than_unaware(name):
    # On every scenario; strictly less staleness where there is something to gain is the
    # experiments' test below (in middleware-chain both fly the one picture back into range
    # in one step: staleness 1 is the least possible, and both reach it).
    aware, unaware = run(name, "aware"), run(name, "unaware")
    assert aware.mission_length <= unaware.mission_length
    assert aware.total_staleness <= unaware.total_staleness


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_on_the_experiments_aware_is_strictly_better_on_staleness(name):
    assert run(name, "aware").total_staleness < run(name, "unaware").total_staleness


def test_exp1_aware_total_staleness_is_zero():
    assert run("exp1-static-mule", "aware").total_staleness == 0


@pytest.mark.parametrize("name", [n for n in TOPOLOGIES if not topo(n).events])  # faults: unforeseeable
def test_a_fault_free_aware_mission_executes_its_plan(name):
    r = run(name, "aware")
    plan = r.plan
    assert (r.mission_length, r.total_staleness) == (plan.mission_length, plan.total_staleness)
    for t, p in plan.targets.items():
        assert (r.targets[t].taken_step, r.targets[t].received_step) == (p.taken_step, p.received_step), t
    # nobody had anything to explain: the agents flew the mission plan
    for u in topo(name).uav_names:
        assert not events(r, u, "diagnosis"), u
        assert [tuple(p) for p in r.paths[u]] == [tuple(p) for p in plan.paths[u]][: len(r.paths[u])]


# --- Exp-4, the paper's Example Instance 2 -----------------------------------------------------
@pytest.fixture(scope="module")
def exp4():
    # The paper's story: agents that replan alone (with plan exchange, tests/test_plan_exchange.py).
    return simulate(topo("exp4-relay-failure"), "aware", deterministic=True, replanning="isolated")


def test_exp4_u2_diagnoses_exactly_the_three_breaks(exp4):
    first = events(exp4, "u2", "diagnosis")[0]
    assert (first["step"], first["explanation"], first["moves"]) == (6, BREAKS, [])


def test_exp4_u1_out_of_reach_first_explains_u2_missing_by_aborted_and_both_replan(exp4):
    # u1 is far from every relay at the failure: it learns of nothing until u2 is not where
    # the plan puts it (tests/test_example2.py tells the whole story).
    first = events(exp4, "u1", "diagnosis")[0]
    assert first["step"] > 6 and len(first["explanation"]) == 1
    # one thing happened to u2: it aborted or its radio broke (equally simple: any radio may break)
    assert first["explanation"][0].startswith(("hpd(aborted(u2),", "hpd(break(u2),"))
    for u in ("u1", "u2"):
        plans = events(exp4, u, "plan")
        assert plans and plans[0]["step"] == events(exp4, u, "diagnosis")[0]["step"] and plans[0]["plan"], u


def test_exp4_every_later_diagnosis_explains_the_whole_history(exp4):
    # Whole history: never the fallback that explains only the newest steps, never a
    # diagnosis without an explanation; u2's breaks stay dated when they happened, and u1
    # ends up knowing all three.
    for u in ("u1", "u2"):
        for d in events(exp4, u, "diagnosis"):
            assert d["explanation"] is not None and d["since"] == 0 and not d.get("discarded"), (u, d)
    for d in events(exp4, "u2", "diagnosis"):
        assert set(BREAKS) <= set(d["explanation"]), d
    last = events(exp4, "u1", "diagnosis")[-1]["explanation"]
    assert all(any(a.startswith(f"hpd(break({r}),") for a in last) for r in ("r5", "r6", "r7")), last


def test_exp4_a_partner_off_the_mission_plan_is_explained_by_what_it_did(exp4):
    # After the failure each agent flies its own new plan; the other sees it leave the
    # mission plan and explains it (unpredictable, with the moves it must have made).
    later = [d for u in ("u1", "u2") for d in events(exp4, u, "diagnosis")[1:]]
    assert later
    for d in later:
        assert any(a.startswith("hpd(unpredictable(") for a in d["explanation"]), d
        assert d["moves"], d


def test_exp4_the_mission_completes_and_beats_unaware(exp4):
    unaware = run("exp4-relay-failure", "unaware")
    assert not exp4.failed and not unaware.failed
    assert exp4.mission_length <= unaware.mission_length
    assert exp4.total_staleness < unaware.total_staleness


def test_a_partner_back_on_its_mission_path_is_assumed_to_go_on_with_it():
    # u2 explained as unpredictable (it fell a step behind M) but standing on its M path:
    # the replan assumes it goes on with M from there, instead of hovering forever (which
    # made both UAVs plan to do the same job). An aborted UAV still stays where it is.
    from agent.diagnosis import State
    from agent.replan import _shifted_plan

    paths = (("u1", ((0, 0), (0, 2))), ("u2", ((0, 0), (2, 0), (4, 0), (6, 0), (8, 0))))
    state = State({"u1": (0, 2), "u2": (2, 0)}, frozenset(), {})
    resumed = _shifted_plan("u1", paths, 3, frozenset({"u2"}), state, frozenset({"u2"}))
    assert sorted(resumed) == ["planned(move(u2,(4,0)),0)", "planned(move(u2,(6,0)),1)", "planned(move(u2,(8,0)),2)"]
    assert _shifted_plan("u1", paths, 3, frozenset({"u2"}), state, frozenset()) == []
    assert _shifted_plan("u1", paths, 1, frozenset(), state) == ["planned(move(u2,(4,0)),0)",
                                                                 "planned(move(u2,(6,0)),1)",
                                                                 "planned(move(u2,(8,0)),2)"]
