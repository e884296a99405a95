"""Unexpected_Observations and Explain_Observations on a small corridor, with real observations.

The corridor: home, relays r1 and r2 on the bottom row (range 4), u1 flies along the bottom
to t1, u2 along the top row over t3 to t2. A hand-made mission plan (so that no planner
tie-break can change the expectations) is flown in the simulator with a fault, and u1's
recorded history is diagnosed.
"""

from __future__ import annotations

import pytest
from corridor import corridor
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.diagnosis import explain, monitor, plan_paths
from agent.replan import compute_plan
from agent.simulator import plan_from_paths, scripted_history

PATHS = {
    "u1": [(0, 0), (2, 0), (4, 0), (6, 0), (8, 0), (10, 0), (12, 0)],
    "u2": [(0, 0), (0, 2), (2, 2), (4, 2), (4, 4), (6, 4), (8, 4), (10, 4), (12, 4)],
}




PLAN = plan_from_paths(corridor(), PATHS)


def history(topo, until: int, me: str = "u1"):
    return scripted_history(topo, PATHS, me, until)


def check(topo, until: int):
    return monitor(topo, "u1", plan_paths(PLAN), history(topo, until))


def diagnose(topo, until: int, *extra: str):
    return explain(topo, "u1", plan_paths(PLAN), history(topo, until), extra=extra)


def test_the_plan_predicts_what_the_corridor_needs():
    assert PLAN.mission_length == 8
    assert {t: p.taken_by for t, p in PLAN.targets.items()} == {"t1": "u1", "t2": "u2", "t3": "u2"}


def test_expected_observations_are_not_unexpected():
    topo = corridor()
    for step in range(PLAN.mission_length + 1):
        c = check(topo, step)
        assert c.unexpected == ()
        assert c.goal_achieved == (step == PLAN.mission_length)


def test_a_lost_relay_is_unexpected_from_the_step_it_fails():
    topo = corridor({"step": 4, "fail": ["r2"]})
    assert check(topo, 3).unexpected == ()
    assert check(topo, 4).unexpected == ("obs(in_contact(u1,r2),false,4)",)


def test_break_is_the_simplest_explanation_of_a_lost_relay():
    e = diagnose(corridor({"step": 4, "fail": ["r2"]}), 4)
    assert e.exogenous == ("hpd(break(r2),3)",)
    assert e.state.down == {"r2"}
    assert e.optimal


def test_explanations_are_cardinality_minimal():
    # u1 at (8,0) loses r1 and r2 and, behind them, base and u2: two breaks explain it all.
    e = diagnose(corridor({"step": 4, "fail": ["r1", "r2"]}), 4)
    assert e.exogenous == ("hpd(break(r1),3)", "hpd(break(r2),3)")


def test_a_missing_uav_is_explained_by_abort_and_it_stayed_where_it_was():
    topo = corridor({"step": 5, "abort": "u2"})
    unexpected = check(topo, 6).unexpected
    assert "obs(in_contact(u1,u2),false,6)" in unexpected
    e = diagnose(topo, 6)
    assert e.exogenous == ("hpd(aborted(u2),5)",)
    assert e.moves == ()
    assert e.state.positions["u2"] == (6, 4)
    assert e.off_plan == {"u2"}


def test_aborted_and_stayed_is_preferred_to_unpredictable():
    topo = corridor({"step": 5, "abort": "u2"})
    # Unpredictable explains it with as few exogenous actions (so does u2's radio breaking) ...
    other = diagnose(topo, 6, ":- o(aborted(U),S)", ":- o(break(U),S), uav(U)")
    assert len(other.exogenous) == 1 and other.exogenous[0].startswith("hpd(unpredictable(u2),")
    # ... but the minimal explanation is the abort.
    assert diagnose(topo, 6).exogenous == ("hpd(aborted(u2),5)",)


def test_a_uav_seen_off_its_plan_is_unpredictable_with_its_inferred_moves():
    topo = corridor({"step": 3, "divert": "u2", "to": [10, 2]})
    assert set(check(topo, 4).unexpected) == {"obs(at(u2,(6,2)),true,4)", "obs(linked(u1,u2),true,4)"}
    e = diagnose(topo, 4)
    assert e.exogenous == ("hpd(unpredictable(u2),3)",)
    assert e.moves == ("hpd(move(u2,(6,2)),3)",)
    # nothing else explains it (an aborted UAV stays where it was; relays cannot move it)
    assert diagnose(topo, 4, ":- o(unpredictable(U),S)") is None


def test_a_hypothesis_is_withdrawn_when_later_observations_contradict_it():
    topo = corridor({"step": 1, "divert": "u2", "to": [2, 4]})
    first = diagnose(topo, 2)  # u2 is not heard where the plan puts it: it stayed
    assert first.exogenous == ("hpd(aborted(u2),1)",)
    later = diagnose(topo, 3)  # ... then it is heard elsewhere: it did not stay
    assert later.exogenous == ("hpd(unpredictable(u2),1)",)
    assert not any("aborted" in a for a in later.atoms)


def test_side_effects_of_the_inferred_course_of_events_are_used():
    # u2 aborts at t3 (6,4), out of everyone's range: it must have taken t3's picture.
    topo = corridor({"step": 5, "abort": "u2"})
    e = diagnose(topo, 6)
    assert "t3" in e.state.has["u2"]
    assert "t3" not in e.state.has["base"]
    p = compute_plan(topo, "u1", PLAN, e.state, 6, e.off_plan)
    # u1 fetches t3 from u2 instead of flying to t3 itself.
    assert (6, 4) not in p.path
    assert set(p.received) == {"t2", "t3"}


def test_an_unpredictable_uav_is_not_assumed_to_hold_pictures_it_need_not_hold():
    e = diagnose(corridor({"step": 3, "divert": "u2", "to": [10, 2]}), 4)
    assert e.state.has["u2"] == frozenset()


@pytest.mark.parametrize("step", [0, 3, 6])
def test_no_explanation_is_invented_for_a_consistent_history(step):
    e = diagnose(corridor(), step)
    assert e.exogenous == () and e.moves == ()


def test_an_unpredictable_uav_may_only_be_where_no_observation_rules_it_out():
    """walk/3, the static places an unpredictable u2 may be at: exactly where it was seen,
    never within range of u1 when u1 did not hear it, and always where it really was."""
    import clingo

    from agent.diagnosis import DIAGNOSIS, _history_facts
    from agent.solver import Solver
    from testbed.model import geometry

    topo = corridor({"step": 1, "divert": "u2", "to": [2, 4]})
    h = history(topo, 5)
    solver = Solver(DIAGNOSIS, _history_facts(topo, "u1", plan_paths(PLAN), h, False), deterministic=True)
    solver.ground()
    walk: dict[int, set[tuple[int, int]]] = {}
    for a in solver.control.symbolic_atoms.by_signature("walk", 3):
        u, loc, step = a.symbol.arguments
        assert u.name == "u2"
        walk.setdefault(step.number, set()).add((loc.arguments[0].number, loc.arguments[1].number))
    seen, unheard, mine = {}, set(), {}
    for atom in h.observations:
        sym = clingo.parse_term(atom)
        fluent, value, step = sym.arguments[0], sym.arguments[1].name, sym.arguments[2].number
        where = fluent.arguments[-1]
        if fluent.name == "at" and fluent.arguments[0].name == "u2":
            seen[step] = (where.arguments[0].number, where.arguments[1].number)
        elif fluent.name == "at" and fluent.arguments[0].name == "u1":
            mine[step] = (where.arguments[0].number, where.arguments[1].number)
        elif fluent.name == "linked" and value == "false":
            unheard.add(step)
    assert seen and unheard  # the history has both kinds of evidence
    assert set(walk) == set(range(h.step + 1))
    for step, places in walk.items():
        if step in seen:
            assert places == {seen[step]}, step
        if step in unheard:
            assert not any(geometry.within_range(p, mine[step], topo.radio.range) for p in places), step
    # The walk holds u2's real course (diverted at step 1 towards (2,4)).
    assert {(2, 4)} <= walk[h.step] and len(walk[h.step]) < len(geometry.waypoints(topo.map))


# -- may_down: break and repair candidates only where the radio may be down --------------------
_RADIOS = ("base", "r1", "r2", "u1", "u2")


def _unpruned(tmp_path):
    """diagnosis.lp with every break and repair a candidate at every step (no may_down)."""
    import asp

    text = open(asp.path("diagnosis.lp")).read()
    out = text.replace(", may_down(R,S+1) }", " }").replace(", may_down(R,S) }", " }")
    assert out != text
    path = tmp_path / "diagnosis_unpruned.lp"
    path.write_text(out)
    return path


def _optimum(encodings, facts, *extra):
    from agent.diagnosis import DIAGNOSIS_OPTIONS
    from agent.solver import Solver

    out = Solver(encodings, [*facts, *extra], deterministic=True, args=DIAGNOSIS_OPTIONS).solve(statistics=False)
    assert out.status in ("optimal", "unsat")
    return out


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(radio=st.sampled_from(_RADIOS), fail=st.integers(1, 6), back=st.integers(0, 4),
       until=st.integers(1, 8), me=st.sampled_from(("u1", "u2")))
def test_pruned_break_candidates_change_no_explanation(tmp_path_factory, radio, fail, back, until, me):
    """A break is a candidate only where this agent was not in contact with the radio (or, its
    own, did not observe it working); the rest would violate the reality check. So the
    pruned program has the same optimum as the one with every candidate, and its answer is
    an optimal answer of that one."""
    from pathlib import Path

    import asp
    from agent.diagnosis import DIAGNOSIS, _history_facts

    if radio == me:
        return  # an agent whose radio is down observes nothing
    events = [{"step": fail, "fail": [radio]}] + ([{"step": fail + back, "recover": [radio]}] if back else [])
    topo = corridor(*events)
    facts = _history_facts(topo, me, plan_paths(PLAN), history(topo, until, me), False)
    unpruned = [Path(asp.path(e)) for e in DIAGNOSIS[:-1]] + [_unpruned(tmp_path_factory.mktemp("lp"))]
    pruned, full = _optimum(DIAGNOSIS, facts), _optimum(unpruned, facts)
    assert (pruned.status, pruned.cost) == (full.status, full.cost)
    chosen = [f":- not o({str(s)[4:-1].rsplit(',', 1)[0]},{s.arguments[1]})" for s in pruned.symbols
              if s.name == "hpd" and s.arguments[0].name != "move"]
    assert _optimum(unpruned, facts, *chosen).cost == full.cost
