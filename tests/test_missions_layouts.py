"""Scenarios no one tuned for: other grids, blocked points, eight-neighbour moves, other names.

Each runs with agents in the emulator; fault-free, the executed mission must be the
planner's optimum exactly.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from testbed.run import mission

pytestmark = pytest.mark.slow
LAYOUTS = sorted((Path(__file__).parent / "data" / "layouts").glob("*.yaml"))


@pytest.mark.parametrize("layout", LAYOUTS, ids=lambda p: p.stem)
def test_untuned_layout_executes_its_optimum(tmp_path, layout):
    results = mission.run(layout, "aware", "process", tmp_path / "run")
    assert not results["failed"], results.get("error")
    assert results["plan_optimal"] is True
    assert results["mission_length"] == results["planned_mission_length"]
    assert results["total_staleness"] == results["planned_total_staleness"]
    for name, row in results["targets"].items():
        assert row["received_step"] == results["planned_targets"][name]["received_step"]
