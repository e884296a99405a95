"""The planner against the expected answers stored in tests/lp/ (see its README)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agent.errors import NoPlanError
from agent.planner import plan_mission
from testbed.model import topology

LP = Path(__file__).resolve().parent / "lp"
CASES = [(p, s) for p in sorted(LP.glob("*.yaml")) for s in ("aware", "unaware", "optimistic")]


@pytest.mark.parametrize("path,strategy", CASES, ids=[f"{p.stem}-{s}" for p, s in CASES])
def test_expected_answer(path, strategy):
    expected = json.loads(path.with_suffix(".sol.json").read_text())[strategy]
    topo = topology.load(path)
    if expected is None:
        with pytest.raises(NoPlanError):
            plan_mission(topo, strategy, deterministic=True)
    else:
        plan = plan_mission(topo, strategy, deterministic=True)
        assert plan.optimal
        assert [plan.mission_length, plan.total_staleness] == expected


def test_every_instance_has_its_answers():
    assert CASES
    for path in LP.glob("*.yaml"):
        assert set(json.loads(path.with_suffix(".sol.json").read_text())) == {"aware", "unaware", "optimistic"}
