"""scripts/middleware_experiment.py at reduced size: the mission-aware middleware gets the
picture home faster than the plan-unaware FIFO through a chain saturated by video."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from testbed.model import topology

pytestmark = pytest.mark.slow

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "middleware_experiment.py"


def _module():
    spec = importlib.util.spec_from_file_location("middleware_experiment", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_chain_scenario_is_valid_and_has_at_least_four_hops(tmp_path):
    import yaml

    from testbed.model.geometry import within_range

    mod = _module()
    for aware in (False, True):
        for detour in (0, 1, 2):
            data = mod.scenario(mission_aware=aware, detour=detour)
            f = tmp_path / f"{aware}-{detour}.yaml"
            f.write_text(yaml.safe_dump(data))
            topo = topology.load(f)
            assert topo.middleware.mission_aware is aware
            assert len(topo.relays) >= 3 and topo.radio.bandwidth_kbps == 512
            start, target = topo.uav_starts["u1"], topo.target_positions["t1"]
            in_range = {n for n, p in topo.fixed_positions.items() if within_range(start, p, topo.radio.range)}
            assert in_range == {topo.relays[-1].name}  # the chain's end: one relay, far from home
            reach = {n for n, p in topo.fixed_positions.items() if within_range(target, p, topo.radio.range)}
            assert (target == start) if detour == 0 else not reach
    assert mod.scenario(mission_aware=True) == yaml.safe_load((SCRIPT.parents[1] / "topologies" / "middleware-chain.yaml").read_text()) | {"name": "middleware-chain-aware"}


def test_mission_aware_is_faster_at_reduced_size():
    # Three relays (four hops), a 24 kB picture, 5 s steps: a few seconds of wall time per run.
    # u1 flies out to its target and back: the picture meets a chain the video has filled.
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--json", "--repeat", "1", "--isolation", "process", "--relays", "3",
         "--size-kb", "24", "--step-seconds", "5", "--max-steps", "10"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["hops"] == 4 and "priority_only" not in result["runs"]
    aware_run = result["runs"]["aware"][0]
    assert aware_run["taken_step"] == 1 and aware_run["back_t"] == 10.0
    assert aware_run["planned"] == {"planned_mission_length": 2, "planned_total_staleness": 1}
    # Every node derived the plan's window from the plan it received over the air: the
    # picture crosses all of them at step 2 (and one step of linger).
    assert aware_run["mission_window_steps"] == {n: [2, 3] for n in ("base", "r1", "r2", "r3", "u1")}
    assert result["aware_seconds"] is not None and result["aware_seconds"] > 0
    # Plan-unaware may not deliver at all within max_steps (routing flaps behind the video).
    unaware = result["unaware_seconds"] if result["unaware_seconds"] is not None else float("inf")
    assert unaware > 2 * result["aware_seconds"], result
    assert aware_run["video_kbps_at_home"] > 100  # the video really ran
