"""scripts/bench_planner.py: its measurements run and agree across encodings."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from testbed.model import topology

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_planner", ROOT / "scripts" / "bench_planner.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_variant_finds_the_same_optimum(bench):
    topo = topology.load(ROOT / "topologies" / "exp1-static-mule.yaml")
    rows = [bench.measure(topo, v, 30.0) for v in ("efficient", "exact", "naive-domain", "naive-all")]
    assert [r["status"] for r in rows] == ["optimal"] * 4
    assert len({(r["mission_length"], r["total_staleness"]) for r in rows}) == 1
    assert all(r["ground_s"] >= 0 and r["total_s"] >= r["ground_s"] for r in rows)


def test_generated_scenarios_are_valid_and_repeatable(bench):
    a, b = bench.generated(3, 5), bench.generated(3, 5)
    assert a == b and len(a.uavs) == 3 and len(a.targets) == 5
    assert bench.generated(2, 8).name == "gen-2u-8t"


def test_sections_can_be_added(bench):
    bench.register_section(lambda limit: ("extra", [{"name": "x", "seconds": limit}]))
    try:
        title, rows = bench._SECTIONS[-1](1.5)
        assert title == "extra" and rows == [{"name": "x", "seconds": 1.5}]
    finally:
        bench._SECTIONS.pop()


def test_scale_instances_and_rows(bench):
    """The scaling table's instances are the sizes it says, and a row reports a checked plan."""
    uavs, targets, relays, side = bench.SCALE_SIZES[0]
    topo = bench.scale_instance(uavs, targets, relays, side, 1)
    assert topo == bench.scale_instance(uavs, targets, relays, side, 1)
    assert (len(topo.uav_names), len(topo.targets), len(topo.relays)) == (uavs, targets, relays)
    assert (side // 3 + 1) ** 2 == 49
    assert [s[:2] for s in (bench.SCALE_SIZES[0], bench.SCALE_SIZES[-1])] == [(2, 3), (8, 16)]
    assert (bench.SCALE_SIZES[-1][3] // 3 + 1) ** 2 == 225
    for method in bench.SCALE_METHODS:
        row = bench.scale_row(topo, method, 2.0)
        assert row["found"] and row["valid"], row
        assert row["bound"][0] <= row["mission_length"]
        assert row["proven"] == (row["gap_pct"] == 0.0 and row["bound"] == [row["mission_length"],
                                                                           row["total_staleness"]])
