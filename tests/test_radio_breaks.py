"""Any radio may break and be repaired: home, relays and UAV radios (issue 13, item 3).

Held-out scenarios (topologies/heldout/), in the simulator: a home outage that recovers is
explained as ``break(base)`` and its repair; a UAV whose radio dies for good is explained
as ``break(u2)``; with home lost for good no agent believes the goal achieved, because home's
published list says pictures are missing.
"""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from agent.simulator import simulate
from testbed.model import topology
from testbed.model.topology import FailEvent

ROOT = Path(__file__).resolve().parent.parent
HELDOUT = ROOT / "topologies" / "heldout"


def diagnoses(result, uav):
    return [e for e in result.logs[uav] if e["event"] == "diagnosis"]


def exogenous(result, uav) -> set[str]:
    return {a for d in diagnoses(result, uav) for a in d["explanation"] or []}


def test_a_home_outage_that_recovers_is_a_break_of_home_and_its_repair():
    topo = topology.load(HELDOUT / "home-outage.yaml")
    # share: u2 observes step 13, when home is back (in joint mode the mission ends, at 14,
    # before anyone has reason to look again; the emulator's test sees the repair then).
    r = simulate(topo, replanning="share")
    assert not r.failed
    for u in topo.uav_names:
        assert exogenous(r, u) >= {"hpd(break(base),9)"}, u  # fails at 10: broke during step 9
    seen_back = [d for u in topo.uav_names for d in diagnoses(r, u) if "hpd(repair(base),12)" in d["explanation"]]
    assert seen_back, "nobody explained home working again"
    for u in topo.uav_names:
        assert not any(d.get("discarded") for d in diagnoses(r, u)), "observations discarded as noise"
        goals = [e["step"] for e in r.logs[u] if e["event"] == "goal"]
        assert all(s >= r.mission_length for s in goals), (u, goals, r.mission_length)


def test_a_uav_radio_that_dies_for_good_is_a_break_of_that_radio():
    topo = topology.load(HELDOUT / "uav-radio-dies.yaml")
    r = simulate(topo)
    assert not r.failed
    # it fails at 8; u1 dates the break as late as its own observations allow: during step 7
    # if it expected to hear u2 at 8, during step 8 if it first missed u2 at 9
    last = diagnoses(r, "u1")[-1]["explanation"]
    assert {"hpd(break(u2),7)", "hpd(break(u2),8)"} & set(last), last
    assert not any(a.startswith(("hpd(aborted(u2)", "hpd(unpredictable(u2)")) for a in last), last


def test_with_home_lost_for_good_no_agent_logs_goal():
    topo = topology.load(ROOT / "topologies" / "exp2-data-mule.yaml")
    topo = msgspec.structs.replace(
        topo, events=(FailEvent(step=9, fail=("base",)),), clock=msgspec.structs.replace(topo.clock, max_steps=16))
    r = simulate(topo)
    assert r.failed
    for u in topo.uav_names:
        assert not [e for e in r.logs[u] if e["event"] == "goal"], u
        assert "hpd(break(base),8)" in diagnoses(r, u)[0]["explanation"]


@pytest.mark.parametrize("radio", ["r1", "u1"])
def test_break_is_a_candidate_for_every_kind_of_radio(radio):
    from agent import facts as F
    from agent.solver import Solver

    topo = topology.load(ROOT / "topologies" / "exp2-data-mule.yaml")
    s = Solver(["behaviour.lp"], [*F.static_facts(topo), "me(u2)", "step(0)"])
    out = s.solve()
    assert f"exogenous(break({radio}))" in {str(x) for x in out.symbols}
    assert "exogenous(break(base))" in {str(x) for x in out.symbols}
