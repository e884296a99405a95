"""agent.facts: topology to sorted ASP facts, and the static geometry they carry."""

from __future__ import annotations

import clingo
import pytest

import asp
from agent import facts
from testbed.model import geometry
from testbed.model.topology import parse


def _topo(rng: float = 2.5, **map_extra):
    return parse({
        "name": "small", "map": {"width": 4, "height": 3, **map_extra}, "radio": {"range": rng},
        "home": {"name": "base", "pos": [0, 0]}, "relays": [{"name": "relay-a", "pos": [4, 0]}],
        "uavs": [{"name": "u1"}, {"name": "u-2", "start": [4, 3]}],
        "targets": [{"name": "t1", "pos": [2, 3]}],
    })


def _atoms(text_facts, name, *encodings):
    ctl = clingo.Control()
    for enc in encodings:
        ctl.load(str(asp.path(enc)))
    ctl.add("base", [], facts.program(text_facts))
    ctl.ground([("base", [])])
    return {tuple(a.symbol.arguments) for a in ctl.symbolic_atoms if a.symbol.name == name}


def test_facts_are_sorted_and_repeatable():
    a = facts.mission_facts(_topo(), 5)
    assert a == sorted(a) and a == facts.mission_facts(_topo(), 5)


def test_names_with_dashes_become_strings():
    assert facts.term("u1") == "u1" and facts.term("relay-a") == '"relay-a"'
    for name in ("u1", "relay-a"):
        assert facts.name_of(clingo.parse_term(facts.term(name))) == name
    assert facts.pos_of(clingo.parse_term(facts.loc((3, 4)))) == (3, 4)


def test_range_is_squared_and_floored():
    assert facts.range2(_topo(2.5)) == 6
    assert facts.range2(_topo(7.0)) == 49


@pytest.mark.parametrize("rng", [1.0, 1.5, 2.5])
def test_geometry_agrees_with_within_range(rng):
    topo = _topo(rng)
    wps = geometry.waypoints(topo.map)
    static = facts.static_facts(topo)
    covers = {(facts.name_of(r), facts.pos_of(w)) for r, w in _atoms(static, "covers", "domain.lp")}
    expected = {(r, w) for r, p in topo.fixed_positions.items() for w in wps if geometry.within_range(p, w, rng)}
    assert covers == expected
    # The pairs come from the lattice offsets in range, applied by the domain encoding.
    assert not any(_atoms(static, name) for name in ("near", "covers", "fixed_link"))
    near = {(facts.pos_of(a), facts.pos_of(b)) for a, b in _atoms(static, "near", "domain.lp")}
    assert near == {(a, b) for a in wps for b in wps if geometry.within_range(a, b, rng)}
    assert len(_atoms(static, "near_offset")) < len(near) / 4
    links = {(facts.name_of(a), facts.name_of(b)) for a, b in _atoms(static, "fixed_link", "domain.lp")}
    assert links == ({("base", "relay-a"), ("relay-a", "base")} if rng >= 4 else set())


@pytest.mark.parametrize("rng,spacing", [(2.0, 2), (4.5, 2), (6.5, 3), (9.0, 3)])
def test_near_pairs_on_a_coarser_lattice(rng, spacing):
    # A relay may stand on a blocked point (a roof): it covers waypoints, none covers it.
    topo = parse({
        "name": "coarse", "radio": {"range": rng},
        "map": {"width": 4 * spacing, "height": 3 * spacing, "spacing": spacing, "blocked": [[2 * spacing, 0]]},
        "home": {"name": "base", "pos": [0, 0]}, "relays": [{"name": "r1", "pos": [2 * spacing, 0]}],
        "uavs": [{"name": "u1"}], "targets": [{"name": "t1", "pos": [spacing, spacing]}],
    })  # fmt: skip
    wps = geometry.waypoints(topo.map)
    static = facts.static_facts(topo)
    near = {(facts.pos_of(a), facts.pos_of(b)) for a, b in _atoms(static, "near", "domain.lp")}
    assert near == {(a, b) for a in wps for b in wps if geometry.within_range(a, b, rng)}
    covers = {(facts.name_of(r), facts.pos_of(w)) for r, w in _atoms(static, "covers", "domain.lp")}
    fixed = topo.fixed_positions
    assert covers == {(r, w) for r, p in fixed.items() for w in wps if geometry.within_range(p, w, rng)}
    links = {(facts.name_of(a), facts.name_of(b)) for a, b in _atoms(static, "fixed_link", "domain.lp")}
    assert links == ({("base", "r1"), ("r1", "base")} if rng >= 2 * spacing else set())


def test_next_is_the_move_graph():
    topo = _topo(moves=8, blocked=[[1, 1]])
    nxt = {(facts.pos_of(a), facts.pos_of(b)) for a, b in _atoms(facts.static_facts(topo), "next")}
    assert nxt == {(p, q) for p, qs in geometry.neighbours(topo.map).items() for q in qs}
    assert all((1, 1) not in pair for pair in nxt)


def test_reach_is_the_lattice_distance_around_blocks():
    topo = _topo(blocked=[[1, 0], [1, 1]])
    reach = {(facts.name_of(u), facts.pos_of(w)): d.number for u, w, d in _atoms(facts.reach_facts(topo, 20), "reach")}
    assert reach[("u1", (0, 0))] == 0
    assert reach[("u1", (2, 0))] == 6  # up to y=2, across, down again
    assert reach[("u-2", (4, 3))] == 0
    short = _atoms(facts.reach_facts(topo, 3), "reach")
    assert max(d.number for _, _, d in short) == 3


def test_network_variants():
    topo = _topo()
    none = facts.static_facts(topo, "none")
    assert not any(f.startswith(("covers", "near", "fixed_link", "dist2")) for f in none)
    assert not _atoms(none, "covers", "domain.lp") and not _atoms(none, "near", "domain.lp")
    naive = facts.static_facts(topo, "naive")
    assert not any(f.startswith(("covers", "near", "fixed_link")) for f in naive)
    assert sum(f.startswith("dist2") for f in naive) == len(geometry.waypoints(topo.map)) ** 2
    with pytest.raises(ValueError):
        facts.static_facts(topo, "magic")


def test_initial_facts():
    topo = _topo()
    init = facts.initial_facts(topo, down=["relay-a"], has=[("u1", "t1")])
    assert 'init(at("u-2",(4,3)))' in init and "init(at(u1,(0,0)))" in init
    assert 'init(down("relay-a"))' in init and "init(has(u1,t1))" in init
