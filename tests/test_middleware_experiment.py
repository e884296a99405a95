"""scripts/middleware_experiment.py at reduced size: the mission-aware middleware gets the
picture home faster than the plan-unaware FIFO through a chain saturated by video."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from testbed import topology

pytestmark = pytest.mark.slow

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "middleware_experiment.py"


def _module():
    spec = importlib.util.spec_from_file_location("middleware_experiment", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_chain_scenario_is_valid_and_has_at_least_four_hops(tmp_path):
    import yaml

    mod = _module()
    for aware in (False, True):
        data, paths = mod.scenario(mission_aware=aware)
        f = tmp_path / f"{aware}.yaml"
        f.write_text(yaml.safe_dump(data))
        topo = topology.load(f)
        assert topo.middleware.mission_aware is aware
        assert len(topo.relays) >= 3 and topo.radio.bandwidth_kbps == 512
        assert paths["u1"][0] == list(topo.targets[0].pos)  # parked at its target from the start
    topology.load(SCRIPT.parents[1] / "topologies" / "middleware-chain.yaml")


def test_mission_aware_is_faster_at_reduced_size():
    # Three relays (four hops), a 24 kB picture, 5 s steps: a few seconds of wall time per run.
    # The UAV reaches its target at step 2, when the video has filled the chain's queues (a
    # small picture taken at t = 0 can race in before the queues fill).
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--json", "--repeat", "1", "--isolation", "process", "--relays", "3",
         "--size-kb", "24", "--step-seconds", "5", "--max-steps", "10", "--arrive-step", "2"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["hops"] == 4
    assert result["runs"]["aware"][0]["taken_step"] == 2
    assert result["aware_seconds"] is not None and result["aware_seconds"] > 0
    # Plan-unaware may not deliver at all within max_steps (routing flaps behind the video).
    unaware = result["unaware_seconds"] if result["unaware_seconds"] is not None else float("inf")
    assert unaware > 1.5 * result["aware_seconds"], result
    aware_run = result["runs"]["aware"][0]
    assert aware_run["video_kbps_at_home"] > 100  # the video really ran
