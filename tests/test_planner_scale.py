"""The planner at scale: every plan the fast path returns is valid, and its lower bound is proven.

The fast path (routed first plan, large-neighbourhood search) is forced by giving the
reference search no share of the budget; the brute-force optimum of test_planner_model
is the ground truth for the bounds. The fast replay (agent.validate) is checked against the
world model (testbed/model/world.py) and the brute-force reference on random tracks.
"""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from msgspec.structs import replace
from test_planner_bruteforce import HORIZON, INSTANCES, _random_instance, _topo
from test_planner_model import optimum
from test_planner_model import replay as reference_replay

from agent import bridges, planner, relaxation, validate
from agent.bound import LowerBound, gap_pct, staleness_gap_pct
from agent.errors import NoPlanError
from agent.planner import plan_mission
from agent.routes import Router, plan_routes
from testbed.model import generate, geometry, topology, world
from testbed.model.topology import parse

STRATEGIES = ("aware", "unaware", "optimistic")


def _with_horizon(topo, horizon=HORIZON):
    return replace(topo, planner=replace(topo.planner, horizon=horizon))


def _check_plan(topo, strategy, plan, expected):
    """Valid, as claimed, and never a bound above the true optimum ``expected``."""
    assert validate.problems(topo, plan) == []
    seen = reference_replay(topo, strategy, plan.paths)
    assert (seen["mission_length"], seen["total_staleness"]) == (plan.mission_length, plan.total_staleness)
    got = world.replay(topo, plan.paths, world.STRATEGY_SHARING[strategy], events=False)
    assert (got.mission_length, got.total_staleness) == (plan.mission_length, plan.total_staleness)
    assert (plan.mission_length, plan.total_staleness) >= expected
    lb = plan.lower_bound
    assert lb.mission_length <= expected[0]
    if lb.mission_length == expected[0] and lb.total_staleness is not None:
        assert lb.total_staleness <= expected[1]
    if plan.optimal:
        assert (plan.mission_length, plan.total_staleness) == expected


@pytest.fixture
def fast_path(monkeypatch):
    """No share for the reference search: the routed plan and LNS do all the work."""
    monkeypatch.setattr(planner, "EXACT_SHARE", 0.0)


@pytest.mark.parametrize("budget", [0.01, 0.5])
@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("name", sorted(INSTANCES))
def test_fast_path_plans_are_valid_and_bounds_proven(fast_path, name, strategy, budget):
    topo = _with_horizon(INSTANCES[name])
    expected = optimum(topo, strategy, HORIZON)
    if expected is None:
        with pytest.raises(NoPlanError):
            plan_mission(topo, strategy, time_limit_s=budget, deterministic=True)
        return
    plan = plan_mission(topo, strategy, time_limit_s=budget, deterministic=True)
    assert plan.stats["method"] == "auto" and plan.stats["lengths_refuted"] == []  # no reference search
    _check_plan(topo, strategy, plan, expected)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10**6), strategy=st.sampled_from(STRATEGIES), budget=st.sampled_from([0.01, 0.2, 2.0]),
       fast=st.booleans())
def test_auto_plans_on_random_instances(monkeypatch, seed, strategy, budget, fast):
    if fast:
        monkeypatch.setattr(planner, "EXACT_SHARE", 0.0)
    topo = _with_horizon(_random_instance(seed))
    expected = optimum(topo, strategy, HORIZON)
    if expected is None:
        with pytest.raises(NoPlanError):
            plan_mission(topo, strategy, time_limit_s=budget, deterministic=True)
        return
    _check_plan(topo, strategy, plan_mission(topo, strategy, time_limit_s=budget, deterministic=True), expected)


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("name", sorted(INSTANCES))
def test_relaxation_is_a_relaxation(name, strategy):
    topo = _with_horizon(INSTANCES[name])
    expected = optimum(topo, strategy, HORIZON)
    if expected is None:
        return
    lb = relaxation.lower_bound(topo, strategy)
    assert lb.mission_length <= expected[0]
    if lb.total_staleness is not None:  # claimed at every length, so at the optimum's too
        assert lb.total_staleness <= expected[1]


def test_paper_scenarios_auto_gives_the_reference_plan():
    """On exp2 the default planner proves the optimum and returns exact's very plan."""
    topo = topology.load("topologies/exp2-data-mule.yaml")
    for strategy in ("aware", "unaware"):
        auto = plan_mission(topo, strategy, deterministic=True)
        exact = plan_mission(topo, strategy, deterministic=True, method="exact")
        assert auto.optimal and exact.optimal
        assert auto.to_json() == exact.to_json()
        assert auto.lower_bound == LowerBound(auto.mission_length, auto.total_staleness)
        assert auto.gap_pct == 0.0 and auto.staleness_gap_pct == 0.0


# --- the fast replay agrees with the world model and the brute-force reference --------------
def _walks(topo, rnd: random.Random, steps: int) -> dict:
    nbrs = geometry.neighbours(topo.map)
    paths = {}
    for u, start in topo.uav_starts.items():
        path = [tuple(start)]
        for _ in range(steps):
            path.append(rnd.choice([path[-1], *nbrs[path[-1]]]))
        paths[u] = path
    return paths


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), strategy=st.sampled_from(STRATEGIES), steps=st.integers(0, 10))
def test_replay_equals_world_and_reference(seed, strategy, steps):
    rnd = random.Random(seed)
    topo = _random_instance(seed) if seed % 2 else INSTANCES[sorted(INSTANCES)[seed % len(INSTANCES)]]
    paths = _walks(topo, rnd, steps)
    fast = validate.replay(topo, strategy, paths)
    ref = reference_replay(topo, strategy, paths)
    got = world.replay(topo, paths, world.STRATEGY_SHARING[strategy], events=False)
    assert (fast.mission_length, fast.total_staleness) == (got.mission_length, got.total_staleness)
    assert (fast.mission_length, fast.total_staleness) == (ref["mission_length"], ref["total_staleness"])
    if fast.complete:
        assert fast.taken == ref["taken"] and fast.received == ref["received"]


# --- bounds and gaps (pure) -----------------------------------------------------------------
BOUNDS = st.builds(LowerBound, st.integers(0, 40), st.none() | st.integers(0, 200))


@given(a=BOUNDS, b=BOUNDS)
def test_at_least_is_the_stronger_bound(a, b):
    c = a.at_least(b)
    assert c == b.at_least(a)
    assert (c.mission_length, c.total_staleness or 0) >= (a.mission_length, a.total_staleness or 0)
    assert (c.mission_length, c.total_staleness or 0) >= (b.mission_length, b.total_staleness or 0)


@given(bound=BOUNDS, length=st.integers(1, 60), staleness=st.integers(0, 300), extra=st.integers(1, 20))
def test_gaps(bound, length, staleness, extra):
    if length < bound.mission_length:
        return
    gap = gap_pct(length, bound)
    assert (gap == 0.0) == (length == bound.mission_length)
    assert gap_pct(length + extra, bound) >= gap  # a longer plan is never nearer the optimum
    assert 0.0 <= gap <= 100.0
    s = staleness_gap_pct(length, staleness, bound)
    assert (s is None) == (length > bound.mission_length)
    if s is not None:
        assert (s == 0.0) == (staleness <= (bound.total_staleness or 0))


def test_a_plan_meeting_its_bound_is_optimal():
    lb = LowerBound(12, None).for_plan(12)
    assert lb == LowerBound(12, 0) and lb.meets(12, 0) and not lb.meets(12, 3)
    assert LowerBound(11, 5).for_plan(12) == LowerBound(11, 5)


# --- at scale ---------------------------------------------------------------------------------
def _large(uavs=8, targets=16, relays=8, side=42, seed=1):
    p = generate.Params(uavs=uavs, targets=targets, relays=relays, width=side, height=side, spacing=3, blocked=0.05)
    return parse(generate.generate(p, 1, seed)[0][0])


def test_routes_give_a_valid_plan_at_the_largest_size():
    topo = _large()
    assert (topo.map.width // 3 + 1) ** 2 == 225 and topo.map.blocked  # 225 waypoints, some blocked
    router = Router(topo, "aware")
    routes, used = plan_routes(router, 2_000)
    assert used <= 2_000 + len(topo.targets) * (len(topo.targets) + len(topo.uav_names))  # insertion is forced
    paths = router.paths(routes)
    assert validate.illegal_moves(topo, paths) == []
    assert validate.replay(topo, "aware", paths).complete


def test_plan_at_the_largest_size_is_valid_with_a_proven_bound():
    """8 UAVs x 16 targets on 225 waypoints, a small deterministic budget: a valid plan, a
    bound no higher than it (proven optimal only if it meets it)."""
    topo = _large()
    plan = plan_mission(topo, "aware", time_limit_s=2.0, deterministic=True)
    assert validate.problems(topo, plan) == []
    assert plan.stats["world_replay"] == [plan.mission_length, plan.total_staleness]
    assert plan.lower_bound.mission_length >= relaxation.visiting_bound(topo, "aware")
    assert plan.stats["work_seconds"] <= 2.0 + 0.5  # budget seconds, deterministic: one overrun at most
    again = plan_mission(topo, "aware", time_limit_s=2.0, deterministic=True)
    assert again.to_json() == plan.to_json()  # deterministic mode: the same plan


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10**6), budget=st.sampled_from([0.01, 0.5]))
def test_bridged_first_plans_are_valid_and_the_bound_stays_proven(monkeypatch, seed, budget):
    # Bridges are tried only where the reference search cannot prove anything (LARGE_RULES):
    # forced on the brute-force instances, a plan is still valid, as claimed, and never
    # beside a bound above the true optimum.
    monkeypatch.setattr(planner, "LARGE_RULES", 0)
    topo = _with_horizon(_random_instance(seed))
    expected = optimum(topo, "aware", HORIZON)
    paths, replay, evaluations, _ = bridges.bridged_paths(topo, validate.Replayer(topo, "aware"), 5_000)
    assert evaluations <= 5_000 + bridges.ROUTE_EVALUATIONS
    if paths is not None:
        assert validate.illegal_moves(topo, paths) == []
        again = validate.replay(topo, "aware", paths)
        assert again.complete and again.cost() == replay.cost()
        if expected is not None:  # (a bridged plan may be longer than the brute force's horizon)
            assert tuple(again.cost()) >= expected
    if expected is None:
        with pytest.raises(NoPlanError):
            plan_mission(topo, "aware", time_limit_s=budget, deterministic=True)
        return
    plan = plan_mission(topo, "aware", time_limit_s=budget, deterministic=True)
    assert "bridged_first_plan" in plan.stats
    _check_plan(topo, "aware", plan, expected)


def test_a_bridged_first_plan_is_shorter_where_the_targets_are_far_from_the_relays():
    # The planner-at-scale 4 x 10 instance (30 x 30, 121 waypoints, 6 relays in one corner):
    # routed alone, every UAV flies back into the relays' reach and the plan takes 18 steps;
    # with a UAV standing as a bridge at the edge of that reach, 16 (the proven optimum is
    # 15: lengths up to 14 are unsatisfiable on the whole mission, 15 has a plan).
    topo = _large(uavs=4, targets=10, relays=6, side=30)
    replayer = validate.Replayer(topo, "aware")
    router = Router(topo, "aware", replayer)
    routed = replayer.replay(router.paths(plan_routes(router, 20_000)[0]))
    paths, replay, evaluations, replays = bridges.bridged_paths(topo, replayer, 50_000)
    assert validate.illegal_moves(topo, paths) == []
    assert replay.complete and replay.mission_length < routed.mission_length
    targets = {tuple(p) for p in topo.target_positions.values()}
    takers = {u for u, path in paths.items() for p in path if tuple(p) in targets}
    stationed = set(paths) - takers
    assert stationed  # a UAV that photographs nothing ...
    for u in stationed:  # ... and stands where fixed radios reach home, extending that reach
        assert replayer.in_home_zone(tuple(paths[u][-1]))
    again = bridges.bridged_paths(topo, replayer, 50_000)
    assert again[0] == paths and (again[2], again[3]) == (evaluations, replays)  # deterministic


def test_unsolvable_within_the_horizon_is_an_error():
    topo = _topo("far", 6, 1, 1.0, [], [("u1", None)], [("t1", (6, 1))])
    with pytest.raises(NoPlanError):
        plan_mission(_with_horizon(topo, 3), "aware", deterministic=True)


def test_replan_on_a_large_scenario_stays_within_its_budget(monkeypatch):
    """A UAV's replan on 8 UAVs x 16 targets (225 waypoints), deterministic budget of the
    agents: a plan within the conflicts its program's size allows, legal from where the UAV
    is, and one with which, the others flying the mission plan, every picture gets home."""
    from agent import replan
    from agent.diagnosis import State, Timing
    from agent.loop import REPLAN_LIMIT_S

    topo = _large()
    plan = plan_mission(topo, "aware", time_limit_s=1.0, deterministic=True)
    now, me = 3, sorted(topo.uav_names)[1]
    w = world.World(topo)
    for s in range(1, now + 1):
        w.place({u: plan.paths[u][min(s, len(plan.paths[u]) - 1)] for u in topo.uav_names})
    state = State({u: w.pos[u] for u in topo.uav_names}, frozenset(), {n: frozenset(h) for n, h in w.has.items() if h})
    seen: dict = {}
    budget_of, own_plan = replan._budget, replan._own_plan
    monkeypatch.setattr(replan, "_budget", lambda *a: seen.setdefault("budget", budget_of(*a)))
    monkeypatch.setattr(replan, "_own_plan", lambda *a: seen.setdefault("out", a[3]) and own_plan(*a))
    previous = replan.OwnPlan(me, 0, tuple(plan.paths[me]), {}, True, Timing(0.0, 0.0))
    own = replan.compute_plan(topo, me, plan, state, now, deterministic=True, time_limit_s=REPLAN_LIMIT_S,
                              previous=previous)
    full = replan.Budget.of(REPLAN_LIMIT_S, True)
    assert seen["budget"].conflicts < full.conflicts  # a large program: fewer conflicts per second
    assert seen["out"].stats["conflicts"] <= seen["budget"].conflicts + 1
    assert own.path[0] == state.positions[me]
    tracks = {u: list(plan.paths[u][: now + 1]) for u in topo.uav_names}
    for u in topo.uav_names:
        tracks[u] += list(own.path[1:]) if u == me else list(plan.paths[u][now + 1:])
    assert validate.illegal_moves(topo, tracks) == []
    got = world.replay(topo, tracks, "network", events=False)
    assert not got.failed
