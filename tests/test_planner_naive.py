"""The deliberately naive encoding (per-step all-pairs closure, no static geometry) reaches
the same optimum as asp/domain.lp: it is a fair baseline for the benchmark."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_planner_bruteforce import INSTANCES

from agent.planner import plan_mission
from testbed.model import topology

TOPOLOGIES = Path(__file__).resolve().parent.parent / "topologies"
CASES = {
    **{p.stem: p for p in sorted(TOPOLOGIES.glob("exp[124]*.yaml"))},
    **{name: name for name in ("bridge", "deaddrop", "random1")},
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_naive_and_efficient_domain_agree(case):
    source = CASES[case]
    topo = topology.load(source) if isinstance(source, Path) else INSTANCES[source]
    fast = plan_mission(topo, "aware", deterministic=True)
    naive = plan_mission(topo, "naive", deterministic=True)
    assert fast.optimal and naive.optimal
    assert (naive.mission_length, naive.total_staleness) == (fast.mission_length, fast.total_staleness)
