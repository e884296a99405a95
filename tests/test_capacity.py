"""The capacity network model (docs/capacity.md): its numbers, the world model's rule against
the independent brute-force model of the tests, the format key, the plan window, and the
diagnosis that takes a picture early or late for no fault."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from msgspec.structs import replace
from test_planner_bruteforce import INSTANCES
from test_planner_model import replay as reference_replay

from agent import facts, history
from agent.diagnosis import monitor, plan_paths
from agent.planner import plan_mission
from agent.senses import Observation
from agent.simulator import scripted_history
from testbed.errors import TopologyError
from testbed.model import capacity, geometry, topology, world

rates = st.floats(min_value=8.0, max_value=20_000.0, allow_nan=False)
sizes = st.floats(min_value=4.0, max_value=500.0, allow_nan=False)
steps = st.floats(min_value=2.0, max_value=60.0, allow_nan=False)


@given(rates, sizes, steps, st.integers(2, 40))
def test_a_step_carries_whole_pictures_or_quanta_and_neither_promises_too_much(kbps, size_kb, step_s, radios):
    cap = capacity.of_rate(kbps, size_kb, step_s, radios)
    assert cap.slots >= 1 and cap.units >= 1 and 1 in (cap.slots, cap.units)
    usable = max(step_s - capacity.SETUP_SECONDS, 0.1 * step_s)
    if cap.units == 1:
        assert cap.quanta == 0
        assert cap.slots * cap.picture_seconds <= usable + 1e-6  # the step carries them all
        return
    assert cap.picture_seconds > usable  # a picture spans steps: counted in quanta
    q = step_s / cap.quanta
    assert cap.quanta == capacity.QUANTA_PER_STEP and cap.slots == 1
    assert cap.need * q >= cap.picture_seconds - 1e-6 > (cap.need - 1) * q  # enough, not one more
    relayed = capacity.relayed_seconds(kbps, size_kb, radios)
    assert relayed > cap.picture_seconds and cap.need_relayed >= cap.need and cap.need_relayed * q >= relayed - 1e-6
    assert cap.setup_quanta * q >= capacity.SETUP_SECONDS - 1e-6
    assert cap.units == -(-(cap.need + cap.setup_quanta) // cap.quanta)  # a lone picture, one hop, fresh


@given(rates, rates, sizes, steps)
def test_a_faster_radio_never_carries_less(a, b, size_kb, step_s):
    lo, hi = sorted((a, b))
    assert capacity.of_rate(lo, size_kb, step_s).pictures_per_step <= capacity.of_rate(hi, size_kb, step_s).pictures_per_step


def test_the_calibration_reproduces_the_measured_transfers():
    # scripts/bench_transfer.py --emulator, one hop, 48 kB, lockstep: seconds per picture
    measured = {32: 14.13, 64: 6.68, 128: 3.26, 512: 0.80, 2048: 0.20}
    for kbps, seconds in measured.items():
        assert capacity.picture_seconds(kbps, 48) == pytest.approx(seconds, rel=0.02)
    assert [(capacity.of_rate(k, 48, 5.0).slots, capacity.of_rate(k, 48, 5.0).units) for k in (32, 64, 128, 512)] == [
        (1, 4), (1, 2), (1, 1), (5, 1)]


def test_the_relayed_rate_reproduces_the_measured_routes():
    # scripts/bench_routes.py, lockstep, 48 kB: four pictures in a row over three hops (four
    # radios), seconds each; one picture over three hops with 3 to 12 idle relays beside the
    # chain, seconds from the contact's start less the setup
    assert capacity.relayed_seconds(64, 48, 4) == pytest.approx(8.4, rel=0.03)
    assert capacity.relayed_seconds(128, 48, 4) == pytest.approx(3.82, rel=0.03)
    for idle, seconds in {3: 10.43, 6: 12.18, 9: 14.36}.items():
        relayed = capacity.relayed_seconds(64, 48, 4 + idle) + capacity.SETUP_SECONDS
        assert relayed == pytest.approx(seconds, rel=0.04)
    # with 12 the floods would pass half the rate: the cap (a relay forwards only the TCs of
    # the radios that chose it) leaves that crowd beside a chain optimistic (17.99 s)
    assert capacity.relayed_seconds(64, 48, 16) + capacity.SETUP_SECONDS < 17.99


def _slow(topo, kbps, size_kb=48.0, network="capacity"):
    return replace(topo, radio=replace(topo.radio, bandwidth_kbps=kbps), images=replace(topo.images, size_kb=size_kb),
                   planner=replace(topo.planner, network=network))


def _walks(topo, rnd: random.Random, length: int) -> dict:
    nbrs = geometry.neighbours(topo.map)
    out = {}
    for u, start in topo.uav_starts.items():
        path = [tuple(start)]
        for _ in range(length):
            path.append(rnd.choice([path[-1], *nbrs[path[-1]]]))
        out[u] = path
    return out


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(INSTANCES)), st.sampled_from([(64, 48.0), (128, 48.0), (64, 72.0), (256, 48.0)]),
       st.sampled_from(["aware", "unaware", "optimistic"]), st.integers(0, 10**6))
def test_the_world_model_shares_as_the_reference_model_does(name, rate, strategy, seed):
    topo = _slow(INSTANCES[name], *rate)
    tracks = _walks(topo, random.Random(seed), 10)
    got = world.replay(topo, tracks, world.STRATEGY_SHARING[strategy], events=False)
    ref = reference_replay(topo, strategy, tracks, network="capacity")
    assert got.failed == (not ref["complete"])
    assert {t: r["received_step"] for t, r in got.targets.items() if r["received_step"] is not None} == ref["received"]


def test_instant_is_the_papers_model_and_capacity_the_default(tmp_path):
    topo = topology.load("topologies/exp2-data-mule.yaml")
    assert topo.planner.network == "capacity"
    # 5 pictures a step, 3 targets: the capacity never binds, which is the instant model
    assert capacity.model(topo) == "instant" and facts.capacity_facts(topo) == []
    # 64 kbit/s, 6 radios: a picture spans steps, 7 fifths of one over one hop, 10 over several
    assert facts.capacity_facts(_slow(topo, 64)) == ["quanta(5)", "need(7)", "need_relayed(10)", "setup_quanta(1)"]
    assert facts.capacity_facts(_slow(topo, 256)) == ["units(1)", "slots(2)"]  # 2 a step, 3 targets
    assert facts.capacity_facts(_slow(topo, 64), "instant") == []
    bad = tmp_path / "bad.yaml"
    bad.write_text(open("topologies/exp2-data-mule.yaml").read() + "planner: {network: fast}\n")
    with pytest.raises(TopologyError, match=r"planner\.network: got 'fast', expected 'capacity' or 'instant'"):
        topology.load(bad)


def test_the_plan_window_covers_every_step_a_slow_picture_is_on_its_way():
    topo = INSTANCES["bridge"]
    plan = plan_mission(_slow(topo, 64), "aware", deterministic=True)
    slow = world.transfer_steps(_slow(topo, 64), plan.paths, "base")
    fast = world.transfer_steps(_slow(topo, 64, network="instant"), plan.paths, "base")
    assert fast < slow  # instant: only the step of arrival; capacity: both steps of work
    arrivals = {p.received_step for p in plan.targets.values()}
    assert arrivals <= slow and {s - 1 for s in arrivals} <= slow


def test_a_picture_early_or_within_the_lag_is_no_fault():
    """The network may beat the model's rounded rate: a history in which pictures arrive as
    fast as the instant model allows contradicts nothing in the capacity model's monitor."""
    topo = _slow(INSTANCES["bridge"], 64)
    plan = plan_mission(topo, "aware", deterministic=True)
    fast_world = _slow(INSTANCES["bridge"], 64, network="instant")
    for me in topo.uav_names:
        h = scripted_history(fast_world, plan.paths, me, plan.mission_length)
        assert monitor(topo, me, plan_paths(plan), h).unexpected == ()
    # ... and the slow world itself, of course, contradicts nothing either
    slow_history = scripted_history(topo, plan.paths, "u1", plan.mission_length)
    assert monitor(topo, "u1", plan_paths(plan), slow_history).unexpected == ()


def test_home_s_list_may_lag_more_steps_on_a_link_that_needs_more_steps_per_picture():
    topo = topology.load("topologies/exp2-data-mule.yaml")
    # a picture crosses within the step (the paper's scenarios at their rate, or instant)
    assert [history.picture_lag(t) for t in (topo, _slow(topo, 128), _slow(topo, 64, network="instant"))] == [2, 2, 2]
    # two and four steps of contact per picture: one step more
    assert [history.picture_lag(_slow(topo, k)) for k in (64, 32)] == [3, 3]
    seen = Observation(step=9, pos=(0, 0), reachable=frozenset({"base"}), home_received=frozenset({"t1"}))
    missing = {t: [a for a in history.obs_atoms(t, "u1", seen, lag=history.picture_lag(t)) if "has(base" in a]
               for t in (topo, _slow(topo, 64))}
    assert missing[topo] == ["obs(has(base,t1),true,9)", "obs(has(base,t2),false,7)", "obs(has(base,t3),false,7)"]
    assert missing[_slow(topo, 64)][1:] == ["obs(has(base,t2),false,6)", "obs(has(base,t3),false,6)"]
    assert history.History(_slow(topo, 64), "u1").lag == 3


def test_the_planners_first_plans_hover_until_slow_pictures_are_home():
    # Exp-3 at 64 kbit/s: both heuristic plans end where the last target is reached, with
    # pictures still on the way; replayed as flown, neither completes, and without the hover
    # the budget ran out with no plan at all ("no plan found within the time limit").
    from agent.budget import Effort
    from agent.planner import Replayer, _first_plan, _replayed

    topo = _slow(topology.load("topologies/exp3-five-targets.yaml"), 64)
    replayer = Replayer(topo, "aware")
    best = _first_plan(topo, "aware", replayer, Effort(30.0, True), topo.horizon)
    assert best is not None and best.replay.complete and best.length <= topo.horizon
    assert len(set(map(len, best.paths.values()))) == 1 and len(next(iter(best.paths.values()))) == best.length + 1
    unpadded = {u: p[: max(i for i, q in enumerate(p) if i == 0 or q != p[i - 1]) + 1] for u, p in best.paths.items()}
    assert _replayed(replayer, unpadded) is None  # flown as planned, home lacks a picture at the end


def test_pictures_behind_one_relay_share_its_airtime_and_apart_they_do_not():
    # 64 kbit/s: 7 fifths of a step over one hop, 9 over two, one fifth lost to a new contact
    funnel, apart = _slow(INSTANCES["funnel"], 64), _slow(INSTANCES["apart"], 64)
    assert (capacity.of(funnel).need, capacity.of(funnel).need_relayed) == (7, 9)
    # both UAVs take their picture at step 1 and reach r1's range at steps 3 and 4
    behind = {"u1": [(3, 0), (4, 0), (3, 0)] + [(2, 0)] * 9, "u2": [(3, 1), (4, 1), (3, 1), (2, 1)] + [(1, 1)] * 8}
    got = world.replay(funnel, behind, events=False)
    # t1 has r1 for 4 + 5 fifths (steps 3, 4); t2, behind it, spends its new contact's fifth
    # at step 4, while r1 is busy, and gets r1 from step 5: 5 + 4 fifths
    assert {t: r["received_step"] for t, r in got.targets.items()} == {"t1": 4, "t2": 6}
    alone = world.replay(funnel, {"u1": behind["u1"], "u2": [(3, 1)] * 12}, events=False)
    assert alone.targets["t1"]["received_step"] == 4
    # next to home, each over its own radio: 4 + 3 fifths, both at step 4
    side = {"u1": [(2, 0), (3, 0), (2, 0)] + [(1, 0)] * 9, "u2": [(0, 2), (0, 3), (0, 2)] + [(0, 1)] * 9}
    assert {t: r["received_step"] for t, r in world.replay(apart, side, events=False).targets.items()} == {"t1": 4, "t2": 4}
