"""The mission planner on the paper's instances, its API, and `testbed plan`."""

from __future__ import annotations

import json
import random
import subprocess
import sys
from pathlib import Path

import pytest
from test_planner_model import replay

from agent.errors import NoPlanError
from agent.planner import MissionPlan, greedy_paths, plan_mission
from testbed.cli import main
from testbed.model import topology
from testbed.model.geometry import within_range
from testbed.model.topology import parse

TOPOLOGIES = Path(__file__).resolve().parent.parent / "topologies"
KEYS = {"scenario", "strategy", "optimal", "mission_length", "total_staleness", "lower_bound", "gap_pct",
        "staleness_gap_pct", "targets", "paths"}
TIMINGS = {"ground_seconds", "solve_seconds"}  # wall clock: beside the plan, never inside it


@pytest.fixture(scope="module")
def exp2():
    topo = topology.load(TOPOLOGIES / "exp2-data-mule.yaml")
    return topo, {s: plan_mission(topo, s, deterministic=True) for s in ("aware", "unaware")}


def _contacts(topo, plan, uav, step):
    """(linked to another UAV, linked to a fixed radio) for ``uav`` at ``step``."""
    here = plan.paths[uav][step]
    rng = topo.radio.range
    uavs = any(within_range(here, p[step], rng) for u, p in plan.paths.items() if u != uav)
    fixed = any(within_range(here, p, rng) for p in topo.fixed_positions.values())
    return uavs, fixed


def test_example_instance_1_aware_makes_a_data_mule(exp2):
    topo, plans = exp2
    plan = plans["aware"]
    assert plan.optimal
    targets = set(topo.target_positions.values())
    mules = [u for u, path in plan.paths.items() if not targets & set(path)]
    assert len(mules) == 1, "exactly one UAV visits no target"
    mule = mules[0]
    pattern = [_contacts(topo, plan, mule, s) for s in range(plan.mission_length + 1)]
    only_uav = [s for s, (uav, fixed) in enumerate(pattern) if uav and not fixed]
    only_fixed = [s for s, (uav, fixed) in enumerate(pattern) if fixed and not uav]
    # it shuttles: in contact with the other UAV alone, later with the relays alone
    assert only_uav and any(s > only_uav[0] for s in only_fixed)


def test_example_instance_1_unaware_sends_both_uavs_home(exp2):
    topo, plans = exp2
    plan = plans["unaware"]
    assert {u: path[-1] for u, path in plan.paths.items()} == {u: topo.home.pos for u in topo.uav_names}
    takers = {p.taken_by for p in plan.targets.values()}
    assert takers == set(topo.uav_names)
    for t, p in plan.targets.items():
        assert plan.paths[p.taken_by][p.received_step] == topo.home.pos


def test_example_instance_1_aware_is_less_stale(exp2):
    _, plans = exp2
    assert plans["aware"].total_staleness < plans["unaware"].total_staleness
    assert plans["aware"].mission_length <= plans["unaware"].mission_length


def test_exp1_parked_bridge_gives_zero_staleness():
    topo = topology.load(TOPOLOGIES / "exp1-static-mule.yaml")
    plan = plan_mission(topo, "aware", deterministic=True)
    assert plan.optimal and plan.total_staleness == 0
    assert plan_mission(topo, "unaware", deterministic=True).total_staleness > 0


@pytest.mark.parametrize("strategy", ["aware", "unaware", "optimistic"])
def test_predictions_follow_the_strategys_model(exp2, strategy):
    topo, plans = exp2
    plan = plans.get(strategy) or plan_mission(topo, strategy, deterministic=True)
    seen = replay(topo, strategy, plan.paths)
    assert seen["mission_length"] == plan.mission_length
    assert seen["total_staleness"] == plan.total_staleness
    assert {t: p.received_step for t, p in plan.targets.items()} == seen["received"]


def test_deterministic_mode_repeats_the_same_plan(exp2):
    topo, plans = exp2
    again = plan_mission(topo, "aware", deterministic=True)
    assert again.paths == plans["aware"].paths


def test_json_round_trip(exp2):
    _, plans = exp2
    data = plans["aware"].to_json()
    assert set(data) == KEYS and set(plans["aware"].timings()) == TIMINGS
    back = MissionPlan.from_json(json.loads(json.dumps(data)))
    assert back.paths == plans["aware"].paths and back.targets == plans["aware"].targets
    assert back.mission_length == plans["aware"].mission_length
    assert back.lower_bound == plans["aware"].lower_bound and back.gap_pct == plans["aware"].gap_pct


def test_cli_json_prints_one_object(capsys):
    assert main(["plan", str(TOPOLOGIES / "exp1-static-mule.yaml"), "--json", "--deterministic"]) == 0
    out = capsys.readouterr().out
    assert len(out.strip().splitlines()) == 1
    data = json.loads(out)
    assert set(data) == KEYS | TIMINGS
    assert data["total_staleness"] == 0 and data["optimal"] is True
    assert data["lower_bound"] == {"mission_length": data["mission_length"], "total_staleness": 0}
    assert data["gap_pct"] == 0.0 and data["staleness_gap_pct"] == 0.0
    assert all(set(t) == {"taken_step", "received_step", "taken_by"} for t in data["targets"].values())
    assert all(len(p) == data["mission_length"] + 1 for p in data["paths"].values())


def test_cli_table_names_the_metrics(capsys):
    assert main(["plan", str(TOPOLOGIES / "exp1-static-mule.yaml"), "--strategy", "optimistic"]) == 0
    out = capsys.readouterr().out
    expected = plan_mission(topology.load(TOPOLOGIES / "exp1-static-mule.yaml"), "optimistic")
    assert f"mission length {expected.mission_length}," in out and "proven optimal" in out and "t2" in out
    assert f"lower bound: mission length {expected.mission_length}, total staleness at that length 0; gap 0 %" in out


def test_cli_shows_an_unproven_bound_and_its_gap(capsys):
    """A budget too small for a proof: the bound below the plan and the gap to it, in both forms."""
    path = str(TOPOLOGIES / "exp3-five-targets.yaml")
    assert main(["plan", path, "--json", "--deterministic", "--time-limit", "0.001"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["optimal"] is False
    lb = data["lower_bound"]
    assert lb["mission_length"] <= data["mission_length"]
    assert data["gap_pct"] == round(100 * (data["mission_length"] - lb["mission_length"]) / data["mission_length"], 2) \
        or data["gap_pct"] == 0.0
    assert main(["plan", path, "--deterministic", "--time-limit", "0.001"]) == 0
    out = capsys.readouterr().out
    assert f"lower bound: mission length {lb['mission_length']}" in out and "NOT proven optimal" in out


def _too_short(tmp_path: Path) -> Path:
    text = (TOPOLOGIES / "exp2-data-mule.yaml").read_text() + "planner: {horizon: 13}\n"
    path = tmp_path / "short.yaml"
    path.write_text(text)
    return path


def test_no_plan_within_horizon_raises(tmp_path):
    with pytest.raises(NoPlanError, match="horizon of 13"):
        plan_mission(topology.load(_too_short(tmp_path)), "aware", deterministic=True)


def test_cli_no_plan_exits_1_with_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "testbed", "plan", str(_too_short(tmp_path)), "--json"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 1
    assert proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1 and "no plan" in proc.stderr


def _hard() -> topology.Topology:
    """Three UAVs and eight targets: the proof takes far longer than a second."""
    cells = [(x, y) for x in range(0, 25, 3) for y in range(0, 25, 3) if x + y >= 12]
    picked = random.Random(7).sample(cells, 8)
    return parse({
        "name": "hard", "map": {"width": 24, "height": 24, "spacing": 3}, "radio": {"range": 7.0},
        "home": {"name": "base", "pos": [0, 0]},
        "relays": [{"name": "r1", "pos": [6, 0]}, {"name": "r2", "pos": [0, 6]}, {"name": "r3", "pos": [6, 6]}],
        "uavs": [{"name": f"u{i}"} for i in range(1, 4)],
        "targets": [{"name": f"t{i}", "pos": list(p)} for i, p in enumerate(picked, 1)],
    })


def test_time_limit_gives_best_plan_not_proven():
    topo = _hard()
    plan = plan_mission(topo, "aware", time_limit_s=4.0, deterministic=True)
    assert plan.optimal is False
    seen = replay(topo, "aware", plan.paths)  # still a real plan, with honest predictions
    assert seen["complete"] and seen["mission_length"] == plan.mission_length
    assert plan.mission_length <= len(next(iter(greedy_paths(topo).values()))) - 1


def test_unreachable_target_raises():
    topo = parse({
        "name": "walled", "map": {"width": 2, "height": 2, "blocked": [[1, 2], [2, 1]]}, "radio": {"range": 1.0},
        "home": {"name": "base", "pos": [0, 0]}, "uavs": [{"name": "u1"}], "targets": [{"name": "t1", "pos": [2, 2]}],
    })
    with pytest.raises(NoPlanError, match="no UAV can reach target t1"):
        plan_mission(topo)


def test_unknown_strategy_is_rejected(exp2):
    topo, _ = exp2
    with pytest.raises(ValueError):
        plan_mission(topo, "reckless")


def test_mission_done_at_step_0_is_optimal():
    """Every picture home at step 0: no objective atom at all, still a proven plan."""
    topo = parse({
        "name": "parked", "map": {"width": 4, "height": 1}, "radio": {"range": 2.0},
        "home": {"name": "base", "pos": [0, 0]}, "relays": [{"name": "r1", "pos": [2, 0]}],
        "uavs": [{"name": "u1", "start": [4, 0]}], "targets": [{"name": "t1", "pos": [4, 0]}],
    })
    for strategy in ("aware", "optimistic"):
        plan = plan_mission(topo, strategy, deterministic=True)
        assert plan.optimal and plan.mission_length == 0 and plan.paths == {"u1": [(4, 0)]}
