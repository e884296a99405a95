"""asp/domain.lp on its own: effects of moves and breaks, links, contact, picture sharing."""

from __future__ import annotations

import clingo
import pytest

import asp
from agent import facts
from testbed.model.topology import parse

# base(0,0) -r1(2,0)- r2(4,0); range 2: base-r1 and r1-r2 linked, base-r2 not.
TOPO = parse({
    "name": "chain", "map": {"width": 6, "height": 1}, "radio": {"range": 2.0},
    "home": {"name": "base", "pos": [0, 0]},
    "relays": [{"name": "r1", "pos": [2, 0]}, {"name": "r2", "pos": [4, 0]}],
    "uavs": [{"name": "u1", "start": [6, 0]}, {"name": "u2", "start": [6, 1]}],
    "targets": [{"name": "t1", "pos": [6, 1]}],
})


def _model(extra: str = "", horizon: int = 3, encodings: tuple[str, ...] = ("domain.lp",)) -> set[str] | None:
    text = facts.static_facts(TOPO) + facts.step_facts(horizon) + facts.initial_facts(TOPO)
    ctl = clingo.Control(["-t1"])
    for enc in encodings:
        ctl.load(str(asp.path(enc)))
    ctl.add("base", [], facts.program(text) + extra)
    ctl.ground([("base", [])])
    found: list[set[str]] = []
    ctl.solve(on_model=lambda m: found.append({str(s) for s in m.symbols(atoms=True)}))
    assert len(found) <= 1, "the domain is deterministic given the actions"
    return found[0] if found else None


def test_multi_hop_contact_and_closed_world():
    m = _model()
    assert "h(linked(base,r1),0)" in m and "h(linked(base,r2),0)" not in m
    # A link's closed world only where it is observed (nothing is grounded for the others).
    assert not any(a.startswith("-h(linked(") for a in m)
    seen = _model("obs(linked(base,r2),false,0). obs(linked(base,r1),true,0).", encodings=("domain.lp", "observable.lp"))
    assert {a for a in seen if a.startswith("-h(linked(")} == {"-h(linked(base,r2),0)"}
    assert "h(in_contact(base,r2),0)" in m  # through r1
    assert "h(in_contact(base,u1),0)" in m and "h(in_contact(u1,base),0)" in m  # three hops
    assert "-h(in_contact(u1,base),0)" not in m
    assert not any(a.startswith("h(in_contact(r1,") for a in m), "contact is computed from the sources only"


def test_picture_taken_and_flooded_home_the_same_step():
    m = _model()
    assert "h(has(u2,t1),0)" in m and "h(taken(t1),0)" in m
    assert {"h(has(u1,t1),0)", "h(has(r2,t1),0)", "h(has(base,t1),0)"} <= m


def test_break_cuts_the_chain_from_the_next_step_and_pictures_persist():
    m = _model("o(break(r1),0).")
    assert "-h(down(r1),0)" in m and "h(down(r1),1)" in m and "h(down(r1),3)" in m
    assert "h(in_contact(base,r2),0)" in m and "-h(in_contact(base,r2),1)" in m
    assert "-h(in_contact(u1,base),1)" in m and "h(in_contact(u1,r2),1)" in m
    assert "h(has(r2,t1),3)" in m


def test_move_effects_and_inertia():
    m = _model("o(move(u1,(5,0)),0). o(move(u1,(4,0)),2).")
    assert "h(at(u1,(5,0)),1)" in m and "h(at(u1,(5,0)),2)" in m and "h(at(u1,(4,0)),3)" in m
    assert "h(at(u1,(6,0)),1)" not in m


@pytest.mark.parametrize("bad", ["o(move(u1,(4,0)),0).", "o(move(u1,(5,0)),0). o(move(u1,(6,1)),0)."])
def test_illegal_moves_have_no_model(bad):
    assert _model(bad) is None


def test_down_uav_shares_nothing():
    m = _model("init(down(u2)).")
    assert "h(has(u2,t1),0)" in m and "h(has(base,t1),0)" not in m


def test_repair_makes_a_radio_work_again():
    m = _model("o(break(r1),0). o(repair(r1),1).")
    assert "h(down(r1),1)" in m and "-h(down(r1),2)" in m and "h(in_contact(base,r2),2)" in m
