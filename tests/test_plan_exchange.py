"""Plan exchange between UAVs in contact (issue 13, item 1), in the simulator and pure parts.

A plan heard replaces M as the receiver's model of the sender from the step it was made at;
a later plan overrides it from its own start; UAVs apart (a partition) hear nothing; a
teammate that flies the plan it told is never explained as unpredictable.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from agent.simulator import Simulation, simulate
from agent.teammates import HeardPlan, believed_paths, planned_facts
from testbed.emu.node import plan_exchange_service as wire
from testbed.model import topology
from testbed.report.diagnoses import audit

ROOT = Path(__file__).resolve().parent.parent
TOPOLOGIES = ROOT / "topologies"

M = (("u1", ((0, 0), (0, 2), (0, 4))), ("u2", ((0, 0), (2, 0), (4, 0), (6, 0), (8, 0))))


def test_no_plan_heard_means_m():
    assert planned_facts("u1", M, ()) == [f"planned(move(u2,({x},0)),{x // 2 - 1})" for x in (2, 4, 6, 8)]
    assert believed_paths(M, ()) == M


def test_a_heard_plan_replaces_m_from_its_start_and_a_later_one_overrides_it():
    first = HeardPlan("u2", 2, ((4, 0), (4, 2), (4, 4)))
    later = HeardPlan("u2", 3, ((4, 2), (2, 2)))
    facts = planned_facts("u1", M, (first,))
    assert facts == sorted(["planned(move(u2,(2,0)),0)", "planned(move(u2,(4,0)),1)",  # M before step 2
                            "planned(move(u2,(4,2)),2)", "planned(move(u2,(4,4)),3)",  # then the plan
                            "plan_from(u2,2)", "obs(at(u2,(4,0)),true,2)"])
    facts = planned_facts("u1", M, (first, later))
    assert "planned(move(u2,(4,4)),3)" not in facts  # overridden from step 3 on
    assert {"planned(move(u2,(4,2)),2)", "planned(move(u2,(2,2)),3)", "plan_from(u2,3)"} <= set(facts)
    assert dict(believed_paths(M, (first, later)))["u2"] == ((0, 0), (2, 0), (4, 0), (4, 2), (2, 2))
    # Heard again (the same start): the later copy wins.
    again = HeardPlan("u2", 2, ((4, 0), (6, 0)))
    assert "planned(move(u2,(6,0)),2)" in planned_facts("u1", M, (first, again))
    assert planned_facts("u2", M, (first,)) == ["planned(move(u1,(0,2)),0)", "planned(move(u1,(0,4)),1)"]


positions = st.tuples(st.integers(0, 40), st.integers(0, 40))


@given(st.builds(HeardPlan, st.sampled_from(["u1", "u-2", "not"]), st.integers(0, 60),
                 st.lists(positions, min_size=1, max_size=60).map(tuple),
                 st.lists(st.sampled_from(["hpd(break(r5),5)", "hpd(aborted(u1),3)"]), max_size=8).map(tuple)),
       st.integers(0, 2**32 - 1))
def test_a_plan_survives_the_wire(plan, version):
    body = wire.encode(version, plan)
    assert len(body) <= wire.MAX_BODY
    assert wire.decode(body) == (version, plan)


@pytest.mark.parametrize("body", [b"", b"\x00\x00\x00\x01", b"\x00\x00\x00\x01garbage",
                                  b"\x00\x00\x00\x01" + __import__("zlib").compress(b'{"from": 3}'),
                                  b"\x00\x00\x00\x01" + __import__("zlib").compress(b"[1, 2]")])
def test_anything_else_is_refused(body):
    with pytest.raises(ValueError):
        wire.decode(body)


@pytest.fixture(scope="module")
def exp4_runs():
    topo = topology.load(TOPOLOGIES / "exp4-relay-failure.yaml")
    return topo, {mode: simulate(topo, replanning=mode) for mode in ("isolated", "share")}


def _events(r, uav, name):
    return [e for e in r.logs[uav] if e["event"] == name]


def test_isolated_agents_tell_nobody(exp4_runs):
    _, runs = exp4_runs
    for u in ("u1", "u2"):
        assert not _events(runs["isolated"], u, "plan_heard") and not _events(runs["isolated"], u, "plan_shared")


def test_a_plan_is_heard_at_the_first_step_in_contact_and_lost_while_apart(exp4_runs):
    topo, runs = exp4_runs
    r = runs["share"]
    heard = _events(r, "u1", "plan_heard")
    assert heard and heard[0]["from"] == "u2" and heard[0]["plan_step"] == 6  # u2 replanned at 6
    # Replay the executed tracks: the first step after 6 at which u1 and u2 are in contact.
    sim = Simulation(topo)
    contact = []
    for s in range(r.steps + 1):
        if "u2" in sim.component("u1"):
            contact.append(s)
        if s < r.steps:
            sim.advance({u: tuple(p[s + 1]) for u, p in r.paths.items()})
    first = min(s for s in contact if s > 6)
    assert heard[0]["step"] == first  # not before: the partition kept it from u1
    shared = _events(r, "u2", "plan_shared")
    assert shared[0] == {"step": first, "event": "plan_shared", "to": "u1"}
    assert heard[0]["path"][0] == list(r.paths["u2"][6])  # where u2 stood when it made it


def test_the_heard_plan_is_the_model_no_unpredictable_for_it(exp4_runs):
    topo, runs = exp4_runs
    isolated, share = runs["isolated"], runs["share"]
    after = [d for d in _events(isolated, "u1", "diagnosis") if d["step"] >= 13]
    assert any("unpredictable(u2)" in a for d in after for a in d["explanation"])  # alone: M is the model
    step13 = [d for d in _events(share, "u1", "diagnosis") if d["step"] == 13]
    assert step13 and not any("unpredictable(u2)" in a for a in step13[0]["explanation"])
    assert audit(topo, share.logs, share.paths).unpredictable_followed == ()


# --- joint replanning in contact --------------------------------------------------------------
@pytest.fixture(scope="module")
def outage_runs():
    topo = topology.load(TOPOLOGIES / "heldout" / "home-outage.yaml")
    return topo, {mode: simulate(topo, replanning=mode) for mode in ("share", "joint")}


def test_the_smallest_name_plans_jointly_and_the_other_adopts_its_part(outage_runs):
    topo, runs = outage_runs
    r = runs["joint"]
    assert not r.failed
    joint = _events(r, "u1", "joint_plan")
    assert joint and all(e["members"] == ["u1", "u2"] for e in joint)
    assert not _events(r, "u2", "joint_plan")  # u2 is never the leader while in contact with u1
    adopted = [e for e in _events(r, "u2", "plan") if e.get("joint") == "u1"]
    assert adopted
    for e in adopted:
        made = [j for j in joint if j["step"] == e["step"] - 1]  # made one step before, heard now
        assert made, e
        assert set(e["plan"]) <= set(made[0]["plan"])  # u2's part of that joint plan
    assert not any(_events(runs["share"], u, "joint_plan") for u in topo.uav_names)
    assert audit(topo, r.logs, r.paths).wrong == ()


def test_a_joint_plan_survives_the_wire():
    plan = HeardPlan("u1", 4, ((0, 0), (0, 2)), ("hpd(break(base),3)",), (("u1", ((0, 0), (0, 2))), ("u2", ((2, 2),))))
    assert wire.decode(wire.encode(7, plan)) == (7, plan)
