"""The planner's optimum equals a brute-force search over every joint move sequence."""

from __future__ import annotations

import random

import pytest
from msgspec.structs import replace
from test_planner_model import optimum, replay

from agent.errors import NoPlanError
from agent.planner import plan_mission
from testbed.model.topology import parse


def _topo(name: str, width: int, height: int, rng: float, relays, uavs, targets, **extra):
    data = {
        "name": name,
        "map": {"width": width, "height": height, **extra.pop("map", {})},
        "radio": {"range": rng},
        "home": {"name": "base", "pos": [0, 0]},
        "relays": [{"name": n, "pos": list(p)} for n, p in relays],
        "uavs": [{"name": n, **({"start": list(s)} if s else {})} for n, s in uavs],
        "targets": [{"name": n, "pos": list(p)} for n, p in targets],
        "clock": {"max_steps": 12},
        **extra,
    }
    return parse(data, name)


INSTANCES = {
    # one UAV, a relay extends home's reach along a corridor
    "corridor": _topo("corridor", 5, 1, 2.0, [("r1", (2, 0))], [("u1", None)], [("t1", (5, 1)), ("t2", (4, 0))]),
    # two UAVs, a bridge or a mule is needed for the far target
    "bridge": _topo("bridge", 5, 1, 2.0, [], [("u1", None), ("u2", None)], [("t1", (5, 0)), ("t2", (3, 1))]),
    # different starts, a blocked point, eight-neighbour moves, names with '-'
    "diagonal": _topo(
        "diagonal", 3, 3, 1.0, [("relay-a", (3, 0))], [("uav-1", None), ("uav-2", (3, 3))],
        [("t-1", (1, 2)), ("t-2", (2, 3))], map={"moves": 8, "blocked": [[1, 1]]},
    ),
    # an isolated relay: pictures may be dropped there and picked up later (store and forward)
    "deaddrop": _topo("deaddrop", 6, 1, 1.0, [("r1", (4, 1))], [("u1", None), ("u2", (6, 1))], [("t1", (5, 0))]),
    # two UAVs whose routes home both cross r1 (the emulator's r1 carries both streams: see
    # docs/capacity.md, known limits)
    "funnel": _topo("funnel", 4, 1, 1.0, [("r1", (1, 0))], [("u1", (3, 0)), ("u2", (3, 1))],
                    [("t1", (4, 0)), ("t2", (4, 1))]),
    # two UAVs that reach home over separate radios
    "apart": _topo("apart", 3, 3, 1.0, [], [("u1", (2, 0)), ("u2", (0, 2))], [("t1", (3, 0)), ("t2", (0, 3))]),
}


def _random_instance(seed: int):
    """Two UAVs, one relay, two targets on a 4 x 3 lattice, placed by a seeded RNG."""
    rnd = random.Random(seed)
    cells = [(x, y) for x in range(4) for y in range(3) if (x, y) != (0, 0)]
    relay, t1, t2, start = rnd.sample(cells, 4)
    return _topo(
        f"random{seed}", 3, 2, rnd.choice([1.0, 1.5, 2.0]), [("r1", relay)],
        [("u1", None), ("u2", start)], [("t1", t1), ("t2", t2)],
    )


INSTANCES.update({f"random{seed}": _random_instance(seed) for seed in range(6)})
HORIZON = 8



def _planner_agrees_with_brute_force(topo, strategy: str, network: str) -> None:
    """The planner proves the brute-force optimum (or finds no plan where there is none), and
    the plan's own paths, replayed by the reference model and by testbed/model/world.py,
    give what the plan predicts."""
    expected = optimum(topo, strategy, HORIZON, network=network)
    if expected is None:
        with pytest.raises(NoPlanError):
            plan_mission(topo, strategy, deterministic=True)
        return
    plan = plan_mission(topo, strategy, deterministic=True)
    assert plan.optimal
    assert (plan.mission_length, plan.total_staleness) == expected
    seen = replay(topo, strategy, plan.paths, network=network)
    assert (seen["mission_length"], seen["total_staleness"]) == expected
    assert {t: p.taken_step for t, p in plan.targets.items()} == seen["taken"]
    assert {t: p.received_step for t, p in plan.targets.items()} == seen["received"]
    assert plan.stats["world_replay"] == list(expected)

@pytest.mark.parametrize("strategy", ["aware", "unaware", "optimistic"])
@pytest.mark.parametrize("name", sorted(INSTANCES))
def test_planner_equals_brute_force(name, strategy):
    topo = replace(INSTANCES[name], planner=replace(INSTANCES[name].planner, horizon=HORIZON))
    _planner_agrees_with_brute_force(topo, strategy, "instant")


def test_three_interchangeable_uavs():
    """Symmetry breaking between twins keeps an optimum (three UAVs share one start)."""
    topo = _topo("three-twins", 3, 1, 1.0, [], [("u1", None), ("u2", None), ("u3", None)],
                 [("t1", (3, 1)), ("t2", (2, 0)), ("t3", (0, 1))])
    topo = replace(topo, planner=replace(topo.planner, horizon=6))
    plan = plan_mission(topo, "aware", deterministic=True)
    assert plan.optimal
    assert (plan.mission_length, plan.total_staleness) == optimum(topo, "aware", 6)


def _slow(topo, kbps: float, size_kb: float = 48.0):
    """``topo`` on slow radios (capacity model): a step carries fewer pictures, or a picture
    needs several steps of contact."""
    return replace(topo, radio=replace(topo.radio, bandwidth_kbps=kbps), images=replace(topo.images, size_kb=size_kb),
                   planner=replace(topo.planner, horizon=HORIZON, network="capacity"))


# (bandwidth_kbps, size_kb): one picture per sender and step; two steps per picture; three.
RATES = {"one-per-step": (128, 48.0), "two-steps": (64, 48.0), "three-steps": (64, 72.0)}
# The brute force over the capacity model's larger states takes seconds per case: a subset.
CAPACITY_CASES = [(n, r, "aware") for n in ("bridge", "corridor", "deaddrop", "random1", "random3") for r in RATES]
CAPACITY_CASES += [(n, r, "aware") for n in ("funnel", "apart") for r in ("one-per-step", "two-steps")]
CAPACITY_CASES += [(n, "two-steps", s) for n in ("bridge", "random1") for s in ("unaware", "optimistic")]


@pytest.mark.parametrize("name,rate,strategy", CAPACITY_CASES)
def test_capacity_planner_equals_brute_force(name, rate, strategy):
    from testbed.model import capacity

    topo = _slow(INSTANCES[name], *RATES[rate])
    cap = capacity.of(topo)
    assert (cap.slots, cap.units) == {"one-per-step": (1, 1), "two-steps": (1, 2), "three-steps": (1, 3)}[rate]
    _planner_agrees_with_brute_force(topo, strategy, "capacity")


def test_capacity_costs_time_where_instant_does_not():
    """On slow radios a picture that a bridge carries home in the step it is taken needs two
    steps of contact (bridge: 8/6 against 6/3); on the corridor no plan fits the horizon."""
    topo = _slow(INSTANCES["bridge"], 64)
    instant = plan_mission(replace(topo, planner=replace(topo.planner, network="instant")), "aware", deterministic=True)
    slow = plan_mission(topo, "aware", deterministic=True)
    assert (instant.mission_length, instant.total_staleness) == optimum(topo, "aware", HORIZON) == (6, 3)
    assert (slow.mission_length, slow.total_staleness) == optimum(topo, "aware", HORIZON, network="capacity") == (8, 6)
    with pytest.raises(NoPlanError):
        plan_mission(_slow(INSTANCES["corridor"], 64), "aware", deterministic=True)
