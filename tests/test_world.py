"""The world model (testbed/model/world.py): moves, faults, links, sharing and metrics, and the
property that ties the emulator to it: a run's executed metrics are the world's replay of the
tracks the UAVs actually flew."""

from __future__ import annotations

import json

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.model import generate, topology, world
from testbed.run import mission


def _line(**extra):
    return topology.parse({
        "name": "line",
        "map": {"width": 24, "height": 6, "spacing": 2},
        "radio": {"range": 7.0},
        "home": {"name": "base", "pos": [0, 0]},
        "relays": [{"name": "r1", "pos": [6, 0]}, {"name": "r2", "pos": [12, 0]}, {"name": "rx", "pos": [0, 6]}],
        "uavs": [{"name": "u1"}],
        "targets": [{"name": "t1", "pos": [18, 0]}],
        **extra,
    })


_topo = _line


def test_moves_and_paths():
    topo = _line(map={"width": 24, "height": 6, "spacing": 2, "blocked": [[2, 0]]})
    assert world.legal_move(topo, (0, 0), (0, 2)) and world.legal_move(topo, (4, 4), (4, 4))
    assert not world.legal_move(topo, (0, 0), (2, 0))  # blocked
    assert not world.legal_move(topo, (0, 0), (2, 2))  # diagonal with 4 moves
    assert world.path_problem(topo, [(0, 0), (0, 2), (2, 2)]) is None
    assert world.path_problem(topo, [(0, 0), (2, 0)]) == (1, "[2, 0] is not a free waypoint of the map")
    assert world.path_problem(topo, [(0, 0), (0, 4)]) == (1, "[0, 0] -> [0, 4] is not one move")


def test_faults_apply_at_the_start_of_their_step():
    topo = _line(events=[{"step": 2, "fail": ["r1"]}, {"step": 3, "recover": ["r1"]}, {"step": 2, "abort": "u1"}])
    f = world.Faults(topo)
    assert f.apply(1) == [] and f.up["r1"]
    assert {r["kind"] for r in f.apply(2)} == {"fail", "abort"} and not f.up["r1"] and f.overridden("u1")
    assert f.next_position("u1", (4, 0), (6, 0)) == (4, 0)  # aborted: hovers whatever it chose
    f.apply(3)
    assert f.up["r1"]
    with pytest.raises(ValueError):
        world.Faults(topo).next_position("u1", (0, 0), (4, 0))


def test_a_mule_and_a_relay_failure_in_the_world():
    topo = _line(events=[{"step": 0, "fail": ["r2"]}])
    path = [(0, 0), (6, 0), (12, 0), (18, 0), (16, 0), (14, 0), (12, 0)]
    m = world.replay(topo, {"u1": path})
    # r2 is down: the picture taken at 3 reaches home when u1 is back in range of r1, at (12,0)
    assert (m.failed, m.mission_length, m.total_staleness) == (False, 6, 3)
    m = world.replay(topo, {"u1": path}, events=False)
    assert (m.mission_length, m.total_staleness) == (3, 0)  # through the relay chain at once


def test_the_baselines_models():
    topo = _line()
    path = [(0, 0), (6, 0), (12, 0), (18, 0), (16, 0), (14, 0), (12, 0), (10, 0), (8, 0), (6, 0), (4, 0), (2, 0), (0, 0)]
    assert world.replay(topo, {"u1": path}, "home").mission_length == 12  # only when u1 is home
    assert world.replay(topo, {"u1": path}, "everywhere").mission_length == 3
    assert world.replay(topo, {"u1": path}, "network").mission_length == 3
    with pytest.raises(ValueError):
        world.World(topo, "telepathy")


def test_metrics_from_what_home_holds():
    m = world.metrics(["t1", "t2"], {"t2": {"taken_step": 4, "taken_by": "u1"}},
                      {"t1": {"received_step": 5, "taken_step": 3, "taken_by": "u2"}})
    assert m.failed and m.mission_length is None and m.targets["t2"]["taken_step"] == 4
    m = world.metrics(["t1"], {}, {"t1": {"received_step": 5, "taken_step": 3, "taken_by": "u2"}})
    assert (m.failed, m.mission_length, m.total_staleness) == (False, 5, 2)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), moves=st.sampled_from([4, 8]), blocked=st.sampled_from([0.0, 0.2]))
def test_a_replay_of_a_simulated_walk_gives_the_simulations_metrics(seed, moves, blocked):
    """Two ways through the same rules agree: stepping a World move by move, and replaying
    the tracks it produced."""
    import random

    p = generate.Params(uavs=2, targets=2, relays=2, width=10, height=10, moves=moves, blocked=blocked, range=4.0,
                        starts="random", faults=1)
    try:
        topo = topology.parse(generate.scenario(p, seed, "walk"))
    except generate.Unsuitable:
        return
    rng = random.Random(seed)
    w = world.World(topo)
    from testbed.model import geometry

    nbrs = geometry.neighbours(topo.map)
    for _ in range(30):
        w.advance({u: rng.choice([w.pos[u], *nbrs[w.pos[u]]]) for u in topo.uav_names})
    assert world.replay(topo, w.paths) == w.metrics()


# -- the emulator against the world --------------------------------------------------------
EMULATED = [generate.generate(generate.Params(uavs=2, targets=3, relays=2, width=10, height=8, range=4.0,
                                              faults=f, starts="random"), 2, seed=40 + f)[0] for f in (0, 1)]
EMULATED = [d for ds in EMULATED for d in ds]


@pytest.mark.parametrize("data", EMULATED, ids=[d["name"] for d in EMULATED])
def test_the_emulators_executed_metrics_are_the_worlds_replay_of_its_tracks(tmp_path, data):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    results = mission.run(path, "aware", "process", tmp_path / "run")
    topo = topology.load(path)
    m = world.replay(topo, {u: [tuple(p) for p in t] for u, t in results["tracks"].items()})
    if results["failed"]:
        assert m.failed or m.mission_length > results["steps_run"] - 1
    else:
        assert (m.mission_length, m.total_staleness) == (results["mission_length"], results["total_staleness"])
        got = {t: (r["taken_step"], r["received_step"]) for t, r in results["targets"].items()}
        assert got == {t: (r["taken_step"], r["received_step"]) for t, r in m.targets.items()}
    assert json.loads((tmp_path / "run" / "results.json").read_text())["tracks"] == results["tracks"]
def test_transfer_steps_marks_the_nodes_on_the_delivery_path():
    topo = _topo()
    path = [(0, 0), (6, 0), (12, 0), (18, 0), (18, 0)]  # picture taken at step 3 at t1
    paths = {"u1": path}
    # At step 3 u1 (18,0) - r2 (12,0) - r1 (6,0) - base: delivered at once across the chain.
    for node in ("u1", "r2", "r1", "base"):
        assert world.transfer_steps(topo, paths, node) == {3}, node
    assert world.transfer_steps(topo, paths, "rx") == set()  # in contact, not on the path
    assert world.transfer_steps(topo, paths, "r1", linger=1) == {3, 4}


def test_transfer_steps_follows_a_data_mule():
    topo = _topo()
    # r2 is down from step 0: u1 takes the picture at step 3 out of contact, carries it back.
    path = [(0, 0), (6, 0), (12, 0), (18, 0), (16, 0), (14, 0), (12, 0)]
    down = {s: ["r2"] for s in range(10)}
    steps = world.transfer_steps(topo, {"u1": path}, "r1", down=down)
    # (12,0) is 6 from r1: in contact at step 6 (14,0 is 8 away, out of range)
    assert steps == {6}
    assert world.transfer_steps(topo, {"u1": path}, "r2", down=down) == set()
    assert world.transfer_steps(topo, {}, "r1") == set()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), strategy=st.sampled_from(["aware", "unaware", "optimistic"]))
def test_the_planner_and_the_world_model_agree_on_what_a_plan_achieves(seed, strategy):
    from agent.planner import plan_mission

    p = generate.Params(uavs=2, targets=2, relays=1, width=8, height=6, range=3.0, starts="random")
    try:
        topo = topology.parse(generate.scenario(p, seed, "agree"))
    except generate.Unsuitable:
        return
    plan = plan_mission(topo, strategy, deterministic=True)
    m = world.replay(topo, plan.paths, world.STRATEGY_SHARING[strategy], events=False)
    assert (m.mission_length, m.total_staleness) == (plan.mission_length, plan.total_staleness)
    assert {t: (r["taken_step"], r["received_step"]) for t, r in m.targets.items()} == {
        t: (p.taken_step, p.received_step) for t, p in plan.targets.items()}
