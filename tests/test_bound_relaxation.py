"""The stronger lower bounds are relaxations: the delivery relaxation (agent.relaxation) and
refuting lengths on sub-missions (agent.refute) never claim more than the brute-force
optimum (test_planner_model), nor more than any valid plan achieves."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from msgspec.structs import replace
from test_planner_bruteforce import HORIZON, INSTANCES, RATES, _slow, _topo
from test_planner_model import optimum

from agent import refute, relaxation
from agent.bound import LowerBound
from agent.budget import Effort
from agent.validate import Replayer
from testbed.model import geometry, topology, world


def _with_horizon(topo, horizon=HORIZON):
    return replace(topo, planner=replace(topo.planner, horizon=horizon))


def _instance(seed: int, teams=(1, 2)):
    """Random instances with ``teams`` UAVs (the brute force is exponential in them), one or
    two relays, two or three targets."""
    rnd = random.Random(seed)
    cells = [(x, y) for x in range(5) for y in range(3) if (x, y) != (0, 0)]
    n_uav, n_relay, n_target = rnd.choice(teams), rnd.choice([1, 2]), rnd.choice([2, 3])
    picked = rnd.sample(cells, n_relay + n_target + n_uav)
    relays = [(f"r{i}", picked.pop()) for i in range(n_relay)]
    targets = [(f"t{i}", picked.pop()) for i in range(n_target)]
    uavs = [(f"u{i}", picked.pop() if rnd.random() < 0.5 else None) for i in range(n_uav)]
    return _with_horizon(_topo(f"rand{seed}", 4, 2, rnd.choice([1.0, 1.5, 2.0]), relays, uavs, targets), 7)


def _walks(topo, rnd: random.Random, steps: int) -> dict:
    nbrs = geometry.neighbours(topo.map)
    paths = {}
    for u, start in topo.uav_starts.items():
        path = [tuple(start)]
        for _ in range(steps):
            path.append(rnd.choice([path[-1], *nbrs[path[-1]]]))
        paths[u] = path
    return paths


@pytest.mark.parametrize("name", sorted(INSTANCES))
def test_delivery_bound_never_exceeds_the_optimum(name):
    topo = _with_horizon(INSTANCES[name])
    expected = optimum(topo, "aware", HORIZON)
    if expected is None:
        return
    lb = relaxation.lower_bound(topo, "aware")
    assert lb.mission_length <= expected[0] and (lb.total_staleness or 0) <= expected[1]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_delivery_bound_on_random_instances(seed):
    topo = _instance(seed)
    expected = optimum(topo, "aware", 7)
    if expected is None:
        return
    assert relaxation.lower_bound(topo, "aware").mission_length <= expected[0]


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 10**6), steps=st.integers(0, 9), slow=st.sampled_from([None, *RATES]))
def test_delays_and_bound_hold_for_every_flown_plan(seed, steps, slow):
    """Any moves at all that bring every picture home (random walks, replayed by the world
    model, instant or capacity) take at least d_T steps from each taking to its arrival and
    last at least the bound."""
    topo = _instance(seed, (1, 2, 3))
    if slow is not None:
        topo = _slow(topo, *RATES[slow])
    paths = _walks(topo, random.Random(seed), steps)
    got = world.replay(topo, paths, "network", events=False)
    if got.mission_length is None:
        return
    delays = relaxation.delivery_delays(topo)
    for t, row in got.targets.items():
        assert row["received_step"] - row["taken_step"] >= delays[tuple(topo.target_positions[t])]
    lb = relaxation.lower_bound(topo, "aware")
    assert lb.mission_length <= got.mission_length
    assert (lb.total_staleness or 0) <= got.total_staleness  # claimed at every length


def test_delivery_counts_the_radio_hops_of_a_far_target():
    """One UAV, nothing in range of home but home's own waypoint: it must fly the picture
    back (4 steps), so the bound is there and back, 8, where visiting alone says 4."""
    topo = _with_horizon(_topo("far", 4, 1, 0.5, [], [("u1", None)], [("t1", (4, 0))]), 10)
    assert relaxation.delivery_delays(topo) == {(4, 0): 4}
    assert relaxation.visiting_bound(topo, "aware") == 4
    assert relaxation.lower_bound(topo, "aware") == LowerBound(8, 4)
    assert optimum(topo, "aware", 10) == (8, 4)


def test_delivery_bound_on_the_paper_scenarios():
    """exp2-exp4 are proven optimal at 14, 14, 13; the delivery relaxation gives 13 on each
    (the visiting relaxation alone 12)."""
    for name, exact in (("exp2-data-mule", 14), ("exp3-five-targets", 14), ("exp4-relay-failure", 13)):
        topo = topology.load(f"topologies/{name}.yaml")
        assert relaxation.visiting_bound(topo, "aware") == 12
        assert relaxation.lower_bound(topo, "aware").mission_length == 13 <= exact
        assert relaxation.lower_bound(topo, "aware").total_staleness == sum(relaxation.delivery_delays(topo).values())


def _raise(topo, strategy="aware", budget=2.0):
    effort = Effort(budget, deterministic=True)
    start = relaxation.lower_bound(topo, strategy).mission_length
    return refute.raise_bound(topo, strategy, start, topo.horizon + 1, effort, 1.0, Replayer(topo, strategy))


def _check_refutation(topo, strategy, expected):
    done = _raise(topo, strategy)
    if expected is None:
        return
    assert done.bound <= expected[0]
    if done.plan is not None:  # a whole-mission plan of the bound's length: the optimal length
        paths, replay = done.plan
        assert replay.mission_length == done.bound == expected[0]
        got = world.replay(topo, paths, world.STRATEGY_SHARING[strategy], events=False)
        assert got.mission_length == replay.mission_length


@pytest.mark.parametrize("strategy", ["aware", "unaware", "optimistic"])
@pytest.mark.parametrize("name", sorted(INSTANCES))
def test_refuted_lengths_never_exceed_the_optimum(name, strategy):
    topo = _with_horizon(INSTANCES[name])
    _check_refutation(topo, strategy, optimum(topo, strategy, HORIZON))


@pytest.mark.parametrize("name", ["bridge", "corridor", "random1"])
@pytest.mark.parametrize("rate", sorted(RATES))
def test_refuted_lengths_under_the_capacity_model(name, rate):
    """Sub-missions are posed under the instant model: a relaxation of the capacity one."""
    topo = _slow(INSTANCES[name], *RATES[rate])
    _check_refutation(topo, "aware", optimum(topo, "aware", HORIZON, network="capacity"))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10**6), strategy=st.sampled_from(["aware", "unaware"]))
def test_refutation_on_random_instances(seed, strategy):
    topo = _instance(seed)
    _check_refutation(topo, strategy, optimum(topo, strategy, 7))


def test_refutation_reaches_the_optimum_on_three_twins():
    """Three interchangeable UAVs (asp/refute.lp's symmetry breaking): the refuted lengths
    lead exactly to the brute-force optimum, and the plan found there has that length."""
    topo = _with_horizon(_topo("three-twins", 3, 1, 1.0, [], [("u1", None), ("u2", None), ("u3", None)],
                               [("t1", (3, 1)), ("t2", (2, 0)), ("t3", (0, 1))]), 6)
    done = _raise(topo)
    expected = optimum(topo, "aware", 6)
    assert done.bound == expected[0]
    assert done.plan is not None and done.plan[1].mission_length == expected[0]


def test_refutation_on_exp2_proves_its_optimal_length():
    """exp2: 13 refuted (12 already by the relaxation), then a plan of length 14 found."""
    topo = topology.load("topologies/exp2-data-mule.yaml")
    done = _raise(topo, budget=20.0)
    assert done.bound == 14
    assert [k for k, _ in done.refuted] == [13]
    assert done.plan is not None and done.plan[1].mission_length == 14


def test_auto_raises_its_bound_on_sub_missions(monkeypatch):
    """Without the reference search (its share 0), the default planner refutes length 4 on
    deaddrop with one target (the relaxation says 4) and reports the optimum's length as its
    bound, the plan meeting it proven optimal."""
    from agent import planner

    monkeypatch.setattr(planner, "EXACT_SHARE", 0.0)
    topo = _with_horizon(INSTANCES["deaddrop"])
    plan = planner.plan_mission(topo, "aware", time_limit_s=0.5, deterministic=True)
    assert plan.stats["relaxation_bound"] == 4 and plan.stats["sub_refuted"] == [[4, 1]]
    assert plan.lower_bound.mission_length == 5 == optimum(topo, "aware", HORIZON)[0]
    assert plan.optimal and (plan.mission_length, plan.total_staleness) == optimum(topo, "aware", HORIZON)
